"""``replay --sender bcm`` over vcan0: the kernel's broadcast manager sends the setpoints.

dyno-sim and replay run as two processes on vcan0; a third socket (this test) records every setpoint
frame with its kernel timestamp and checks the stream itself: alive counters strictly in sequence, the
period, checksums, and what happens when the replay is stopped (SIGSTOP) for longer than its table:
the stream must go stale (the same alive counter repeated, then silence), and no frame may ever carry a
target of an earlier cycle time than one already sent with a counter in sequence.
"""

import base64
import json
import signal
import subprocess
import time

import pytest

from test_dyno_over_vcan import (RUN_MODE, SETPOINT, BusListener, checksum_ok, dynotools_command, event_texts,
                                 finish, read_mcap, replay_command, start_dyno_sim)

pytestmark = pytest.mark.socketcan

RATE_HZ = 100.0
COUNTER_MODULO = 16


@pytest.fixture
def listener(channel):
    bus_listener = BusListener(channel)
    yield bus_listener
    bus_listener.close()


def write_cycle(path, speeds_kmh):
    path.write_text("time_s,speed_kmh\n" + "".join(f"{t},{v:g}\n" for t, v in enumerate(speeds_kmh)))
    return path


def ramp_hold_ramp(top_kmh=40.0, ramp_s=8, hold_s=6):
    up = [top_kmh * i / ramp_s for i in range(ramp_s + 1)]
    return [0.0] + up + [top_kmh] * hold_s + up[::-1] + [0.0]


def in_sequence(before, after):
    return after["SP_AliveCounter"] == (before["SP_AliveCounter"] + 1) % COUNTER_MODULO


def assert_no_old_target_in_sequence(on_bus):
    """A frame whose counter follows its predecessor's never carries an earlier cycle time than any frame
    sent before it (a table that wrapped around would)."""
    latest = on_bus[0]["SP_CycleTime"]
    for i, (before, after) in enumerate(zip(on_bus, on_bus[1:])):
        if in_sequence(before, after):
            assert after["SP_CycleTime"] >= latest - 1e-6, "\n".join(
                f"{j}: counter {s['SP_AliveCounter']} mode {s['SP_RunMode']} t {s['t'] - on_bus[0]['t']:.4f} "
                f"cycle {s['SP_CycleTime']:.1f}" for j, s in enumerate(on_bus) if i - 8 <= j <= i + 2)
        latest = max(latest, after["SP_CycleTime"])


def describe_break(on_bus, log_path):
    """The frames around the first counter out of sequence, and the replay's warnings."""
    first = next(i for i, (a, b) in enumerate(zip(on_bus, on_bus[1:])) if not in_sequence(a, b))
    rows = [f"{i}: counter {s['SP_AliveCounter']} mode {s['SP_RunMode']} t {s['t'] - on_bus[0]['t']:.4f} "
            f"cycle {s['SP_CycleTime']:.1f}" for i, s in enumerate(on_bus) if first - 4 <= i <= first + 4]
    topics = read_mcap(log_path)[0]
    return "\n".join(rows + event_texts(topics, min_level=3))


def feedback_gaps(log_path):
    """The longest gaps between the feedback frames the replay logged, and its warnings (a failure's
    context: did the dyno go quiet, or this process?)."""
    topics = read_mcap(log_path)[0]
    times = [m["_log_time"] / 1e9 for m in topics.get("/can/frames", []) if m["direction"] == "rx"]
    gaps = sorted(((b - a, a - times[0]) for a, b in zip(times, times[1:])), reverse=True)[:3]
    return "".join(f"\nrx gap {gap:.3f} s at {at:.3f} s" for gap, at in gaps) + "".join(
        f"\n{text}" for text in event_texts(topics, min_level=2))


def test_bcm_replay_against_dyno_sim(channel, listener, tmp_path):
    speeds = ramp_hold_ramp()
    cycle_path = write_cycle(tmp_path / "short.csv", speeds)
    log_path = tmp_path / "bcm.mcap"
    dyno = start_dyno_sim(channel, listener)
    replay = subprocess.run(replay_command(cycle_path, channel, log_path, "--sender", "bcm"),
                            capture_output=True, text=True, timeout=120)
    dyno_status, dyno_out, dyno_err = finish(dyno)
    time.sleep(0.1)
    listener.close()

    assert replay.returncode == 0, replay.stderr
    assert dyno_status == 0, dyno_err
    summary = json.loads(replay.stdout)
    dyno_summary = json.loads(dyno_out)
    on_bus = all_on_bus = listener.setpoints()
    assert all(checksum_ok(SETPOINT.frame_id, s["raw"]) for s in on_bus)
    # after the last stop frame the stream may end on a stale copy of it (the end of the stream is written
    # with one frame to spare)
    copies_at_end = 0
    while len(on_bus) > 1 and on_bus[-1]["raw"] == on_bus[-2]["raw"]:
        on_bus, copies_at_end = on_bus[:-1], copies_at_end + 1
    assert copies_at_end <= 2
    # the kernel sent every frame once, counters strictly in sequence, no stale copy on a healthy run
    counters = [s["SP_AliveCounter"] for s in on_bus]
    assert counters == [i % COUNTER_MODULO for i in range(len(on_bus))], describe_break(on_bus, log_path)
    assert summary["outcome"] == "completed" and summary["feedback_rejected_total"] == 0
    assert dyno_summary["setpoints_rejected"] == {} and dyno_summary["runs_completed"] == 1
    assert dyno_summary["max_speed_kmh"] == pytest.approx(max(speeds), abs=3.0)
    assert len(on_bus) == summary["frames_sent"]
    assert_no_old_target_in_sequence(on_bus)
    modes = [s["SP_RunMode"] for s in on_bus]
    assert modes[0] == RUN_MODE["standby"] and modes[-1] == RUN_MODE["stop"]
    periods = sorted(b["t"] - a["t"] for a, b in zip(on_bus, on_bus[1:]))
    assert periods[len(periods) // 2] == pytest.approx(1 / RATE_HZ, rel=0.05)
    assert periods[0] > 0.5 / RATE_HZ        # never two frames in one slot

    # the log says what the kernel sent, in order, the stale copies at the end included
    topics, metadata, _ = read_mcap(log_path)
    assert json.loads(metadata["dynotools"]["options"])["sender"] == "bcm"
    tx = [base64.b64decode(f["data"]) for f in topics["/can/frames"] if f["direction"] == "tx"]
    assert tx == [s["raw"] for s in all_on_bus]
    logged = topics["/dyno/setpoint"]
    assert [m["counter"] for m in logged] == [s["SP_AliveCounter"] for s in on_bus]
    # sent_s is the kernel time planned for the frame: within a few ms of when it crossed the bus
    offsets = [(s["t"] - on_bus[0]["t"]) - (m["sent_s"] - logged[0]["sent_s"]) for m, s in zip(logged, on_bus)]
    offsets.sort()
    assert offsets[len(offsets) // 2] == pytest.approx(0.0, abs=0.005)
    assert event_texts(topics, min_level=3) == []

    compare = subprocess.run(dynotools_command("compare", log_path, "--json"), capture_output=True, text=True,
                             timeout=120)
    assert compare.returncode == 0, compare.stderr
    assert "completed" in compare.stdout


def test_bcm_stream_goes_stale_when_the_replay_stalls(channel, listener, tmp_path):
    speeds = ramp_hold_ramp(top_kmh=40.0, ramp_s=10, hold_s=16)
    cycle_path = write_cycle(tmp_path / "long.csv", speeds)
    log_path = tmp_path / "stall.mcap"
    dyno = start_dyno_sim(channel, listener)
    # a generous watchdog: the stall itself must not end the run as "feedback lost"
    replay = subprocess.Popen(replay_command(cycle_path, channel, log_path, "--sender", "bcm",
                                             feedback_timeout_s=5.0),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    def well_into_the_run(frame):
        if frame.arbitration_id != SETPOINT.frame_id:
            return False
        decoded = SETPOINT.decode(bytes(frame.data), decode_choices=False)
        return decoded["SP_RunMode"] == RUN_MODE["run"] and decoded["SP_CycleTime"] > 8.0

    listener.wait_for(well_into_the_run, 60, "run frames")
    replay.send_signal(signal.SIGSTOP)
    stopped_at = time.time()
    time.sleep(1.5)             # longer than the table: 0.5 s of fresh setpoints, 0.05 s of stale copies
    replay.send_signal(signal.SIGCONT)
    status, out, err = finish(replay)
    dyno_status, _, dyno_err = finish(dyno)
    time.sleep(0.1)
    listener.close()
    assert status == 0, err
    summary = json.loads(out)
    assert summary["timing"]["skipped_frames"] > 0          # the silent slots were counted

    on_bus = listener.setpoints()
    assert all(checksum_ok(SETPOINT.frame_id, s["raw"]) for s in on_bus)
    assert_no_old_target_in_sequence(on_bus)
    # the gap: the kernel went on alone, then stopped
    gaps = [(b["t"] - a["t"], i) for i, (a, b) in enumerate(zip(on_bus, on_bus[1:]))]
    gap_s, last_before = max(gaps)
    assert gap_s > 0.4, gaps[-5:]
    assert on_bus[last_before]["t"] >= stopped_at - 0.05     # the stream went on after the stop
    before = on_bus[:last_before + 1]
    # before the silence: the same alive counter repeated (stale copies), after fresh frames in sequence
    tail = [s["SP_AliveCounter"] for s in before[-3:]]
    assert len(set(tail)) == 1, tail
    assert [s["raw"] for s in before[-3:]] == [before[-1]["raw"]] * 3
    fresh = before
    while len(fresh) > 1 and fresh[-1]["raw"] == fresh[-2]["raw"]:
        fresh = fresh[:-1]
    assert [s["SP_AliveCounter"] for s in fresh] == [i % COUNTER_MODULO for i in range(len(fresh))]
    assert len(before) - len(fresh) >= 2          # the stale copies
    # after the silence: the next counter in sequence with a later target, never an older one
    after = on_bus[last_before + 1]
    assert after["SP_AliveCounter"] == (fresh[-1]["SP_AliveCounter"] + 1) % COUNTER_MODULO
    assert after["SP_CycleTime"] >= fresh[-1]["SP_CycleTime"]
    assert on_bus[-1]["SP_RunMode"] == RUN_MODE["stop"]
    assert dyno_status == 0, dyno_err


def test_bcm_procedure_logs_its_soak_as_a_soak(channel, listener, tmp_path):
    """A procedure (drive, soak, drive) sent by the kernel: the soak's standby frames are logged in the
    phase ``soak``, the drives' in ``run``, and the stream stays in sequence across the steps."""
    write_cycle(tmp_path / "short.csv", ramp_hold_ramp(top_kmh=20.0, ramp_s=4, hold_s=2))
    procedure = tmp_path / "procedure.toml"
    procedure.write_text('[[step]]\ndrive = "short.csv"\n\n[[step]]\nname = "key off"\nsoak_s = 4\n'
                         'run_mode = "standby"\n\n[[step]]\ndrive = "short.csv"\n')
    log_path = tmp_path / "bcm_procedure.mcap"
    dyno = start_dyno_sim(channel, listener)
    # a generous watchdog: the test is about the phases logged, and the guest shares a loaded machine
    replay = subprocess.run(replay_command(procedure, channel, log_path, "--sender", "bcm", feedback_timeout_s=3.0),
                            capture_output=True, text=True, timeout=120)
    dyno_status, _dyno_out, dyno_err = finish(dyno)
    listener.close()
    assert replay.returncode == 0, replay.stderr + feedback_gaps(log_path)
    assert dyno_status == 0, dyno_err
    logged = read_mcap(log_path)[0]["/dyno/setpoint"]
    soak = [m for m in logged if m["phase"] == "soak"]
    assert soak and {m["run_mode"] for m in soak} == {RUN_MODE["standby"]}
    assert {m["speed_kmh"] for m in soak} == {0.0}
    phases = [m["phase"] for m in logged]
    first, last = phases.index("soak"), len(phases) - 1 - phases[::-1].index("soak")
    assert set(phases[first:last + 1]) == {"soak"}                       # one soak, unbroken
    assert "run" in phases[:first] and "run" in phases[last + 1:]
