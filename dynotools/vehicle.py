"""Vehicles: mass, road load, acceleration limit and powertrain limits, read from TOML.

Road load is always held as the dyno coast-down form

    F_road(v) = f0 + f1 v + f2 v^2        [N, v in m/s]

The physical form of Nyberg et al. (IEEE TVT 2017, eqs. 2-3) is the special case
f0 = m g c_r, f1 = 0, f2 = rho_a c_d A_f / 2. The physics on these parameters (road load with grade,
coasting speed, a_max, ...) is in :mod:`dynotools.physics`; this module holds parameters and files.

A vehicle file (all keys carry their unit)::

    name = "paper"
    mass_kg = 1600
    # either the physical form ...
    cd = 0.4
    frontal_area_m2 = 2.15
    cr = 0.013
    air_density_kg_per_m3 = 1.29
    # ... or the road-load form
    # f0_n = 204.0
    # f1_n_per_mps = 0.0
    # f2_n_per_mps2 = 0.5547
    rated_power_kw = 150          # optional
    v_max_kmh = 200               # optional
    unladen_mass_kg = 1450        # optional: mass in running order minus 75 kg (GTR 15 Annex 1 §1), for the WLTC class
    [a_max]                        # optional; default: the paper's law
    law = "paper"                 # 3 m/s^2 up to 60 km/h, then 3 - 0.03 (v_kmh - 60)
    # law = "table"; speed_kmh = [0, 60, 160]; a_max_mps2 = [3, 3, 0]

Every number must be finite and lie in its plausible range (:data:`PLAUSIBLE_RANGES`, inclusive;
wide enough for anything from a light car to a 100 t truck, far narrower than a typo)::

    mass_kg                  50 .. 100000       f0_n                     0 .. 50000
    cd                       0.05 .. 3          f1_n_per_mps             0 .. 2000
    frontal_area_m2          0.1 .. 30          f2_n_per_mps2            0 .. 30
    cr                       0 .. 0.1           rated_power_kw           0.1 .. 10000
    air_density_kg_per_m3    0.5 .. 2           v_max_kmh                5 .. 500
    g_mps2                   9.7 .. 9.9         max_tractive_force_n     10 .. 1e6
    rotating_inertia_factor  1 .. 2             max_brake_force_n        10 .. 2e6
    [a_max] a0_mps2          0 < a0 <= 20       [a_max] knee_kmh         1 .. 500
    [a_max] slope_mps2_per_kmh 0.001 .. 10      [a_max] table            speed_kmh 0 .. 500, a_max_mps2 0 .. 20
    (a table's speeds increase by at least 0.1 km/h per entry and its first a_max_mps2 is > 0)

A value outside its range is refused naming the file and the key (exit 2), before any work starts.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field

import numpy as np

from . import physics
from .cycle import KMH_PER_MPS
from .errors import InputError, VehicleFileError
from .physics import G_MPS2
from .resources import named_file, shipped_names, vehicles_dir

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib


@dataclass(frozen=True)
class AMaxLaw:
    """Maximum acceleration as a function of speed, a piecewise-linear table (SI).

    ``a_max(v) = interp(v, speed_mps, a_max_mps2)``, held constant beyond the table ends and never
    below 0 (:func:`dynotools.physics.a_max_mps2`). The paper's law (docs/method.md, eq. 22 of
    Nyberg et al.): 3 m/s^2 on (0, 60] km/h, then 3 - 0.03 (v_kmh - 60), reaching 0 at 160 km/h.
    """

    speed_mps: tuple
    a_max_mps2: tuple
    law: str = "table"

    def __post_init__(self):
        v = np.asarray(self.speed_mps, dtype=float)
        a = np.asarray(self.a_max_mps2, dtype=float)
        if v.ndim != 1 or v.shape != a.shape or v.size == 0:
            raise InputError(f"a_max law: speeds and limits must be two lists of equal length >= 1, "
                             f"got {v.size} and {a.size}")
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(a))) or np.any(v < 0) or np.any(a < 0):
            raise InputError("a_max law: speeds and limits must be finite numbers >= 0")
        if np.any(np.diff(v) <= 0):
            k = int(np.flatnonzero(np.diff(v) <= 0)[0])
            raise InputError(f"a_max law: the speeds must increase, got {v[k] * KMH_PER_MPS:g} km/h "
                             f"then {v[k + 1] * KMH_PER_MPS:g} km/h")

    def __call__(self, speed_mps):
        """a_max in m/s^2 at ``speed_mps`` (scalar, array or CasADi expression)."""
        return physics.a_max_mps2(speed_mps, self.speed_mps, self.a_max_mps2)

    def linear_pieces(self):
        """The law as ``a_max(v) = min_j (c_j + s_j v)`` over a list of (c_j [m/s^2], s_j [1/s]), or None
        for a non-concave table (:func:`dynotools.physics.a_max_linear_pieces`)."""
        return physics.a_max_linear_pieces(self.speed_mps, self.a_max_mps2)


def paper_a_max_law(a0_mps2: float = 3.0, knee_kmh: float = 60.0, slope_mps2_per_kmh: float = 0.03) -> AMaxLaw:
    """The paper's a_max: a0 up to ``knee_kmh``, then falling by ``slope`` per km/h to 0."""
    zero_kmh = knee_kmh + a0_mps2 / slope_mps2_per_kmh
    return AMaxLaw((0.0, knee_kmh / KMH_PER_MPS, zero_kmh / KMH_PER_MPS), (a0_mps2, a0_mps2, 0.0), "paper")


@dataclass(frozen=True)
class Vehicle:
    """A vehicle for measures, transformation and simulation (SI units).

    Attributes: ``mass_kg`` (test mass, used in F_m = m a), road load ``f0_n`` [N], ``f1_n_per_mps``
    [N/(m/s)], ``f2_n_per_mps2`` [N/(m/s)^2], ``a_max`` law, optional ``rated_power_w``,
    ``v_max_mps``, ``max_tractive_force_n``, ``max_brake_force_n``, ``rotating_inertia_factor``
    (effective mass / mass in the FMU, default 1.0), ``unladen_mass_kg`` (mass in running order minus
    75 kg, the mass of the WLTC power-to-mass ratio, UN GTR No. 15 Annex 1 §1-2; not the test mass),
    and the physical parameters when given.
    """

    name: str
    mass_kg: float
    f0_n: float
    f1_n_per_mps: float
    f2_n_per_mps2: float
    a_max: AMaxLaw = field(default_factory=paper_a_max_law)
    rated_power_w: float | None = None
    v_max_mps: float | None = None
    max_tractive_force_n: float | None = None
    max_brake_force_n: float | None = None
    rotating_inertia_factor: float = 1.0
    physical: dict | None = None
    source: str = ""
    unladen_mass_kg: float | None = None

    def road_load_n(self, speed_mps, grade=0.0):
        """F_road = f0 + f1 v + f2 v^2 + m g sin(atan(grade)) in N: :func:`dynotools.physics.road_load_n`."""
        return physics.road_load_n(speed_mps, self, grade)

    def tractive_force_n(self, speed_mps, accel_mps2, grade=0.0):
        """F = F_road(v, grade) + m a, eq. (1): :func:`dynotools.physics.tractive_force_n`."""
        return physics.tractive_force_n(speed_mps, accel_mps2, self, grade)

    def describe(self) -> dict:
        """Plain dict for reports and logs."""
        return {
            "name": self.name, "mass_kg": self.mass_kg, "f0_n": self.f0_n,
            "f1_n_per_mps": self.f1_n_per_mps, "f2_n_per_mps2": self.f2_n_per_mps2,
            "a_max_law": self.a_max.law,
            "a_max_table": {"speed_kmh": [v * KMH_PER_MPS for v in self.a_max.speed_mps],
                            "a_max_mps2": list(self.a_max.a_max_mps2)},
            "rated_power_w": self.rated_power_w, "v_max_mps": self.v_max_mps,
            "max_tractive_force_n": self.max_tractive_force_n, "max_brake_force_n": self.max_brake_force_n,
            "rotating_inertia_factor": self.rotating_inertia_factor, "unladen_mass_kg": self.unladen_mass_kg,
            "physical": self.physical,
            "source": self.source,
        }

    def powertrain_limits(self) -> "PowertrainLimits":
        """The force, power and brake limits the vehicle drives with (:func:`powertrain_limits`)."""
        return powertrain_limits(self)

    def replace(self, **changes) -> "Vehicle":
        """A copy with some fields changed."""
        values = {f: getattr(self, f) for f in self.__dataclass_fields__}
        values.update(changes)
        return Vehicle(**values)


@dataclass(frozen=True)
class PowertrainLimits:
    """What the powertrain and the brakes can do at the wheels (SI): the tractive force is at most
    ``min(max_tractive_force_n, max_power_w / v)``, the brake force at most ``max_brake_force_n``.
    ``derived`` names the limits the vehicle file leaves out (:func:`powertrain_limits`)."""

    max_tractive_force_n: float
    max_power_w: float
    max_brake_force_n: float
    derived: tuple = ()


def implied_max_power_w(vehicle: Vehicle) -> float:
    """Largest wheel power the vehicle's a_max law asks for, W: max over v of (m_eff a_max(v) + F_road(v)) v,
    with m_eff = rotating_inertia_factor * mass_kg (on a grid of 2001 speeds up to v_max, or up to the
    a_max table's last speed but at least 200 km/h).

    The power limit of a vehicle file without ``rated_power_kw``.
    """
    v_top = vehicle.v_max_mps or max(vehicle.a_max.speed_mps[-1], 200.0 / KMH_PER_MPS)
    v = np.linspace(0.0, v_top, 2001)
    m_eff = vehicle.rotating_inertia_factor * vehicle.mass_kg
    return float(np.max((m_eff * vehicle.a_max(v) + vehicle.road_load_n(v)) * v))


def powertrain_limits(vehicle: Vehicle) -> PowertrainLimits:
    """The vehicle's wheel-force limits, with the ones its file leaves out derived:

    - tractive force: ``max_tractive_force_n``, else ``m_eff a_max(0) + f0`` (the launch its a_max law
      asks for), N;
    - power: ``rated_power_kw`` (at the wheels), else :func:`implied_max_power_w`, W;
    - brake force: ``max_brake_force_n``, else ``m g`` (1 g), N.

    These are the limits of the driver+vehicle FMU (:func:`dynotools.fmu.runtime.vehicle_parameters`)
    and of ``transform``'s drivable rows (:mod:`dynotools.transform.drivable`).
    """
    derived = []
    force = vehicle.max_tractive_force_n
    if force is None:
        force = vehicle.rotating_inertia_factor * vehicle.mass_kg * float(vehicle.a_max(0.0)) + vehicle.f0_n
        derived.append("max_tractive_force_n")
    power = vehicle.rated_power_w
    if power is None:
        power = implied_max_power_w(vehicle)
        derived.append("max_power_w")
    brake = vehicle.max_brake_force_n
    if brake is None:
        brake = vehicle.mass_kg * G_MPS2
        derived.append("max_brake_force_n")
    return PowertrainLimits(float(force), float(power), float(brake), tuple(derived))


def physical_vehicle(name, mass_kg, cd, frontal_area_m2, cr, air_density_kg_per_m3=1.29, g_mps2=G_MPS2,
                     **kwargs) -> Vehicle:
    """A vehicle from the paper's physical parameters: f0 = m g c_r, f1 = 0, f2 = rho c_d A_f / 2
    (:func:`dynotools.physics.physical_road_load`)."""
    f0, f1, f2 = physics.physical_road_load(mass_kg, cd, frontal_area_m2, cr, air_density_kg_per_m3, g_mps2)
    return Vehicle(
        name=name, mass_kg=float(mass_kg), f0_n=f0, f1_n_per_mps=f1, f2_n_per_mps2=f2,
        physical={"cd": cd, "frontal_area_m2": frontal_area_m2, "cr": cr,
                  "air_density_kg_per_m3": air_density_kg_per_m3, "g_mps2": g_mps2},
        **kwargs)


def paper_vehicle() -> Vehicle:
    """Table I of Nyberg et al.: m = 1600 kg, c_d = 0.4, A_f = 2.15 m^2, rho_a = 1.29, c_r = 0.013."""
    return load_vehicle("paper")


# --------------------------------------------------------------------------------------------- TOML

_PHYSICAL_KEYS = ("cd", "frontal_area_m2", "cr", "air_density_kg_per_m3")
_ROAD_LOAD_KEYS = ("f0_n", "f1_n_per_mps", "f2_n_per_mps2")
_OPTIONAL_KEYS = ("rated_power_kw", "v_max_kmh", "max_tractive_force_n", "max_brake_force_n",
                  "rotating_inertia_factor", "unladen_mass_kg", "g_mps2", "description")
_TOP_KEYS = ("name", "mass_kg", *_PHYSICAL_KEYS, *_ROAD_LOAD_KEYS, *_OPTIONAL_KEYS, "a_max")
_A_MAX_KEYS = ("law", "a0_mps2", "knee_kmh", "slope_mps2_per_kmh", "speed_kmh", "a_max_mps2")
#: keys people write without a unit, and the key that is meant
_UNIT_HINTS = {"mass": "mass_kg", "m": "mass_kg", "frontal_area": "frontal_area_m2", "area": "frontal_area_m2",
               "a_f": "frontal_area_m2", "c_d": "cd", "c_r": "cr", "rho": "air_density_kg_per_m3",
               "air_density": "air_density_kg_per_m3", "f0": "f0_n", "f1": "f1_n_per_mps",
               "f2": "f2_n_per_mps2", "rated_power": "rated_power_kw", "power": "rated_power_kw",
               "rated_power_w": "rated_power_kw", "v_max": "v_max_kmh", "v_max_mps": "v_max_kmh",
               "mass_lb": "mass_kg", "test_mass_kg": "mass_kg"}


#: key -> (lowest, highest) plausible value, inclusive, in the key's unit (see the module docstring);
#: the sign rules (> 0, >= 0) of each key come first and keep their own message
PLAUSIBLE_RANGES = {
    "mass_kg": (50.0, 1e5), "cd": (0.05, 3.0), "frontal_area_m2": (0.1, 30.0), "cr": (0.0, 0.1),
    "air_density_kg_per_m3": (0.5, 2.0), "g_mps2": (9.7, 9.9),
    "f0_n": (0.0, 5e4), "f1_n_per_mps": (0.0, 2000.0), "f2_n_per_mps2": (0.0, 30.0),
    "rated_power_kw": (0.1, 1e4), "v_max_kmh": (5.0, 500.0),
    "max_tractive_force_n": (10.0, 1e6), "max_brake_force_n": (10.0, 2e6), "rotating_inertia_factor": (1.0, 2.0),
    "a0_mps2": (0.0, 20.0), "knee_kmh": (1.0, 500.0), "slope_mps2_per_kmh": (0.001, 10.0),
    "speed_kmh": (0.0, 500.0), "a_max_mps2": (0.0, 20.0),
}


def _check_plausible(key, value, where):
    low, high = PLAUSIBLE_RANGES[key]
    if not low <= value <= high:
        raise VehicleFileError(f"{where}: key '{key}' = {value:g} is outside its plausible range "
                               f"{low:g} .. {high:g}")


def _as_float(value) -> float:
    """A TOML number as a float; an integer beyond the float range becomes inf (refused as not finite)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _number(data, key, where, *, positive=False, nonnegative=False, default=None, required=False):
    if key not in data:
        if required:
            raise VehicleFileError(f"{where}: missing key '{key}'")
        return default
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise VehicleFileError(f"{where}: key '{key}' must be a number (its unit is in its name), got {value!r}")
    value = _as_float(value)
    if not math.isfinite(value):
        raise VehicleFileError(f"{where}: key '{key}' must be finite, got {value}")
    if positive and value <= 0:
        raise VehicleFileError(f"{where}: key '{key}' must be > 0, got {value:g}")
    if nonnegative and value < 0:
        raise VehicleFileError(f"{where}: key '{key}' must be >= 0, got {value:g}")
    if key in PLAUSIBLE_RANGES:
        _check_plausible(key, value, where)
    return value


#: smallest step between the speeds of an a_max table, km/h (closer points make a near-vertical law)
MIN_TABLE_STEP_KMH = 0.1
#: longest vehicle name (it appears in file names, reports and log metadata)
MAX_NAME_CHARS = 100


def _check_keys(data, allowed, where):
    for key in data:
        if key in allowed:
            continue
        hint = _UNIT_HINTS.get(key) or next(iter(difflib.get_close_matches(key, allowed, 1, 0.6)), None)
        extra = f" (did you mean '{hint}'?)" if hint else ""
        raise VehicleFileError(f"{where}: unknown key '{key}'{extra}")


def _a_max_from(data, where) -> AMaxLaw:
    if data is None:
        return paper_a_max_law()
    if not isinstance(data, dict):
        raise VehicleFileError(f"{where}: key 'a_max' must be a table ([a_max])")
    where = f"{where} [a_max]"
    _check_keys(data, _A_MAX_KEYS, where)
    law = data.get("law", "paper")
    if law == "paper":
        a0 = _number(data, "a0_mps2", where, positive=True, default=3.0)
        knee = _number(data, "knee_kmh", where, positive=True, default=60.0)
        slope = _number(data, "slope_mps2_per_kmh", where, positive=True, default=0.03)
        return paper_a_max_law(a0, knee, slope)
    if law == "table":
        speeds, accels = data.get("speed_kmh"), data.get("a_max_mps2")
        if speeds is None or accels is None:
            raise VehicleFileError(f"{where}: law 'table' needs 'speed_kmh' and 'a_max_mps2' lists")
        if not isinstance(speeds, list) or not isinstance(accels, list) or len(speeds) != len(accels) \
                or not speeds:
            raise VehicleFileError(f"{where}: 'speed_kmh' and 'a_max_mps2' must be lists of equal length")
        for key, values in (("speed_kmh", speeds), ("a_max_mps2", accels)):
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(_as_float(x))
                       and x >= 0 for x in values):
                raise VehicleFileError(f"{where}: '{key}' must hold finite numbers >= 0")
        if any(b - a < MIN_TABLE_STEP_KMH for a, b in zip(speeds, speeds[1:])):
            raise VehicleFileError(f"{where}: 'speed_kmh' must increase (by at least {MIN_TABLE_STEP_KMH:g} km/h "
                                   "from one entry to the next)")
        for key, values in (("speed_kmh", speeds), ("a_max_mps2", accels)):
            for value in values:
                _check_plausible(key, float(value), where)
        if accels[0] <= 0:
            raise VehicleFileError(f"{where}: 'a_max_mps2' must be > 0 at the lowest speed "
                                   "(else the vehicle cannot start)")
        return AMaxLaw(tuple(float(s) / KMH_PER_MPS for s in speeds), tuple(float(a) for a in accels), "table")
    raise VehicleFileError(f"{where}: key 'law' must be 'paper' or 'table', got {law!r}")


def vehicle_from_dict(data: dict, where: str = "<vehicle>", default_name: str = "vehicle") -> Vehicle:
    """Build a :class:`Vehicle` from parsed TOML; errors name ``where`` and the key."""
    _check_keys(data, _TOP_KEYS, where)
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name.strip() or len(name) > MAX_NAME_CHARS \
            or not name.isprintable():
        raise VehicleFileError(f"{where}: key 'name' must be a non-empty string of at most {MAX_NAME_CHARS} "
                               "printable characters")
    if "description" in data and not isinstance(data["description"], str):
        raise VehicleFileError(f"{where}: key 'description' must be a string")
    mass = _number(data, "mass_kg", where, positive=True, required=True)
    has_physical = [k for k in _PHYSICAL_KEYS if k in data]
    has_road_load = [k for k in _ROAD_LOAD_KEYS if k in data]
    if has_physical and has_road_load:
        raise VehicleFileError(f"{where}: give either the physical keys ({', '.join(_PHYSICAL_KEYS)}) or the "
                               f"road-load keys ({', '.join(_ROAD_LOAD_KEYS)}), not both")
    optional = dict(
        a_max=_a_max_from(data.get("a_max"), where),
        rated_power_w=None if "rated_power_kw" not in data
        else 1000.0 * _number(data, "rated_power_kw", where, positive=True),
        v_max_mps=None if "v_max_kmh" not in data
        else _number(data, "v_max_kmh", where, positive=True) / KMH_PER_MPS,
        max_tractive_force_n=_number(data, "max_tractive_force_n", where, positive=True),
        max_brake_force_n=_number(data, "max_brake_force_n", where, positive=True),
        rotating_inertia_factor=_number(data, "rotating_inertia_factor", where, positive=True, default=1.0),
        unladen_mass_kg=_number(data, "unladen_mass_kg", where, positive=True),
        source=where,
    )
    g = _number(data, "g_mps2", where, positive=True, default=G_MPS2)  # checked in either form
    if has_road_load:
        f0 = _number(data, "f0_n", where, nonnegative=True, required=True)
        f1 = _number(data, "f1_n_per_mps", where, nonnegative=True, default=0.0)
        f2 = _number(data, "f2_n_per_mps2", where, nonnegative=True, required=True)
        if f0 == 0 and f1 == 0 and f2 == 0:
            raise VehicleFileError(f"{where}: road load f0_n, f1_n_per_mps, f2_n_per_mps2 are all zero")
        return Vehicle(name=name, mass_kg=mass, f0_n=f0, f1_n_per_mps=f1, f2_n_per_mps2=f2, **optional)
    if has_physical:
        cd = _number(data, "cd", where, positive=True, required=True)
        area = _number(data, "frontal_area_m2", where, positive=True, required=True)
        cr = _number(data, "cr", where, nonnegative=True, required=True)
        rho = _number(data, "air_density_kg_per_m3", where, positive=True, default=1.29)
        return physical_vehicle(name, mass, cd, area, cr, rho, g, **optional)
    raise VehicleFileError(f"{where}: missing road load: give {', '.join(_PHYSICAL_KEYS[:3])} "
                           f"or {', '.join(_ROAD_LOAD_KEYS)}")


def builtin_vehicle_names() -> list[str]:
    """Names of the shipped vehicles."""
    return shipped_names(vehicles_dir())


def load_vehicle(spec) -> Vehicle:
    """A vehicle from a TOML path or a built-in name (``paper``, ...)."""
    if isinstance(spec, Vehicle):
        return spec
    path = named_file(spec, vehicles_dir(), "built-in vehicle")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise VehicleFileError(f"{path}: cannot read vehicle file: {err}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise VehicleFileError(f"{path}: not valid TOML: {err}") from None
    return vehicle_from_dict(data, str(path), default_name=path.stem)
