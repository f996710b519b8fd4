"""Physics of the DriverVehicle FMU, run by FMPy: coasting (eq. 19), cruise road load, limits,
standstill, step-size independence, and following real cycles."""

import numpy as np
import pytest

from dynotools.cycle import KMH_PER_MPS, Cycle, load_cycle
from dynotools.drivequality import j2951_ratings
from dynotools.fmu.build import build_fmu
from dynotools.fmu.runtime import FmuModel, vehicle_parameters
from dynotools.fmu.simulate import assess_simulation, limit_episodes, simulate_cycle
from dynotools.measures import coast_speed_mps
from dynotools.vehicle import load_vehicle


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory):
    return build_fmu(tmp_path_factory.mktemp("fmu") / "DriverVehicle.fmu")


#: a pedal that follows the driver's command at once: the tests below are of the vehicle, not the pedal
INSTANT_PEDAL = {"pedal_tau_s": 0.0, "pedal_rate_max_per_s": 1e6}


def run_constant(fmu_path, vehicle, inputs, duration_s, step_s=0.1, **extra):
    """Hold ``inputs`` for ``duration_s``; returns times and a dict of output arrays."""
    params = vehicle_parameters(vehicle)
    params.update(extra)
    rows = []
    with FmuModel(fmu_path, parameters=params) as model:
        rows.append(model.outputs())
        for _ in range(int(round(duration_s / step_s))):
            rows.append(model.step(step_s, inputs))
        assert model.time_s == pytest.approx(duration_s)
    t = step_s * np.arange(len(rows))
    return t, {k: np.array([r[k] for r in rows]) for k in rows[0]}


@pytest.mark.parametrize("vehicle_name", ["paper", "suv_roadload"])
def test_coasting_follows_eq19(fmu_path, vehicle_name):
    vehicle = load_vehicle(vehicle_name)
    v0 = 100.0 / KMH_PER_MPS
    # eq. (19) is the vehicle alone: forces follow the pedals at once (actuator_tau_s = 0)
    t, out = run_constant(fmu_path, vehicle, {"v_ref": 0.0, "a_ref": 0.0, "driver_enable": False}, 300.0,
                          v_start_mps=v0, actuator_tau_s=0.0)
    # eq. (19) with the effective mass (rotating inertia) the vehicle coasts with
    coasting = vehicle.replace(mass_kg=vehicle.mass_kg * vehicle.rotating_inertia_factor)
    expected = coast_speed_mps(np.full_like(t, v0), t, coasting)
    moving = expected > 1.0
    assert moving.sum() > 100
    rel = np.abs(out["v"][moving] - expected[moving]) / expected[moving]
    assert rel.max() < 1e-6  # the goal is 0.1 %; Heun at 1 ms gives ~1e-10
    assert np.all(out["pedal_acc"] == 0) and np.all(out["pedal_brake"] == 0)
    # it comes to rest and stays there, never below zero
    assert np.all(out["v"] >= 0.0)
    assert out["v"][-1] == 0.0
    assert np.all(np.diff(out["s"]) >= 0.0)


@pytest.mark.parametrize("ff_gain,settle_s,rel_tol", [(1.0, 1.0, 1e-9), (0.0, 150.0, 2e-3)])
@pytest.mark.parametrize("vehicle_name", ["paper", "suv_roadload"])
def test_steady_cruise_needs_exactly_the_road_load(fmu_path, vehicle_name, ff_gain, settle_s, rel_tol):
    vehicle = load_vehicle(vehicle_name)
    v = 80.0 / KMH_PER_MPS
    t, out = run_constant(fmu_path, vehicle, {"v_ref": v, "a_ref": 0.0}, 200.0, v_start_mps=v,
                          driver_ff_gain=ff_gain)
    settled = t >= settle_s
    road_load = vehicle.road_load_n(out["v"][settled])
    assert np.max(np.abs(out["F_wheel"][settled] - road_load) / road_load) < rel_tol
    assert np.max(np.abs(out["v"][settled] - v)) * KMH_PER_MPS < 0.05
    assert np.max(np.abs(out["P_wheel"][settled] - road_load * v) / (road_load * v)) < rel_tol + 1e-3
    assert np.all(out["pedal_brake"][settled] == 0.0)


def test_power_and_force_limits_at_full_throttle(fmu_path):
    vehicle = load_vehicle("paper")
    p = vehicle_parameters(vehicle)
    t, out = run_constant(fmu_path, vehicle, {"v_ref": 200 / KMH_PER_MPS, "a_ref": 10.0}, 40.0, step_s=0.05,
                          actuator_tau_s=0.0, **INSTANT_PEDAL)
    assert np.all(out["pedal_acc"][1:] == 1.0)
    force_phase = out["limit_force"] == 1.0
    power_phase = out["limit_power"] == 1.0
    assert force_phase.sum() > 5 and power_phase.sum() > 20
    # below the corner speed the wheel force is the force limit, above it the wheel power is the power limit
    corner = p["max_power_w"] / p["max_tractive_force_n"]
    assert np.all(out["v"][force_phase] <= corner + 0.05)
    np.testing.assert_allclose(out["F_wheel"][force_phase][1:], p["max_tractive_force_n"], rtol=1e-9)
    np.testing.assert_allclose(out["P_wheel"][power_phase][2:], p["max_power_w"], rtol=2e-4)
    assert out["P_wheel"].max() <= p["max_power_w"] * (1 + 1e-9)
    # the energy the powertrain delivered is the integral of the wheel power
    assert out["E_traction"][-1] == pytest.approx(np.sum(out["P_wheel"][1:]) * 0.05, rel=1e-6)


def test_brake_limit_and_no_backwards_creep(fmu_path):
    vehicle = load_vehicle("paper")
    p = vehicle_parameters(vehicle)
    v0 = 100 / KMH_PER_MPS
    # the target falls far faster than the brakes can follow
    t, out = run_constant(fmu_path, vehicle, {"v_ref": 0.0, "a_ref": -20.0}, 10.0, step_s=0.01, v_start_mps=v0,
                          actuator_tau_s=0.0, **INSTANT_PEDAL)
    braking = (out["limit_brake"] == 1.0) & (out["v"] > 1.0)
    assert braking.sum() > 50
    decel = -out["a"][braking]
    expected = (p["max_brake_force_n"] + vehicle.road_load_n(out["v"][braking])) / p["mass_kg"]
    np.testing.assert_allclose(decel, expected, rtol=2e-3)
    stopped = np.flatnonzero(out["v"] == 0.0)
    assert stopped.size and np.all(out["v"][stopped[0]:] == 0.0)  # stays stopped, never negative
    assert np.all(out["F_wheel"][stopped[0] + 1:] == 0.0)
    assert out["E_brake"][-1] > 0.9 * 0.5 * p["mass_kg"] * v0 ** 2 - out["E_traction"][-1]


@pytest.mark.parametrize("tau_s", [0.15, 0.4])
def test_forces_follow_the_pedals_with_a_first_order_lag(fmu_path, tau_s):
    vehicle = load_vehicle("paper")
    p = vehicle_parameters(vehicle)
    v0 = 30 / KMH_PER_MPS  # below the corner speed: full throttle asks for max_tractive_force_n
    step = 0.001
    t, out = run_constant(fmu_path, vehicle, {"v_ref": 200 / KMH_PER_MPS, "a_ref": 10.0}, 1.5, step_s=step,
                          v_start_mps=v0, actuator_tau_s=tau_s, **INSTANT_PEDAL)
    assert np.all(out["pedal_acc"][1:] == 1.0)  # the driver floors the pedal at once ...
    f_start = float(vehicle.road_load_n(v0))  # ... from cruising, where the powertrain gave the road load
    f_max = p["max_tractive_force_n"]
    # ... and the force rises as f_max - (f_max - f_start) exp(-t / tau) (the lag state at the end of each
    # 1 ms substep, as the model integrates it exactly per substep)
    expected = f_max - (f_max - f_start) * np.exp(-t[1:] / tau_s)
    np.testing.assert_allclose(out["F_wheel"][1:], expected, rtol=2e-3)
    assert out["F_wheel"][int(round(tau_s / step))] == pytest.approx(f_max - (f_max - f_start) / np.e, rel=3e-3)


def test_standstill_hold_does_not_move(fmu_path):
    vehicle = load_vehicle("weak30kw")
    t, out = run_constant(fmu_path, vehicle, {"v_ref": 0.0, "a_ref": 0.0}, 30.0)
    assert np.all(out["v"] == 0.0) and np.all(out["s"] == 0.0)
    assert np.all(out["pedal_brake"][1:] == pytest.approx(0.2))
    # a pull below the static rolling resistance does not move it either (no creep)
    _, out = run_constant(fmu_path, vehicle, {"v_ref": 0.0, "a_ref": 0.0, "driver_enable": False}, 10.0)
    assert np.all(out["v"] == 0.0)


def test_results_do_not_depend_on_the_communication_step(fmu_path):
    cycle = load_cycle("ece15")
    runs = {h: simulate_cycle(cycle, "paper", fmu_path=fmu_path, step_s=h) for h in (0.01, 0.05, 0.25, 1.0)}
    reference = runs[0.01].driven.speed_mps
    # the target is exact at any step; the feed-forward a_ff is held over a step, which matters only
    # where the step is not short against its 0.25 s ramps
    for h, tolerance_mps in ((0.05, 1e-3 / KMH_PER_MPS), (0.25, 0.1 / KMH_PER_MPS), (1.0, 0.2 / KMH_PER_MPS)):
        np.testing.assert_allclose(runs[h].driven.speed_mps, reference, atol=tolerance_mps, err_msg=f"step {h}")
    assert runs[1.0].outputs["s"][-1] == pytest.approx(runs[0.01].outputs["s"][-1], rel=1e-4)


def test_paper_vehicle_follows_nedc(fmu_path):
    cycle = load_cycle("nedc")
    result = simulate_cycle(cycle, "paper", fmu_path=fmu_path)
    assert result.driven.name == "nedc_driven"
    assert result.driven.n == cycle.n and result.driven.dt_s == cycle.dt_s
    rmsse_kmh = np.sqrt(np.mean((result.driven.speed_mps - cycle.speed_mps) ** 2)) * KMH_PER_MPS
    assert rmsse_kmh < 0.5
    assert j2951_ratings(cycle, result.driven, load_vehicle("paper"))["rmsse_kmh"] < 0.5
    # distance: the driven distance is the cycle's within 0.1 %
    distance = np.sum(0.5 * (cycle.speed_mps[1:] + cycle.speed_mps[:-1])) * cycle.dt_s
    assert result.outputs["s"][-1] == pytest.approx(distance, rel=1e-3)
    report = assess_simulation(result, "paper")
    assert report["verdict"]["feasible"], report["verdict"]["reasons"]
    assert report["powertrain_limits"] == []


def test_driver_without_feed_forward_still_follows_but_worse(fmu_path):
    cycle = load_cycle("nedc")
    ideal = simulate_cycle(cycle, "paper", fmu_path=fmu_path)
    pi_only = simulate_cycle(cycle, "paper", fmu_path=fmu_path, parameters={"driver_ff_gain": 0.0})
    err_ideal = np.abs(ideal.driven.speed_mps - cycle.speed_mps).max()
    err_pi = np.abs(pi_only.driven.speed_mps - cycle.speed_mps).max()
    assert err_ideal < err_pi < 3.0 / KMH_PER_MPS


def test_weak_powertrain_cannot_follow_us06_and_says_why(fmu_path):
    cycle = load_cycle("us06")
    vehicle = load_vehicle("weak30kw")
    result = simulate_cycle(cycle, vehicle, fmu_path=fmu_path)
    report = assess_simulation(result, vehicle)
    verdict = report["verdict"]
    assert not verdict["feasible"]
    limit_reasons = verdict["limit_reasons"]
    assert limit_reasons and all("power limit (30 kW)" in r and "t = " in r for r in limit_reasons)
    assert set(limit_reasons) <= set(verdict["reasons"])
    # each cited power-limit episode overlaps a band excursion the rules do not allow
    episodes = [e for e in limit_episodes(result) if e["limit"] == "power limit"]
    bad = [x for band in report["bands"].values() for x in band["excursions"] if not x["allowed"]]
    assert bad
    for x in bad:
        assert any(e["start_s"] - 1.0 <= x["end_s"] and x["start_s"] <= e["end_s"] + 1.0 for e in episodes)
    # in the episodes the wheel power sits at the 30 kW limit and the vehicle falls behind
    longest = max(episodes, key=lambda e: e["duration_s"])
    assert longest["duration_s"] > 5.0 and longest["max_deficit_kmh"] > 2.0
    assert longest["p_wheel_max_kw"] == pytest.approx(30.0, rel=1e-3)


def test_strong_vehicle_follows_us06(fmu_path):
    result = simulate_cycle(load_cycle("us06"), "paper", fmu_path=fmu_path)
    report = assess_simulation(result, "paper")
    assert report["verdict"]["feasible"], report["verdict"]["reasons"]


def test_cycle_starting_at_speed_starts_the_vehicle_at_that_speed(fmu_path):
    speed = np.concatenate([np.full(20, 50 / KMH_PER_MPS), np.linspace(50, 0, 11) / KMH_PER_MPS])
    cycle = Cycle("rolling_start", speed, 1.0)
    result = simulate_cycle(cycle, "paper", fmu_path=fmu_path)
    assert result.outputs["v"][0] == pytest.approx(50 / KMH_PER_MPS)
    error = np.abs(result.driven.speed_mps - cycle.speed_mps)
    assert error[:20].max() < 1e-9  # it starts cruising: the powertrain already delivers the road load
    assert error.max() < 0.03  # the braking ramp, behind the 0.15 s actuator lag: within 0.1 km/h
