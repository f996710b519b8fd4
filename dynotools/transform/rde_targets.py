"""RDE trip dynamics as requirements of the transformation: v*a_pos[95] upper bounds, RPA lower bounds and
the EU validity limits, per speed bin (docs/method.md, section 5, "RDE dynamics as targets").

The quantities and limits are those of :mod:`dynotools.rde` (Regulation (EU) 2016/646 Annex IIIA
Appendix 7a, as carried into 2017/1151): a_i = (v_i+1 - v_i-1) / (2 dt), the samples with a_i > 0.1 m/s^2
count as accelerating, bins by the sample's own speed (urban <= 60 < rural <= 90 < motorway km/h),
v*a_pos[95] the 95 % percentile rank value of v_i a_i over a bin's accelerating samples, RPA the sum of
dt v_i a_i over them divided by the bin's distance. Neither is smooth in the speeds: a sample enters or
leaves the bin and the accelerating set at a threshold, and a percentile is a sort. The transformation
(the NLP of Nyberg, Frisk, Nielsen, IEEE TVT 66(3), 2017, with its modes, a_max and measures kept) gets
them as smooth rows that are *sufficient* for the percentile and the ratio, in the way the paper fixes
the operating modes:

- **Bins fixed by the start trace.** Every free sample keeps the speed bin of the source (with inserted
  segments pasted in) through its variable bounds (urban <= 60 km/h, rural 60 + 1e-5 .. 90 km/h,
  motorway >= 90 + 1e-5 km/h), so a bin's samples, their number and the sample set of its distance do
  not change. The check reads the written file's bins again.
- **Accelerating samples kept accelerating.** The source's accelerating samples P of a constrained bin
  keep a_i >= 0.1 m/s^2 + 1e-5 (one linear row each). Other samples may become accelerating; the
  accelerating set of the result contains P, so it has M' >= M = |P| samples.
- **v*a_pos[95] <= L.** The percentile of M values lies at or below the (M - K)-th smallest, with
  K = M - ceil(0.95 M) (the rank convention of :func:`dynotools.rde.percentile_95`). So: the K samples
  of P with the largest source v*a (the set T, fixed like the modes) are left free, and every other
  sample of the bin keeps v_i a_i <= L (a bilinear row on v_i-1, v_i, v_i+1; on a flat cycle a sample
  between two brake or coast intervals needs none: their mode rows keep v_i a_i below v_i x 1e-4 / (2 dt)).
  At most K values of the result exceed L, and K(M) does not fall as M' grows: the result's v*a_pos[95] is <= L. Keeping every
  sample of the bin under L (no T) would be sufficient as well, but bounds the largest v*a, not the
  95th percentile.
- **RPA >= R.** RPA is a ratio of sums over the bin. With the bins fixed the denominator is the bin's
  distance dt sum v_i, and the smooth row sum_{i in P} v_i a_i dt >= R dt sum_bin v_i is sufficient:
  the samples that become accelerating add v_i a_i > 0 to the result's numerator.
- **Valid RDE dynamics** (for each bin the cycle has). The limits of :mod:`dynotools.rde` move with the
  bin's mean speed v_k: the v*a_pos[95] limit rises with v_k (one step down at 74.6 km/h) and the RPA
  limit falls. One linear row keeps the bin's mean speed at or above v_lo = the source's minus
  :data:`MEAN_SPEED_SLACK_KMH` (or the bin's lowest speed), and the rows above take the least
  v*a_pos[95] limit and the largest RPA limit over mean speeds >= v_lo, so the result's own limits
  (at its own mean speed) are met. The 150 accelerating samples a bin must hold are a property of a
  trip's length that the transformation does not change: reported per bin, not required.

After the solve the written file is read again and :func:`dynotools.rde.trip_dynamics` (the code of
``dynotools measures``) gives the achieved values, checked against the requested limits (for valid
dynamics, rde.py's own verdicts at the achieved mean speeds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from .. import rde
from ..cycle import MAX_SPEED_KMH
from ..errors import InputError, TransformError, checked_number
from ..measures import COAST_TOLERANCE_MPS, TRACTION
from ..units import KMH_PER_MPS

#: a sample's speed bound is this far inside the bin it must keep (km/h): above the 1e-6 km/h of the file
BIN_MARGIN_KMH = 1e-5
#: the source's accelerating samples keep a >= 0.1 m/s^2 + this (the file's rounding moves a by < 3e-7)
ACCEL_MARGIN_MPS2 = 1e-5
#: margin kept below a v*a bound, m^2/s^3 (the file's rounding moves v a by ~ 1e-5 at 140 km/h)
VA_MARGIN_M2PS3 = 1e-4
#: relative margin kept above the RPA bound and the mean-speed bound
SUM_MARGIN_REL = 1e-6
#: with valid RDE dynamics as target, a bin's mean speed may fall this far below the source's, km/h;
#: the limits are taken at that lower speed (e.g. urban: the v*a_pos[95] limit 0.41 m^2/s^3 lower)
MEAN_SPEED_SLACK_KMH = 3.0
#: (lowest, highest) requested values: v*a_pos[95] bound (m^2/s^3), RPA bound (m/s^2)
VA_POS95_RANGE = (0.1, 1000.0)
RPA_RANGE = (1e-4, 10.0)
#: each bin's speed range, km/h
BIN_RANGE_KMH = {"urban": (0.0, rde.URBAN_MAX_KMH), "rural": (rde.URBAN_MAX_KMH, rde.RURAL_MAX_KMH),
                 "motorway": (rde.RURAL_MAX_KMH, math.inf)}


@dataclass(frozen=True)
class RdeRequest:
    """What is asked: ``va_pos95_max_m2ps3`` and ``rpa_min_mps2`` as ((bin, value), ...), and ``valid``:
    False, True (every bin the cycle has) or a tuple of bins that must have valid RDE dynamics."""

    va_pos95_max_m2ps3: tuple = ()
    rpa_min_mps2: tuple = ()
    valid: object = False

    def without(self, kind: str, name: str, bins_present=()) -> RdeRequest | None:
        """This request less one requirement (``kind`` "va", "rpa" or "valid" of bin ``name``); None if empty."""
        if kind == "va":
            out = replace(self, va_pos95_max_m2ps3=tuple(p for p in self.va_pos95_max_m2ps3 if p[0] != name))
        elif kind == "rpa":
            out = replace(self, rpa_min_mps2=tuple(p for p in self.rpa_min_mps2 if p[0] != name))
        else:
            bins = bins_present if self.valid is True else self.valid
            out = replace(self, valid=tuple(b for b in bins if b != name) or False)
        return None if not (out.va_pos95_max_m2ps3 or out.rpa_min_mps2 or out.valid) else out


def _bounds_per_bin(values, what, unit, value_range) -> tuple:
    if values is None:
        return ()
    items = values.items() if isinstance(values, dict) else values
    out = {}
    for name, value in items:
        if name not in rde.BINS:
            raise InputError(f"{what}: unknown speed bin {name!r} (one of {', '.join(rde.BINS)})")
        if name in out:
            raise InputError(f"{what}: the {name} bin is given twice")
        out[name] = checked_number(value, f"{what} of the {name} bin", value_range, unit)
    return tuple(out.items())


def rde_request(va_pos95_max_m2ps3=None, rpa_min_mps2=None, valid=False) -> RdeRequest | None:
    """Check and collect the RDE requirements ({bin: value} or pairs; ``valid`` True, False or bins);
    None when nothing is asked."""
    va = _bounds_per_bin(va_pos95_max_m2ps3, "v*a_pos[95] bound", "m^2/s^3", VA_POS95_RANGE)
    rpa = _bounds_per_bin(rpa_min_mps2, "RPA bound", "m/s^2", RPA_RANGE)
    if valid not in (True, False, None):
        bins = tuple(valid)
        for name in bins:
            if name not in rde.BINS:
                raise InputError(f"valid RDE dynamics: unknown speed bin {name!r} (one of {', '.join(rde.BINS)})")
        valid = bins or False
    if not (va or rpa or valid):
        return None
    return RdeRequest(va, rpa, bool(valid) if valid in (True, False, None) else valid)


# ----------------------------------------------------------------------------------------- the plan

@dataclass
class BinTarget:
    """The rows of one constrained bin: the bounds (None where not asked), the source's accelerating
    samples ``positive`` (P), the samples ``unbounded`` (T) left out of the v*a rows, the mean-speed
    bound (km/h, valid dynamics only) and the labels of the requirements."""

    name: str
    index: int
    samples: np.ndarray
    positive: np.ndarray
    unbounded: np.ndarray
    va_max_m2ps3: float | None = None
    rpa_min_mps2: float | None = None
    valid: bool = False
    mean_speed_min_kmh: float | None = None
    source_mean_speed_kmh: float = 0.0
    keep_positive: bool = False
    va_label: str = ""
    rpa_label: str = ""

    def to_dict(self) -> dict:
        return {"va_pos95_max_m2ps3": self.va_max_m2ps3, "rpa_min_mps2": self.rpa_min_mps2, "valid": self.valid,
                "mean_speed_min_kmh": self.mean_speed_min_kmh, "source_mean_speed_kmh": self.source_mean_speed_kmh,
                "samples": int(self.samples.size), "accelerating_samples_kept": int(self.positive.size),
                "samples_above_the_v_a_bound_allowed": int(self.unbounded.size)}


@dataclass
class RdePlan:
    """The RDE requirements on one problem: ``bins`` (0/1/2 per sample, of the start trace) and a
    :class:`BinTarget` per constrained bin. :meth:`blocks` gives the NLP rows, :meth:`report` the checks
    of the written cycle."""

    request: RdeRequest
    bins: np.ndarray
    bins_present: tuple
    targets: list = field(default_factory=list)
    original_dynamics: dict = field(default_factory=dict)

    # --------------------------------------------------------------------------- rows

    def blocks(self, problem, v) -> list:
        """The constraint blocks (:class:`dynotools.transform.model.Block`) on the full trace ``v``."""
        from .model import Block  # model imports problem, which imports this module

        n = problem.cycle.n
        dt = problem.cycle.dt_s
        fixed = problem.fixed
        time_s = problem.cycle.time_s
        blocks = []
        kept = [t for t in self.targets if t.keep_positive]
        positive = np.concatenate([t.positive for t in kept] + [np.zeros(0, dtype=np.int64)])
        rows = positive[~(fixed[positive - 1] & fixed[positive + 1])]
        if rows.size:
            k = 1.0 / (2.0 * dt)
            expr = (v[(rows + 1).tolist()] - v[(rows - 1).tolist()]) * k
            jac = _rows_jacobian(rows, [(-1, _const(-k, rows.size)), (1, _const(k, rows.size))], n)
            names = ", ".join(t.name for t in kept)
            blocks.append(Block("rde_accelerating", f"the accelerating samples (a > {rde.A_POS_MIN_MPS2:g} m/s^2) "
                                f"of the {names} bin(s) kept accelerating", expr, jac,
                                np.full(rows.size, rde.A_POS_MIN_MPS2 + ACCEL_MARGIN_MPS2), np.full(rows.size, np.inf),
                                time_s[rows], "m/s^2"))
        for target in self.targets:
            if target.va_max_m2ps3 is not None:
                blocks.append(self._va_block(Block, target, problem, v))
            if target.rpa_min_mps2 is not None:
                blocks.append(self._rpa_block(Block, target, problem, v))
            if target.mean_speed_min_kmh is not None and not fixed[target.samples].all():
                blocks.append(self._mean_speed_block(Block, target, problem, v))
        return [b for b in blocks if b.size > 0]

    def _va_block(self, Block, target, problem, v):
        """v_c (v_c+1 - v_c-1) / (2 dt) <= L - margin for each bin sample c outside T; d/dv_c-1 = -v_c k,
        d/dv_c = (v_c+1 - v_c-1) k, d/dv_c+1 = v_c k, k = 1/(2 dt); the Hessian of lam . row has only the
        first off-diagonal: -lam k at (c-1, c), +lam k at (c, c+1)."""
        n = problem.cycle.n
        k = 1.0 / (2.0 * problem.cycle.dt_s)
        rows = _va_rows(target, problem)
        vm, vc, vp = v[(rows - 1).tolist()], v[rows.tolist()], v[(rows + 1).tolist()]
        expr = vc * (vp - vm) * k
        jac = _rows_jacobian(rows, [(-1, -vc * k), (0, (vp - vm) * k), (1, vc * k)], n)

        def hess(lam):
            return None, k * (_scatter(lam, rows, n - 1) - _scatter(lam, rows - 1, n - 1))

        return Block(f"rde_va_{target.name}", target.va_label, expr, jac, np.full(rows.size, -np.inf),
                     np.full(rows.size, target.va_max_m2ps3 - VA_MARGIN_M2PS3), problem.cycle.time_s[rows],
                     "m^2/s^3", hess=hess)

    def _rpa_block(self, Block, target, problem, v):
        """(sum_{i in P} v_i (v_i+1 - v_i-1) / (2 dt) - R sum_bin v_i) / (R S0) >= margin, S0 the start
        trace's sum over the bin; gradient p_k (v_k+1 - v_k-1) k + p_k-1 v_k-1 k - p_k+1 v_k+1 k - R b_k
        (over R S0, k = 1/(2 dt)), constant Hessian (p_j - p_j+1) k / (R S0) at (j, j+1)."""
        n = problem.cycle.n
        k = 1.0 / (2.0 * problem.cycle.dt_s)
        r_min = target.rpa_min_mps2
        p = np.zeros(n)
        p[target.positive] = 1.0
        b = np.zeros(n)
        b[target.samples] = 1.0
        scale = 1.0 / (r_min * float(np.sum(problem.v_start[target.samples])))
        pd, bd = ca.DM(p), ca.DM(b)
        expr = (k * ca.dot(pd[1:-1], v[1:-1] * (v[2:] - v[:-2])) - r_min * ca.dot(bd, v)) * scale
        pv = pd * v
        grad = (k * (_pad(pd[1:-1] * (v[2:] - v[:-2]), 1, 1) + _pad(pv[:-1], 1, 0) - _pad(pv[1:], 0, 1))
                - r_min * bd) * scale
        h1 = ca.DM((p[:-1] - p[1:]) * k * scale)
        mid = np.array([float(problem.cycle.time_s[target.samples[target.samples.size // 2]])])
        return Block(f"rde_rpa_{target.name}", target.rpa_label, expr, grad.T, np.array([SUM_MARGIN_REL]),
                     np.array([np.inf]), mid, "m/s^2", r_min, hess=lambda lam: (None, lam * h1))

    def _mean_speed_block(self, Block, target, problem, v):
        """(sum_bin v_i - N v_lo) / (N v_lo) >= margin: the bin's mean speed at or above v_lo (linear)."""
        n = problem.cycle.n
        count = target.samples.size
        v_lo = target.mean_speed_min_kmh / KMH_PER_MPS
        b = np.zeros(n)
        b[target.samples] = 1.0 / (count * v_lo)
        expr = ca.dot(ca.DM(b), v) - 1.0
        mid = np.array([float(problem.cycle.time_s[target.samples[count // 2]])])
        return Block(f"rde_mean_speed_{target.name}",
                     f"{target.name} bin mean speed >= {target.mean_speed_min_kmh:.4g} km/h (where its RDE limits "
                     "are taken)", expr, ca.MX(ca.DM(b)).T, np.array([SUM_MARGIN_REL]), np.array([np.inf]), mid,
                     "km/h", target.mean_speed_min_kmh)

    # --------------------------------------------------------------------------- diagnosis, checks, report

    def optional_requirements(self) -> list:
        """(label, changes) for each RDE requirement, for the failure diagnosis of the transformation."""
        out = []
        for target in self.targets:
            for kind, asked in (("valid", target.valid), ("va", _asked(self.request.va_pos95_max_m2ps3, target.name)),
                                ("rpa", _asked(self.request.rpa_min_mps2, target.name))):
                if not asked:
                    continue
                label = {"valid": f"valid RDE dynamics in the {target.name} bin ({target.va_label}; {target.rpa_label})",
                         "va": f"v*a_pos[95] <= {asked:g} m^2/s^3 in the {target.name} bin",
                         "rpa": f"RPA >= {asked:g} m/s^2 in the {target.name} bin"}[kind]
                out.append((label, {"rde": self.request.without(kind, target.name, self.bins_present)}))
        return out

    def report(self, written) -> tuple:
        """(checks, report sections) of the written cycle: its trip dynamics by :func:`dynotools.rde.trip_dynamics`
        (``rde``: per bin as ``dynotools measures --json`` gives them), the source's (``rde_original``) and
        the limits asked (``rde_targets``)."""
        achieved = rde.trip_dynamics(written.speed_mps, written.dt_s)
        checks = {}
        for target in self.targets:
            got = achieved[target.name]
            va_asked = _asked(self.request.va_pos95_max_m2ps3, target.name)
            va_limits = ([va_asked] if va_asked is not None else []) + ([got.va_pos95_limit_m2ps3] if target.valid else [])
            if va_limits:
                limit = min(va_limits)
                ok = got.va_pos95_m2ps3 is not None and got.va_pos95_m2ps3 <= limit
                checks[f"rde_{target.name}_va_pos95"] = _check(
                    ok, got.va_pos95_m2ps3, limit, "m^2/s^3",
                    f"{target.name}: v*a_pos[95] {_fmt(got.va_pos95_m2ps3)} m^2/s^3, limit {limit:.4g}")
            rpa_asked = _asked(self.request.rpa_min_mps2, target.name)
            rpa_limits = ([rpa_asked] if rpa_asked is not None else []) + ([got.rpa_limit_mps2] if target.valid else [])
            if rpa_limits:
                limit = max(rpa_limits)
                ok = got.rpa_mps2 is not None and got.rpa_mps2 >= limit
                checks[f"rde_{target.name}_rpa"] = _check(
                    ok, got.rpa_mps2, limit, "m/s^2", f"{target.name}: RPA {_fmt(got.rpa_mps2)} m/s^2, limit {limit:.4g}")
        moved = rde.bin_index(written.speed_mps) != self.bins
        checks["rde_bins_kept"] = _check(
            not moved.any(), int(moved.sum()), 0, "samples",
            "every sample in its speed bin" if not moved.any() else f"{int(moved.sum())} sample(s) left their speed bin")
        original = self.original_dynamics
        sections = {
            "rde": {name: d.to_dict() for name, d in achieved.items()},
            "rde_original": {name: d.to_dict() for name, d in original.items()},
            "rde_targets": {t.name: t.to_dict() for t in self.targets},
        }
        return checks, sections


def _asked(pairs, name):
    return dict(pairs).get(name)


def _fmt(value):
    return "none" if value is None else f"{value:.4g}"


def _check(passed, worst, limit, unit, detail):
    return {"pass": bool(passed), "worst": worst, "limit": limit, "unit": unit, "detail": detail}


def _worst_limit(func, v_lo_kmh, v_hi_kmh, breaks, pick):
    """The worst (``pick`` = min or max) of ``func`` over mean speeds v_lo..v_hi (km/h), for a function that
    is monotone between ``breaks``: at v_lo and just above each break inside the range."""
    speeds = [v_lo_kmh] + [float(np.nextafter(b, math.inf)) for b in breaks if v_lo_kmh <= b < v_hi_kmh]
    return pick(func(s) for s in speeds)


def plan_rde(request: RdeRequest, cycle, v_start, fixed, lower, upper) -> RdePlan:
    """Fix the bins (tightening ``lower`` / ``upper`` of the free samples in place), pick P and T per bin
    and the limits; raise :class:`InputError` for a bin the cycle lacks and :class:`TransformError`
    where the fixed samples alone break a requirement."""
    dt = cycle.dt_s
    n = v_start.size
    bins = rde.bin_index(v_start)
    present = tuple(name for k, name in enumerate(rde.BINS) if np.any(bins == k))
    va_asked, rpa_asked = dict(request.va_pos95_max_m2ps3), dict(request.rpa_min_mps2)
    valid = set(present if request.valid is True else (request.valid or ()))
    for name in list(va_asked) + list(rpa_asked) + sorted(valid):
        if name not in present:
            raise InputError(f"RDE requirement on the {name} bin: the cycle has no {name} samples "
                             f"({', '.join(present) or 'none'} only)")
    _keep_bins(cycle, bins, fixed, lower, upper)
    accel = rde.central_acceleration_mps2(v_start, dt)
    va = v_start * np.nan_to_num(accel)
    interior = np.zeros(n, dtype=bool)
    interior[1:-1] = True
    plan = RdePlan(request, bins, present, original_dynamics=rde.trip_dynamics(v_start, dt))
    for k, name in enumerate(rde.BINS):
        if name not in va_asked and name not in rpa_asked and name not in valid:
            continue
        in_bin = bins == k
        samples = np.flatnonzero(in_bin)
        positive = np.flatnonzero(in_bin & interior & (np.nan_to_num(accel) > rde.A_POS_MIN_MPS2))
        target = BinTarget(name, k, samples, positive, np.zeros(0, dtype=np.int64), valid=name in valid,
                           source_mean_speed_kmh=float(v_start[samples].mean()) * KMH_PER_MPS)
        va_max, rpa_min = va_asked.get(name), rpa_asked.get(name)
        if name in valid:
            low_kmh, high_kmh = BIN_RANGE_KMH[name]
            v_lo = max(target.source_mean_speed_kmh - MEAN_SPEED_SLACK_KMH, low_kmh)
            if v_lo > low_kmh:
                target.mean_speed_min_kmh = v_lo
            va_valid = _worst_limit(rde.va_pos95_limit_m2ps3, v_lo, high_kmh, [rde.VA_POS95_BREAK_KMH], min)
            rpa_valid = _worst_limit(rde.rpa_limit_mps2, v_lo, high_kmh, [rde.RPA_BREAK_KMH], max)
            va_max = va_valid if va_max is None else min(va_max, va_valid)
            rpa_min = rpa_valid if rpa_min is None else max(rpa_min, rpa_valid)
        target.va_max_m2ps3, target.rpa_min_mps2 = va_max, rpa_min
        if va_max is not None:
            target.va_label = f"v*a_pos[95] <= {va_max:.4g} m^2/s^3 in the {name} bin"
        if rpa_min is not None:
            target.rpa_label = f"RPA >= {rpa_min:.4g} m/s^2 in the {name} bin"
        if positive.size == 0:
            raise TransformError(f"requirement {target.va_label or target.rpa_label} cannot "
                                 f"be met: the {name} bin has no accelerating sample (a > {rde.A_POS_MIN_MPS2:g} "
                                 "m/s^2) to keep")
        target.unbounded = _unbounded_samples(target, va, fixed)
        target.keep_positive = rpa_min is not None or target.unbounded.size > 0
        plan.targets.append(target)
    return plan


def _keep_bins(cycle, bins, fixed, lower, upper) -> None:
    free = ~fixed
    for k, name in enumerate(rde.BINS):
        low_kmh, high_kmh = BIN_RANGE_KMH[name]
        where = free & (bins == k)
        if k > 0:
            lower[where] = np.maximum(lower[where], (low_kmh + BIN_MARGIN_KMH) / KMH_PER_MPS)
        if math.isfinite(high_kmh):
            upper[where] = np.minimum(upper[where], high_kmh / KMH_PER_MPS)
    crossed = lower > upper
    if crossed.any():
        i = int(np.flatnonzero(crossed)[0])
        raise TransformError(f"requirement RDE dynamics per speed bin cannot be met: the sample at "
                             f"{cycle.time_s[i]:g} s must stay in the {rde.BINS[bins[i]]} bin, above "
                             f"{lower[i] * KMH_PER_MPS:.6g} km/h, but its bound is {upper[i] * KMH_PER_MPS:.6g} km/h")


def unbounded_count(m: int) -> int:
    """K = M - ceil(0.95 M): of M accelerating samples, at most K may lie above a bound L while the
    v*a_pos[95] of :func:`dynotools.rde.percentile_95` stays <= L (its position 0.95 M is interpolated
    between the samples floor and floor + 1, or is exactly sample 0.95 M)."""
    return int(m) - (95 * int(m) + 99) // 100


def _unbounded_samples(target: BinTarget, va, fixed) -> np.ndarray:
    """T: the K = M - ceil(0.95 M) samples of P left out of the v*a rows, those whose v*a the fixed
    samples alone put above the bound first, then the largest source v*a."""
    if target.va_max_m2ps3 is None:
        return np.zeros(0, dtype=np.int64)
    k = unbounded_count(target.positive.size)
    p = target.positive
    constant = fixed[p - 1] & fixed[p] & fixed[p + 1]
    over = constant & (va[p] > target.va_max_m2ps3 - VA_MARGIN_M2PS3)
    order = np.lexsort((-va[p], ~over))  # the fixed ones above the bound first, then by v*a descending
    chosen = p[order[:k]]
    stuck = int(np.count_nonzero(over)) - k
    if stuck > 0:
        raise TransformError(f"requirement {target.va_label} cannot be met: {int(np.count_nonzero(over))} fixed "
                             f"accelerating samples already exceed it and at most {k} may")
    bin_samples = target.samples[(target.samples > 0) & (target.samples < va.size - 1)]
    outside = np.setdiff1d(bin_samples, chosen)
    constant_all = fixed[outside - 1] & fixed[outside] & fixed[outside + 1]
    bad = outside[constant_all & (va[outside] > target.va_max_m2ps3 - VA_MARGIN_M2PS3)]
    if bad.size:
        raise TransformError(f"requirement {target.va_label} cannot be met: the fixed samples around "
                             f"sample {int(bad[0])} have v*a = {va[bad[0]]:.4g} m^2/s^3")
    return np.sort(chosen)


def _va_rows(target: BinTarget, problem) -> np.ndarray:
    """The bin's samples with a v*a row: interior, not in T, not constant (all three samples fixed,
    checked in :func:`_unbounded_samples`, or the sample itself fixed at 0) and, on a flat cycle, not
    between two intervals that do not pull: brake and coast rows keep v_k <= v_coast(v_k-1) + tol/2 <
    v_k-1 + tol/2 there (eq. 21, the road load decelerates), so v_c a_c <= v_c tol / (2 dt), far below L."""
    fixed, v0 = problem.fixed, problem.v_start
    n = v0.size
    c = target.samples[(target.samples > 0) & (target.samples < n - 1)]
    c = np.setdiff1d(c, target.unbounded)
    constant = (fixed[c - 1] & fixed[c] & fixed[c + 1]) | (fixed[c] & (v0[c] == 0.0))
    if not problem.cycle.has_grade:
        modes = problem.target_modes
        v_top = np.minimum(problem.upper_mps[c], MAX_SPEED_KMH / KMH_PER_MPS)
        va_top = v_top * COAST_TOLERANCE_MPS / (2.0 * problem.cycle.dt_s)
        constant |= (modes[c] != TRACTION) & (modes[c + 1] != TRACTION) & (va_top < target.va_max_m2ps3 - VA_MARGIN_M2PS3)
    return c[~constant]


# ----------------------------------------------------------------------------------------- CasADi helpers

def _const(value, size):
    return ca.MX(ca.DM(np.full(size, float(value))))


def _pad(vec, before, after):
    parts = ([ca.MX.zeros(before, 1)] if before else []) + [vec] + ([ca.MX.zeros(after, 1)] if after else [])
    return ca.vertcat(*parts)


def _scatter(values, index, size):
    out = ca.MX.zeros(size, 1)
    if len(index):
        out[np.asarray(index).tolist()] = values
    return out


def _rows_jacobian(centers, entries, n):
    """Rows r = 0..R-1 over the full trace (R x n, sparse): row r has the value ``values[r]`` at column
    centers[r] + offset for each (offset, values) of ``entries``."""
    centers = np.asarray(centers, dtype=np.int64)
    rows = centers.size
    r = np.concatenate([np.arange(rows)] * len(entries))
    c = np.concatenate([centers + off for off, _ in entries])
    values = ca.vertcat(*[val for _, val in entries])
    order = np.lexsort((r, c))  # column-major, rows ascending within a column
    colind = np.concatenate(([0], np.cumsum(np.bincount(c, minlength=n))))
    return ca.MX(ca.Sparsity(rows, n, colind.tolist(), r[order].tolist()), values[order.tolist()])


def summary_lines(report: dict) -> list:
    """Text lines of a transform report's RDE section (none when no RDE requirement was asked):
    per constrained bin the source's and the achieved v*a_pos[95], RPA and mean speed with the limits."""
    if "rde_targets" not in report:
        return []
    lines = []
    for name in report["rde_targets"]:
        before, after = report["rde_original"][name], report["rde"][name]
        checks = report["checks"]
        va_check, rpa_check = checks.get(f"rde_{name}_va_pos95"), checks.get(f"rde_{name}_rpa")
        va_limit = "" if va_check is None else f" (<= {va_check['limit']:.4g})"
        rpa_limit = "" if rpa_check is None else f" (>= {rpa_check['limit']:.4g})"
        lines.append(f"RDE {name}: v*a_pos[95] {_fmt(before['va_pos95_m2ps3'])} -> {_fmt(after['va_pos95_m2ps3'])}"
                     f"{va_limit} m^2/s^3, RPA {_fmt(before['rpa_mps2'])} -> {_fmt(after['rpa_mps2'])}{rpa_limit} m/s^2, "
                     f"mean speed {before['mean_speed_kmh']:.2f} -> {after['mean_speed_kmh']:.2f} km/h, "
                     f"{after['positive_samples']} accelerating samples (valid trip: >= {rde.MIN_POSITIVE_SAMPLES})")
    return lines
