"""The transformation NLP as CasADi MX vector expressions over the whole speed trace, with its exact
first and second derivatives written out in the same vector form.

Every constraint row of the NLP depends either on one interval (v_{k-1}, v_k) (modes, acceleration,
deceleration, P_max) or is a sum over the trace (alpha, beta, gamma, P_avg, E_recup); the objective
is banded. So the Jacobian has two entries per local row and a dense row per sum, and the Hessian of
the Lagrangian is pentadiagonal. Writing these derivatives as elementwise vector expressions (the
derivative formulas are in the builders' docstrings and are checked against CasADi's automatic
differentiation in the tests) keeps model building in the milliseconds where generic sparse AD of the
whole graph takes seconds at 10 Hz. Each operation is one MX node over the whole trace (no per-sample
symbols), so building costs the same at any length and evaluating is vectorised.

The decision variables are the free speed samples; idle, kept and inserted samples are constants.
Each builder returns a :class:`Block` (rows, bounds, derivatives, the requirement it stands for and
the time of each row) so that a failed solve can name the requirement that could not be met.
Equation numbers are those of Nyberg, Frisk, Nielsen, IEEE TVT 66(3), 2017.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import physics
from ..measures import BRAKE, COAST, IDLE, TRACTION, braking_interval_mask
from .distance import distance_rows
from .drivable import drivable_rows
from .problem import LIMIT_MARGIN_MPS, P_MAX_MARGIN_REL_S, Problem

#: the symbolic type: MX keeps each vector operation one node (SX would make one per sample)
SYM = ca.MX


@dataclass
class Block:
    """Constraint rows ``lb <= expr <= ub`` that stand for one requirement.

    ``jac`` is d expr / d v over the full trace (rows x n, sparse); ``hess(lam)`` returns the
    contribution of ``lam . expr`` to the Hessian's main and first upper diagonal (full trace), or
    None for linear rows.
    """

    name: str
    requirement: str
    expr: object
    jac: object
    lb: np.ndarray
    ub: np.ndarray
    time_s: np.ndarray
    unit: str = ""
    scale: float = 1.0  # multiply a row's violation by this to get it in `unit`
    hess: object = None

    @property
    def size(self) -> int:
        return int(self.expr.numel())


@dataclass
class Model:
    """The NLP: variables, full speed trace, objective with gradient and Hessian bands, blocks."""

    x: object
    speed: object
    free: np.ndarray
    objective: object
    objective_grad: object      # d f / d v over the full trace (n)
    objective_hess: tuple       # (h0, h1, h2) numpy bands of d2 f / d v2 (constant)
    blocks: list


# ----------------------------------------------------------------------------------- vector helpers

def _zeros(k):
    return SYM.zeros(k, 1)


def _pad(vec, before: int, after: int):
    """[0]*before ++ vec ++ [0]*after (column)."""
    parts = ([_zeros(before)] if before else []) + [vec] + ([_zeros(after)] if after else [])
    return ca.vertcat(*parts)


def _scatter(values, index, size):
    """A length-``size`` column, zero except ``values`` at ``index``."""
    out = _zeros(size)
    if len(index):
        out[np.asarray(index).tolist()] = values
    return out


def _as_sym(value, size):
    if isinstance(value, (ca.SX, ca.MX, ca.DM)):
        return SYM(value)
    return SYM(ca.DM(np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()))


def _local_jacobian(intervals, d_prev, d_next, n):
    """Jacobian of rows r over full trace where row r depends on (v_i, v_{i+1}), i = intervals[r]:
    entry (r, i) = d_prev[i], entry (r, i+1) = d_next[i]."""
    intervals = np.asarray(intervals, dtype=np.int64)
    rows = len(intervals)
    if rows == 0:
        return SYM(0, n)
    d_prev = _as_sym(d_prev, n - 1)[intervals.tolist()]
    d_next = _as_sym(d_next, n - 1)[intervals.tolist()]
    values = ca.vertcat(d_prev, d_next)
    r = np.concatenate([np.arange(rows), np.arange(rows)])
    c = np.concatenate([intervals, intervals + 1])
    order = np.lexsort((r, c))  # column-major, rows ascending within a column
    colind = np.concatenate(([0], np.cumsum(np.bincount(c, minlength=n))))
    sp = ca.Sparsity(rows, n, colind.tolist(), r[order].tolist())
    return SYM(sp, values[order.tolist()])


def _local_hessian(intervals, lam, h_pp, h_pn, h_nn, n):
    """Hessian bands (h0 over n samples, h1 over n-1 intervals) of sum_r lam_r phi_r(v_i, v_{i+1})."""
    lam_full = _scatter(lam, intervals, n - 1)
    h0 = 0
    if h_pp is not None:
        h0 = h0 + _pad(lam_full * h_pp, 0, 1)
    if h_nn is not None:
        h0 = h0 + _pad(lam_full * h_nn, 1, 0)
    h1 = lam_full * h_pn if h_pn is not None else None
    return (h0 if not isinstance(h0, int) else None), h1


def speed_trace(problem: Problem):
    """Symbols for the free samples and the full trace with fixed samples as constants."""
    free = problem.free_index
    x = SYM.sym("v", free.size)
    v = SYM(ca.DM(problem.v_start))
    v[free.tolist()] = x
    return x, v


def _interval_rows(problem: Problem):
    """Intervals (v_i, v_{i+1}) with at least one free sample."""
    fixed = problem.fixed
    return np.flatnonzero(~(fixed[1:] & fixed[:-1]))


# ----------------------------------------------------------------------------------- physics pieces

def interval_power_parts(problem: Problem, a, b):
    """Power of interval (a = v_{k-1}, b = v_k) and its derivatives (P, P_a, P_b, P_aa, P_ab, P_bb) for
    the problem's vehicle and step, on the cycle's grade of each interval (grade_k, attached to time):
    :func:`dynotools.physics.interval_power_parts`."""
    cycle = problem.cycle
    return physics.interval_power_parts(a, b, cycle.dt_s, problem.vehicle, cycle.interval_grade)


def coast_speed_parts(problem: Problem, a):
    """Coasting speed v_coast(v_{k-1}) of eq. (19) over each interval and its two derivatives: on the
    flat :func:`dynotools.physics.coast_speed_parts`; on a graded cycle
    :func:`dynotools.physics.coast_speed_parts_any_grade` with grade_k of the interval into sample k
    (a descent steeper than the road load has the tanh form)."""
    cycle = problem.cycle
    if not cycle.has_grade:
        return physics.coast_speed_parts(a, cycle.dt_s, problem.vehicle)
    return physics.coast_speed_parts_any_grade(a, cycle.dt_s, problem.vehicle, cycle.grade[1:])


# ----------------------------------------------------------------------------------- constraint blocks

def mode_rows(problem: Problem, v) -> Block:
    """Keep every moving sample's mode, eqs. (20)-(21), with a margin on both sides:
    traction v_k - v_coast(v_{k-1}) >= margin; brake <= -margin; coast v_k - v_coast(v_{k-1}) = 0, with
    v_coast the smooth rational form of eq. (19) on the cycle's grade (:func:`coast_speed_parts`).

    A coast sample is an equality row, not a band of the coast tolerance: a coast sample *is* the
    coasting speed (F = 0, eq. (19)), so it is put on it, and IPOPT holds it there to its constraint
    tolerance (1e-10 m/s). The written file then puts it within the file's rounding of v_coast (about
    3e-7 m/s: 1.4e-7 m/s on v_k and on v_{k-1}), so a classification with any tolerance from 1e-6 m/s up
    finds the same coast set, and the same alpha, beta, gamma, as the report (docs/method.md, section 5).
    A band left the sample anywhere within +-5e-5 m/s of v_coast, where a stricter classifier counts it
    as traction or brake. The equality is preferred to moving the coast samples onto v_coast after the
    solve: the solver then reaches the measure targets with the coast samples where they end up, while a
    projection would shift every later sample of a coasting run, and with them the measures and the
    neighbouring mode and a_max rows, after the solve had balanced them.

    The first sample needs no row: its predecessor is itself, so its mode does not depend on another
    sample (on the flat v_coast(v) < v for v > 0: traction)."""
    n = problem.cycle.n
    a, b = v[:-1], v[1:]
    v_coast, dv_coast, d2v_coast = coast_speed_parts(problem, a)
    diff = b - v_coast
    d_prev = -dv_coast
    h_pp = -d2v_coast
    modes = problem.target_modes[1:]
    rows = np.flatnonzero((modes != IDLE) & ~(problem.fixed[1:] & problem.fixed[:-1]))
    lb = np.full(n - 1, -np.inf)
    ub = np.full(n - 1, np.inf)
    lb[modes == TRACTION] = problem.mode_margin_mps
    ub[modes == BRAKE] = -problem.mode_margin_mps
    lb[modes == COAST] = 0.0
    ub[modes == COAST] = 0.0
    return Block("modes", "operating modes kept (eqs. 20-21)", diff[rows.tolist()],
                 _local_jacobian(rows, d_prev, 1.0, n), lb[rows], ub[rows], problem.cycle.time_s[1:][rows], "m/s",
                 hess=lambda lam: _local_hessian(rows, lam, h_pp, None, None, n))


def a_max_rows(problem: Problem, v) -> Block:
    """Maximum acceleration (22), one linear row per piece of a_max(v) = min_j (c_j + s_j v):
    (v_k - v_{k-1} - dt (c_j + s_j v_{k-1})) / dt <= -margin/dt  [m/s^2]."""
    n = problem.cycle.n
    dt = problem.cycle.dt_s
    rows = _interval_rows(problem)
    a, b = v[:-1], v[1:]
    exprs, jacs, ubs, times = [], [], [], []
    for c_j, s_j in problem.vehicle.a_max.linear_pieces():
        expr = (b - a - dt * (c_j + s_j * a)) / dt
        exprs.append(expr[rows.tolist()])
        jacs.append(_local_jacobian(rows, -(1.0 + dt * s_j) / dt, 1.0 / dt, n))
        ubs.append(np.full(rows.size, -LIMIT_MARGIN_MPS / dt))
        times.append(problem.cycle.time_s[1:][rows])
    ub = np.concatenate(ubs)
    return Block("a_max", "maximum acceleration a_max(v) of the vehicle (eq. 22)", ca.vertcat(*exprs),
                 ca.vertcat(*jacs), np.full(ub.size, -np.inf), ub, np.concatenate(times), "m/s^2")


def decel_rows(problem: Problem, v) -> Block:
    """Optional deceleration limit: (v_{k-1} - v_k)/dt <= decel_max - margin/dt."""
    n = problem.cycle.n
    dt = problem.cycle.dt_s
    rows = _interval_rows(problem)
    expr = (v[:-1] - v[1:]) / dt
    return Block("decel_max", f"maximum deceleration {problem.decel_max_mps2:g} m/s^2", expr[rows.tolist()],
                 _local_jacobian(rows, 1.0 / dt, -1.0 / dt, n), np.full(rows.size, -np.inf),
                 np.full(rows.size, problem.decel_max_mps2 - LIMIT_MARGIN_MPS / dt),
                 problem.cycle.time_s[1:][rows], "m/s^2")


def _dense_block(name, requirement, expr, grad, hess_diag, problem, unit, scale):
    zero = np.zeros(1)
    mid_t = np.array([float(problem.cycle.time_s[problem.cycle.n // 2])])
    hess = None
    if hess_diag is not None:
        hess = lambda lam: (lam * hess_diag, None)  # noqa: E731
    return Block(name, requirement, expr, grad.T, zero, zero, mid_t, unit, scale, hess)


def measure_rows(problem: Problem, v) -> list:
    """alpha, beta, gamma equal to the targets, eqs. (23)-(25), as sums without division and scaled to
    relative units, on the target mode sets (fixed, so the sums are smooth); w_k = 1 on traction
    samples, S0 = sum of the start trace's speeds:

        (sum_k w_k v_k^3 - alpha* sum v) / (alpha* S0) = 0        grad (3 w v^2 - alpha*)/(alpha* S0)
        (sum_k w_k v_k - beta* sum v) / S0 = 0                     grad (w - beta*)/S0
        (sum_{k>=1} w_k (v_k^2 - v_{k-1}^2)/2 - gamma* dt sum v) / (gamma* dt S0) = 0
                                                                   grad ((w_k - w_{k+1}) v_k - gamma* dt)/(...)
    """
    dt = problem.cycle.dt_s
    w = (problem.target_modes == TRACTION).astype(float)
    s0 = float(np.sum(problem.v_start))
    sum_v = ca.sum1(v)
    a_t, b_t, g_t = problem.targets["alpha"], problem.targets["beta"], problem.targets["gamma"]
    wd = ca.DM(w)
    v2 = v * v
    alpha_scale = a_t * s0
    alpha = _dense_block("alpha", f"alpha = {a_t:.6g} m^2/s^2", (ca.dot(wd, v2 * v) - a_t * sum_v) / alpha_scale,
                         (3.0 * wd * v2 - a_t) / alpha_scale, 6.0 * wd * v / alpha_scale, problem, "m^2/s^2", a_t)
    beta = _dense_block("beta", f"beta = {b_t:.6g}", (ca.dot(wd, v) - b_t * sum_v) / s0,
                        SYM(ca.DM((w - b_t) / s0)), None, problem, "-", b_t)
    u = w.copy()
    u[0] = 0.0  # the first sample's predecessor is itself: no kinetic energy gained
    coef = u - np.concatenate((u[1:], [0.0]))
    gamma_scale = g_t * dt * s0
    gamma_expr = (0.5 * ca.dot(ca.DM(u[1:]), v2[1:] - v2[:-1]) - g_t * dt * sum_v) / gamma_scale
    gamma = _dense_block("gamma", f"gamma = {g_t:.6g} m/s^2", gamma_expr, (ca.DM(coef) * v - g_t * dt) / gamma_scale,
                         SYM(ca.DM(coef / gamma_scale)), problem, "m/s^2", g_t)
    return [alpha, beta, gamma]


def power_rows(problem: Problem, v) -> list:
    """P_max bound (26) per interval, P_avg (27) and E_recup (28) equalities, each scaled by its target:

        P_k / P_max* <= 1 - margin,   (sum_k P_k dt / t_tot - P_avg*) / P_avg* = 0,
        (-sum_{k braking} P_k dt - E*) / E* = 0,

    with P_k the interval power of :func:`interval_power_parts` (the convention of ``measures``)."""
    targets = problem.targets
    if not any(k in targets for k in ("p_max_w", "p_avg_w", "e_recup_j")):
        return []
    n = problem.cycle.n
    dt = problem.cycle.dt_s
    power, p_a, p_b, p_aa, p_ab, p_bb = interval_power_parts(problem, v[:-1], v[1:])
    blocks = []
    if "p_max_w" in targets:
        p_max = targets["p_max_w"]
        rows = _interval_rows(problem)
        k = 1.0 / p_max
        blocks.append(Block(
            "p_max", f"P_max <= {p_max / 1000:.6g} kW (eq. 26)", power[rows.tolist()] * k,
            _local_jacobian(rows, p_a * k, p_b * k, n), np.full(rows.size, -np.inf),
            np.full(rows.size, 1.0 - P_MAX_MARGIN_REL_S / min(dt, 1.0)),
            problem.cycle.time_s[1:][rows], "W", p_max,
            hess=lambda lam: _local_hessian(rows, lam, p_aa * k, p_ab * k, p_bb * k, n)))

    def _sum_block(name, requirement, weights, factor, target, unit):
        wd = ca.DM(weights)
        expr = (factor * ca.dot(wd, power) - target) / target
        c = factor / target
        grad = c * (_pad(wd * p_a, 0, 1) + _pad(wd * p_b, 1, 0))

        def hess(lam):
            lw = lam * c * wd
            return _pad(lw * p_aa, 0, 1) + _pad(lw * p_bb, 1, 0), lw * p_ab

        mid_t = np.array([float(problem.cycle.time_s[n // 2])])
        return Block(name, requirement, expr, grad.T, np.zeros(1), np.zeros(1), mid_t, unit, target, hess)

    if "p_avg_w" in targets:
        p_avg = targets["p_avg_w"]
        blocks.append(_sum_block("p_avg", f"P_avg = {p_avg / 1000:.6g} kW (eq. 27)", np.ones(n - 1),
                                 dt / problem.cycle.duration_s, p_avg, "W"))
    if "e_recup_j" in targets:
        e_t = targets["e_recup_j"]
        braking = braking_interval_mask(problem.target_modes).astype(float)
        blocks.append(_sum_block("e_recup", f"E_recup = {e_t / 1e6:.6g} MJ (eq. 28)", braking, -dt, e_t, "J"))
    return blocks


# ----------------------------------------------------------------------------------- objective

def objective_parts(problem: Problem, v):
    """Jerk, eq. (29), as the integral of the squared second difference quotient, plus (objective
    'similar') a proximity term to the reference trace (docs/method.md, "The pure-jerk objective
    degenerates"):

        f = sum_k ((v_{k+1} - 2 v_k + v_{k-1}) / dt^2)^2 dt + w sum_k (v_k - v_ref,k)^2 dt

    At dt = 1 s the jerk term is the paper's ||v''||^2; w defaults to 0.1 (1/s^2 relative to it).
    Returns (f, grad f over the full trace, (h0, h1, h2) constant Hessian bands)."""
    n = problem.cycle.n
    dt = problem.cycle.dt_s
    c = 1.0 / dt ** 3
    d2 = v[2:] - 2.0 * v[1:-1] + v[:-2]
    f = c * ca.sumsqr(d2)
    grad = 2.0 * c * (_pad(d2, 0, 2) - 2.0 * _pad(d2, 1, 1) + _pad(d2, 2, 0))
    ones = np.ones(n - 2)
    h0 = 2.0 * c * (np.r_[ones, 0.0, 0.0] + 4.0 * np.r_[0.0, ones, 0.0] + np.r_[0.0, 0.0, ones])
    h1 = 2.0 * c * (-2.0) * (np.r_[ones, 0.0] + np.r_[0.0, ones])
    h2 = 2.0 * c * ones
    w = problem.proximity_weight if problem.objective == "similar" else 0.0
    if w > 0:
        diff = v - ca.DM(problem.v_reference)
        f = f + w * dt * ca.sumsqr(diff)
        grad = grad + 2.0 * w * dt * diff
        h0 = h0 + 2.0 * w * dt
    return f, grad, (h0, h1, h2)


def build_model(problem: Problem) -> Model:
    """All constraint blocks and the objective for ``problem``."""
    x, v = speed_trace(problem)
    blocks = [mode_rows(problem, v), a_max_rows(problem, v)]
    if problem.decel_max_mps2 is not None:
        blocks.append(decel_rows(problem, v))
    blocks.extend(measure_rows(problem, v))
    blocks.extend(power_rows(problem, v))
    if problem.rde is not None:  # RDE trip dynamics per speed bin (transform/rde_targets.py)
        blocks.extend(problem.rde.blocks(problem, v))
    blocks.extend(distance_rows(problem, v))
    blocks.extend(drivable_rows(problem, v))
    blocks = [b for b in blocks if b.size > 0]
    f, grad, bands = objective_parts(problem, v)
    return Model(x=x, speed=v, free=problem.free_index, objective=f, objective_grad=grad, objective_hess=bands,
                 blocks=blocks)


# ----------------------------------------------------------------------------------- assembly

def _band_matrix(h0, h1, h2, n):
    """Upper-triangular n x n matrix from its main, first and second upper diagonals (columns)."""
    cols = np.arange(n)
    entries = [(cols, cols, 0, cols)]                       # (row, col, band, index in band)
    entries.append((cols[1:] - 1, cols[1:], 1, cols[1:] - 1))
    entries.append((cols[2:] - 2, cols[2:], 2, cols[2:] - 2))
    rows = np.concatenate([e[0] for e in entries])
    colv = np.concatenate([e[1] for e in entries])
    offsets = np.array([0, n, n + n - 1])
    flat = np.concatenate([offsets[e[2]] + e[3] for e in entries])
    order = np.lexsort((rows, colv))
    colind = np.concatenate(([0], np.cumsum(np.bincount(colv, minlength=n))))
    values = ca.vertcat(h0, h1, h2)
    return SYM(ca.Sparsity(n, n, colind.tolist(), rows[order].tolist()), values[flat[order].tolist()])


def nlp_functions(model: Model):
    """CasADi Functions for IPOPT: (f, g), gradient, Jacobian and upper-triangular Hessian of the
    Lagrangian, all over the free samples."""
    n = model.speed.numel()
    free = model.free.tolist()
    x = model.x
    g = ca.vertcat(*[b.expr for b in model.blocks])
    jac = ca.vertcat(*[b.jac for b in model.blocks])[:, free]
    p = SYM.sym("p", 0)
    lam_f = SYM.sym("lam_f")
    lam_g = SYM.sym("lam_g", g.numel())
    h0 = lam_f * ca.DM(model.objective_hess[0])
    h1 = lam_f * ca.DM(model.objective_hess[1])
    h2 = lam_f * ca.DM(model.objective_hess[2])
    offset = 0
    for block in model.blocks:
        lam = lam_g[offset:offset + block.size]
        offset += block.size
        if block.hess is None:
            continue
        b0, b1 = block.hess(lam)
        if b0 is not None:
            h0 = h0 + b0
        if b1 is not None:
            h1 = h1 + b1
    hess = _band_matrix(h0, h1, h2, n)[free, free]
    grad = model.objective_grad[free]
    return {
        "fg": ca.Function("transform_fg", [x], [model.objective, g]),
        "grad_f": ca.Function("transform_grad_f", [x, p], [model.objective, grad]),
        "jac_g": ca.Function("transform_jac_g", [x, p], [g, jac]),
        "hess_lag": ca.Function("transform_hess_lag", [x, p, lam_f, lam_g], [hess]),
    }
