"""Drivable transformations: the NLP bounds the wheel force, power and brake force by the vehicle's
limits, so the driver+vehicle FMU can drive the result."""

import casadi as ca
import numpy as np
import pytest

from cli_runner import run_cli
from dynotools.cycle import load_cycle, with_route_grade
from dynotools.errors import TransformError
from dynotools.fmu.runtime import vehicle_parameters
from dynotools.measures import compute_measures
from dynotools.transform import transform
from dynotools.transform.drivable import drivable_excess
from dynotools.transform.model import build_model, nlp_functions
from dynotools.transform.problem import build_problem
from dynotools.vehicle import load_vehicle


def test_hwfet_as_nedc_for_weak30kw_is_feasible_only_when_drivable(tmp_path):
    plain, drivable = tmp_path / "hwfet_as_nedc.csv", tmp_path / "hwfet_as_nedc_drivable.csv"
    for extra, out in (((), plain), (("--drivable",), drivable)):
        proc = run_cli("transform", "hwfet", "-V", "weak30kw", "--like", "nedc", *extra, "-o", out, "-q")
        assert proc.returncode == 0, proc.stderr
    proc = run_cli("simulate", plain, "-V", "weak30kw", "--check", "-q")
    assert proc.returncode == 4 and "NOT FEASIBLE" in proc.stdout  # the case as it was
    proc = run_cli("simulate", drivable, "-V", "weak30kw", "--check", "-q")
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert "verdict: FEASIBLE" in proc.stdout
    rmsse = float(proc.stdout.split("RMSSE ")[1].split(" km/h")[0])
    assert rmsse < 1.3


def test_drivable_rows_have_exact_derivatives():
    """On a graded cycle with an f1 term, every drivable row's Jacobian and Hessian match CasADi's AD."""
    suv = load_vehicle("suv_roadload")
    assert suv.f1_n_per_mps > 0
    cycle = with_route_grade(load_cycle("ece15"), [0.0, 300.0, 700.0], [0.04, -0.03, 0.01])
    problem = build_problem(cycle, suv, drivable=True, keep=[(0, 15)])
    model = build_model(problem)
    names = [b.name for b in model.blocks]
    assert {"drivable_force", "drivable_power", "drivable_brake"} <= set(names)
    fns = nlp_functions(model)
    g = ca.vertcat(*[b.expr for b in model.blocks])
    x = model.x
    lam_g = ca.MX.sym("lg", g.numel())
    ad_jac = ca.Function("j", [x], [ca.jacobian(g, x)])
    ad_hess = ca.Function("h", [x, lam_g], [ca.hessian(ca.dot(lam_g, g), x)[0]])
    rng = np.random.default_rng(11)
    x0 = problem.v_start[problem.free_index] * (1 + 0.2 * rng.random(x.numel())) + 0.5
    lg = rng.standard_normal(g.numel())
    _, jac = fns["jac_g"](x0, [])
    hess = fns["hess_lag"](x0, [], 0.0, lg)
    assert np.allclose(np.array(ca.densify(jac)), np.array(ca.densify(ad_jac(x0))), rtol=1e-9, atol=1e-12)
    full = np.array(ca.densify(ad_hess(x0, lg)))
    assert np.allclose(np.array(ca.densify(hess)), np.triu(full), rtol=1e-9, atol=1e-9)


def test_drivable_bounds_are_the_fmu_limits_and_hold_in_the_written_cycle():
    weak = load_vehicle("weak30kw")
    eudc = load_cycle("eudc")
    gamma = 1.5 * compute_measures(eudc, weak).gamma
    free = transform(eudc, weak, gamma=gamma)
    assert drivable_excess(free.cycle.speed_mps, 1.0, weak, _limits(weak))["power"][0] > 2.0  # 60 kW
    result = transform(eudc, weak, gamma=gamma, drivable=True)
    limits = result.report["inputs"]["drivable"]
    fmu = vehicle_parameters(weak)
    assert limits["max_power_w"] == fmu["max_power_w"] == 30e3
    assert limits["max_tractive_force_n"] == fmu["max_tractive_force_n"]
    assert limits["max_brake_force_n"] == fmu["max_brake_force_n"]
    assert result.ok, result.failures
    excess = drivable_excess(result.cycle.speed_mps, 1.0, weak, _limits(weak))
    assert all(share <= 0.95 + 1e-6 for share, _ in excess.values())
    assert excess["power"][0] == pytest.approx(0.95, abs=1e-4)  # the power row binds
    assert result.report["checks"]["drivable_power"]["pass"]
    # a vehicle file without limits gets the FMU's derived ones
    paper = load_vehicle("paper").replace(rated_power_w=None, max_tractive_force_n=None, max_brake_force_n=None)
    derived = build_problem(load_cycle("ece15"), paper, drivable=True).drivable
    assert set(derived.derived) == {"max_tractive_force_n", "max_power_w", "max_brake_force_n"}
    for key in ("max_power_w", "max_tractive_force_n", "max_brake_force_n"):
        assert getattr(derived, key) == pytest.approx(vehicle_parameters(paper)[key])


def _limits(vehicle):
    from dynotools.transform.drivable import drivable_limits

    return drivable_limits(vehicle, True)


def test_fixed_samples_beyond_the_limits_are_refused_before_solving():
    weak = load_vehicle("weak30kw")
    # the paper's P1 segment (70 -> 120 km/h at a_max) needs far more than 30 kW
    with pytest.raises(TransformError, match="infeasible requirement: drivable .* the fixed samples"):
        transform("nedc_1220", weak, inserts=[("p1_70_120kmh", 1071)], drivable=True)
