"""Replay a test procedure: its drives and soaks in order, in one run with one log.

The replay of :mod:`dynotools.can.replay` drives the procedure's *drive trace* (its drives strung
together, :meth:`dynotools.procedures.sequence.Procedure.drive_trace`) one part at a time: standby
until the dyno answers, then per step

- **drive**: the run phase over the part's span of the drive trace (the setpoints carry the drive
  trace's cycle time), ending with a ramp-down if the part ends above standstill;
- **soak**: setpoint 0 km/h in the soak's run mode (``standby`` or ``stop``) for ``duration_s /
  speedup`` of real time, timed on the replay's absolute schedule (slot ``k`` leaves at ``t0 + k /
  rate``; a stall skips slots, it does not stretch the soak). The feedback watchdog and the
  supervision run on as in standby: a dyno that stops answering during a soak aborts the run.

then the stop frames. The boundaries are messages on ``/procedure/events``
(:data:`dynotools.runs.schema.PROCEDURE_EVENT_SCHEMA`: start and end of the procedure and of each step,
the start of each phase of a drive) and, readable in Foxglove's Log panel, ``foxglove.Log`` lines on
``/events``. An abort (feedback lost, Ctrl-C, ...) ends the step under way as ``aborted`` and ramps
down as any replay does.
"""

from __future__ import annotations

import math
import time

from ..runs import schema as rec
from .protocol import RunMode
from .replay import ReplayOptions, ReplayState, StopRequest, _NullRecorder, _Replay, execute

#: a soak's run mode by name (:data:`dynotools.procedures.sequence.SOAK_RUN_MODES`)
SOAK_RUN_MODE = {"standby": RunMode.STANDBY, "stop": RunMode.STOP}


class _ProcedureReplay(_Replay):
    """The step driver: the replay's run phase, once per drive, and soaks between them."""

    def __init__(self, bus, protocol, procedure, options, recorder, stop, state):
        super().__init__(bus, protocol, procedure.drive_trace(), options, recorder, stop, state)
        self.procedure = procedure
        self.cycle_name = f"{procedure.drive_trace().name} (procedure, {len(procedure.steps)} steps)"
        self.boundaries = []          # (cycle time s, phase name) of the drive under way still ahead
        self.current_step = None

    def _drive(self, k):
        self._boundary("procedure_start", None, planned_s=self.procedure.drive_s + self.procedure.soak_s)
        for step in self.procedure.steps:
            started, k_start = time.perf_counter(), k
            self._boundary("step_start", step, planned_s=step.duration_s)
            if step.kind == "drive":
                k, abort = self._drive_part(k, step)
                elapsed = time.perf_counter() - started
            else:
                k, abort = self._soak(k, step)
                elapsed = (k - k_start) * self.period_s      # its slots: the schedule is the clock
            self._boundary("step_end", step, outcome="completed" if abort is None else "aborted",
                           elapsed_real_s=elapsed, elapsed_s=elapsed * self.options.speedup,
                           planned_s=step.duration_s)
            if abort is not None:
                self._boundary("procedure_end", None, outcome="aborted")
                return k, abort
            self._check_soak(step, elapsed)
        self._boundary("procedure_end", None, outcome="completed")
        return k, None

    def _drive_part(self, k, step):
        """The run phase over the step's span of the drive trace, then a ramp-down if it ends above 0."""
        self.run_start_s, self.run_end_s = step.trace_start_s, step.trace_end_s
        t = step.cycle.time_s - step.cycle.t0_s
        self.boundaries = [(step.trace_start_s + float(t[max(p.first - 1, 0)]), p.name)
                           for p in step.cycle.phases] if step.cycle_phases else []
        k, abort = self._run_cycle(k)
        if abort is None and self.target[0] > 0:
            k, _ = self._ramp_down(k, aborted=False)
        self.boundaries = []
        return k, abort

    def _soak(self, k, step):
        """Setpoint 0 in the soak's run mode for ``duration_s / speedup`` of real time (whole slots)."""
        mode = SOAK_RUN_MODE[step.run_mode]
        self.state.phase = "soak"
        k_end = k + max(1, math.ceil(step.duration_s / (self.options.speedup * self.period_s) - 1e-9))
        while k < k_end:
            now = time.perf_counter()
            if now - self.last_valid_rx > self.options.feedback_timeout_s:
                self._drain()              # what arrived while this process was not running counts
            abort = self._abort_reason(now)
            if abort is not None:
                return k, abort
            k = self._send(k, 0.0, 0.0, mode)
        return k, None

    def _check_soak(self, step, elapsed_real_s):
        """A soak that came out shorter or longer than its rule allows (a stalled host) is a warning."""
        if step.kind != "soak":
            return
        soak_s = elapsed_real_s * self.options.speedup
        low = step.min_s is not None and soak_s < step.min_s - 1e-6
        if low or (step.max_s is not None and soak_s > step.max_s + 1e-6):
            bound = f"min_s {step.min_s:g}" if low else f"max_s {step.max_s:g}"
            self._event(rec.WARNING, f"soak {step.name!r}: {soak_s:.1f} s of procedure time, outside its "
                                     f"{bound} s")

    def _send(self, k, speed_mps, accel_mps2, mode):
        if self.boundaries and mode == RunMode.RUN and self.cycle_time_s >= self.boundaries[0][0] - 1e-9:
            _, name = self.boundaries.pop(0)
            self._boundary("phase_start", self.current_step, phase=name)
        return super()._send(k, speed_mps, accel_mps2, mode)

    def _boundary(self, event, step, **fields):
        """One message on /procedure/events, and its line on /events."""
        now = time.perf_counter()
        if step is not None:
            self.current_step = step
        message = {"event": event, "procedure": self.procedure.name, "cycle_time_s": self.cycle_time_s,
                   "speedup": self.options.speedup, "t_s": now - self.t0, **fields}
        if step is not None:
            message.update(step=step.index, kind=step.kind, name=step.name)
            if step.kind == "soak":
                message["run_mode"] = step.run_mode
        self.recorder.put(rec.PROCEDURE_EVENTS_TOPIC, self.clock.ns(now), message)
        self._event(rec.INFO, _event_text(message), now)


def _event_text(m) -> str:
    """The /events line of a /procedure/events message."""
    event = m["event"]
    if event == "procedure_start":
        return f"procedure {m['procedure']}: starts ({m['planned_s']:g} s of procedure time)"
    if event == "procedure_end":
        return f"procedure {m['procedure']}: {m['outcome']}"
    what = f"step {m['step']} {m['kind']} {m['name']!r}"
    if event == "phase_start":
        return f"{what}: phase {m['phase']} starts at cycle time {m['cycle_time_s']:g} s"
    if event == "step_start":
        mode = f" in run mode {m['run_mode']}, setpoint 0 km/h" if m["kind"] == "soak" else ""
        return f"{what}: starts, {m['planned_s']:g} s{mode}"
    return (f"{what}: {m['outcome']} after {m['elapsed_s']:.1f} s of procedure time "
            f"({m['elapsed_real_s']:.2f} s real)")


def run_procedure(bus, protocol, procedure, options: ReplayOptions | None = None, recorder=None,
                  stop: StopRequest | None = None, state: ReplayState | None = None):
    """Replay ``procedure`` (:class:`dynotools.procedures.sequence.Procedure`) on ``bus`` with ``protocol``:
    the arguments, the result and the aborts of :func:`dynotools.can.replay.run_replay`, over the
    procedure's drive trace (``cycle_duration_s``: its length, without the soaks)."""
    options = options or ReplayOptions()
    options.validate()
    replay = _ProcedureReplay(bus, protocol, procedure, options, recorder or _NullRecorder(),
                              stop or StopRequest(), state or ReplayState())
    return execute(replay)
