"""Run-log commands: ``export``, ``compare``."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import InputError
from .app import echo_json, echo_report, json_option, main
from .cyclefiles import cycle_file_options


@main.command("export")
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "out_path", required=True, type=click.Path(dir_okay=False),
              help="The file to write; its suffix picks the format: .mf4, .csv, .blf, .asc, .trc, .log (candump).")
@click.option("--overwrite", is_flag=True, help="Replace an existing output file (default: refuse).")
@json_option()
def export_command(log, out_path, overwrite, as_json):
    """Export a replay's MCAP LOG to another format, picked by the output's suffix.

    \b
    .mf4   ASAM MDF 4.10 (asammdf): the physical channels with units (target and measured speed in km/h,
           speed error, force in N, accelerations, run mode, cycle time, ...) and the raw frames as CAN
           bus logging, with the log's DBC attached: asammdf's extract_bus_logging decodes them
    .blf .asc .trc .log   the raw frames in python-can's writers' layouts (.log: candump)
    .csv   the physical channels on one time base (time_s since the first sample), units in the names

    Every frame and every sample of the log is exported. The file is written under a temporary name
    and renamed when complete; an existing output is replaced only with --overwrite. The unfinished log
    of a killed replay (.NAME.*.mcap) is exported up to its last flushed chunk.
    """
    from ..runs.export import export_run

    report = export_run(log, out_path, overwrite=overwrite)
    if as_json:
        echo_json(report)
        return
    written = ", ".join(f"{n} {k}" for k, n in report["written"].items())
    click.echo(f"{report['output']}: {report['format']}, {written}, {report['bytes']} bytes")
    for note in report["notes"]:
        click.echo(f"  note: {note}")


@main.command("compare")
@cycle_file_options
@click.argument("log", metavar="LOG|RECORDING", type=click.Path(dir_okay=False))
@click.option("--target", "target_spec", default=None, metavar="CYCLE",
              help="Rate RECORDING, a run recorded by any system (.mf4, .blf/.asc/.trc/.log, .csv, .xlsx or "
                   ".mcap), against CYCLE (built-in name or cycle file).")
@click.option("--vehicle", "-V", "vehicle_spec", default=None, metavar="NAME|FILE",
              help="Vehicle for the ratings (default: the one recorded in an MCAP log, else paper).")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Write a PNG: target and measured speed, and their difference.")
@click.option("--profile", "profile_spec", default=None, metavar="NAME|FILE",
              help="Protocol profile: names the logged frames of an MCAP log (default: the profile the log "
                   "carries); decodes a CAN log with --target (default: dynotools).")
@click.option("--dbc", "dbc_path", type=click.Path(dir_okay=False), default=None,
              help="With --target and a CAN log: decode it with this DBC (the profile's message and signal "
                   "names, or any DBC with --measured-speed MESSAGE.SIGNAL).")
@click.option("--measured-speed", "measured_speed", default=None, metavar="NAME",
              help="With --target: the recording's measured speed: an MDF channel, a CSV/sheet column or a DBC "
                   "signal (MESSAGE.SIGNAL). Default: the only one in a speed unit, else the one named like a "
                   "measured speed; a CAN log: the profile's feedback speed.")
@json_option()
def compare_command(log, target_spec, vehicle_spec, plot_path, profile_spec, dbc_path, measured_speed, as_json):
    """Compare a replay's MCAP LOG with its target cycle, or rate a RECORDING with --target.

    Reports the same SAE J2951 ratings, tolerance bands and achieved measures as `simulate` (target:
    the cycle attached to the log; driven: the measured speed of the accepted feedback), the timing of
    the setpoint stream (period p50/p99/max, late frames, drift) and the rejected feedback frames.

    The log's topics are in SI units whatever the protocol profile of the run, so a log of any profile
    is compared the same way; the profile and DBC it carries name the logged frames.

    A log without any /dyno/setpoint or /dyno/feedback message, or without its target cycle, exits 2.
    The unfinished log of a killed replay (.NAME.*.mcap beside NAME.mcap) is read up to its last
    flushed chunk and compared over the part of the cycle it reached.

    With --target CYCLE, RECORDING is a run from any system, rated against CYCLE with the same drive
    quality report: an MDF4 file (a speed channel on its time base), a CAN log (BLF, ASC, TRC, candump;
    decoded with --profile or --dbc), a CSV or Excel sheet (time and speed columns, as for a cycle;
    --time-column and --sheet apply to it too, and --speed-column or --speed-channel when
    --measured-speed is not given) or an MCAP log. Its time is put on the cycle's by the
    cycle time it carries (a *cycle_time* channel or column, the setpoint frames' cycle time), else from
    its first sample in real time, and on the first movement when it starts more than 2 s earlier than
    the cycle; the report says which.
    """
    from ..runs.foreign import recording_format

    if target_spec is None:
        if recording_format(log) != "mcap":
            raise InputError(f"{log}: a recording from another system is rated against a cycle: give --target CYCLE")
        for name, value in (("--dbc", dbc_path), ("--measured-speed", measured_speed)):
            if value is not None:
                raise InputError(f"{name}: only with --target (an MCAP log carries its decoded feedback)")
        return _compare_log(log, vehicle_spec, plot_path, profile_spec, as_json)
    from ..runs.compare import compare_target_traces, format_target_comparison

    report, target, driven = compare_target_traces(target_spec, log, vehicle_spec, measured_speed,
                                                   profile=profile_spec, dbc=dbc_path)
    _plot(plot_path, target, driven, f"{Path(log).name}: target {target.name} and measured speed",
          report["drive_quality"])
    echo_report(report, format_target_comparison, as_json, [("plot", plot_path)])


def _plot(plot_path, target, driven, title, assessment):
    if not plot_path:
        return
    from ..plot import plot_replay_comparison, save_figure

    save_figure(plot_replay_comparison(target, driven, title=title, assessment=assessment), plot_path)


def _compare_log(log, vehicle_spec, plot_path, profile_spec, as_json):
    from ..runs import read_run
    from ..runs.compare import compare_run, format_comparison, run_traces

    run = read_run(log)
    report = compare_run(run, vehicle_spec, profile=profile_spec)
    if plot_path:
        target, driven, _ = run_traces(run)
        _plot(plot_path, target, driven, f"{Path(log).name}: target and measured speed", report["drive_quality"])
    echo_report(report, format_comparison, as_json, [("plot", plot_path)])
