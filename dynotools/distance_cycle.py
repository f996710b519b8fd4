"""Distance-based cycles: speed (and grade) against distance, with stops, converted to time and back.

Bus, truck and route-based tests give a cycle as the speed to drive at each point of a route, with
stops of a given dwell time at given distances. The file format::

    distance_m,speed_kmh,grade_pct,stop_s
    0,0,0,20
    50,25,1.5,0
    400,50,1.5,0
    ...

``distance_m`` (increasing), a speed column (``speed_kmh``, ``speed_mps`` or ``speed_mph``, as in a
time-based file), then optionally ``grade_pct`` (percent, the grade of the stretch from the row before
to this row) and ``stop_s`` (a dwell at standstill at this row's distance, s; only on a row at speed 0).
:func:`dynotools.cycle.load_cycle` recognises the header (first column ``distance_m``), so every
command that takes a cycle takes a distance-based file.

The conversion scheme (docs/method.md, "Distance-based cycles"):

- **Between two rows the speed is linear in time** (constant acceleration), so the stretch is driven at
  the mean of its two speeds, the trapezoidal speed: ``dt_i = 2 (s_i - s_{i-1}) / (v_{i-1} + v_i)``.
  This is the inverse of the trapezoidal distance ``ds = (v_{k-1} + v_k)/2 dt`` that ``measures`` and
  the transformation use, so a time-based cycle converted to distance and back is the same cycle; and
  a stretch may start or end at rest (speed linear in distance would need infinite time to leave it).
  A stretch with both speeds 0 cannot be driven and is refused.
- **A stop** holds speed 0 for ``stop_s`` at its row's distance.
- **Resampling**: the trace of row times and speeds is interpolated linearly onto a uniform time grid
  (1 s unless another step is asked for), from the first row to the first grid time at or after the
  last row; the last speed holds beyond it. Linear interpolation is exact between rows; where the
  acceleration changes between two grid times the grid cuts the corner, by up to |delta a| dt / 4 in
  speed and |delta a| dt^2 / 8 in distance per change, so a finer step follows the route more closely.
- **Grade**: grade_k of the interval [t_{k-1}, t_k] is the grade of the stretch (or stop) the vehicle
  is on at the interval's middle, so it stays attached to the route's distance; sample 0 takes the
  first row's grade.

Back from time to distance (:func:`time_to_distance`): one row per sample at the trapezoidal distance
driven, a run of standstill samples becomes one row with ``stop_s`` = its duration, and each row keeps
the grade of the interval into its sample.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cycle import (MAX_GRADE, MAX_SPEED_KMH, MIN_SAMPLES, SPEED_COLUMNS, Cycle, _fail, _number,
                    _rows_with_errors, cumulative_distance_m, resampled_count)
from .physics import grade_from_percent
from .units import KMH_PER_MPS

#: the first column of a distance-based cycle file
DISTANCE_COLUMN = "distance_m"
#: optional columns after the speed
DISTANCE_OPTIONAL_COLUMNS = ("grade_pct", "stop_s")
#: the time step a distance-based cycle is resampled to unless another is asked for, s
DEFAULT_DT_S = 1.0
#: an end this far (a fraction of the step) past a grid time ends the cycle there: the rounding of a file's
#: distances and speeds moves the end time by far less, and it must not add a sample
END_SNAP = 1e-3
#: the longest single stop, s (a day)
MAX_STOP_S = 86400.0

__all__ = ["DistanceProfile", "DISTANCE_COLUMN", "DEFAULT_DT_S", "is_distance_based", "parse_distance_cycle_text",
           "distance_to_time", "time_to_distance", "format_distance_csv", "save_distance_cycle", "cumulative_distance_m"]


@dataclass(frozen=True)
class DistanceProfile:
    """A cycle against distance: rows of distance (m, increasing), speed (m/s), grade of the stretch into
    the row (fraction, or None for a flat profile) and dwell at standstill (s)."""

    distance_m: np.ndarray
    speed_mps: np.ndarray
    grade: np.ndarray | None
    stop_s: np.ndarray

    @property
    def length_m(self) -> float:
        """Distance from the first row to the last, m."""
        return float(self.distance_m[-1] - self.distance_m[0])

    def row_times_s(self) -> tuple:
        """(arrival, departure) time of each row from the first arrival, s: ``dt_i = 2 ds_i / (v_{i-1} +
        v_i)`` per stretch, plus the row's stop."""
        ds = np.diff(self.distance_m)
        v_sum = self.speed_mps[1:] + self.speed_mps[:-1]
        drive = 2.0 * ds / v_sum
        arrival = np.zeros(self.distance_m.size)
        departure = np.zeros(self.distance_m.size)
        departure[0] = self.stop_s[0]
        for i in range(1, arrival.size):  # a stop delays every later row
            arrival[i] = departure[i - 1] + drive[i - 1]
            departure[i] = arrival[i] + self.stop_s[i]
        return arrival, departure


def is_distance_based(text: str) -> bool:
    """True if the first line that is not blank or a comment starts with the ``distance_m`` column."""
    for line in io.StringIO(text.lstrip("\ufeff")):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        return stripped.split(",")[0].strip().strip('"').lower() == DISTANCE_COLUMN
    return False


def _check_header(header, path, line_no):
    if len(header) < 2 or header[0] != DISTANCE_COLUMN or header[1] not in SPEED_COLUMNS or any(
            h not in DISTANCE_OPTIONAL_COLUMNS for h in header[2:]) or len(set(header)) != len(header):
        _fail(path, line_no, f"columns {','.join(header)}: a distance-based cycle has '{DISTANCE_COLUMN}', one of "
              f"{', '.join(SPEED_COLUMNS)}, then optionally {', '.join(DISTANCE_OPTIONAL_COLUMNS)} (comma-separated)")


def _parse_rows(text: str, path: str):
    """(header, {column: list}, line numbers) of a distance-based cycle CSV; faults name file and line."""
    rows = csv.reader(io.StringIO(text.lstrip("\ufeff"), newline=None))
    header, header_line, lines = None, None, []
    columns: dict = {}
    for line_no, row in _rows_with_errors(rows, path):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [c.strip().lower() for c in row]
            header_line = line_no
            _check_header(header, path, line_no)
            columns = {col: [] for col in header}
            continue
        if len(row) != len(header):
            _fail(path, line_no, f"expected {len(header)} values ({', '.join(header)}), got {len(row)}")
        for cell, col in zip(row, header):
            columns[col].append(_number(cell, col, path, line_no))
        lines.append(line_no)
    if header is None:
        _fail(path, None, "empty file (only comments or blank lines)")
    if len(lines) < 2:
        _fail(path, header_line, f"only {len(lines)} row(s); a distance-based cycle needs at least 2")
    return header, columns, lines


def _profile_from_columns(header, columns, lines, path) -> DistanceProfile:
    """Check the rows (faults name the line) and build the profile in SI units."""
    distance = np.asarray(columns[DISTANCE_COLUMN])
    speed_col = header[1]
    speed = np.asarray(columns[speed_col]) * SPEED_COLUMNS[speed_col]
    stop = np.asarray(columns.get("stop_s", np.zeros(distance.size)), dtype=float)
    checks = [
        (distance < 0, lambda i: f"{DISTANCE_COLUMN}: negative distance {distance[i]:g}"),
        (np.r_[False, np.diff(distance) <= 0],
         lambda i: f"{DISTANCE_COLUMN}: {distance[i]:g} does not increase (previous row {distance[i - 1]:g}); "
                   "a stop is one row with stop_s"),
        (speed < 0, lambda i: f"{speed_col}: negative speed {columns[speed_col][i]:g}"),
        (speed * KMH_PER_MPS > MAX_SPEED_KMH, lambda i: f"{speed_col}: speed {columns[speed_col][i]:g} is above "
                                                        f"{MAX_SPEED_KMH:g} km/h"),
        ((stop < 0) | (stop > MAX_STOP_S), lambda i: f"stop_s: {stop[i]:g} is not a dwell time in 0..{MAX_STOP_S:g} s"),
        ((stop > 0) & (speed > 0), lambda i: f"stop_s: a stop needs speed 0 on its row, got {columns[speed_col][i]:g}"),
        (np.r_[False, (speed[1:] == 0) & (speed[:-1] == 0)],
         lambda i: f"the {distance[i] - distance[i - 1]:g} m from {distance[i - 1]:g} m cannot be driven at speed 0 "
                   "(give a speed > 0, or one row with stop_s for a stop)"),
    ]
    grade = None
    if "grade_pct" in columns:
        grade_pct = np.asarray(columns["grade_pct"])
        checks.append((np.abs(grade_pct) > 100.0 * MAX_GRADE,
                       lambda i: f"grade_pct: {grade_pct[i]:g} is beyond +-{100 * MAX_GRADE:g} %"))
        grade = grade_from_percent(grade_pct)
    for bad, message in checks:
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            _fail(path, lines[i], message(i))
    return DistanceProfile(distance, speed, grade, stop)


def distance_to_time(profile: DistanceProfile, dt_s: float = DEFAULT_DT_S, name: str = "cycle",
                     source: str = "") -> Cycle:
    """The time-based cycle that drives ``profile``, on a uniform step ``dt_s`` (module docstring: speed
    linear in time between rows, stops at standstill, linear resampling, grade by the distance at each
    interval's middle). ``meta['route_distance_m']`` is the profile's length."""
    arrival, departure = profile.row_times_s()
    # the trace's corners: each row's arrival, and the end of its stop
    has_stop = profile.stop_s > 0
    corner_t = np.concatenate((arrival, departure[has_stop]))
    corner_v = np.concatenate((profile.speed_mps, np.zeros(int(has_stop.sum()))))
    order = np.argsort(corner_t, kind="stable")
    corner_t, corner_v = corner_t[order], corner_v[order]
    end_s = float(departure[-1])
    n = resampled_count(math.ceil(end_s / dt_s - END_SNAP) * dt_s, dt_s, "distance-based cycle")
    if n < MIN_SAMPLES:
        n = MIN_SAMPLES
    t = dt_s * np.arange(n)
    speed = np.interp(t, corner_t, corner_v)
    grade = None
    if profile.grade is not None:
        mid = np.concatenate(([0.0], 0.5 * (t[1:] + t[:-1])))
        row = np.clip(np.searchsorted(departure, mid, side="left"), 0, departure.size - 1)
        grade = profile.grade[row]
    return Cycle(name, speed, float(dt_s), 0.0, source, meta={"route_distance_m": profile.length_m},
                 grade_profile=grade)


def time_to_distance(cycle: Cycle) -> DistanceProfile:
    """``cycle`` against distance: a row per sample at its trapezoidal distance (:func:`cumulative_distance_m`),
    a run of standstill samples as one row with the run's duration as ``stop_s``, each row with the grade
    of the interval into its sample (the first sample of a stop for a stop row)."""
    v = cycle.speed_mps
    s = cumulative_distance_m(v, cycle.dt_s)
    still = v <= 0.0
    # a standstill sample that follows another one joins its stop row
    joins = np.r_[False, still[1:] & still[:-1]]
    keep = ~joins
    row_of = np.cumsum(keep) - 1
    stop = np.zeros(int(keep.sum()))
    np.add.at(stop, row_of[joins], cycle.dt_s)
    grade = cycle.grade[keep] if cycle.has_grade else None
    return DistanceProfile(s[keep], v[keep].copy(), grade, stop)


def parse_distance_cycle_text(text: str, path: str = "<string>", dt_s: float | None = None,
                              name: str | None = None) -> Cycle:
    """Parse a distance-based cycle CSV and convert it to time (:func:`distance_to_time`) on a step of
    ``dt_s`` (default :data:`DEFAULT_DT_S`). Raises :class:`~dynotools.errors.CycleFileError` naming the
    file, the line and the fault."""
    header, columns, lines = _parse_rows(text, path)
    profile = _profile_from_columns(header, columns, lines, path)
    return distance_to_time(profile, DEFAULT_DT_S if dt_s is None else dt_s, name or Path(path).stem, str(path))


def format_distance_csv(cycle_or_profile, speed_decimals: int = 6, distance_decimals: int = 9) -> str:
    """CSV text ``distance_m,speed_kmh[,grade_pct],stop_s`` of a profile, or of a time-based cycle
    converted by :func:`time_to_distance`. Distances carry 9 decimals (nm) so that reading the file back
    gives the time-based cycle to within its own file rounding (1e-6 km/h)."""
    profile = cycle_or_profile if isinstance(cycle_or_profile, DistanceProfile) else time_to_distance(cycle_or_profile)
    columns = ["distance_m", "speed_kmh"] + (["grade_pct"] if profile.grade is not None else []) + ["stop_s"]
    out = io.StringIO()
    out.write(",".join(columns) + "\n")
    speed = np.round(profile.speed_mps * KMH_PER_MPS, speed_decimals) + 0.0
    for i in range(profile.distance_m.size):
        cells = [f"{profile.distance_m[i]:.{distance_decimals}f}", f"{speed[i]:.{speed_decimals}f}"]
        if profile.grade is not None:
            cells.append(f"{round(profile.grade[i] * 100.0, 6) + 0.0:.6f}")
        cells.append(f"{profile.stop_s[i]:.10g}")
        out.write(",".join(cells) + "\n")
    return out.getvalue()


def save_distance_cycle(cycle_or_profile, path) -> None:
    """Write :func:`format_distance_csv` of a cycle or profile atomically (temporary file, then rename)."""
    from .fileio import atomic_write

    text = format_distance_csv(cycle_or_profile)
    with atomic_write(path) as handle:
        handle.write(text)
