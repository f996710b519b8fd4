"""``dynotools transform``: make an equivalent cycle (thin layer over :mod:`dynotools.transform`)."""

from __future__ import annotations

import json
import math
import re
import sys

import click

from ..cycle import KMH_PER_MPS, load_cycle
from ..errors import InputError
from ..fileio import atomic_write, check_distinct_paths, check_writable
from ..measures import compute_measures
from ..rde import BINS as RDE_BINS
from ..transform import transform
from ..transform.distance import DISTANCE_RANGE_M
from ..transform.problem import MAX_MODE_MARGIN_MPS, MODE_MARGIN_MPS, REQUIREMENT_RANGE, V_MAX_RANGE_KMH
from ..transform.rde_targets import summary_lines as rde_summary_lines
from ..transform.segments import load_segment
from ..vehicle import load_vehicle
from .app import _finite, echo_json, format_table, json_option, main, vehicle_option
from .cyclefiles import cycle_file_options

#: solves shorter than this show no progress lines
PROGRESS_AFTER_S = 1.0
#: at most one progress line per this interval
PROGRESS_EVERY_S = 0.5


#: option -> (the library's name of the requirement, factor from the option's unit to SI)
_OPTION_REQUIREMENTS = {
    "alpha": ("alpha target (m^2/s^2)", 1.0), "beta": ("beta target", 1.0), "gamma": ("gamma target (m/s^2)", 1.0),
    "p_avg_kw": ("P_avg target (W)", 1e3), "p_max_kw": ("P_max bound (W)", 1e3),
    "e_recup_mj": ("E_recup target (J)", 1e6), "decel_max": ("maximum deceleration (m/s^2)", 1.0),
    "proximity_weight": ("proximity weight", 1.0),
}


def _check_options(**values) -> None:
    """Refuse a non-finite, non-positive, too small or too large option before any work, naming the flag.

    The ranges are the library's (:data:`dynotools.transform.problem.REQUIREMENT_RANGE`,
    :data:`~dynotools.transform.problem.V_MAX_RANGE_KMH`), in the option's unit.
    """
    for key, value in values.items():
        if value is None:
            continue
        option = "--" + key.replace("_", "-")
        zero_ok = key == "proximity_weight"
        if not (math.isfinite(value) and (value > 0 or (zero_ok and value == 0))):
            raise InputError(f"{option} must be a finite number {'>= 0' if zero_ok else '> 0'}, got {value:g}")
        if key in _OPTION_REQUIREMENTS:
            name, factor = _OPTION_REQUIREMENTS[key]
            low, high = (bound / factor for bound in REQUIREMENT_RANGE[name])
        elif key == "v_max_kmh":
            low, high = V_MAX_RANGE_KMH
        elif key == "mode_margin_kmh":
            low, high = MODE_MARGIN_MPS * KMH_PER_MPS, MAX_MODE_MARGIN_MPS * KMH_PER_MPS
        elif key == "distance_km":
            low, high = (bound / 1e3 for bound in DISTANCE_RANGE_M)
        else:
            continue
        if value > high or (value < low and not (zero_ok and value == 0)):
            span = f"at least {low:g}" if math.isinf(high) else f"in {low:g} .. {high:g}"
            raise InputError(f"{option} must be {span}, got {value:g}")


def _parse_insert(text: str):
    if "@" not in text:
        raise InputError(f"--insert {text}: expected SEGMENT@T_S, e.g. p1_70_120kmh@1071")
    spec, _, t_text = text.rpartition("@")
    try:
        t_s = float(t_text)
    except ValueError:
        raise InputError(f"--insert {text}: {t_text!r} is not a time in s") from None
    if not math.isfinite(t_s):
        raise InputError(f"--insert {text}: {t_text!r} is not a finite time in s")
    return load_segment(spec), t_s


def _parse_keep(text: str):
    match = re.fullmatch(r"\s*([-+0-9.eE]+)\s*:\s*([-+0-9.eE]+)\s*", text)
    if not match:
        raise InputError(f"--keep {text}: expected T0:T1 in s, e.g. 0:200")
    try:
        t0, t1 = float(match.group(1)), float(match.group(2))
    except ValueError:
        raise InputError(f"--keep {text}: expected T0:T1 in s, e.g. 0:200") from None
    if not (math.isfinite(t0) and math.isfinite(t1)):
        raise InputError(f"--keep {text}: the times must be finite numbers of s")
    return t0, t1


def _parse_bin_values(option: str, texts) -> dict:
    """{bin: value} from repeated BIN=VALUE options (the library checks the ranges)."""
    out = {}
    for text in texts:
        name, sep, value = text.partition("=")
        name = name.strip()
        try:
            number = float(value)
        except ValueError:
            number = None
        if not sep or name not in RDE_BINS or number is None or not math.isfinite(number):
            raise InputError(f"{option} {text}: expected BIN=VALUE with BIN one of {', '.join(RDE_BINS)}, "
                             "e.g. urban=15")
        if name in out:
            raise InputError(f"{option}: the {name} bin is given twice")
        out[name] = number
    return out or None


def _parse_change(text: str) -> float:
    match = re.fullmatch(r"\s*([+-]?\d+(?:\.\d*)?|[+-]?\.\d+)\s*%\s*", text)
    if not match:
        raise InputError(f"--e-recup-change {text}: expected a change in percent, e.g. +20%")
    factor = 1.0 + float(match.group(1)) / 100.0
    if factor <= 0:
        raise InputError(f"--e-recup-change {text}: E_recup must stay > 0")
    return factor


def _progress_printer(quiet: bool):
    if quiet:
        return None

    last = [None]

    def report(state):
        if state["elapsed_s"] < PROGRESS_AFTER_S:
            return
        if last[0] is not None and state["elapsed_s"] - last[0] < PROGRESS_EVERY_S:
            return
        last[0] = state["elapsed_s"]
        click.echo(f"  iteration {state['iteration']:4d}  constraint violation {state['constraint_violation']:.2e}  "
                   f"objective {state['objective']:.6e}  ({state['elapsed_s']:.1f} s)", err=True)

    return report


MEASURE_ROWS = (
    ("alpha", "alpha [m^2/s^2]", 1.0, "{:.4f}"),
    ("beta", "beta [-]", 1.0, "{:.5f}"),
    ("gamma", "gamma [m/s^2]", 1.0, "{:.5f}"),
    ("p_avg_w", "P_avg [kW]", 1e-3, "{:.4f}"),
    ("p_max_w", "P_max [kW]", 1e-3, "{:.3f}"),
    ("e_recup_j", "E_recup [MJ]", 1e-6, "{:.5f}"),
    ("distance_m", "distance [km]", 1e-3, "{:.3f}"),
)


def _summary(report: dict, out_path: str) -> str:
    original = report["measures"]["original"]
    achieved = report["measures"]["achieved"]
    targets = report["targets"]
    rows = []
    for key, label, scale, fmt in MEASURE_ROWS:
        target = targets.get(key)
        dev = report["deviations_pct"].get(key)
        target_text = "" if target is None else ("<= " if key == "p_max_w" else "") + fmt.format(target * scale)
        rows.append([label, fmt.format(original[key] * scale), target_text, fmt.format(achieved[key] * scale),
                     "" if dev is None or key == "p_max_w" else f"{dev:+.2e}"])
    lines = [format_table(["measure", "original", "target", "achieved", "deviation %"], rows), ""]
    sim = report["similarity"]
    if "distance_m" in targets:
        lines.append(f"distance held: {achieved['distance_m'] / 1000:.6f} km achieved, target "
                     f"{targets['distance_m'] / 1000:.6f} km ({report['deviations_pct']['distance_m']:+.2e} %)")
    lines.append(f"similarity: RMS speed error {sim['rmsse_kmh']:.2f} km/h, max |dv| {sim['max_abs_dv_kmh']:.2f} km/h, "
                 f"distance {sim['distance_change_pct']:+.2f} %, largest micro-trip peak change "
                 f"{sim['max_abs_peak_change_kmh']:.2f} km/h ({len(sim['micro_trips'])} micro-trips)")
    lines.extend(rde_summary_lines(report))
    grade = report.get("grade")
    if grade is not None:
        lines.append(f"grade: {grade['grade_min_pct']:+.2f} .. {grade['grade_max_pct']:+.2f} %, kept attached to time "
                     f"(sample k keeps its grade; docs/method.md): climb {grade['climb_original_m']:.1f} -> "
                     f"{grade['climb_m']:.1f} m, altitude change {grade['altitude_change_original_m']:+.1f} -> "
                     f"{grade['altitude_change_m']:+.1f} m over {grade['distance_original_m'] / 1000:.3f} -> "
                     f"{grade['distance_m'] / 1000:.3f} km")
    checks = report["checks"]
    lines.append("checks: " + ", ".join(f"{name} {'ok' if c['pass'] else 'FAILED'}" for name, c in checks.items()))
    solver = report["solver"]
    lines.append(f"solver: IPOPT {solver['status']}, {solver['iterations']} iterations, "
                 f"{solver['variables']} variables, build {solver['build_s']:.3f} s, solve {solver['solve_s']:.3f} s")
    lines.append(f"wrote {out_path}")
    return "\n".join(lines)


@main.command("transform")
@cycle_file_options
@click.argument("cycle_spec", metavar="CYCLE")
@vehicle_option()
@click.option("--like", "like_spec", metavar="CYCLE2",
              help="Take the targets alpha, beta, gamma from CYCLE2 (for the same vehicle).")
@click.option("--alpha", type=float, metavar="M2_S2", help="Target alpha in m^2/s^2 (eq. 10); default: the original's.")
@click.option("--beta", type=float, metavar="B", help="Target beta in (0, 1] (eq. 11); default: the original's.")
@click.option("--gamma", type=float, metavar="M_S2", help="Target gamma in m/s^2 (eq. 12); default: the original's.")
@click.option("--p-avg-kw", type=float, metavar="KW", help="Target mean tractive power P_avg in kW (eq. 13).")
@click.option("--p-max-kw", type=float, metavar="KW",
              help="Upper bound on the peak tractive power P_max in kW (eq. 14).")
@click.option("--e-recup-mj", type=float, metavar="MJ",
              help="Target recuperable braking energy E_recup in MJ (eq. 15).")
@click.option("--e-recup-change", metavar="+N%", help="Target E_recup as a change of the original's, e.g. +20%.")
@click.option("--insert", "insert_specs", multiple=True, metavar="SEGMENT@T_S",
              help="Put a speed segment (cycle CSV, or a name in cycles/segments/) at time T_S in s and fix it. "
                   "Repeatable.")
@click.option("--keep", "keep_specs", multiple=True, metavar="T0:T1",
              help="Keep the original's samples from T0 to T1 (s, inclusive) unchanged. Repeatable.")
@click.option("--decel-max", type=float, metavar="M_S2",
              help="Maximum deceleration in m/s^2 (default: none, as in the paper).")
@click.option("--v-max-kmh", type=float, metavar="KMH",
              help="Maximum speed in km/h (default: the vehicle's v_max, if any).")
@click.option("--objective", type=click.Choice(["similar", "paper"]), default="similar", show_default=True,
              help="'similar': jerk + proximity to the original (keeps the cycle recognisable); "
                   "'paper': the paper's pure jerk objective (eq. 29).")
@click.option("--proximity-weight", type=float, metavar="WEIGHT",
              help="Weight of the proximity term (objective 'similar'; default 0.1).")
@click.option("--mode-margin-kmh", type=float, metavar="KMH",
              help="Keep every moving sample this far from its mode boundary (the coasting speed), km/h "
                   "(default 0.0036). A larger margin, e.g. 0.5, keeps the modes and measures when the cycle "
                   "is driven with small speed errors.")
@click.option("--va-pos95-max", "va_pos95_specs", multiple=True, metavar="BIN=M2_S3",
              help="RDE: v*a_pos[95] of speed bin BIN (urban, rural, motorway) at most this, m^2/s^3. Repeatable.")
@click.option("--rpa-min", "rpa_specs", multiple=True, metavar="BIN=M_S2",
              help="RDE: relative positive acceleration of speed bin BIN at least this, m/s^2. Repeatable.")
@click.option("--rde-dynamics", type=click.Choice(["valid"]),
              help="'valid': the RDE trip-dynamics limits (EU 2016/646 Appendix 7a, as `measures` reports them) "
                   "in every speed bin the cycle has. Every sample keeps its speed bin.")
@click.option("--distance-km", type=float, metavar="KM",
              help="Hold the distance of the new cycle at KM km (an equality of the NLP).")
@click.option("--keep-distance", is_flag=True,
              help="Hold the distance of the new cycle at CYCLE's own (else it drifts with the targets).")
@click.option("--drivable", is_flag=True,
              help="Also bound the wheel force, power and brake force by the vehicle's limits (rated power, "
                   "max_tractive_force_n, max_brake_force_n; 5 % kept in reserve), so that `simulate` can "
                   "drive the result.")
@click.option("-o", "--output", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Write the transformed cycle here (CSV time_s,speed_kmh). Written only on success.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False),
              help="Write the JSON report (targets, measures, deviations, similarity, checks, solver).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False),
              help="Write a PNG: original vs transformed speed with the traction regions.")
@click.option("--quiet", "-q", is_flag=True, help="No progress and no summary (errors and warnings still).")
@json_option()
def transform_command(cycle_spec, vehicle_spec, like_spec, alpha, beta, gamma, p_avg_kw, p_max_kw, e_recup_mj,
                      e_recup_change, insert_specs, keep_specs, decel_max, v_max_kmh, objective, proximity_weight,
                      mode_margin_kmh, va_pos95_specs, rpa_specs, rde_dynamics, distance_km, keep_distance,
                      drivable, out_path, report_path, plot_path,
                      quiet, as_json):
    """Transform CYCLE into an equivalent cycle (Nyberg, Frisk, Nielsen, IEEE TVT 2017).

    The speeds change so that the chosen measures reach their targets while every sample keeps its
    operating mode (traction, coast, brake, idle), the vehicle's a_max(v) holds, idle samples stay idle
    and kept or inserted samples stay fixed. Measures not given stay the original's. The result is
    re-read from the file as written and checked with the same code as `dynotools measures`.

    \b
    Examples (the paper's problems P1-P3):
      dynotools transform nedc_1220 --insert p1_70_120kmh@1071 -o p1.csv --plot p1.png
      dynotools transform ftp75 --like nedc_1220 -o ftp75_as_nedc.csv
      dynotools transform nedc_1220 --e-recup-change +20% --p-max-kw 40 --p-avg-kw 4.0 -o p3.csv

    RDE trip dynamics (v*a_pos[95], RPA per speed bin) are bounded by rows that are sufficient for the
    percentile and the ratio, every sample keeping its speed bin (docs/method.md); the written file is
    checked with the code of `measures` and the report gives the achieved values per bin (`rde`).

    Exit codes: 0 success, 2 bad input, 3 infeasible requirement or solver failure (no file written).
    """
    if like_spec is not None and any(x is not None for x in (alpha, beta, gamma)):
        raise InputError("--like takes alpha, beta and gamma from CYCLE2: give either --like or --alpha/--beta/--gamma")
    if e_recup_mj is not None and e_recup_change is not None:
        raise InputError("give either --e-recup-mj or --e-recup-change, not both")
    if distance_km is not None and keep_distance:
        raise InputError("give either --distance-km or --keep-distance, not both")
    _check_options(alpha=alpha, beta=beta, gamma=gamma, p_avg_kw=p_avg_kw, p_max_kw=p_max_kw,
                   e_recup_mj=e_recup_mj, decel_max=decel_max, v_max_kmh=v_max_kmh,
                   mode_margin_kmh=mode_margin_kmh, proximity_weight=proximity_weight, distance_km=distance_km)
    check_distinct_paths(inputs=[("CYCLE", cycle_spec), ("--like", like_spec), ("--vehicle", vehicle_spec)]
                         + [("--insert", text.rpartition("@")[0]) for text in insert_specs],
                         outputs={"-o": out_path, "--report": report_path, "--plot": plot_path})
    for path in (out_path, report_path, plot_path):
        if path:
            check_writable(path)  # before the solve, not after it
    cycle = load_cycle(cycle_spec)
    vehicle = load_vehicle(vehicle_spec)
    like = load_cycle(like_spec) if like_spec is not None else None
    inserts = [_parse_insert(text) for text in insert_specs]
    keep = [_parse_keep(text) for text in keep_specs]
    va_pos95_max = _parse_bin_values("--va-pos95-max", va_pos95_specs)
    rpa_min = _parse_bin_values("--rpa-min", rpa_specs)
    e_recup_j = None if e_recup_mj is None else e_recup_mj * 1e6
    if e_recup_change is not None:
        e_recup_j = compute_measures(cycle, vehicle).e_recup_j * _parse_change(e_recup_change)
    result = transform(
        cycle, vehicle, alpha=alpha, beta=beta, gamma=gamma, like=like,
        p_avg_w=None if p_avg_kw is None else p_avg_kw * 1e3, p_max_w=None if p_max_kw is None else p_max_kw * 1e3,
        e_recup_j=e_recup_j, inserts=inserts, keep=keep, decel_max_mps2=decel_max,
        v_max_mps=None if v_max_kmh is None else v_max_kmh / KMH_PER_MPS, objective=objective,
        proximity_weight=proximity_weight, progress=_progress_printer(quiet),
        mode_margin_mps=None if mode_margin_kmh is None else mode_margin_kmh / KMH_PER_MPS,
        va_pos95_max_m2ps3=va_pos95_max, rpa_min_mps2=rpa_min, rde_valid=rde_dynamics == "valid",
        distance_m=None if distance_km is None else distance_km * 1e3, keep_distance=keep_distance,
        drivable=drivable)
    for warning in result.warnings:
        click.echo(f"dynotools: warning: {warning}", err=True)
    _write_outputs(result, out_path, report_path, plot_path)
    if as_json:
        echo_json(result.report)
    elif not quiet:
        click.echo(_summary(result.report, out_path))
    sys.stdout.flush()


def _write_outputs(result, out_path, report_path, plot_path) -> None:
    """The transformed cycle, and the report and figure if asked for, each written whole or not at all."""
    with atomic_write(out_path) as handle:
        handle.write(result.csv_text)
    if report_path:
        with atomic_write(report_path) as handle:
            json.dump(_finite(result.report), handle, indent=2)
            handle.write("\n")
    if plot_path:
        from ..plot import plot_transform, save_figure

        save_figure(plot_transform(result.original, result.cycle, result.modes, inserted=result.inserted_mask),
                    plot_path)
