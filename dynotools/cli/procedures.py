"""Commands on test procedures: ``wltc``."""

from __future__ import annotations

from pathlib import Path

import click

from ..cycle import save_cycle
from ..fileio import check_distinct_paths
from ..procedures import GTR15_TEXT, wltc_for_vehicle
from ..vehicle import load_vehicle
from .app import echo_json, json_option, main


@main.command("wltc")
@click.option("--vehicle", "-V", "vehicle_spec", required=True, metavar="NAME|FILE",
              help="Vehicle TOML (or built-in name) with rated_power_kw, unladen_mass_kg (mass in running "
                   "order minus 75 kg), v_max_kmh, the test mass mass_kg and its road load.")
@click.option("-o", "--output", "out_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
              metavar="FILE.csv", help="Write the cycle to drive here (CSV time_s,speed_kmh).")
@json_option()
def wltc_command(vehicle_spec, out_path, as_json):
    """The WLTC the vehicle must drive (UN GTR No. 15, Amendment 5, Annex 1).

    The class from the power-to-mass ratio and v_max (§2), the downscaled cycle with f_dsc from the
    required power at the class's specified second (§8.2, §8.3), and the capped-speed cycle with its
    distance compensation if v_max is below the cycle's maximum (§9). Prints the class, PMR, r_max,
    f_dsc, v_cap, the seconds downscaling changed and the phases.
    """
    if out_path is not None:
        check_distinct_paths(inputs={"--vehicle": vehicle_spec}, outputs={"-o": out_path})
    vehicle = load_vehicle(vehicle_spec)
    result = wltc_for_vehicle(vehicle)
    if out_path is not None:
        save_cycle(result.cycle, out_path, speed_decimals=3)
    if as_json:
        report = result.to_dict()
        report["output"] = str(out_path) if out_path is not None else None
        echo_json(report)
        return
    for line in _summary_lines(result):
        click.echo(line)
    if out_path is not None:
        click.echo(f"wrote {out_path}: {result.cycle.n} samples at 1 s")


def _summary_lines(r) -> list:
    cap = (f"v_max {r.v_max_kmh:g} km/h is below the cycle's maximum: capped at v_cap = {r.v_cap_kmh:g} km/h, "
           f"added " + ", ".join(f"{n} s to {name}" for name, n in r.added_samples.items())
           if r.v_cap_kmh is not None else f"v_max {r.v_max_kmh:g} km/h is at or above the cycle's maximum: not capped")
    dsc = (f"f_dsc = {r.f_dsc:.3f}: downscaled, {len(r.changed_seconds)} seconds changed "
           f"({r.changed_seconds[0]}..{r.changed_seconds[-1]} s)" if r.downscaled and r.changed_seconds else
           f"f_dsc = {r.f_dsc:.3f}: " + ("downscaled, no second changed at 0.1 km/h" if r.downscaled
                                         else "not applied (applied only above 0.010)"))
    return [
        f"vehicle: {r.vehicle}   ({GTR15_TEXT})",
        f"class {r.wltc_class}: PMR {r.pmr_w_per_kg:.2f} W/kg, v_max {r.v_max_kmh:g} km/h -> {r.base_cycle}",
        f"downscaling: P_req {r.p_req_w / 1000.0:.2f} kW, r_max {r.r_max:.4f}, {dsc}",
        f"capped speed: {cap}",
        "phases: " + ", ".join(f"{name} {start}-{end} s" for name, start, end in r.phases),
        f"duration {r.cycle.duration_s:g} s, distance {r.distance_m / 1000.0:.4f} km "
        f"(base cycle {r.base_distance_m / 1000.0:.4f} km)",
    ]


@main.group("procedure")
def procedure_group():
    """Test procedures: cycles, phases of cycles and soaks in the order a lab drives them (`replay
    PROCEDURE` runs one). Shipped: ftp75_lab (40 CFR 86.137), wltp_class3b (UN GTR No. 15, Annex 6)."""


@procedure_group.command("show")
@click.argument("procedure", metavar="FILE|NAME")
@json_option()
def procedure_show_command(procedure, as_json):
    """The steps of a procedure (a TOML file or a shipped name): each drive's cycle, phases, duration,
    distance and place in the drive trace, each soak's duration, run mode and limits; the totals.

    A bad file exits 2 with one line naming the file, the key and what is wrong. The durations are
    the procedure's; `replay --speedup` divides drives and soaks alike.
    """
    from ..procedures.sequence import load_procedure

    proc = load_procedure(procedure)
    if as_json:
        echo_json(proc.as_dict())
        return
    for line in _procedure_lines(proc):
        click.echo(line)


def _procedure_lines(proc) -> list:
    lines = [f"procedure {proc.name}: {proc.source}"]
    lines += [f"  {text}" for text in (proc.description, f"rule: {proc.rule}" if proc.rule else "") if text]
    for step in proc.steps:
        if step.kind == "soak":
            limits = "" if step.min_s is None and step.max_s is None else (
                f", limits {_opt(step.min_s)}..{_opt(step.max_s)} s")
            lines.append(f"  {step.index}. soak  {step.name!r}: {step.duration_s:g} s ({_hms(step.duration_s)}), "
                         f"setpoint 0 km/h, run mode {step.run_mode}{limits}")
        else:
            d = step.as_dict()
            part = "phases " + "+".join(step.phases) if step.phases else "whole cycle" + (
                f" ({', '.join(step.cycle_phases)})" if step.cycle_phases else "")
            lines.append(f"  {step.index}. drive {step.name!r}: {d['cycle']}, {part}, "
                         f"{step.duration_s:g} s, {d['distance_m'] / 1000.0:.3f} km, max {d['max_speed_kmh']:.1f} km/h, "
                         f"drive trace {step.trace_start_s:g}-{step.trace_end_s:g} s")
        if step.note:
            lines.append(f"       {step.note}")
    total = proc.drive_s + proc.soak_s
    lines.append(f"  total {total:g} s ({_hms(total)}): driving {proc.drive_s:g} s, soaking {proc.soak_s:g} s")
    return lines


def _opt(value) -> str:
    return "-" if value is None else f"{value:g}"


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
