"""Driving cycles: a uniform time grid and a speed trace.

Inside, speeds are in m/s, times in s and grades fractions (rise over run). Files carry km/h (or m/s,
mph by header name):

    time_s,speed_kmh
    0,0
    1,3.5

and may carry optional columns after the speed, in any order:

- ``phase``: the phase each sample belongs to (``low``, ``medium``, ``bag1``, ...). A phase is a run
  of consecutive samples with the same label; the interval [t_{k-1}, t_k] belongs to the phase of
  sample k, so the sample at a boundary is the last sample of the phase that ends there, and a phase's
  duration is its number of intervals times dt (docs/method.md, "Phases").
- ``grade_pct``: road grade in percent, positive uphill; grade_k is the grade of the interval into
  sample k (the grade the vehicle drives, and coasts, on from t_{k-1} to t_k).
- ``altitude_m``: altitude, from which the grade is derived over the distance of each interval
  (:func:`grade_from_altitude`). A file has ``grade_pct`` or ``altitude_m``, not both.

A built-in name (``nedc``, ``nedc_1220``, ``ftp75``, ``wltc_class3b``, ...) works wherever a path does.
A file whose first column is ``distance_m`` is a distance-based cycle (speed against distance, with
stops), converted to time by :mod:`dynotools.distance_cycle`.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .errors import ArgumentError, CycleFileError, InputError, cell_number
from .fileio import atomic_write
from .physics import grade_from_percent
from .resources import cycles_dir
from .units import KMH_PER_MPS, MPH_TO_MPS  # noqa: F401  (re-exported)

MAX_SPEED_KMH = 500.0
MIN_SAMPLES = 3
#: a 24 h trace at 10 Hz is about 15 MiB; anything far larger is not a cycle file
MAX_FILE_BYTES = 128 * 2**20
#: the most samples a resampled trace may have (a day at 100 Hz)
MAX_RESAMPLED_SAMPLES = 8_640_000
#: relative tolerance on the time step before a trace counts as non-uniform
DT_REL_TOL = 1e-6

SPEED_COLUMNS = {
    "speed_kmh": 1.0 / KMH_PER_MPS,
    "speed_mps": 1.0,
    "speed_mph": MPH_TO_MPS,
}
#: optional columns after the speed
OPTIONAL_COLUMNS = ("phase", "grade_pct", "altitude_m")
#: the steepest grade a cycle may carry, as a fraction (100 % = 45 degrees; the FMU's input range)
MAX_GRADE = 1.0
#: an interval shorter than this (m) is a standstill for the grade from altitude: it keeps the grade before it
MIN_GRADE_DISTANCE_M = 0.5
#: the longest phase label
MAX_PHASE_LABEL = 40


class Phase(NamedTuple):
    """A phase of a cycle: its name and its first and last sample (indices, both included)."""

    name: str
    first: int
    last: int


@dataclass(frozen=True)
class Cycle:
    """A driving cycle sampled on a uniform grid.

    Attributes
    ----------
    name : str
        Short name (file stem or built-in name).
    speed_mps : numpy.ndarray
        Speed samples, m/s, finite and >= 0.
    dt_s : float
        Sampling step, s (> 0).
    t0_s : float
        Time of the first sample, s.
    source : str
        Where the cycle came from (file path or ``builtin:NAME``).
    grade_profile : numpy.ndarray or None
        Road grade per sample as a fraction (grade_k: the interval into sample k), or None for a flat
        cycle; read it through :attr:`grade` (zeros when None).
    phase_labels : tuple of str or None
        The phase of each sample, or None; read the phases through :attr:`phases`.
    """

    name: str
    speed_mps: np.ndarray
    dt_s: float
    t0_s: float = 0.0
    source: str = ""
    meta: dict = field(default_factory=dict, compare=False)
    grade_profile: np.ndarray | None = field(default=None, compare=False)
    phase_labels: tuple | None = field(default=None, compare=False)

    def __post_init__(self):
        speed = np.ascontiguousarray(self.speed_mps, dtype=float)
        speed.setflags(write=False)
        object.__setattr__(self, "speed_mps", speed)
        if not (self.dt_s > 0 and math.isfinite(self.dt_s)):
            raise InputError(f"cycle {self.name!r}: time step must be > 0 s, got {self.dt_s}")
        if speed.ndim != 1 or speed.size < MIN_SAMPLES:
            raise InputError(f"cycle {self.name!r}: needs at least {MIN_SAMPLES} samples, got {speed.size}")
        if not np.all(np.isfinite(speed)) or np.any(speed < 0):
            raise InputError(f"cycle {self.name!r}: speeds must be finite and >= 0")
        if self.grade_profile is not None:
            grade = np.array(self.grade_profile, dtype=float)
            if grade.shape != speed.shape:
                raise InputError(f"cycle {self.name!r}: {grade.size} grade values for {speed.size} samples")
            if not np.all(np.isfinite(grade)) or np.any(np.abs(grade) > MAX_GRADE):
                raise InputError(f"cycle {self.name!r}: grades must be finite and within "
                                 f"+-{100 * MAX_GRADE:g} %")
            grade.setflags(write=False)
            object.__setattr__(self, "grade_profile", grade)
        if self.phase_labels is not None:
            labels = tuple(str(label) for label in self.phase_labels)
            if len(labels) != speed.size:
                raise InputError(f"cycle {self.name!r}: {len(labels)} phase labels for {speed.size} samples")
            for label in set(labels):
                fault = phase_label_fault(label)
                if fault:
                    raise InputError(f"cycle {self.name!r}: phase {label!r}: {fault}")
            object.__setattr__(self, "phase_labels", labels)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.speed_mps.size)

    @property
    def time_s(self) -> np.ndarray:
        """Sample times, s."""
        return self.t0_s + self.dt_s * np.arange(self.n)

    @property
    def speed_kmh(self) -> np.ndarray:
        """Speed samples, km/h."""
        return self.speed_mps * KMH_PER_MPS

    @property
    def duration_s(self) -> float:
        """t_end - t_start, s."""
        return self.dt_s * (self.n - 1)

    @property
    def distance_m(self) -> float:
        """Trapezoidal distance, m (:func:`cumulative_distance_m` at the last sample)."""
        return float(cumulative_distance_m(self.speed_mps, self.dt_s)[-1])

    @property
    def has_grade(self) -> bool:
        """True if the cycle carries a grade profile (even an all-zero one)."""
        return self.grade_profile is not None

    @property
    def grade(self) -> np.ndarray:
        """Road grade per sample as a fraction, positive uphill; zeros for a flat cycle. grade_k is the
        grade of the interval into sample k."""
        if self.grade_profile is None:
            return np.zeros(self.n)
        return self.grade_profile

    @property
    def interval_grade(self) -> np.ndarray | float:
        """Grade of each interval [k-1, k] (n-1 values, grade_k), or 0.0 for a flat cycle, in the form
        :func:`dynotools.physics.interval_power_w` takes."""
        return 0.0 if self.grade_profile is None else self.grade_profile[1:]

    @property
    def phases(self) -> list:
        """The phases as :class:`Phase` (name, first, last sample, both included), in order; [] if the
        cycle has none. A label that comes back after another phase (WLTC class 1: low, medium, low)
        names a second phase, ``low 2``."""
        if self.phase_labels is None:
            return []
        runs = []
        labels = self.phase_labels
        start = 0
        for k in range(1, len(labels) + 1):
            if k == len(labels) or labels[k] != labels[start]:
                runs.append((labels[start], start, k - 1))
                start = k
        seen: dict = {}
        out = []
        for label, first, last in runs:
            seen[label] = seen.get(label, 0) + 1
            out.append(Phase(label if seen[label] == 1 else f"{label} {seen[label]}", first, last))
        return out

    def with_speed(self, speed_mps, name: str | None = None, source: str | None = None) -> "Cycle":
        """The same grid, grade profile and phases with another speed trace."""
        return Cycle(name or self.name, np.asarray(speed_mps, dtype=float), self.dt_s, self.t0_s,
                     source if source is not None else self.source, grade_profile=self.grade_profile,
                     phase_labels=self.phase_labels)

    def renamed(self, name: str | None = None, source: str | None = None) -> "Cycle":
        """The same cycle (speed, grade, phases) under another name or source."""
        return dataclasses.replace(self, name=name if name is not None else self.name,
                                   source=source if source is not None else self.source)

    def index_of_time(self, t_s: float) -> int:
        """Index of the sample at time ``t_s`` (must lie on the grid, within 1e-6 of a step)."""
        k = (t_s - self.t0_s) / self.dt_s
        kr = int(round(k))
        if abs(k - kr) > 1e-6 or kr < 0 or kr >= self.n:
            raise InputError(
                f"time {t_s:g} s is not a sample of cycle {self.name!r} "
                f"({self.t0_s:g}..{self.t0_s + self.duration_s:g} s, step {self.dt_s:g} s)")
        return kr


def resampled_count(span_s: float, dt_s: float, what: str | None = None) -> int:
    """Samples of a uniform grid of step ``dt_s`` over ``span_s``; refuses a step that is not finite and
    > 0, or that would give more than :data:`MAX_RESAMPLED_SAMPLES` samples, naming ``what`` (default:
    an :class:`~dynotools.errors.ArgumentError` of the ``resample_dt_s`` argument)."""
    def refuse(message):
        return ArgumentError("resample_dt_s", message) if what is None else InputError(f"{what}: {message}")

    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise refuse(f"the time step must be a finite number > 0 s, got {dt_s}")
    count = math.floor(span_s / dt_s + 1e-9) + 1
    if count > MAX_RESAMPLED_SAMPLES:
        raise refuse(f"a step of {dt_s:g} s gives {count} samples over {span_s:g} s (at most {MAX_RESAMPLED_SAMPLES})")
    return int(count)


def resample(cycle: Cycle, dt_s: float) -> Cycle:
    """Linear interpolation of ``cycle`` onto a uniform grid of step ``dt_s`` (s) over the same span."""
    n_new = resampled_count(cycle.duration_s, dt_s)
    if n_new < MIN_SAMPLES:
        raise ArgumentError("resample_dt_s", f"resampled to {dt_s:g} s, {cycle.name!r} has only {n_new} sample(s)")
    t_new = cycle.t0_s + dt_s * np.arange(n_new)
    v_new = np.interp(t_new, cycle.time_s, cycle.speed_mps)
    grade = None if cycle.grade_profile is None else np.interp(t_new, cycle.time_s, cycle.grade_profile)
    labels = None if cycle.phase_labels is None else labels_at(cycle.time_s, cycle.phase_labels, t_new)
    return Cycle(cycle.name, v_new, float(dt_s), cycle.t0_s, cycle.source, grade_profile=grade,
                 phase_labels=labels)


def labels_at(time_s, labels, t_new) -> tuple:
    """Phase labels at the times ``t_new``: a time in (t_{k-1}, t_k] takes the label of sample k (the
    interval [k-1, k] belongs to the phase of sample k), a time at or before the first sample the first."""
    time_s = np.asarray(time_s, dtype=float)
    dt = (time_s[-1] - time_s[0]) / max(time_s.size - 1, 1)
    idx = np.searchsorted(time_s, np.asarray(t_new, dtype=float) - 1e-9 * max(dt, 1e-12), side="left")
    idx = np.clip(idx, 0, len(labels) - 1)
    return tuple(labels[int(k)] for k in idx)


def phase_label_fault(label: str) -> str | None:
    """Why ``label`` cannot be a phase label (None if it can): empty, too long, or holding a comma,
    quote or line break (it must stay one CSV cell)."""
    if not label.strip() or label != label.strip():
        return "a phase label must be non-empty, without leading or trailing blanks"
    if len(label) > MAX_PHASE_LABEL:
        return f"a phase label has at most {MAX_PHASE_LABEL} characters"
    if any(ch in label for ch in ',"\r\n'):
        return "a phase label cannot hold a comma, a quote or a line break"
    return None


def concatenate(cycles, name: str) -> Cycle:
    """Append cycles of the same step; each next cycle's first sample follows the previous last one."""
    cycles = list(cycles)
    dt = cycles[0].dt_s
    for c in cycles:
        if abs(c.dt_s - dt) > DT_REL_TOL * dt:
            raise InputError(f"cannot concatenate cycles with steps {dt:g} s and {c.dt_s:g} s")
    grade = None
    if any(c.has_grade for c in cycles):
        grade = np.concatenate([c.grade for c in cycles])
    labels = None
    if any(c.phase_labels is not None for c in cycles):  # a cycle without phases is one phase, its name
        labels = tuple(label for c in cycles for label in (c.phase_labels or (c.name,) * c.n))
    return Cycle(name, np.concatenate([c.speed_mps for c in cycles]), dt, cycles[0].t0_s, "concatenated",
                 grade_profile=grade, phase_labels=labels)


def grade_from_altitude(altitude_m, speed_mps, dt_s: float, min_distance_m: float = MIN_GRADE_DISTANCE_M):
    """Road grade per sample (fraction) from the altitude at each sample.

    Over interval [k-1, k] the vehicle drives d_k = (v_{k-1} + v_k)/2 dt along the road (the trapezoidal
    distance of ``measures``) and climbs dh_k = h_k - h_{k-1}; the road rises dh_k over a run of
    sqrt(d_k^2 - dh_k^2), so

        grade_k = dh_k / sqrt(d_k^2 - dh_k^2)

    Guarded at standstill: an interval shorter than ``min_distance_m`` (0.5 m) keeps the grade of the
    interval before it (its altitude change, GPS drift at a stop, is dropped); intervals before the
    first long enough one take that one's grade; sample 0 takes the grade of interval 1. A cycle that
    never moves gets zeros. Raises InputError (its ``sample`` is k) where |dh_k| >= d_k.
    """
    h = np.asarray(altitude_m, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    d = 0.5 * (v[1:] + v[:-1]) * dt_s
    dh = np.diff(h)
    moving = d >= min_distance_m
    grade = np.zeros(h.size)
    if not moving.any():
        return grade
    bad = moving & (np.abs(dh) >= d)
    if bad.any():
        k = int(np.flatnonzero(bad)[0]) + 1
        err = InputError(f"sample {k}: the altitude changes by {dh[k - 1]:g} m over {d[k - 1]:.3g} m of road "
                         "(a grade beyond vertical)")
        err.sample = k
        raise err
    per_interval = np.full(d.size, np.nan)
    per_interval[moving] = dh[moving] / np.sqrt(d[moving] ** 2 - dh[moving] ** 2)
    # hold the last grade over standstill intervals; backfill the ones before the first move
    last = np.maximum.accumulate(np.where(moving, np.arange(d.size), -1))
    first = int(np.flatnonzero(moving)[0])
    last[last < 0] = first
    grade[1:] = per_interval[last]
    grade[0] = grade[1]
    return grade


def route_grade_at(distance_m, route_distance_m, route_grade):
    """Grade of a route at the distances ``distance_m``: the route is a table of (distance, grade) rows,
    each grade holding from its distance to the next row's (the last one to the end); before the first
    row the first grade holds."""
    route_distance_m = np.asarray(route_distance_m, dtype=float)
    idx = np.searchsorted(route_distance_m, np.asarray(distance_m, dtype=float), side="right") - 1
    return np.asarray(route_grade, dtype=float)[np.clip(idx, 0, route_distance_m.size - 1)]


def cumulative_distance_m(speed_mps, dt_s: float) -> np.ndarray:
    """Trapezoidal distance from the first sample to each sample, m: ``s_k = sum_{j<=k} (v_{j-1} + v_j)/2
    dt`` (the distance of ``measures``), s_0 = 0."""
    v = np.asarray(speed_mps, dtype=float)
    return np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt_s)))


def with_route_grade(cycle: Cycle, route_distance_m, route_grade, name: str | None = None) -> Cycle:
    """``cycle`` driven along a route given as grade against distance: the speed profile stays against
    time, and the grade of each interval [k-1, k] is the route's grade at the interval's middle, the
    distance driven (s_{k-1} + s_k)/2 with s the trapezoidal distance from the start
    (:func:`route_grade_at`); sample 0 takes the grade at distance 0. ``route_grade`` is a fraction."""
    s = cumulative_distance_m(cycle.speed_mps, cycle.dt_s)
    at = np.concatenate(([0.0], 0.5 * (s[1:] + s[:-1])))
    grade = route_grade_at(at, route_distance_m, route_grade)
    return dataclasses.replace(cycle, name=name or cycle.name, grade_profile=grade)


def parse_route_text(text: str, path: str = "<string>"):
    """A route CSV ``distance_m,grade_pct`` (distances from 0, increasing; grade in percent, each row's
    grade holding to the next row) as (distance_m, grade fraction) arrays. Faults name file and line."""
    rows = csv.reader(io.StringIO(text.lstrip("\ufeff"), newline=None))
    distance, grade = [], []
    header_seen = False
    for line_no, row in _rows_with_errors(rows, path):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if not header_seen:
            if [c.strip().lower() for c in row] != ["distance_m", "grade_pct"]:
                _fail(path, line_no, "expected the header 'distance_m,grade_pct'")
            header_seen = True
            continue
        if len(row) != 2:
            _fail(path, line_no, f"expected 2 values (distance_m, grade_pct), got {len(row)}")
        values = [_number(cell, col, path, line_no) for cell, col in zip(row, ("distance_m", "grade_pct"))]
        if distance and values[0] <= distance[-1]:
            _fail(path, line_no, f"distance_m: {values[0]:g} does not increase")
        if not distance and values[0] != 0.0:
            _fail(path, line_no, "distance_m: the first row must be at 0 m")
        if abs(values[1]) > 100.0 * MAX_GRADE:
            _fail(path, line_no, f"grade_pct: {values[1]:g} is beyond +-{100 * MAX_GRADE:g} %")
        distance.append(values[0])
        grade.append(grade_from_percent(values[1]))
    if not distance:
        _fail(path, None, "no route rows (expected 'distance_m,grade_pct' and at least one row)")
    return np.asarray(distance), np.asarray(grade)


# --------------------------------------------------------------------------------------------- files

def _fail(path, line, fault):
    raise CycleFileError(path, line, fault)


def _check_header(header, path, line_no):
    """Refuse a header that is not ``time_s``, a speed column and optional columns (named faults)."""
    try:
        float(header[0])
        _fail(path, line_no, "no header: the first line must name the columns, e.g. 'time_s,speed_kmh'")
    except ValueError:
        pass
    for sep, sep_name in ((";", "';'"), ("\t", "tabs"), ("|", "'|'")):
        if len(header) == 1 and sep in header[0]:
            _fail(path, line_no, f"columns are separated by {sep_name}; expected commas ('time_s,speed_kmh')")
    if len(header) >= 2 and header[0] in SPEED_COLUMNS and header[1] == "time_s":
        _fail(path, line_no, "columns in the wrong order: expected time_s first, then the speed")
    unknown = [h for h in header if h != "time_s" and h not in SPEED_COLUMNS and h not in OPTIONAL_COLUMNS]
    if (unknown or len(header) < 2 or header[0] != "time_s" or header[1] not in SPEED_COLUMNS
            or any(h not in OPTIONAL_COLUMNS for h in header[2:])):
        what = f"unknown column(s) {', '.join(repr(u) for u in unknown)}" if unknown else f"columns {header!r}"
        _fail(path, line_no, f"{what}: expected 'time_s' and one of {', '.join(SPEED_COLUMNS)} "
              f"(comma-separated), then optionally {', '.join(OPTIONAL_COLUMNS)}")
    extra = header[2:]
    if len(set(extra)) != len(extra):
        _fail(path, line_no, f"a column appears twice: {', '.join(extra)}")
    if "grade_pct" in extra and "altitude_m" in extra:
        _fail(path, line_no, "give the grade as grade_pct or as altitude_m, not both")


def _number(cell, col, path, line_no) -> float:
    try:
        return cell_number(cell)
    except ValueError as err:
        _fail(path, line_no, f"{col}: {err}")


def _parse_row(row, header, scale, path, line_no, previous_t):
    """(t, v [m/s], {optional column: value}) of one data row."""
    if len(row) != len(header):
        _fail(path, line_no, f"expected {len(header)} values ({', '.join(header)}), got {len(row)}")
    t = _number(row[0], header[0], path, line_no)
    v = _number(row[1], header[1], path, line_no)
    if v < 0:
        _fail(path, line_no, f"{header[1]}: negative speed {v:g}")
    if v * scale * KMH_PER_MPS > MAX_SPEED_KMH:
        _fail(path, line_no, f"{header[1]}: speed {v:g} is above {MAX_SPEED_KMH:g} km/h")
    if previous_t is not None and t <= previous_t:
        _fail(path, line_no, f"time_s: {t:g} does not increase (previous row {previous_t:g})")
    extra = {}
    for cell, col in zip(row[2:], header[2:]):
        if col == "phase":
            label = cell.strip()
            fault = phase_label_fault(label) if label else "phase: empty value"
            if fault:
                _fail(path, line_no, fault if fault.startswith("phase") else f"phase {label!r}: {fault}")
            extra[col] = label
            continue
        value = _number(cell, col, path, line_no)
        if col == "grade_pct" and abs(value) > 100.0 * MAX_GRADE:
            _fail(path, line_no, f"grade_pct: {value:g} is beyond +-{100 * MAX_GRADE:g} %")
        extra[col] = value
    return t, v * scale, extra


def _read_rows(text, path):
    """(header, header line, times, speeds [m/s], optional columns {name: list}, line numbers)."""
    rows = csv.reader(io.StringIO(text, newline=None))
    header = None
    header_line = 0
    times, speeds, lines = [], [], []
    columns: dict = {}
    scale = None
    for line_no, row in _rows_with_errors(rows, path):
        if not row or all(not cell.strip() for cell in row):
            continue
        if row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [cell.strip().lower() for cell in row]
            header_line = line_no
            _check_header(header, path, line_no)
            scale = SPEED_COLUMNS[header[1]]
            columns = {col: [] for col in header[2:]}
            continue
        t, v, extra = _parse_row(row, header, scale, path, line_no, times[-1] if times else None)
        times.append(t)
        speeds.append(v)
        lines.append(line_no)
        for col, value in extra.items():
            columns[col].append(value)
    if header is None:
        _fail(path, None, "empty file (only comments or blank lines)")
    if len(times) < MIN_SAMPLES:
        _fail(path, header_line, f"only {len(times)} sample(s); a cycle needs at least {MIN_SAMPLES}")
    return header, header_line, times, speeds, columns, lines


def parse_cycle_text(text: str, path: str = "<string>", resample_dt_s: float | None = None,
                     name: str | None = None) -> Cycle:
    """Parse cycle CSV text. Raises :class:`CycleFileError` naming ``path``, the line and the fault.

    With ``resample_dt_s`` the trace may have a non-uniform step and is interpolated onto that step
    (a grade or an altitude linearly in time, the grade from altitude derived on the new grid; a phase
    label by :func:`labels_at`).
    """
    if text.startswith("\ufeff"):
        text = text[1:]
    if not text.strip():
        _fail(path, None, "empty file (expected a header 'time_s,speed_kmh' and at least 3 rows)")
    if "\x00" in text:
        _fail(path, text[:text.index("\x00")].count("\n") + 1, "NUL byte: not a text CSV file")
    from .distance_cycle import is_distance_based, parse_distance_cycle_text

    if is_distance_based(text):  # distance_m,speed_kmh[,grade_pct][,stop_s]: converted to time
        return parse_distance_cycle_text(text, path, resample_dt_s, name)
    header, header_line, times, speeds, columns, lines = _read_rows(text, path)
    t_arr = np.asarray(times)
    v_arr = np.asarray(speeds)
    steps = np.diff(t_arr)
    dt = (t_arr[-1] - t_arr[0]) / (len(t_arr) - 1)
    bad = np.nonzero(np.abs(steps - steps[0]) > DT_REL_TOL * steps[0] + 1e-9)[0]
    cycle_name = name or Path(path).stem
    if bad.size and resample_dt_s is None:
        k = int(bad[0])
        _fail(path, lines[k + 1], f"non-uniform time step: {steps[k]:g} s here, {steps[0]:g} s at the start "
              f"(resample it onto a uniform step: dynotools resample {path} --step-s 1 -o uniform.csv)")
    t_grid = t_arr
    if bad.size or resample_dt_s is not None:
        # interpolate onto the requested uniform grid
        dt = resample_dt_s
        n_new = resampled_count(t_arr[-1] - t_arr[0], dt)
        if n_new < MIN_SAMPLES:
            _fail(path, None, f"resampled to {dt:g} s the trace has only {n_new} sample(s)")
        t_grid = t_arr[0] + dt * np.arange(n_new)
        v_arr = np.interp(t_grid, t_arr, v_arr)
    grade = None
    if "grade_pct" in columns:
        grade = grade_from_percent(np.interp(t_grid, t_arr, np.asarray(columns["grade_pct"])))
    elif "altitude_m" in columns:
        altitude = np.interp(t_grid, t_arr, np.asarray(columns["altitude_m"]))
        try:
            grade = grade_from_altitude(altitude, v_arr, float(dt))
        except InputError as err:
            k = err.sample
            line = lines[k] if t_grid is t_arr else None
            _fail(path, line, f"altitude_m: the altitude changes by more than the road driven from "
                  f"t = {t_grid[k - 1]:g} to {t_grid[k]:g} s (a grade beyond vertical)")
    labels = None
    if "phase" in columns:
        labels = tuple(columns["phase"]) if t_grid is t_arr else labels_at(t_arr, columns["phase"], t_grid)
    return Cycle(cycle_name, v_arr, float(dt), float(t_arr[0]), str(path), grade_profile=grade,
                 phase_labels=labels)


def _rows_with_errors(rows, path):
    """(line number, row) pairs; a csv module error becomes a CycleFileError at its line."""
    line_no = 0
    while True:
        try:
            row = next(rows)
        except StopIteration:
            return
        except csv.Error as err:
            _fail(path, rows.line_num or line_no + 1, f"malformed CSV: {err}")
        line_no = rows.line_num
        yield line_no, row


def builtin_cycle_names() -> list[str]:
    """Names of the shipped cycles, sorted."""
    return sorted(p.stem for p in cycles_dir().glob("*.csv"))


def builtin_cycle_path(name: str) -> Path | None:
    """Path of a built-in cycle, or None."""
    candidate = cycles_dir() / f"{name.lower()}.csv"
    return candidate if candidate.is_file() else None


def read_text_file(path: Path, what: str) -> str:
    """Read a UTF-8 text file (BOM allowed); a decode or OS error is an InputError naming the file."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise InputError(f"{path}: {size / 2**20:.0f} MiB is too large for a {what} "
                             f"(limit {MAX_FILE_BYTES // 2**20} MiB)")
        data = path.read_bytes()
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected a {what}") from None
    except OSError as err:
        raise InputError(f"{path}: cannot read {what}: {err.strerror}") from None
    if len(data) > MAX_FILE_BYTES:
        raise InputError(f"{path}: {len(data) / 2**20:.0f} MiB is too large for a {what} "
                         f"(limit {MAX_FILE_BYTES // 2**20} MiB)")
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise InputError(f"{path}: UTF-16 text; save the {what} as UTF-8")
    if b"\x00" in data[:4096]:
        raise InputError(f"{path}: binary data, expected a {what} (UTF-8 text)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = data[:err.start].count(b"\n") + 1
        raise CycleFileError(path, line, f"not UTF-8 text (byte 0x{data[err.start]:02x})") from None


def load_cycle(spec, resample_dt_s: float | None = None, columns=None) -> Cycle:
    """Load a cycle from a file or a built-in name.

    A path that exists wins over a built-in name; a name that is neither gives an error listing the
    built-in names. The file's suffix and header pick the reader: MDF4 (``.mf4``, ``.mdf``) and Excel
    (``.xlsx``) files, and CSV files whose header is not the strict one (``;`` separators, other columns,
    units in brackets), are read by :mod:`dynotools.labfiles` (``columns``: a
    :class:`~dynotools.labfiles.LabColumns` naming the time and speed columns, channel or sheet; default
    the one of the active :func:`dynotools.labfiles.reading` block); a strict CSV by
    :func:`parse_cycle_text`.
    """
    if isinstance(spec, Cycle):
        return resample(spec, resample_dt_s) if resample_dt_s else spec
    text_spec = str(spec)
    path = Path(text_spec)
    from .resources import is_procedure_spec

    if is_procedure_spec(text_spec):
        raise InputError(f"{text_spec}: a test procedure (TOML: cycles and soaks in order), not a cycle; "
                         "a procedure is driven by a replay, step by step")
    if path.exists():
        from . import labfiles

        if labfiles.is_lab_path(path) and not path.is_dir():
            return labfiles.load_lab_cycle(path, resample_dt_s, columns)
        text = read_text_file(path, "cycle CSV")
        if not labfiles.is_strict_csv(text, columns):
            return labfiles.load_lab_cycle(path, resample_dt_s, columns, text=text)
        return parse_cycle_text(text, str(path), resample_dt_s)
    builtin = builtin_cycle_path(text_spec)
    if builtin is not None and path.suffix == "":
        cycle = parse_cycle_text(builtin.read_text(encoding="utf-8"), str(builtin), resample_dt_s,
                                 name=builtin.stem)
        return cycle.renamed(source=f"builtin:{builtin.stem}")
    raise InputError(f"{text_spec}: no such file and not a built-in cycle "
                     f"(built-in: {', '.join(builtin_cycle_names())})")


def format_cycle_csv(cycle: Cycle, speed_decimals: int = 6, grade_decimals: int = 6) -> str:
    """CSV text of a cycle: ``time_s,speed_kmh``, then ``grade_pct`` if the cycle carries a grade and
    ``phase`` if it carries phases."""
    out = io.StringIO()
    columns = ["time_s", "speed_kmh"]
    cells = []
    t = cycle.time_s
    v = np.round(cycle.speed_kmh, speed_decimals)
    v[v == 0] = 0.0  # no "-0"
    cells.append([f"{ti:.10g}" for ti in t])
    cells.append([f"{vi:.{speed_decimals}f}" for vi in v])
    if cycle.has_grade:
        g = np.round(cycle.grade * 100.0, grade_decimals)
        g[g == 0] = 0.0
        columns.append("grade_pct")
        cells.append([f"{gi:.{grade_decimals}f}" for gi in g])
    if cycle.phase_labels is not None:
        columns.append("phase")
        cells.append(list(cycle.phase_labels))
    out.write(",".join(columns) + "\n")
    for row in zip(*cells):
        out.write(",".join(row) + "\n")
    return out.getvalue()


def save_cycle(cycle: Cycle, path, speed_decimals: int = 6) -> None:
    """Write the cycle CSV (:func:`format_cycle_csv`) atomically (temporary file, then rename)."""
    text = format_cycle_csv(cycle, speed_decimals)
    with atomic_write(path) as handle:
        handle.write(text)
