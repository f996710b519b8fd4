"""A simulated chassis dyno on a CAN bus: the driver+vehicle FMU driven by the received setpoints.

Every ``feedback_period_s`` of real time (default: the protocol's feedback period: the profile's
``period_ms``, else the DBC's ``GenMsgCycleTime`` of the feedback message, else 20 ms) the dyno

1. takes every setpoint frame that arrived (checksum and alive counter verified; bad frames are
   rejected and counted), and the profile's other setpoint messages (the road grade: it goes to the
   model's ``grade`` input from then on),
2. advances the model by ``feedback_period_s * speedup`` of simulated time in steps of at most
   ``sim_step_s``, with the target speed extrapolated from the latest setpoint,
   ``v_ref(tau) = max(0, v_set + a_set tau)``, tau = simulated time since that setpoint (at most
   ``MAX_EXTRAPOLATION_S``); in stop or standby mode ``v_ref = 0``,
3. sends the protocol's feedback frames (every message of the profile's ``[feedback]``): measured
   speed, wheel force, acceleration, status bits.

The model is anything with ``step(dt_s, {"v_ref": m/s, "a_ref": m/s^2}) -> {"v": m/s, "a": m/s^2,
"F_wheel": N, ...}``: :class:`dynotools.fmu.runtime.FmuModel`.

Faults (for testing a controller's supervision; times count from the first setpoint in run mode):
drop a fraction of the feedback frames, delay them, corrupt a fraction of the checksums, freeze the
alive counter after T s, go silent after T s, report a dyno fault after T s, let the measured speed
run away from the model (rising at ``RUNAWAY_ACCEL_MPS2``) after T s.
"""

from __future__ import annotations

import math
import random
import threading
import time
from dataclasses import dataclass, field

from ..units import KMH_PER_MPS
from .bus import receive_until, send_frame
from .protocol import FrameRejected, RunMode

DEFAULT_FEEDBACK_PERIOD_S = 0.02
DEFAULT_SIM_STEP_S = 0.01
MAX_EXTRAPOLATION_S = 0.5
#: without a valid setpoint for this long (real time) the dyno brings the vehicle to 0
SETPOINT_TIMEOUT_S = 0.5
#: the dyno reports "speed limited" when the vehicle is this far below the target, m/s
SPEED_LIMITED_MPS = 2.0 / KMH_PER_MPS
#: how fast the reported speed runs away from the model with ``Faults.runaway_after_s``, m/s^2
RUNAWAY_ACCEL_MPS2 = 3.0


@dataclass
class Faults:
    """Faults the simulated dyno injects into its feedback. Fractions in [0, 1], times in s."""

    drop_fraction: float = 0.0
    delay_s: float = 0.0
    corrupt_fraction: float = 0.0
    freeze_counter_after_s: float | None = None
    silent_after_s: float | None = None
    fault_after_s: float | None = None
    runaway_after_s: float | None = None
    seed: int = 0

    def active(self) -> bool:
        return bool(self.drop_fraction or self.delay_s or self.corrupt_fraction
                    or self.freeze_counter_after_s is not None or self.silent_after_s is not None
                    or self.fault_after_s is not None or self.runaway_after_s is not None)


@dataclass
class DynoSimResult:
    """What the simulated dyno saw and did."""

    setpoints_accepted: int = 0
    setpoints_rejected: dict = field(default_factory=dict)
    feedback_sent: int = 0
    feedback_dropped: int = 0
    feedback_corrupted: int = 0
    overruns: int = 0
    runs_completed: int = 0
    sim_time_s: float = 0.0
    max_speed_mps: float = 0.0
    stopped_by: str = ""


class DynoSim:
    """The simulated dyno. Call :meth:`run` (blocks) on any thread; :meth:`stop` ends it from another."""

    def __init__(self, bus, protocol, model, speedup: float = 1.0, feedback_period_s: float | None = None,
                 sim_step_s: float = DEFAULT_SIM_STEP_S, faults: Faults | None = None, once: bool = False,
                 max_duration_s: float | None = None, idle_exit_s: float | None = None):
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError("speedup must be > 0")
        self.bus, self.protocol, self.model = bus, protocol, model
        self.speedup = float(speedup)
        self.period_s = float(feedback_period_s or protocol.feedback_period_s or DEFAULT_FEEDBACK_PERIOD_S)
        self.sim_step_s = float(sim_step_s)
        self.faults = faults or Faults()
        self.once = once
        self.max_duration_s = max_duration_s
        self.idle_exit_s = idle_exit_s
        self._stop = threading.Event()
        self._rng = random.Random(self.faults.seed)
        self.result = DynoSimResult()
        self.receiver = protocol.setpoint_receiver()
        self.grade_received = False     # a setpoint message with the road grade arrived
        self.setpoint = None            # latest valid Setpoint
        self.setpoint_rx = None         # perf time it arrived
        self.setpoint_sim_time = 0.0    # simulated time it arrived
        self.run_started = None         # perf time of the first run-mode setpoint
        self.running = False
        self.last_setpoint_rx = None
        self._pending = []              # delayed frames: (due perf time, data)
        self.outputs = {"v": 0.0, "a": 0.0, "F_wheel": 0.0}
        self.sim_time_s = 0.0
        self.counter = 0
        self.ready = threading.Event()  # set once the dyno listens on the bus

    def stop(self, reason: str = "stopped") -> None:
        self.result.stopped_by = self.result.stopped_by or reason
        self._stop.set()

    # ------------------------------------------------------------------ receiving

    def _on_message(self, msg, t_rx):
        if msg.is_error_frame or msg.is_remote_frame:
            return
        main = self.receiver.handles(msg)
        extra = None if main else self.receiver.extra_codec(msg)
        if not main and extra is None:
            return
        try:
            if extra is not None:          # the grade message: its value joins the next setpoint
                self.receiver.receive_extra(extra, bytes(msg.data))
                self.grade_received = True
                return
            sp = self.receiver.receive(bytes(msg.data))
        except FrameRejected as rej:
            rejected = self.result.setpoints_rejected
            rejected[rej.reason] = rejected.get(rej.reason, 0) + 1
            return
        self.result.setpoints_accepted += 1
        self.setpoint, self.setpoint_rx, self.setpoint_sim_time = sp, t_rx, self.sim_time_s
        self.last_setpoint_rx = t_rx
        if sp.run_mode in (RunMode.RUN, RunMode.RAMP_DOWN):
            if self.run_started is None:
                self.run_started = t_rx
            self.running = True
        elif sp.run_mode == RunMode.STOP and self.running:
            self.running = False
            self.result.runs_completed += 1
            if self.once:
                self.stop("stop frame after a run (--once)")

    # ------------------------------------------------------------------ model

    def _reference(self, sim_time_s, now):
        sp = self.setpoint
        if sp is None or sp.run_mode in (RunMode.STOP, RunMode.STANDBY):
            return 0.0, 0.0
        if now - self.last_setpoint_rx > SETPOINT_TIMEOUT_S:
            return 0.0, 0.0
        tau = min(max(sim_time_s - self.setpoint_sim_time, 0.0), MAX_EXTRAPOLATION_S)
        return max(0.0, sp.speed_mps + sp.accel_mps2 * tau), sp.accel_mps2

    def _advance(self, now):
        span = self.period_s * self.speedup
        n = max(1, int(math.ceil(span / self.sim_step_s - 1e-9)))
        dt = span / n
        for _ in range(n):
            v_ref, a_ref = self._reference(self.sim_time_s, now)
            # the dyno's driver anticipates what the setpoint says: its acceleration (no preview beyond it)
            inputs = {"v_ref": v_ref, "a_ref": a_ref, "a_ff": a_ref}
            if self.grade_received:        # the road grade the setpoints carry, to the model's grade input
                inputs["grade"] = self.setpoint.grade if self.setpoint is not None else 0.0
            self.outputs = self.model.step(dt, inputs)
            self.sim_time_s += dt
        self.result.sim_time_s = self.sim_time_s
        self.result.max_speed_mps = max(self.result.max_speed_mps, float(self.outputs.get("v", 0.0)))
        return v_ref

    # ------------------------------------------------------------------ feedback

    def _since_run(self, now, after_s):
        return after_s is not None and self.run_started is not None and now - self.run_started >= after_s

    def _measured_speed(self, now):
        """The model's speed, or with the runaway fault, a speed rising away from it."""
        v = float(self.outputs.get("v", 0.0))
        faults = self.faults
        if self._since_run(now, faults.runaway_after_s):
            v += RUNAWAY_ACCEL_MPS2 * (now - self.run_started - faults.runaway_after_s) * self.speedup
        return v

    def _feedback(self, now, v_ref):
        faults = self.faults
        v = self._measured_speed(now)
        frames = self.protocol.feedback_frames(
            speed_mps=v, force_n=float(self.outputs.get("F_wheel", 0.0)),
            accel_mps2=float(self.outputs.get("a", 0.0)), counter=self.counter, ready=True,
            running=self.running, fault=self._since_run(now, faults.fault_after_s),
            speed_limited=self.running and v < v_ref - SPEED_LIMITED_MPS)
        if not self._since_run(now, faults.freeze_counter_after_s):
            self.counter += 1
        if self._since_run(now, faults.silent_after_s):
            self.result.feedback_dropped += 1
            return
        if faults.drop_fraction and self._rng.random() < faults.drop_fraction:
            self.result.feedback_dropped += 1
            return
        frame, data = frames[0]
        if faults.corrupt_fraction and self._rng.random() < faults.corrupt_fraction:
            data = bytes([data[0] ^ 0x5A]) + data[1:]
            self.result.feedback_corrupted += 1
        frames[0] = (frame, data)
        if faults.delay_s > 0:
            self._pending.append((now + faults.delay_s, frames))
        else:
            self._send(frames)

    def _send(self, frames):
        for frame, data in frames:
            send_frame(self.bus, frame, data)
        self.result.feedback_sent += 1

    def _send_due(self, now):
        while self._pending and self._pending[0][0] <= now:
            _, frames = self._pending.pop(0)
            self._send(frames)

    # ------------------------------------------------------------------ loop

    def run(self) -> DynoSimResult:
        """Serve until :meth:`stop`, the end of a run (``once``), ``max_duration_s`` or ``idle_exit_s``."""
        t0 = time.perf_counter()
        k = 0
        self.ready.set()
        while not self._stop.is_set():
            k += 1
            deadline = t0 + k * self.period_s
            while self._pending and self._pending[0][0] < deadline:
                receive_until(self.bus, self._pending[0][0], self._on_message, spin_s=0.0)
                self._send_due(time.perf_counter())
            receive_until(self.bus, deadline, self._on_message, spin_s=0.0)
            now = time.perf_counter()
            self._send_due(now)
            if self._stop.is_set():
                break
            v_ref = self._advance(now)
            self._feedback(now, v_ref)
            late = time.perf_counter() - deadline
            if late > self.period_s:
                self.result.overruns += 1
                k += int(late / self.period_s)  # catch up: skip the slots already past
            if self.max_duration_s is not None and now - t0 >= self.max_duration_s:
                self.stop(f"ran {self.max_duration_s:g} s")
            idle_since = self.last_setpoint_rx if self.last_setpoint_rx is not None else t0
            if self.idle_exit_s is not None and now - idle_since >= self.idle_exit_s:
                self.stop(f"no setpoint for {self.idle_exit_s:g} s")
        return self.result


def run_dyno_sim(bus, protocol, model, **kwargs) -> DynoSimResult:
    """Run a :class:`DynoSim` until it stops (see its parameters)."""
    return DynoSim(bus, protocol, model, **kwargs).run()
