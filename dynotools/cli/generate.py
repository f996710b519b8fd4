"""``dynotools generate``: driving cycles from a Markov chain estimated from recorded drives."""

from __future__ import annotations

import secrets
from pathlib import Path

import click

from ..cycle import Cycle, save_cycle
from ..errors import InputError
from ..fileio import check_distinct_paths, check_output_folder, staged_folder
from ..generate import (DEFAULT_ACCEL_BIN_MPS2, DEFAULT_DT_S, DEFAULT_END_IDLE_S, MAX_CYCLES, SAPD_ACCEL_BIN_MPS2,
                        SAPD_SPEED_BIN_KMH, cycle_names, estimate_chain, generate, is_generated_file,
                        register_trace_reader)
from ..measures import compute_measures
from ..pipelines.generate import transform_like
from ..vehicle import load_vehicle
from .app import ProgressBar, echo_json, format_table, json_option, main, vehicle_option
from .cyclefiles import cycle_file_options

#: the longest cycle `generate` makes, s
MAX_GENERATED_DURATION_S = 86400.0

MEASURE_KEYS = ("alpha", "beta", "gamma", "p_avg_w", "p_max_w", "e_recup_j")


def _read_replay_log(path: Path) -> Cycle:
    """The measured speed of a replay's MCAP log: the dyno feedback of the run, on the target's grid
    (as ``dynotools compare`` reads it)."""
    from ..runs.compare import run_traces
    from ..runs import read_run

    _target, driven, reached = run_traces(read_run(path))
    if driven is None:
        raise InputError(f"{path}: too little dyno feedback for a driven trace (cycle time reached "
                         f"{reached:.1f} s)")
    return Cycle(path.stem, driven.speed_mps, driven.dt_s, driven.t0_s, str(path))


register_trace_reader(".mcap", _read_replay_log)


def _output_paths(output: Path, names: list) -> list:
    """CSV path(s) for the generated cycles: ``output`` itself for one, ``output/NAME.csv`` for more."""
    if len(names) == 1:
        if output.is_dir() or str(output).endswith(("/", "\\")):
            raise InputError(f"-o {output}: is a folder; with one cycle (-n 1) give a CSV path")
        return [output]
    if output.exists() and not output.is_dir():
        raise InputError(f"-o {output}: is a file; with -n {len(names)} it must be a folder")
    return [output / f"{name}.csv" for name in names]


def _check_paths(sources, like_spec, vehicle_spec, output, paths, count, like_cycle) -> None:
    """Refuse outputs that would overwrite an input, each other, or a folder that is not generate's."""
    inputs = [("--from", s) for s in sources] + [("--like", like_spec), ("--vehicle", vehicle_spec)]
    if count > 1:
        check_distinct_paths(inputs=inputs, output_dirs={"-o": output})
        check_output_folder(output, is_generated_file)
        return
    raw = [paths[0].with_name(f"{paths[0].stem}_generated{paths[0].suffix or '.csv'}")] if like_cycle else []
    check_distinct_paths(inputs=inputs, outputs=[("-o", paths[0])] + [("-o, generated stage", p) for p in raw])


def _save_all(outputs, folder) -> None:
    """Write the cycles: into ``folder`` whole (staged beside it, then moved in), else to their paths."""
    if folder is None:
        for cycle, path in outputs:
            save_cycle(cycle, path)
        return
    with staged_folder(folder, is_generated_file) as staging:
        for cycle, path in outputs:
            save_cycle(cycle, staging / path.name)


def _measures(cycle, vehicle) -> dict:
    m = compute_measures(cycle, vehicle)
    return {k: float(getattr(m, k)) for k in MEASURE_KEYS}


def _pct(value):
    return "n/a" if value is None else f"{value:+.1f}"


@main.command("generate")
@cycle_file_options
@click.option("--from", "sources", multiple=True, required=True, metavar="FILE",
              help="Recorded drive: cycle CSV (any uniform step; time_s,speed_kmh|speed_mps|speed_mph), "
                   "replay log (.mcap: the measured dyno speed) or built-in cycle name. More files may "
                   "follow it, or repeat --from.")
@click.argument("more_sources", nargs=-1, metavar="[FILE ...]")
@click.option("--duration-s", type=float, required=True, help="Duration of each generated cycle, s.")
@click.option("--seed", type=click.IntRange(min=0), default=None,
              help="Seed of the random generator (same seed, same cycles). Default: a fresh seed, "
                   "reported so the run can be repeated.")
@click.option("-n", "count", type=click.IntRange(min=1), default=1, show_default=True,
              help=f"Number of cycles to generate (at most {MAX_CYCLES}). Progress on stderr from 10 cycles on "
                   "(a line every 10 % when stderr is not a terminal).")
@click.option("--dt-s", type=float, default=DEFAULT_DT_S, show_default=True,
              help="Time step of the chain and of the generated cycles, s (recordings are resampled to it).")
@click.option("--accel-bin-mps2", type=float, default=DEFAULT_ACCEL_BIN_MPS2, show_default=True,
              help="Acceleration bin of the chain's states, m/s^2; the speed bin is this times the step.")
@click.option("--end-idle-s", type=float, default=DEFAULT_END_IDLE_S, show_default=True,
              help="Standstill at the end of each cycle, at least, s.")
@click.option("--smooth-s", type=float, default=0.0, show_default=True,
              help="Centred moving average of the generated speed over this window, s (0: off).")
@click.option("--like", "like_spec", default=None, metavar="CYCLE",
              help="Then transform each generated cycle to be equivalent to CYCLE for the vehicle "
                   "(same alpha, beta, gamma; IPOPT). The transformed cycle is the output, the generated "
                   "one is written beside it as NAME_generated.csv; both stages are reported. A failed "
                   "transformation exits 3 and writes nothing.")
@vehicle_option()
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="CSV file to write (with -n 1) or folder for the cycles NAME_001.csv, ... (with -n > 1): "
                   "written whole or not at all; an existing folder must be empty or an older output of "
                   "generate (it is then replaced whole).")
@json_option()
def generate_command(sources, more_sources, duration_s, seed, count, dt_s, accel_bin_mps2, end_idle_s,
                     smooth_s, like_spec, vehicle_spec, output, as_json):
    """Generate driving cycles from recorded drives with a Markov chain (Nyberg, Frisk, Nielsen,
    IFAC World Congress 2014).

    The states are (speed, acceleration) bins; the transition matrix is estimated by counting the
    transitions in the recordings (the --from files). Each cycle walks the chain from standstill
    for --duration-s and is repaired to end at standstill (the speed is kept under a braking bound
    towards the end).

    Reported for each cycle against the pooled recordings: the total variation and Hellinger
    distances between the speed-acceleration frequency distributions (histogram over 5 km/h x
    0.25 m/s^2 bins; 0 = identical, 1 = disjoint), and mean speed, RPA (relative positive
    acceleration), idle share and stops per km with their deviations.

    \b
    Examples:
      dynotools generate --from ftp75 udds --duration-s 1200 --seed 1 -o gen.csv
      dynotools generate --from drive1.csv drive2.csv --duration-s 1800 -n 5 -o generated/
    """
    if not (0 < duration_s <= MAX_GENERATED_DURATION_S):
        raise InputError(f"--duration-s must be > 0 and <= {MAX_GENERATED_DURATION_S:g} s (a day), got {duration_s:g}")
    vehicle = load_vehicle(vehicle_spec)
    like_cycle = None
    if like_spec is not None:
        from ..cycle import load_cycle
        like_cycle = load_cycle(like_spec)
    if seed is None:
        seed = secrets.randbits(32)
    if count > MAX_CYCLES:
        raise InputError(f"-n must be <= {MAX_CYCLES}, got {count}: generate in several runs (other seeds) for more")
    paths = _output_paths(output, cycle_names(count))
    _check_paths(list(sources) + list(more_sources), like_spec, vehicle_spec, output, paths, count, like_cycle)
    chain = estimate_chain(list(sources) + list(more_sources), dt_s=dt_s, accel_bin_mps2=accel_bin_mps2)
    bar = ProgressBar(count, "generating", quiet=count < 10)
    step = 1 if bar.tty else -(-count // 10)   # not a terminal: a line every 10 %
    try:
        results = generate(chain, duration_s, seed, count, end_idle_s=end_idle_s, smooth_s=smooth_s,
                           progress=lambda done, total: bar.update(done) if done % step == 0 else None)
    finally:
        bar.close()
    records = []
    outputs = []
    for (cycle, report), path in zip(results, paths):
        report["measures"] = _measures(cycle, vehicle)
        report["path"] = str(path)
        if like_cycle is None:
            outputs.append((cycle, path))
        else:
            final, report["like"] = transform_like(chain, cycle, like_cycle, vehicle)
            report["like"]["measures"] = _measures(final, vehicle)
            raw_path = path.with_name(f"{path.stem}_generated{path.suffix or '.csv'}")
            report["generated_path"] = str(raw_path)
            outputs.append((cycle, raw_path))
            outputs.append((final, path))
        records.append(report)
    _save_all(outputs, output if count > 1 else None)
    summary = {"seed": seed, "duration_s": duration_s, "n": count, "vehicle": vehicle.name,
               "chain": chain.describe(), "cycles": records}
    if as_json:
        echo_json(summary)
        return
    _print_summary(summary)


def _print_summary(summary: dict) -> None:
    chain = summary["chain"]
    rec = chain["recordings"]
    click.echo(f"chain: {chain['states']} states, {chain['transitions']} transitions from "
               f"{len(chain['sources'])} recording(s), {rec['duration_s']:.0f} s, {rec['distance_m'] / 1000:.2f} km "
               f"(step {chain['dt_s']:g} s, bins {chain['speed_bin_kmh']:.3g} km/h x "
               f"{chain['accel_bin_mps2']:g} m/s^2)")
    click.echo(f"seed {summary['seed']}; distances over the {SAPD_SPEED_BIN_KMH:g} km/h x "
               f"{SAPD_ACCEL_BIN_MPS2:g} m/s^2 speed-acceleration histogram (TV: total variation)")
    header = ["cycle", "km", "mean km/h", "RPA m/s^2", "idle %", "stops/km", "TV", "Hellinger", "file"]
    rows = [["recordings", f"{rec['distance_m'] / 1000:.2f}", f"{rec['mean_speed_kmh']:.1f}",
             f"{rec['rpa_mps2']:.3f}", f"{rec['idle_share'] * 100:.1f}", f"{rec['stops_per_km']:.2f}", "", "", ""]]
    for r in summary["cycles"]:
        g = r["representativeness"]["generated"]
        d = r["representativeness"]["deviation_pct"]
        s = r["representativeness"]["sapd"]
        rows.append([r["name"], f"{g['distance_m'] / 1000:.2f}",
                     f"{g['mean_speed_kmh']:.1f} ({_pct(d['mean_speed_kmh'])}%)",
                     f"{g['rpa_mps2']:.3f} ({_pct(d['rpa_mps2'])}%)",
                     f"{g['idle_share'] * 100:.1f} ({_pct(d['idle_share'])}%)",
                     f"{g['stops_per_km']:.2f} ({_pct(d['stops_per_km'])}%)",
                     f"{s['total_variation']:.3f}", f"{s['hellinger']:.3f}", r.get("generated_path", r["path"])])
    click.echo(format_table(header, rows, align="lrrrrrrrl"))
    likes = [r for r in summary["cycles"] if "like" in r]
    if not likes:
        return
    click.echo(f"then transformed to be equivalent to {likes[0]['like']['like']} for vehicle {summary['vehicle']} "
               "(alpha, beta, gamma), against the recordings again:")
    header = ["cycle", "alpha dev %", "beta dev %", "gamma dev %", "mean km/h", "RPA m/s^2", "TV", "Hellinger",
              "solver", "file"]
    rows = []
    for r in likes:
        like = r["like"]
        dev = like["deviations_pct"]
        g = like["representativeness"]["generated"]
        s = like["representativeness"]["sapd"]
        rows.append([r["name"], f"{dev.get('alpha', 0):+.3f}", f"{dev.get('beta', 0):+.3f}",
                     f"{dev.get('gamma', 0):+.3f}", f"{g['mean_speed_kmh']:.1f}", f"{g['rpa_mps2']:.3f}",
                     f"{s['total_variation']:.3f}", f"{s['hellinger']:.3f}",
                     f"{like['solver']['iterations']} it, {like['solver']['solve_s']:.1f} s", r["path"]])
    click.echo(format_table(header, rows, align="lrrrrrrrrl"))
