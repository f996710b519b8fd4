"""Replay a driving cycle to a dyno over CAN: setpoints on an absolute schedule, feedback supervised.

The schedule is absolute: frame k leaves at ``t_k = t0 + k / rate_hz`` (``time.perf_counter``), waiting
in ``bus.recv`` for feedback until just before ``t_k`` and polling the last fraction of a millisecond, so
errors never accumulate (no drift). The n-th setpoint of the run is the cycle interpolated at cycle
time ``n * speedup / rate_hz``:

    v_set(t) = interp(t, t_i, v_i)          a_set(t) = interp(t, t_i, a_i)

with ``a_i`` the cycle's target acceleration at its samples, :func:`dynotools.physics.target_acceleration`
(the same definition ``simulate`` drives its FMU with).

Phases: *standby* (speed 0, until the first valid feedback arrives, at most ``connect_timeout_s``),
*run* (the cycle; it advances by ``speedup / rate_hz`` per frame sent, so if the process stalls past
whole slots, those slots are skipped and counted and the cycle runs on later rather than jump),
*ramp-down* (only if the cycle ends above 0 km/h or on an abort: from the last sent speed to 0 at
``ramp_decel_mps2``, ``v_{k+1} = max(0, v_k - a_ramp * speedup / rate_hz)``), *stop* (a few frames in
stop mode). The target speed never jumps: an abort continues from the last sent value.

Aborts: no valid feedback for ``feedback_timeout_s`` (exit 5; judged after reading what is already
queued, so a stall of this process is not taken for a lost dyno), the dyno reports a fault (exit 5),
the bus fails (exit 5), the supervision of :mod:`dynotools.can.supervision` trips (speed error,
overspeed, a second controller, feedback failing its checks or from two sources: exit 5), the log
cannot be written (exit 8), SIGINT (exit 130), SIGTERM (exit 143). Every abort ramps down first and is
an event in the log. A second SIGINT/SIGTERM during the ramp-down shortens it to
:data:`FASTEST_RAMP_DECEL_MPS2`; a third stops at once: run mode STOP is sent with 0 km/h.

Received frames: a frame of a feedback message of the protocol with a bad length, checksum or counter
is rejected, counted per reason and logged; frames on any other id (and remote or error frames) are not
feedback: they are counted as *foreign* and otherwise ignored, so a busy bus neither feeds nor starves
the feedback watchdog (which watches the message that carries the measured speed).

Bus errors: a setpoint whose ``bus.send`` raises (python-can ``CanOperationError``, ``OSError``, ...)
is retried ``send_retries`` times within its slot. If it still fails, or ``bus.recv`` raises, the bus
has failed: the replay ramps down as on any abort, trying each remaining frame once (what can still
be sent reaches the dyno, the rest is counted in ``send_errors``), keeps the schedule with the clock
alone, and exits 5 with the error named in the abort event.

Timing: each slot's frame is encoded before its deadline; the wait blocks in ``bus.recv`` until
``spin_s`` before the deadline and polls from there (``time.perf_counter``), so a late wake-up of up
to ``spin_s`` costs no jitter. The MCAP encoding, JSON and progress output run on other threads.
``realtime=True`` asks for ``SCHED_FIFO`` (or a lower nice value) for the sending thread if the
system permits it, and says in the log what it got.

Senders (``ReplayOptions.sender``, picked by name from :data:`SENDERS`): ``python`` is the above, this
process sends each frame. ``bcm`` (SocketCAN) hands the frames to the Linux kernel's broadcast manager
(:mod:`dynotools.can.bcm`): the loop still runs slot by slot (feedback, supervision, phases), but each
slot's setpoint goes into a kernel table that also holds the loop's :meth:`_Replay.forecast` of the next
slots, and the kernel's timer sends them. A setpoint then is logged when the kernel's copy of it comes
back on the bus: ``sent_s`` is when the kernel sent it, ``scheduled_s`` when it was planned to.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ..runs import schema as rec
from ..errors import BusError, InputError, LogWriteError, ReplayAborted
from ..physics import target_acceleration
from ..units import KMH_PER_MPS
from .bus import WallClock, receive_until, send_frame, sleep_until
from .protocol import FrameRejected, RunMode
from .supervision import SupervisionLimits, Supervisor
from ..runs.timing import SetpointTiming, SpeedErrorStats
from ..runs.targetview import DEFAULT_LOOK_AHEAD_S, check_view_options

DEFAULT_RATE_HZ = 100.0
DEFAULT_FEEDBACK_TIMEOUT_S = 0.2
DEFAULT_RAMP_DECEL_MPS2 = 1.5
#: the gentlest ramp-down allowed: 200 km/h to standstill in under two minutes
MIN_RAMP_DECEL_MPS2 = 0.5
#: the steepest ramp-down allowed, and the one a second SIGINT/SIGTERM switches to: well below the
#: 6-8 m/s^2 a vehicle's brakes reach on rollers, so the dyno and the driver can follow it
FASTEST_RAMP_DECEL_MPS2 = 4.0
DEFAULT_CONNECT_TIMEOUT_S = 5.0
STOP_FRAMES = 5
#: the GIL switch interval while a replay runs, s (Python's default 5 ms would show up as jitter)
SWITCH_INTERVAL_S = 0.0005
#: the replay polls the bus for the last this long before each deadline (at most a quarter period), s.
#: Longer absorbs later wake-ups, but the poll holds the GIL that a dyno model in the same process
#: needs (1.5 ms measured no better on a loaded 2-core host and starved an in-process dyno-sim).
SPIN_S = 0.0004
#: how long one ``bus.send`` may wait for room in a full transmit queue, s (at most a quarter period)
SEND_TIMEOUT_S = 0.002
DEFAULT_SEND_RETRIES = 3
#: SCHED_FIFO priority asked for with ``realtime=True`` (1..99; low: above normal threads only)
REALTIME_PRIORITY = 10
DEFAULT_SENDER = "python"


class ReplayInterrupted(ReplayAborted):
    """The replay was stopped by SIGINT (exit 130) or SIGTERM (exit 143) after a ramp-down."""

    def __init__(self, message: str, exit_code: int):
        super().__init__(message)
        self.exit_code = exit_code


@dataclass
class ReplayOptions:
    """How to replay. Times in s, rates in Hz, deceleration in m/s^2.

    ``rate_hz`` None: the protocol's setpoint period (the profile's ``period_ms``, else the DBC's
    ``GenMsgCycleTime``, else 100 Hz). ``sender``: who puts the setpoint frames on the bus, a name in
    :data:`SENDERS` (``python``: this process at each slot; ``bcm``: the Linux kernel's broadcast
    manager from a table planned ahead, SocketCAN only, :mod:`dynotools.can.bcm`). ``band`` and
    ``look_ahead_s``: the tolerance band (``wltp``/``epa``) and the span ahead of now, s, of the log's
    driver's-view topics (:class:`dynotools.runs.targetview.TargetView`).
    """

    rate_hz: float | None = None
    speedup: float = 1.0
    feedback_timeout_s: float = DEFAULT_FEEDBACK_TIMEOUT_S
    ramp_decel_mps2: float = DEFAULT_RAMP_DECEL_MPS2
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S
    stop_frames: int = STOP_FRAMES
    max_counter_jump: int = 5
    send_retries: int = DEFAULT_SEND_RETRIES
    realtime: bool = False
    supervision: SupervisionLimits = field(default_factory=SupervisionLimits)
    sender: str = DEFAULT_SENDER
    band: str = "wltp"
    look_ahead_s: float = DEFAULT_LOOK_AHEAD_S

    def validate(self) -> None:
        """Refuse options no replay should run with (one-line :class:`InputError` naming the field)."""
        checks = (("rate_hz", self.rate_hz, 0.0, 10_000.0), ("speedup", self.speedup, 0.0, 1000.0),
                  ("feedback_timeout_s", self.feedback_timeout_s, 0.0, 10.0),
                  ("connect_timeout_s", self.connect_timeout_s, 0.0, 600.0))
        for name, value, lo, hi in checks:
            if value is not None and not (math.isfinite(value) and lo < value <= hi):
                raise InputError(f"replay option {name}: must be > {lo:g} and <= {hi:g}, got {value:g}")
        decel = self.ramp_decel_mps2
        if not (math.isfinite(decel) and MIN_RAMP_DECEL_MPS2 <= decel <= FASTEST_RAMP_DECEL_MPS2):
            raise InputError(f"replay option ramp_decel_mps2: must be between {MIN_RAMP_DECEL_MPS2:g} and "
                             f"{FASTEST_RAMP_DECEL_MPS2:g} m/s^2 (a ramp-down that ends, and one the dyno can "
                             f"follow), got {decel:g}")
        if self.sender not in SENDERS:
            raise InputError(f"replay option sender: {self.sender!r} is not one of {', '.join(SENDERS)}")
        check_view_options(self.band, self.look_ahead_s)
        try:
            self.supervision.validate()
        except ValueError as err:
            raise InputError(f"replay supervision: {err}") from None

    def as_dict(self) -> dict:
        out = dict(self.__dict__)
        out["supervision"] = dict(self.supervision.__dict__)
        return out


class SetpointProfile:
    """Target speed (m/s) and acceleration (m/s^2) of a cycle at any cycle time (s from its start)."""

    def __init__(self, cycle):
        self.time_s = cycle.time_s - cycle.t0_s
        self.speed_mps = np.asarray(cycle.speed_mps, dtype=float)
        self.accel_mps2 = target_acceleration(self.speed_mps, cycle.dt_s)
        self.duration_s = float(self.time_s[-1])
        self.max_speed_mps = float(self.speed_mps.max())
        self.dt_s = float(cycle.dt_s)
        self.has_grade = bool(cycle.has_grade)
        self.grade = np.asarray(cycle.grade, dtype=float)   # grade_k: of the interval into sample k

    def grade_at(self, t_s: float) -> float:
        """Road grade (fraction) at cycle time ``t_s``: that of the cycle interval holding it."""
        j = int(math.ceil(min(max(t_s, 0.0), self.duration_s) / self.dt_s - 1e-9))
        return float(self.grade[min(max(j, 1), self.grade.size - 1)])

    def at(self, t_s: float):
        """(speed m/s, acceleration m/s^2) at cycle time ``t_s`` (clamped to the cycle's span)."""
        t = min(max(t_s, 0.0), self.duration_s)
        return (float(np.interp(t, self.time_s, self.speed_mps)),
                float(np.interp(t, self.time_s, self.accel_mps2)))


class StopRequest:
    """Set from a signal handler or another thread to make a running replay ramp down and stop.

    The first :meth:`request` starts the ramp-down; a second makes it the fastest safe one
    (:attr:`hurry`); a third ends the run at once with run mode STOP (:attr:`halt`).
    """

    def __init__(self):
        self.reason = None
        self.exit_code = None
        self.requests = 0
        self._event = threading.Event()

    def request(self, reason: str, exit_code: int = ReplayAborted.exit_code) -> None:
        if self.reason is None:
            self.reason, self.exit_code = reason, exit_code
        self.requests += 1
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    @property
    def hurry(self) -> bool:
        return self.requests >= 2

    @property
    def halt(self) -> bool:
        return self.requests >= 3


@contextlib.contextmanager
def ramp_down_on_signals(stop: StopRequest):
    """While active, SIGINT and SIGTERM ask ``stop`` for a ramp-down (exit 130/143) instead of killing;
    a second one for the fastest safe ramp-down, a third for an immediate stop.

    Only in the main thread (Python delivers signals there); elsewhere it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum, _frame):
        if signum == signal.SIGINT:
            stop.request("SIGINT", 130)
        else:
            stop.request("SIGTERM", 143)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@dataclass
class ReplayState:
    """What a running replay is doing; read by a progress display on another thread."""

    phase: str = "standby"
    cycle_time_s: float = 0.0
    duration_s: float = 0.0
    target_speed_mps: float = 0.0
    measured_speed_mps: float = math.nan
    speed_error_kmh: float = math.nan
    frames_sent: int = 0
    feedback_accepted: int = 0
    feedback_rejected: int = 0
    foreign_frames: int = 0
    send_errors: int = 0
    started_perf_s: float = 0.0
    done: bool = False


@dataclass
class ReplayResult:
    """The outcome and statistics of a replay (times in s)."""

    outcome: str                      # "completed" or "aborted"
    reason: str                       # why it ended
    exit_code: int
    rate_hz: float
    speedup: float
    cycle_duration_s: float
    cycle_time_reached_s: float
    timing_stats: SetpointTiming      # send times of every setpoint, in fixed memory
    skipped_frames: int
    feedback_accepted: int
    rejected: dict = field(default_factory=dict)
    speed_error: SpeedErrorStats = field(default_factory=SpeedErrorStats)  # run phase, km/h
    ramp_down_s: float | None = None
    foreign_frames: int = 0           # received frames that are not feedback (other ids, remote, error)
    send_errors: int = 0              # setpoint frames that could not be sent (after the retries)
    bus_error: str | None = None      # the first bus error, if any
    profile: str = ""                 # the protocol profile's name

    @property
    def frames_sent(self) -> int:
        return self.timing_stats.frames

    def timing(self) -> dict:
        """Period statistics of the setpoint stream (ms) and the drift of the last frame."""
        return self.timing_stats.as_dict(self.skipped_frames)

    def summary(self) -> dict:
        err = self.speed_error
        return {
            "outcome": self.outcome,
            "reason": self.reason,
            "exit_code": self.exit_code,
            "profile": self.profile,
            "rate_hz": self.rate_hz,
            "speedup": self.speedup,
            "cycle_duration_s": self.cycle_duration_s,
            "cycle_time_reached_s": self.cycle_time_reached_s,
            "frames_sent": self.frames_sent,
            "feedback_accepted": self.feedback_accepted,
            "feedback_rejected": dict(self.rejected),
            "feedback_rejected_total": int(sum(self.rejected.values())),
            "speed_error_rms_kmh": err.rms,
            "speed_error_max_kmh": err.max_abs if err.count else None,
            "ramp_down_s": self.ramp_down_s,
            "foreign_frames": self.foreign_frames,
            "send_errors": self.send_errors,
            "bus_error": self.bus_error,
            "timing": self.timing(),
        }


class _NullRecorder:
    write_error = None

    def put(self, *args):
        pass

    def event(self, *args, **kwargs):
        pass


def run_replay(bus, protocol, cycle, options: ReplayOptions | None = None, recorder=None,
               stop: StopRequest | None = None, state: ReplayState | None = None) -> ReplayResult:
    """Replay ``cycle`` on ``bus`` (any python-can bus) with ``protocol``
    (:class:`dynotools.can.protocol.Protocol`, from :func:`dynotools.can.profile.load_profile`).

    ``recorder`` (a :class:`dynotools.runs.Recorder` or anything with ``put``/``event`` and a
    ``write_error`` attribute) receives every setpoint, feedback, frame and event. ``stop`` lets a signal
    handler or another thread end the run with a ramp-down. Returns a :class:`ReplayResult`; an abort
    raises :class:`ReplayAborted` (exit 5), :class:`LogWriteError` (8) or :class:`ReplayInterrupted`
    (130/143) after the ramp-down, with the result in ``err.result``.
    """
    options = options or ReplayOptions()
    options.validate()
    return execute(_Replay(bus, protocol, cycle, options, recorder or _NullRecorder(), stop or StopRequest(),
                           state or ReplayState()))


def execute(replay) -> ReplayResult:
    """Run a prepared replay (a ``_Replay`` or one of its kind, such as a procedure's step driver) with
    the process set up for it: GIL switch interval, collector frozen, priority if asked for."""
    options = replay.options
    previous_switch = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    restore_priority = _raise_priority(replay) if options.realtime else None
    gc.collect()
    gc.freeze()  # what exists now is never scanned again: shorter collector pauses during the run
    try:
        return replay.run()
    finally:
        replay.sender.close()
        gc.unfreeze()
        sys.setswitchinterval(previous_switch)
        if restore_priority is not None:
            restore_priority()


def _raise_priority(replay):
    """Ask for SCHED_FIFO, else nice -10, for the calling thread; log what was granted. Returns the undo."""
    name = "dynotools.replay"
    if hasattr(os, "sched_setscheduler"):
        try:
            policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
            priority = min(REALTIME_PRIORITY, os.sched_get_priority_max(os.SCHED_FIFO))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as err:
            fifo_error = err
        else:
            replay.recorder.event(rec.INFO, f"realtime: send thread runs SCHED_FIFO priority {priority}", name=name)
            return lambda: os.sched_setscheduler(0, policy, param)
    else:
        fifo_error = "not available"
    try:
        before = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, -10)   # on Linux: the calling thread only
    except OSError as err:
        replay.recorder.event(rec.WARNING, f"realtime: not permitted (SCHED_FIFO: {fifo_error}; nice: {err}); "
                                           "running at normal priority", name=name)
        return None
    replay.recorder.event(rec.INFO, f"realtime: SCHED_FIFO not permitted ({fifo_error}); send thread at nice -10",
                          name=name)
    return lambda: os.setpriority(os.PRIO_PROCESS, 0, before)


@dataclass(frozen=True)
class PlannedSetpoint:
    """One setpoint frame's content (m/s, m/s^2, s of cycle time) and the replay's state after it
    (``n_run``: run-phase frames so far; ``phase``: the replay phase it belongs to, as logged: a soak's
    frames carry the standby or stop run mode), planned for a slot ahead of time."""

    speed_mps: float
    accel_mps2: float
    cycle_time_s: float
    mode: RunMode
    counter: int
    n_run: int
    phase: str


#: the replay phase whose frames carry a run mode
PHASE_OF_MODE = {RunMode.STANDBY: "standby", RunMode.RUN: "run", RunMode.RAMP_DOWN: "ramp-down",
                 RunMode.STOP: "stop"}


class PythonSender:
    """This process sends each setpoint with ``bus.send`` at its slot's time ``t0 + k * period`` (any
    python-can interface). A slot that passes while the process does not run is skipped and counted."""

    name = "python"

    def __init__(self, replay):
        self.replay = replay

    def send(self, k, speed_mps, accel_mps2, mode):
        return self.replay._send_now(k, speed_mps, accel_mps2, mode)

    def owns(self, data: bytes) -> bool:
        """Whether a received setpoint frame is one this sender put on the bus (beyond ``recent_tx``)."""
        return False

    def finish(self) -> None:
        """The run is over: let the last setpoint leave, end the stream."""

    def close(self) -> None:
        """Release what the sender holds (also after an error)."""


#: the setpoint senders by name, as python-can names its interfaces: a class, or "module:Class" imported
#: when asked for (a sender is made with the replay it serves: ``Sender(replay)``)
SENDERS = {"python": PythonSender, "bcm": "dynotools.can.bcm:BcmSender"}


def make_sender(name: str, replay):
    """The sender called ``name`` in :data:`SENDERS` for ``replay``."""
    sender = SENDERS[name]
    if isinstance(sender, str):
        import importlib

        module, _, cls = sender.partition(":")
        sender = getattr(importlib.import_module(module), cls)
    return sender(replay)


class _Replay:
    def __init__(self, bus, protocol, cycle, options, recorder, stop, state):
        self.bus, self.protocol, self.options = bus, protocol, options
        self.recorder, self.stop, self.state = recorder, stop, state
        self.rate_hz = float(options.rate_hz or 1.0 / protocol.setpoint_period_s)
        self.profile = SetpointProfile(cycle)
        self.cycle_name = cycle.name
        self.period_s = 1.0 / self.rate_hz
        self.clock = WallClock()
        self.receiver = protocol.feedback_receiver(options.max_counter_jump)
        self.supervisor = Supervisor(options.supervision, self.profile.max_speed_mps,
                                     protocol.feedback.counter_modulo)
        self.rejected = {}
        self.accepted = 0
        self.foreign = 0
        self.own_echoes = 0               # own setpoints an interface handed back (udp_multicast loopback)
        self.recent_tx = collections.deque(maxlen=64)  # payloads of the last setpoints sent
        self.send_errors = 0
        self.bus_error = None             # first bus failure (text); set: the bus has failed
        self.supervision_abort = None     # the first reason the supervisor gave
        self.spin_s = min(SPIN_S, self.period_s / 4)
        self.send_timeout_s = min(SEND_TIMEOUT_S, self.period_s / 4)
        self.last_valid_rx = None
        self.fault_seen = False
        # running statistics in fixed memory: a run of any length keeps no per-frame arrays
        self.timing_stats = SetpointTiming(self.rate_hz)
        self.speed_errors = SpeedErrorStats()
        self.counter = 0
        self.target = (0.0, 0.0)          # last sent (speed m/s, accel m/s^2)
        self.cycle_time_s = 0.0
        self.skipped = 0
        self.n_run = 0                    # frames of the run phase so far
        self.ramp_decel_mps2 = options.ramp_decel_mps2   # of the ramp-down under way
        # the span of the cycle the run phase drives, s of cycle time (a procedure drives its parts in turn)
        self.run_start_s, self.run_end_s = 0.0, self.profile.duration_s
        self.state.duration_s = self.profile.duration_s
        self.sender = make_sender(options.sender, self)

    # ------------------------------------------------------------------ feedback

    def _event(self, level, text, t_perf=None):
        t_ns = self.clock.ns(time.perf_counter() if t_perf is None else t_perf)
        self.recorder.event(level, text, t_ns, name="dynotools.replay")

    def _supervise(self, reason):
        if reason is not None and self.supervision_abort is None:
            self.supervision_abort = reason

    def _on_message(self, msg, t_rx):
        if msg.is_error_frame or msg.is_remote_frame:
            self.foreign += 1
            self.state.foreign_frames += 1
            return
        data = bytes(msg.data)
        is_setpoint_id = self.protocol.setpoint_frame.matches(msg)
        own_extra = any(c.frame.matches(msg) for c in self.protocol.setpoint_extra) and data in self.recent_tx
        if own_extra or (is_setpoint_id and (data in self.recent_tx or self.sender.owns(data))):
            # one of our own setpoints handed back (udp_multicast loops them back): already logged as tx,
            # neither feedback nor foreign
            self.own_echoes += 1
            return
        t_ns = self.clock.ns(t_rx)
        self.recorder.put(rec.FRAMES_TOPIC, t_ns,
                          rec.frame_message("rx", msg.arbitration_id, data, msg.is_extended_id))
        codec = None if is_setpoint_id else self.receiver.codec_for(msg)
        if codec is None:
            self.foreign += 1
            self.state.foreign_frames += 1
            if is_setpoint_id:
                self._supervise(self.supervisor.foreign_setpoint(self.protocol.setpoint_frame.describe()))
            return
        is_speed_message = codec is self.protocol.feedback
        try:
            fb = self.receiver.receive_from(codec, data)
        except FrameRejected as rej:
            if is_speed_message:
                self._supervise(self.supervisor.counter(t_rx, self.receiver.seen_counter))
            self.rejected[rej.reason] = self.rejected.get(rej.reason, 0) + 1
            self.state.feedback_rejected += 1
            self.recorder.event(rec.WARNING, f"rejected feedback frame: {rej}", t_ns, name="dynotools.replay")
            if not rej.repeated:
                self._supervise(self.supervisor.rejected(t_rx))
            return
        if self.receiver.status["fault"]:
            self.fault_seen = True
        if fb is None:                     # a status message: its bits join the next feedback
            return
        self._supervise(self.supervisor.counter(t_rx, fb.counter))
        self._accept(fb, t_rx, t_ns)

    def _accept(self, fb, t_rx, t_ns):
        self.accepted += 1
        self.state.feedback_accepted += 1
        self.last_valid_rx = t_rx
        target_mps = self.target[0]
        error_kmh = (fb.speed_mps - target_mps) * KMH_PER_MPS
        if self.state.phase == "run":
            self.speed_errors.add(error_kmh)
        self.state.measured_speed_mps = fb.speed_mps
        self.state.speed_error_kmh = error_kmh
        self._supervise(self.supervisor.feedback(t_rx, fb.speed_mps, target_mps, self.state.phase))
        message = {
            "speed_kmh": fb.speed_kmh, "speed_mps": fb.speed_mps, "ready": fb.ready, "running": fb.running,
            "fault": fb.fault, "speed_limited": fb.speed_limited, "cycle_time_s": self.cycle_time_s,
            "target_speed_kmh": target_mps * KMH_PER_MPS, "speed_error_kmh": error_kmh,
            "received_s": t_rx - self.t0, "phase": self.state.phase,
        }
        for key, value in (("force_n", fb.force_n), ("accel_mps2", fb.accel_mps2), ("counter", fb.counter)):
            if value is not None:
                message[key] = value
        self.recorder.put(rec.FEEDBACK_TOPIC, t_ns, message)

    # ------------------------------------------------------------------ sending

    def _bus_failed(self, text):
        if self.bus_error is None:
            self.bus_error = text
            self._event(rec.ERROR, f"bus error: {text}")

    def _wait(self, deadline):
        """Take feedback until ``deadline``; on a failed bus, keep the schedule with the clock alone."""
        if self.bus_error is None:
            try:
                receive_until(self.bus, deadline, self._on_message, spin_s=self.spin_s)
                return
            except BusError as err:
                self._bus_failed(str(err))
        sleep_until(deadline, self.spin_s)

    def _drain(self, limit: int = 1000) -> None:
        """Take the frames already queued on the bus without waiting.

        After this process stalled past a deadline, :meth:`_wait` returns without reading; frames the
        dyno sent meanwhile are still queued and must count before the watchdog calls feedback lost.
        """
        if self.bus_error is not None:
            return
        try:
            for _ in range(limit):
                msg = self.bus.recv(timeout=0.0)
                if msg is None:
                    return
                self._on_message(msg, time.perf_counter())
        except Exception as err:  # python-can raises CanOperationError, OSError, ... per backend
            self._bus_failed(f"CAN receive failed on {self.bus.channel_info}: {str(err) or type(err).__name__}")

    def _transmit(self, data) -> bool:
        """Send one setpoint frame: retried ``send_retries`` times, once only after the bus has failed."""
        attempts = 1 if self.bus_error is not None else 1 + max(0, int(self.options.send_retries))
        for attempt in range(attempts):
            try:
                send_frame(self.bus, self.protocol.setpoint_frame, data, timeout=self.send_timeout_s)
                return True
            except BusError as err:
                error = err
        self.send_errors += 1
        self.state.send_errors += 1
        self._bus_failed(f"{error} (setpoint not sent after {attempts} attempt{'s' if attempts > 1 else ''})")
        return False

    def _transmit_extra(self, frame, data) -> None:
        """Send one of the profile's other setpoint messages once (a failure is the bus's, as for the main)."""
        try:
            send_frame(self.bus, frame, data, timeout=self.send_timeout_s)
        except BusError as err:
            self._bus_failed(str(err))
            return
        self.recorder.put(rec.FRAMES_TOPIC, self.clock.ns(time.perf_counter()),
                          rec.frame_message("tx", frame.arbitration_id, data, frame.is_extended_id))
        self.recent_tx.append(data)

    def _send(self, k, speed_mps, accel_mps2, mode):
        """The setpoint of slot ``k``, by the sender; returns the next slot."""
        return self.sender.send(k, speed_mps, accel_mps2, mode)

    def _send_now(self, k, speed_mps, accel_mps2, mode):
        """Send from this process: encode, wait for ``t_k = t0 + k * period``, ``bus.send``."""
        t_k = self.t0 + k * self.period_s
        grade = self.profile.grade_at(self.cycle_time_s) if self.profile.has_grade else 0.0
        # a graded cycle also sends the profile's other setpoint messages (the grade), right after the main one
        frames = self.protocol.setpoint_frames(speed_mps, accel_mps2, self.cycle_time_s, mode, self.counter, grade,
                                               extra=self.profile.has_grade)
        data = frames[0][1]
        self._wait(t_k)
        t_send = time.perf_counter()
        sent = self._transmit(data)
        if sent:
            self._log_setpoint(k, t_k, t_send, data, speed_mps, accel_mps2, mode, grade=grade)
            for frame, extra in frames[1:]:
                self._transmit_extra(frame, extra)
        self.counter += 1
        self.target = (speed_mps, accel_mps2)
        return self._next_slot(k)

    # ------------------------------------------------------------------ planning ahead (kernel senders)

    def _run_time(self, n_run, last_cycle_time_s):
        """Cycle time of the run phase's frame number ``n_run`` (from 0), or None: the cycle has ended.

        The cycle advances per frame sent; the last sample itself is always sent.
        """
        t_cycle = self.run_start_s + n_run * self.period_s * self.options.speedup
        if t_cycle > self.run_end_s + 1e-9:
            if last_cycle_time_s >= self.run_end_s - 1e-9:
                return None
            t_cycle = self.run_end_s
        return t_cycle

    def _ramp_step(self, speed_mps, decel_mps2):
        """The next ramp-down setpoint after ``speed_mps``: (speed m/s, accel m/s^2)."""
        speed = max(0.0, speed_mps - decel_mps2 * self.options.speedup * self.period_s)
        return speed, (-decel_mps2 if speed > 0 else 0.0)

    def forecast(self, after: PlannedSetpoint, count: int) -> list:
        """The setpoints of the ``count`` slots after ``after`` if nothing changes (no abort, no stop
        request, no feedback that starts the run): the phase loops' own steps, as
        :class:`PlannedSetpoint`. Standby goes on; the run goes to its end, then (from above 0 km/h) the
        ramp-down at ``ramp_decel_mps2``, then stop frames; a ramp-down goes on at its deceleration to 0,
        then stop frames. A kernel sender puts them in its table ahead of time and replaces them as soon
        as the replay decides otherwise.
        """
        out = []
        counter, t_cycle, n_run, speed = after.counter + 1, after.cycle_time_s, after.n_run, after.speed_mps
        mode, decel = after.mode, self.ramp_decel_mps2

        def add(speed_mps, accel_mps2, frame_mode):     # a frame of the same mode goes on in the same phase
            phase = after.phase if frame_mode == after.mode else PHASE_OF_MODE[frame_mode]
            out.append(PlannedSetpoint(speed_mps, accel_mps2, t_cycle, frame_mode, counter + len(out), n_run, phase))

        if mode == RunMode.STANDBY:
            while len(out) < count:
                add(0.0, 0.0, RunMode.STANDBY)
            return out
        if mode == RunMode.RUN:
            while len(out) < count:
                t_next = self._run_time(n_run, t_cycle)
                if t_next is None:
                    break
                t_cycle, n_run = t_next, n_run + 1
                speed, accel = self.profile.at(t_cycle)
                add(speed, accel, RunMode.RUN)
            mode, decel = RunMode.RAMP_DOWN, self.options.ramp_decel_mps2
        if mode == RunMode.RAMP_DOWN:
            while speed > 0 and len(out) < count:
                speed, accel = self._ramp_step(speed, decel)
                t_cycle += self.period_s * self.options.speedup
                add(speed, accel, RunMode.RAMP_DOWN)
        while len(out) < count:
            add(0.0, 0.0, RunMode.STOP)
        return out

    def commit(self, k, setpoint: PlannedSetpoint) -> None:
        """Slot ``k`` carries ``setpoint``: make it the replay's state (cycle time, counter, target), as
        if this process had sent it (a kernel sender logs it when it comes back on the bus)."""
        self.cycle_time_s = setpoint.cycle_time_s
        self.state.cycle_time_s = setpoint.cycle_time_s
        self.n_run = setpoint.n_run
        self.counter = setpoint.counter + 1
        self.target = (setpoint.speed_mps, setpoint.accel_mps2)

    def _log_setpoint(self, k, t_k, t_send, data, speed_mps, accel_mps2, mode, planned=None, grade=None):
        """Log a setpoint sent at ``t_send`` for its slot's time ``t_k``; ``planned``: a
        :class:`PlannedSetpoint` sent by a kernel sender, logged once it came back on the bus, with its
        own cycle time, counter and phase (the replay may be a slot further by then)."""
        self.timing_stats.add(t_k - self.t0, t_send - self.t0)
        t_ns = self.clock.ns(t_send)
        modulo = self.protocol.setpoint.counter_modulo
        cycle_time_s, counter, phase = self.cycle_time_s, self.counter, self.state.phase
        if planned is not None:
            cycle_time_s, counter, phase = planned.cycle_time_s, planned.counter, planned.phase
        message = {
            "cycle_time_s": cycle_time_s, "speed_kmh": speed_mps * KMH_PER_MPS, "speed_mps": speed_mps,
            "accel_mps2": accel_mps2, "run_mode": int(mode), "run_mode_name": mode.name.lower(),
            "counter": counter % modulo if modulo else counter,
            "scheduled_s": t_k - self.t0, "sent_s": t_send - self.t0,
            "lateness_ms": (t_send - t_k) * 1e3, "phase": phase,
        }
        if grade is not None and self.profile.has_grade:
            message["grade_pct"] = 100.0 * grade
        self.recorder.put(rec.SETPOINT_TOPIC, t_ns, message)
        self.recorder.put(rec.FRAMES_TOPIC, t_ns, rec.frame_message(
            "tx", self.protocol.setpoint_id, data, self.protocol.setpoint_frame.is_extended_id))
        self.recent_tx.append(data)
        self.state.target_speed_mps = speed_mps
        self.state.frames_sent += 1

    def _next_slot(self, k):
        """The next slot; if this send was more than a period late, skip the slots already past."""
        now = time.perf_counter()
        behind = int((now - self.t0) / self.period_s) - k
        if behind >= 1:
            self.skipped += behind
            return k + 1 + behind
        return k + 1

    # ------------------------------------------------------------------ phases

    def _abort_reason(self, now=None):
        """Why the run must end now, as (reason, exit code), or None."""
        if self.stop.is_set():
            return self.stop.reason, self.stop.exit_code
        write_error = getattr(self.recorder, "write_error", None)
        if write_error:
            return f"the log cannot be written: {write_error}", LogWriteError.exit_code
        if self.bus_error is not None:
            return f"CAN bus error: {self.bus_error}", ReplayAborted.exit_code
        if self.supervision_abort is not None:
            return self.supervision_abort, ReplayAborted.exit_code
        if self.fault_seen:
            return "the dyno reports a fault", ReplayAborted.exit_code
        if now is not None and now - self.last_valid_rx > self.options.feedback_timeout_s:
            return (f"feedback lost: no valid frame for {now - self.last_valid_rx:.3f} s "
                    f"(timeout {self.options.feedback_timeout_s:g} s)", ReplayAborted.exit_code)
        return None

    def _standby(self, k):
        """Standby setpoints until the dyno's first valid feedback; returns (k, abort or None)."""
        opts = self.options
        self.state.phase = "standby"
        while self.last_valid_rx is None:
            abort = self._abort_reason()
            if abort is None and time.perf_counter() - self.t0 > opts.connect_timeout_s:
                abort = (f"no valid feedback from the dyno within {opts.connect_timeout_s:g} s "
                         f"({self.protocol.feedback_frame.describe()})", ReplayAborted.exit_code)
            if abort is not None:
                return k, abort
            k = self._send(k, 0.0, 0.0, RunMode.STANDBY)
        return k, None

    def _run_cycle(self, k):
        """The cycle, frame by frame; returns (k, abort or None)."""
        opts = self.options
        self.state.phase = "run"
        self.n_run = 0
        while True:
            # the cycle advances per frame sent, not per slot: after a stall (skipped slots) the
            # cycle runs on later rather than jump
            t_cycle = self._run_time(self.n_run, self.cycle_time_s)
            if t_cycle is None:
                return k, None
            self.n_run += 1
            now = time.perf_counter()
            if now - self.last_valid_rx > opts.feedback_timeout_s:
                self._drain()              # what arrived while this process was not running counts
            abort = self._abort_reason(now)
            if abort is not None:
                return k, abort
            self.cycle_time_s = t_cycle
            self.state.cycle_time_s = t_cycle
            speed, accel = self.profile.at(t_cycle)
            k = self._send(k, speed, accel, RunMode.RUN)

    def _drive(self, k):
        """What the run phase drives after standby: the cycle; returns (k, abort or None)."""
        return self._run_cycle(k)

    def _ramp_down(self, k, aborted: bool):
        """From the last sent speed to 0; a second stop request makes it steeper, a third ends it."""
        opts = self.options
        speed = self.target[0]
        if speed <= 0:
            return k, None
        ramp_start = time.perf_counter()
        self.state.phase = "ramp-down"
        if not aborted:
            self._event(rec.INFO, f"ramp-down: the cycle ends at {speed * KMH_PER_MPS:.1f} km/h")
        hurried = False
        while speed > 0:
            if self.stop.halt:
                self._event(rec.ERROR, f"stop: third stop request, run mode STOP at {speed * KMH_PER_MPS:.1f} km/h")
                break
            decel = opts.ramp_decel_mps2
            if self.stop.hurry:
                decel = max(decel, FASTEST_RAMP_DECEL_MPS2)
                if not hurried:
                    hurried = True
                    self._event(rec.WARNING, f"ramp-down: second stop request, now at {decel:g} m/s^2")
            self.ramp_decel_mps2 = decel
            speed, accel = self._ramp_step(speed, decel)
            self.cycle_time_s += self.period_s * opts.speedup
            k = self._send(k, speed, accel, RunMode.RAMP_DOWN)
            speed = self.target[0]   # a kernel sender may have sent further frames of the ramp meanwhile
        return k, time.perf_counter() - ramp_start

    def run(self) -> ReplayResult:
        opts = self.options
        self.t0 = time.perf_counter()
        self.state.started_perf_s = self.t0
        self._event(rec.INFO, f"start: cycle {self.cycle_name}, {self.profile.duration_s:g} s, "
                              f"{self.rate_hz:g} Hz, speedup {opts.speedup:g}, profile {self.protocol.name}",
                    self.t0)
        k, abort = self._standby(0)
        if abort is None:
            self._event(rec.INFO, "run: dyno answered, cycle starts")
            k, abort = self._drive(k)
        if abort is not None:
            self._event(rec.ERROR, f"abort: {abort[0]}; ramping down from {self.target[0] * KMH_PER_MPS:.1f} "
                                   f"km/h at {opts.ramp_decel_mps2:g} m/s^2")
        k, ramp_down_s = self._ramp_down(k, aborted=abort is not None)
        self.state.phase = "stop"
        for _ in range(opts.stop_frames):
            k = self._send(k, 0.0, 0.0, RunMode.STOP)
        self._wait(time.perf_counter())
        self.sender.finish()
        self.state.done = True
        if self.send_errors:
            self._event(rec.ERROR, f"{self.send_errors} setpoint frame(s) could not be sent ({self.bus_error})")
        return self._finish(abort, ramp_down_s)

    def _finish(self, abort, ramp_down_s):
        reached = self.cycle_time_s
        reason, code = abort if abort is not None else ("end of cycle", 0)
        result = ReplayResult("completed" if abort is None else "aborted", reason, code, self.rate_hz,
                              self.options.speedup, self.profile.duration_s, reached, self.timing_stats,
                              self.skipped, self.accepted, dict(self.rejected), self.speed_errors, ramp_down_s,
                              self.foreign, self.send_errors, self.bus_error, self.protocol.name)
        if abort is None:
            self._event(rec.INFO, f"stop: cycle completed, {self.timing_stats.frames} setpoints sent, "
                                  f"{sum(self.rejected.values())} feedback frames rejected")
            return result
        self._event(rec.ERROR, f"stop: aborted at cycle time {reached:.1f} s ({reason})")
        ending = "stopped at once (run mode STOP)" if self.stop.halt else "ramped down to 0 km/h"
        if code in (130, 143):
            err = ReplayInterrupted(f"replay interrupted by {reason} at cycle time {reached:.1f} s; {ending}", code)
        elif code == LogWriteError.exit_code:
            err = LogWriteError(f"replay aborted at cycle time {reached:.1f} s: {reason}; {ending}")
        else:
            err = ReplayAborted(f"replay aborted at cycle time {reached:.1f} s: {reason}; {ending}")
        err.result = result
        raise err
