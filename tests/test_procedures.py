"""Test procedures: the shipped files against their rules, bad files in one line, and a user's procedure
(two drives of ece15, a soak between) replayed to the simulated dyno (the real FMU) over a python-can
virtual bus, read back from its MCAP log and compared per step."""

import json
import math
import os
import threading

import numpy as np
import pytest

from dynotools.can import ReplayOptions, RunMode, load_profile
from dynotools.can.bus import open_bus
from dynotools.can.dynosim import DynoSim
from dynotools.can.session import make_fmu_model, replay_cycle
from dynotools.cycle import load_cycle
from dynotools.errors import InputError
from dynotools.procedures.sequence import builtin_procedure_names, load_procedure
from dynotools.runs import read_run
from dynotools.runs.compare import compare_run, format_comparison
from dynotools.vehicle import load_vehicle

SPEEDUP = 8.0
SOAK_S = 3.0


def _ece15_segment_csv(path):
    """ece15's first 40 s (idle, the first hill, idle) with a phase column: start 0-11 s, hill to 30 s,
    rest to 40 s."""
    ece = load_cycle("ece15")
    rows = ["time_s,speed_kmh,phase"]
    for k in range(41):
        phase = "start" if k <= 11 else "hill" if k <= 30 else "rest"
        rows.append(f"{k},{ece.speed_kmh[k]:.4f},{phase}")
    path.write_text("\n".join(rows) + "\n")


def _user_procedure(tmp_path):
    _ece15_segment_csv(tmp_path / "ece15_part.csv")
    path = tmp_path / "user.toml"
    path.write_text(f"""
name = "user sequence"
rule = "the lab's own"

[[step]]
name = "first"
drive = "ece15_part.csv"

[[step]]
name = "key off"
soak_s = {SOAK_S}
run_mode = "standby"
min_s = 2.5
max_s = 3.5

[[step]]
name = "second"
drive = "ece15_part.csv"
phases = ["hill"]
""")
    return path


# ------------------------------------------------------------------------------------------ files

def test_shipped_procedures_follow_their_rules():
    assert {"ftp75_lab", "wltp_class3b"} <= set(builtin_procedure_names())
    ftp = load_procedure("ftp75_lab")
    kinds = [s.kind for s in ftp.steps]
    assert kinds == ["drive", "soak", "drive"]
    cold, soak, hot = ftp.steps
    assert cold.phases == ("bag1", "bag2") and cold.duration_s == 1369.0       # bag 2 ends at 1369 s
    assert hot.phases == ("bag3",) and hot.duration_s == 505.0                 # the hot transient: bag 1's 505 s
    # 40 CFR 86.137: 10 minutes, 540-660 s, key off
    assert (soak.duration_s, soak.min_s, soak.max_s, soak.run_mode) == (600.0, 540.0, 660.0, "standby")
    ftp75 = load_cycle("ftp75")
    assert np.array_equal(hot.cycle.speed_mps, ftp75.speed_mps[1369:1875])    # the sample before bag 3 starts it
    assert [p.name for p in ftp.drive_trace().phases] == ["bag1", "bag2", "bag3"]
    assert ftp.drive_trace().n == ftp75.n + 1                                   # bag 3's own first sample
    wltp = load_procedure("wltp_class3b")
    pre, wsoak, test = wltp.steps
    assert pre.cycle_phases == test.cycle_phases == ("low", "medium", "high", "extra_high")
    assert not pre.phases and pre.duration_s == test.duration_s == 1800.0
    assert (wsoak.duration_s, wsoak.min_s, wsoak.max_s) == (6 * 3600.0, 6 * 3600.0, 36 * 3600.0)  # GTR 15: 6-36 h
    assert wltp.as_dict()["duration_s"] == 3600.0 + 6 * 3600.0


def test_procedure_show_lists_the_steps(cli, tmp_path):
    out = cli("procedure", "show", "--json", "ftp75_lab")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert [s["kind"] for s in report["steps"]] == ["drive", "soak", "drive"]
    assert report["drive_s"] == 1874.0 and report["soak_s"] == 600.0
    assert report["steps"][2]["trace_start_s"] == 1370.0 and report["steps"][2]["phases"] == ["bag3"]
    text = cli("procedure", "show", _user_procedure(tmp_path))
    assert text.returncode == 0 and "soak  'key off': 3 s" in text.stdout and "phases hill" in text.stdout
    refused = cli("measures", "ftp75_lab")
    assert refused.returncode == 2 and "a test procedure" in refused.stderr and len(refused.stderr.splitlines()) == 1


BAD = [
    ('[[step]]\ndrive = "ftp75"\nphase = ["bag1"]\n', "step[1].phase: unknown key"),
    ('[[step]]\ndrive = "ftp75"\nphases = ["bag4"]\n', "step[1].phases: 'bag4' is not a phase of cycle 'ftp75'"),
    ('[[step]]\ndrive = "ftp75"\nphases = ["bag1", "bag3"]\n', "step[1].phases: bag1, bag3 are not consecutive"),
    ('[[step]]\ndrive = "ece15"\nphases = ["x"]\n', "(phases: none: the cycle has no phase column)"),
    ('[[step]]\ndrive = "nedc"\n[[step]]\nsoak_s = 700\nmax_s = 660\n', "step[2].soak_s: 700 s is outside"),
    ('[[step]]\ndrive = "nedc"\n[[step]]\nsoak_s = 60\nrun_mode = "run"\n', "step[2].run_mode: 'run' is not"),
    ('[[step]]\ndrive = "nedc"\nsoak_s = 60\n', "step[1]: a step has either drive"),
    ('[[step]]\nsoak_s = 60\n', "step: no drive step"),
    ('[[step]]\ndrive = "no_such_cycle"\n', "step[1].drive: no_such_cycle: no such file"),
    ('[[step]]\ndrive = "nedc"\n[[step]]\nsoak_s = "ten"\n', "step[2].soak_s: expected a finite number"),
    ('name = 3\n[[step]]\ndrive = "nedc"\n', "name: expected a string"),
    ('[[step]\n', "not valid TOML"),
]


@pytest.mark.parametrize("text,expected", BAD)
def test_bad_procedure_files_are_one_line_naming_file_and_key(tmp_path, text, expected):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_procedure(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and expected in message and "\n" not in message


def test_a_part_that_does_not_start_at_standstill_is_refused(tmp_path):
    path = tmp_path / "moving.toml"
    path.write_text('[[step]]\ndrive = "nedc_1220"\nphases = ["eudc"]\n')   # nedc_1220's EUDC follows udc4 at rest
    load_procedure(path)
    (tmp_path / "moving.csv").write_text("time_s,speed_kmh,phase\n0,0,a\n1,10,a\n2,20,b\n3,10,b\n4,0,b\n")
    path.write_text('[[step]]\ndrive = "moving.csv"\nphases = ["b"]\n')
    with pytest.raises(InputError, match=r"step\[1\]\.phases: the part starts at 10\.0 km/h"):
        load_procedure(path)


def test_replay_refuses_a_bad_procedure_before_the_bus(cli, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[[step]]\ndrive = "ftp75"\nphases = ["bag9"]\n')
    out = cli("replay", path, "-i", "virtual", "-c", "nowhere", "--no-progress")
    assert out.returncode == 2 and len(out.stderr.splitlines()) == 1
    assert f"{path}: step[1].phases: 'bag9'" in out.stderr


# ------------------------------------------------------------------------------------------ replay

@pytest.fixture(scope="module")
def procedure_run(tmp_path_factory):
    """The user procedure replayed at SPEEDUP to dyno-sim over a virtual bus: (procedure, result, log)."""
    tmp_path = tmp_path_factory.mktemp("procedure")
    procedure = load_procedure(_user_procedure(tmp_path))
    log = tmp_path / "run.mcap"
    protocol = load_profile()
    model = make_fmu_model(load_vehicle("paper"))
    channel = f"procedure-{os.getpid()}"
    sim_bus, replay_bus = open_bus("virtual", channel), open_bus("virtual", channel)
    sim = DynoSim(sim_bus, protocol, model, speedup=SPEEDUP, once=True)
    thread = threading.Thread(target=sim.run, name="dyno-sim", daemon=True)
    thread.start()
    sim.ready.wait(5.0)
    try:
        result = replay_cycle(replay_bus, protocol, None, ReplayOptions(speedup=SPEEDUP), log_path=log,
                              vehicle_name="paper", procedure=procedure)
    finally:
        sim.stop("replay ended")
        thread.join(10.0)
        replay_bus.shutdown()
        sim_bus.shutdown()
        model.close()
    return procedure, result, log, sim.result


def test_the_soak_sends_setpoint_zero_in_its_run_mode_for_its_scaled_duration(procedure_run):
    procedure, result, log, sim = procedure_run
    assert result.outcome == "completed" and sim.runs_completed == 1 and sim.setpoints_rejected == {}
    rows = [m for _, m in read_run(log).setpoints]
    soak = [i for i, r in enumerate(rows) if r["phase"] == "soak"]
    assert soak == list(range(soak[0], soak[-1] + 1))                             # one soak, contiguous
    assert all(rows[i]["speed_mps"] == 0.0 and rows[i]["accel_mps2"] == 0.0 for i in soak)
    assert all(rows[i]["run_mode"] == RunMode.STANDBY for i in soak)
    # 3 s of procedure time at speedup 8 at 100 Hz: 38 slots; the schedule times the soak, so a slot the
    # loaded host skipped is not sent but still counts
    slots = math.ceil(SOAK_S / SPEEDUP * 100.0)
    assert slots - 8 <= len(soak) <= slots
    span_s = rows[soak[-1] + 1]["scheduled_s"] - rows[soak[0]]["scheduled_s"]
    assert SOAK_S / SPEEDUP - 1e-6 <= span_s <= SOAK_S / SPEEDUP + 0.05
    before, after = rows[soak[0] - 1], rows[soak[-1] + 1]
    assert before["run_mode"] == after["run_mode"] == RunMode.RUN
    assert before["speed_mps"] == 0.0 and after["speed_mps"] == 0.0               # the drives end and start at rest
    second = procedure.steps[2]
    assert after["cycle_time_s"] == second.trace_start_s == 41.0                  # the drive trace's clock
    assert rows[-1]["cycle_time_s"] == pytest.approx(second.trace_end_s)


def test_the_boundaries_are_events_in_the_log(procedure_run):
    procedure, _, log, _ = procedure_run
    run = read_run(log)
    events = [m for _, m in run.procedure_events]
    marks = [(m["event"], m.get("step"), m.get("phase")) for m in events]
    assert marks == [("procedure_start", None, None),
                     ("step_start", 1, None), ("phase_start", 1, "start"), ("phase_start", 1, "hill"),
                     ("phase_start", 1, "rest"), ("step_end", 1, None),
                     ("step_start", 2, None), ("step_end", 2, None),
                     ("step_start", 3, None), ("phase_start", 3, "hill"), ("step_end", 3, None),
                     ("procedure_end", None, None)]
    hill = next(m for m in events if m.get("phase") == "hill")
    assert hill["cycle_time_s"] == pytest.approx(11.0, abs=SPEEDUP / 100.0)       # hill's span starts at 11 s
    soak_end = next(m for m in events if m["event"] == "step_end" and m["step"] == 2)
    assert soak_end["kind"] == "soak" and soak_end["run_mode"] == "standby" and soak_end["outcome"] == "completed"
    assert SOAK_S - 1e-6 <= soak_end["elapsed_s"] <= SOAK_S + 0.4              # whole slots, a few skipped at most
    assert run.info["procedure"]["name"] == "user sequence" and "procedure.toml" in run.attachments
    lines = [e["message"] for _, e in run.events]
    assert "step 2 soak 'key off': starts, 3 s in run mode standby, setpoint 0 km/h" in lines


def test_compare_rates_each_drive_and_times_the_soak(procedure_run):
    procedure, _, log, _ = procedure_run
    report = compare_run(log)
    steps = report["procedure"]["steps"]
    assert [(s["kind"], s["name"], s["outcome"]) for s in steps] == [
        ("drive", "first", "completed"), ("soak", "key off", "completed"), ("drive", "second", "completed")]
    first, soak, second = steps
    assert soak["within_limits"] is True and soak["elapsed_s"] == pytest.approx(SOAK_S, abs=0.1)
    for step, part in ((first, procedure.steps[0]), (second, procedure.steps[2])):
        quality = step["drive_quality"]
        assert quality["target"]["duration_s"] == part.duration_s
        assert quality["j2951"]["rmsse_kmh"] < 1.5 and "feasible" in quality["verdict"]
    assert set(first["drive_quality"]["phases"]) == {"start", "hill", "rest"}    # per phase within the step
    assert "phases" not in second["drive_quality"]                                # one phase: the step whole
    # the drive trace rated whole, its phases the parts' own
    assert list(report["drive_quality"]["phases"]) == ["start", "hill", "rest", "hill 2"]
    hill_whole, hill_first = report["drive_quality"]["phases"]["hill"], first["drive_quality"]["phases"]["hill"]
    assert hill_whole["t_end_s"] - hill_whole["t_start_s"] == hill_first["t_end_s"] - hill_first["t_start_s"]
    text = format_comparison(report)
    assert "step 2 soak 'key off': completed, run mode standby, 3 s planned" in text
    assert "step 3 drive 'second': completed, cycle ece15_part.csv phases hill, 19 s" in text
