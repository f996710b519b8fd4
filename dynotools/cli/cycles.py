"""Commands on cycles as they are: ``cycles``, ``measures``, ``show``."""

from __future__ import annotations

import re
from pathlib import Path

import click

from ..cycle import KMH_PER_MPS, builtin_cycle_names, load_cycle
from ..fileio import check_distinct_paths
from ..measures import compute_measures, operating_modes, phase_measures
from ..rde import BINS, trip_dynamics
from ..resources import cycles_dir
from ..vehicle import load_vehicle
from .app import echo_json, format_table, json_option, main, vehicle_option
from .cyclefiles import cycle_file_options

#: measures printed by `dynotools measures`: (key, label, unit, scale from SI, format)
MEASURE_ROWS = [
    ("alpha", "alpha", "m^2/s^2", 1.0, "{:.2f}"),
    ("beta", "beta", "-", 1.0, "{:.4f}"),
    ("gamma", "gamma", "m/s^2", 1.0, "{:.4f}"),
    ("mtf_air_n", "MTF air", "N", 1.0, "{:.1f}"),
    ("mtf_roll_n", "MTF rolling", "N", 1.0, "{:.1f}"),
    ("mtf_linear_n", "MTF linear (f1)", "N", 1.0, "{:.1f}"),
    ("mtf_inertia_n", "MTF inertia", "N", 1.0, "{:.1f}"),
    ("mtf_n", "MTF total", "N", 1.0, "{:.1f}"),
    ("p_avg_w", "P_avg", "kW", 1e-3, "{:.3f}"),
    ("p_max_w", "P_max", "kW", 1e-3, "{:.2f}"),
    ("e_recup_j", "E_recup", "MJ", 1e-6, "{:.4f}"),
    ("distance_m", "distance", "km", 1e-3, "{:.4f}"),
    ("traction_distance_m", "traction distance", "km", 1e-3, "{:.4f}"),
    ("duration_s", "duration", "s", 1.0, "{:.1f}"),
    ("mean_speed_kmh", "mean speed", "km/h", 1.0, "{:.2f}"),
    ("mean_moving_speed_kmh", "mean speed (moving)", "km/h", 1.0, "{:.2f}"),
    ("max_speed_kmh", "max speed", "km/h", 1.0, "{:.2f}"),
    ("max_accel_mps2", "max acceleration", "m/s^2", 1.0, "{:.3f}"),
    ("max_decel_mps2", "max deceleration", "m/s^2", 1.0, "{:.3f}"),
    ("share_traction", "traction share", "%", 100.0, "{:.1f}"),
    ("share_coast", "coast share", "%", 100.0, "{:.1f}"),
    ("share_brake", "brake share", "%", 100.0, "{:.1f}"),
    ("share_idle", "idle share", "%", 100.0, "{:.1f}"),
    ("rpa_mps2", "RPA", "m/s^2", 1.0, "{:.4f}"),
    ("stops", "stops", "-", 1, "{:d}"),
    ("samples", "samples", "-", 1, "{:d}"),
    ("dt_s", "time step", "s", 1.0, "{:g}"),
]
#: rows printed only when a cycle carries a grade (a flat cycle's table stays as it was)
GRADE_ROWS = [
    ("delta", "delta (grade)", "-", 1.0, "{:.5f}"),
    ("mtf_grade_n", "MTF grade", "N", 1.0, "{:.1f}"),
]


def _provenance_sources() -> dict:
    """name -> source column of the summary table in cycles/PROVENANCE.md."""
    path = cycles_dir() / "PROVENANCE.md"
    sources = {}
    if not path.is_file():
        return sources
    last_repo = ""
    for line in path.read_text(encoding="utf-8").splitlines():
        match = re.match(r"\|\s*([a-z0-9_]+)\.csv\s*\|", line)
        if match:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if len(cells) > 7:
                source = re.sub(r"\*\*", "", cells[7])
                if source.startswith("same") and last_repo:  # "same repo @ ...", "same, column ..."
                    source = last_repo + re.sub(r"^same( repo)?", "", source)
                elif " @ " in source:
                    last_repo = source.split(" @ ")[0]
                sources[match.group(1)] = source
    return sources


@main.command("cycles")
@json_option()
def cycles_command(as_json):
    """List the built-in cycles: samples, duration, distance, max and mean speed, source.

    Any name listed here works wherever a cycle CSV path does.
    """
    sources = _provenance_sources()
    records = []
    for name in builtin_cycle_names():
        cycle = load_cycle(name)
        v = cycle.speed_mps
        distance_m = cycle.distance_m
        records.append({
            "name": name, "samples": cycle.n, "dt_s": cycle.dt_s, "duration_s": cycle.duration_s,
            "distance_km": distance_m / 1000.0, "max_speed_kmh": float(v.max()) * KMH_PER_MPS,
            "mean_speed_kmh": distance_m / cycle.duration_s * KMH_PER_MPS,
            "source": sources.get(name, ""),
        })
    if as_json:
        echo_json(records)
        return
    rows = [[r["name"], r["samples"], f"{r['duration_s']:.0f}", f"{r['distance_km']:.3f}",
             f"{r['max_speed_kmh']:.1f}", f"{r['mean_speed_kmh']:.2f}", _short(r["source"])] for r in records]
    click.echo(format_table(["name", "samples", "duration s", "distance km", "max km/h", "mean km/h", "source"],
                            rows, align="lrrrrrl"))


def _short(text: str, width: int = 60) -> str:
    return text if len(text) <= width else text[: width - 3] + "..."


@main.command("measures")
@cycle_file_options
@click.argument("cycles", nargs=-1, required=True, metavar="CYCLE [CYCLE ...]")
@vehicle_option()
@click.option("--resample-s", type=float, default=None, metavar="DT_S",
              help="Interpolate each cycle onto this time step, s (needed for non-uniform files).")
@click.option("--by-phase", is_flag=True,
              help="Also report the measures of each phase of a cycle that has a phase column (a boundary "
                   "sample ends its phase; the interval after it belongs to the next one).")
@json_option()
def measures_command(cycles, vehicle_spec, resample_s, by_phase, as_json):
    """The characterizing measures of each CYCLE for a vehicle (Nyberg et al., IEEE TVT 2017).

    alpha, beta, gamma (eqs. 10-12), the mean tractive force components (eq. 9, with a grade term on a
    graded cycle), P_avg, P_max, E_recup (eqs. 13-15) and cycle statistics; one column per cycle, and
    with --by-phase one more column per phase. Then the RDE trip dynamics of each whole cycle per speed
    bin (urban <= 60 km/h, rural <= 90, motorway above): mean speed, v*a_pos[95], RPA and the verdict
    against the limits of EU 2016/646 Annex IIIA Appendix 7a (dynotools/rde.py).
    """
    vehicle = load_vehicle(vehicle_spec)
    loaded = [load_cycle(spec, resample_s) for spec in cycles]
    results = [compute_measures(cycle, vehicle) for cycle in loaded]
    dynamics = [trip_dynamics(cycle.speed_mps, cycle.dt_s) for cycle in loaded]
    phases = [phase_measures(cycle, vehicle) if by_phase else {} for cycle in loaded]
    if as_json:
        records = []
        for m, by, d in zip(results, phases, dynamics):
            record = dict(m.to_dict(), rde={k: b.to_dict() for k, b in d.items()})
            if by_phase:
                record["phases"] = {name: pm.to_dict() for name, pm in by.items()}
            records.append(record)
        echo_json(records)
        return
    columns = []
    for m, by in zip(results, phases):
        columns.append((m.name, m))
        columns.extend((f"{m.name}:{name}", pm) for name, pm in by.items())
    graded = any(cycle.has_grade for cycle in loaded)
    header = ["measure", "unit"] + [label for label, _ in columns]
    rows = []
    for key, label, unit, scale, fmt in MEASURE_ROWS + (GRADE_ROWS if graded else []):
        rows.append([label, unit] + [_cell(getattr(m, key), scale, fmt) for _, m in columns])
    rows.extend(_rde_rows([dict(zip([id(m) for m in results], dynamics)).get(id(m)) for _, m in columns]))
    click.echo(f"vehicle: {vehicle.name}")
    click.echo(format_table(header, rows, align="ll" + "r" * len(columns)))
    if by_phase and not any(phases):
        click.echo("no phases: none of the cycles has a phase column")


def _cell(value, scale, fmt) -> str:
    return "n/a" if value is None else fmt.format(value * scale)


#: RDE rows of `dynotools measures`: (field of rde.BinDynamics, label, unit, format)
RDE_ROWS = [("mean_speed_kmh", "mean speed", "km/h", "{:.2f}"), ("va_pos95_m2ps3", "v*a_pos[95]", "m^2/s^3", "{:.3f}"),
            ("rpa_mps2", "RPA", "m/s^2", "{:.4f}"), ("positive_samples", "samples a > 0.1", "-", "{:d}")]


def _rde_rows(dynamics) -> list:
    """RDE rows; ``dynamics`` per table column (None for a phase column: RDE rates whole trips)."""
    rows = []
    for name in BINS:
        for key, label, unit, fmt in RDE_ROWS:
            values = [None if d is None else getattr(d[name], key) for d in dynamics]
            rows.append([f"RDE {name} {label}", unit] + ["-" if x is None else fmt.format(x) for x in values])
        rows.append([f"RDE {name} dynamics", "-"] + ["-" if d is None else _verdict(d[name]) for d in dynamics])
    return rows


def _verdict(b) -> str:
    if b.samples == 0:
        return "no samples"
    faults = [text for ok, text in ((b.va_pos95_ok, "v*a high"), (b.rpa_ok, "RPA low"),
                                    (b.enough_samples, "< 150 a>0.1")) if not ok]
    return "valid" if not faults else "invalid: " + ", ".join(faults)


@main.command("show")
@cycle_file_options
@click.argument("cycle_spec", metavar="CYCLE")
@vehicle_option()
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Write the figure here (PNG).")
@click.option("--resample-s", type=float, default=None, metavar="DT_S",
              help="Interpolate the cycle onto this time step, s.")
def show_command(cycle_spec, vehicle_spec, plot_path, resample_s):
    """Plot CYCLE's speed trace with its traction regions shaded (like Fig. 2 of Nyberg et al.)."""
    from ..plot import plot_cycle_modes, save_figure

    check_distinct_paths(inputs={"CYCLE": cycle_spec, "--vehicle": vehicle_spec}, outputs={"--plot": plot_path})
    cycle = load_cycle(cycle_spec, resample_s)
    vehicle = load_vehicle(vehicle_spec)
    modes = operating_modes(cycle.speed_mps, cycle.dt_s, vehicle)
    save_figure(plot_cycle_modes(cycle, modes, title=f"{cycle.name}, vehicle {vehicle.name}: traction shaded"),
                plot_path)
    click.echo(f"wrote {plot_path}")


@main.command("resample")
@cycle_file_options
@click.argument("cycle_spec", metavar="CYCLE")
@click.option("--step-s", "step_s", type=float, required=True, metavar="DT_S",
              help="The new uniform time step, s (e.g. 1 for 1 Hz, 0.1 for 10 Hz).")
@click.option("-o", "--output", "out_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Write the resampled cycle here (CSV time_s,speed_kmh).")
def resample_command(cycle_spec, step_s, out_path):
    """Interpolate CYCLE (any step, uniform or not) linearly onto a uniform step of --step-s seconds.

    Recorded drives often have a jittery time stamp; every other command needs a uniform step.
    """
    from ..cycle import save_cycle
    from ..errors import InputError

    if not (step_s > 0 and step_s < float("inf")):
        raise InputError(f"--step-s: the time step must be a finite number > 0 s, got {step_s}")
    check_distinct_paths(inputs={"CYCLE": cycle_spec}, outputs={"-o": out_path})
    cycle = load_cycle(cycle_spec, resample_dt_s=step_s)
    save_cycle(cycle, out_path)
    click.echo(f"wrote {out_path}: {cycle.n} samples at {cycle.dt_s:g} s ({cycle.duration_s:g} s)")
