"""Commands on the driver+vehicle FMU: ``simulate``, ``fmu build``, ``fmu info``."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from ..cycle import load_cycle, save_cycle
from ..errors import InputError, NotFeasible
from ..fmu import COMMUNICATION_STEP_S
from ..vehicle import load_vehicle
from .app import echo_json, echo_report, format_table, json_option, main, vehicle_option
from .cyclefiles import cycle_file_options


def _progress_printer(label: str, quiet: bool):
    """A progress callback for stderr that starts once a run has taken more than a second.

    On a terminal one line is updated in place; otherwise a line is written every 10 %.
    """
    if quiet:
        return None, lambda: None
    started = time.perf_counter()
    tty = sys.stderr.isatty()
    state = {"shown": False, "last_decile": -1}

    def progress(fraction: float) -> None:
        if time.perf_counter() - started < 1.0:
            return
        if tty:
            state["shown"] = True
            click.echo(f"\r{label}: {fraction * 100:5.1f} %", err=True, nl=False)
            return
        decile = int(fraction * 10 + 1e-9)
        if decile > state["last_decile"]:
            state["last_decile"] = decile
            click.echo(f"{label}: {decile * 10:3d} %", err=True)

    def finish() -> None:
        if state["shown"]:
            click.echo("", err=True)

    return progress, finish


def check_step_option(cycle, step_s, option: str = "--step-s") -> None:
    """Refuse a --step-s that is not a finite number in (0, 1] s or gives too many steps for ``cycle``
    (:func:`dynotools.fmu.simulate.simulation_steps`), naming the option."""
    from ..fmu.simulate import simulation_steps

    try:
        simulation_steps(cycle.duration_s, step_s)
    except InputError as err:
        raise InputError(f"{option}: {err}") from None


def fmu_path_option(fmu, quiet: bool):
    """The --fmu file, or the DriverVehicle FMU (built into the cache on first use)."""
    if fmu is not None:
        return Path(fmu)
    from ..fmu.build import cached_fmu_path, default_fmu

    if not cached_fmu_path().is_file() and not quiet:
        click.echo("building the DriverVehicle FMU (first use) ...", err=True)
    return default_fmu()


@main.command("simulate")
@cycle_file_options
@click.argument("cycle_spec", metavar="CYCLE")
@vehicle_option()
@click.option("--fmu", "fmu", type=click.Path(dir_okay=False), default=None, metavar="FILE.fmu",
              help="FMI 2.0 or 3.0 Co-Simulation FMU to drive (default: the built-in DriverVehicle FMU).")
@click.option("--map", "variable_map", default=None, metavar="ROLE=NAME,...",
              help="FMU variable names for the roles v_ref (target speed, m/s), a_ref (target acceleration, "
                   "m/s^2), v (speed, m/s) and a, s, F_wheel, P_wheel, pedal_acc, pedal_brake; e.g. "
                   "--map v_ref=speed_set,v=speed.")
@click.option("--param", "params", multiple=True, metavar="NAME=VALUE",
              help="Set an FMU parameter (SI units, as in the FMU), e.g. --param driver_tau_s=0.8; repeatable. "
                   "Overrides the value from the vehicle.")
@click.option("--step-s", "step_s", type=float, default=COMMUNICATION_STEP_S, show_default=True,
              help="Communication step of the closed loop, s.")
@click.option("-o", "--output", "output", type=click.Path(dir_okay=False), default=None, metavar="FILE.csv",
              help="Write the driven speed trace (time_s,speed_kmh at the cycle's time step).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None, metavar="FILE.png",
              help="Write a figure: target vs driven speed, pedals and wheel power.")
@click.option("--check", is_flag=True,
              help="Exit with code 4 if the run is NOT FEASIBLE (tolerance bands, J2951 IWR and RMSSE).")
@click.option("--quiet", "-q", is_flag=True, help="No progress or build messages on stderr.")
@json_option()
def simulate_command(cycle_spec, vehicle_spec, fmu, variable_map, params, step_s, output, plot_path, check, quiet,
                     as_json):
    """Drive CYCLE with a driver+vehicle FMU in closed loop and report the drive quality.

    The driver (feed-forward of the target acceleration through the vehicle's road load and inertia,
    plus PI on the speed error) works the pedals of a longitudinal vehicle model with the vehicle's
    road load, mass, force, power and brake limits (all FMU parameters, set from --vehicle). The
    driven trace is rated against the target (SAE J2951, WLTP and EPA speed bands, achieved
    measures); a NOT FEASIBLE verdict says where, by how much, and which limit held the vehicle back.

    Any FMI 2.0 or 3.0 Co-Simulation FMU with a speed input and a speed output can stand in (--fmu, --map);
    vehicle parameters go to it where it has parameters of the same names.

    Exit codes: 0 done, 2 bad input, 4 NOT FEASIBLE (with --check), 6 the FMU could not be built,
    loaded or run.
    """
    from ..fmu.runtime import parse_parameters, parse_variable_map
    from ..fmu.simulate import assess_simulation, format_simulation_report, simulate_cycle

    from ..fileio import check_distinct_paths, check_writable

    check_distinct_paths(inputs={"CYCLE": cycle_spec, "--vehicle": vehicle_spec, "--fmu": fmu},
                         outputs={"-o": output, "--plot": plot_path})
    for path in (output, plot_path):
        if path:
            check_writable(path)  # before the run, not after it
    cycle = load_cycle(cycle_spec)
    check_step_option(cycle, step_s)
    vehicle = load_vehicle(vehicle_spec)
    mapping = parse_variable_map(variable_map)
    parameters = parse_parameters(params)
    fmu_path = fmu_path_option(fmu, quiet or as_json)
    progress, finish = _progress_printer(f"simulating {cycle.name}", quiet)
    try:
        result = simulate_cycle(cycle, vehicle, fmu_path=fmu_path, step_s=step_s, variable_map=mapping,
                                parameters=parameters, progress=progress)
    finally:
        finish()
    report = assess_simulation(result, vehicle)
    if output:
        save_cycle(result.driven, output)
        report["output"] = str(output)
    if plot_path:
        from ..plot import plot_simulation, save_figure

        save_figure(plot_simulation(result.target, result.time_s, result.outputs,
                                    max_power_w=result.parameters.get("max_power_w"),
                                    title=f"{cycle.name} driven by {vehicle.name} ({result.fmu_name})",
                                    assessment=report), plot_path)
        report["plot"] = str(plot_path)
    echo_report(report, format_simulation_report, as_json, [("driven trace", output), ("figure", plot_path)])
    if check and not report["verdict"]["feasible"]:
        reasons = report["verdict"]["reasons"]
        limit_reasons = report["verdict"].get("limit_reasons") or []
        first = limit_reasons[0] if limit_reasons else reasons[0]
        raise NotFeasible(f"{cycle.name} is NOT FEASIBLE for {vehicle.name}: {first}"
                          + (f" (+{len(reasons) - 1} more reason(s))" if len(reasons) > 1 else ""))


@main.group("fmu")
def fmu_group():
    """Build and inspect FMUs (the driver+vehicle FMU and any FMI 2.0 or 3.0 Co-Simulation FMU)."""


@fmu_group.command("build")
@click.option("--out", "out", type=click.Path(dir_okay=False), default=None, metavar="PATH.fmu",
              help="Where to write the FMU (default: the user cache, reused by `simulate`).")
@click.option("--fmi-version", "fmi_version", type=click.Choice(["2", "3"]), default="2", show_default=True,
              help="FMI version of the FMU: 2 (FMI 2.0) or 3 (FMI 3.0), both Co-Simulation, from the same C model.")
@json_option()
def fmu_build_command(out, fmi_version, as_json):
    """Compile the DriverVehicle FMU (FMI 2.0 or 3.0 Co-Simulation) with gcc and zip it.

    The .fmu holds modelDescription.xml, the binary (binaries/linux64/ for FMI 2.0,
    binaries/x86_64-linux/ for FMI 3.0), sources/ (so it can be compiled for another platform) and
    documentation/ (index.html: the model, its equations and variables; a reference result on
    ECE 15). Exit code 6 if gcc is missing or the compile fails.
    """
    from ..fmu.build import build_fmu, source_hash

    started = time.perf_counter()
    path = build_fmu(out, fmi_version=fmi_version)
    info = {"fmu": str(path), "fmi_version": f"{fmi_version}.0", "source_hash": source_hash(fmi_version=fmi_version),
            "build_s": time.perf_counter() - started, "size_bytes": path.stat().st_size}
    if as_json:
        echo_json(info)
    else:
        click.echo(f"built {path} (FMI {fmi_version}.0, {info['size_bytes']} bytes, {info['build_s']:.2f} s)")


@fmu_group.command("info")
@click.argument("fmu", required=False, type=click.Path(dir_okay=False), metavar="[FILE.fmu]")
@json_option()
def fmu_info_command(fmu, as_json):
    """List the variables of an FMU (default: the DriverVehicle FMU): causality, unit, start value."""
    from ..fmu.runtime import read_fmu

    path = fmu_path_option(fmu, as_json)
    info = read_fmu(path)
    md = info.model_description
    rows = [(v.name, v.causality, v.variability, v.unit or (v.declaredType.unit if v.declaredType else "") or "",
             "" if v.start is None else v.start, v.description or "")
            for v in md.modelVariables]
    if as_json:
        echo_json({"fmu": str(path), "model": md.modelName, "fmi_version": md.fmiVersion,
                   "co_simulation": md.coSimulation is not None,
                   "variables": [dict(zip(("name", "causality", "variability", "unit", "start", "description"), r))
                                 for r in rows]})
        return
    click.echo(f"{path}: {md.modelName}, FMI {md.fmiVersion} Co-Simulation")
    click.echo(format_table(("name", "causality", "variability", "unit", "start", "description"), rows,
                            align="llllrl"))
