"""What the transformation must keep and reach: targets, fixed samples, target modes, bounds.

Everything here is checked before a model is built, so impossible inputs end with an
:class:`~dynotools.errors.InputError` (exit 2) and never reach the solver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..cycle import KMH_PER_MPS, MAX_SPEED_KMH, Cycle
from ..errors import InputError, TransformError
from ..measures import IDLE, Measures, compute_measures, interval_power_w, operating_modes
from ..physics import coast_tan_form_holds
from ..vehicle import PLAUSIBLE_RANGES, Vehicle
from .rde_targets import plan_rde
from .distance import distance_target_m
from .drivable import check_fixed_intervals, drivable_limits
from .segments import load_segment

#: margin (m/s) kept from the mode boundary v_i = v_coast on both sides, so that a
#: re-classification of the written file gives the same modes (docs/method.md, section 5)
MODE_MARGIN_MPS = 1e-3
#: the largest mode margin one may ask for, m/s
MAX_MODE_MARGIN_MPS = 1.0
#: moving samples stay at or above min(this, half their start speed), so the idle set cannot change
MIN_MOVING_SPEED_MPS = 0.01
#: margin (m/s per step) kept below the acceleration and deceleration limits, well above the
#: 2.8e-7 m/s rounding of a file written with 6 decimals in km/h
LIMIT_MARGIN_MPS = 1e-6
#: relative margin kept below the P_max bound per 1 s of step (the file's rounding moves an
#: interval's power by ~ m v / dt * 2.8e-7 m/s)
P_MAX_MARGIN_REL_S = 1e-5
#: tolerance (m/s^2) of the a_max and deceleration checks on the written file
ACCEL_CHECK_TOL_MPS2 = 1e-6
#: measure deviation (%) above which a check fails
MEASURE_TOL_PCT = 1e-4


@dataclass(frozen=True)
class Insert:
    """A speed segment placed at ``t_s`` (s) of the cycle and fixed there."""

    segment: Cycle
    t_s: float
    label: str = ""


@dataclass
class Problem:
    """The transformation problem on the cycle's grid, all in SI units.

    ``v_start`` is the original with the inserted segments pasted in; ``target_modes`` are the
    original's operating modes outside inserted segments and the segments' own inside them;
    ``fixed`` marks samples whose speed is not a variable (idle, kept windows, inserted segments).
    """

    cycle: Cycle
    vehicle: Vehicle
    original: Measures
    v_start: np.ndarray
    v_reference: np.ndarray
    v_guess: np.ndarray
    target_modes: np.ndarray
    fixed: np.ndarray
    inserted: np.ndarray
    kept: np.ndarray
    lower_mps: np.ndarray
    upper_mps: np.ndarray
    targets: dict
    inserts: list
    keep_windows: list
    decel_max_mps2: float | None
    v_max_mps: float | None
    objective: str
    proximity_weight: float
    mode_margin_mps: float = MODE_MARGIN_MPS
    warnings: list = field(default_factory=list)
    #: the RDE trip-dynamics requirements (:class:`~dynotools.transform.rde_targets.RdePlan`), or None
    rde: object = None
    #: the powertrain limits of the drivable rows (:mod:`dynotools.transform.drivable`), or None
    drivable: object = None

    @property
    def free_index(self) -> np.ndarray:
        return np.flatnonzero(~self.fixed)


#: (lowest, highest) value of each requirement, SI, inclusive: outside them a value is a typo, not a
#: cycle, and the constraints scaled by it lose their precision (alpha and gamma have sharper upper
#: bounds from the speed and a_max limits, checked in :func:`_check_target_bounds`; alpha's lower bound
#: is the square of the lowest speed a moving sample keeps)
REQUIREMENT_RANGE = {
    "alpha target (m^2/s^2)": (1e-4, math.inf), "beta target": (1e-6, 1.0), "gamma target (m/s^2)": (1e-6, math.inf),
    "P_avg target (W)": (1.0, 1e7), "P_max bound (W)": (1.0, 1e7), "E_recup target (J)": (1.0, 1e11),
    "maximum deceleration (m/s^2)": (0.01, 50.0), "proximity weight": (0.0, 1e6),
}
#: the speed bound's range, km/h: the same as a vehicle file's v_max_kmh
V_MAX_RANGE_KMH = PLAUSIBLE_RANGES["v_max_kmh"]


def _positive(value, what, *, allow_zero=False):
    if value is None:
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(value):
        raise InputError(f"{what} must be a finite number, got {value}")
    if value < 0 or (value == 0 and not allow_zero):
        raise InputError(f"{what} must be {'>= 0' if allow_zero else '> 0'}, got {value:g}")
    low, high = REQUIREMENT_RANGE.get(what, (0.0, math.inf))
    if value > high or (value < low and not (allow_zero and value == 0)):
        span = f"at least {low:g}" if math.isinf(high) else f"in {low:g} .. {high:g}"
        raise InputError(f"{what} must be {span}, got {value:g}")
    return value


def _speed_bound(v_max_mps, what="maximum speed"):
    """``v_max_mps`` checked against :data:`V_MAX_RANGE_KMH` (None stays None)."""
    v_max_mps = _positive(v_max_mps, f"{what} (m/s)")
    if v_max_mps is None:
        return None
    low, high = V_MAX_RANGE_KMH
    if not low <= v_max_mps * KMH_PER_MPS <= high:
        raise InputError(f"{what} must be between {low:g} and {high:g} km/h, got {v_max_mps * KMH_PER_MPS:g} km/h")
    return v_max_mps


def _check_target_bounds(targets: dict, vehicle: Vehicle, v_max_mps) -> None:
    """alpha is a mean of v^2 and gamma a mean of accelerations over the traction distance (eqs. 10, 12):
    they cannot exceed v_max^2 and the largest a_max of the vehicle."""
    v_top = (v_max_mps or MAX_SPEED_KMH / KMH_PER_MPS)
    if targets["alpha"] > v_top ** 2:
        raise InputError(f"alpha target {targets['alpha']:g} m^2/s^2 is above v_max^2 = {v_top ** 2:g} m^2/s^2 "
                         f"(v_max {v_top * KMH_PER_MPS:g} km/h): no cycle has it")
    a_top = float(np.max(vehicle.a_max.a_max_mps2))
    if targets["gamma"] > a_top:
        raise InputError(f"gamma target {targets['gamma']:g} m/s^2 is above the vehicle's largest a_max "
                         f"{a_top:g} m/s^2: no cycle it can drive has it")


def time_ranges(time_s, mask) -> list:
    """Contiguous runs of ``mask`` as [(t_first, t_last), ...] in s."""
    mask = np.asarray(mask, dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.view(np.int8), [0]))))
    return [(float(time_s[a]), float(time_s[b - 1])) for a, b in zip(edges[::2], edges[1::2])]


def format_ranges(ranges, limit: int = 6) -> str:
    """'12 s, 40-43 s, ...' for a list of (t0, t1)."""
    parts = [f"{a:g} s" if a == b else f"{a:g}-{b:g} s" for a, b in ranges[:limit]]
    if len(ranges) > limit:
        parts.append(f"... ({len(ranges) - limit} more)")
    return ", ".join(parts)


def accel_excess_mps2(speed_mps, dt_s, vehicle: Vehicle):
    """(v_k - v_{k-1})/dt - a_max(v_{k-1}) per interval [k-1, k], m/s^2 (> 0 exceeds the limit (22))."""
    v = np.asarray(speed_mps, dtype=float)
    return np.diff(v) / dt_s - vehicle.a_max(v[:-1])


def _as_insert(item, cycle: Cycle) -> Insert:
    if isinstance(item, Insert):
        return item
    try:
        segment, t_s = item
    except (TypeError, ValueError):
        raise InputError(f"insert {item!r}: expected (segment, t_s)") from None
    label = str(segment) if not isinstance(segment, Cycle) else segment.name
    t_s = _finite_time(t_s, f"insert {label}")
    return Insert(load_segment(segment), t_s, f"{label}@{t_s:g}")


def _finite_time(value, what) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what}: {value!r} is not a time in s") from None
    if not math.isfinite(value):
        raise InputError(f"{what}: the time must be a finite number of s, got {value}")
    return value


def _checked_settings(objective, proximity_weight, mode_margin_mps) -> tuple:
    """(objective, proximity weight, mode margin m/s) checked, the defaults filled in."""
    if mode_margin_mps is None:
        mode_margin_mps = MODE_MARGIN_MPS
    if not (MODE_MARGIN_MPS <= mode_margin_mps <= MAX_MODE_MARGIN_MPS):
        raise InputError(f"mode margin must be between {MODE_MARGIN_MPS * KMH_PER_MPS:g} and "
                         f"{MAX_MODE_MARGIN_MPS * KMH_PER_MPS:g} km/h "
                         f"({MODE_MARGIN_MPS:g}..{MAX_MODE_MARGIN_MPS:g} m/s), got {mode_margin_mps * KMH_PER_MPS:g} km/h")
    if objective not in ("similar", "paper"):
        raise InputError(f"objective must be 'similar' or 'paper', got {objective!r}")
    if proximity_weight is None:
        proximity_weight = 0.1 if objective == "similar" else 0.0
    proximity_weight = _positive(proximity_weight, "proximity weight", allow_zero=True)
    if objective == "paper" and proximity_weight:
        raise InputError("objective 'paper' is pure jerk: a proximity weight needs objective 'similar'")
    return objective, proximity_weight, float(mode_margin_mps)


def _checked_requirements(vehicle: Vehicle, alpha, beta, gamma, p_avg_w, p_max_w, e_recup_j, decel_max_mps2,
                          v_max_mps) -> tuple:
    """The requirement values checked (None stays None; the speed bound defaults to the vehicle's), and
    the vehicle's road load and a_max law checked for the NLP."""
    alpha = _positive(alpha, "alpha target (m^2/s^2)")
    if beta is not None and _positive(beta, "beta target (share)") > 1.0:
        raise InputError(f"beta target must lie in (0, 1] (the traction share of the distance), got {beta:g}")
    beta = _positive(beta, "beta target")
    gamma = _positive(gamma, "gamma target (m/s^2)")
    p_avg_w = _positive(p_avg_w, "P_avg target (W)")
    p_max_w = _positive(p_max_w, "P_max bound (W)")
    e_recup_j = _positive(e_recup_j, "E_recup target (J)")
    decel_max_mps2 = _positive(decel_max_mps2, "maximum deceleration (m/s^2)")
    v_max_mps = _speed_bound(v_max_mps)
    if v_max_mps is None:
        v_max_mps = _speed_bound(vehicle.v_max_mps, f"vehicle {vehicle.name!r}: v_max")
    _check_road_load(vehicle)
    if vehicle.a_max.linear_pieces() is None:
        raise InputError(f"vehicle {vehicle.name!r}: the a_max law is not concave; the transformation "
                         "writes it as linear rows and needs a concave law")
    return alpha, beta, gamma, p_avg_w, p_max_w, e_recup_j, decel_max_mps2, v_max_mps


def _target_modes(cycle: Cycle, vehicle: Vehicle, v_start, inserted, kept) -> tuple:
    """(operating mode of every sample, mask of the fixed samples: idle, inserted or kept). The modes are
    the original's everywhere and an inserted segment's own inside it, on the cycle's grade, which stays
    attached to time (docs/method.md, "Grade in the transformation"). Refuses a cycle left with no free
    moving sample."""
    grade = cycle.grade if cycle.has_grade else 0.0
    target_modes = operating_modes(cycle.speed_mps, cycle.dt_s, vehicle, grade=grade)
    if inserted.any():
        target_modes[inserted] = operating_modes(v_start, cycle.dt_s, vehicle, grade=grade)[inserted]
    fixed = (target_modes == IDLE) | inserted | kept
    if not (~fixed).any():
        raise InputError("every sample is fixed (idle, kept or inserted): nothing to transform")
    if not (target_modes[~fixed] != IDLE).any():
        raise InputError("no moving sample is free to change")
    return target_modes, fixed


def _sample_bounds(cycle: Cycle, target_modes, fixed, v_start, v_max_mps) -> tuple:
    """(lower, upper) speed bound of every sample, m/s: a moving sample stays above a small speed, an idle
    one at 0, a fixed one at its value; refuses a speed bound below a moving sample's floor."""
    n, t = cycle.n, cycle.time_s
    idle = target_modes == IDLE
    moving = target_modes != IDLE
    lower = np.where(moving, np.minimum(MIN_MOVING_SPEED_MPS, 0.5 * v_start), 0.0)
    upper = np.full(n, np.inf if v_max_mps is None else v_max_mps)
    upper[idle] = 0.0
    lower[fixed] = v_start[fixed]
    upper[fixed] = v_start[fixed]
    crossed = lower > upper
    if crossed.any():  # a bound the solver would refuse as ill-posed: say which sample and why
        k = int(np.flatnonzero(crossed)[0])
        raise InputError(f"the maximum speed {upper[k] * KMH_PER_MPS:g} km/h is below the {lower[k] * KMH_PER_MPS:g} "
                         f"km/h a moving sample keeps (t = {t[k]:g} s)")
    return lower, upper


def build_problem(cycle: Cycle, vehicle: Vehicle, *, alpha=None, beta=None, gamma=None, like=None,
                  p_avg_w=None, p_max_w=None, e_recup_j=None, inserts=(), keep=(), decel_max_mps2=None,
                  v_max_mps=None, objective="similar", start=None, reference=None,
                  proximity_weight=None, mode_margin_mps=None, rde=None, distance_m=None, keep_distance=False,
                  drivable=False, drivable_margin=None) -> Problem:
    """Check the inputs and set up the problem (targets, fixed samples, modes, bounds); ``rde`` an
    :class:`~dynotools.transform.rde_targets.RdeRequest` (trip-dynamics bounds per speed bin) or None;
    ``distance_m`` or ``keep_distance`` hold the distance (:func:`dynotools.transform.distance.distance_target_m`);
    ``drivable`` bounds the wheel force, power and brake force (:mod:`dynotools.transform.drivable`)."""
    objective, proximity_weight, mode_margin_mps = _checked_settings(objective, proximity_weight, mode_margin_mps)
    alpha, beta, gamma, p_avg_w, p_max_w, e_recup_j, decel_max_mps2, v_max_mps = _checked_requirements(
        vehicle, alpha, beta, gamma, p_avg_w, p_max_w, e_recup_j, decel_max_mps2, v_max_mps)

    original = compute_measures(cycle, vehicle)
    v_start, inserted, insert_list = _place_inserts(cycle, inserts)
    kept, keep_windows = _keep_windows(cycle, keep, inserted)
    target_modes, fixed = _target_modes(cycle, vehicle, v_start, inserted, kept)

    warnings, both_fixed = _check_fixed_samples(cycle, vehicle, v_start, fixed, decel_max_mps2, v_max_mps)

    targets = _targets(cycle, vehicle, original, like, alpha, beta, gamma, p_avg_w, e_recup_j, p_max_w,
                       v_start, both_fixed, v_max_mps)

    lower, upper = _sample_bounds(cycle, target_modes, fixed, v_start, v_max_mps)
    distance_target = distance_target_m(cycle, upper, distance_m, keep_distance)
    if distance_target is not None:
        targets["distance_m"] = distance_target

    # RDE trip dynamics: each free sample keeps its speed bin (bounds tightened in place), rows in the model
    rde_plan = None if rde is None else plan_rde(rde, cycle, v_start, fixed, lower, upper)

    guess, ref = _start_traces(start, reference, v_start, fixed, lower, upper)

    drivable_bounds = drivable_limits(vehicle, drivable, drivable_margin)
    check_fixed_intervals(cycle, vehicle, drivable_bounds, v_start, fixed)
    return Problem(
        cycle=cycle, vehicle=vehicle, original=original, v_start=v_start, v_reference=np.asarray(ref, float),
        v_guess=guess, target_modes=target_modes, fixed=fixed, inserted=inserted, kept=kept,
        lower_mps=lower, upper_mps=upper, targets=targets, inserts=insert_list, keep_windows=keep_windows,
        decel_max_mps2=decel_max_mps2, v_max_mps=v_max_mps, objective=objective,
        proximity_weight=proximity_weight, mode_margin_mps=float(mode_margin_mps), warnings=warnings, rde=rde_plan,
        drivable=drivable_bounds)


def _check_fixed_samples(cycle: Cycle, vehicle: Vehicle, v_start, fixed, decel_max_mps2, v_max_mps):
    """Refuse fixed samples (idle, kept, inserted) that break a_max, the deceleration or the speed bound
    between themselves; warn where the original breaks a_max. Returns (warnings, mask of intervals
    between two fixed samples)."""
    dt, t, v_orig = cycle.dt_s, cycle.time_s, cycle.speed_mps
    warnings = []
    excess = accel_excess_mps2(v_start, dt, vehicle)
    both_fixed = fixed[1:] & fixed[:-1]
    bad_fixed = both_fixed & (excess > ACCEL_CHECK_TOL_MPS2)
    if bad_fixed.any():
        k = int(np.flatnonzero(bad_fixed)[0])
        raise InputError(f"the fixed samples at {t[k]:g}-{t[k + 1]:g} s accelerate at "
                         f"{(v_start[k + 1] - v_start[k]) / dt:.4g} m/s^2, above the vehicle's a_max "
                         f"{float(vehicle.a_max(v_start[k])):.4g} m/s^2")
    orig_excess = accel_excess_mps2(v_orig, dt, vehicle) > ACCEL_CHECK_TOL_MPS2
    if orig_excess.any():
        ranges = time_ranges(t[1:], orig_excess)
        warnings.append(f"the original exceeds the vehicle's a_max at {format_ranges(ranges)} "
                        f"(worst by {float(np.max(accel_excess_mps2(v_orig, dt, vehicle))):.3g} m/s^2); "
                        "the result keeps a_max")
    if decel_max_mps2 is not None:
        decel = -np.diff(v_start) / dt
        bad = both_fixed & (decel > decel_max_mps2 + ACCEL_CHECK_TOL_MPS2)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise InputError(f"the fixed samples at {t[k]:g}-{t[k + 1]:g} s decelerate at {decel[k]:.4g} m/s^2, "
                             f"above the maximum deceleration {decel_max_mps2:g} m/s^2")
    if v_max_mps is not None and np.any(v_start[fixed] > v_max_mps * (1 + 1e-12)):
        k = int(np.flatnonzero(fixed & (v_start > v_max_mps))[0])
        raise InputError(f"the fixed sample at {t[k]:g} s ({v_start[k] * KMH_PER_MPS:.4g} km/h) is above the "
                         f"maximum speed {v_max_mps * KMH_PER_MPS:g} km/h")
    return warnings, both_fixed


def _targets(cycle: Cycle, vehicle: Vehicle, original, like, alpha, beta, gamma, p_avg_w, e_recup_j, p_max_w,
             v_start, both_fixed, v_max_mps) -> dict:
    """The measure targets: alpha, beta, gamma from the options, else from ``like``, else the original's;
    P_avg, E_recup and the P_max bound where given (P_max checked on the fixed intervals)."""
    dt, t = cycle.dt_s, cycle.time_s
    if like is not None:
        from ..cycle import load_cycle

        like_cycle = load_cycle(like)
        like_measures = compute_measures(like_cycle, vehicle)
        alpha = like_measures.alpha if alpha is None else alpha
        beta = like_measures.beta if beta is None else beta
        gamma = like_measures.gamma if gamma is None else gamma
    targets = {
        "alpha": original.alpha if alpha is None else alpha,
        "beta": original.beta if beta is None else beta,
        "gamma": original.gamma if gamma is None else gamma,
    }
    if targets["gamma"] <= 0:
        raise InputError(f"gamma target must be > 0, got {targets['gamma']:g}")
    _check_target_bounds(targets, vehicle, v_max_mps)
    if p_avg_w is not None:
        targets["p_avg_w"] = p_avg_w
    if e_recup_j is not None:
        targets["e_recup_j"] = e_recup_j
    if p_max_w is not None:
        targets["p_max_w"] = p_max_w
        power = interval_power_w(v_start, dt, vehicle, cycle.interval_grade)
        bad = both_fixed & (power > p_max_w)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise TransformError(f"requirement P_max <= {p_max_w / 1000:g} kW cannot be met: the fixed samples at "
                                 f"{t[k]:g}-{t[k + 1]:g} s need {power[k] / 1000:.4g} kW")
    return targets


def _place_inserts(cycle: Cycle, inserts):
    """The start trace with the inserted segments in place: (v_start, mask of inserted samples, the
    :class:`Insert` list); a segment must have the cycle's step, lie inside it and overlap no other."""
    dt, n, t = cycle.dt_s, cycle.n, cycle.time_s
    v_start = cycle.speed_mps.copy()
    inserted = np.zeros(n, dtype=bool)
    insert_list = [_as_insert(item, cycle) for item in inserts]
    for ins in insert_list:
        seg = ins.segment
        where = f"insert {ins.label or seg.name}"
        if abs(seg.dt_s - dt) > 1e-6 * dt:
            raise InputError(f"{where}: segment step {seg.dt_s:g} s differs from the cycle's {dt:g} s "
                             "(resample the segment to the cycle's step)")
        t_end = ins.t_s + (seg.n - 1) * dt
        if ins.t_s < cycle.t0_s - 1e-9 or t_end > t[-1] + 1e-6 * dt:
            raise InputError(f"{where}: the segment ({seg.n} samples, {ins.t_s:g}..{t_end:g} s) lies outside "
                             f"the cycle ({t[0]:g}..{t[-1]:g} s)")
        try:
            k0 = cycle.index_of_time(ins.t_s)
        except InputError as err:
            raise InputError(f"{where}: {err}") from None
        span = slice(k0, k0 + seg.n)
        if inserted[span].any():
            raise InputError(f"{where}: overlaps another inserted segment")
        inserted[span] = True
        v_start[span] = seg.speed_mps
    return v_start, inserted, insert_list


def _keep_windows(cycle: Cycle, keep, inserted):
    """The samples the keep windows hold at the original's speeds, and the windows as (t0_s, t1_s)."""
    t = cycle.time_s
    kept = np.zeros(cycle.n, dtype=bool)
    keep_windows = []
    for item in keep:
        try:
            t0, t1 = (float(x) for x in item)
        except (TypeError, ValueError):
            raise InputError(f"keep window {item!r}: expected (t0_s, t1_s)") from None
        t0, t1 = _finite_time(t0, "keep window start"), _finite_time(t1, "keep window end")
        if not t1 >= t0:
            raise InputError(f"keep window {t0:g}:{t1:g}: the end must not lie before the start")
        if t0 < t[0] - 1e-9 or t1 > t[-1] + 1e-9:
            raise InputError(f"keep window {t0:g}:{t1:g} s lies outside the cycle ({t[0]:g}..{t[-1]:g} s)")
        window = (t >= t0 - 1e-9 * max(1.0, abs(t0))) & (t <= t1 + 1e-9 * max(1.0, abs(t1)))
        if not window.any():
            raise InputError(f"keep window {t0:g}:{t1:g} s holds no sample")
        if (window & inserted).any():
            raise InputError(f"keep window {t0:g}:{t1:g} s overlaps an inserted segment")
        kept |= window
        keep_windows.append((t0, t1))
    return kept, keep_windows


def _start_traces(start, reference, v_start, fixed, lower, upper):
    """The solver's start trace (``start``, else the start cycle, clipped to the bounds, fixed samples
    fixed) and the proximity term's reference (``reference``, else the start trace as given, else the start
    cycle); a given trace must have the cycle's samples and be finite."""
    n = v_start.size

    def _trace(value, what):
        if value is None:
            return None
        arr = value.speed_mps if isinstance(value, Cycle) else np.asarray(value, dtype=float)
        if arr.shape != (n,):
            raise InputError(f"{what} must have the cycle's {n} samples, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InputError(f"{what} must be finite")
        return arr

    guess = _trace(start, "start trace")
    ref = _trace(reference, "reference trace")
    if ref is None:
        ref = guess if guess is not None else v_start
    if guess is None:
        guess = v_start
    guess = np.clip(np.where(fixed, v_start, guess), lower, upper)
    return guess, ref


def _check_road_load(vehicle: Vehicle) -> None:
    if not coast_tan_form_holds(vehicle):
        raise InputError(f"vehicle {vehicle.name!r}: the transformation supports road loads with f2 > 0 and "
                         "f0 - f1^2/(4 f2) > 0 (the tan form of the coasting speed, eq. 19)")
