"""The driver's aid on the command line: ``replay --driver-aid`` and ``dynotools driver-aid``."""

from __future__ import annotations

import functools
import math
import threading
from pathlib import Path

import click

from ..errors import InputError
from ..runs.targetview import DEFAULT_LOOK_AHEAD_S
from .app import json_option, main
from .cyclefiles import cycle_file_options

BAND_CHOICE = click.Choice(["wltp", "epa"])
BAND_HELP = "Tolerance band drawn: wltp (+-2 km/h, +-1 s, UN GTR 15) or epa (+-2 mph, +-1 s, 40 CFR 86.115-78)."
LOOK_AHEAD_HELP = "The page shows the target this far ahead of now, s of cycle time."


def _check_view(port, look_ahead_s, port_name):
    if not 0 <= port <= 65535:
        raise InputError(f"{port_name} must be a TCP port 0..65535 (0: any free port), got {port}")
    if not (math.isfinite(look_ahead_s) and 1.0 <= look_ahead_s <= 600.0):
        raise InputError(f"--look-ahead-s must be between 1 and 600 s, got {look_ahead_s:g}")


def _start_server(cycle, band, port, host, look_ahead_s, source, port_name):
    from ..driveraid import DriverAidServer

    try:
        server = DriverAidServer(cycle, rule=band, port=port, host=host, look_ahead_s=look_ahead_s, source=source)
    except InputError as err:
        raise InputError(f"{port_name} {port}: {err}") from None
    click.echo(f"driver's aid: open {server.url} on the driver's screen", err=True)
    return server


def driver_aid_options(func):
    """``--driver-aid``, ``--driver-aid-port``, ``--driver-aid-host``, ``--look-ahead-s``, ``--band`` for
    ``replay``; the command gets a ``driver_aid`` argument: a function of the target cycle that starts
    the driver's-aid server and returns it (a recorder sink), or None without ``--driver-aid``; and
    ``band`` and ``look_ahead_s``, which also shape the log's look-ahead and band topics."""

    @functools.wraps(func)
    def wrapper(*args, driver_aid, driver_aid_port, driver_aid_host, look_ahead_s, band, **kwargs):
        _check_view(driver_aid_port, look_ahead_s, "--driver-aid-port")

        def start(cycle):
            if not driver_aid:
                return None
            return _start_server(cycle, band, driver_aid_port, driver_aid_host, look_ahead_s, "replay",
                                 "--driver-aid-port")

        return func(*args, driver_aid=start, band=band, look_ahead_s=look_ahead_s, **kwargs)

    options = [
        click.option("--driver-aid", is_flag=True,
                     help="Serve the driver's aid during the run: a page for the driver's screen with the "
                          "target ahead, the tolerance band, the measured speed and the time left."),
        click.option("--driver-aid-port", type=int, default=8080, show_default=True,
                     help="Port of the driver's-aid page."),
        click.option("--driver-aid-host", default="127.0.0.1", show_default=True,
                     help="Address the driver's-aid page binds to (localhost only by default)."),
        click.option("--look-ahead-s", type=float, default=DEFAULT_LOOK_AHEAD_S, show_default=True,
                     help=LOOK_AHEAD_HELP + " Also the span of the log's /dyno/lookahead topic."),
        click.option("--band", type=BAND_CHOICE, default="wltp", show_default=True,
                     help=BAND_HELP + " Also the band of the log's /dyno/band and /dyno/lookahead topics."),
    ]
    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


@main.command("driver-aid")
@cycle_file_options
@click.argument("source")
@click.option("--speedup", type=float, default=1.0, show_default=True,
              help="Cycle seconds per real second of the rehearsal or the playback.")
@click.option("--port", type=int, default=8080, show_default=True, help="Port of the page (0: any free port).")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address the page binds to (localhost only by default).")
@click.option("--look-ahead-s", type=float, default=10.0, show_default=True, help=LOOK_AHEAD_HELP)
@click.option("--band", type=BAND_CHOICE, default="wltp", show_default=True, help=BAND_HELP)
@click.option("--start-delay-s", type=float, default=5.0, show_default=True,
              help="Wait this long before the trace starts (time to open the page), s.")
@click.option("--hold-s", type=float, default=10.0, show_default=True,
              help="Keep serving the page this long after the end, s.")
@json_option()
def driver_aid_command(source, speedup, port, host, look_ahead_s, band, start_delay_s, hold_s, as_json):
    """The driver's-aid page without a dyno.

    SOURCE a cycle (built-in name or CSV): the target is played at --speedup, for the driver to
    rehearse. SOURCE a replay's MCAP log: the run is played back as recorded (target, measured speed,
    excursions, its ending), --speedup times faster. Ctrl-C ends it.

    Example: dynotools driver-aid wltc_class3b --band wltp, then open http://127.0.0.1:8080/
    """
    from ..driveraid.playback import play_run, rehearse, run_target_cycle

    _check_view(port, look_ahead_s, "--port")
    for name, value in (("--speedup", speedup), ("--start-delay-s", start_delay_s), ("--hold-s", hold_s)):
        if not (math.isfinite(value) and value >= 0) or (name == "--speedup" and not 0 < value <= 1000):
            raise InputError(f"{name} must be a finite number >= 0{' (> 0, <= 1000)' if name == '--speedup' else ''}"
                             f", got {value:g}")
    if source.lower().endswith(".mcap"):
        if not Path(source).is_file():
            raise InputError(f"{source}: no such log file")
        from ..runs import read_run

        run = read_run(source)
        cycle, kind = run_target_cycle(run), "recorded run"

        def play(sink, stop):
            if play_run(run, sink, speedup=speedup, stop=stop) == "played":
                sink.finish("aborted", "the log ends before the run's end")   # kept if the log had its end
    else:
        from ..cycle import load_cycle

        cycle, kind = load_cycle(source), "rehearsal"

        def play(sink, stop):
            rehearse(cycle, sink, speedup=speedup, stop=stop)

    server = _start_server(cycle, band, port, host, look_ahead_s, kind, "--port")
    stop = threading.Event()
    try:
        if not stop.wait(start_delay_s):
            play(server, stop)
        stop.wait(hold_s)
    except KeyboardInterrupt:
        server.finish("aborted", "stopped (Ctrl-C)")
    finally:
        server.close()
    snapshot = server.state.snapshot()
    if as_json:
        from .app import echo_json

        echo_json({"source": source, "kind": kind, "url": server.url, "run_state": snapshot["run_state"],
                   "reason": snapshot["reason"], "cycle_time_s": snapshot["cycle_time_s"]})
    else:
        click.echo(f"driver's aid: {kind} of {cycle.name} ended ({snapshot['run_state']}"
                   f"{': ' + snapshot['reason'] if snapshot['reason'] else ''})")
