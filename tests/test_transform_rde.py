"""RDE trip dynamics as transformation targets: v*a_pos[95] and RPA bounds per speed bin and valid RDE
dynamics, checked from the written file with the code of `measures` and by hand from the file's speeds."""

import json

import casadi as ca
import numpy as np
import pytest

from cli_runner import run_cli
from dynotools import rde
from dynotools.cycle import load_cycle
from dynotools.errors import InputError, TransformError
from dynotools.measures import operating_modes
from dynotools.transform import transform
from dynotools.transform.model import build_model, nlp_functions
from dynotools.transform.problem import build_problem
from dynotools.transform.rde_targets import rde_request, unbounded_count
from dynotools.vehicle import load_vehicle


@pytest.fixture(scope="module")
def paper():
    return load_vehicle("paper")


def by_hand(speed_kmh):
    """Urban v*a_pos[95] and RPA of a 1 Hz trace in km/h, with the regulation's own km/h formulas
    (a_i = (v_i+1 - v_i-1) / (2 x 3.6), v*a_i = v_i a_i / 3.6, d_i = v_i / 3.6), not rde.py's."""
    v = np.asarray(speed_kmh, dtype=float)
    a = np.full(v.size, np.nan)
    a[1:-1] = (v[2:] - v[:-2]) / (2 * 3.6)
    urban = v <= 60.0
    pos = urban & (a > 0.1)
    va = np.sort(v[pos] * a[pos] / 3.6)
    rank = 0.95 * va.size            # 1-based rank j/M = 0.95, interpolated
    j = int(np.floor(rank))
    va95 = va[j - 1] + (rank - j) * (va[j] - va[j - 1]) if rank > j else va[j - 1]
    rpa = np.sum(v[pos] * a[pos] / 3.6) / np.sum(v[urban] / 3.6)
    return va95, rpa, float(np.mean(v[urban]))


def measures_json(spec):
    """`dynotools measures SPEC --json` of one cycle (its one record)."""
    proc = run_cli("measures", spec, "--json")
    assert proc.returncode == 0, proc.stderr
    records = json.loads(proc.stdout)
    assert len(records) == 1
    return records[0]


def read_speeds_kmh(path):
    rows = path.read_text().splitlines()
    assert rows[0].startswith("time_s,speed_kmh")
    return np.array([float(line.split(",")[1]) for line in rows[1:]])


def test_the_unbounded_count_is_the_most_samples_above_the_bound_the_percentile_allows():
    rng = np.random.default_rng(3)
    for m in range(1, 260):
        k = unbounded_count(m)
        below = rng.uniform(0.0, 1.0, m)           # bound L = 1
        at_most = below.copy()
        at_most[:k] = 50.0                         # K samples far above the bound
        assert rde.percentile_95(at_most) <= 1.0, m
        one_more = below.copy()
        one_more[:k + 1] = 50.0                    # and one more: the percentile moves above it
        assert rde.percentile_95(one_more) > 1.0, m


def test_ece15_made_rde_valid_checked_from_the_file(tmp_path):
    """ECE-15's urban RPA (0.1426 m/s^2) is below the RDE limit at its mean speed: the transform to valid
    RDE dynamics raises it while modes, a_max and alpha, beta, gamma stay; read back from the CSV."""
    out, report = tmp_path / "ece15_rde.csv", tmp_path / "report.json"
    source = measures_json("ece15")
    assert source["rde"]["urban"]["rpa_ok"] is False
    proc = run_cli("transform", "ece15", "--rde-dynamics", "valid", "-o", out, "--report", report, "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert json.loads(report.read_text())["rde"] == result["rde"]
    measured = measures_json(out)
    urban = measured["rde"]["urban"]
    assert urban["va_pos95_ok"] and urban["rpa_ok"]
    assert result["rde"] == measured["rde"]                     # the same code as `measures`, same keys
    assert set(result["rde"]["urban"]) == set(source["rde"]["urban"])
    va95, rpa, mean_kmh = by_hand(read_speeds_kmh(out))
    assert va95 == pytest.approx(urban["va_pos95_m2ps3"], rel=1e-9)
    assert rpa == pytest.approx(urban["rpa_mps2"], rel=1e-9)
    assert rpa >= -0.0016 * mean_kmh + 0.1755                  # Appendix 7a's RPA limit, v_k <= 94.05 km/h
    assert va95 <= 0.136 * mean_kmh + 14.44                     # and v*a_pos[95]'s, v_k <= 74.6 km/h
    assert rpa > source["rde"]["urban"]["rpa_mps2"]
    assert all(c["pass"] for c in result["checks"].values())
    for key in ("alpha", "beta", "gamma"):
        assert measured[key] == pytest.approx(source[key], rel=1e-6)
    assert "RDE urban: v*a_pos[95]" in run_cli("transform", "ece15", "--rde-dynamics", "valid",
                                               "-o", tmp_path / "again.csv").stdout


def test_us06_bounded_by_its_95th_percentile_not_by_its_largest_value(paper):
    """US06 is far outside RDE's v*a_pos[95] limits in town and on rural roads (30.9 and 33.0 m^2/s^3);
    made valid, a few samples per bin (at most K) stay above the limit: a percentile bound, not a max."""
    us06 = load_cycle("us06")
    result = transform(us06, paper, rde_valid=True)
    v = result.cycle.speed_mps
    after = rde.trip_dynamics(v, 1.0)
    assert all(after[name].va_pos95_ok and after[name].rpa_ok for name in rde.BINS)
    assert not rde.trip_dynamics(us06.speed_mps, 1.0)["urban"].va_pos95_ok
    assert np.array_equal(rde.bin_index(v), rde.bin_index(us06.speed_mps))
    a = rde.central_acceleration_mps2(v, 1.0)
    for name, k in (("urban", 0), ("rural", 1)):
        pos = (rde.bin_index(v) == k) & (a > rde.A_POS_MIN_MPS2)
        target = result.report["rde_targets"][name]
        above = int(np.sum(v[pos] * a[pos] > target["va_pos95_max_m2ps3"]))
        assert 0 < above <= unbounded_count(int(pos.sum())), name
    assert np.array_equal(operating_modes(v, 1.0, paper), operating_modes(us06.speed_mps, 1.0, paper))


def test_wltc_class3b_with_a_binding_v_a_bound_and_valid_dynamics(tmp_path):
    out = tmp_path / "w3b.csv"
    proc = run_cli("transform", "wltc_class3b", "--rde-dynamics", "valid", "--va-pos95-max", "urban=9",
                   "--va-pos95-max", "motorway=12", "--rpa-min", "rural=0.12", "-o", out, "--json")
    assert proc.returncode == 0, proc.stderr
    measured = measures_json(out)["rde"]
    assert 8.99 < measured["urban"]["va_pos95_m2ps3"] <= 9.0          # 11.23 in the source: it binds
    assert 11.99 < measured["motorway"]["va_pos95_m2ps3"] <= 12.0     # 13.86 in the source
    assert measured["rural"]["rpa_mps2"] >= 0.12                       # 0.1146 in the source
    assert all(measured[b]["va_pos95_ok"] and measured[b]["rpa_ok"] for b in rde.BINS)
    assert json.loads(proc.stdout)["checks"]["rde_bins_kept"]["pass"]


def test_an_rpa_out_of_reach_exits_3_naming_it_and_writes_nothing(tmp_path):
    out = tmp_path / "never.csv"
    proc = run_cli("transform", "ece15", "--rpa-min", "urban=0.6", "-o", out)
    assert proc.returncode == 3
    assert "RPA >= 0.6 m/s^2 in the urban bin" in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("args, match", [
    (["--va-pos95-max", "suburb=3"], "--va-pos95-max suburb=3: expected BIN=VALUE"),
    (["--rpa-min", "urban"], "--rpa-min urban: expected BIN=VALUE"),
    (["--rpa-min", "urban=0.1", "--rpa-min", "urban=0.2"], "given twice"),
    (["--va-pos95-max", "rural=10"], "no rural samples"),
    (["--va-pos95-max", "urban=-1"], "v*a_pos[95] bound of the urban bin must be in"),
])
def test_bad_rde_options_exit_2(tmp_path, args, match):
    proc = run_cli("transform", "ece15", *args, "-o", tmp_path / "x.csv")
    assert proc.returncode == 2, proc.stderr
    assert match in proc.stderr and "Traceback" not in proc.stderr


def test_fixed_samples_above_the_bound_are_refused_before_solving(paper):
    """FTP-75's first 300 s kept: 41 of its urban accelerating samples have v*a above 3 m^2/s^3, and of
    its 561 at most 28 may (K = 561 - ceil(0.95 x 561))."""
    ftp = load_cycle("ftp75")
    with pytest.raises(TransformError, match=r"v\*a_pos\[95\] <= 3 m\^2/s\^3 in the urban bin cannot be met: "
                                             r"41 fixed .* at most 28"):
        build_problem(ftp, paper, keep=[(0, 300)], rde=rde_request({"urban": 3.0}))
    build_problem(ftp, paper, keep=[(0, 300)], rde=rde_request({"urban": 5.0}))  # fewer than 28: T takes them
    with pytest.raises(InputError, match="unknown speed bin"):
        rde_request(rpa_min_mps2={"city": 0.1})


def test_rde_rows_have_exact_derivatives(paper):
    cycle = load_cycle("ece15")
    problem = build_problem(cycle, paper, keep=[(0, 20)],
                            rde=rde_request({"urban": 5.0}, {"urban": 0.2}, valid=True))
    model = build_model(problem)
    names = {b.name for b in model.blocks}
    assert {"rde_accelerating", "rde_va_urban", "rde_rpa_urban", "rde_mean_speed_urban"} <= names
    fns = nlp_functions(model)
    g = ca.vertcat(*[b.expr for b in model.blocks])
    x = model.x
    lam_f, lam_g = ca.MX.sym("lf"), ca.MX.sym("lg", g.numel())
    ad_jac = ca.Function("j", [x], [ca.jacobian(g, x)])
    ad_hess = ca.Function("h", [x, lam_f, lam_g], [ca.hessian(lam_f * model.objective + ca.dot(lam_g, g), x)[0]])
    rng = np.random.default_rng(11)
    x0 = problem.v_start[problem.free_index] * (1 + 0.2 * rng.random(x.numel())) + 0.5
    lg = rng.standard_normal(g.numel())
    _, jac = fns["jac_g"](x0, [])
    assert np.allclose(np.array(ca.densify(jac)), np.array(ca.densify(ad_jac(x0))), rtol=1e-9, atol=1e-12)
    hess = np.array(ca.densify(fns["hess_lag"](x0, [], 0.7, lg)))
    assert np.allclose(hess, np.triu(np.array(ca.densify(ad_hess(x0, 0.7, lg)))), rtol=1e-9, atol=1e-9)
