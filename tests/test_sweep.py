"""`dynotools sweep`: the same table on a local process pool and on a Dask cluster of 2 workers."""

import csv
import io
import json

import pytest

from cli_runner import run_cli

CYCLES = ["ece15", "udds", "hwfet"]
VEHICLES = ["paper", "suv_roadload"]


def read_table(path):
    return list(csv.DictReader(io.StringIO(path.read_text())))


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        yield cluster
    finally:
        cluster.close()


def test_process_pool_and_dask_give_the_same_table(tmp_path, dask_cluster):
    common = ["sweep", "--cycles", ",".join(CYCLES), "--vehicles", VEHICLES[0], *[x for v in VEHICLES[1:] for x in
              ("--vehicles", v)], "--like", "nedc_1220", "--simulate", "--step-s", "0.02", "--quiet"]
    local = run_cli(*common, "--workers", "2", "-o", tmp_path / "local")
    assert local.returncode == 0, local.stderr
    remote = run_cli(*common, "--dask-scheduler", dask_cluster.scheduler_address, "-o", tmp_path / "dask")
    assert remote.returncode == 0, remote.stderr
    local_text = (tmp_path / "local" / "results.csv").read_text()
    assert local_text == (tmp_path / "dask" / "results.csv").read_text()
    rows = read_table(tmp_path / "local" / "results.csv")
    assert [(r["cycle"], r["vehicle"]) for r in rows] == [(c, v) for c in CYCLES for v in VEHICLES]
    by_pair = {(r["cycle"], r["vehicle"]): r for r in rows}
    # the paper vehicle can make every one of these NEDC-equivalent; the transformed alpha is NEDC's
    for cycle in CYCLES:
        row = by_pair[(cycle, "paper")]
        assert row["status"] == "ok" and row["transform_status"] == "ok", row
        assert float(row["transformed_alpha"]) == pytest.approx(316.914, rel=1e-5)
        assert float(row["max_deviation_pct"]) <= 1e-4
        assert row["feasible"] == "true"
        assert (tmp_path / "local" / f"{cycle}__paper" / "transformed.csv").is_file()
        assert json.loads((tmp_path / "local" / f"{cycle}__paper" / "check.json").read_text())["verdict"]
    # every row either passed all stages or says which stage failed, with its measures still computed
    # (a failing pair is forced in test_failed_item_does_not_stop_the_sweep)
    for row in rows:
        assert row["alpha"]
        if row["status"] != "ok":
            assert row["error"].startswith("transform:") and row["transform_status"] == "failed"


def test_failed_item_does_not_stop_the_sweep(tmp_path):
    bad = tmp_path / "broken.csv"
    bad.write_text("time_s,speed_kmh\n0,0\n1,5\n2,0\n")  # valid file ...
    result = run_cli("sweep", "--cycles", "ece15", "--cycles", str(bad), "--vehicles", "paper", "--like", "nedc_1220",
                     "--workers", "1", "-o", tmp_path / "out", "--quiet")
    assert result.returncode == 0, result.stderr
    rows = read_table(tmp_path / "out" / "results.csv")
    assert rows[0]["status"] == "ok"
    # ... that cannot reach NEDC's alpha in 3 samples: reported, not raised
    assert rows[1]["status"] == "error" and "transform" in rows[1]["error"]


def test_bad_inputs_refused_before_any_work(tmp_path):
    result = run_cli("sweep", "--cycles", "nope", "--vehicles", "paper", "-o", tmp_path / "x")
    assert result.returncode == 2 and "nope" in result.stderr
    assert not (tmp_path / "x").exists()
    result = run_cli("sweep", "--cycles", "ece15", "--vehicles", "paper", "--dask-scheduler",
                     "tcp://127.0.0.1:9", "-o", tmp_path / "y")
    assert result.returncode == 2 and "cannot connect" in result.stderr
    assert not (tmp_path / "y").exists()


def test_drivable_sweep_gives_a_cycle_the_fmu_can_drive(tmp_path):
    """HWFET made NEDC-equivalent for the weak30kw car: without --drivable the FMU check finds it NOT
    FEASIBLE (5.7 km/h RMSSE, tests/test_transform_drivable.py); with it every pair passes."""
    result = run_cli("sweep", "--cycles", "hwfet", "--vehicles", "weak30kw", "--like", "nedc", "--drivable",
                     "--simulate", "-o", tmp_path / "s", "--json", "-q", "--workers", "1")
    assert result.returncode == 0, result.stderr
    (row,) = json.loads(result.stdout)
    assert row["status"] == "ok" and row["feasible"] is True and row["rmsse_kmh"] < 1.0
    report = json.loads((tmp_path / "s" / "hwfet__weak30kw" / "transform.json").read_text())
    assert report["inputs"]["drivable"] is not None
    refused = run_cli("sweep", "--cycles", "hwfet", "--vehicles", "weak30kw", "--drivable", "-o", tmp_path / "t")
    assert refused.returncode == 2 and "--drivable" in refused.stderr and not (tmp_path / "t").exists()
