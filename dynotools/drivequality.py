"""Drive quality of a driven speed trace against its target cycle.

Three views of how well a run (or a simulated run) followed its target, and a verdict:

- SAE J2951 drive quality ratings (ER, DR, EER, ASCR, IWR, RMSSE), computed the way EPA's REVS
  implementation (``REVS_SAEJ2951.m``) does: 10 Hz, two passes of a 5-point moving average,
  central-difference acceleration, road-load and inertia work.
- Speed tolerance bands: the WLTP band (+-2 km/h around the highest / lowest target point within
  +-1 s) and the EPA band (the same with +-2 mph); every excursion with where, how long and how far.
- The characterizing measures of Nyberg, Frisk and Nielsen (IEEE TVT 2017) of the driven trace
  against the target's, as deviations in %.
- Pedal activity of the driver who drove it (:func:`pedal_activity`, where the pedals are known, e.g.
  a simulated run): time at full load, pedal reversals per minute, pedal rate.

Both traces are :class:`dynotools.cycle.Cycle`; they may have different steps and slightly different
lengths. They are compared on absolute time (``t0_s`` + k dt) over the target's span: a driven trace
that is shorter is held at its last speed to the target's end (its first speed before its start).

Everything inside is SI (m/s, m/s^2, N, J); km/h appears only in the reported speed errors and band
excesses (their names say so). All results are plain dicts of floats, ints, bools, strings and lists,
so ``json.dumps`` takes them as they are (a rating that is undefined, e.g. a relative change against
a zero, is ``None``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .cycle import KMH_PER_MPS, MPH_TO_MPS, Cycle, load_cycle
from .errors import InputError
from .measures import compute_measures, operating_modes
from .physics import road_load_n
from .vehicle import Vehicle, load_vehicle

#: J2951 computes on a 10 Hz grid
J2951_DT_S = 0.1
#: speeds at or below this are set to 0 after smoothing (J2951), m/s
J2951_STANDSTILL_MPS = 0.03
#: effective mass = this x test mass (J2951: rotating inertia allowance of 1.5 %)
J2951_MASS_FACTOR = 1.015

#: a pedal reversal is a change of direction by more than this (fraction of full pedal travel)
PEDAL_REVERSAL_GAP = 0.05
#: accelerator at or above this fraction is full load
FULL_LOAD_PEDAL = 0.99

#: the speed tolerance rules: half-width of the band, time window, allowance for an excursion
BAND_RULES = {
    # UN GTR 15 (WLTP), Annex 6: upper = highest point within +-1 s + 2 km/h, lower = lowest - 2 km/h;
    # deviations beyond are accepted if the tolerance is "never exceeded for more than 1 s on any
    # one occasion": allowed if duration <= 1 s.
    "wltp": {"tolerance_mps": 2.0 / KMH_PER_MPS, "tolerance_text": "2 km/h", "window_s": 1.0,
             "allowance_s": 1.0, "allowance_inclusive": True,
             "allowance_text": "up to 1 s on any one occasion"},
    # 40 CFR 86.115-78 (EPA): upper = highest point within 1 s + 2 mph, lower = lowest - 2 mph;
    # variations beyond are acceptable "provided they occur for less than 2 seconds on any occasion".
    "epa": {"tolerance_mps": 2.0 * MPH_TO_MPS, "tolerance_text": "2 mph", "window_s": 1.0,
            "allowance_s": 2.0, "allowance_inclusive": False,
            "allowance_text": "less than 2 s on any occasion"},
}

MEASURE_KEYS = ("alpha", "beta", "gamma", "p_avg_w", "p_max_w", "e_recup_j")


@dataclass(frozen=True)
class FeasibilityLimits:
    """What a run (or a simulated run) must meet to be called FEASIBLE.

    Attributes
    ----------
    band_rules : tuple of str
        Tolerance-band rules that must hold (each of ``"wltp"``, ``"epa"``): an excursion the rule
        does not allow makes the run NOT FEASIBLE.
    iwr_min_pct, iwr_max_pct : float
        Inertial work rating band, % (default -2 ... +4, as in the WLTP drive-trace indices of
        EU 2017/1151). ``None`` switches the check off.
    rmsse_max_kmh : float
        The RMSSE must be below this, km/h (default 1.3). ``None`` switches the check off.
    """

    band_rules: tuple = ("wltp", "epa")
    iwr_min_pct: float | None = -2.0
    iwr_max_pct: float | None = 4.0
    rmsse_max_kmh: float | None = 1.3

    def to_dict(self) -> dict:
        out = asdict(self)
        out["band_rules"] = list(self.band_rules)
        return out


# --------------------------------------------------------------------------------------------- helpers

def _as_cycle(spec, what: str) -> Cycle:
    if isinstance(spec, Cycle):
        return spec
    try:
        return load_cycle(spec)
    except InputError as err:
        raise InputError(f"{what}: {err}") from None


def _end_s(cycle: Cycle) -> float:
    return cycle.t0_s + cycle.duration_s


def _on_grid(cycle: Cycle, t_s: np.ndarray) -> np.ndarray:
    """Speed of ``cycle`` at times ``t_s`` by linear interpolation, held constant beyond its ends."""
    return np.interp(t_s, cycle.time_s, cycle.speed_mps)


def _check_overlap(target: Cycle, driven: Cycle) -> None:
    if driven.t0_s >= _end_s(target) or _end_s(driven) <= target.t0_s:
        raise InputError(
            f"driven trace {driven.name!r} ({driven.t0_s:g}..{_end_s(driven):g} s) does not overlap the "
            f"target {target.name!r} ({target.t0_s:g}..{_end_s(target):g} s)")


def _pct(new: float, ref: float):
    """(new - ref)/ref in %, or None when ref is 0."""
    if ref == 0.0 or not math.isfinite(ref):
        return None
    return float((new - ref) / ref * 100.0)


def _moving_average_5(v: np.ndarray) -> np.ndarray:
    """One pass of J2951's centred 5-point moving average; the first and last 2 samples become 0
    (as in EPA's REVS implementation)."""
    out = np.zeros_like(v)
    if v.size >= 5:
        out[2:-2] = (v[:-4] + v[1:-3] + v[2:-2] + v[3:-1] + v[4:]) / 5.0
    return out


def _j2951_terms(speed_mps: np.ndarray, dt_s: float, vehicle: Vehicle, mass_factor: float, mask=None) -> dict:
    """Distance, cycle energy, inertial work and absolute speed change of one smoothed 10 Hz trace,
    summed over the samples in ``mask`` (all if None; the acceleration is taken on the whole trace)."""
    v = speed_mps
    accel = np.zeros_like(v)
    accel[1:-1] = (v[2:] - v[:-2]) / (2.0 * dt_s)
    if mask is not None:
        v, accel = v[mask], accel[mask]
    dist = v * dt_s
    f_road = road_load_n(v, vehicle)
    f_inertia = mass_factor * vehicle.mass_kg * accel
    return {
        "distance_m": float(np.sum(dist)),
        "cycle_energy_j": float(np.sum(np.maximum(f_road + f_inertia, 0.0) * dist)),
        "inertial_work_j": float(np.sum(np.maximum(f_inertia, 0.0) * dist)),
        "asc_mps": float(np.sum(np.abs(accel)) * dt_s),
    }


# --------------------------------------------------------------------------------------------- J2951

def _j2951_traces(target: Cycle, driven: Cycle):
    """Steps 1-3 of :func:`j2951_ratings`: the 10 Hz times and the smoothed target and driven speeds."""
    n = int(math.floor(target.duration_s / J2951_DT_S + 1e-9)) + 1
    t = target.t0_s + J2951_DT_S * np.arange(n)
    smoothed = []
    for trace in (target, driven):
        v = _on_grid(trace, t)
        v = _moving_average_5(_moving_average_5(v))
        v[v <= J2951_STANDSTILL_MPS] = 0.0
        smoothed.append(v)
    return t, smoothed[0], smoothed[1]


def _j2951_from_traces(v_t, v_d, vehicle, mass_factor, mask=None) -> dict:
    """Steps 4-7 of :func:`j2951_ratings` over the 10 Hz samples in ``mask`` (all if None)."""
    terms_t = _j2951_terms(v_t, J2951_DT_S, vehicle, mass_factor, mask)
    terms_d = _j2951_terms(v_d, J2951_DT_S, vehicle, mass_factor, mask)
    er = _pct(terms_d["cycle_energy_j"], terms_t["cycle_energy_j"])
    dr = _pct(terms_d["distance_m"], terms_t["distance_m"])
    eer = None
    if er is not None and dr is not None and er != -100.0:
        eer = float((1.0 - (1.0 + dr / 100.0) / (1.0 + er / 100.0)) * 100.0)
    diff = (v_d - v_t) if mask is None else (v_d - v_t)[mask]
    return {
        "er_pct": er,
        "dr_pct": dr,
        "eer_pct": eer,
        "ascr_pct": _pct(terms_d["asc_mps"], terms_t["asc_mps"]),
        "iwr_pct": _pct(terms_d["inertial_work_j"], terms_t["inertial_work_j"]),
        "rmsse_kmh": float(np.sqrt(np.mean(diff ** 2)) * KMH_PER_MPS) if diff.size else None,
        "target": terms_t,
        "driven": terms_d,
        "dt_s": J2951_DT_S,
        "samples": int(diff.size),
        "effective_mass_kg": mass_factor * vehicle.mass_kg,
    }


def j2951_ratings(target, driven, vehicle, mass_factor: float = J2951_MASS_FACTOR) -> dict:
    """SAE J2951 drive quality ratings of ``driven`` against ``target`` for ``vehicle``.

    Procedure (SAE J2951, as implemented in EPA's REVS ``REVS_SAEJ2951.m``), on both traces:

    1. resample to 10 Hz over the target's span (linear interpolation on absolute time);
    2. two passes of a centred 5-point moving average. Edge handling as in REVS: after each pass the
       first and last 2 samples are 0 (a cycle starts and ends at standstill, so this changes nothing
       for a proper cycle; a trace that does not is ramped to 0 at its ends in both traces alike);
    3. speeds <= 0.03 m/s set to 0, each trace by its own mask (REVS applies the driven mask to both);
    4. a_i = (V_{i+1} - V_{i-1}) / (2 dt) [m/s^2] (0 at the ends), d_i = V_i dt [m];
    5. F_RL,i = f0 + f1 V_i + f2 V_i^2 [N], F_I,i = M_e a_i [N] with M_e = 1.015 m (test mass m);
    6. D = sum d_i [m], CE = sum max(F_RL + F_I, 0) d_i [J], IW = sum max(F_I, 0) d_i [J],
       ASC = sum |a_i| dt [m/s];
    7. ER = (CE_d - CE_t)/CE_t, DR = (D_d - D_t)/D_t, EER = 1 - (1 + DR)/(1 + ER),
       ASCR = (ASC_d - ASC_t)/ASC_t, IWR = (IW_d - IW_t)/IW_t, all in %;
       RMSSE = sqrt(mean_i (V_d,i - V_t,i)^2), reported in km/h.

    The road load of step 5 is the dyno's (flat) road load, as J2951 defines it, also on a graded
    cycle. Returns ``{"er_pct", "dr_pct", "eer_pct", "ascr_pct", "iwr_pct", "rmsse_kmh"}`` plus the
    underlying sums of both traces (``target``/``driven``: distance_m, cycle_energy_j,
    inertial_work_j, asc_mps). A rating against a zero target sum is ``None``.
    """
    target = _as_cycle(target, "target cycle")
    driven = _as_cycle(driven, "driven trace")
    vehicle = load_vehicle(vehicle)
    _check_overlap(target, driven)
    _, v_t, v_d = _j2951_traces(target, driven)
    return _j2951_from_traces(v_t, v_d, vehicle, mass_factor)


def phase_spans(target: Cycle) -> list:
    """(name, t_start_s, t_end_s) of each phase of ``target``: a phase spans the intervals into its
    samples, from the sample before its first (the cycle's start for the first phase) to its last. The
    boundary time belongs to the phase that ends there."""
    t = target.time_s
    return [(p.name, float(t[max(p.first - 1, 0)]), float(t[p.last])) for p in target.phases]


def in_span(times, start_s: float, end_s: float, first: bool):
    """Mask of ``times`` in (start, end] (the first phase includes its start): the interval convention."""
    times = np.asarray(times, dtype=float)
    tol = 1e-9 * max(1.0, abs(end_s))
    lower = times >= start_s - tol if first else times > start_s + tol
    return lower & (times <= end_s + tol)


def phase_j2951(target, driven, vehicle, mass_factor: float = J2951_MASS_FACTOR) -> dict:
    """J2951 ratings per phase of ``target`` (EPA rates drive quality per phase): name ->
    :func:`j2951_ratings`-like dict plus ``t_start_s``/``t_end_s``. The traces are smoothed over the
    whole run (steps 1-3); steps 4-7 sum over the phase's 10 Hz samples, those in (t_start, t_end]
    (the first phase from its start), so the phases' sums D, CE, IW, ASC add up to the whole's."""
    target = _as_cycle(target, "target cycle")
    driven = _as_cycle(driven, "driven trace")
    vehicle = load_vehicle(vehicle)
    _check_overlap(target, driven)
    t, v_t, v_d = _j2951_traces(target, driven)
    out = {}
    for k, (name, t0, t1) in enumerate(phase_spans(target)):
        ratings = _j2951_from_traces(v_t, v_d, vehicle, mass_factor, in_span(t, t0, t1, k == 0))
        out[name] = {"t_start_s": t0, "t_end_s": t1, **ratings}
    return out


# --------------------------------------------------------------------------------------------- bands

def _range_max(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """max(values[lo_i : hi_i + 1]) for each i (sparse table, O(n log n)); -inf where hi < lo."""
    n = values.size
    table = [values]
    width = 1
    while 2 * width <= n:
        prev = table[-1]
        table.append(np.maximum(prev[:-width], prev[width:]))
        width *= 2
    out = np.full(lo.shape, -np.inf)
    ok = hi >= lo
    length = (hi - lo + 1)[ok]
    level = np.floor(np.log2(length)).astype(int)
    lo_ok, hi_ok = lo[ok], hi[ok]
    result = np.empty(length.size)
    for k in np.unique(level):
        sel = level == k
        row = table[k]
        result[sel] = np.maximum(row[lo_ok[sel]], row[hi_ok[sel] - (1 << k) + 1])
    out[ok] = result
    return out


def band_envelope(target: Cycle, t_s: np.ndarray, window_s: float = 1.0):
    """Highest and lowest point of the (piecewise-linear) target trace within ``t +- window_s``.

    The window is clipped to the target's span. On a piecewise-linear trace the extremes over a
    window lie at its sample points or at the window ends, so both are taken. Returns
    ``(highest_mps, lowest_mps)`` arrays like ``t_s``.
    """
    t_s = np.asarray(t_s, dtype=float)
    t0, t1 = target.t0_s, _end_s(target)
    left = np.clip(t_s - window_s, t0, t1)
    right = np.clip(t_s + window_s, t0, t1)
    v = target.speed_mps
    lo = np.ceil((left - t0) / target.dt_s - 1e-9).astype(int)
    hi = np.floor((right - t0) / target.dt_s + 1e-9).astype(int)
    lo = np.clip(lo, 0, v.size - 1)
    hi = np.clip(hi, 0, v.size - 1)
    v_left = _on_grid(target, left)
    v_right = _on_grid(target, right)
    highest = np.maximum(np.maximum(v_left, v_right), _range_max(v, lo, hi))
    lowest = np.minimum(np.minimum(v_left, v_right), -_range_max(-v, lo, hi))
    return highest, lowest


def band_limits_mps(target, t_s, rule: str = "wltp"):
    """Lower and upper limit of ``rule``'s speed tolerance band around ``target`` at times ``t_s``, m/s.

    upper(t) = highest target point within t +- window + tolerance, lower(t) = lowest - tolerance
    (:data:`BAND_RULES`, :func:`band_envelope`): the limits :func:`tolerance_bands` checks a driven
    trace against. Returns ``(lower_mps, upper_mps)`` arrays like ``t_s`` (lower may be negative
    near standstill).
    """
    if rule not in BAND_RULES:
        raise InputError(f"unknown tolerance rule {rule!r} (known: {', '.join(BAND_RULES)})")
    spec = BAND_RULES[rule]
    highest, lowest = band_envelope(_as_cycle(target, "target cycle"), t_s, spec["window_s"])
    return lowest - spec["tolerance_mps"], highest + spec["tolerance_mps"]


def _excursions(t_s: np.ndarray, excess_mps: np.ndarray, side: str) -> list:
    """Maximal runs of samples with excess > 0 (speed outside the band), with interpolated crossings.

    The start is the time where the excess crosses 0 between the last sample inside and the first
    outside (linear interpolation; the sample itself at the trace's start), the end likewise; the
    duration is end - start. A single sample outside therefore has a positive duration (less than
    two steps), never 0.
    """
    outside = excess_mps > 0.0
    if not np.any(outside):
        return []
    edges = np.diff(np.concatenate(([0], outside.astype(np.int8), [0])))
    starts = np.nonzero(edges == 1)[0]
    ends = np.nonzero(edges == -1)[0] - 1  # last sample outside
    found = []
    for k0, k1 in zip(starts, ends):
        if k0 == 0:
            t_start = t_s[0]
        else:
            e_in, e_out = excess_mps[k0 - 1], excess_mps[k0]
            t_start = t_s[k0 - 1] + (t_s[k0] - t_s[k0 - 1]) * (-e_in) / (e_out - e_in)
        if k1 == t_s.size - 1:
            t_end = t_s[-1]
        else:
            e_out, e_in = excess_mps[k1], excess_mps[k1 + 1]
            t_end = t_s[k1] + (t_s[k1 + 1] - t_s[k1]) * e_out / (e_out - e_in)
        found.append({
            "start_s": float(t_start),
            "end_s": float(t_end),
            "duration_s": float(t_end - t_start),
            "max_excess_kmh": float(np.max(excess_mps[k0:k1 + 1]) * KMH_PER_MPS),
            "side": side,
            "samples": int(k1 - k0 + 1),
        })
    return found


def tolerance_bands(target, driven, rule: str = "wltp") -> dict:
    """Speed tolerance band check of ``driven`` against ``target`` by ``rule`` (``"wltp"``/``"epa"``).

    At each driven sample time t inside the target's span:

        upper(t) = max_{|s - t| <= 1 s} v_target(s) + tol,   lower(t) = min_{|s - t| <= 1 s} v_target(s) - tol

    with tol = 2 km/h (WLTP, UN GTR 15) or 2 mph = 3.219 km/h (EPA, 40 CFR 86.115-78); the target is
    the piecewise-linear trace through its samples, the window is clipped to the target's span.
    An excursion is a maximal run of driven samples above the upper (or below the lower) band; its
    start and end are the interpolated band crossings, so a single sample outside counts as an
    excursion of positive duration (under two driven steps). Allowance: WLTP allows an excursion of
    at most 1 s, EPA one of less than 2 s; ``allowed`` says which each one is, ``ok`` is True when
    every excursion is allowed.

    Returns ``{"rule", "tolerance_kmh", "window_s", "allowance_s", "allowance", "excursions": [...],
    "n_excursions", "n_not_allowed", "max_excess_kmh", "time_outside_s", "ok"}``; each excursion is
    ``{"start_s", "end_s", "duration_s", "max_excess_kmh", "side": "above"|"below", "samples",
    "allowed"}``.
    """
    if rule not in BAND_RULES:
        raise InputError(f"unknown tolerance rule {rule!r} (known: {', '.join(BAND_RULES)})")
    spec = BAND_RULES[rule]
    target = _as_cycle(target, "target cycle")
    driven = _as_cycle(driven, "driven trace")
    _check_overlap(target, driven)
    t_d = driven.time_s
    inside = (t_d >= target.t0_s - 1e-9) & (t_d <= _end_s(target) + 1e-9)
    t = t_d[inside]
    v = driven.speed_mps[inside]
    if t.size < 2:
        raise InputError(f"driven trace {driven.name!r} has fewer than 2 samples inside the target's span")
    highest, lowest = band_envelope(target, t, spec["window_s"])
    tol = spec["tolerance_mps"]
    above = _excursions(t, v - (highest + tol), "above")
    below = _excursions(t, (lowest - tol) - v, "below")
    excursions = sorted(above + below, key=lambda e: e["start_s"])
    for exc in excursions:
        d = exc["duration_s"]
        allowed = d <= spec["allowance_s"] + 1e-9 if spec["allowance_inclusive"] else d < spec["allowance_s"] - 1e-9
        exc["allowed"] = bool(allowed)
    n_bad = sum(1 for e in excursions if not e["allowed"])
    return {
        "rule": rule,
        "tolerance_kmh": tol * KMH_PER_MPS,
        "window_s": spec["window_s"],
        "allowance_s": spec["allowance_s"],
        "allowance": spec["allowance_text"],
        "excursions": excursions,
        "n_excursions": len(excursions),
        "n_not_allowed": n_bad,
        "max_excess_kmh": max((e["max_excess_kmh"] for e in excursions), default=0.0),
        "time_outside_s": float(sum(e["duration_s"] for e in excursions)),
        "ok": n_bad == 0,
    }


# --------------------------------------------------------------------------------------------- measures

def achieved_measures(target, driven, vehicle) -> dict:
    """Measures (alpha, beta, gamma, P_avg, P_max, E_recup; Nyberg et al. 2017, eqs. 10-15) of the
    target and of the driven trace resampled onto the target's grid, and the deviations
    (driven - target)/|target| in % (``None`` where the target's value is 0).

    Units: alpha m^2/s^2, beta -, gamma m/s^2, p_avg_w and p_max_w W, e_recup_j J.
    """
    target = _as_cycle(target, "target cycle")
    driven = _as_cycle(driven, "driven trace")
    vehicle = load_vehicle(vehicle)
    _check_overlap(target, driven)
    driven_on_target = target.with_speed(_on_grid(driven, target.time_s), name=driven.name,
                                         source=driven.source)
    grade = target.grade if target.has_grade else 0.0
    target_modes = operating_modes(target.speed_mps, target.dt_s, vehicle, grade=grade)
    m_t = compute_measures(target, vehicle, modes=target_modes)
    try:
        m_d = compute_measures(driven_on_target, vehicle)
        m_dt = compute_measures(driven_on_target, vehicle, modes=target_modes)
    except InputError as err:
        raise InputError(f"driven trace {driven.name!r}: {err}") from None
    driven_modes = operating_modes(driven_on_target.speed_mps, target.dt_s, vehicle, grade=grade)
    tgt = {k: float(getattr(m_t, k)) for k in MEASURE_KEYS}
    drv = {k: float(getattr(m_d, k)) for k in MEASURE_KEYS}
    drv_on_target_modes = {k: float(getattr(m_dt, k)) for k in MEASURE_KEYS}
    return {
        "target": tgt, "driven": drv, "deviation_pct": _deviations(drv, tgt),
        # the mode rule (eq. 19) flips samples near the coasting boundary on small speed errors, and with
        # them alpha, beta, gamma; on the target's own mode sets the measures show the speed error alone
        "driven_on_target_modes": drv_on_target_modes,
        "deviation_on_target_modes_pct": _deviations(drv_on_target_modes, tgt),
        "mode_agreement_pct": float(np.mean(driven_modes == target_modes) * 100.0),
    }


def _deviations(values: dict, reference: dict) -> dict:
    """(value - reference)/|reference| in %, None where the reference is 0."""
    return {k: None if reference[k] == 0.0 else float((values[k] - reference[k]) / abs(reference[k]) * 100.0)
            for k in reference}


# --------------------------------------------------------------------------------------------- verdict

def _band_reason(rule: str, exc: dict, allowance: str) -> str:
    where = "above the upper" if exc["side"] == "above" else "below the lower"
    return (f"{rule.upper()} band: {exc['max_excess_kmh']:.2f} km/h {where} band for {exc['duration_s']:.2f} s "
            f"from t = {exc['start_s']:.2f} s to {exc['end_s']:.2f} s (allowed: {allowance})")


def verdict(j2951: dict, bands: dict, limits: FeasibilityLimits, scope: str = "the whole trace") -> dict:
    """FEASIBLE unless a band excursion is not allowed by a rule in ``limits.band_rules``, the IWR is
    outside [iwr_min_pct, iwr_max_pct], or the RMSSE is >= rmsse_max_kmh. Reasons say where and how much
    (``scope`` names what the J2951 ratings were taken over)."""
    reasons = []
    for rule in limits.band_rules:
        band = bands[rule]
        for exc in band["excursions"]:
            if not exc["allowed"]:
                reasons.append(_band_reason(rule, exc, band["allowance"]))
    iwr = j2951["iwr_pct"]
    if iwr is not None:
        if limits.iwr_min_pct is not None and iwr < limits.iwr_min_pct or \
                limits.iwr_max_pct is not None and iwr > limits.iwr_max_pct:
            lo = "-inf" if limits.iwr_min_pct is None else f"{limits.iwr_min_pct:+g} %"
            hi = "+inf" if limits.iwr_max_pct is None else f"{limits.iwr_max_pct:+g} %"
            reasons.append(f"J2951 IWR {iwr:+.2f} % is outside {lo} ... {hi} (over {scope})")
    elif limits.iwr_min_pct is not None or limits.iwr_max_pct is not None:
        reasons.append("J2951 IWR is undefined: the target has no inertial work")
    rmsse = j2951["rmsse_kmh"]
    if limits.rmsse_max_kmh is not None and rmsse is not None and rmsse >= limits.rmsse_max_kmh:
        reasons.append(f"J2951 RMSSE {rmsse:.2f} km/h is not below {limits.rmsse_max_kmh:g} km/h "
                       f"(over {scope})")
    return {"feasible": not reasons, "reasons": reasons}


def assess(target, driven, vehicle, limits: FeasibilityLimits | None = None) -> dict:
    """Drive quality of ``driven`` against ``target`` for ``vehicle``: J2951 ratings, WLTP and EPA
    tolerance bands, achieved measures and a FEASIBLE / NOT FEASIBLE verdict (see
    :class:`FeasibilityLimits`).

    ``target`` and ``driven`` are Cycles (or CSV paths / built-in names), ``vehicle`` a Vehicle (or a
    TOML path / built-in name). Returns a JSON-serialisable dict with keys ``j2951``, ``bands``
    (``wltp``, ``epa``), ``measures``, ``verdict``, ``limits``, ``target``, ``driven``, ``vehicle``,
    and, when the target has phases, ``phases``: name -> {t_start_s, t_end_s, j2951, bands, verdict}
    (:func:`phase_assessment`; the whole-trace verdict stays the one of the whole trace).
    """
    limits = limits or FeasibilityLimits()
    for rule in limits.band_rules:
        if rule not in BAND_RULES:
            raise InputError(f"unknown tolerance rule {rule!r} in limits (known: {', '.join(BAND_RULES)})")
    target = _as_cycle(target, "target cycle")
    driven = _as_cycle(driven, "driven trace")
    vehicle = load_vehicle(vehicle)
    j2951 = j2951_ratings(target, driven, vehicle)
    bands = {rule: tolerance_bands(target, driven, rule) for rule in BAND_RULES}
    measures = achieved_measures(target, driven, vehicle)
    report = {
        "target": {"name": target.name, "source": target.source, "dt_s": target.dt_s,
                   "t0_s": target.t0_s, "duration_s": target.duration_s},
        "driven": {"name": driven.name, "source": driven.source, "dt_s": driven.dt_s,
                   "t0_s": driven.t0_s, "duration_s": driven.duration_s,
                   "missing_at_end_s": max(0.0, _end_s(target) - _end_s(driven)),
                   "missing_at_start_s": max(0.0, driven.t0_s - target.t0_s)},
        "vehicle": vehicle.name,
        "j2951": j2951,
        "bands": bands,
        "measures": measures,
        "limits": limits.to_dict(),
        "verdict": verdict(j2951, bands, limits),
    }
    if target.phases:
        report["phases"] = phase_assessment(target, driven, vehicle, bands, limits)
    return report


def phase_bands(bands: dict, span: tuple, first: bool) -> dict:
    """The band result ``bands`` (of :func:`tolerance_bands`) restricted to the excursions that start in
    the phase span (t_start, t_end] (the first phase from its start): each excursion is counted in one
    phase, the one it starts in."""
    _, t0, t1 = span
    excursions = [exc for exc in bands["excursions"]
                  if in_span(np.array([exc["start_s"]]), t0, t1, first)[0]]
    n_bad = sum(1 for e in excursions if not e["allowed"])
    return {"rule": bands["rule"], "tolerance_kmh": bands["tolerance_kmh"], "allowance": bands["allowance"],
            "excursions": excursions, "n_excursions": len(excursions), "n_not_allowed": n_bad,
            "max_excess_kmh": max((e["max_excess_kmh"] for e in excursions), default=0.0),
            "time_outside_s": float(sum(e["duration_s"] for e in excursions)), "ok": n_bad == 0}


def phase_assessment(target: Cycle, driven: Cycle, vehicle, bands: dict, limits: FeasibilityLimits) -> dict:
    """Per phase of ``target``: its span, J2951 ratings (:func:`phase_j2951`), the band excursions that
    start in it (:func:`phase_bands`) and a verdict with the same limits: name -> dict."""
    ratings = phase_j2951(target, driven, vehicle)
    out = {}
    for k, span in enumerate(phase_spans(target)):
        name = span[0]
        j = ratings[name]
        phase_band = {rule: phase_bands(bands[rule], span, k == 0) for rule in bands}
        out[name] = {"t_start_s": span[1], "t_end_s": span[2],
                     "j2951": {key: value for key, value in j.items() if key not in ("t_start_s", "t_end_s")},
                     "bands": phase_band, "verdict": verdict(j, phase_band, limits, scope=f"phase {name}")}
    return out


# --------------------------------------------------------------------------------------------- text

# --------------------------------------------------------------------------------------------- pedals

def pedal_reversals(pedal, gap: float = PEDAL_REVERSAL_GAP) -> int:
    """Number of reversals of a pedal signal with a hysteresis of ``gap`` (fraction of full travel).

    The signal's direction is known once it has moved more than ``gap`` from where it started; a
    reversal is counted each time it then moves more than ``gap`` back from its last extreme (the
    highest point of a rise, the lowest of a fall). Movements smaller than ``gap`` are never counted,
    however often they repeat. This is the gap method of the steering wheel reversal rate (Östlund et
    al., "Driving performance assessment: methods and metrics", AIDE D2.2.5, 2005) applied to a pedal,
    without its low-pass prefilter.
    """
    u = np.asarray(pedal, dtype=float)
    if u.size < 2:
        return 0
    count, direction, high, low = 0, 0, u[0], u[0]
    for x in u[1:].tolist():
        if direction >= 0:
            high = max(high, x)
            if high - x > gap:
                count += direction > 0
                direction, low = -1, x
                continue
            if direction == 0:
                low = min(low, x)
                if x - low > gap:
                    direction, high = 1, x
        else:
            low = min(low, x)
            if x - low > gap:
                count += 1
                direction, high = 1, x
    return int(count)


def pedal_activity(time_s, pedal_acc, pedal_brake=None, gap: float = PEDAL_REVERSAL_GAP,
                   span_s: tuple | None = None) -> dict:
    """How hard a driver worked the pedals: full-load time, reversals per minute, pedal rate.

    ``time_s``: sample times (s); ``pedal_acc``, ``pedal_brake``: pedal positions 0..1 at those times
    (a simulated run's step means, stored at each step's end). The pedal is the one signed signal
    u = pedal_acc - pedal_brake (-1..1: a foot that moves from the accelerator to the brake moves u
    through 0). Over ``span_s`` = (start, end) if given, else the whole trace:

    - ``full_load_s``, ``full_load_pct``: time with the accelerator at or above :data:`FULL_LOAD_PEDAL`
      (each sample stands for the interval that ends at it), and its share of the span;
    - ``reversals``, ``reversals_per_min``: :func:`pedal_reversals` of u with ``gap``;
    - ``pedal_rate_p95_per_s``: the 95th percentile of |du/dt| between successive samples, 1/s
      (full travel per second; it depends on the sampling: at a 10 ms step it is close to the
      pedal's own speed).

    Returns a plain dict (also ``duration_s``, ``reversal_gap`` and ``full_load_pedal``).
    """
    t = np.asarray(time_s, dtype=float)
    acc = np.asarray(pedal_acc, dtype=float)
    u = acc - (0.0 if pedal_brake is None else np.asarray(pedal_brake, dtype=float))
    if t.size != acc.size or t.size != u.size:
        raise InputError(f"pedal_activity: {t.size} times but {acc.size} / {u.size} pedal samples")
    if span_s is not None:
        keep = (t >= span_s[0]) & (t <= span_s[1])
        t, acc, u = t[keep], acc[keep], u[keep]
    if t.size < 2:
        raise InputError("pedal_activity: fewer than 2 samples in the span")
    dt = np.diff(t)
    duration = float(t[-1] - t[0])
    full_load = float(np.sum(dt[acc[1:] >= FULL_LOAD_PEDAL]))
    reversals = pedal_reversals(u, gap)
    rate = np.abs(np.diff(u)) / np.where(dt > 0, dt, np.inf)
    return {
        "duration_s": duration,
        "full_load_s": full_load,
        "full_load_pct": 100.0 * full_load / duration if duration > 0 else None,
        "reversals": reversals,
        "reversals_per_min": 60.0 * reversals / duration if duration > 0 else None,
        "pedal_rate_p95_per_s": float(np.percentile(rate, 95.0)),
        "reversal_gap": float(gap),
        "full_load_pedal": FULL_LOAD_PEDAL,
    }


def format_pedal_activity(activity: dict) -> str:
    """One line: full-load time, reversals per minute (with the gap), pedal rate p95."""
    return (f"pedals: full load {activity['full_load_s']:.1f} s ({_fmt(activity['full_load_pct'], '.1f', ' %')}), "
            f"{_fmt(activity['reversals_per_min'], '.1f')} reversals/min "
            f"(gap {activity['reversal_gap'] * 100:g} % of travel), "
            f"pedal rate p95 {activity['pedal_rate_p95_per_s']:.2f} 1/s")


def _fmt(value, spec: str, unit: str = "") -> str:
    if value is None:
        return "n/a"
    return f"{value:{spec}}{unit}"


def _phase_lines(phases) -> list:
    """One line per phase: its span, J2951 ratings and band excursions (not allowed / all)."""
    if not phases:
        return []
    lines = ["by phase (a boundary sample ends its phase):"]
    for name, ph in phases.items():
        j = ph["j2951"]
        bands = "  ".join(f"{rule.upper()} {b['n_not_allowed']}/{b['n_excursions']}"
                          for rule, b in ph["bands"].items())
        lines.append(f"  {name:<12} {ph['t_start_s']:7.1f}-{ph['t_end_s']:7.1f} s  ER {_fmt(j['er_pct'], '+.2f', ' %')}  "
                     f"DR {_fmt(j['dr_pct'], '+.2f', ' %')}  IWR {_fmt(j['iwr_pct'], '+.2f', ' %')}  "
                     f"RMSSE {_fmt(j['rmsse_kmh'], '.3f', ' km/h')}  excursions not allowed/all: {bands}  "
                     f"{'FEASIBLE' if ph['verdict']['feasible'] else 'NOT FEASIBLE'}")
    return lines


def format_assessment(report: dict, max_band_reasons: int = 5) -> str:
    """A short human-readable block: J2951 ratings, band summary, measure deviations, verdict line and
    its reasons (at most ``max_band_reasons`` excursions per band rule; every other reason)."""
    lines = []
    tgt, drv = report.get("target", {}), report.get("driven", {})
    if tgt or drv:
        lines.append(f"drive quality: {drv.get('name', '?')} against {tgt.get('name', '?')} "
                     f"(vehicle {report.get('vehicle', '?')})")
    j = report["j2951"]
    lines.append("SAE J2951:  ER {}  DR {}  EER {}  ASCR {}  IWR {}  RMSSE {}".format(
        _fmt(j["er_pct"], "+.2f", " %"), _fmt(j["dr_pct"], "+.2f", " %"), _fmt(j["eer_pct"], "+.2f", " %"),
        _fmt(j["ascr_pct"], "+.2f", " %"), _fmt(j["iwr_pct"], "+.2f", " %"),
        _fmt(j["rmsse_kmh"], ".3f", " km/h")))
    for rule, band in report["bands"].items():
        status = "ok" if band["ok"] else "NOT OK"
        lines.append(f"{rule.upper()} band (+-{band['tolerance_kmh']:.2f} km/h, {band['allowance']}): "
                     f"{band['n_excursions']} excursion(s), {band['n_not_allowed']} not allowed, "
                     f"max {band['max_excess_kmh']:.2f} km/h, {band['time_outside_s']:.1f} s outside: {status}")
    dev = report["measures"]["deviation_pct"]
    labels = {"alpha": "alpha", "beta": "beta", "gamma": "gamma", "p_avg_w": "P_avg", "p_max_w": "P_max",
              "e_recup_j": "E_recup"}
    lines.append("measures, driven vs target:  " + "  ".join(
        f"{labels[k]} {_fmt(dev[k], '+.2f', ' %')}" for k in MEASURE_KEYS))
    measures = report["measures"]
    if "deviation_on_target_modes_pct" in measures:
        dev_fixed = measures["deviation_on_target_modes_pct"]
        lines.append(f"  on the target's modes ({measures['mode_agreement_pct']:.1f} % of the samples keep their "
                     "mode):  " + "  ".join(f"{labels[k]} {_fmt(dev_fixed[k], '+.2f', ' %')}"
                                            for k in ("alpha", "beta", "gamma")))
    lines.extend(_phase_lines(report.get("phases")))
    ver = report["verdict"]
    if ver["feasible"]:
        lines.append("verdict: FEASIBLE")
        return "\n".join(lines)
    lines.append(f"verdict: NOT FEASIBLE ({len(ver['reasons'])} reason(s))")
    band_prefixes = tuple(f"{rule.upper()} band:" for rule in BAND_RULES)
    for prefix in band_prefixes:
        band_reasons = [r for r in ver["reasons"] if r.startswith(prefix)]
        lines.extend(f"  - {r}" for r in band_reasons[:max_band_reasons])
        if len(band_reasons) > max_band_reasons:
            lines.append(f"  - ... {len(band_reasons) - max_band_reasons} more {prefix[:-1]} excursion(s) "
                         "not allowed (all of them in the JSON report)")
    lines.extend(f"  - {r}" for r in ver["reasons"] if not r.startswith(band_prefixes))
    return "\n".join(lines)
