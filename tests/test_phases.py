"""Phases of a cycle: the shipped phase columns against the standards, the boundary convention, phase
sums that add up to the whole, and the per-phase reports of measures and drive quality."""

import json

import numpy as np
import pytest

from dynotools.cycle import Cycle, concatenate, format_cycle_csv, load_cycle, parse_cycle_text, resample
from dynotools.drivequality import assess, format_assessment
from dynotools.errors import CycleFileError
from dynotools.measures import compute_measures, phase_measures
from dynotools.vehicle import load_vehicle

#: phase name -> (first, last sample) of the shipped cycles (cycles/PROVENANCE.md, "Phases")
WLTC4 = [("low", 0, 589), ("medium", 590, 1022), ("high", 1023, 1477), ("extra_high", 1478, 1800)]
SHIPPED_PHASES = {
    "wltc_class3b": WLTC4, "wltc_class3a": WLTC4, "wltc_class2": WLTC4,
    "wltc_class1": [("low", 0, 589), ("medium", 590, 1022), ("low 2", 1023, 1611)],
    "ftp75": [("bag1", 0, 505), ("bag2", 506, 1369), ("bag3", 1370, 1874)],
    "udds": [("bag1", 0, 505), ("bag2", 506, 1369)],
    "la92": [("phase1", 0, 300), ("phase2", 301, 1435)],
    "nedc": [("udc1", 0, 195), ("udc2", 196, 390), ("udc3", 391, 585), ("udc4", 586, 780), ("eudc", 781, 1180)],
    "nedc_1220": [("idle", 0, 40), ("udc1", 41, 235), ("udc2", 236, 430), ("udc3", 431, 625), ("udc4", 626, 820),
                  ("eudc", 821, 1219)],
    "us06": [("city", 0, 130), ("highway", 131, 495), ("city 2", 496, 600)],
    "cadc": [("urban", 0, 993), ("rural", 994, 2075), ("motorway", 2076, 3143)],
    "udds_hill_route": [("bag1", 0, 505), ("bag2", 506, 1369)],
}
NO_PHASES = ["artemis_motorway_130", "artemis_motorway_150", "artemis_rural", "artemis_urban", "ece15", "eudc",
             "eudc_hill", "hwfet", "nycc", "sc03"]


@pytest.fixture(scope="module")
def paper():
    return load_vehicle("paper")


@pytest.mark.parametrize("name", sorted(SHIPPED_PHASES))
def test_shipped_phases(name):
    cycle = load_cycle(name)
    assert [tuple(p) for p in cycle.phases] == SHIPPED_PHASES[name]
    # every boundary of a shipped cycle lies at standstill
    for p in cycle.phases:
        assert cycle.speed_mps[p.last] == 0.0


@pytest.mark.parametrize("name", NO_PHASES)
def test_cycles_without_standard_phases_have_none(name):
    assert load_cycle(name).phases == []


def test_wltc_class3b_phases_against_gtr15(paper):
    """GTR 15 Annex 1: class 3b phase durations 589, 433, 455, 323 s, distances 3095, 4756, 7162, 8254 m;
    JRC's checksums of the GTR tables: sum of the 1 Hz speeds per phase 11140.3 / 17121.2 / 25782.2 / 29714.9."""
    cycle = load_cycle("wltc_class3b")
    by = phase_measures(cycle, paper)
    assert [round(m.duration_s) for m in by.values()] == [589, 433, 455, 323]
    np.testing.assert_allclose([m.distance_m for m in by.values()], [3095, 4756, 7162, 8254], atol=1.0)
    sums = [round(float(cycle.speed_kmh[p.first:p.last + 1].sum()), 1) for p in cycle.phases]
    assert sums == [11140.3, 17121.2, 25782.2, 29714.9]


def test_ftp75_bag3_repeats_bag1():
    ftp = load_cycle("ftp75")
    bag1, bag2, bag3 = ftp.phases
    assert (bag1.last - bag1.first, bag2.last - bag2.first + 1, bag3.last - bag3.first + 1) == (505, 864, 505)
    # the interval into sample 1370 is bag 3's first second, as the interval into sample 1 is bag 1's
    np.testing.assert_array_equal(ftp.speed_mps[bag3.first - 1:bag3.last + 1], ftp.speed_mps[:bag1.last + 1])


def test_nedc_1220_leading_idle_is_a_phase(paper):
    cycle = load_cycle("nedc_1220")
    idle = phase_measures(cycle, paper)["idle"]
    assert idle.duration_s == 40.0 and idle.distance_m == 0.0 and idle.share_idle == 1.0
    assert idle.alpha is None and idle.mtf_n is None and idle.rpa_mps2 is None


@pytest.mark.parametrize("name", ["wltc_class3b", "wltc_class1", "ftp75", "nedc_1220", "us06", "cadc",
                                  "udds_hill_route"])
@pytest.mark.parametrize("vehicle_name", ["paper", "suv_roadload"])
def test_phase_sums_add_up_to_the_whole(name, vehicle_name):
    vehicle = load_vehicle(vehicle_name)
    cycle = load_cycle(name)
    whole = compute_measures(cycle, vehicle)
    by = list(phase_measures(cycle, vehicle).values())
    total = lambda f: sum(f(m) for m in by)  # noqa: E731
    assert total(lambda m: m.duration_s) == pytest.approx(whole.duration_s, rel=1e-12)
    assert total(lambda m: m.distance_m) == pytest.approx(whole.distance_m, rel=1e-12)
    assert total(lambda m: m.traction_distance_m) == pytest.approx(whole.traction_distance_m, rel=1e-12)
    # net tractive energy P_avg t and the braking energy of eq. (15)
    assert total(lambda m: m.p_avg_w * m.duration_s) == pytest.approx(whole.p_avg_w * whole.duration_s, rel=1e-9)
    assert total(lambda m: m.e_recup_j) == pytest.approx(whole.e_recup_j, rel=1e-12)
    assert max(m.p_max_w for m in by) == whole.p_max_w
    assert total(lambda m: m.stops) == whole.stops
    assert total(lambda m: m.samples) == whole.samples
    # alpha, beta, gamma, delta are ratios over sum v dt: weighted by each phase's sum they add up
    x = [float(cycle.speed_mps[p.first:p.last + 1].sum()) * cycle.dt_s for p in cycle.phases]
    x_tot = float(cycle.speed_mps.sum()) * cycle.dt_s
    for key in ("alpha", "beta", "gamma", "delta", "mtf_n"):
        weighted = sum((getattr(m, key) or 0.0) * xi for m, xi in zip(by, x))
        assert weighted == pytest.approx(getattr(whole, key) * x_tot, rel=1e-9, abs=1e-9), key


def test_boundary_sample_ends_its_phase(paper):
    """The interval [k-1, k] belongs to the phase of sample k: a phase ending at sample b holds the
    power of the interval into b, the next phase the interval after it."""
    v = np.array([0.0, 5.0, 10.0, 10.0, 5.0, 0.0])
    labels = ("a", "a", "a", "b", "b", "b")
    cycle = Cycle("x", v, 1.0, phase_labels=labels)
    a, b = phase_measures(cycle, paper).values()
    assert (a.duration_s, b.duration_s) == (2.0, 3.0)
    assert a.distance_m == pytest.approx(2.5 + 7.5) and b.distance_m == pytest.approx(10.0 + 7.5 + 2.5)
    assert a.samples == 3 and b.samples == 3


def test_two_column_files_read_and_write_as_before():
    text = "time_s,speed_kmh\n0,0.000000\n1,3.500000\n2,0.000000\n"
    cycle = parse_cycle_text(text, "x.csv")
    assert cycle.phases == [] and not cycle.has_grade and cycle.phase_labels is None
    assert format_cycle_csv(cycle) == text


def test_phase_column_round_trip_and_user_labels(tmp_path):
    text = "time_s,speed_kmh,phase\n0,0,warm up\n1,10,warm up\n2,0,warm up\n3,20,run\n4,0,run\n"
    cycle = parse_cycle_text(text, "user.csv")
    assert [tuple(p) for p in cycle.phases] == [("warm up", 0, 2), ("run", 3, 4)]
    again = parse_cycle_text(format_cycle_csv(cycle), "again.csv")
    assert again.phase_labels == cycle.phase_labels
    shipped = load_cycle("wltc_class1")
    assert parse_cycle_text(format_cycle_csv(shipped), "w.csv").phase_labels == shipped.phase_labels


def test_resample_and_concatenate_keep_phases():
    ftp = load_cycle("ftp75")
    fine = resample(ftp, 0.1)
    # a time in (t_{k-1}, t_k] takes sample k's phase: 505.0 s ends bag 1, 505.1 s is bag 2
    k = int(round(505.0 / 0.1))
    assert fine.phase_labels[k] == "bag1" and fine.phase_labels[k + 1] == "bag2"
    both = concatenate([load_cycle("ece15"), load_cycle("udds")], "mix")
    assert [p.name for p in both.phases] == ["ece15", "bag1", "bag2"]


@pytest.mark.parametrize("text,line,fault", [
    ("time_s,speed_kmh,phase\n0,0,a\n1,3,\n2,0,b\n", 3, "phase: empty value"),
    ("time_s,speed_kmh,phase\n0,0,a\n1,3\n2,0,b\n", 3, "expected 3 values"),
    ("time_s,speed_kmh,phase,phase\n0,0,a,a\n", 1, "appears twice"),
    ("time_s,speed_kmh,lap\n0,0,1\n", 1, "at least 3"),    # other columns are read past
])
def test_bad_phase_columns(text, line, fault, tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(CycleFileError) as info:
        load_cycle(path)
    assert str(info.value).startswith(f"{path}:{line}: ") and fault in str(info.value)


def test_measures_by_phase_cli(cli):
    done = cli("measures", "wltc_class3b", "hwfet", "--by-phase", "--json")
    assert done.returncode == 0, done.stderr
    wltc, hwfet = json.loads(done.stdout)
    assert list(wltc["phases"]) == ["low", "medium", "high", "extra_high"]
    assert hwfet["phases"] == {}
    assert sum(p["distance_m"] for p in wltc["phases"].values()) == pytest.approx(wltc["distance_m"])
    text = cli("measures", "ftp75", "--by-phase")
    assert text.returncode == 0 and "ftp75:bag3" in text.stdout
    # without --by-phase the table and the JSON are today's
    plain = cli("measures", "ftp75", "--json")
    assert "phases" not in json.loads(plain.stdout)[0]


def test_drive_quality_per_phase(paper):
    target = load_cycle("wltc_class3b")
    t = target.time_s
    driven = target.with_speed(np.maximum(target.speed_mps * 1.01 + 0.3 * np.sin(t / 7.0), 0.0), name="drv")
    report = assess(target, driven, paper)
    phases = report["phases"]
    assert list(phases) == ["low", "medium", "high", "extra_high"]
    assert [(p["t_start_s"], p["t_end_s"]) for p in phases.values()] == [(0, 589), (589, 1022), (1022, 1477),
                                                                         (1477, 1800)]
    for key in ("distance_m", "cycle_energy_j", "inertial_work_j", "asc_mps"):
        for side in ("target", "driven"):
            assert sum(p["j2951"][side][key] for p in phases.values()) == pytest.approx(
                report["j2951"][side][key], rel=1e-12)
    assert sum(p["j2951"]["samples"] for p in phases.values()) == report["j2951"]["samples"]
    for rule in ("wltp", "epa"):
        assert sum(p["bands"][rule]["n_excursions"] for p in phases.values()) == report["bands"][rule]["n_excursions"]
    # a slow extra high phase: its own ratings and excursions show it, the others stay clean
    v = target.speed_mps.copy()
    xh = target.phases[-1]
    v[xh.first:xh.last + 1] *= 0.9
    slow = assess(target, target.with_speed(v, name="slow"), paper)
    assert slow["phases"]["extra_high"]["bands"]["wltp"]["n_not_allowed"] > 0
    assert not slow["phases"]["extra_high"]["verdict"]["feasible"]
    assert slow["phases"]["low"]["verdict"]["feasible"] and slow["phases"]["low"]["j2951"]["rmsse_kmh"] == 0.0
    assert "by phase" in format_assessment(slow) and "extra_high" in format_assessment(slow)
