"""`dynotools demo`: transform, FMU check, replay over the virtual bus to the simulated dyno, compare."""

import json

import pytest

from dynotools.runs import read_run


@pytest.mark.slow
def test_demo_runs_the_whole_chain(tmp_path, cli):
    out = tmp_path / "demo.mcap"
    proc = cli("demo", "--speedup", "100", "--out", out, "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["transform"]                                       # the NLP's report
    assert report["simulation"]["verdict"]["feasible"] is True       # checked on the FMU first
    comparison = report["comparison"]
    assert comparison["run"]["outcome"] == "completed"
    assert comparison["run"]["cycle"].startswith("ftp75")
    assert comparison["run"]["cycle_time_reached_s"] == pytest.approx(comparison["run"]["cycle_duration_s"])
    # at speedup 100 the dyno's 50 Hz feedback is one sample per 2 s of cycle time, interpolated between, and
    # the replay shares its process with the simulated dyno: 1.6 to 3.2 km/h on an idle machine here (0.43 at
    # the demo's default speedup 20); tracking at realistic speedups is held to 2 km/h in test_replay.py
    assert comparison["drive_quality"]["j2951"]["rmsse_kmh"] < 5.0
    run = read_run(out)
    assert run.complete and run.summary["outcome"] == "completed"
    assert len(run.setpoints) > 1800 and len(run.feedback) > 500
    assert run.info["options"]["speedup"] == 100.0


def test_demo_help_says_what_it_does(cli):
    proc = cli("demo", "--help")
    assert proc.returncode == 0
    assert "FTP-75" in proc.stdout and "NEDC" in proc.stdout and "virtual" in proc.stdout
