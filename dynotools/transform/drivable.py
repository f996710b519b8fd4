"""Drivable transformations: bound the result by the vehicle's tractive force, power and brake limits.

The paper's transformation bounds the acceleration by a_max(v) (eq. 22) only. A vehicle with a weak
powertrain can have an a_max law it reaches at low speed but not at speed, so a transformed cycle may
ask for more wheel power than it has: HWFET made NEDC-equivalent for the 30 kW ``weak30kw`` needs
70 kW, and the driver+vehicle FMU falls 33 km/h behind it (NOT FEASIBLE, RMSSE 5.7 km/h). With
``drivable`` the NLP also holds, on every interval [k-1, k] and at both of its ends v_e = v_{k-1}, v_k,
the wheel force the vehicle needs to follow the interval's constant acceleration a_k = (v_k - v_{k-1})/dt:

    F_e = m_eff a_k + F_road(v_e, grade_k),      m_eff = rotating_inertia_factor * mass_kg

    F_e / F_max <= 1 - margin            (tractive force)
    F_e v_e / P_max <= 1 - margin        (power: the tractive force is at most P_max / v)
    -F_e / F_brake <= 1 - margin         (brake force)

with the limits of :func:`dynotools.vehicle.powertrain_limits` (the ones the FMU drives with: the file's
``max_tractive_force_n``, ``rated_power_kw`` and ``max_brake_force_n``, or, left out, m_eff a_max(0) + f0,
the power its a_max law implies and 1 g). Both ends are needed: on an accelerating interval the power
and the force peak at its end, on a braking one the brake force at its lower speed. ``margin``
(default :data:`DRIVABLE_MARGIN`, 5 %) keeps a reserve for the driver's corrections and for the
actuator lag, so that the closed-loop check that follows passes, not only the open-loop force balance.
Each row's first and second derivatives are written out (docs/method.md, section 5, "Drivable"):

    dF_e/dv_{k-1} = -m_eff/dt + [e = k-1] F_road'(v_e),  dF_e/dv_k = m_eff/dt + [e = k] F_road'(v_e),
    F_road' = f1 + 2 f2 v,  F_road'' = 2 f2,
    d(F_e v_e) = v_e dF_e + F_e dv_e,   d2(F_e v_e) = v_e d2F_e + dF_e dv_e^T + dv_e dF_e^T.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .. import physics
from ..errors import InputError, TransformError, checked_number
from ..vehicle import Vehicle, powertrain_limits

if TYPE_CHECKING:  # problem and model import this module
    from .problem import Problem

#: share of each powertrain limit kept in reserve by ``drivable`` (for the driver's corrections)
DRIVABLE_MARGIN = 0.05
#: the largest reserve one may ask for
MAX_DRIVABLE_MARGIN = 0.5


@dataclass(frozen=True)
class DrivableLimits:
    """The bounds of the drivable rows (SI): wheel force, power and brake force with the reserve taken
    off, and the effective mass the inertia force uses."""

    max_tractive_force_n: float
    max_power_w: float
    max_brake_force_n: float
    effective_mass_kg: float
    margin: float
    derived: tuple = ()

    def describe(self) -> dict:
        """Plain dict for the report."""
        return {"max_tractive_force_n": self.max_tractive_force_n, "max_power_w": self.max_power_w,
                "max_brake_force_n": self.max_brake_force_n, "effective_mass_kg": self.effective_mass_kg,
                "margin": self.margin, "derived": list(self.derived)}


def drivable_limits(vehicle: Vehicle, drivable=False, margin=None) -> DrivableLimits | None:
    """The limits of the drivable rows for ``vehicle``, or None when ``drivable`` is false.

    ``margin`` is the share of each limit kept in reserve (default :data:`DRIVABLE_MARGIN`); the rows
    bound the need by (1 - margin) times the limit."""
    if not drivable:
        if margin is not None:
            raise InputError("a drivable margin needs the drivable limits switched on")
        return None
    margin = DRIVABLE_MARGIN if margin is None else margin
    margin = checked_number(margin, "drivable margin (a share)", (0.0, MAX_DRIVABLE_MARGIN))
    limits = powertrain_limits(vehicle)
    return DrivableLimits(limits.max_tractive_force_n, limits.max_power_w, limits.max_brake_force_n,
                          vehicle.rotating_inertia_factor * vehicle.mass_kg, margin, limits.derived)


def wheel_force_need_n(speed_mps, dt_s: float, vehicle: Vehicle, grade=0.0):
    """(F at v_{k-1}, F at v_k) of every interval, N: m_eff a_k + F_road(v_e, grade_k) (module docstring).
    Numpy; the NLP rows are :func:`drivable_rows`."""
    v = np.asarray(speed_mps, dtype=float)
    m_eff = vehicle.rotating_inertia_factor * vehicle.mass_kg
    inertia = m_eff * np.diff(v) / dt_s
    return (inertia + physics.road_load_n(v[:-1], vehicle, grade),
            inertia + physics.road_load_n(v[1:], vehicle, grade))


def drivable_excess(speed_mps, dt_s: float, vehicle: Vehicle, limits: DrivableLimits, grade=0.0) -> dict:
    """The worst use of each limit by a speed trace, as a share of the (full) limit: ``force``,
    ``power`` and ``brake`` -> (worst share, interval index). A share above 1 exceeds the limit."""
    f_prev, f_next = wheel_force_need_n(speed_mps, dt_s, vehicle, grade)
    v = np.asarray(speed_mps, dtype=float)
    shares = {
        "force": np.maximum(f_prev, f_next) / limits.max_tractive_force_n,
        "power": np.maximum(f_prev * v[:-1], f_next * v[1:]) / limits.max_power_w,
        "brake": -np.minimum(f_prev, f_next) / limits.max_brake_force_n,
    }
    return {k: (float(s.max()), int(np.argmax(s))) for k, s in shares.items()}


def _end_rows(problem: "Problem", v, end: str, limits: DrivableLimits):
    """Force and power of the ``end`` ('prev': v_{k-1}, 'next': v_k) of every interval, each as
    (expression, (d_prev, d_next), (h_pp, h_pn, h_nn)), unscaled; a second derivative that is zero is None.

    With M = m_eff, s(v) = f1 + 2 f2 v and F the force at the end:

        prev: dF = (-M/dt + s(a), M/dt), d2F = (2 f2, 0, 0);
              P = F a: dP = (F + a (-M/dt + s(a)), a M/dt), d2P = (2 f2 a + 2 (-M/dt + s(a)), M/dt, 0)
        next: dF = (-M/dt, M/dt + s(b)), d2F = (0, 0, 2 f2);
              P = F b: dP = (-b M/dt, F + b (M/dt + s(b))), d2P = (0, -M/dt, 2 f2 b + 2 (M/dt + s(b)))
    """
    vehicle, dt = problem.vehicle, problem.cycle.dt_s
    k = limits.effective_mass_kg / dt
    f1, f2 = vehicle.f1_n_per_mps, vehicle.f2_n_per_mps2
    a, b = v[:-1], v[1:]
    ve = a if end == "prev" else b
    force = k * (b - a) + physics.road_load_n(ve, vehicle, problem.cycle.interval_grade)
    slope = f1 + 2.0 * f2 * ve
    curv = 2.0 * f2 if f2 != 0.0 else None
    power = force * ve
    if end == "prev":
        return ((force, (-k + slope, k), (curv, None, None)),
                (power, (force + a * (-k + slope), a * k), (2.0 * f2 * a + 2.0 * (-k + slope), k, None)))
    return ((force, (-k, k + slope), (None, None, curv)),
            (power, (-b * k, force + b * (k + slope)), (None, -k, 2.0 * f2 * b + 2.0 * (k + slope))))


def _scaled(h, scale):
    return tuple(None if x is None else x * scale for x in h)


def drivable_rows(problem: "Problem", v) -> list:
    """The drivable rows of ``problem`` (module docstring) as :class:`~dynotools.transform.model.Block`
    objects, one per limit; [] when ``problem.drivable`` is None. Intervals with both samples fixed get
    no row (nothing can change there)."""
    limits = getattr(problem, "drivable", None)
    if limits is None:
        return []
    import casadi as ca

    from .model import Block, _interval_rows, _local_hessian, _local_jacobian

    n = problem.cycle.n
    rows = _interval_rows(problem)
    idx = rows.tolist()
    t_rows = problem.cycle.time_s[1:][rows]
    bound = 1.0 - limits.margin
    parts = {"force": ([], [], []), "power": ([], [], []), "brake": ([], [], [])}
    hessians = {"force": [], "power": [], "brake": []}
    for end in ("prev", "next"):
        (force, d_f, h_f), (power, d_p, h_p) = _end_rows(problem, v, end, limits)
        for name, expr, d, h, scale in (("force", force, d_f, h_f, 1.0 / limits.max_tractive_force_n),
                                        ("power", power, d_p, h_p, 1.0 / limits.max_power_w),
                                        ("brake", force, d_f, h_f, -1.0 / limits.max_brake_force_n)):
            exprs, jacs, times = parts[name]
            exprs.append((expr * scale)[idx])
            jacs.append(_local_jacobian(rows, d[0] * scale, d[1] * scale, n))
            times.append(t_rows)
            hessians[name].append(_scaled(h, scale))
    labels = {
        "force": ("drivable_force", f"tractive force <= {bound * limits.max_tractive_force_n:.6g} N "
                                    f"({100 * bound:g} % of the vehicle's limit)", "N", limits.max_tractive_force_n),
        "power": ("drivable_power", f"wheel power <= {bound * limits.max_power_w / 1000:.6g} kW "
                                    f"({100 * bound:g} % of the vehicle's limit)", "W", limits.max_power_w),
        "brake": ("drivable_brake", f"brake force <= {bound * limits.max_brake_force_n:.6g} N "
                                    f"({100 * bound:g} % of the vehicle's limit)", "N", limits.max_brake_force_n),
    }
    blocks = []
    for name, (exprs, jacs, times) in parts.items():
        size = sum(rows.size for _ in exprs)
        bands = hessians[name]

        def hess(lam, bands=bands, half=rows.size):
            h0 = h1 = None
            for j, (h_pp, h_pn, h_nn) in enumerate(bands):
                b0, b1 = _local_hessian(rows, lam[j * half:(j + 1) * half], h_pp, h_pn, h_nn, n)
                h0 = b0 if h0 is None else (h0 if b0 is None else h0 + b0)
                h1 = b1 if h1 is None else (h1 if b1 is None else h1 + b1)
            return h0, h1

        block_name, requirement, unit, limit = labels[name]
        blocks.append(Block(block_name, requirement, ca.vertcat(*exprs), ca.vertcat(*jacs), np.full(size, -np.inf),
                            np.full(size, bound), np.concatenate(times), unit, limit, hess=hess))
    return blocks


def drivable_label(limits: DrivableLimits) -> str:
    """The drivable requirement as the failure messages name it."""
    bound = 1.0 - limits.margin
    return (f"drivable within the vehicle's limits (tractive force {bound * limits.max_tractive_force_n:.6g} N, "
            f"power {bound * limits.max_power_w / 1000:.6g} kW, brake force {bound * limits.max_brake_force_n:.6g} N)")


#: slack on the drivable checks of the written cycle, as a share of a limit (the file's rounding)
DRIVABLE_CHECK_TOL = 1e-6


def drivable_checks(cycle, vehicle: Vehicle, limits: DrivableLimits) -> dict:
    """The report's checks of the written ``cycle`` against the drivable bounds: ``drivable_force``,
    ``drivable_power``, ``drivable_brake``, each the worst share of the full limit the cycle needs."""
    excess = drivable_excess(cycle.speed_mps, cycle.dt_s, vehicle, limits, cycle.interval_grade)
    bound = 1.0 - limits.margin
    names = {"force": ("tractive force", limits.max_tractive_force_n, "N"),
             "power": ("wheel power", limits.max_power_w, "W"),
             "brake": ("brake force", limits.max_brake_force_n, "N")}
    checks = {}
    t = cycle.time_s
    for key, (share, k) in excess.items():
        what, limit, unit = names[key]
        checks[f"drivable_{key}"] = {
            "pass": bool(share <= bound + DRIVABLE_CHECK_TOL), "worst": share * limit, "limit": bound * limit,
            "unit": unit, "detail": f"largest {what} {100 * share:.4g} % of the limit at t = {t[k + 1]:g} s "
                                    f"(bound {100 * bound:g} %)"}
    return checks


def check_fixed_intervals(cycle, vehicle: Vehicle, limits: DrivableLimits | None, v_start, fixed) -> None:
    """Refuse before solving when an interval whose two samples are both fixed (kept or inserted) already
    needs more than a drivable bound: nothing the solver does can change it (TransformError)."""
    if limits is None:
        return
    both = np.asarray(fixed[1:] & fixed[:-1], dtype=bool)
    f_prev, f_next = wheel_force_need_n(v_start, cycle.dt_s, vehicle, cycle.interval_grade)
    v = np.asarray(v_start, dtype=float)
    bound = 1.0 - limits.margin
    needs = (("tractive force", np.maximum(f_prev, f_next), limits.max_tractive_force_n, "N", 1.0),
             ("wheel power", np.maximum(f_prev * v[:-1], f_next * v[1:]), limits.max_power_w, "kW", 1e-3),
             ("brake force", -np.minimum(f_prev, f_next), limits.max_brake_force_n, "N", 1.0))
    t = cycle.time_s
    for what, need, limit, unit, scale in needs:
        bad = both & (need > bound * limit * (1.0 + DRIVABLE_CHECK_TOL))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise TransformError(f"infeasible requirement: {drivable_label(limits)} cannot be met: the fixed samples "
                                 f"at {t[k]:g}-{t[k + 1]:g} s need {what} {need[k] * scale:.4g} {unit}")
