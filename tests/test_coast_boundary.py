"""Coast samples of a transformed cycle lie on their coasting speed (eq. 19) to within the file's
rounding, so that an independent checker with a tight coast tolerance agrees with the report."""

import json
import math

import numpy as np

from cli_runner import run_cli
from dynotools.cycle import Cycle
from dynotools.vehicle import load_vehicle

#: the independent checker's coast tolerance, m/s
CHECK_TOL_MPS = 1e-6


def independent_abg(path, vehicle):
    """alpha, beta, gamma of the cycle file at ``path`` with modes decided at +-1e-6 m/s, written from
    the paper's equations (10)-(12) and (19) without dynotools' measures code."""
    text = open(path, encoding="utf-8").read().splitlines()
    assert text[0].split(",")[:2] == ["time_s", "speed_kmh"]
    rows = [line.split(",") for line in text[1:] if line.strip()]
    t = np.array([float(r[0]) for r in rows])
    v = np.array([float(r[1]) for r in rows]) / 3.6
    dt = float(t[1] - t[0])
    m, f0, f2 = vehicle.mass_kg, vehicle.f0_n, vehicle.f2_n_per_mps2
    assert vehicle.f1_n_per_mps == 0.0
    k1, k2 = math.sqrt(f2 / m), math.sqrt(f0 / m)
    v_prev = np.concatenate(([v[0]], v[:-1]))
    arg = np.arctan(k1 / k2 * v_prev) - k1 * k2 * dt
    v_coast = np.where(arg > 0, k2 / k1 * np.tan(np.maximum(arg, 0.0)), 0.0)        # (19)
    diff = v - v_coast
    traction = (v > 0) & (diff > CHECK_TOL_MPS)
    coast = (v > 0) & (np.abs(diff) <= CHECK_TOL_MPS)
    x_tot = v.sum() * dt
    alpha = (v[traction] ** 3).sum() * dt / x_tot                                     # (10)
    beta = v[traction].sum() * dt / x_tot                                             # (11)
    gamma = 0.5 * (v[traction] ** 2 - v_prev[traction] ** 2).sum() / x_tot           # (12)
    return alpha, beta, gamma, int(coast.sum()), diff[coast]


def test_wltc_as_nedc_coast_samples_agree_with_a_strict_checker(tmp_path):
    out, report_path = tmp_path / "wltc_as_nedc.csv", tmp_path / "report.json"
    proc = run_cli("transform", "wltc_class3b", "--like", "nedc_1220", "-o", out, "--report", report_path, "-q")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(report_path.read_text())
    paper = load_vehicle("paper")
    alpha, beta, gamma, n_coast, offsets = independent_abg(out, paper)
    assert report["modes"]["coast"] >= 2  # the case has coast samples to get right
    assert n_coast == report["modes"]["coast"]
    assert np.all(np.abs(offsets) <= 3e-7)  # within the rounding of v_k and v_{k-1}
    check = report["checks"]["coast_on_boundary"]
    assert check["pass"] and check["worst"] <= 1e-6
    achieved = report["measures"]["achieved"]
    for key, value in (("alpha", alpha), ("beta", beta), ("gamma", gamma)):
        assert abs(value - achieved[key]) <= 1e-6 * abs(achieved[key]), key
        assert abs(value - report["targets"][key]) <= 1e-6 * abs(report["targets"][key]), key


def test_coast_run_rolls_on_eq19():
    """A run of coast samples of a transformed cycle rolls freely from its first sample: each sample is
    the coasting speed of the one before it."""
    from dynotools.measures import COAST, coast_speed_mps, compute_measures, operating_modes
    from dynotools.transform import transform

    paper = load_vehicle("paper")
    v = [0.0, 0.0]
    while v[-1] < 60 / 3.6:
        v.append(v[-1] + 1.0)
    for _ in range(12):
        v.append(float(coast_speed_mps(v[-1], 1.0, paper)))
    while v[-1] > 1.0:
        v.append(v[-1] - 1.0)
    v += [0.0, 0.0]
    cycle = Cycle("coast_run", np.asarray(v), 1.0)
    target = 1.03 * compute_measures(cycle, paper).alpha
    result = transform(cycle, paper, alpha=target)
    w = result.cycle.speed_mps
    coast = result.modes == COAST
    assert coast.sum() == 12
    offsets = (w - coast_speed_mps(np.concatenate(([w[0]], w[:-1])), 1.0, paper))[coast]
    assert np.max(np.abs(offsets)) <= 3e-7
    assert np.array_equal(operating_modes(w, 1.0, paper, coast_tolerance_mps=CHECK_TOL_MPS), result.modes)
