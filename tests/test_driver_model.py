"""The driver of the DriverVehicle FMU: preview, smoothed feed-forward, pedal actuator; pedal activity metrics."""

import numpy as np
import pytest

from dynotools.cycle import Cycle, load_cycle
from dynotools.drivequality import format_pedal_activity, pedal_activity, pedal_reversals
from dynotools.errors import InputError
from dynotools.fmu.build import build_fmu
from dynotools.fmu.runtime import FmuModel, vehicle_parameters
from dynotools.fmu.simulate import (DRIVER_PREVIEW_S, assess_simulation, feedforward_inputs,
                                    format_simulation_report, simulate_cycle, target_inputs)
from dynotools.physics import TARGET_SMOOTHING_WINDOW_S, smoothed_target_acceleration, target_acceleration
from dynotools.vehicle import load_vehicle


_trapezoid = getattr(np, "trapezoid", None) or np.trapz


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory):
    return build_fmu(tmp_path_factory.mktemp("fmu") / "DriverVehicle.fmu")


# ------------------------------------------------------------------------------------ smoothed target

def test_smoothed_target_acceleration_is_the_window_mean_of_the_target_acceleration():
    rng = np.random.default_rng(3)
    v = np.concatenate([[0.0], np.cumsum(rng.uniform(-0.5, 1.0, 40)).clip(0.0)])
    t = np.linspace(-1.0, 42.0, 500)
    for window in (0.25, 1.0, 2.0, 3.5):
        got = smoothed_target_acceleration(v, 1.0, t, window)
        # the mean of the interval slopes over the window, by brute force on a fine grid
        fine = np.linspace(-0.5 * window, 0.5 * window, 4001)
        brute = np.array([_trapezoid(target_acceleration(v, 1.0, ti + fine), fine) / window for ti in t])
        np.testing.assert_allclose(got, brute, atol=2e-3)
    # the speed change of the whole cycle is kept, and a tiny window is the interval slope
    grid = np.linspace(-3.0, 45.0, 48001)
    assert _trapezoid(smoothed_target_acceleration(v, 1.0, grid, 2.0), grid) == pytest.approx(v[-1] - v[0], abs=1e-3)
    mids = np.arange(40) + 0.5
    np.testing.assert_allclose(smoothed_target_acceleration(v, 1.0, mids, 1e-6), np.diff(v), atol=1e-9)


def test_smoothed_target_acceleration_refuses_a_bad_window():
    with pytest.raises(ValueError):
        smoothed_target_acceleration([0.0, 1.0], 1.0, window_s=0.0)


def test_simulate_feeds_the_smoothed_target_read_ahead():
    cycle = load_cycle("ece15")
    t = np.arange(0.0, 60.0, 0.01)
    a_ff = feedforward_inputs(cycle, t, 0.01)
    expected = smoothed_target_acceleration(cycle.speed_mps, cycle.dt_s, t + 0.005 + DRIVER_PREVIEW_S,
                                            TARGET_SMOOTHING_WINDOW_S)
    np.testing.assert_array_equal(a_ff, expected)
    # no preview and no window: the unsmoothed slope that a_ref carries
    _, a_ref = target_inputs(cycle, t, 0.01)
    np.testing.assert_array_equal(feedforward_inputs(cycle, t, 0.01, preview_s=0.0, window_s=0.0), a_ref)
    with pytest.raises(InputError, match="preview"):
        feedforward_inputs(cycle, t, 0.01, preview_s=-1.0)


# ------------------------------------------------------------------------------------ pedal actuator

def _cruise_with_a_step_in_a_ff(fmu_path, a_ff, step_s=0.01, steps=100, **parameters):
    """Cruise at 15 m/s (below the corner speed: F_available is the force limit) with a driver who only feeds forward (no PI), then a_ff jumps to ``a_ff``."""
    vehicle = load_vehicle("paper")
    params = vehicle_parameters(vehicle)
    params.update({"v_start_mps": 15.0, "driver_tau_s": 1000.0, "driver_ti_s": 1e6, **parameters})
    with FmuModel(fmu_path, parameters=params) as model:
        before = model.step(step_s, {"v_ref": 15.0, "a_ref": 0.0, "a_ff": 0.0})
        rows = [model.step(step_s, {"v_ref": 15.0, "a_ref": 0.0, "a_ff": a_ff}) for _ in range(steps)]
    command = params["mass_kg"] * a_ff / params["max_tractive_force_n"]
    return before["pedal_acc"], np.array([r["pedal_acc"] for r in rows]), command


def test_the_pedal_follows_the_command_with_a_first_order_lag(fmu_path):
    start, pedal, jump = _cruise_with_a_step_in_a_ff(fmu_path, 0.5, pedal_tau_s=0.2, pedal_rate_max_per_s=1e6)
    # mean over each 10 ms step of start + jump (1 - exp(-t / 0.2)); the command itself drifts a little
    # with the road load as the speed rises (by 2e-3 of travel over the 1 s)
    t_end = 0.01 * np.arange(1, pedal.size + 1)
    expected = start + jump * (1.0 - 0.2 / 0.01 * (np.exp(-(t_end - 0.01) / 0.2) - np.exp(-t_end / 0.2)))
    np.testing.assert_allclose(pedal, expected, atol=2.5e-3)
    assert pedal[-1] == pytest.approx(start + jump * (1 - np.exp(-5.0)), abs=3e-3)


def test_the_pedal_speed_is_capped(fmu_path):
    start, pedal, jump = _cruise_with_a_step_in_a_ff(fmu_path, 0.5, pedal_tau_s=0.0, pedal_rate_max_per_s=0.1)
    rates = np.diff(np.concatenate([[start], pedal])) / 0.01
    assert rates.max() <= 0.1 * (1 + 1e-6)
    assert rates[5:50] == pytest.approx(0.1, rel=1e-3)  # it moves at the cap while the command is ahead
    assert pedal[-1] < start + jump  # and has not arrived after 1 s: 0.1 of travel per s < the jump


def test_limits_are_counted_only_with_the_pedal_at_its_stop(fmu_path):
    vehicle = load_vehicle("paper")
    params = vehicle_parameters(vehicle)
    with FmuModel(fmu_path, parameters=params) as model:
        rows = [model.step(0.01, {"v_ref": 30.0, "a_ref": 10.0, "a_ff": 10.0}) for _ in range(60)]
    pedal = np.array([r["pedal_acc"] for r in rows])
    limited = np.array([r["limit_force"] + r["limit_power"] for r in rows])
    assert np.all(limited[pedal < 0.999] < 1.0)  # pedal still on its way: not (only) the limit
    assert pedal[0] < 0.1 and pedal[-1] == 1.0 and limited[-1] == 1.0


# ------------------------------------------------------------------------------------ pedal metrics

def test_pedal_reversals_count_moves_larger_than_the_gap():
    t = np.arange(0.0, 60.0, 0.01)
    small = 0.2 + 0.02 * np.sin(2 * np.pi * t / 2.0)
    large = 0.2 + 0.10 * np.sin(2 * np.pi * t / 2.0)
    assert pedal_reversals(small, 0.05) == 0
    assert pedal_reversals(large, 0.05) == 60  # each of the 30 crests and 30 troughs (the rise before it sets the direction)
    assert pedal_reversals([0.0, 0.1, 0.0, 0.1, 0.0], 0.05) == 3
    assert pedal_reversals([0.0, 0.04, 0.0, 0.04, 0.0], 0.05) == 0
    activity = pedal_activity(t, large, np.zeros_like(t))
    assert activity["reversals_per_min"] == pytest.approx(60.0 * 60 / 59.99, abs=0.01)
    assert activity["pedal_rate_p95_per_s"] == pytest.approx(0.1 * 2 * np.pi / 2.0 * np.sin(np.pi * 0.475), rel=0.01)


def test_pedal_activity_full_load_and_span():
    t = np.arange(0.0, 100.01, 0.1)
    acc = np.where((t > 10.0) & (t <= 40.0), 1.0, 0.3)
    brake = np.where(t > 90.0, 0.5, 0.0)
    activity = pedal_activity(t, acc, brake)
    assert activity["full_load_s"] == pytest.approx(30.0, abs=1e-9)
    assert activity["full_load_pct"] == pytest.approx(30.0, abs=0.01)
    assert activity["reversals"] == 1  # up to full load, then down, and on down to the brake: one turn
    assert pedal_activity(t, acc, brake, span_s=(0.0, 20.0))["full_load_s"] == pytest.approx(10.0, abs=1e-9)
    with pytest.raises(InputError):
        pedal_activity(t, acc[:-1])
    assert "reversals/min (gap 5 % of travel)" in format_pedal_activity(activity)


def test_simulate_report_has_the_pedal_activity(fmu_path):
    cycle = load_cycle("ece15")
    result = simulate_cycle(cycle, "paper", fmu_path=fmu_path, step_s=0.05)
    assert "a_ff" in result.inputs
    report = assess_simulation(result, "paper")
    activity = report["pedal_activity"]
    assert set(activity) >= {"full_load_s", "full_load_pct", "reversals_per_min", "pedal_rate_p95_per_s"}
    assert activity["full_load_s"] == 0.0 and 0.0 < activity["reversals_per_min"] < 20.0
    assert activity["pedal_rate_p95_per_s"] <= 4.0 + 1e-9  # never faster than the pedal can move
    assert "pedals: full load" in format_simulation_report(report)


def test_the_robot_driver_is_calmer_than_the_unsmoothed_driver_on_a_us06_stretch(fmu_path):
    us06 = load_cycle("us06")
    stretch = Cycle("us06_cruise", us06.speed_mps[150:231], us06.dt_s)
    unsmoothed = {"pedal_tau_s": 0.0, "pedal_rate_max_per_s": 1e6}
    runs = {"robot": simulate_cycle(stretch, "weak30kw", fmu_path=fmu_path),
            "unsmoothed": simulate_cycle(stretch, "weak30kw", fmu_path=fmu_path, parameters=unsmoothed,
                                         preview_s=0.0, smoothing_s=0.0)}
    reports = {k: assess_simulation(r, "weak30kw") for k, r in runs.items()}
    calm, busy = reports["robot"]["pedal_activity"], reports["unsmoothed"]["pedal_activity"]
    assert calm["full_load_s"] < busy["full_load_s"]
    assert calm["reversals_per_min"] <= busy["reversals_per_min"]
    assert reports["robot"]["j2951"]["rmsse_kmh"] <= 1.1 * reports["unsmoothed"]["j2951"]["rmsse_kmh"]
