"""``transform``: make a cycle equivalent to given measures while keeping its operating modes.

The result is checked from the cycle *as written* (rounded to the file's 6 decimals in km/h and parsed
back) with the same code as ``dynotools measures``; a changed mode, an a_max violation or a measure
deviation above tolerance is a failure.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..cycle import KMH_PER_MPS, Cycle, format_cycle_csv, load_cycle, parse_cycle_text
from ..errors import TransformError
from ..measures import COAST, IDLE, MODE_NAMES, coast_speed_mps, compute_measures, operating_modes
from ..physics import grade_force_n
from ..vehicle import load_vehicle
from .distance import requirement_label as distance_label
from .drivable import drivable_checks, drivable_label
from .model import build_model
from .problem import (ACCEL_CHECK_TOL_MPS2, MEASURE_TOL_PCT, Problem, accel_excess_mps2, build_problem,
                      format_ranges, time_ranges)
from .rde_targets import rde_request
from .solver import solve

SPEED_DECIMALS = 6
#: a fixed sample may move by file rounding only (km/h)
FIXED_TOL_KMH = 10.0 ** -SPEED_DECIMALS
#: relative slack on the P_max bound and the speed bound in the checks
BOUND_REL_TOL = 1e-6
#: a coast sample of the written cycle lies this close to its coasting speed, m/s: the NLP holds it on
#: v_coast (an equality, :func:`dynotools.transform.model.mode_rows`) and the file's rounding of v_k and
#: v_{k-1} moves it by < 3e-7 m/s
COAST_BOUNDARY_TOL_MPS = 1e-6

@dataclass
class TransformResult:
    """Outcome of :func:`transform`.

    ``cycle`` is the new cycle exactly as written (``csv_text`` parsed back); ``report`` is a
    JSON-serialisable dict (inputs, targets, measures, deviations, similarity, checks, solver);
    ``ok`` is true when every check passed; ``modes`` are the new cycle's operating modes;
    ``inserted_mask`` / ``fixed_mask`` mark the inserted and all fixed (idle, kept, inserted) samples.
    """

    cycle: Cycle
    csv_text: str
    report: dict
    ok: bool
    modes: np.ndarray
    original: Cycle
    warnings: list = field(default_factory=list)
    inserted_mask: np.ndarray | None = None
    fixed_mask: np.ndarray | None = None

    @property
    def failures(self) -> list:
        """Names of the checks that failed."""
        return [name for name, c in self.report["checks"].items() if not c["pass"]]

    def to_dict(self) -> dict:
        """The JSON report (inputs, targets, measures, deviations, similarity, checks, solver)."""
        return self.report

    def to_dataframe(self):
        """Original and new speed per sample (km/h), the new cycle's mode, inserted and fixed samples,
        as a pandas DataFrame indexed by ``time_s`` (pandas is optional)."""
        from ..tables import data_frame

        n = self.cycle.n
        columns = {"original_speed_kmh": self.original.speed_kmh[:n], "speed_kmh": self.cycle.speed_kmh,
                   "mode": [MODE_NAMES[int(m)] for m in self.modes]}
        for key, mask in (("inserted", self.inserted_mask), ("fixed", self.fixed_mask)):
            if mask is not None:
                columns[key] = np.asarray(mask, dtype=bool)
        return data_frame(columns, index=self.cycle.time_s, index_name="time_s")

    def plot(self, title=None):
        """Original vs transformed speed, traction shaded (:func:`dynotools.plot.plot_transform`): a Figure."""
        from ..plot import plot_transform

        return plot_transform(self.original, self.cycle, self.modes, inserted=self.inserted_mask, title=title)


def transform(cycle, vehicle, *, alpha=None, beta=None, gamma=None, like=None, p_avg_w=None, p_max_w=None,
              e_recup_j=None, inserts=(), keep=(), decel_max_mps2=None, v_max_mps=None, objective="similar",
              start=None, reference=None, proximity_weight=None, mode_margin_mps=None, progress=None,
              strict=True, name=None, va_pos95_max_m2ps3=None, rpa_min_mps2=None,
              rde_valid=False, distance_m=None, keep_distance=False, drivable=False,
              drivable_margin=None) -> TransformResult:
    """Transform ``cycle`` into an equivalent one for ``vehicle`` (Nyberg et al., IEEE TVT 2017, Sec. VI).

    Parameters (SI units)
    ----------
    cycle, vehicle : Cycle / Vehicle, or a built-in name or file path.
    alpha, beta, gamma : targets (m^2/s^2, -, m/s^2); each left out stays the original's.
    like : Cycle or name whose alpha, beta, gamma for ``vehicle`` are the targets (explicit
        alpha/beta/gamma override single values).
    p_avg_w, e_recup_j : P_avg (W) and E_recup (J) as equalities; p_max_w : P_max bound (W).
    inserts : sequence of (segment, t_s): a segment Cycle (or path / shipped segment name) placed at
        t_s and fixed. keep : sequence of (t0_s, t1_s): windows of the original kept fixed.
    decel_max_mps2 : optional deceleration limit; v_max_mps : speed bound (default: the vehicle's).
    objective : "similar" (jerk + proximity, default) or "paper" (pure jerk, eq. 29).
    start : initial guess (Cycle or array on the cycle's grid); also the proximity reference unless
        ``reference`` is given. A perturbed ``start`` gives a distinct variant.
    proximity_weight : weight w of the proximity term (default 0.1).
    distance_m : the distance the new cycle must have (m), an equality row of the NLP; keep_distance :
        hold the source cycle's distance instead (:mod:`dynotools.transform.distance`). Without either
        the distance is free and drifts (5-15 % on the paper's problems).
    drivable : also bound the wheel force, power and brake force by the vehicle's limits, less a reserve
        of ``drivable_margin`` (default 5 %), so that the FMU check passes (:mod:`dynotools.transform.drivable`).
    mode_margin_mps : distance (m/s) every moving sample keeps from its mode boundary v = v_coast
        (default 1e-3). A transformed cycle tends to run along the boundaries; a larger margin (e.g.
        0.1 m/s) keeps its modes, and so its measures, when it is driven with small speed errors.
    progress : callable(dict) called every IPOPT iteration with iteration, constraint_violation,
        objective, elapsed_s.
    strict : raise :class:`TransformError` when a check of the written cycle fails (default);
        otherwise return the result with ``ok`` false.
    va_pos95_max_m2ps3, rpa_min_mps2 : {bin: value} with bin "urban", "rural" or "motorway": RDE trip
        dynamics bounds v*a_pos[95] <= value (m^2/s^3) and RPA >= value (m/s^2) in that speed bin.
    rde_valid : True for valid RDE dynamics (the limits of :mod:`dynotools.rde`) in every bin the cycle
        has, or a list of bins. The bounds are smooth sufficient rows with each sample kept in its bin
        (:mod:`dynotools.transform.rde_targets`, docs/method.md section 5); the written file is checked
        with :func:`dynotools.rde.trip_dynamics` and the report gains ``rde`` (per bin, the keys of
        ``measures``), ``rde_original`` and ``rde_targets``.

    Raises ``InputError`` for impossible inputs (before solving) and ``TransformError`` when the
    NLP is infeasible or the solver fails (naming the requirement that could not be met).
    """
    t_build = time.perf_counter()
    cycle = load_cycle(cycle)
    vehicle = load_vehicle(vehicle)
    requirements = dict(alpha=alpha, beta=beta, gamma=gamma, like=like, p_avg_w=p_avg_w, p_max_w=p_max_w,
                        e_recup_j=e_recup_j, inserts=inserts, keep=keep, decel_max_mps2=decel_max_mps2,
                        v_max_mps=v_max_mps, rde=rde_request(va_pos95_max_m2ps3, rpa_min_mps2, rde_valid),
                        distance_m=distance_m, keep_distance=keep_distance,
                        drivable=drivable, drivable_margin=drivable_margin)
    settings = dict(objective=objective, start=start, reference=reference, proximity_weight=proximity_weight,
                    mode_margin_mps=mode_margin_mps)
    problem = build_problem(cycle, vehicle, **requirements, **settings)
    like_name = None
    if like is not None:
        like_name = like.name if isinstance(like, Cycle) else str(like)
    model = build_model(problem)
    free = problem.free_index
    outcome = solve(model, problem.v_guess[free], problem.lower_mps[free], problem.upper_mps[free],
                    progress=progress, t_build_start=t_build)
    if not outcome.success:
        raise TransformError(_diagnose(cycle, vehicle, problem, model, outcome, requirements, settings))

    v = problem.v_start.copy()
    v[free] = outcome.x
    v = np.clip(v, problem.lower_mps, problem.upper_mps)
    v[problem.target_modes == IDLE] = 0.0
    new_name = name or f"{cycle.name}_transformed"
    unrounded = cycle.with_speed(v, name=new_name, source="transform")
    csv_text = format_cycle_csv(unrounded, SPEED_DECIMALS)
    written = parse_cycle_text(csv_text, f"<{new_name}.csv>", name=new_name)
    # as read back from the file: speed, grade_pct and phase columns, rounded as written
    written = Cycle(new_name, written.speed_mps, cycle.dt_s, cycle.t0_s, "transform",
                    grade_profile=written.grade_profile, phase_labels=written.phase_labels)
    report, modes = _report(problem, model, outcome, unrounded, written, like_name)
    result = TransformResult(cycle=written, csv_text=csv_text, report=report, ok=report["ok"], modes=modes,
                             original=cycle, warnings=list(problem.warnings),
                             inserted_mask=problem.inserted.copy(), fixed_mask=problem.fixed.copy())
    if strict and not result.ok:
        err = TransformError("the transformed cycle fails its checks: " + "; ".join(
            f"{n} ({report['checks'][n]['detail']})" for n in result.failures))
        err.result = result
        raise err
    return result


# ----------------------------------------------------------------------------------------- failure

#: IPOPT iterations for each trial solve that looks for the requirement to blame
DIAGNOSIS_MAX_ITER = 150


def _optional_requirements(problem: Problem, requirements: dict):
    """(label, changes) for each requirement beyond keeping the modes and a_max, most specific first."""
    targets = problem.targets
    out = [] if problem.rde is None else problem.rde.optional_requirements()
    if "p_max_w" in targets:
        out.append((f"P_max <= {targets['p_max_w'] / 1000:g} kW", {"p_max_w": None}))
    if "p_avg_w" in targets:
        out.append((f"P_avg = {targets['p_avg_w'] / 1000:g} kW", {"p_avg_w": None}))
    if "e_recup_j" in targets:
        out.append((f"E_recup = {targets['e_recup_j'] / 1e6:.6g} MJ", {"e_recup_j": None}))
    if "distance_m" in targets:
        out.append((distance_label(targets["distance_m"]), {"distance_m": None, "keep_distance": False}))
    if problem.drivable is not None:
        out.append((drivable_label(problem.drivable), {"drivable": False, "drivable_margin": None}))
    if problem.decel_max_mps2 is not None:
        out.append((f"maximum deceleration {problem.decel_max_mps2:g} m/s^2", {"decel_max_mps2": None}))
    if requirements.get("v_max_mps") is not None:
        out.append((f"maximum speed {problem.v_max_mps * KMH_PER_MPS:g} km/h", {"v_max_mps": None}))
    if problem.inserts:
        labels = ", ".join(ins.label or ins.segment.name for ins in problem.inserts)
        out.append((f"inserted segment {labels} (with the modes around it)", {"inserts": ()}))
    if problem.keep_windows:
        out.append(("kept windows " + ", ".join(f"{a:g}:{b:g} s" for a, b in problem.keep_windows), {"keep": ()}))
    if any(requirements.get(k) is not None for k in ("alpha", "beta", "gamma", "like")):
        like = requirements.get("like")
        if like is not None:
            what = f"alpha, beta, gamma of {like.name if isinstance(like, Cycle) else like}"
        else:
            what = "the alpha/beta/gamma targets"
        out.append((what, {"alpha": None, "beta": None, "gamma": None, "like": None}))
    return out


def _diagnose(cycle, vehicle, problem, model, outcome, requirements, settings) -> str:
    """One line naming the requirement that could not be met: the first optional requirement whose
    removal makes the problem solvable, else the worst-violated constraint group."""
    status = f"IPOPT status {outcome.status} after {outcome.iterations} iterations"
    for label, changes in _optional_requirements(problem, requirements):
        trial = build_problem(cycle, vehicle, **{**requirements, **changes}, **settings)
        trial_model = build_model(trial)
        free = trial.free_index
        result = solve(trial_model, trial.v_guess[free], trial.lower_mps[free], trial.upper_mps[free],
                       max_iter=DIAGNOSIS_MAX_ITER)
        if result.success:
            return (f"infeasible requirement: {label} cannot be met together with the operating modes, a_max "
                    f"and the other requirements (without it the problem solves); {status}")
    return _failure_message(model, outcome)


def _failure_message(model, outcome) -> str:
    worst = []
    offset = 0
    for block in model.blocks:
        rows = slice(offset, offset + block.size)
        offset += block.size
        g = outcome.g[rows]
        viol = np.maximum(np.maximum(block.lb - g, g - block.ub), 0.0)
        if viol.size and float(viol.max()) > 1e-6:
            k = int(np.argmax(viol))
            worst.append((float(viol[k]), block, float(block.time_s[k])))
    status = f"IPOPT status {outcome.status} after {outcome.iterations} iterations"
    if not worst:
        return f"the solver did not converge: {status} (all requirements met to 1e-6 at its last point)"
    worst.sort(key=lambda w: -w[0])
    viol, block, t_s = worst[0]
    if block.size == 1:
        where = f"off by {100 * viol:.3g} %"
    elif block.name == "p_max":
        where = f"exceeded by {viol * block.scale / 1000:.3g} kW at t = {t_s:g} s"
    else:
        where = f"violated by {viol:.3g} {block.unit} at t = {t_s:g} s"
    others = [w[1].name for w in worst[1:]]
    also = f"; also violated: {', '.join(others)}" if others else ""
    return f"infeasible requirement: {block.requirement} cannot be met ({where}{also}); {status}"


# ----------------------------------------------------------------------------------------- report

def _check(passed, worst, limit, unit, detail):
    return {"pass": bool(passed), "worst": worst, "limit": limit, "unit": unit, "detail": detail}


def similarity(original: Cycle, new: Cycle, modes) -> dict:
    """How close ``new`` stays to ``original``: RMS speed error, max |dv|, distance change and the
    change of each micro-trip's peak speed (micro-trips: runs of moving samples of ``modes``)."""
    v0, v1 = original.speed_mps, new.speed_mps
    diff_kmh = (v1 - v0) * KMH_PER_MPS
    d0, d1 = original.distance_m, new.distance_m
    trips = []
    moving = np.asarray(modes) != IDLE
    for t_a, t_b in time_ranges(new.time_s, moving):
        a = original.index_of_time(t_a)
        b = original.index_of_time(t_b) + 1
        p0 = float(v0[a:b].max()) * KMH_PER_MPS
        p1 = float(v1[a:b].max()) * KMH_PER_MPS
        trips.append({"t_start_s": t_a, "t_end_s": t_b, "peak_original_kmh": p0, "peak_kmh": p1,
                      "peak_change_kmh": p1 - p0})
    return {
        "rmsse_kmh": float(np.sqrt(np.mean(diff_kmh ** 2))),
        "max_abs_dv_kmh": float(np.max(np.abs(diff_kmh))),
        "distance_original_m": d0, "distance_m": d1,
        "distance_change_pct": 100.0 * (d1 - d0) / d0 if d0 > 0 else None,
        "max_abs_peak_change_kmh": max((abs(t["peak_change_kmh"]) for t in trips), default=0.0),
        "micro_trips": trips,
    }


def _coast_offsets_mps(cycle: Cycle, vehicle, coast_mask) -> np.ndarray:
    """v_k - v_coast(v_{k-1}) (eq. 19, on grade_k) at the samples of ``coast_mask``, m/s."""
    v = cycle.speed_mps
    v_prev = np.concatenate(([v[0]], v[:-1]))
    v_coast = coast_speed_mps(v_prev, cycle.dt_s, vehicle, cycle.grade if cycle.has_grade else 0.0)
    return (v - v_coast)[np.asarray(coast_mask, dtype=bool)]


def _checks(problem: Problem, written: Cycle, modes, achieved):
    """Every check of the written cycle against the problem: measures on target, modes kept, coast samples on
    their boundary, a_max, deceleration, idle and fixed samples, speed bounds, drivable and RDE rows. Returns
    (checks, deviations in %, the report's RDE sections)."""
    checks, deviations = _measure_checks(problem.targets, achieved)
    changed = modes != problem.target_modes
    checks["modes_identical"] = _check(
        not changed.any(), int(changed.sum()), 0, "samples",
        "all modes kept" if not changed.any() else
        f"{int(changed.sum())} sample(s) changed mode at {format_ranges(time_ranges(written.time_s, changed))}")
    # the coast samples the NLP places (a fixed interval keeps the original's sample, as it was)
    placed = np.r_[False, ~(problem.fixed[1:] & problem.fixed[:-1])]
    coast_off = _coast_offsets_mps(written, problem.vehicle, (problem.target_modes == COAST) & placed)
    worst_c = float(np.max(np.abs(coast_off), initial=0.0))
    checks["coast_on_boundary"] = _check(worst_c <= COAST_BOUNDARY_TOL_MPS, worst_c, COAST_BOUNDARY_TOL_MPS, "m/s",
                                         f"{coast_off.size} coast samples, largest |v - v_coast| {worst_c:.3g} m/s")
    if problem.drivable is not None:
        checks.update(drivable_checks(written, problem.vehicle, problem.drivable))
    checks.update(_speed_checks(problem, written))
    rde_sections = {}
    if problem.rde is not None:  # trip dynamics of the written file, by the code of `measures`
        rde_checks, rde_sections = problem.rde.report(written)
        checks.update(rde_checks)
    return checks, deviations, rde_sections


def _measure_checks(targets: dict, achieved) -> tuple:
    """(checks, deviations in %) of the achieved measures against their targets and the P_max bound."""
    checks, deviations = {}, {}
    for key in ("alpha", "beta", "gamma", "p_avg_w", "e_recup_j", "distance_m"):
        if key not in targets:
            continue
        target = targets[key]
        dev = 100.0 * (getattr(achieved, key) - target) / abs(target)
        deviations[key] = dev
        checks[f"{key}_deviation"] = _check(abs(dev) <= MEASURE_TOL_PCT, abs(dev), MEASURE_TOL_PCT, "%",
                                            f"{key} off target by {dev:.3g} %")
    if "p_max_w" in targets:
        bound = targets["p_max_w"]
        deviations["p_max_w"] = 100.0 * (achieved.p_max_w - bound) / bound
        checks["p_max_bound"] = _check(achieved.p_max_w <= bound * (1 + BOUND_REL_TOL), achieved.p_max_w, bound, "W",
                                       f"P_max {achieved.p_max_w / 1000:.6g} kW, bound {bound / 1000:g} kW")
    return checks, deviations


def _speed_checks(problem: Problem, written: Cycle) -> dict:
    """The checks of the written speeds: a_max and the deceleration limit held, idle and fixed samples
    unchanged, the speed bounds held."""
    dt, t, vehicle = written.dt_s, written.time_s, problem.vehicle
    checks = {}
    excess = accel_excess_mps2(written.speed_mps, dt, vehicle)
    worst_a = float(excess.max())
    k = int(np.argmax(excess))
    checks["a_max_held"] = _check(worst_a <= ACCEL_CHECK_TOL_MPS2, worst_a, ACCEL_CHECK_TOL_MPS2, "m/s^2",
                                  f"largest a - a_max(v) {worst_a:.3g} m/s^2 at t = {t[k + 1]:g} s")
    if problem.decel_max_mps2 is not None:
        decel = -np.diff(written.speed_mps) / dt
        worst_d = float(decel.max())
        checks["decel_max_held"] = _check(worst_d <= problem.decel_max_mps2 + ACCEL_CHECK_TOL_MPS2, worst_d,
                                          problem.decel_max_mps2, "m/s^2", f"largest deceleration {worst_d:.4g} m/s^2")
    idle = problem.target_modes == IDLE
    idle_dev = float(np.max(written.speed_kmh[idle], initial=0.0))
    checks["idle_unchanged"] = _check(idle_dev == 0.0, idle_dev, 0.0, "km/h",
                                      f"{int(idle.sum())} idle samples, largest speed {idle_dev:g} km/h")
    fixed = problem.fixed & ~idle
    fixed_dev = float(np.max(np.abs(written.speed_kmh - problem.v_start * KMH_PER_MPS)[fixed], initial=0.0))
    checks["fixed_unchanged"] = _check(fixed_dev <= FIXED_TOL_KMH, fixed_dev, FIXED_TOL_KMH, "km/h",
                                       f"{int(fixed.sum())} kept/inserted samples, largest change {fixed_dev:.3g} km/h")
    v_max = problem.v_max_mps
    top = float(written.speed_mps.max())
    lowest_moving = float(written.speed_mps[~idle].min())
    bounds_ok = lowest_moving > 0 and (v_max is None or top <= v_max * (1 + BOUND_REL_TOL))
    bound_text = "" if v_max is None else f", bound {v_max * KMH_PER_MPS:g} km/h"
    checks["bounds_held"] = _check(
        bounds_ok, top * KMH_PER_MPS, None if v_max is None else v_max * KMH_PER_MPS, "km/h",
        f"moving speeds {lowest_moving * KMH_PER_MPS:.4g}..{top * KMH_PER_MPS:.4g} km/h{bound_text}")
    return checks


def _report(problem: Problem, model, outcome, unrounded: Cycle, written: Cycle, like_name):
    """The transformation's report: inputs, targets, measures, the checks of :func:`_checks`, solver figures."""
    cycle, vehicle = problem.cycle, problem.vehicle
    dt = cycle.dt_s
    modes = operating_modes(written.speed_mps, dt, vehicle, grade=written.grade if written.has_grade else 0.0)
    achieved = compute_measures(written, vehicle)
    at_solution = compute_measures(unrounded, vehicle, modes=problem.target_modes)
    targets = problem.targets
    checks, deviations, rde_sections = _checks(problem, written, modes, achieved)
    idle = problem.target_modes == IDLE
    v_max = problem.v_max_mps
    ok = all(c["pass"] for c in checks.values())

    report = {
        "ok": ok,
        "inputs": {
            "cycle": {"name": cycle.name, "source": cycle.source, "samples": cycle.n, "dt_s": dt,
                      "t0_s": cycle.t0_s},
            "vehicle": vehicle.describe(),
            "like": like_name,
            "inserts": [{"segment": ins.segment.name, "source": ins.segment.source, "t_s": ins.t_s,
                         "t_end_s": ins.t_s + (ins.segment.n - 1) * dt, "samples": ins.segment.n}
                        for ins in problem.inserts],
            "keep": [{"t0_s": a, "t1_s": b} for a, b in problem.keep_windows],
            "decel_max_mps2": problem.decel_max_mps2,
            "v_max_mps": v_max,
            "objective": problem.objective,
            "proximity_weight": problem.proximity_weight,
            "mode_margin_mps": problem.mode_margin_mps,
            "drivable": None if problem.drivable is None else problem.drivable.describe(),
        },
        "targets": dict(targets),
        "measures": {
            "original": problem.original.to_dict(),
            "at_solution": at_solution.to_dict(),
            "achieved": achieved.to_dict(),
        },
        "deviations_pct": deviations,
        "similarity": similarity(cycle, written, modes),
        "checks": checks,
        "solver": {
            "status": outcome.status, "success": outcome.success, "iterations": outcome.iterations,
            "objective": outcome.objective, "build_s": outcome.build_s, "solve_s": outcome.solve_s,
            "variables": int(problem.free_index.size), "samples": cycle.n,
            "fixed_samples": int(problem.fixed.sum()), "idle_samples": int(idle.sum()),
            "equalities": int(sum(int(np.sum(b.lb == b.ub)) for b in model.blocks)),
            "inequalities": int(sum(int(np.sum(b.lb != b.ub)) for b in model.blocks)),
            "constraint_blocks": {b.name: b.size for b in model.blocks},
        },
        "modes": {MODE_NAMES[m]: int(np.sum(modes == m)) for m in MODE_NAMES},
        "warnings": list(problem.warnings),
    }
    report.update(rde_sections)
    if cycle.has_grade:
        report["grade"] = grade_report(cycle, written)
    return report, modes


def grade_report(original: Cycle, new: Cycle) -> dict:
    """How the grade profile went through the transformation. It stays attached to time: sample k of the
    new cycle has the original's grade_k (docs/method.md, "Grade in the transformation"). The distance
    changes, so the route the new cycle drives is the original's grade profile stretched or squeezed in
    distance; the climb and the altitude change it implies say by how much."""
    def heights(cycle):
        rise = cycle_rise_m(cycle)
        return float(np.sum(np.maximum(rise, 0.0))), float(np.sum(rise))

    climb_0, change_0 = heights(original)
    climb_1, change_1 = heights(new)
    return {
        "attached_to": "time",
        "why": "the NLP's variables are the speeds on the fixed time grid; a grade attached to distance would "
               "make every mode and power row depend on all earlier speeds (the distance driven) and would "
               "move grade steps between samples, breaking the banded structure and the smooth rows",
        "grade_min_pct": float(original.grade.min() * 100.0), "grade_max_pct": float(original.grade.max() * 100.0),
        "climb_original_m": climb_0, "climb_m": climb_1,
        "altitude_change_original_m": change_0, "altitude_change_m": change_1,
        "distance_original_m": original.distance_m, "distance_m": new.distance_m,
    }


def cycle_rise_m(cycle: Cycle) -> np.ndarray:
    """Altitude gained over each interval [k-1, k], m: d_k sin(atan(grade_k)) with d_k the interval's
    trapezoidal distance (the inverse of :func:`dynotools.cycle.grade_from_altitude`)."""
    v = cycle.speed_mps
    d = 0.5 * (v[1:] + v[:-1]) * cycle.dt_s
    return d * grade_force_n(1.0, cycle.grade[1:], g_mps2=1.0)
