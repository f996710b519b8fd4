"""The driver's view of a run as log topics: the target ahead and the tolerance band around it.

:class:`TargetView` is a view of :class:`dynotools.runs.Recorder`: it watches the setpoints and the
feedback that the replay logs and adds two topics of its own (:mod:`dynotools.runs.schema`), written to
the log files and streamed to the live view like the others:

- ``/dyno/band``: the band of the chosen rule at the setpoint's cycle time (``target_kmh``,
  ``upper_kmh``, ``lower_kmh``), at most every :data:`BAND_PERIOD_S` of log time during the run phase,
  so a time plot shows target, band and measured speed together;
- ``/dyno/lookahead``: every :data:`LOOK_AHEAD_PERIOD_S` of log time, the target and the band from
  ``look_back_s`` behind to ``look_ahead_s`` ahead of the current cycle time, as arrays against the
  offset from now (``offset_s``), with the measured speed of the last ``look_back_s`` and a cursor at
  now: what a Foxglove Plot panel draws with the x axis on ``offset_s`` of the latest message.

The band is :func:`dynotools.drivequality.band_limits_mps`: upper = highest target point within +-1 s +
tolerance, lower = lowest - tolerance (UN GTR 15 Annex 6 for WLTP, 40 CFR 86.115-78 for EPA;
docs/method.md).
"""

from __future__ import annotations

import collections
import math

import numpy as np

from ..cycle import Cycle
from ..drivequality import BAND_RULES, band_limits_mps
from ..errors import InputError
from ..units import KMH_PER_MPS
from .schema import BAND_TOPIC, FEEDBACK_TOPIC, LOOK_AHEAD_TOPIC, SETPOINT_TOPIC

#: the target this far ahead of now, s of cycle time (the driver's aid's default too)
DEFAULT_LOOK_AHEAD_S = 10.0
#: and this far behind now, s of cycle time
DEFAULT_LOOK_BACK_S = 5.0
#: a /dyno/lookahead message at most this often, s of log time (5 Hz)
LOOK_AHEAD_PERIOD_S = 0.2
#: a /dyno/band message at most this often, s of log time (20 Hz)
BAND_PERIOD_S = 0.05
#: the look-ahead's grid step at most, s of cycle time (a finer cycle keeps its own step)
LOOK_AHEAD_GRID_S = 0.5
#: measured speeds kept for the look-back, at most one per this much cycle time, s
MEASURED_STEP_S = 0.1
#: values are rounded to this many decimals (km/h, s): a thousandth is below any display's resolution
DECIMALS = 3


class TargetView:
    """The look-ahead and band topics of a run of ``cycle`` (a :class:`dynotools.cycle.Cycle`).

    Parameters
    ----------
    cycle : Cycle
        The target cycle as replayed (cycle times of the setpoints are s from its first sample).
    rule : str
        The tolerance band: ``"wltp"`` (+-2 km/h, +-1 s) or ``"epa"`` (+-2 mph, +-1 s), see
        :data:`dynotools.drivequality.BAND_RULES`.
    look_ahead_s, look_back_s : float
        The look-ahead's span ahead of and behind now, s of cycle time.

    Called as ``view(topic, log_time_ns, message)`` with each message the recorder writes, it returns the
    messages to add, as a list of ``(topic, log_time_ns, message)``.
    """

    def __init__(self, cycle, rule: str = "wltp", look_ahead_s: float = DEFAULT_LOOK_AHEAD_S,
                 look_back_s: float = DEFAULT_LOOK_BACK_S):
        check_view_options(rule, look_ahead_s, look_back_s)
        self.cycle = cycle
        self.rule = rule
        self.look_ahead_s = float(look_ahead_s)
        self.look_back_s = float(look_back_s)
        self.duration_s = float(cycle.duration_s)
        self.step_s = min(float(cycle.dt_s), LOOK_AHEAD_GRID_S)
        self._window_s = float(BAND_RULES[rule]["window_s"])
        self._time_s = cycle.time_s - cycle.t0_s
        top = float(cycle.speed_mps.max()) + BAND_RULES[rule]["tolerance_mps"]
        self.cursor_top_kmh = _round(top * KMH_PER_MPS)
        self._measured = collections.deque()
        self._next_band_ns = None
        self._next_look_ahead_ns = None

    # ------------------------------------------------------------------ the recorder's view interface

    def __call__(self, topic: str, log_time_ns: int, message: dict) -> list:
        if topic == FEEDBACK_TOPIC:
            self._keep_measured(message)
            return []
        if topic != SETPOINT_TOPIC:
            return []
        now_s = _finite(message.get("cycle_time_s"))
        if now_s is None:
            return []
        out = []
        t = int(log_time_ns)
        if message.get("phase") == "run" and (self._next_band_ns is None or t >= self._next_band_ns):
            self._next_band_ns = t + int(BAND_PERIOD_S * 1e9)
            out.append((BAND_TOPIC, t, self.band_message(now_s)))
        if self._next_look_ahead_ns is None or t >= self._next_look_ahead_ns:
            self._next_look_ahead_ns = t + int(LOOK_AHEAD_PERIOD_S * 1e9)
            out.append((LOOK_AHEAD_TOPIC, t, self.look_ahead_message(now_s)))
        return out

    # ------------------------------------------------------------------ the messages

    def target_and_band_kmh(self, cycle_time_s):
        """(target, lower, upper) in km/h at the cycle times ``cycle_time_s`` (s from the cycle's start)."""
        t = np.asarray(cycle_time_s, dtype=float)
        target = np.interp(t, self._time_s, self.cycle.speed_mps)
        part = self._part(float(t.min()), float(t.max()))
        lower, upper = band_limits_mps(part, self.cycle.t0_s + t, self.rule)
        return target * KMH_PER_MPS, lower * KMH_PER_MPS, upper * KMH_PER_MPS

    def _part(self, start_s: float, end_s: float):
        """The samples of the cycle that the band between cycle times ``start_s`` and ``end_s`` depends on
        (those within the band's window of the span, and one more each side), as a cycle of its own on the
        same clock: the band of a long cycle costs what that of its few seconds does."""
        cycle, dt = self.cycle, float(self.cycle.dt_s)
        first = max(0, int(math.floor((start_s - self._window_s) / dt)) - 1)
        last = min(cycle.n - 1, int(math.ceil((end_s + self._window_s) / dt)) + 1)
        if last - first + 1 < 3 or (first == 0 and last == cycle.n - 1):   # a cycle has 3 samples or more
            return cycle
        return Cycle(cycle.name, cycle.speed_mps[first:last + 1], dt, cycle.t0_s + first * dt)

    def band_message(self, now_s: float) -> dict:
        """The /dyno/band message at cycle time ``now_s``."""
        target, lower, upper = self.target_and_band_kmh([min(max(now_s, 0.0), self.duration_s)])
        return {"rule": self.rule, "cycle_time_s": now_s, "target_kmh": _round(target[0]),
                "upper_kmh": _round(upper[0]), "lower_kmh": _round(lower[0])}

    def horizon_s(self, now_s: float) -> np.ndarray:
        """The cycle times of the look-ahead at ``now_s``: the span's ends, now, and every multiple of the
        grid step between them, clipped to the cycle."""
        start = min(max(now_s - self.look_back_s, 0.0), self.duration_s)
        end = min(max(now_s + self.look_ahead_s, 0.0), self.duration_s)
        steps = np.arange(math.ceil(start / self.step_s - 1e-9), math.floor(end / self.step_s + 1e-9) + 1)
        now = min(max(now_s, 0.0), self.duration_s)
        return np.unique(np.concatenate([[start, now, end], steps * self.step_s]))

    def look_ahead_message(self, now_s: float) -> dict:
        """The /dyno/lookahead message at cycle time ``now_s``."""
        times = self.horizon_s(now_s)
        target, lower, upper = self.target_and_band_kmh(times)
        back = now_s - self.look_back_s
        measured = [(t, v) for t, v in self._measured if back <= t <= now_s]
        return {
            "rule": self.rule, "cycle_time_s": now_s, "look_back_s": self.look_back_s,
            "look_ahead_s": self.look_ahead_s,
            "time_s": _rounded(times), "offset_s": _rounded(times - now_s),
            "target_kmh": _rounded(target), "upper_kmh": _rounded(upper), "lower_kmh": _rounded(lower),
            "measured_offset_s": [_round(t - now_s) for t, _ in measured],
            "measured_kmh": [_round(v) for _, v in measured],
            "cursor_offset_s": [0.0, 0.0], "cursor_kmh": [0.0, self.cursor_top_kmh],
        }

    def _keep_measured(self, message):
        t, speed = _finite(message.get("cycle_time_s")), _finite(message.get("speed_kmh"))
        if t is None or speed is None:
            return
        kept = self._measured
        if kept and t < kept[-1][0]:        # the cycle time went back: a new run
            kept.clear()
        if not kept or t - kept[-1][0] >= MEASURED_STEP_S - 1e-9:
            kept.append((t, speed))
        while kept and kept[0][0] < t - self.look_back_s:
            kept.popleft()


def check_view_options(rule: str, look_ahead_s: float, look_back_s: float = DEFAULT_LOOK_BACK_S) -> None:
    """Refuse an unknown band rule or a span that is not a finite number of seconds > 0 (InputError)."""
    if rule not in BAND_RULES:
        raise InputError(f"unknown tolerance rule {rule!r} (known: {', '.join(BAND_RULES)})")
    for name, value in (("look_ahead_s", look_ahead_s), ("look_back_s", look_back_s)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise InputError(f"target view {name}: must be a finite number of seconds > 0, got {value!r}")


def _finite(value):
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _round(value) -> float:
    return round(float(value), DECIMALS)


def _rounded(values) -> list:
    return np.round(np.asarray(values, dtype=float), DECIMALS).tolist()


__all__ = ["TargetView", "check_view_options", "DEFAULT_LOOK_AHEAD_S", "DEFAULT_LOOK_BACK_S",
           "LOOK_AHEAD_PERIOD_S", "BAND_PERIOD_S"]
