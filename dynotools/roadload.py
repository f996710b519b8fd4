"""Road load from coastdowns, and the dynamometer setting that reproduces it.

A vehicle coasting in neutral on a level road decelerates under its road load alone,

    (m + m_r) dv/dt = -F(v),        F(v) = f0 + f1 v + f2 v^2           [N, v in m/s]

(m the test mass, m_r the equivalent mass of the parts that rotate with the wheels), so the times a
coastdown takes between speeds give F. This module follows the coastdown method of UN GTR No. 15,
Annex 4 [1]_ (the same arithmetic as SAE J2263 [2]_ and, for one speed interval, SAE J1263 [3]_):

1. Reference speeds v_j (130, 120, ..., 20 km/h) and a half-width dv = 5 km/h (Annex 4,
   paras. 4.3.1.1 and 4.3.1.3): in each run the coastdown time Delta t_j is the time from v_j + dv to
   v_j - dv.
2. Runs are made in pairs, one in each direction (a, b) of the track (para. 4.3.1.3): the pair's time is
   the harmonised (harmonic) mean Delta t_ji = 2 / (1/Delta t_aji + 1/Delta t_bji), and the average
   coastdown time is the arithmetic mean over the n pairs, Delta t_j = (1/n) sum_i Delta t_ji
   (para. 4.3.1.4.2). The harmonic mean of two times is the arithmetic mean of the two decelerations,
   so a constant force that helps one direction and hinders the other (a slight grade, a steady tail
   wind's share) cancels (to within the method's own approximation below): the regulation averages the
   *forces* of the two directions, through the times.
3. The road load at v_j (para. 4.3.1.4.4):

       F_j = (m + m_r) 2 dv / Delta t_j

   (the regulation writes it with speeds in km/h, hence its factor 1/3.6; here dv is in m/s). F_j is
   the harmonic mean of F over [v_j - dv, v_j + dv], not F(v_j) itself: for a car's road load the two
   differ by under 1 N (0.1 %) at dv = 5 km/h, and the regulation accepts that.
4. f0, f1, f2 by least squares of F_j against v_j (para. 4.3.1.4.4).

Statistical precision (para. 4.3.1.4.2): p_j = t sigma_j / (sqrt(n) Delta t_j), with sigma_j the
standard deviation of the n pair times and t Student's two-sided 95 % coefficient for n - 1 degrees of
freedom (the regulation's table of t against n); the regulation asks for enough pairs that p_j <= 3 %.

Dynamometer setting (Annex 4, para. 8.1.3.4, the iterative method): the dyno is set with coefficients
(A_d, B_d, C_d); a coastdown of the vehicle on the dyno measures (A_s, B_s, C_s), the dyno's set load plus
the vehicle's own losses on the rollers. Against the target road load (A_t, B_t, C_t) = (f0, f1, f2) the
next setting is

    F*_dj = F_dj - (F_sj - F_tj)    at every reference speed, i.e.
    A*_d = A_d - (A_s - A_t),  B*_d = B_d - (B_s - B_t),  C*_d = C_d - (C_s - C_t)

(the forces are quadratics in v, so correcting the forces at the reference speeds and refitting is the
same as correcting each coefficient). The setting is accepted when the measured forces are within
+-10 N of the target at every reference speed (para. 8.1.3.4.2). The regulation's initial setting is
A_d = 0.5 A_t, B_d = 0.2 B_t, C_d = C_t (:func:`initial_dyno_setting`).

The method is restated in docs/method.md (section "Road load from coastdowns"); the road load itself is
:func:`dynotools.physics.road_load_n`, which this module evaluates and never restates.

Coastdown CSV (one file, any number of runs)::

    time_s,speed_kmh,run,direction
    0.0,140.02,1,a
    0.1,139.83,1,a
    ...
    0.0,140.01,2,b

``speed_kmh`` may be ``speed_mps`` or ``speed_mph`` (by header name, as in cycle files). ``run`` (any
label) and ``direction`` (``a`` or ``b``) are optional: without ``run`` the file is one run, without
``direction`` every run is direction ``a``. Rows of a run are contiguous and their time increases
(any step, any origin). The k-th run in direction a pairs with the k-th in direction b, so a file with
both directions must have as many runs in each. A file with one direction only is a dyno coastdown (no
track direction): its runs are averaged arithmetically. Anything else is an :class:`InputError` naming
the file, the line and the column.

References
----------
.. [1] UN Global Technical Regulation No. 15, Worldwide harmonized Light vehicles Test Procedure (WLTP),
   ECE/TRANS/180/Add.15 and amendments, Annex 4 "Road load and dynamometer setting": para. 4.3.1
   (coastdown method), para. 8.1.3 (dynamometer setting by coastdown).
.. [2] SAE J2263, Road Load Measurement Using Onboard Anemometry and Coastdown Techniques (115 to
   15 km/h, effective mass 1.03 M for a light-duty vehicle by default).
.. [3] SAE J1263, Road Load Measurement and Dynamometer Simulation Using Coastdown Techniques.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from . import physics
from .errors import InputError, cell_number
from .fileio import atomic_write
from .units import KMH_PER_MPS, MPH_TO_MPS

__all__ = [
    "REFERENCE_SPEEDS_KMH", "DELTA_V_KMH", "DYNO_TOLERANCE_N", "PRECISION_LIMIT", "CoastdownRun", "Coastdown",
    "parse_coastdown_text", "load_coastdown", "format_coastdown_csv", "save_coastdown", "add_speed_noise",
    "crossing_time_s", "coastdown_times_s", "average_coastdown_times", "coastdown_force_n", "fit_road_load",
    "RoadLoadFit", "fit_coastdown", "initial_dyno_setting", "next_dyno_setting", "dyno_setting_errors",
    "road_load_force_n", "vehicle_toml_text", "dyno_setting_toml_text", "parse_dyno_setting", "student_t95",
]

#: reference speeds of the coastdown, km/h (GTR 15 Annex 4 para. 4.3.1.1: 20 to 130 km/h, steps <= 20 km/h)
REFERENCE_SPEEDS_KMH = (130.0, 120.0, 110.0, 100.0, 90.0, 80.0, 70.0, 60.0, 50.0, 40.0, 30.0, 20.0)
#: half-width of each speed interval, km/h: the coastdown time runs from v_j + dv to v_j - dv
DELTA_V_KMH = 5.0
#: accepted difference between the measured and the target road load on the dyno, N (para. 8.1.3.4.2)
DYNO_TOLERANCE_N = 10.0
#: statistical precision the regulation asks of the average coastdown time (para. 4.3.1.4.2)
PRECISION_LIMIT = 0.03
#: half-width of the time window in which a crossing of a speed level is fitted by a line, s
CROSSING_HALF_WINDOW_S = 1.0
#: the least number of reference speeds a fit of three coefficients accepts
MIN_REFERENCE_SPEEDS = 3

DIRECTIONS = ("a", "b")
_SPEED_COLUMNS = {"speed_kmh": 1.0 / KMH_PER_MPS, "speed_mps": 1.0, "speed_mph": MPH_TO_MPS}
_OPTIONAL_COLUMNS = ("run", "direction")
#: Student's two-sided 95 % t for n - 1 degrees of freedom, by n (the regulation tabulates the same)
_STUDENT_T95 = {2: 12.706, 3: 4.303, 4: 3.182, 5: 2.776, 6: 2.571, 7: 2.447, 8: 2.365, 9: 2.306, 10: 2.262,
                11: 2.228, 12: 2.201, 13: 2.179, 14: 2.160, 15: 2.145, 16: 2.131, 17: 2.120, 18: 2.110,
                19: 2.101, 20: 2.093}


def student_t95(n: int) -> float:
    """Student's two-sided 95 % coefficient for ``n`` samples (n - 1 degrees of freedom); 1.96 beyond 20.

    >>> student_t95(3)
    4.303
    """
    if n < 2:
        raise ValueError("a precision needs at least 2 samples")
    return _STUDENT_T95.get(int(n), 1.96)


# ------------------------------------------------------------------------------------------ data

@dataclass(frozen=True)
class CoastdownRun:
    """One coastdown: times (s, any origin) and speeds (m/s), a run label and a direction (``a``/``b``)."""

    run: str
    direction: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    line: int = 0

    @property
    def speed_kmh(self) -> np.ndarray:
        return self.speed_mps * KMH_PER_MPS


@dataclass(frozen=True)
class Coastdown:
    """The runs of a coastdown test, in file order, and where they came from."""

    runs: tuple
    source: str = ""

    def by_direction(self, direction: str) -> list:
        return [r for r in self.runs if r.direction == direction]

    @property
    def pairs(self) -> list | None:
        """(run a, run b) pairs in order, or None when only one direction was driven (a dyno)."""
        a, b = self.by_direction("a"), self.by_direction("b")
        if not a or not b:
            return None
        return list(zip(a, b))


def _fail(path, line, column, fault):
    where = f"{path}:{line}" if line is not None else str(path)
    col = f": column '{column}'" if column else ""
    raise InputError(f"{where}{col}: {fault}")


def _header(row, path, line_no):
    header = [cell.strip().lower() for cell in row]
    if len(header) == 1 and any(sep in header[0] for sep in ";\t|"):
        _fail(path, line_no, None, "columns must be separated by commas ('time_s,speed_kmh,run,direction')")
    if len(set(header)) != len(header):
        _fail(path, line_no, None, f"a column appears twice in the header {header!r}")
    speed = [h for h in header if h in _SPEED_COLUMNS]
    unknown = [h for h in header if h != "time_s" and h not in _SPEED_COLUMNS and h not in _OPTIONAL_COLUMNS]
    if unknown or "time_s" not in header or len(speed) != 1:
        what = f"unknown column {unknown[0]!r}" if unknown else f"columns {header!r}"
        _fail(path, line_no, None, f"{what}: expected 'time_s', one of {', '.join(_SPEED_COLUMNS)}, and "
              "optionally 'run' and 'direction' (e.g. 'time_s,speed_kmh,run,direction')")
    return header, speed[0]


def _number(cell, path, line_no, column):
    try:
        return cell_number(cell)
    except ValueError as err:
        _fail(path, line_no, column, str(err))


def _rows(text, path):
    reader = csv.reader(io.StringIO(text, newline=None))
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as err:
            _fail(path, reader.line_num, None, f"malformed CSV: {err}")
        yield reader.line_num, row


def _row_values(row, header, speed_col, path, line_no):
    """(time s, speed m/s, run label, direction) of one data row, each checked."""
    if len(row) != len(header):
        _fail(path, line_no, None, f"expected {len(header)} values ({','.join(header)}), got {len(row)}")
    cells = dict(zip(header, row))
    t = _number(cells["time_s"], path, line_no, "time_s")
    v = _number(cells[speed_col], path, line_no, speed_col)
    if v < 0:
        _fail(path, line_no, speed_col, f"negative speed {v:g}")
    speed_mps = v * _SPEED_COLUMNS[speed_col]
    if speed_mps * KMH_PER_MPS > 500.0:
        _fail(path, line_no, speed_col, f"speed {v:g} is above 500 km/h")
    run = cells.get("run", "1").strip()
    if not run:
        _fail(path, line_no, "run", "empty value (a run label, e.g. 1)")
    direction = cells.get("direction", "a").strip().lower()
    if direction not in DIRECTIONS:
        _fail(path, line_no, "direction", f"{cells['direction'].strip()!r}: expected 'a' or 'b' "
              "(the two directions of the track)")
    return t, speed_mps, run, direction


def _add_row(runs: dict, previous_run, values, path, line_no) -> None:
    """Append a row's values to its run in ``runs`` (label -> rows, in file order); a run's rows must be
    together, in one direction, in increasing time."""
    t, speed_mps, run, direction = values
    if run not in runs:
        runs[run] = {"direction": direction, "t": [], "v": [], "line": line_no}
    elif previous_run != run:
        _fail(path, line_no, "run", f"run {run!r} continues here after other rows: the rows of a run "
              f"must be together (it started at line {runs[run]['line']})")
    entry = runs[run]
    if direction != entry["direction"]:
        _fail(path, line_no, "direction", f"run {run!r} changes direction from {entry['direction']!r} "
              f"to {direction!r}: give each direction its own run label")
    if entry["t"] and t <= entry["t"][-1]:
        _fail(path, line_no, "time_s", f"{t:g} does not increase within run {run!r} "
              f"(previous row {entry['t'][-1]:g})")
    entry["t"].append(t)
    entry["v"].append(speed_mps)


def _coastdown(runs: dict, path) -> Coastdown:
    """The :class:`Coastdown` of the runs read, each of at least 3 rows, as many in each direction."""
    result = []
    for run, entry in runs.items():
        if len(entry["t"]) < 3:
            _fail(path, entry["line"], "run", f"run {run!r} has {len(entry['t'])} row(s); a coastdown needs "
                  "at least 3")
        result.append(CoastdownRun(run, entry["direction"], np.asarray(entry["t"]), np.asarray(entry["v"]),
                                   entry["line"]))
    coastdown = Coastdown(tuple(result), str(path))
    a, b = coastdown.by_direction("a"), coastdown.by_direction("b")
    if a and b and len(a) != len(b):
        _fail(path, None, "direction", f"{len(a)} run(s) in direction a but {len(b)} in direction b: the "
              "coastdown method pairs one run in each direction")
    return coastdown


def parse_coastdown_text(text: str, path: str = "<string>") -> Coastdown:
    """Parse coastdown CSV text (format in the module docstring); errors name path, line and column."""
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\x00" in text:
        _fail(path, text[:text.index("\x00")].count("\n") + 1, None, "NUL byte: not a text CSV file")
    header = speed_col = previous_run = None
    runs: dict = {}
    for line_no, row in _rows(text, path):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header, speed_col = _header(row, path, line_no)
            continue
        values = _row_values(row, header, speed_col, path, line_no)
        _add_row(runs, previous_run, values, path, line_no)
        previous_run = values[2]
    if header is None:
        _fail(path, None, None, "empty file (expected a header 'time_s,speed_kmh,run,direction' and rows)")
    if not runs:
        _fail(path, None, None, "no data rows after the header")
    return _coastdown(runs, path)


def load_coastdown(path) -> Coastdown:
    """Read a coastdown CSV file (:func:`parse_coastdown_text`)."""
    from pathlib import Path

    from .cycle import read_text_file

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such coastdown file")
    return parse_coastdown_text(read_text_file(path, "coastdown CSV"), str(path))


def format_coastdown_csv(coastdown: Coastdown, speed_decimals: int = 4) -> str:
    """``time_s,speed_kmh,run,direction`` text of a coastdown."""
    out = io.StringIO()
    out.write("time_s,speed_kmh,run,direction\n")
    for run in coastdown.runs:
        v = np.round(run.speed_kmh, speed_decimals)
        v[v == 0] = 0.0
        for t, vk in zip(run.time_s, v):
            out.write(f"{t:.10g},{vk:.{speed_decimals}f},{run.run},{run.direction}\n")
    return out.getvalue()


def save_coastdown(coastdown: Coastdown, path, speed_decimals: int = 4) -> None:
    """Write a coastdown CSV atomically (:func:`dynotools.fileio.atomic_write`)."""
    text = format_coastdown_csv(coastdown, speed_decimals)
    with atomic_write(path) as handle:
        handle.write(text)


def add_speed_noise(coastdown: Coastdown, sigma_kmh: float, seed: int = 0) -> Coastdown:
    """The coastdown with independent Gaussian noise of ``sigma_kmh`` (km/h) on every speed sample.

    Seeded (``numpy.random.default_rng(seed)``), so the same call gives the same data; speeds stay >= 0.
    """
    if not (math.isfinite(sigma_kmh) and sigma_kmh >= 0):
        raise InputError(f"speed noise sigma must be a finite number >= 0 km/h, got {sigma_kmh!r}")
    rng = np.random.default_rng(seed)
    runs = []
    for run in coastdown.runs:
        noisy = run.speed_mps + rng.normal(0.0, sigma_kmh / KMH_PER_MPS, run.speed_mps.shape)
        runs.append(CoastdownRun(run.run, run.direction, run.time_s, np.maximum(noisy, 0.0), run.line))
    return Coastdown(tuple(runs), coastdown.source)


# ------------------------------------------------------------------------------------------ times

def crossing_time_s(time_s, speed_mps, level_mps, half_window_s: float = CROSSING_HALF_WINDOW_S) -> float:
    """The time at which a coastdown passes ``level_mps`` (s), or NaN if it never does.

    The first sample at or below the level after one above it gives a first estimate (linear
    interpolation); a straight line fitted by least squares to the speeds within ``half_window_s`` of it
    then gives the time at which that line meets the level (twice, to centre the window). With clean data
    this is the interpolated crossing; with noisy speeds it is not biased towards the first noise spike
    that reaches the level.

    Examples
    --------
    >>> t = np.arange(0.0, 10.0, 0.1)
    >>> round(crossing_time_s(t, 30.0 - 0.5 * t, 28.0), 6)
    4.0
    """
    t = np.asarray(time_s, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    above = np.flatnonzero(v > level_mps)
    if above.size == 0:
        return math.nan
    below = np.flatnonzero((v <= level_mps) & (np.arange(v.size) > above[0]))
    if below.size == 0:
        return math.nan
    k = int(below[0])
    estimate = t[k - 1] + (level_mps - v[k - 1]) * (t[k] - t[k - 1]) / (v[k] - v[k - 1])
    for _ in range(2):
        window = np.abs(t - estimate) <= half_window_s
        if window.sum() < 3:
            break
        slope, intercept = np.polyfit(t[window], v[window], 1)
        if not slope < 0:
            break
        estimate = (level_mps - intercept) / slope
    return float(estimate)


def coastdown_times_s(run: CoastdownRun, reference_speeds_mps, delta_v_mps: float) -> np.ndarray:
    """Delta t_j of one run: from v_j + dv to v_j - dv at each reference speed (s; NaN where the run does
    not cover the interval). GTR 15 Annex 4 para. 4.3.1.3."""
    out = []
    for v in np.atleast_1d(reference_speeds_mps):
        t_hi = crossing_time_s(run.time_s, run.speed_mps, v + delta_v_mps)
        t_lo = crossing_time_s(run.time_s, run.speed_mps, v - delta_v_mps)
        out.append(t_lo - t_hi if t_lo > t_hi else math.nan)
    return np.asarray(out)


def average_coastdown_times(coastdown: Coastdown, reference_speeds_mps, delta_v_mps: float) -> SimpleNamespace:
    """The average coastdown time per reference speed, and its statistical precision.

    With pairs (both directions): Delta t_ji = 2 / (1/Delta t_aji + 1/Delta t_bji) for pair i, and
    Delta t_j = mean_i Delta t_ji (GTR 15 Annex 4 para. 4.3.1.4.2). With one direction (a dyno): the
    mean of the runs' times. Precision p_j = t sigma_j / (sqrt(n) Delta t_j), NaN for n < 2.

    Returns a namespace with ``mean_s`` (j), ``samples_s`` (n x j: the pair or run times), ``n`` and
    ``precision`` (j), and ``per_run_s`` (run label -> times).
    """
    per_run = {r.run: coastdown_times_s(r, reference_speeds_mps, delta_v_mps) for r in coastdown.runs}
    pairs = coastdown.pairs
    if pairs is None:
        samples = np.array([per_run[r.run] for r in coastdown.runs])
    else:
        samples = np.array([2.0 / (1.0 / per_run[a.run] + 1.0 / per_run[b.run]) for a, b in pairs])
    n = samples.shape[0]
    mean = samples.mean(axis=0)
    if n >= 2:
        precision = student_t95(n) * samples.std(axis=0, ddof=1) / (math.sqrt(n) * mean)
    else:
        precision = np.full(mean.shape, math.nan)
    return SimpleNamespace(mean_s=mean, samples_s=samples, n=n, precision=precision, per_run_s=per_run)


def coastdown_force_n(delta_t_s, effective_mass_kg: float, delta_v_mps: float):
    """Road load from a coastdown time, F_j = (m + m_r) 2 dv / Delta t_j (N); GTR 15 Annex 4 para. 4.3.1.4.4.

    ``effective_mass_kg`` is m + m_r (kg), ``delta_v_mps`` the half-width dv (m/s), ``delta_t_s`` s.

    >>> round(float(coastdown_force_n(10.0, 1600.0, 5.0 / 3.6)), 3)
    444.444
    """
    return effective_mass_kg * 2.0 * delta_v_mps / np.asarray(delta_t_s, dtype=float)


def fit_road_load(speed_mps, force_n, f1_nonnegative: bool = False):
    """Least-squares f0 [N], f1 [N/(m/s)], f2 [N/(m/s)^2] of F(v) = f0 + f1 v + f2 v^2 through (v_j, F_j).

    With ``f1_nonnegative`` a fit whose f1 comes out below 0 is redone with f1 = 0 (f0 and f2 alone):
    vehicle files hold f1 >= 0. Returns ``(f0, f1, f2, f1_fixed_at_zero)``.

    >>> v = np.array([10.0, 20.0, 30.0])
    >>> [round(c, 6) for c in fit_road_load(v, 100 + 2 * v + 0.5 * v ** 2)[:3]]
    [100.0, 2.0, 0.5]
    """
    v = np.asarray(speed_mps, dtype=float)
    f = np.asarray(force_n, dtype=float)
    basis = np.column_stack([np.ones_like(v), v, v * v])
    (f0, f1, f2), *_ = np.linalg.lstsq(basis, f, rcond=None)
    if f1_nonnegative and f1 < 0:
        (f0, f2), *_ = np.linalg.lstsq(basis[:, [0, 2]], f, rcond=None)
        return float(f0), 0.0, float(f2), True
    return float(f0), float(f1), float(f2), False


# ------------------------------------------------------------------------------------------ the fit

@dataclass(frozen=True)
class RoadLoadFit:
    """Result of :func:`fit_coastdown`: coefficients (SI) and the per-speed table behind them."""

    f0_n: float
    f1_n_per_mps: float
    f2_n_per_mps2: float
    f1_fixed_at_zero: bool
    mass_kg: float
    effective_mass_kg: float
    reference_speeds_mps: np.ndarray
    delta_v_mps: float
    mean_time_s: np.ndarray
    force_n: np.ndarray
    precision: np.ndarray
    n: int
    paired: bool
    skipped_kmh: tuple = field(default=())

    @property
    def rotating_inertia_factor(self) -> float:
        return self.effective_mass_kg / self.mass_kg

    @property
    def coefficients(self) -> tuple:
        """(f0, f1, f2) in N, N/(m/s), N/(m/s)^2."""
        return (self.f0_n, self.f1_n_per_mps, self.f2_n_per_mps2)

    def road_load_n(self, speed_mps):
        """The fitted F(v) (N), by :func:`road_load_force_n`."""
        return road_load_force_n(self.coefficients, speed_mps)

    @property
    def residuals_n(self) -> np.ndarray:
        """F_j - F_fit(v_j), N."""
        return self.force_n - self.road_load_n(self.reference_speeds_mps)

    def report(self) -> dict:
        """A plain dict (km/h at the edges) for JSON and tables."""
        residuals = self.residuals_n
        rows = [{"speed_kmh": float(v * KMH_PER_MPS), "coastdown_time_s": float(t), "force_n": float(f),
                 "fitted_force_n": float(f - r), "residual_n": float(r),
                 "precision": None if math.isnan(p) else float(p)}
                for v, t, f, r, p in zip(self.reference_speeds_mps, self.mean_time_s, self.force_n, residuals,
                                         self.precision)]
        precisions = [row["precision"] for row in rows if row["precision"] is not None]
        return {
            "f0_n": self.f0_n, "f1_n_per_mps": self.f1_n_per_mps, "f2_n_per_mps2": self.f2_n_per_mps2,
            "f1_fixed_at_zero": self.f1_fixed_at_zero,
            "mass_kg": self.mass_kg, "effective_mass_kg": self.effective_mass_kg,
            "rotating_inertia_factor": self.rotating_inertia_factor,
            "delta_v_kmh": self.delta_v_mps * KMH_PER_MPS, "averaging": "harmonic mean of each pair's times, "
            "arithmetic mean over pairs" if self.paired else "arithmetic mean of the runs' times (one direction)",
            "pairs" if self.paired else "runs": self.n,
            "rms_residual_n": float(np.sqrt(np.mean(residuals ** 2))),
            "max_abs_residual_n": float(np.max(np.abs(residuals))),
            "precision_limit": PRECISION_LIMIT,
            "precision_ok": bool(max(precisions) <= PRECISION_LIMIT) if precisions else None,
            "skipped_speeds_kmh": list(self.skipped_kmh),
            "speeds": rows,
        }


def fit_coastdown(coastdown: Coastdown, mass_kg: float, rotating_mass_kg: float = 0.0,
                  reference_speeds_kmh=REFERENCE_SPEEDS_KMH, delta_v_kmh: float = DELTA_V_KMH,
                  f1_nonnegative: bool = True) -> RoadLoadFit:
    """Fit f0, f1, f2 from a coastdown by GTR 15 Annex 4 para. 4.3.1.4 (steps 1-4 of the module docstring).

    Parameters
    ----------
    coastdown : Coastdown
        The runs (:func:`load_coastdown`).
    mass_kg : float
        Test mass m, kg (the regulation's average test mass m_av).
    rotating_mass_kg : float, default 0
        Equivalent mass m_r of the parts rotating with the wheels, kg; F_j uses m + m_r.
    reference_speeds_kmh : sequence of float
        Reference speeds v_j, km/h. A speed whose interval [v_j - dv, v_j + dv] some run does not cover is
        left out (and listed in ``skipped_kmh``); at least 3 must remain.
    delta_v_kmh : float, default 5
        Half-width dv of the interval, km/h.
    f1_nonnegative : bool, default True
        Refit with f1 = 0 if f1 comes out negative (vehicle files hold f1 >= 0).

    Returns
    -------
    RoadLoadFit

    Raises
    ------
    InputError
        Bad masses, too few usable reference speeds, or a fit with f0 or f2 below zero.
    """
    if not (math.isfinite(mass_kg) and mass_kg > 0):
        raise InputError(f"test mass must be a finite number > 0 kg, got {mass_kg!r}")
    if not (math.isfinite(rotating_mass_kg) and rotating_mass_kg >= 0):
        raise InputError(f"rotating mass must be a finite number >= 0 kg, got {rotating_mass_kg!r}")
    if not (math.isfinite(delta_v_kmh) and 0 < delta_v_kmh <= 20):
        raise InputError(f"speed interval half-width must be in (0, 20] km/h, got {delta_v_kmh!r}")
    speeds_kmh = np.asarray(sorted({float(v) for v in reference_speeds_kmh}, reverse=True))
    if speeds_kmh.size == 0 or np.any(speeds_kmh - delta_v_kmh <= 0):
        raise InputError(f"reference speeds must each be above the half-width {delta_v_kmh:g} km/h")
    dv = delta_v_kmh / KMH_PER_MPS
    times = average_coastdown_times(coastdown, speeds_kmh / KMH_PER_MPS, dv)
    usable = np.all(np.isfinite(times.samples_s), axis=0)
    skipped = tuple(float(v) for v in speeds_kmh[~usable])
    if usable.sum() < MIN_REFERENCE_SPEEDS:
        top = min(float(r.speed_kmh.max()) for r in coastdown.runs)
        low = max(float(r.speed_kmh.min()) for r in coastdown.runs)
        raise InputError(f"{coastdown.source or 'coastdown'}: only {int(usable.sum())} reference speed(s) are "
                         f"covered by every run (the runs span {low:.1f} to {top:.1f} km/h; each speed v needs "
                         f"v + {delta_v_kmh:g} to v - {delta_v_kmh:g} km/h); a fit needs {MIN_REFERENCE_SPEEDS}")
    v = speeds_kmh[usable] / KMH_PER_MPS
    m_eff = mass_kg + rotating_mass_kg
    force = coastdown_force_n(times.mean_s[usable], m_eff, dv)
    f0, f1, f2, fixed = fit_road_load(v, force, f1_nonnegative)
    for name, value in (("f0", f0), ("f2", f2)):
        if value < 0:
            raise InputError(f"{coastdown.source or 'coastdown'}: the fitted {name} is negative ({value:.4g}): "
                             "the coastdown does not look like a road load (check the speeds, the runs and "
                             "the mass)")
    return RoadLoadFit(f0, f1, f2, fixed, float(mass_kg), float(m_eff), v, dv, times.mean_s[usable], force,
                       times.precision[usable], times.n, coastdown.pairs is not None, skipped)


# ------------------------------------------------------------------------------------------ dyno setting

def initial_dyno_setting(target):
    """The regulation's first setting from the target (f0, f1, f2): (0.5 A_t, 0.2 B_t, C_t).

    GTR 15 Annex 4 para. 8.1.3 (initial load setting of the chassis dynamometer).

    >>> initial_dyno_setting((200.0, 2.0, 0.5))
    (100.0, 0.4, 0.5)
    """
    a, b, c = (float(x) for x in target)
    return (0.5 * a, 0.2 * b, c)


def next_dyno_setting(current, measured, target):
    """Next dyno set coefficients: X*_d = X_d - (X_s - X_t) for X = A, B, C (GTR 15 Annex 4 para. 8.1.3.4).

    ``current`` (A_d, B_d, C_d), ``measured`` (A_s, B_s, C_s, from a coastdown on the dyno) and ``target``
    (A_t, B_t, C_t) are (N, N/(m/s), N/(m/s)^2) triples; the result is one too.

    >>> next_dyno_setting((100.0, 0.4, 0.5), (150.0, 3.0, 0.52), (200.0, 2.0, 0.5))
    (150.0, -0.6, 0.48)
    """
    return tuple(round(float(d) - (float(s) - float(t)), 12) for d, s, t in zip(current, measured, target))


def road_load_force_n(coefficients, speed_mps):
    """f0 + f1 v + f2 v^2 (N) of a coefficient triple (f0, f1, f2), by :func:`dynotools.physics.road_load_n`
    (flat road, so no mass is needed).

    >>> float(road_load_force_n((100.0, 2.0, 0.5), 10.0))
    170.0
    """
    f0, f1, f2 = (float(x) for x in coefficients)
    flat = SimpleNamespace(mass_kg=0.0, f0_n=f0, f1_n_per_mps=f1, f2_n_per_mps2=f2)
    return physics.road_load_n(np.asarray(speed_mps, dtype=float), flat)


def dyno_setting_errors(measured_force_n, target, speed_mps):
    """F_sj - F_tj at the reference speeds (N): the road load measured on the dyno (per speed, from the
    coastdown times) minus the target road load."""
    return np.asarray(measured_force_n, dtype=float) - road_load_force_n(target, speed_mps)


# ------------------------------------------------------------------------------------------ files

def vehicle_toml_text(name: str, mass_kg: float, coefficients, rotating_inertia_factor: float = 1.0,
                      description: str = "") -> str:
    """A vehicle TOML (read by :func:`dynotools.vehicle.load_vehicle`) holding a fitted road load."""
    f0, f1, f2 = (float(x) for x in coefficients)
    lines = [f"name = {_toml_string(name)}"]
    if description:
        lines.append(f"description = {_toml_string(description)}")
    lines += [f"mass_kg = {float(mass_kg)!r}", f"f0_n = {f0!r}", f"f1_n_per_mps = {f1!r}",
              f"f2_n_per_mps2 = {f2!r}", f"rotating_inertia_factor = {float(rotating_inertia_factor)!r}"]
    return "\n".join(lines) + "\n"


def dyno_setting_toml_text(coefficients, comment: str = "") -> str:
    """The small TOML of a dyno setting: ``f0_n``, ``f1_n_per_mps``, ``f2_n_per_mps2`` (may be negative)."""
    f0, f1, f2 = (float(x) for x in coefficients)
    head = "".join(f"# {line}\n" for line in comment.splitlines()) if comment else ""
    return head + f"f0_n = {f0!r}\nf1_n_per_mps = {f1!r}\nf2_n_per_mps2 = {f2!r}\n"


def parse_dyno_setting(data: dict, where: str):
    """(f0, f1, f2) from a parsed dyno-setting TOML; errors name ``where`` and the key."""
    allowed = ("f0_n", "f1_n_per_mps", "f2_n_per_mps2")
    for key in data:
        if key not in allowed:
            raise InputError(f"{where}: unknown key '{key}' (a dyno setting has {', '.join(allowed)})")
    values = []
    for key in allowed:
        if key not in data:
            raise InputError(f"{where}: missing key '{key}'")
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
            raise InputError(f"{where}: key '{key}' must be a finite number, got {value!r}")
        values.append(float(value))
    return tuple(values)


def _toml_string(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    escaped = "".join(c if c.isprintable() else f"\\u{ord(c):04x}" for c in escaped)
    return f'"{escaped}"'
