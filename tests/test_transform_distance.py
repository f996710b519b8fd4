"""Distance-based cycles (speed against distance, with stops) to time and back, and transformations that
hold the distance."""

import json

import numpy as np
import pytest

from cli_runner import run_cli
from dynotools.cycle import builtin_cycle_path, load_cycle, parse_cycle_text
from dynotools.distance_cycle import (cumulative_distance_m, format_distance_csv, save_distance_cycle,
                                      time_to_distance)
from dynotools.errors import CycleFileError

#: a bus line: a start from a stop, two more stops, a climb and a descent
ROUTE = """# distance-based cycle
distance_m,speed_kmh,grade_pct,stop_s
0,0,0,10
40,20,0,0
150,40,2,0
500,40,2,0
600,0,-1,25
700,30,-1,0
1100,50,0,0
1250,0,0,15
"""
ROUTE_D = np.array([0, 40, 150, 500, 600, 700, 1100, 1250.0])
ROUTE_V = np.array([0, 20, 40, 40, 0, 30, 50, 0.0])


def trapezoid_km(path):
    """Distance of a time-based cycle file, km, from its two columns alone."""
    rows = [line.split(",") for line in open(path, encoding="utf-8").read().splitlines()[1:] if line]
    t = np.array([float(r[0]) for r in rows])
    v = np.array([float(r[1]) for r in rows]) / 3.6
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t))) / 1000.0


def test_route_to_time_and_back_to_distance(tmp_path):
    path = tmp_path / "bus.csv"
    path.write_text(ROUTE)
    cycle = load_cycle(path, 0.1)  # the loader recognises the header and converts on a 0.1 s step
    assert cycle.dt_s == 0.1 and cycle.has_grade
    back = time_to_distance(cycle)
    assert back.length_m == pytest.approx(1250.0, rel=1e-3)
    # the speed at each of the route's distances, and the stops where the route has them
    assert np.allclose(np.interp(ROUTE_D, back.distance_m, back.speed_mps * 3.6), ROUTE_V, atol=0.05)
    stops = back.stop_s > 0
    assert np.allclose(back.distance_m[stops], [0.0, 600.0, 1250.0], atol=0.5)
    assert np.allclose(back.stop_s[stops], [10.0, 25.0, 15.0], atol=2 * cycle.dt_s)
    # the grade stays attached to distance: 2 % on 150..500 m, -1 % on 600..700 m
    grade_at = np.interp([300.0, 650.0, 900.0], back.distance_m, back.grade * 100)
    assert np.allclose(grade_at, [2.0, -1.0, 0.0])
    # driven at constant acceleration between rows: 0 -> 20 km/h over 40 m takes 2 * 40 / (20/3.6) s
    t_40 = np.interp(40.0, cumulative_distance_m(cycle.speed_mps, cycle.dt_s), cycle.time_s)
    assert t_40 == pytest.approx(10.0 + 2 * 40 / (20 / 3.6), abs=0.01)


def test_time_to_distance_to_time_is_the_same_cycle(tmp_path):
    ftp = load_cycle("ece15")
    out = tmp_path / "ece15_by_distance.csv"
    save_distance_cycle(ftp, out)
    assert out.read_text().splitlines()[0] == "distance_m,speed_kmh,stop_s"
    back = load_cycle(out)
    assert back.n == ftp.n and back.dt_s == 1.0
    assert np.max(np.abs(back.speed_kmh - ftp.speed_kmh)) < 1e-6
    graded = load_cycle("udds_hill_route")
    again = parse_cycle_text(format_distance_csv(graded), "udds_by_distance.csv")
    assert np.max(np.abs(again.speed_kmh - graded.speed_kmh)) < 1e-5
    moving = graded.speed_mps[1:] > 0  # a stop row keeps the grade of the interval into the stop
    assert np.allclose(again.grade[1:][moving], graded.grade[1:][moving], atol=1e-8)


def test_every_command_takes_a_distance_based_cycle(tmp_path):
    path = tmp_path / "bus.csv"
    path.write_text(ROUTE)
    proc = run_cli("measures", path, "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)[0]["distance_m"] == pytest.approx(1250.0, rel=1e-4)


@pytest.mark.parametrize("rows, line, fault", [
    ("0,0,0\n100,0,0\n", 3, "cannot be driven at speed 0"),
    ("0,0,10\n100,30,5\n", 3, "a stop needs speed 0"),
    ("0,0,0\n100,30,0\n90,20,0\n", 4, "does not increase"),
])
def test_distance_file_faults_name_the_line(rows, line, fault):
    with pytest.raises(CycleFileError, match=fault) as err:
        parse_cycle_text("distance_m,speed_kmh,stop_s\n" + rows, "bad.csv")
    assert err.value.line == line


def test_keep_distance_holds_the_source_distance(tmp_path):
    out = tmp_path / "nedc_as_ftp.csv"
    free = run_cli("transform", "nedc_1220", "--like", "ftp75", "-o", tmp_path / "free.csv", "-q")
    assert free.returncode == 0, free.stderr
    source_km = trapezoid_km(builtin_cycle_path("nedc_1220"))
    assert abs(trapezoid_km(tmp_path / "free.csv") / source_km - 1) > 0.03  # left free it drifts
    proc = run_cli("transform", "nedc_1220", "--like", "ftp75", "--keep-distance", "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert abs(trapezoid_km(out) / source_km - 1) <= 1e-3
    assert "distance held:" in proc.stdout and "distance_m_deviation ok" in proc.stdout
    report = json.loads(run_cli("transform", "nedc_1220", "--like", "ftp75", "--keep-distance", "-o", out,
                                "--json").stdout)
    assert report["targets"]["distance_m"] == pytest.approx(source_km * 1000, rel=1e-9)
    assert report["measures"]["achieved"]["distance_m"] == pytest.approx(source_km * 1000, rel=1e-6)


def test_distance_target_and_infeasible_distance(tmp_path):
    out = tmp_path / "ece15_900m.csv"
    proc = run_cli("transform", "ece15", "--distance-km", "0.9", "-o", out, "--json")
    assert proc.returncode == 0, proc.stderr
    assert trapezoid_km(out) == pytest.approx(0.9, rel=1e-6)
    bad = tmp_path / "ece15_2km.csv"
    proc = run_cli("transform", "ece15", "--distance-km", "2", "-o", bad)
    assert proc.returncode == 3
    assert "infeasible requirement: distance = 2 km" in proc.stderr and not bad.exists()
    proc = run_cli("transform", "ece15", "--distance-km", "1", "--keep-distance", "-o", bad)
    assert proc.returncode == 2 and "--keep-distance" in proc.stderr
