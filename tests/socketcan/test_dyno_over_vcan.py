"""The whole loop over SocketCAN: ``dynotools dyno-sim`` and ``dynotools replay`` as two processes on vcan0.

Each test also listens on vcan0 with its own python-can socket (a third process on the bus), so what the
MCAP says was sent and received is checked against what really crossed the bus. The checksum is recomputed
here from the DBC's definition (CRC-8 SAE J1850 over the frame id and bytes 1..7), not with dynotools' code.
"""

import base64
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import cantools
import pytest
from mcap.reader import make_reader

pytestmark = pytest.mark.socketcan

REPO = Path(__file__).resolve().parents[2]
DBC = cantools.database.load_file(REPO / "dbc" / "dynotools.dbc")
SETPOINT = DBC.get_message_by_name("DynoSetpoint")
FEEDBACK = DBC.get_message_by_name("DynoFeedback")
RUN_MODE = {"stop": 0, "standby": 1, "run": 2, "ramp-down": 3}
SPEEDUP = 4.0
RATE_HZ = 100.0
RAMP_DECEL_MPS2 = 1.5
PROCESS_TIMEOUT_S = 120
# Generous: three processes share one guest CPU on a possibly busy host, and a stall of a few hundred ms
# must not look like a lost dyno. The feedback-lost test sets its own.
FEEDBACK_TIMEOUT_S = 1.0


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF), bit by bit."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def checksum_ok(frame_id: int, data: bytes) -> bool:
    return data[0] == crc8_j1850(bytes((frame_id & 0xFF, frame_id >> 8)) + data[1:8])


def test_crc8_reference_value():
    assert crc8_j1850(b"123456789") == 0x4B  # AUTOSAR CRC8 SAE J1850 check value


class BusListener:
    """Every frame on the channel, with its kernel timestamp, read on a thread."""

    def __init__(self, channel):
        self.bus = can.Bus(interface="socketcan", channel=channel)
        self.frames = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            frame = self.bus.recv(0.05)
            if frame is not None:
                self.frames.append(frame)

    def wait_for(self, predicate, timeout_s, what):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(predicate(frame) for frame in list(self.frames)):
                return
            time.sleep(0.02)
        raise AssertionError(f"no {what} on the bus within {timeout_s:g} s")

    def close(self):
        self._stop.set()
        self._thread.join(5)
        self.bus.shutdown()

    def setpoints(self):
        return [SETPOINT.decode(bytes(f.data), decode_choices=False) | {"raw": bytes(f.data), "t": f.timestamp}
                for f in self.frames if f.arbitration_id == SETPOINT.frame_id]

    def feedback_frames(self):
        return [bytes(f.data) for f in self.frames if f.arbitration_id == FEEDBACK.frame_id]


@pytest.fixture
def listener(channel):
    bus_listener = BusListener(channel)
    yield bus_listener
    bus_listener.close()


@pytest.fixture
def short_cycle(tmp_path):
    """24 s: idle, 0 -> 40 km/h in 8 s, hold 6 s, 40 -> 0 km/h in 8 s, idle."""
    speeds = [0.0] + [5.0 * i for i in range(9)] + [40.0] * 5 + [40.0 - 5.0 * i for i in range(1, 9)] + [0.0]
    path = tmp_path / "short.csv"
    path.write_text("time_s,speed_kmh\n" + "".join(f"{t},{v:g}\n" for t, v in enumerate(speeds)))
    return path, max(speeds), len(speeds) - 1


def dynotools_command(*args):
    return [sys.executable, "-m", "dynotools", *map(str, args)]


def start_dyno_sim(channel, listener, *fault_options):
    process = subprocess.Popen(
        dynotools_command("dyno-sim", "--interface", "socketcan", "--channel", channel, "--speedup", SPEEDUP,
                          "--once", "--duration-s", 90, "--json", *fault_options),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        listener.wait_for(lambda f: f.arbitration_id == FEEDBACK.frame_id, 60, "feedback from dyno-sim")
    except AssertionError:
        process.kill()
        out, err = process.communicate()
        raise AssertionError(f"dyno-sim did not start: {err[-2000:]}") from None
    return process


def replay_command(cycle_path, channel, log_path, *options, feedback_timeout_s=FEEDBACK_TIMEOUT_S):
    return dynotools_command("replay", cycle_path, "--interface", "socketcan", "--channel", channel,
                             "--speedup", SPEEDUP, "--rate-hz", RATE_HZ, "--ramp-decel", RAMP_DECEL_MPS2,
                             "--feedback-timeout-s", feedback_timeout_s, "--log", log_path, "--json",
                             "--no-progress", "-V", "paper", *options)


def finish(process, timeout_s=PROCESS_TIMEOUT_S):
    try:
        out, err = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        raise AssertionError(f"{process.args[3]} did not exit within {timeout_s} s: {err[-2000:]}") from None
    return process.returncode, out, err


def read_mcap(path):
    """Messages per topic (JSON-decoded, with log_time), metadata and attachments, via the mcap reader."""
    topics, metadata, attachments = {}, {}, {}
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            body = json.loads(message.data)
            body["_log_time"] = message.log_time
            topics.setdefault(channel.topic, []).append(body)
        for record in reader.iter_metadata():
            metadata[record.name] = dict(record.metadata)
        for attachment in reader.iter_attachments():
            attachments[attachment.name] = bytes(attachment.data)
    for messages in topics.values():
        messages.sort(key=lambda m: m["_log_time"])
    return topics, metadata, attachments


def event_texts(topics, min_level=0):
    return [e["message"] for e in topics.get("/events", []) if e["level"] >= min_level]


def assert_one_line_error(stderr, *words):
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    for word in words:
        assert word in lines[0], lines[0]


def assert_ramp_down_then_stop(setpoints, start_index):
    """From ``start_index`` on: ramp-down frames decreasing by a_ramp * speedup / rate, then stop frames at 0."""
    tail = setpoints[start_index:]
    ramp = [s for s in tail if s["run_mode"] == RUN_MODE["ramp-down"]]
    stops = [s for s in tail if s["run_mode"] == RUN_MODE["stop"]]
    assert ramp, "no ramp-down frames"
    assert [s["run_mode"] for s in tail] == [RUN_MODE["ramp-down"]] * len(ramp) + [RUN_MODE["stop"]] * len(stops)
    step_kmh = RAMP_DECEL_MPS2 * SPEEDUP / RATE_HZ * 3.6
    speeds = [s["speed_kmh"] for s in ramp]
    for before, after in zip(speeds, speeds[1:]):
        assert before - after == pytest.approx(step_kmh, abs=0.02) or after == 0.0
    assert speeds[-1] == 0.0
    assert len(stops) >= 1 and all(s["speed_kmh"] == 0.0 for s in stops)


# ----------------------------------------------------------------------------------------------------


def test_replay_against_dyno_sim_two_processes(channel, listener, short_cycle, tmp_path):
    cycle_path, v_max_kmh, duration_s = short_cycle
    log_path = tmp_path / "run.mcap"
    dyno = start_dyno_sim(channel, listener)
    replay = subprocess.run(replay_command(cycle_path, channel, log_path), capture_output=True, text=True,
                            timeout=PROCESS_TIMEOUT_S)
    dyno_status, dyno_out, dyno_err = finish(dyno)
    listener.close()

    assert replay.returncode == 0, replay.stderr
    assert dyno_status == 0, dyno_err
    summary = json.loads(replay.stdout)
    dyno_summary = json.loads(dyno_out)
    assert summary["outcome"] == "completed"
    assert summary["cycle_time_reached_s"] == pytest.approx(duration_s, abs=SPEEDUP / RATE_HZ)
    assert summary["feedback_rejected_total"] == 0
    assert dyno_summary["runs_completed"] == 1
    assert dyno_summary["setpoints_rejected"] == {}
    assert dyno_summary["max_speed_kmh"] == pytest.approx(v_max_kmh, abs=3.0)

    # what crossed the bus
    on_bus = listener.setpoints()
    assert len(on_bus) == summary["frames_sent"]
    # dyno-sim --once stops after the period in which the first stop frame arrived
    stop_frames = sum(s["SP_RunMode"] == RUN_MODE["stop"] for s in on_bus)
    assert len(on_bus) - stop_frames + 1 <= dyno_summary["setpoints_accepted"] <= len(on_bus)
    assert all(checksum_ok(SETPOINT.frame_id, s["raw"]) for s in on_bus)
    assert [s["SP_AliveCounter"] for s in on_bus] == [i % 16 for i in range(len(on_bus))]
    assert max(s["SP_TargetSpeed"] for s in on_bus) == pytest.approx(v_max_kmh, abs=0.01)
    run_frames = [s for s in on_bus if s["SP_RunMode"] == RUN_MODE["run"]]
    assert len(run_frames) == pytest.approx(duration_s / SPEEDUP * RATE_HZ, abs=2)
    kernel_periods = [b["t"] - a["t"] for a, b in zip(on_bus, on_bus[1:])]
    kernel_periods.sort()
    assert kernel_periods[len(kernel_periods) // 2] == pytest.approx(1 / RATE_HZ, rel=0.1)

    # the MCAP, read back with the mcap reader
    topics, metadata, attachments = read_mcap(log_path)
    assert set(topics) == {"/dyno/setpoint", "/dyno/feedback", "/can/frames", "/events", "/dyno/band",
                           "/dyno/lookahead"}
    setpoints = topics["/dyno/setpoint"]
    feedback = topics["/dyno/feedback"]
    frames = topics["/can/frames"]
    assert len(setpoints) == len(on_bus)
    for logged, seen in zip(setpoints, on_bus):
        assert logged["counter"] == seen["SP_AliveCounter"]
        assert logged["run_mode"] == seen["SP_RunMode"]
        assert logged["speed_kmh"] == pytest.approx(seen["SP_TargetSpeed"], abs=0.006)
    tx = [base64.b64decode(f["data"]) for f in frames if f["direction"] == "tx"]
    assert tx == [s["raw"] for s in on_bus]
    rx_feedback = [base64.b64decode(f["data"]) for f in frames
                   if f["direction"] == "rx" and f["id"] == FEEDBACK.frame_id]
    bus_feedback = listener.feedback_frames()
    assert len(feedback) == len(rx_feedback) == summary["feedback_accepted"]
    # replay received every feedback frame sent while it listened, in order
    assert any(bus_feedback[i:i + len(rx_feedback)] == rx_feedback
               for i in range(len(bus_feedback) - len(rx_feedback) + 1))
    # the dyno followed: during the hold at v_max the measured speed is close to the target
    hold = [m for m in feedback if m["phase"] == "run" and m["target_speed_kmh"] == pytest.approx(v_max_kmh)]
    assert hold and max(abs(m["speed_error_kmh"]) for m in hold[len(hold) // 2:]) < 2.0
    assert feedback[-1]["speed_kmh"] < 1.0
    texts = event_texts(topics)
    assert texts[0].startswith("start:") and texts[-1].startswith("stop: cycle completed")
    assert event_texts(topics, min_level=3) == []
    assert metadata["dynotools"]["cycle"] == "short"
    assert json.loads(metadata["dynotools.summary"]["frames_sent"]) == summary["frames_sent"]
    assert attachments["target_cycle.csv"].decode().splitlines()[0].startswith("time_s,speed_kmh")
    assert attachments["profile/dynotools.dbc"] == (REPO / "dbc" / "dynotools.dbc").read_bytes()
    assert attachments["profile/dynotools.toml"] == (REPO / "dbc" / "dynotools.toml").read_bytes()


def test_feedback_lost_ramps_down_and_exits_5(channel, listener, short_cycle, tmp_path):
    cycle_path, _, _ = short_cycle
    log_path = tmp_path / "lost.mcap"
    dyno = start_dyno_sim(channel, listener, "--silent-after-s", 1.0)
    replay = subprocess.run(replay_command(cycle_path, channel, log_path, feedback_timeout_s=0.3),
                            capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    dyno_status, dyno_out, dyno_err = finish(dyno)
    listener.close()

    assert replay.returncode == 5, replay.stderr
    assert_one_line_error(replay.stderr, "feedback lost")
    assert dyno_status == 0, dyno_err
    assert json.loads(dyno_out)["feedback_dropped"] > 0
    summary = json.loads(replay.stdout)
    assert summary["outcome"] == "aborted" and summary["exit_code"] == 5
    assert 1.0 * SPEEDUP < summary["cycle_time_reached_s"] < 24

    on_bus = listener.setpoints()
    first_ramp = next(i for i, s in enumerate(on_bus) if s["SP_RunMode"] == RUN_MODE["ramp-down"])
    # the last feedback frame on the bus came more than the timeout before the ramp-down began
    last_feedback_t = max(f.timestamp for f in listener.frames if f.arbitration_id == FEEDBACK.frame_id)
    assert on_bus[first_ramp]["t"] - last_feedback_t >= 0.3 - 0.011

    topics, _, _ = read_mcap(log_path)  # written completely despite the abort
    setpoints = topics["/dyno/setpoint"]
    assert len(setpoints) == len(on_bus)
    logged_first_ramp = next(i for i, s in enumerate(setpoints) if s["run_mode"] == RUN_MODE["ramp-down"])
    assert setpoints[logged_first_ramp - 1]["run_mode"] == RUN_MODE["run"]
    assert setpoints[logged_first_ramp - 1]["speed_kmh"] > 5.0  # it was moving when feedback stopped
    assert_ramp_down_then_stop(setpoints, logged_first_ramp)
    errors = event_texts(topics, min_level=4)
    assert any(text.startswith("abort: feedback lost") for text in errors)
    assert errors[-1].startswith("stop: aborted")


def test_corrupted_feedback_checksums_are_rejected_and_counted(channel, listener, short_cycle, tmp_path):
    cycle_path, _, _ = short_cycle
    log_path = tmp_path / "corrupt.mcap"
    dyno = start_dyno_sim(channel, listener, "--corrupt-fraction", 0.1, "--seed", 7)
    replay = subprocess.run(replay_command(cycle_path, channel, log_path), capture_output=True, text=True,
                            timeout=PROCESS_TIMEOUT_S)
    dyno_status, dyno_out, dyno_err = finish(dyno)
    listener.close()

    assert replay.returncode == 0, replay.stderr
    assert dyno_status == 0, dyno_err
    summary = json.loads(replay.stdout)
    dyno_summary = json.loads(dyno_out)
    bus_feedback = listener.feedback_frames()
    bad_on_bus = [d for d in bus_feedback if not checksum_ok(FEEDBACK.frame_id, d)]
    assert len(bad_on_bus) == dyno_summary["feedback_corrupted"] > 0

    topics, _, _ = read_mcap(log_path)
    rx = [base64.b64decode(f["data"]) for f in topics["/can/frames"]
          if f["direction"] == "rx" and f["id"] == FEEDBACK.frame_id]
    bad_received = sum(not checksum_ok(FEEDBACK.frame_id, d) for d in rx)
    assert bad_received > 0
    assert summary["feedback_rejected"]["checksum"] == bad_received
    assert summary["feedback_accepted"] + summary["feedback_rejected_total"] == len(rx)
    assert len(topics["/dyno/feedback"]) == summary["feedback_accepted"]
    warnings = [t for t in event_texts(topics, min_level=3) if t.startswith("rejected feedback frame")]
    assert len(warnings) == summary["feedback_rejected_total"]
    assert sum("checksum" in t for t in warnings) == bad_received


def test_frozen_alive_counter_is_rejected_then_feedback_lost(channel, listener, short_cycle, tmp_path):
    cycle_path, _, _ = short_cycle
    log_path = tmp_path / "frozen.mcap"
    dyno = start_dyno_sim(channel, listener, "--freeze-counter-after-s", 1.0)
    replay = subprocess.run(replay_command(cycle_path, channel, log_path), capture_output=True, text=True,
                            timeout=PROCESS_TIMEOUT_S)
    finish(dyno)
    listener.close()

    assert replay.returncode == 5, replay.stderr
    assert_one_line_error(replay.stderr, "feedback lost")
    summary = json.loads(replay.stdout)
    assert summary["feedback_rejected"].get("counter", 0) >= 5
    counters = [FEEDBACK.decode(d, decode_choices=False)["FB_AliveCounter"] for d in listener.feedback_frames()]
    repeats = sum(a == b for a, b in zip(counters, counters[1:]))
    assert repeats >= summary["feedback_rejected"]["counter"]
    topics, _, _ = read_mcap(log_path)
    setpoints = topics["/dyno/setpoint"]
    assert_ramp_down_then_stop(setpoints, next(i for i, s in enumerate(setpoints)
                                               if s["run_mode"] == RUN_MODE["ramp-down"]))


@pytest.mark.parametrize("signal_number, exit_code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_to_replay_ramps_down_and_exits(channel, listener, short_cycle, tmp_path, signal_number, exit_code):
    cycle_path, _, _ = short_cycle
    log_path = tmp_path / "interrupted.mcap"
    dyno = start_dyno_sim(channel, listener)
    replay = subprocess.Popen(replay_command(cycle_path, channel, log_path), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    # interrupt once the target is above 10 km/h, in run mode
    listener.wait_for(lambda f: f.arbitration_id == SETPOINT.frame_id
                      and SETPOINT.decode(bytes(f.data), decode_choices=False)["SP_RunMode"] == RUN_MODE["run"]
                      and SETPOINT.decode(bytes(f.data), decode_choices=False)["SP_TargetSpeed"] > 10.0,
                      60, "setpoint above 10 km/h")
    replay.send_signal(signal_number)
    status, out, err = finish(replay)
    finish(dyno)
    listener.close()

    assert status == exit_code, err
    assert_one_line_error(err, "interrupted", signal.Signals(signal_number).name)
    summary = json.loads(out)
    assert summary["outcome"] == "aborted" and summary["exit_code"] == exit_code
    topics, _, _ = read_mcap(log_path)
    setpoints = topics["/dyno/setpoint"]
    first_ramp = next(i for i, s in enumerate(setpoints) if s["run_mode"] == RUN_MODE["ramp-down"])
    assert setpoints[first_ramp - 1]["speed_kmh"] > 10.0
    assert_ramp_down_then_stop(setpoints, first_ramp)
    on_bus = listener.setpoints()
    assert [s["SP_RunMode"] for s in on_bus] == [s["run_mode"] for s in setpoints]
    assert any(signal.Signals(signal_number).name in t for t in event_texts(topics, min_level=4))


def test_replay_on_a_missing_interface_exits_7(tmp_path, short_cycle):
    cycle_path, _, _ = short_cycle
    log_path = tmp_path / "never.mcap"
    done = subprocess.run(replay_command(cycle_path, "vcan97", log_path), capture_output=True, text=True,
                          timeout=PROCESS_TIMEOUT_S)
    assert done.returncode == 7
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("dynotools: error:") and "vcan97" in last
    assert "Traceback" not in done.stderr
    assert not log_path.exists()


def test_dyno_sim_on_a_missing_interface_exits_7():
    done = subprocess.run(dynotools_command("dyno-sim", "--interface", "socketcan", "--channel", "vcan97"),
                          capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    assert done.returncode == 7
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("dynotools: error:") and "vcan97" in last
    assert "Traceback" not in done.stderr


def test_bus_error_is_one_line(tmp_path, short_cycle):
    cycle_path, _, _ = short_cycle
    done = subprocess.run(replay_command(cycle_path, "vcan97", tmp_path / "never.mcap"), capture_output=True,
                          text=True, timeout=PROCESS_TIMEOUT_S)
    assert_one_line_error(done.stderr, "vcan97")
