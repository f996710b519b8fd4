"""A coastdown driven with the DriverVehicle FMU: what a coastdown on a simulated dyno or track records.

Each run is one FMU instance run by FMPy (:class:`dynotools.fmu.runtime.FmuModel`): the driver takes the
vehicle from standstill up to the start speed along a ramp of target speed (``a_ref`` = the ramp's
acceleration), holds it there for a few seconds, and then the pedals are released with the FMU's
``driver_enable`` input set to 0 (no traction, no brake: a coastdown, not a driver braking towards a low
target), until the vehicle is below the stop speed. The coasting part is recorded at a fixed rate, with
time 0 at the release, as one run of a :class:`dynotools.roadload.Coastdown`.

Runs come in pairs, direction a then direction b, as on a track (GTR 15 Annex 4 para. 4.3.1.3). On a
dyno both directions are the same run; ``grade`` makes them differ by a constant force, +m g sin(atan(grade))
in direction a and the opposite in direction b (a slope of the track), which the harmonic mean of the
pair's times cancels (:func:`dynotools.roadload.average_coastdown_times`).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..roadload import Coastdown, CoastdownRun
from ..units import KMH_PER_MPS
from .runtime import FmuModel, vehicle_parameters

#: start and stop speeds of a default coastdown, km/h: 10 km/h above 130 + 5 and 5 km/h below 20 - 5
DEFAULT_START_KMH = 140.0
DEFAULT_STOP_KMH = 10.0
#: the target-speed ramp that takes the vehicle up to the start speed, m/s^2, and the hold there, s
RAMP_MPS2 = 1.0
HOLD_S = 5.0
#: longest coasting phase, s (a vehicle with almost no road load never gets below the stop speed)
MAX_COAST_S = 1800.0


def simulate_coastdown(vehicle, fmu_path=None, pairs: int = 3, start_kmh: float = DEFAULT_START_KMH,
                       stop_kmh: float = DEFAULT_STOP_KMH, sample_hz: float = 10.0, grade: float = 0.0,
                       parameters: dict | None = None, source: str = "") -> Coastdown:
    """Coastdown runs of ``vehicle`` driven with the DriverVehicle FMU (or a compatible FMU).

    Parameters
    ----------
    vehicle : Vehicle
        Road load, mass and rotating inertia (the FMU coasts with m_eff = rotating_inertia_factor m).
    fmu_path : path or None
        The FMU; None builds (or reuses) the DriverVehicle FMU.
    pairs : int
        Pairs of runs (direction a, then b).
    start_kmh, stop_kmh : float
        Speed at which the pedals are released, and below which the run ends, km/h.
    sample_hz : float
        Recording rate (and communication step, 1/sample_hz), Hz.
    grade : float
        Track slope as a fraction (rise over run) in direction a; direction b gets -grade.
    parameters : dict or None
        Extra FMU parameters (e.g. ``{"actuator_tau_s": 0.3}``).

    Returns
    -------
    Coastdown
    """
    if not (isinstance(pairs, int) and 1 <= pairs <= 50):
        raise InputError(f"pairs of runs must be an integer from 1 to 50, got {pairs!r}")
    if not (math.isfinite(sample_hz) and 1.0 <= sample_hz <= 1000.0):
        raise InputError(f"sample rate must be 1 .. 1000 Hz, got {sample_hz!r}")
    if not (math.isfinite(start_kmh) and math.isfinite(stop_kmh) and 0 < stop_kmh < start_kmh <= 300):
        raise InputError(f"coastdown speeds must satisfy 0 < stop < start <= 300 km/h, got start {start_kmh!r}, "
                         f"stop {stop_kmh!r}")
    if not (math.isfinite(grade) and abs(grade) <= 0.1):
        raise InputError(f"track grade must be within +-10 % (+-0.1), got {grade!r}")
    params = vehicle_parameters(vehicle)
    params.update(parameters or {})
    runs = []
    for k in range(pairs):
        for direction, sign in (("a", 1.0), ("b", -1.0)):
            t, v = _one_run(fmu_path, params, start_kmh / KMH_PER_MPS, stop_kmh / KMH_PER_MPS, 1.0 / sample_hz,
                            sign * grade, vehicle.name)
            runs.append(CoastdownRun(str(2 * k + (1 if direction == "a" else 2)), direction, t, v))
    return Coastdown(tuple(runs), source or f"simulated coastdown of {vehicle.name}")


def _one_run(fmu_path, params, start_mps, stop_mps, step_s, grade, vehicle_name):
    """Drive up to ``start_mps``, release the pedals, record (time since release, speed) until below
    ``stop_mps``."""
    slope = {"grade": grade} if grade else {}  # an FMU without a grade input coasts on the flat
    with FmuModel(fmu_path, parameters=params, instance_name="coastdown") as model:
        ramp_s = start_mps / RAMP_MPS2
        n_ramp = int(math.ceil(ramp_s / step_s))
        out = model.outputs()
        for i in range(n_ramp):
            t_mid = (i + 0.5) * step_s
            on_ramp = t_mid < ramp_s
            v_ref = min(i * step_s * RAMP_MPS2, start_mps)
            a_ref = RAMP_MPS2 if on_ramp else 0.0   # also the driver's feed-forward: the ramp is known
            out = model.step(step_s, {"v_ref": v_ref, "a_ref": a_ref, "a_ff": a_ref, "driver_enable": True, **slope})
        for _ in range(int(round(HOLD_S / step_s))):
            out = model.step(step_s, {"v_ref": start_mps, "a_ref": 0.0, "a_ff": 0.0, "driver_enable": True, **slope})
        if out["v"] < start_mps - 1.0 / KMH_PER_MPS:
            raise InputError(f"vehicle {vehicle_name} reaches only {out['v'] * KMH_PER_MPS:.1f} km/h, not the "
                             f"coastdown start speed {start_mps * KMH_PER_MPS:.1f} km/h (lower the start speed)")
        times, speeds = [0.0], [out["v"]]
        coast = {"v_ref": 0.0, "a_ref": 0.0, "a_ff": 0.0, "driver_enable": False, **slope}
        n_max = int(round(MAX_COAST_S / step_s))
        for i in range(1, n_max + 1):
            out = model.step(step_s, coast)
            times.append(i * step_s)
            speeds.append(out["v"])
            if out["v"] < stop_mps:
                break
        else:
            raise InputError(f"vehicle {vehicle_name} coasts for {MAX_COAST_S:g} s without getting below "
                             f"{stop_mps * KMH_PER_MPS:g} km/h: its road load is too small for a coastdown")
    return np.asarray(times), np.asarray(speeds)
