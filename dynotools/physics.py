"""The longitudinal vehicle physics of dynotools, in one place.

Road load with grade, tractive force and power, the interval power of the measures and its
derivatives, the coasting speed of eq. (19), the acceleration limit a_max(v) of eq. (22) and the
target acceleration of a cycle. The method is restated in ``docs/method.md``; equation numbers are
those of Nyberg, Frisk and Nielsen [1]_.

The same functions serve numpy (``measures``, ``drivequality``, ``fmu``) and CasADi (``transform``):
they are written with plain arithmetic, so a speed given as a numpy array gives a numpy array and a
speed given as a CasADi ``SX``/``MX`` gives a symbolic expression. What plain arithmetic cannot do
(``sqrt``, ``fmin``, ``fmax``) comes from :func:`backend`, which picks numpy or casadi by the type of
its arguments. The exceptions say so: :func:`coast_speed_mps` (tan/arctan and the standstill case)
and :func:`target_acceleration`, :func:`smoothed_target_acceleration` are numpy only; :func:`coast_speed_parts` is the smooth form of the
same eq. (19) for the transformation.

Road load is held in the coast-down form of a dynamometer, with the grade force added::

    F_road(v, grade) = f0 + f1 v + f2 v^2 + m g sin(atan(grade))        [N, v in m/s]

The paper's physical form, eqs. (2)-(3), is the flat-road case f0 = m g c_r, f1 = 0,
f2 = rho_a c_d A_f / 2 (:func:`physical_road_load`). ``grade`` is the road's rise over run as a
fraction (0.05 for 5 %; :func:`grade_from_percent` converts), positive uphill, and defaults to 0 so
that every flat-road number is unchanged. f0 is kept at its flat-road value on a grade (the
cos(atan(grade)) factor of rolling resistance is 0.9988 at 5 % and 0.995 at 10 %): coast-down
coefficients are measured on the flat and a dyno applies them that way.

All quantities are SI: m/s, m/s^2, N, W, kg, s. The vehicle argument is any object with
``mass_kg``, ``f0_n``, ``f1_n_per_mps``, ``f2_n_per_mps2`` (a :class:`dynotools.vehicle.Vehicle`).

References
----------
.. [1] P. Nyberg, E. Frisk, L. Nielsen, "Driving Cycle Equivalence and Transformation",
   IEEE Transactions on Vehicular Technology 66(3), 2017.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

#: standard gravity as the paper uses it (Table I), m/s^2
G_MPS2 = 9.81

__all__ = [
    "G_MPS2", "backend", "physical_road_load", "grade_from_percent", "grade_force_n", "road_load_n",
    "tractive_force_n", "interval_kinematics", "interval_power_w", "interval_power_parts", "coast_speed_mps",
    "coast_constants", "coast_speed_parts", "coast_tan_form_holds", "a_max_mps2", "a_max_linear_pieces",
    "target_acceleration", "smoothed_target_acceleration", "TARGET_SMOOTHING_WINDOW_S",
]


# ------------------------------------------------------------------------------------------ backend

_NUMPY = SimpleNamespace(name="numpy", sqrt=np.sqrt, fmin=np.minimum, fmax=np.maximum)


def _is_casadi(value) -> bool:
    return type(value).__module__.split(".")[0] == "casadi"


def backend(*values):
    """The math namespace for ``values``: casadi's if any of them is a CasADi object, else numpy's.

    The namespace has ``name`` ("numpy" or "casadi"), ``sqrt``, ``fmin`` and ``fmax``; casadi is only
    imported when a CasADi object is passed.

    Examples
    --------
    >>> backend(1.0, np.zeros(3)).name
    'numpy'
    """
    if any(_is_casadi(v) for v in values):
        import casadi

        return SimpleNamespace(name="casadi", sqrt=casadi.sqrt, fmin=casadi.fmin, fmax=casadi.fmax)
    return _NUMPY


def _values(x):
    """``x`` as a float numpy array, or unchanged if it is a CasADi object."""
    return x if _is_casadi(x) else np.asarray(x, dtype=float)


def _like(value, reference):
    """``value`` as a CasADi DM column when ``reference`` is a CasADi object and ``value`` an array (numpy
    would otherwise try to broadcast over the symbolic object), else unchanged."""
    if _is_casadi(reference) and not _is_casadi(value) and np.ndim(value) > 0:
        import casadi

        return casadi.DM(np.asarray(value, dtype=float).ravel())
    return value


def _is_zero(x) -> bool:
    """True for a plain number (or numpy scalar) equal to 0, so that a flat road adds no term at all."""
    return not _is_casadi(x) and np.ndim(x) == 0 and float(x) == 0.0


# ------------------------------------------------------------------------------------------ road load

def physical_road_load(mass_kg, cd, frontal_area_m2, cr, air_density_kg_per_m3=1.29, g_mps2=G_MPS2):
    """Road-load coefficients (f0, f1, f2) of the paper's physical vehicle, eqs. (2)-(3) of [1]_.

    Parameters
    ----------
    mass_kg : float
        Vehicle mass m, kg.
    cd : float
        Aerodynamic drag coefficient c_d, -.
    frontal_area_m2 : float
        Frontal area A_f, m^2.
    cr : float
        Rolling resistance coefficient c_r, -.
    air_density_kg_per_m3 : float, default 1.29
        Air density rho_a, kg/m^3.
    g_mps2 : float, default 9.81
        Gravity g, m/s^2.

    Returns
    -------
    tuple of float
        ``f0 = m g c_r`` [N], ``f1 = 0`` [N/(m/s)], ``f2 = rho_a c_d A_f / 2`` [N/(m/s)^2].

    References
    ----------
    .. [1] Nyberg, Frisk, Nielsen, IEEE TVT 66(3), 2017, eqs. (2)-(3) and Table I; docs/method.md.

    Examples
    --------
    The vehicle of Table I (m = 1600 kg, c_d = 0.4, A_f = 2.15 m^2, rho_a = 1.29 kg/m^3) with
    c_r = 0.013:

    >>> f0, f1, f2 = physical_road_load(1600.0, 0.4, 2.15, 0.013)
    >>> round(f0, 3), f1, round(f2, 4)
    (204.048, 0.0, 0.5547)
    """
    return (float(mass_kg) * g_mps2 * cr, 0.0, 0.5 * air_density_kg_per_m3 * cd * frontal_area_m2)


def grade_from_percent(grade_pct):
    """Road grade as a fraction (rise over run) from a grade in percent: ``grade_pct / 100``.

    >>> grade_from_percent(5.0)
    0.05
    """
    return grade_pct / 100.0


def grade_force_n(mass_kg, grade, g_mps2=G_MPS2):
    """Grade force ``m g sin(atan(grade)) = m g grade / sqrt(1 + grade^2)``, N (positive uphill).

    Parameters
    ----------
    mass_kg : float
        Vehicle mass m, kg (the test mass; rotating inertia does not climb).
    grade : float, array or CasADi expression
        Road grade, rise over run as a fraction (0.05 = 5 %), positive uphill.
    g_mps2 : float, default 9.81
        Gravity, m/s^2.

    Examples
    --------
    The paper's 1600 kg vehicle on a 5 % climb:

    >>> round(float(grade_force_n(1600.0, 0.05)), 3)
    783.821
    """
    grade = _values(grade)
    return mass_kg * g_mps2 * grade / backend(grade).sqrt(1.0 + grade * grade)


def road_load_n(speed_mps, vehicle, grade=0.0):
    """Road load ``F_road = f0 + f1 v + f2 v^2 + m g sin(atan(grade))``, N.

    The air drag (2) and rolling resistance (3) of [1]_ in the dyno's coast-down form, plus the grade
    force. For v > 0 (the caller masks standstill, where rolling resistance is static).

    Parameters
    ----------
    speed_mps : float, array or CasADi expression
        Speed v, m/s.
    vehicle : Vehicle
        Mass and road-load coefficients (``mass_kg``, ``f0_n``, ``f1_n_per_mps``, ``f2_n_per_mps2``).
    grade : float, array or CasADi expression, default 0
        Road grade as a fraction, positive uphill (see :func:`grade_force_n`).

    Returns
    -------
    Road load in N, of the type and shape of ``speed_mps`` (broadcast with ``grade``).

    References
    ----------
    .. [1] Nyberg, Frisk, Nielsen, IEEE TVT 66(3), 2017, eqs. (2)-(3); docs/method.md, "Vehicle model".

    Examples
    --------
    Table I's vehicle (c_r = 0.013) at 100 km/h: 204.048 N rolling plus 0.5547 (27.78 m/s)^2 N air:

    >>> from types import SimpleNamespace
    >>> paper = SimpleNamespace(mass_kg=1600.0, f0_n=204.048, f1_n_per_mps=0.0, f2_n_per_mps2=0.5547)
    >>> round(float(road_load_n(100 / 3.6, paper)), 2)
    632.06
    >>> round(float(road_load_n(100 / 3.6, paper, grade=0.05)), 2)
    1415.88
    """
    v = _values(speed_mps)
    force = vehicle.f0_n + vehicle.f1_n_per_mps * v + vehicle.f2_n_per_mps2 * v * v
    if _is_zero(grade):
        return force
    return force + _like(grade_force_n(vehicle.mass_kg, grade), v)


def tractive_force_n(speed_mps, accel_mps2, vehicle, grade=0.0):
    """Tractive force ``F = F_road(v, grade) + m a``, eq. (1) of [1]_ with (2)-(4), N.

    ``accel_mps2`` is the acceleration a in m/s^2; the other arguments as for :func:`road_load_n`.
    """
    return road_load_n(speed_mps, vehicle, grade) + vehicle.mass_kg * _values(accel_mps2)


# ------------------------------------------------------------------------------------------ interval power

def interval_kinematics(speed_mps, dt_s):
    """Mid speed and acceleration of each interval [k-1, k] of a trace sampled every ``dt_s``.

    ``v_mid = (v_{k-1} + v_k)/2`` [m/s], ``a = (v_k - v_{k-1})/dt`` [m/s^2]; n-1 of each for n
    samples. Works on numpy arrays and CasADi column vectors.
    """
    v = _values(speed_mps)
    return 0.5 * (v[1:] + v[:-1]), (v[1:] - v[:-1]) / dt_s


def interval_power_w(speed_mps, dt_s, vehicle, grade=0.0):
    """Tractive power of each interval [k-1, k], eqs. (1)-(4) of [1]_ at the interval mid speed, W.

        v_mid = (v_{k-1} + v_k)/2,  a = (v_k - v_{k-1})/dt,  P_k = (F_road(v_mid, grade_k) + m a) v_mid

    The discrete convention that reproduces the paper's P_avg, P_max and E_recup, eqs. (13)-(15)
    (docs/method.md, "Discrete conventions").

    Parameters
    ----------
    speed_mps : array or CasADi column
        The trace v_0..v_{n-1}, m/s.
    dt_s : float
        Time step, s.
    vehicle : Vehicle
        Mass and road load.
    grade : float or array of n-1, default 0
        Grade of each interval as a fraction.

    Returns
    -------
    n-1 powers, W (element k-1 is interval [k-1, k]).

    Examples
    --------
    Table I's vehicle accelerating from 0 to 1 m/s in 1 s: v_mid = 0.5 m/s, F = 204.048 + 0.139 + 1600 N:

    >>> from types import SimpleNamespace
    >>> paper = SimpleNamespace(mass_kg=1600.0, f0_n=204.048, f1_n_per_mps=0.0, f2_n_per_mps2=0.5547)
    >>> [round(float(p), 3) for p in interval_power_w(np.array([0.0, 1.0]), 1.0, paper)]
    [902.093]
    """
    v_mid, accel = interval_kinematics(speed_mps, dt_s)
    return tractive_force_n(v_mid, accel, vehicle, grade) * v_mid


def interval_power_parts(v_prev, v_next, dt_s, vehicle, grade=0.0):
    """Interval power P(a, b) of a = v_{k-1}, b = v_k (as :func:`interval_power_w`) and its
    derivatives, for the transformation's exact Jacobian and Hessian (eqs. (26)-(28) of [1]_):

        mid = (a+b)/2, F = F_road(mid, grade) + M (b-a)/dt, P = F mid
        F_a = (f1 + 2 f2 mid)/2 - M/dt,  F_b = (f1 + 2 f2 mid)/2 + M/dt
        P_a = F_a mid + F/2,  P_b = F_b mid + F/2
        P_aa = f2 mid/2 + F_a,  P_ab = f2 mid/2 + (F_a + F_b)/2,  P_bb = f2 mid/2 + F_b

    (the grade force does not depend on the speed, so it enters F only). Works on numpy and CasADi.

    Returns
    -------
    tuple
        (P [W], P_a, P_b [W/(m/s)], P_aa, P_ab, P_bb [W/(m/s)^2]).
    """
    mass, f1, f2 = vehicle.mass_kg, vehicle.f1_n_per_mps, vehicle.f2_n_per_mps2
    mid = 0.5 * (v_prev + v_next)
    force = tractive_force_n(mid, (v_next - v_prev) / dt_s, vehicle, grade)
    road_slope = 0.5 * (f1 + 2.0 * f2 * mid)
    f_a = road_slope - mass / dt_s
    f_b = road_slope + mass / dt_s
    curv = 0.5 * f2 * mid
    return (force * mid, f_a * mid + 0.5 * force, f_b * mid + 0.5 * force,
            curv + f_a, curv + 0.5 * (f_a + f_b), curv + f_b)


# ------------------------------------------------------------------------------------------ coasting

def _coast_terms(vehicle, grade):
    """(m, f0 + grade force, f1, f2): the road load the coasting vehicle decelerates with."""
    f0 = vehicle.f0_n
    if not _is_zero(grade):
        f0 = f0 + grade_force_n(vehicle.mass_kg, np.asarray(grade, dtype=float))
    return vehicle.mass_kg, f0, vehicle.f1_n_per_mps, vehicle.f2_n_per_mps2


def coast_speed_mps(v_prev_mps, dt_s, vehicle, grade=0.0):
    """Speed after rolling freely (F = 0) for ``dt_s`` from ``v_prev_mps``, eq. (19) of [1]_, m/s.

    Solves ``m dv/dt = -F_road(v, grade) = -(f0 + m g sin(atan(grade)) + f1 v + f2 v^2)`` in closed
    form. For the paper's physical road load on the flat (f1 = 0), with k1^2 = f2/m = rho_a c_d A_f/(2 m)
    and k2^2 = f0/m = c_r g::

        v_coast = (k2/k1) tan( arctan((k1/k2) v_prev) - k1 k2 dt )                     (19)

    With f1 != 0 or a grade the same form holds for u = v + f1/(2 f2), with
    c = f0 + m g sin(atan(grade)) - f1^2/(4 f2) in place of f0: tan for c > 0, the rational form for
    c = 0 and the tanh form for c < 0 (a downhill steep enough to roll the vehicle faster: it tends
    to the speed where the road load is 0). When the vehicle would have stopped within ``dt_s`` the
    result is 0 (it does not roll back). Numpy only; :func:`coast_speed_parts` is the smooth form
    for CasADi.

    Parameters
    ----------
    v_prev_mps : float or array
        Speed at the start of the step, m/s (>= 0).
    dt_s : float or array
        Length of the step, s (broadcast with ``v_prev_mps``).
    vehicle : Vehicle
        Mass and road load.
    grade : float or array, default 0
        Road grade over the step as a fraction, positive uphill.

    Returns
    -------
    numpy.ndarray
        Coasting speed at the end of the step, m/s.

    References
    ----------
    .. [1] Nyberg, Frisk, Nielsen, IEEE TVT 66(3), 2017, eq. (19); docs/method.md, "Coasting speed".

    Examples
    --------
    Table I's vehicle (c_r = 0.013) coasting for 1 s from 50 km/h slows by 0.194 m/s (0.70 km/h):

    >>> from types import SimpleNamespace
    >>> paper = SimpleNamespace(mass_kg=1600.0, f0_n=204.048, f1_n_per_mps=0.0, f2_n_per_mps2=0.5547)
    >>> round(float(coast_speed_mps(50 / 3.6, 1.0, paper)) * 3.6, 3)
    49.303
    """
    v0 = np.asarray(v_prev_mps, dtype=float)
    m, f0, f1, f2 = _coast_terms(vehicle, grade)
    if f2 == 0.0:
        if f1 == 0.0:
            v = v0 - f0 / m * dt_s
        else:
            decay = np.exp(-f1 * dt_s / m)
            v = (v0 + f0 / f1) * decay - f0 / f1
        return np.maximum(v, 0.0)
    shift = f1 / (2.0 * f2)
    u0 = v0 + shift
    c = f0 - f1 * f1 / (4.0 * f2)
    if np.ndim(c) == 0:
        return np.maximum(_coast_u(u0, dt_s, m, f2, float(c)) - shift, 0.0)
    u0, dt_b, c = np.broadcast_arrays(u0, dt_s, c)
    u = np.empty(u0.shape)
    for sign in (1.0, 0.0, -1.0):
        where = np.sign(c) == sign
        if where.any():
            u[where] = _coast_u(u0[where], dt_b[where], m, f2, c[where], sign)
    return np.maximum(u - shift, 0.0)


def _coast_u(u0, dt_s, m, f2, c, sign=None):
    """u(dt) of m du/dt = -(c + f2 u^2), the three closed forms by the sign of c."""
    sign = np.sign(c) if sign is None else sign
    if sign > 0.0:
        k1 = np.sqrt(f2 / m)
        k2 = np.sqrt(c / m)
        arg = np.arctan(k1 / k2 * u0) - k1 * k2 * dt_s
        u = k2 / k1 * np.tan(np.maximum(arg, 0.0))
        return np.where(arg > 0.0, u, 0.0)
    if sign == 0.0:
        return u0 / (1.0 + f2 * u0 * dt_s / m)
    q = np.sqrt(-c / f2)
    ratio = (u0 - q) / (u0 + q) * np.exp(-2.0 * q * f2 * dt_s / m)
    return q * (1.0 + ratio) / (1.0 - ratio)


def coast_tan_form_holds(vehicle, grade=0.0) -> bool:
    """True if f2 > 0 and c = f0 + m g sin(atan(grade)) - f1^2/(4 f2) > 0 everywhere: the coasting
    vehicle always slows down to a stop, and eq. (19) has the tan form that :func:`coast_speed_parts`
    needs."""
    m, f0, f1, f2 = _coast_terms(vehicle, grade)
    return bool(f2 > 0 and np.all(f0 - f1 * f1 / (4.0 * f2) > 0))


def coast_constants(dt_s, vehicle, grade=0.0):
    """(P, Q, shift) of the rational coasting speed of :func:`coast_speed_parts`, for c > 0.

    ``shift = f1/(2 f2)``, ``c = f0 + m g sin(atan(grade)) - f1^2/(4 f2)``, k1 = sqrt(f2/m),
    k2 = sqrt(c/m), T = tan(k1 k2 dt): ``P = (k2/k1) T``, ``Q = (k1/k2) T`` (floats, or arrays for a
    grade per step).
    """
    m, f0, f1, f2 = _coast_terms(vehicle, grade)
    shift = f1 / (2.0 * f2)
    c = f0 - f1 * f1 / (4.0 * f2)
    k1 = math.sqrt(f2 / m)
    if np.ndim(c) == 0 and np.ndim(dt_s) == 0:
        k2 = math.sqrt(c / m)
        tan_b = math.tan(k1 * k2 * dt_s)
    else:
        k2 = np.sqrt(c / m)
        tan_b = np.tan(k1 * k2 * np.asarray(dt_s, dtype=float))
    return k2 / k1 * tan_b, k1 / k2 * tan_b, shift


def coast_speed_parts(v_prev, dt_s, vehicle, grade=0.0):
    """Coasting speed of eq. (19) of [1]_ as a rational expression, with its first two derivatives.

    With u = v + f1/(2 f2), c > 0 (:func:`coast_tan_form_holds`) and (P, Q) of
    :func:`coast_constants`, the identity tan(A - B) = (tan A - tan B)/(1 + tan A tan B) turns

        u_coast = (k2/k1) tan( arctan((k1/k2) u_prev) - k1 k2 dt )                      (19)

    into ``u_coast = (u_prev - P)/(1 + Q u_prev)``: smooth, without tan/arctan, so the
    transformation can write the mode constraints (20)-(21) with exact derivatives. It goes negative
    exactly where (19) says the vehicle would have stopped within dt (:func:`coast_speed_mps` then
    gives 0), and it holds for k1 k2 dt < pi/2 (about 236 s for Table I's vehicle).

    Returns
    -------
    tuple
        (v_coast [m/s], dv_coast/dv_prev = (1 + P Q)/(1 + Q u)^2 [-],
        d2v_coast/dv_prev^2 = -2 Q (1 + P Q)/(1 + Q u)^3 [1/(m/s)]), numpy or CasADi like ``v_prev``.
    """
    p, q, shift = coast_constants(dt_s, vehicle, grade)
    p, q = _like(p, v_prev), _like(q, v_prev)
    u = v_prev + shift
    den = 1.0 + q * u
    gain = 1.0 + p * q
    return (u - p) / den - shift, gain / (den * den), -2.0 * q * gain / (den * den * den)


# ------------------------------------------------------------------------------------------ a_max

def a_max_linear_pieces(speed_mps, a_max_mps2):
    """A piecewise-linear a_max table as ``a_max(v) = min_j (c_j + s_j v)``: a list of (c_j [m/s^2],
    s_j [1/s]), or None if the table is not concave.

    Exact for concave tables (the paper's law is) between the first and last table points; beyond them
    each end piece extrapolates linearly (above the last point that is below the clamped law, so it
    errs on the safe side). The transformation writes eq. (22) as one linear row per piece.

    >>> [(round(c, 6), round(s, 6)) for c, s in a_max_linear_pieces((0.0, 60 / 3.6, 160 / 3.6), (3.0, 3.0, 0.0))]
    [(3.0, 0.0), (4.8, -0.108)]
    """
    v = np.asarray(speed_mps, float)
    a = np.asarray(a_max_mps2, float)
    if v.size == 1:
        return [(float(a[0]), 0.0)]
    slopes = np.diff(a) / np.diff(v)
    if np.any(np.diff(slopes) > 1e-12):
        return None
    pieces = []
    for j, s in enumerate(slopes):
        piece = (float(a[j] - s * v[j]), float(s))
        if not any(abs(piece[0] - u[0]) < 1e-12 and abs(piece[1] - u[1]) < 1e-12 for u in pieces):
            pieces.append(piece)
    return pieces


def a_max_mps2(speed_mps, table_speed_mps, table_a_max_mps2):
    """Maximum acceleration a_max(v) of eq. (22) of [1]_ from a piecewise-linear table, m/s^2.

    ``a_max(v) = max(interp(v, table_speed_mps, table_a_max_mps2), 0)``, held constant beyond the
    table's ends. The paper's law is 3 m/s^2 on (0, 60] km/h, then 3 - 0.03 (v_kmh - 60), reaching 0
    at 160 km/h (docs/method.md, "The transformation"). On CasADi expressions a concave table is
    evaluated as ``max(min_j (c_j + s_j v), 0)`` (:func:`a_max_linear_pieces`).

    Examples
    --------
    The paper's law at 30, 100 and 200 km/h:

    >>> law = ((0.0, 60 / 3.6, 160 / 3.6), (3.0, 3.0, 0.0))
    >>> [round(float(a_max_mps2(v / 3.6, *law)), 3) for v in (30, 100, 200)]
    [3.0, 1.8, 0.0]
    """
    if not _is_casadi(speed_mps):
        return np.maximum(np.interp(speed_mps, table_speed_mps, table_a_max_mps2), 0.0)
    pieces = a_max_linear_pieces(table_speed_mps, table_a_max_mps2)
    if pieces is None:
        raise ValueError("a_max table is not concave: no symbolic form as a minimum of linear pieces")
    ops = backend(speed_mps)
    out = None
    for c_j, s_j in pieces:
        piece = c_j + s_j * speed_mps
        out = piece if out is None else ops.fmin(out, piece)
    return ops.fmax(out, 0.0)


# ------------------------------------------------------------------------------------------ cycles

def target_acceleration(speed_mps, dt_s, at_s=None):
    """Target acceleration of a cycle: the derivative of its linearly interpolated speed, m/s^2.

    A cycle is its speed samples v_0..v_{n-1}, linearly interpolated in time (what replay sends and
    what ``simulate`` hands the FMU). Its target acceleration is the derivative of that speed:

    - between two samples, the slope of the interval, ``(v_{j+1} - v_j) / dt``;
    - at a sample, where the slope jumps, the mean of the slopes before and after it, the central
      difference ``(v_{k+1} - v_{k-1}) / (2 dt)``, and the one-sided slope at the two ends
      (``numpy.gradient``);
    - 0 before the start and after the end.

    Without ``at_s`` the values at the samples are returned: a consumer that interpolates between
    samples (replay's setpoints at 10 ms, which the dyno's feed-forward follows) gets a continuous
    acceleration without steps at the samples, centred on the speed (a one-sided difference would
    lead or lag it by half a step). With ``at_s`` the values at those times: a consumer that holds
    the acceleration over a step and extrapolates the speed with it (the driver of the DriverVehicle
    FMU) asks at the middle of each step and gets the interval's slope, so with steps that divide dt
    it follows the interpolated cycle exactly, whatever the step. (Handing the FMU the central
    differences instead costs that: the driven trace then depends on the step, and the paper
    vehicle's J2951 inertial work rating on US06 falls to about -5 %, outside the -2 % band.)
    The definition is restated in docs/method.md, section 6.

    Parameters
    ----------
    speed_mps : array
        Target speeds v_0..v_{n-1} at a uniform step, m/s (n >= 2).
    dt_s : float
        Time step, s.
    at_s : float or array, optional
        Times from the cycle's first sample, s. A time within 1e-9 dt of a sample is that sample.

    Returns
    -------
    numpy.ndarray
        m/s^2 at the samples (n values) or at ``at_s`` (its shape).

    Examples
    --------
    A 1 m/s^2 ramp from standstill held at 3 m/s, at the samples and inside the intervals:

    >>> v = np.array([0.0, 1.0, 2.0, 3.0, 3.0])
    >>> target_acceleration(v, 1.0).tolist()
    [1.0, 1.0, 1.0, 0.5, 0.0]
    >>> target_acceleration(v, 1.0, [2.5, 3.0, 3.5, 9.0]).tolist()
    [1.0, 0.5, 0.0, 0.0]
    """
    v = np.asarray(speed_mps, dtype=float)
    at_samples = np.gradient(v, dt_s)
    if at_s is None:
        return at_samples
    _, slopes = interval_kinematics(v, dt_s)
    u = np.asarray(at_s, dtype=float) / dt_s
    j = np.floor(u + 1e-9).astype(int)
    inside = (j >= 0) & (j < slopes.size)
    out = np.where(inside, slopes[np.clip(j, 0, slopes.size - 1)], 0.0)
    k = np.rint(u).astype(int)
    on_sample = (np.abs(u - k) <= 1e-9) & (k >= 0) & (k < v.size)
    return np.where(on_sample, at_samples[np.clip(k, 0, v.size - 1)], out)


#: default window of :func:`smoothed_target_acceleration`, s: the step of the target acceleration
#: at each sample of a cycle becomes a ramp over 0.25 s (the driver of the DriverVehicle FMU)
TARGET_SMOOTHING_WINDOW_S = 0.25


def _interpolated_speed(v: np.ndarray, dt_s: float, at_s) -> np.ndarray:
    """The linearly interpolated cycle at ``at_s`` (s from its first sample), held at its first and
    last sample outside."""
    return np.interp(np.asarray(at_s, dtype=float), dt_s * np.arange(v.size), v)


def smoothed_target_acceleration(speed_mps, dt_s, at_s=None, window_s=TARGET_SMOOTHING_WINDOW_S):
    """Target acceleration averaged over a centred window: what a driver anticipates, m/s^2.

    The moving average of :func:`target_acceleration` over ``[t - W/2, t + W/2]``, W = ``window_s``.
    Because the target acceleration is the derivative of the linearly interpolated speed v(t), the
    average is a difference of two speeds::

        a_W(t) = (v(t + W/2) - v(t - W/2)) / W                                   [m/s^2]

    with v held at its first and last sample outside the cycle (0 acceleration there). It is
    continuous (piecewise linear in t for W >= dt), has no phase lag (the window is centred), keeps
    the speed change of every manoeuvre (its integral over time equals that of the target
    acceleration) and tends to :func:`target_acceleration` as W -> 0. For W < dt it turns the step of
    the target acceleration at each sample into a ramp of length W and leaves the slope inside the
    intervals; for W >= dt it also averages neighbouring slopes (on a 1 Hz cycle whose speed is rounded
    to 0.1 mph, such as US06, the slopes alternate by a few 0.1 m/s^2 at cruise), which moves the speed
    at the samples away from the cycle's. The driver of the DriverVehicle FMU takes it, read ahead by
    its preview time, as feed-forward (docs/method.md, section 6).

    Parameters
    ----------
    speed_mps : array
        Target speeds v_0..v_{n-1} at a uniform step, m/s (n >= 2).
    dt_s : float
        Time step, s.
    at_s : float or array, optional
        Times from the cycle's first sample, s; default the samples.
    window_s : float
        Window W, s (> 0).

    Returns
    -------
    numpy.ndarray
        m/s^2 at the samples (n values) or at ``at_s`` (its shape).

    Examples
    --------
    A 1 m/s^2 ramp held at 3 m/s: the corner is rounded over one window, the speed change is kept.

    >>> v = np.array([0.0, 1.0, 2.0, 3.0, 3.0, 3.0])
    >>> smoothed_target_acceleration(v, 1.0, window_s=2.0).tolist()
    [0.5, 1.0, 1.0, 0.5, 0.0, 0.0]
    """
    v = np.asarray(speed_mps, dtype=float)
    if not (window_s > 0.0 and math.isfinite(window_s)):
        raise ValueError(f"smoothing window must be a finite number > 0 s, got {window_s}")
    t = dt_s * np.arange(v.size) if at_s is None else np.asarray(at_s, dtype=float)
    half = 0.5 * window_s
    return (_interpolated_speed(v, dt_s, t + half) - _interpolated_speed(v, dt_s, t - half)) / window_s


# ------------------------------------------------------------------------------------------ coasting on any grade

def coast_constants_any_grade(dt_s, vehicle, grade):
    """(P, Q, shift) of the rational coasting speed ``u_coast = (u - P)/(1 + Q u)``, u = v + shift, for
    every sign of c = f0 + m g sin(atan(grade)) - f1^2/(4 f2) (arrays, one per step; f2 > 0):

    - c > 0: as :func:`coast_constants`, k1 = sqrt(f2/m), k2 = sqrt(c/m), T = tan(k1 k2 dt),
      P = (k2/k1) T, Q = (k1/k2) T (eq. (19) of [1]_ by the tan subtraction identity);
    - c < 0 (a descent steeper than the road load): with q = sqrt(-c/f2) and H = tanh(q f2 dt/m),
      P = -q H, Q = H/q. This is the closed form u(t) = q (1 + r)/(1 - r),
      r = (u0 - q)/(u0 + q) exp(-2 q f2 t/m) of :func:`coast_speed_mps` written as the same rational
      function of u0 (tan of an imaginary argument is i tanh);
    - c = 0: P = 0, Q = f2 dt/m (u0/(1 + f2 u0 dt/m)).

    The three agree in the limit c -> 0, so the mode rows (20)-(21) stay smooth across grades.

    References
    ----------
    .. [1] Nyberg, Frisk, Nielsen, IEEE TVT 66(3), 2017, eq. (19); docs/method.md, "Coasting speed".
    """
    m, f0, f1, f2 = _coast_terms(vehicle, np.asarray(grade, dtype=float))
    shift = f1 / (2.0 * f2)
    c = np.asarray(f0 - f1 * f1 / (4.0 * f2), dtype=float)
    dt = np.broadcast_to(np.asarray(dt_s, dtype=float), c.shape)
    k1 = math.sqrt(f2 / m)
    p = np.zeros(c.shape)
    q = np.broadcast_to(f2 * dt / m, c.shape).copy()
    up = c > 0.0
    if up.any():
        k2 = np.sqrt(c[up] / m)
        tan_b = np.tan(k1 * k2 * dt[up])
        p[up] = k2 / k1 * tan_b
        q[up] = k1 / k2 * tan_b
    down = c < 0.0
    if down.any():
        q_speed = np.sqrt(-c[down] / f2)
        h = np.tanh(q_speed * f2 * dt[down] / m)
        p[down] = -q_speed * h
        q[down] = h / q_speed
    return p, q, shift


def coast_speed_parts_any_grade(v_prev, dt_s, vehicle, grade):
    """:func:`coast_speed_parts` on a grade per step of either sign: the rational coasting speed with
    the constants of :func:`coast_constants_any_grade` and its first two derivatives,
    (v_coast, (1 + P Q)/(1 + Q u)^2, -2 Q (1 + P Q)/(1 + Q u)^3), numpy or CasADi like ``v_prev``.

    Examples
    --------
    On a 3 % descent Table I's vehicle coasting from 50 km/h gains speed, as eq. (19)'s closed form says:

    >>> from types import SimpleNamespace
    >>> paper = SimpleNamespace(mass_kg=1600.0, f0_n=204.048, f1_n_per_mps=0.0, f2_n_per_mps2=0.5547)
    >>> v = np.array([50 / 3.6])
    >>> bool(np.isclose(coast_speed_parts_any_grade(v, 1.0, paper, [-0.03])[0][0],
    ...                 coast_speed_mps(v, 1.0, paper, -0.03)[0]))
    True
    """
    p, q, shift = coast_constants_any_grade(dt_s, vehicle, grade)
    p, q = _like(p, v_prev), _like(q, v_prev)
    u = v_prev + shift
    den = 1.0 + q * u
    gain = 1.0 + p * q
    return (u - p) / den - shift, gain / (den * den), -2.0 * q * gain / (den * den * den)
