"""Hold the distance of a transformed cycle: a target distance, or the source cycle's.

Without it the distance of a transformed cycle drifts freely (alpha, beta, gamma are ratios over the
distance): 5-15 % on the paper's problems. The distance is the trapezoidal integral of the speed, the
distance of ``measures`` (docs/method.md, "Discrete conventions"):

    x = dt sum_{k>=1} (v_{k-1} + v_k)/2 = dt (sum_k v_k - (v_0 + v_{n-1})/2)              [m]

so holding it is one linear equality row, scaled by the target D* to relative units like the
measure rows:

    (x(v) - D*) / D* = 0,       gradient  dt c_k / D*,  c_k = 1 (1/2 at both ends)

Its Hessian is zero. On the time grid of the transformation a held distance with the same duration is
a held mean speed (docs/method.md, section 5, "Holding the distance").
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..cycle import Cycle, cumulative_distance_m
from ..errors import InputError, TransformError, checked_number

if TYPE_CHECKING:  # problem and model import this module
    from .problem import Problem

#: the range of a distance target, m (below 1 m the relative row loses its precision)
DISTANCE_RANGE_M = (1.0, 1e8)


def trapezoid_weights(n: int) -> np.ndarray:
    """c_k of ``x = dt sum_k c_k v_k``: 1, with 1/2 at the two ends."""
    c = np.ones(n)
    c[0] = c[-1] = 0.5
    return c


def distance_target_m(cycle: Cycle, upper_mps, distance_m_target=None, keep_distance=False):
    """The distance the transformed cycle must have, m, or None when it is free.

    ``distance_m_target`` (m) or ``keep_distance`` (the source cycle's own distance), not both. Refuses
    a target outside :data:`DISTANCE_RANGE_M` (InputError) and one that the speed bounds cannot reach
    even at every free sample's upper bound (TransformError: the requirement cannot be met).
    """
    if distance_m_target is not None and keep_distance:
        raise InputError("give a distance target or keep the source's distance, not both")
    if keep_distance:
        target = cycle.distance_m
    elif distance_m_target is None:
        return None
    else:
        target = checked_number(distance_m_target, "distance target", DISTANCE_RANGE_M, "m")
    reach = float(cumulative_distance_m(upper_mps, cycle.dt_s)[-1])
    if target > reach:
        raise TransformError(f"infeasible requirement: {requirement_label(target)} cannot be met: at the speed "
                             f"bounds the cycle covers at most {reach / 1000:.6g} km in {cycle.duration_s:g} s")
    return target


def requirement_label(target_m: float) -> str:
    """The requirement as the failure messages name it."""
    return f"distance = {target_m / 1000:.6g} km"


def distance_rows(problem: "Problem", v) -> list:
    """The distance equality row for ``problem`` (a list of one :class:`~dynotools.transform.model.Block`,
    empty when the distance is free)."""
    import casadi as ca

    from .model import Block

    target = problem.targets.get("distance_m")
    if target is None:
        return []
    n = problem.cycle.n
    dt = problem.cycle.dt_s
    c = trapezoid_weights(n) * dt / target
    expr = ca.dot(ca.DM(c), v) - 1.0
    mid_t = np.array([float(problem.cycle.time_s[n // 2])])
    return [Block("distance", requirement_label(target), expr, ca.MX(ca.DM(c)).T, np.zeros(1), np.zeros(1),
                  mid_t, "m", target)]
