"""Dyno commands: ``replay``, ``dyno-sim``, ``compare``, ``demo``."""

from __future__ import annotations

import contextlib
import functools
import shutil
import signal
import math
import sys
import threading
from pathlib import Path

import click

from ..errors import InputError, ReplayAborted
from ..units import KMH_PER_MPS
from .app import echo_json, json_option, main
from .cyclefiles import cycle_file_options
from .driveraid import driver_aid_options

BUS_HELP = ("python-can interface: socketcan, virtual (one process), udp_multicast (several processes, no "
            "kernel CAN needed), pcan, kvaser, vector, ... Default: python-can's configuration (~/.canrc, "
            "can.ini, CAN_INTERFACE), else socketcan.")


def _parse_bus_kwargs(items) -> dict:
    """``KEY=VALUE`` strings as keyword arguments of the interface (ints, floats, true/false, else text)."""
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip().isidentifier():
            raise InputError(f"--bus-kwargs {item!r}: expected KEY=VALUE, e.g. --bus-kwargs receive_own_messages=false")
        low = text.strip().lower()
        if low in ("true", "false"):
            value = low == "true"
        else:
            try:
                value = int(text, 0)
            except ValueError:
                try:
                    value = float(text)
                except ValueError:
                    value = text
        out[key.strip()] = value
    return out


def _bus_options(func):
    """-i/-c/-b/--fd/--data-bitrate/--bus-kwargs, as python-can's own tools have them; the command gets
    one ``bus`` argument: the resolved python-can configuration (dict)."""

    @functools.wraps(func)
    def wrapper(*args, interface, channel, bitrate, fd, data_bitrate, bus_kwargs, **kwargs):
        from ..can.bus import bus_config

        for name, value in (("--bitrate", bitrate), ("--data-bitrate", data_bitrate)):
            if value is not None and not 0 < value <= 20_000_000:
                raise InputError(f"{name} must be a bit rate in bit/s (> 0 and <= 20000000), got {value}")
        try:
            config = bus_config(interface, channel, bitrate=bitrate, fd=True if fd else None,
                                data_bitrate=data_bitrate, **_parse_bus_kwargs(bus_kwargs))
        except InputError as err:
            text = str(err)
            raise InputError(f"--{text}" if text.startswith("interface ") else f"--bus-kwargs: {text}") from None
        return func(*args, bus=config, **kwargs)

    options = [
        click.option("--interface", "-i", default=None, help=BUS_HELP),
        click.option("--channel", "-c", default=None,
                     help="Bus channel: vcan0/can0 for socketcan (default vcan0), any name for virtual, a "
                          "multicast group such as 239.74.163.2 for udp_multicast, PCAN_USBBUS1 for pcan, ..."),
        click.option("--bitrate", "-b", type=int, default=None, help="Nominal bit rate, bit/s (e.g. 500000)."),
        click.option("--fd", is_flag=True, default=False, help="Open the bus for CAN FD."),
        click.option("--data-bitrate", type=int, default=None, help="CAN FD data-phase bit rate, bit/s."),
        click.option("--bus-kwargs", "bus_kwargs", multiple=True, metavar="KEY=VALUE",
                     help="Further keyword argument of the python-can interface (repeatable), e.g. "
                          "--bus-kwargs receive_own_messages=false."),
    ]
    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper


def _profile_options(func):
    func = click.option("--dbc", "dbc_path", type=click.Path(dir_okay=False), default=None,
                        help="Use this DBC instead of the profile's own (same message and signal names; other "
                             "ids, scalings or ranges).")(func)
    func = click.option("--profile", "profile_spec", default=None, metavar="NAME|FILE",
                        help="Protocol profile: a shipped name (dynotools, vendor_example) or a TOML file that "
                             "maps the setpoint and feedback roles onto your dyno's DBC (README: \"Your "
                             "dyno\"). Default: dynotools.")(func)
    return func


def _load_protocol(profile_spec, dbc_path):
    from ..can.profile import load_profile

    return load_profile(profile_spec, dbc=dbc_path)


#: upper bounds of the replay and dyno-sim options: beyond them a value is a typo or unsafe on a real dyno
OPTION_LIMITS = {
    "--rate-hz": 10_000.0,             # Hz
    "--speedup": 1000.0,               # cycle s per real s
    "--feedback-timeout-s": 10.0,      # s: a longer watchdog is no watchdog
    "--ramp-decel": 4.0,               # m/s^2: the steepest ramp-down (FASTEST_RAMP_DECEL_MPS2)
    "--connect-timeout-s": 600.0,      # s
    "--sim-step-s": 1.0,               # s
    "--feedback-period-s": 1.0,        # s
}
#: interfaces that are simulations: --speedup other than 1 is expected there, and only there
SIMULATED_INTERFACES = ("virtual", "udp_multicast")


def _positive(name, value):
    """A finite value > 0 and at most the option's limit in :data:`OPTION_LIMITS`."""
    limit = OPTION_LIMITS.get(name, float("inf"))
    if not (math.isfinite(value) and 0 < value <= limit):
        bound = f" and <= {limit:g}" if math.isfinite(limit) else ""
        raise InputError(f"{name} must be a finite number > 0{bound}, got {value:g}")


def _non_negative(name, value):
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise InputError(f"{name} must be a finite number >= 0, got {value:g}")


def _warn_speedup(bus, speedup):
    """Warn when a sped-up replay goes to what may be a real dyno (not a simulated bus, not a vcan)."""
    interface, channel = bus["interface"], bus.get("channel")
    simulated = interface in SIMULATED_INTERFACES or (interface == "socketcan" and str(channel).startswith("vcan"))
    if speedup != 1.0 and not simulated:
        click.echo(f"dynotools: warning: --speedup {speedup:g} on {interface}: a real dyno follows the setpoints "
                   f"{speedup:g} times faster than the cycle (accelerations x {speedup ** 2:g})", err=True)


def _fraction(name, value):
    if not (0.0 <= value <= 1.0):
        raise InputError(f"{name} must be between 0 and 1, got {value:g}")


class _Progress:
    """A one-line progress display on stderr (only on a terminal), refreshed 4 times a second."""

    def __init__(self, state, enabled: bool):
        self.state = state
        self.enabled = enabled and sys.stderr.isatty()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="progress", daemon=True)

    def __enter__(self):
        if self.enabled:
            self._thread.start()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self._stop.set()
            self._thread.join()
            self._draw()
            sys.stderr.write("\n")
            sys.stderr.flush()

    def _run(self):
        while not self._stop.wait(0.25):
            self._draw()

    def _draw(self):
        s = self.state
        width = max(10, min(40, shutil.get_terminal_size((80, 20)).columns - 70))
        frac = min(1.0, s.cycle_time_s / s.duration_s) if s.duration_s else 0.0
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        err = "   n/a" if s.speed_error_kmh != s.speed_error_kmh else f"{s.speed_error_kmh:+6.2f}"
        remaining = max(0.0, s.duration_s - s.cycle_time_s)
        line = (f"\r[{bar}] {s.phase:<9} {_mmss(s.cycle_time_s)} elapsed, {_mmss(remaining)} left  "
                f"target {s.target_speed_mps * KMH_PER_MPS:6.1f} km/h  error {err} km/h  "
                f"rejected {s.feedback_rejected}")
        sys.stderr.write(line)
        sys.stderr.flush()


def _mmss(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 60:02d}:{seconds % 60:02d}"


def _summary_text(summary: dict) -> str:
    t = summary["timing"]

    def ms(v):
        return "n/a" if v is None else f"{v:.3f}"

    lines = [
        f"replay {summary['outcome']}: {summary['reason']}",
        f"  cycle time reached {summary['cycle_time_reached_s']:.1f} of {summary['cycle_duration_s']:g} s "
        f"(speedup {summary['speedup']:g})",
        f"  setpoints sent {summary['frames_sent']} at {summary['rate_hz']:g} Hz: period p50 "
        f"{ms(t.get('period_p50_ms'))} ms, p99 {ms(t.get('period_p99_ms'))} ms, max {ms(t.get('period_max_ms'))} ms, "
        f"late {t.get('late_frames', 0)}, skipped {t.get('skipped_frames', 0)}, drift {ms(t.get('drift_end_ms'))} ms",
        f"  feedback accepted {summary['feedback_accepted']}, rejected {summary['feedback_rejected_total']}"
        + (f" ({', '.join(f'{k} {v}' for k, v in summary['feedback_rejected'].items())})"
           if summary["feedback_rejected"] else ""),
    ]
    if summary.get("foreign_frames"):
        lines.append(f"  frames on other ids (ignored): {summary['foreign_frames']}")
    if summary.get("send_errors"):
        lines.append(f"  setpoint frames not sent: {summary['send_errors']} ({summary.get('bus_error')})")
    if summary.get("speed_error_rms_kmh") is not None:
        lines.append(f"  speed error (measured - target): rms {summary['speed_error_rms_kmh']:.2f} km/h, "
                     f"max {summary['speed_error_max_kmh']:.2f} km/h")
    if summary.get("ramp_down_s") is not None:
        lines.append(f"  ramp-down took {summary['ramp_down_s']:.2f} s")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------ replay

def _supervision_options(func):
    from ..can.supervision import SupervisionLimits

    d = SupervisionLimits()
    options = [
        click.option("--abort-speed-error-kmh", type=float, default=d.speed_error_kmh, show_default=True,
                     help="Ramp down and exit 5 when measured and target speed differ by more than this, km/h, "
                          "for longer than --abort-after-s: five times the WLTP/EPA trace tolerance (2 km/h, "
                          "2 mph), so a trace driven within its bands never trips it, while a dyno or vehicle "
                          "that no longer follows is stopped."),
        click.option("--abort-after-s", type=float, default=d.speed_error_after_s, show_default=True,
                     help="How long the speed error may exceed --abort-speed-error-kmh, s of real time (longer "
                          "than a gear change or a short excursion takes)."),
        click.option("--overspeed-margin-kmh", type=float, default=d.overspeed_margin_kmh, show_default=True,
                     help="Ramp down and exit 5 when the measured speed exceeds the cycle's maximum by more than "
                          "this, km/h (two feedback frames in a row)."),
        click.option("--abort-reject-share", type=float, default=d.reject_share, show_default=True,
                     help="Ramp down and exit 5 when more than this share of the feedback frames of the last "
                          "second fail their checks (checksum, counter, length; at least 10 frames)."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


@main.command("replay")
@cycle_file_options
@click.argument("cycle", metavar="CYCLE|PROCEDURE")
@_bus_options
@_profile_options
@click.option("--rate-hz", type=float, default=None,
              help="Setpoint rate, Hz. Default: the profile's setpoint period (dynotools: 100 Hz).")
@click.option("--speedup", type=float, default=1.0, show_default=True,
              help="Cycle seconds per real second (the dyno or dyno-sim must use the same). A procedure's "
                   "soaks scale too: a 600 s soak at --speedup 10 lasts 60 s.")
@click.option("--log", "log_path", type=click.Path(dir_okay=False), multiple=True,
              help="Write the run to this file, the format picked by its suffix: .mcap (setpoints, feedback, "
                   "frames, events; crash-safe), .mf4, .csv, .blf, .asc, .trc, .log (candump). Repeat for several.")
@click.option("--overwrite", is_flag=True, help="Replace existing --log files (default: refuse).")
@click.option("--feedback-timeout-s", type=float, default=0.2, show_default=True,
              help="Ramp down and stop (exit 5) when no valid feedback frame arrives for this long, s.")
@click.option("--ramp-decel", "ramp_decel_mps2", type=float, default=1.5, show_default=True,
              help="Deceleration of a ramp-down (abort, Ctrl-C, end above 0 km/h), m/s^2, 0.5..4 (a ramp "
                   "from 200 km/h ends within two minutes). A second Ctrl-C during a ramp-down makes it "
                   "4 m/s^2, a third stops at once (run mode STOP).")
@click.option("--connect-timeout-s", type=float, default=5.0, show_default=True,
              help="Wait this long for the dyno's first valid feedback before the cycle starts, s.")
@_supervision_options
@click.option("--vehicle", "-V", "vehicle_spec", default=None, metavar="NAME|FILE",
              help="Vehicle on the dyno, recorded in the log for `compare` (not sent on the bus).")
@click.option("--live", is_flag=True, help="Also stream the topics to Foxglove (WebSocket) during the run.")
@click.option("--live-port", type=int, default=8765, show_default=True, help="Port of the live view.")
@click.option("--live-host", default="127.0.0.1", show_default=True,
              help="Address the live view binds to (localhost only by default).")
@driver_aid_options
@click.option("--no-progress", is_flag=True, help="No progress line on stderr.")
@click.option("--realtime", is_flag=True,
              help="Run the sending thread at SCHED_FIFO priority (or nice -10) if the system permits it; "
                   "the log says what was granted.")
@click.option("--sender", type=click.Choice(["python", "bcm"]), default="python", show_default=True,
              help="Who puts the setpoint frames on the bus: python (this process, at each slot) or bcm (the "
                   "Linux kernel's broadcast manager, from a table refreshed ahead of time, so the timing does "
                   "not depend on this process being scheduled; socketcan only). With bcm, a replay held up "
                   "for longer than 0.5 s makes the stream go stale (repeated alive counter, then silence).")
@json_option()
def replay_command(cycle, bus, profile_spec, dbc_path, rate_hz, speedup, log_path, overwrite, feedback_timeout_s,
                   ramp_decel_mps2, connect_timeout_s, abort_speed_error_kmh, abort_after_s, overspeed_margin_kmh,
                   abort_reject_share, vehicle_spec, live, live_port, live_host, driver_aid, band, look_ahead_s,
                   no_progress, realtime, sender, as_json):
    """Replay CYCLE, or the steps of a PROCEDURE, to a dyno over CAN.

    Sends the profile's setpoint message (target speed and acceleration interpolated from the cycle,
    cycle time, run mode, alive counter, checksum) at --rate-hz on an absolute schedule, starting once
    the dyno's first valid feedback arrives. Watches the feedback: frames with a bad checksum or counter
    are rejected and counted; no valid frame for --feedback-timeout-s ramps the target down to 0 km/h
    at --ramp-decel and exits 5, and so do a dyno fault, a speed error beyond --abort-speed-error-kmh
    for --abort-after-s, an overspeed, another controller's frames on the setpoint id, feedback that
    keeps failing its checks or comes from two senders, and a bus whose send still fails after 3
    retries. A log that cannot be written (disk full) ramps down and exits 8. Ctrl-C (SIGINT) and
    SIGTERM ramp down the same way and exit 130/143. Frames on other ids are ignored (counted as
    foreign). Excursions out of the WLTP/EPA bands are recorded, not aborted: `compare` rates them.

    Each --log file is written as a hidden .NAME.*.SUFFIX beside it and renamed when the run ends; if
    the process is killed, that file stays: an MCAP one is read by `compare` and `export` (all but at
    most the last second); README.md says what the other formats keep. An existing --log is never
    replaced without --overwrite.

    Example with the simulated dyno over SocketCAN (two terminals):

        dynotools dyno-sim -i socketcan -c vcan0

        dynotools replay nedc -i socketcan -c vcan0 --log run.mcap

    With your dyno's DBC: dynotools replay wltc_class3b -i pcan -c PCAN_USBBUS1 -b 500000 --profile my_dyno.toml

    A PROCEDURE (a .toml file, or a shipped one: ftp75_lab, wltp_class3b; see `dynotools procedure
    show`) is driven step by step in one run and one log: each drive as above (the setpoints carry the
    procedure's drive trace as cycle time), each soak at setpoint 0 km/h in its run mode (standby: key
    off; or stop) for its duration, divided by --speedup, with the feedback still watched. The steps
    and the phases of each drive start and end as events on /procedure/events; `compare` rates each
    drive. A soak in run mode stop ends a `dyno-sim --once`.
    """
    from ..can import open_bus, ramp_down_on_signals
    from ..can.live import LiveView
    from ..can.replay import ReplayState, StopRequest
    from ..can.session import replay_cycle

    options = _replay_options(bus, rate_hz, speedup, feedback_timeout_s, ramp_decel_mps2, connect_timeout_s,
                              abort_speed_error_kmh, abort_after_s, overspeed_margin_kmh, abort_reject_share,
                              realtime, sender, band, look_ahead_s)
    procedure, target, protocol = _replay_inputs(cycle, vehicle_spec, profile_spec, dbc_path, log_path, overwrite)
    aid = driver_aid(target)   # serving before the bus opens: a port in use fails now
    can_bus = open_bus(**bus)
    state, stop = ReplayState(), StopRequest()
    view = None
    result, failure = None, None
    try:
        if live:
            view = LiveView(port=live_port, host=live_host)
            click.echo(f"live view: open {view.url} in Foxglove", err=True)
        with ramp_down_on_signals(stop), _Progress(state, not no_progress and not as_json):
            try:
                result = replay_cycle(can_bus, protocol, target, options, log_path=log_path,
                                      vehicle_name=vehicle_spec, live=view, stop=stop, state=state,
                                      extra_metadata={"interface": bus["interface"], "channel": bus.get("channel"),
                                                      "bus": {k: str(v) for k, v in bus.items()}},
                                      overwrite=overwrite, sinks=[aid], procedure=procedure)
            except ReplayAborted as err:
                failure = err
                result = getattr(err, "result", None)
    finally:
        if view is not None:
            view.close()
        if aid is not None:
            aid.end_run(result, failure)
        can_bus.shutdown()
    _print_replay_result(result, log_path, as_json)
    if failure is not None:
        raise failure


def _replay_inputs(cycle, vehicle_spec, profile_spec, dbc_path, log_paths, overwrite):
    """(procedure or None, target cycle, protocol) of a replay, every input checked before the bus opens:
    the cycle or procedure, the vehicle, the protocol and the cycle's fit to it, the logs' suffixes and
    names."""
    from ..can.session import check_cycle_fits
    from ..cycle import load_cycle
    from ..procedures.sequence import load_procedure
    from ..resources import is_procedure_spec
    from ..runs.writers import writer_for
    from ..vehicle import load_vehicle

    procedure = load_procedure(cycle) if is_procedure_spec(cycle) else None
    target = procedure.drive_trace() if procedure is not None else load_cycle(cycle)
    if vehicle_spec:
        load_vehicle(vehicle_spec)  # fail now, not after the run
    protocol = _load_protocol(profile_spec, dbc_path)
    check_cycle_fits(target, protocol)
    for path in log_paths:
        writer_for(path)                      # an unknown suffix is refused before the bus is opened
        if Path(path).exists() and not overwrite:
            raise InputError(f"--log {path}: exists; pass --overwrite to replace it, or give a fresh name")
    return procedure, target, protocol


def _replay_options(bus, rate_hz, speedup, feedback_timeout_s, ramp_decel_mps2, connect_timeout_s,
                    abort_speed_error_kmh, abort_after_s, overspeed_margin_kmh, abort_reject_share, realtime, sender,
                    band, look_ahead_s):
    """The replay's options from the command line's, each refused in one line naming its option."""
    from ..can import ReplayOptions, SupervisionLimits

    for name, value in (("--speedup", speedup), ("--feedback-timeout-s", feedback_timeout_s),
                        ("--ramp-decel", ramp_decel_mps2), ("--connect-timeout-s", connect_timeout_s),
                        ("--abort-speed-error-kmh", abort_speed_error_kmh), ("--abort-after-s", abort_after_s),
                        ("--overspeed-margin-kmh", overspeed_margin_kmh)):
        _positive(name, value)
    if rate_hz is not None:
        _positive("--rate-hz", rate_hz)
    if not 0 < abort_reject_share <= 1:
        raise InputError(f"--abort-reject-share must be > 0 and <= 1, got {abort_reject_share:g}")
    _check_ramp_decel(ramp_decel_mps2)
    if sender == "bcm" and bus["interface"] != "socketcan":
        raise InputError(f"--sender bcm: needs --interface socketcan (the Linux kernel's broadcast manager), "
                         f"got {bus['interface']}")
    _warn_speedup(bus, speedup)
    limits = SupervisionLimits(speed_error_kmh=abort_speed_error_kmh, speed_error_after_s=abort_after_s,
                               overspeed_margin_kmh=overspeed_margin_kmh, reject_share=abort_reject_share)
    options = ReplayOptions(rate_hz=rate_hz, speedup=speedup, feedback_timeout_s=feedback_timeout_s,
                            ramp_decel_mps2=ramp_decel_mps2, connect_timeout_s=connect_timeout_s,
                            realtime=realtime, supervision=limits, sender=sender, band=band,
                            look_ahead_s=look_ahead_s)
    return options


def _check_ramp_decel(value):
    from ..can.replay import FASTEST_RAMP_DECEL_MPS2, MIN_RAMP_DECEL_MPS2

    if not (math.isfinite(value) and MIN_RAMP_DECEL_MPS2 <= value <= FASTEST_RAMP_DECEL_MPS2):
        raise InputError(f"--ramp-decel must be between {MIN_RAMP_DECEL_MPS2:g} and {FASTEST_RAMP_DECEL_MPS2:g} "
                         f"m/s^2 (a ramp-down that ends in reasonable time and that the dyno can follow), "
                         f"got {value:g}")


def _print_replay_result(result, log_path, as_json):
    if result is None:
        return
    summary = result.summary()
    if log_path:
        summary["log"] = str(log_path[0])
        summary["logs"] = [str(p) for p in log_path]
    if as_json:
        echo_json(summary)
    else:
        click.echo(_summary_text(summary) + (f"\n  log: {', '.join(log_path)}" if log_path else ""))


# ------------------------------------------------------------------------------------------ dyno-sim

@main.command("dyno-sim")
@_bus_options
@_profile_options
@click.option("--vehicle", "-V", "vehicle_spec", default="paper", show_default=True, metavar="NAME|FILE",
              help="Vehicle the FMU simulates: built-in name or TOML file.")
@click.option("--fmu", "fmu_path", type=click.Path(dir_okay=False), default=None,
              help="Driver+vehicle FMU (default: the shipped DriverVehicle FMU, built on first use).")
@click.option("--speedup", type=float, default=1.0, show_default=True,
              help="Simulated seconds per real second (use the replay's --speedup).")
@click.option("--feedback-period-s", type=float, default=None,
              help="Feedback period, s of real time (default: the profile's feedback period; dynotools: 20 ms).")
@click.option("--sim-step-s", type=float, default=0.01, show_default=True, help="FMU step, s of simulated time.")
@click.option("--once", is_flag=True, help="Exit after one run (a stop frame after run mode).")
@click.option("--duration-s", type=float, default=None, help="Exit after this long, s of real time.")
@click.option("--idle-exit-s", type=float, default=None, help="Exit when no setpoint arrived for this long, s.")
@click.option("--drop-fraction", type=float, default=0.0, show_default=True,
              help="Fault: drop this fraction of the feedback frames (0..1).")
@click.option("--delay-s", type=float, default=0.0, show_default=True, help="Fault: delay every feedback frame, s.")
@click.option("--corrupt-fraction", type=float, default=0.0, show_default=True,
              help="Fault: send this fraction of the feedback frames with a wrong checksum (0..1).")
@click.option("--freeze-counter-after-s", type=float, default=None,
              help="Fault: stop incrementing the alive counter this long after the run started, s.")
@click.option("--silent-after-s", type=float, default=None,
              help="Fault: stop sending feedback this long after the run started, s.")
@click.option("--fault-after-s", type=float, default=None,
              help="Fault: report a dyno fault (the profile's fault status) this long after the run started, s.")
@click.option("--runaway-after-s", type=float, default=None,
              help="Fault: this long after the run started, the measured speed runs away from the model "
                   "(rising at 3 m/s^2), s.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the random fault draws.")
@json_option()
def dyno_sim_command(bus, profile_spec, dbc_path, vehicle_spec, fmu_path, speedup, feedback_period_s, sim_step_s,
                     once, duration_s, idle_exit_s, drop_fraction, delay_s, corrupt_fraction, freeze_counter_after_s,
                     silent_after_s, fault_after_s, runaway_after_s, seed, as_json):
    """A simulated chassis dyno on the CAN bus.

    Runs the driver+vehicle FMU in real time (scaled by --speedup), following the target speed of the
    profile's setpoint frames it receives (bad checksum or counter: rejected), and answers with the
    profile's feedback frames (measured speed, tractive force, acceleration, status) every feedback
    period. Speaks every protocol profile. Runs until Ctrl-C or SIGTERM (exit 0; a second one during
    the shutdown changes nothing), --once, --duration-s or --idle-exit-s. The fault options test a
    controller's supervision; their times count from the first setpoint in run mode.
    """
    from ..can import DynoSim, Faults, open_bus
    from ..can.session import make_fmu_model
    from ..vehicle import load_vehicle

    _positive("--speedup", speedup)
    _positive("--sim-step-s", sim_step_s)
    if feedback_period_s is not None:
        _positive("--feedback-period-s", feedback_period_s)
    for name, value in (("--duration-s", duration_s), ("--idle-exit-s", idle_exit_s),
                        ("--freeze-counter-after-s", freeze_counter_after_s), ("--silent-after-s", silent_after_s),
                        ("--fault-after-s", fault_after_s), ("--delay-s", delay_s),
                        ("--runaway-after-s", runaway_after_s)):
        _non_negative(name, value)
    _fraction("--drop-fraction", drop_fraction)
    _fraction("--corrupt-fraction", corrupt_fraction)
    vehicle = load_vehicle(vehicle_spec)
    protocol = _load_protocol(profile_spec, dbc_path)
    faults = Faults(drop_fraction=drop_fraction, delay_s=delay_s, corrupt_fraction=corrupt_fraction,
                    freeze_counter_after_s=freeze_counter_after_s, silent_after_s=silent_after_s,
                    fault_after_s=fault_after_s, runaway_after_s=runaway_after_s, seed=seed)
    model = make_fmu_model(vehicle, fmu_path)
    can_bus = open_bus(**bus)
    sim = DynoSim(can_bus, protocol, model, speedup=speedup, feedback_period_s=feedback_period_s,
                  sim_step_s=sim_step_s, faults=faults, once=once, max_duration_s=duration_s,
                  idle_exit_s=idle_exit_s)

    def on_signal(signum, _frame):
        sim.stop(signal.Signals(signum).name)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    # on stderr whatever the output format: it says the dyno listens (and its signal handlers are set)
    click.echo(f"dyno-sim: {vehicle.name} on {bus['interface']}:{bus.get('channel')}, profile {protocol.name}, "
               f"speedup {speedup:g}, feedback every {sim.period_s * 1e3:g} ms", err=True)
    try:
        result = sim.run()
    finally:
        # the handlers stay until the bus and the model are closed: a second Ctrl-C ends nothing halfway
        can_bus.shutdown()
        with contextlib.suppress(Exception):
            model.close()
        for s, old in previous.items():
            signal.signal(s, old)
    _print_dyno_sim_result(result, as_json)


def _print_dyno_sim_result(result, as_json):
    out = dict(result.__dict__)
    out["max_speed_kmh"] = out.pop("max_speed_mps") * KMH_PER_MPS
    if as_json:
        echo_json(out)
        return
    rej = sum(result.setpoints_rejected.values())
    click.echo(f"dyno-sim stopped ({result.stopped_by}): {result.setpoints_accepted} setpoints accepted, "
               f"{rej} rejected, {result.feedback_sent} feedback frames sent, {result.feedback_dropped} dropped, "
               f"{result.feedback_corrupted} corrupted, {result.runs_completed} run(s), "
               f"{result.sim_time_s:.1f} s simulated, max {out['max_speed_kmh']:.1f} km/h, "
               f"{result.overruns} overrun(s)")


# ------------------------------------------------------------------------------------------ demo

@main.command("demo")
@cycle_file_options
@click.option("--out", "out_path", type=click.Path(dir_okay=False), default="recordings/demo.mcap",
              show_default=True, help="The MCAP log of the replay.")
@click.option("--speedup", type=float, default=20.0, show_default=True, help="Replay speedup.")
@click.option("--cycle", "cycle_spec", default="ftp75", show_default=True, help="Cycle to transform.")
@click.option("--like", "like_spec", default="nedc", show_default=True,
              help="Make the cycle equivalent to this one (same measures).")
@click.option("--vehicle", "-V", "vehicle_spec", default="paper", show_default=True, metavar="NAME|FILE",
              help="Vehicle: built-in name or TOML file.")
@click.option("--profile", "profile_spec", default=None, metavar="NAME|FILE",
              help="Protocol profile spoken by the replay and the simulated dyno (default: dynotools).")
@json_option()
def demo_command(out_path, speedup, cycle_spec, like_spec, vehicle_spec, profile_spec, as_json):
    """The whole chain, with no hardware.

    Transforms FTP-75 to be NEDC-equivalent (same measures for the vehicle), checks it on the
    driver+vehicle FMU, replays it at --speedup 20 over a python-can virtual bus to the simulated
    dyno running the FMU, writes recordings/demo.mcap (open it in Foxglove) and prints the comparison.
    """
    from ..pipelines.demo import run_demo

    _positive("--speedup", speedup)

    def say(text):
        if not as_json:
            click.echo(text, err=True)

    report = run_demo(out_path, speedup=speedup, cycle=cycle_spec, like=like_spec, vehicle=vehicle_spec,
                      say=say, protocol=_load_protocol(profile_spec, None))
    if as_json:
        echo_json(report)
    else:
        from ..runs.compare import format_comparison

        click.echo(format_comparison(report["comparison"]))
        click.echo(f"log: {out_path}")
    if report["comparison"]["run"]["outcome"] != "completed":
        raise ReplayAborted(f"demo replay did not complete: {report['comparison']['run']['reason']}")

