"""The kernel sender's planning, without CAN: ring layout, table sizes, echo matching, and the replay's
forecast against what a replay really sent (the python sender on python-can's virtual bus)."""

import numpy as np
import pytest

from dynotools.can import ReplayOptions, RunMode, load_profile
from dynotools.can.bcm import MAX_NFRAMES, match_echo, ring_table, table_sizes
from dynotools.pipelines.demo import replay_against_sim
from dynotools.can.replay import PlannedSetpoint, StopRequest, ReplayState, _NullRecorder, _Replay
from dynotools.cycle import Cycle
from dynotools.runs import read_run
from dynotools.vehicle import load_vehicle


def test_table_sizes_leave_half_the_ring_unused():
    for rate_hz in (10.0, 50.0, 100.0, 500.0, 1000.0, 5000.0):
        fresh, count = table_sizes(1.0 / rate_hz)
        assert 2 <= fresh < count <= MAX_NFRAMES // 2
    assert table_sizes(0.01) == (50, 55)        # 0.5 s of fresh setpoints, 0.05 s of stale copies at 100 Hz


def kernel_sends(table, position, count):
    """What the broadcast manager sends from ``position`` on: ``count`` frames, the ring wrapping."""
    return [table[(position + i) % len(table)] for i in range(count)]


@pytest.mark.parametrize("anchor, first", [(0, 0), (7, 300), (1000, 1255), (5, 4)])
def test_ring_holds_fresh_frames_at_their_slots_and_copies_elsewhere(anchor, first):
    fresh = [f"slot{first + i}".encode() for i in range(50)]
    table = ring_table(anchor, first, fresh)
    assert len(table) == MAX_NFRAMES
    for i, data in enumerate(fresh):
        assert table[(first + i - anchor) % MAX_NFRAMES] == data
    assert table.count(fresh[-1]) == MAX_NFRAMES - 49


@pytest.mark.parametrize("lag", [0, 1, 3, 49, 120])
def test_a_refresh_that_lands_late_neither_repeats_nor_goes_back(lag):
    """The kernel may be ``lag`` frames further than the replay knew when its write lands: it sends the
    rest of the fresh frames in order, then stale copies, then stops; never an older frame."""
    fresh_count, count = table_sizes(0.01)
    anchor, first = 3, 1000
    fresh = [(first + i).to_bytes(4, "big") for i in range(fresh_count)]
    table = ring_table(anchor, first, fresh)
    sent = kernel_sends(table, (first + lag - anchor) % MAX_NFRAMES, count)
    slots = [int.from_bytes(data, "big") for data in sent]
    expected_fresh = list(range(first + lag, first + fresh_count))
    assert slots[:len(expected_fresh)] == expected_fresh
    assert set(slots[len(expected_fresh):]) <= {first + fresh_count - 1}      # stale copies only


def test_match_echo_follows_the_slots_in_order():
    plan = {10: ("a", b"A"), 11: ("b", b"B"), 12: ("c", b"C")}
    replaced = {11: ("old b", b"b")}
    assert match_echo(b"A", 10, (plan, replaced), b"C", 12) == ("fresh", 10, ("a", b"A"))
    assert match_echo(b"C", 11, (plan, replaced), b"C", 12) == ("fresh", 12, ("c", b"C"))   # an echo lost
    assert match_echo(b"b", 11, (plan, replaced), b"C", 12) == ("fresh", 11, ("old b", b"b"))
    assert match_echo(b"C", 13, (plan, replaced), b"C", 12)[0] == "copy"
    assert match_echo(b"A", 11, (plan, replaced), b"C", 12)[0] == "other"                 # sent twice


def test_ring_table_refuses_more_fresh_frames_than_it_holds():
    with pytest.raises(ValueError):
        ring_table(0, 0, [b"x"] * (MAX_NFRAMES + 1))


def test_forecast_is_what_the_replay_then_sends(tmp_path):
    """From every setpoint of a real run, the forecast of the next ones equals what was sent: through the
    end of the cycle, the ramp-down from above 0 km/h and the stop frames."""
    up = np.linspace(0.0, 40.0, 11)
    cycle = Cycle("ends_at_40", np.concatenate([[0.0, 0.0], up]) / 3.6, 1.0)   # ends above 0: a ramp-down
    log = tmp_path / "run.mcap"
    options = ReplayOptions(rate_hz=100.0, speedup=10.0)
    result, _ = replay_against_sim(cycle, load_vehicle("paper"), log, options=options)
    assert result.outcome == "completed"
    rows = [m for _, m in read_run(log).setpoints]
    assert {r["run_mode"] for r in rows} == {int(m) for m in RunMode}
    replay = _Replay(None, load_profile(), cycle, options, _NullRecorder(), StopRequest(), ReplayState())
    n_run, checked = 0, 0
    for i, row in enumerate(rows):
        n_run += row["run_mode"] == RunMode.RUN
        if row["run_mode"] == RunMode.STANDBY:
            continue                              # standby ends when the dyno answers: not foreseeable
        after = PlannedSetpoint(row["speed_mps"], row["accel_mps2"], row["cycle_time_s"], RunMode(row["run_mode"]),
                                i, n_run, row["phase"])
        actual = rows[i + 1:i + 31]
        predicted = replay.forecast(after, len(actual))
        assert len(predicted) == len(actual)
        for p, a in zip(predicted, actual):
            assert (int(p.mode), p.counter % 16, p.phase) == (a["run_mode"], a["counter"], a["phase"])
            assert p.speed_mps == pytest.approx(a["speed_mps"], abs=1e-12)
            assert p.accel_mps2 == pytest.approx(a["accel_mps2"], abs=1e-12)
            assert p.cycle_time_s == pytest.approx(a["cycle_time_s"], abs=1e-12)
        checked += 1
    assert checked > 100


def test_a_soak_is_forecast_as_a_soak_until_its_mode_changes():
    """A soak sends standby (or stop) frames; its forecast frames are logged in the phase ``soak``, and a
    frame of another mode in that mode's phase."""
    cycle = Cycle("short", np.array([0.0, 5.0, 0.0]) / 3.6, 1.0)
    replay = _Replay(None, load_profile(), cycle, ReplayOptions(), _NullRecorder(), StopRequest(), ReplayState())
    for mode in (RunMode.STANDBY, RunMode.STOP):
        after = PlannedSetpoint(0.0, 0.0, 2.0, mode, 7, 3, "soak")
        assert {p.phase for p in replay.forecast(after, 5)} == {"soak"}
    ramp = PlannedSetpoint(1.0, -1.0, 2.0, RunMode.RAMP_DOWN, 7, 3, "ramp-down")
    phases = [p.phase for p in replay.forecast(ramp, 200)]
    assert phases[0] == "ramp-down" and phases[-1] == "stop"


def test_sender_bcm_on_another_interface_is_a_one_line_error():
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-m", "dynotools", "replay", "nedc", "-i", "virtual", "--sender", "bcm"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "--sender bcm" in lines[0] and "socketcan" in lines[0], run.stderr


def test_sender_bcm_needs_a_socketcan_bus():
    from dynotools.can.replay import ReplayOptions as Options
    from dynotools.errors import InputError

    cycle = Cycle("c", np.array([0.0, 1.0, 0.0]), 1.0)
    with pytest.raises(InputError, match="needs a socketcan bus"):
        _Replay(None, load_profile(), cycle, Options(rate_hz=100.0, sender="bcm"), _NullRecorder(), StopRequest(),
                ReplayState())
    with pytest.raises(InputError, match="sender"):
        Options(sender="kernel").validate()
