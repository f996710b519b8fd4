"""The whole loop on the vendor-shaped profile, checked on the bus with plain cantools.

``dynotools dyno-sim --profile vendor_example`` and ``dynotools replay --profile vendor_example`` run as two
processes on one python-can ``udp_multicast`` bus (a group and port of this test alone); a third node in
this process records every frame that crossed it. Those frames are decoded here with cantools and
``dbc/vendor_example.dbc`` alone, not with dynotools' codec, and the AUTOSAR E2E profile 2 checksum is
checked with cantools' own ``cantools.autosar.end_to_end.check_profile2_crc`` and the data ids of
``dbc/vendor_example.toml`` (read with tomllib): 29-bit ids, the target speed in mph, the acceleration in
km/h/s, the alive counter in the low nibble of byte 1 counting mod 16, feedback in two messages. The replay's
log then goes through ``dynotools compare`` and carries the profile and the DBC as attachments.

The checks are functions (not tests) so that ``tests/socketcan/test_vendor_profile_vcan.py`` runs the same
ones on SocketCAN vcan0.
"""

import base64
import json
import random
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import check_profile2_crc
from mcap.reader import make_reader

from rig import BusWatcher, multicast_group

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
VENDOR_DBC_PATH = REPO / "dbc" / "vendor_example.dbc"
VENDOR_TOML_PATH = REPO / "dbc" / "vendor_example.toml"
VENDOR_DB = cantools.database.load_file(VENDOR_DBC_PATH)
SPEED_CMD = VENDOR_DB.get_message_by_name("CtrlSpeedCmd")
SPEED_FB = VENDOR_DB.get_message_by_name("DynoSpeedFb")
STATUS = VENDOR_DB.get_message_by_name("DynoStatus2")
VENDOR_PROFILE = tomllib.loads(VENDOR_TOML_PATH.read_text(encoding="utf-8"))
DATA_IDS = VENDOR_PROFILE["setpoint"]["e2e"]["data_ids"]
MODE = {key: VENDOR_PROFILE["setpoint"]["run_mode"][key] for key in ("stop", "standby", "run", "ramp_down")}
FAULT_STATE = VENDOR_PROFILE["feedback"]["fault"]["value"]

KM_PER_MILE = 1.609344
DAN_IN_N = 10.0
SETPOINT_PERIOD_S = VENDOR_PROFILE["setpoint"]["period_ms"] / 1000.0
SPEEDUP = 4.0
PROCESS_TIMEOUT_S = 120
# three processes on a shared two-core machine: a stall of a few hundred ms must not look like a lost dyno
FEEDBACK_TIMEOUT_S = 1.0

# the trapezoid: idle to 2 s, 0 -> 50 km/h at 5 km/h/s to 12 s, hold to 18 s, down to 0 km/h at 28 s, idle to 30 s
TOP_KMH = 50.0
SLOPE_KMH_PER_S = 5.0
CYCLE_KMH = np.array([0.0, 0.0] + [5.0 * i for i in range(11)] + [TOP_KMH] * 6
                     + [TOP_KMH - 5.0 * i for i in range(1, 11)] + [0.0, 0.0])
CYCLE_TIME_S = np.arange(CYCLE_KMH.size, dtype=float)
RAMP_UP_S, HOLD_S = (2.0, 12.0), (12.0, 18.0)


def write_trapezoid(path: Path) -> Path:
    path.write_text("time_s,speed_kmh\n" + "".join(f"{t:g},{v:g}\n" for t, v in zip(CYCLE_TIME_S, CYCLE_KMH)))
    return path


# ------------------------------------------------------------------------------------------ the third node

class FrameRecorder(BusWatcher):
    """Every frame a python-can bus of its own receives, in the order received, read on a thread."""

    def __init__(self, bus):
        self.frames = []
        super().__init__(bus, self.frames.append)

    def wait_for(self, message, timeout_s):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(f.arbitration_id == message.frame_id for f in list(self.frames)):
                return True
            time.sleep(0.02)
        return False

    def close(self):
        self.stop()
        self.bus.shutdown()


def dynotools_command(*args):
    return [sys.executable, "-m", "dynotools", *map(str, args)]


def run_vendor_loop(bus_options, recorder, tmp_path, replay_options=()):
    """dyno-sim, then replay, as two processes on the bus of ``bus_options``; ``recorder`` listens.

    Returns (replay's JSON summary, dyno-sim's JSON summary, the log path).
    """
    cycle = write_trapezoid(tmp_path / "vendor_trapezoid.csv")
    log = tmp_path / "vendor.mcap"
    dyno = subprocess.Popen(dynotools_command("dyno-sim", "--profile", "vendor_example", *bus_options,
                                              "--speedup", SPEEDUP, "--once", "--duration-s", 90, "--json"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        if not recorder.wait_for(SPEED_FB, 60):
            dyno.kill()
            raise AssertionError(f"dyno-sim sent no DynoSpeedFb within 60 s: {dyno.communicate()[1][-2000:]}")
        replay = subprocess.run(
            dynotools_command("replay", cycle, "--profile", "vendor_example", *bus_options, "--speedup", SPEEDUP,
                              "--feedback-timeout-s", FEEDBACK_TIMEOUT_S, "--log", log, "-V", "paper", "--json",
                              "--no-progress", *replay_options),
            capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S, cwd=REPO)
        dyno_out, dyno_err = dyno.communicate(timeout=PROCESS_TIMEOUT_S)
    finally:
        if dyno.poll() is None:
            dyno.kill()
            dyno.communicate()
    time.sleep(0.2)                                     # the last frames in flight reach the recorder
    recorder.close()
    assert replay.returncode == 0, replay.stderr
    assert dyno.returncode == 0, dyno_err
    return json.loads(replay.stdout), json.loads(dyno_out), log


# ------------------------------------------------------------------------------------------ the checks

def frames_of(frames, message):
    return [f for f in frames if f.arbitration_id == message.frame_id]


def check_frame_ids(frames):
    """Every frame on the bus is one of the DBC's three messages, 29-bit, classic CAN, full length."""
    messages = {m.frame_id: m for m in (SPEED_CMD, SPEED_FB, STATUS)}
    assert all(m.is_extended_frame and m.frame_id > 0x7FF for m in messages.values())
    assert {f.arbitration_id for f in frames} == set(messages)
    for f in frames:
        assert f.is_extended_id and not f.is_fd and not f.is_remote_frame, f
        assert len(f.data) == messages[f.arbitration_id].length


def cycle_kmh_range(t_s, half_width_s):
    """Smallest and largest cycle speed (km/h, linear interpolation) within ``t_s`` +- ``half_width_s``."""
    lo, hi = t_s - half_width_s, t_s + half_width_s
    knots = CYCLE_TIME_S[(CYCLE_TIME_S > lo) & (CYCLE_TIME_S < hi)]
    values = np.interp(np.concatenate([[lo, hi], knots]), CYCLE_TIME_S, CYCLE_KMH)
    return values.min(), values.max()


def check_setpoints(frames, summary):
    """The CtrlSpeedCmd stream as cantools decodes it; returns the decoded setpoints (with the raw bytes)."""
    raw = [bytes(f.data) for f in frames_of(frames, SPEED_CMD)]
    assert len(raw) == summary["frames_sent"]
    setpoints = [SPEED_CMD.decode(data, decode_choices=False) | {"raw": data} for data in raw]

    # AUTOSAR E2E profile 2: counter in the low nibble of byte 1, CRC over the data id that counter picks
    for sp in setpoints:
        assert sp["raw"][1] & 0x0F == sp["Alive"]
        assert check_profile2_crc(sp["raw"], DATA_IDS[sp["Alive"]]) is True
        # the check can fail: the neighbouring data id never matches (CRC-8 catches any one-byte change)
        assert check_profile2_crc(sp["raw"], DATA_IDS[(sp["Alive"] + 1) % 16]) is False
    counters = [sp["Alive"] for sp in setpoints]
    assert counters == [(counters[0] + i) % 16 for i in range(len(counters))]

    # run modes: standby, run, (ramp-down,) stop, in that order; the stop frames at 0 mph
    modes = [sp["Mode"] for sp in setpoints]
    changes = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    assert changes in ([MODE["standby"], MODE["run"], MODE["stop"]],
                       [MODE["standby"], MODE["run"], MODE["ramp_down"], MODE["stop"]]), changes
    assert all(sp["SpeedCmd"] == 0 for sp in setpoints if sp["Mode"] in (MODE["stop"], MODE["standby"]))

    # target speed in mph: the cycle's km/h / 1.609344 at the decoded CycleTime, to the signals' resolution
    speed_lsb = SPEED_CMD.get_signal_by_name("SpeedCmd").scale
    time_lsb = SPEED_CMD.get_signal_by_name("CycleTime").scale
    accel_lsb = SPEED_CMD.get_signal_by_name("AccelCmd").scale
    run = [sp for sp in setpoints if sp["Mode"] == MODE["run"]]
    duration_s = CYCLE_TIME_S[-1]
    assert len(run) == pytest.approx(duration_s / (SETPOINT_PERIOD_S * SPEEDUP) + 1, abs=1)
    assert run[0]["CycleTime"] == 0 and run[-1]["CycleTime"] == pytest.approx(duration_s)
    # 0.08 s of cycle per frame on a 0.1 s signal: never backwards, never more than one frame's advance
    steps = np.diff([sp["CycleTime"] for sp in run])
    assert steps.min() >= 0 and steps.max() <= SETPOINT_PERIOD_S * SPEEDUP + time_lsb + 1e-9
    for sp in run:
        lo_kmh, hi_kmh = cycle_kmh_range(sp["CycleTime"], time_lsb / 2 + 1e-9)
        assert lo_kmh / KM_PER_MILE - speed_lsb <= sp["SpeedCmd"] <= hi_kmh / KM_PER_MILE + speed_lsb, sp
    assert max(sp["SpeedCmd"] for sp in run) == pytest.approx(TOP_KMH / KM_PER_MILE, abs=speed_lsb)

    # target acceleration in km/h/s: the ramp's 5 km/h/s (1.39 m/s^2 or 3.1 mph/s would be wrong units)
    margin_s = 1.0 + time_lsb
    ramp = [sp for sp in run if RAMP_UP_S[0] + margin_s <= sp["CycleTime"] <= RAMP_UP_S[1] - margin_s]
    hold = [sp for sp in run if HOLD_S[0] + margin_s <= sp["CycleTime"] <= HOLD_S[1] - margin_s]
    assert len(ramp) > 50 and len(hold) > 25
    assert all(sp["AccelCmd"] == pytest.approx(SLOPE_KMH_PER_S, abs=accel_lsb) for sp in ramp)
    assert all(sp["AccelCmd"] == pytest.approx(0.0, abs=accel_lsb) for sp in hold)
    return setpoints


def check_feedback_on_bus(frames):
    """DynoSpeedFb and DynoStatus2 as cantools decodes them: the dyno followed, in mph, and never faulted."""
    speed_fb = [SPEED_FB.decode(bytes(f.data), decode_choices=False) for f in frames_of(frames, SPEED_FB)]
    status = [STATUS.decode(bytes(f.data), decode_choices=False) for f in frames_of(frames, STATUS)]
    assert len(speed_fb) > 100 and abs(len(status) - len(speed_fb)) <= 2
    counters = [fb["Alive"] for fb in speed_fb]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
    assert all(s["DynoState"] != FAULT_STATE and s["Ready"] == 1 for s in status)

    # during the hold at 50 km/h (the frames between the setpoints of cycle time 14 s and 18 s) the roller
    # runs at 50 km/h in mph within the 2 km/h WLTP tolerance, and the status says running
    start = end = None
    for i, f in enumerate(frames):
        if f.arbitration_id == SPEED_CMD.frame_id:
            sp = SPEED_CMD.decode(bytes(f.data), decode_choices=False)
            if sp["Mode"] == MODE["run"] and start is None and sp["CycleTime"] >= HOLD_S[0] + 2:
                start = i
            if sp["Mode"] == MODE["run"] and sp["CycleTime"] <= HOLD_S[1]:
                end = i
    hold = frames[start:end]
    hold_speeds = [SPEED_FB.decode(bytes(f.data))["RollerSpeed"] for f in frames_of(hold, SPEED_FB)]
    hold_status = [STATUS.decode(bytes(f.data), decode_choices=False) for f in frames_of(hold, STATUS)]
    assert len(hold_speeds) > 10 and hold_status
    assert all(abs(v - TOP_KMH / KM_PER_MILE) < 2.0 / KM_PER_MILE for v in hold_speeds), hold_speeds
    assert all(s["Running"] == 1 for s in hold_status)
    assert speed_fb[-1]["RollerSpeed"] < 1.0
    return speed_fb, status


def read_mcap(path):
    """Messages per topic (JSON), metadata and attachments, read with the mcap library."""
    topics, metadata, attachments = {}, {}, {}
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        for _, channel, message in reader.iter_messages(log_time_order=True):
            topics.setdefault(channel.topic, []).append(json.loads(message.data))
        for record in reader.iter_metadata():
            metadata[record.name] = dict(record.metadata)
        for attachment in reader.iter_attachments():
            attachments[attachment.name] = bytes(attachment.data)
    return topics, metadata, attachments


def check_log(log, frames, summary):
    """The log holds the bytes that crossed the bus; its values are cantools' decoding of them in SI; it
    carries the vendor profile and DBC as ``profile/`` attachments."""
    topics, metadata, attachments = read_mcap(log)
    assert {n for n in attachments if n.startswith("profile/")} == {"profile/vendor_example.toml",
                                                                     "profile/vendor_example.dbc"}
    assert attachments["profile/vendor_example.toml"] == VENDOR_TOML_PATH.read_bytes()
    assert attachments["profile/vendor_example.dbc"] == VENDOR_DBC_PATH.read_bytes()
    assert metadata["dynotools"]["profile"] == "vendor_example"

    logged_frames = topics["/can/frames"]
    tx = [base64.b64decode(f["data"]) for f in logged_frames if f["direction"] == "tx"]
    assert tx == [bytes(f.data) for f in frames_of(frames, SPEED_CMD)]
    assert all(f["is_extended_id"] for f in logged_frames)
    for logged, data in zip(topics["/dyno/setpoint"], tx):
        decoded = SPEED_CMD.decode(data, decode_choices=False)
        assert logged["counter"] == decoded["Alive"]
        assert logged["speed_kmh"] == pytest.approx(decoded["SpeedCmd"] * KM_PER_MILE, abs=0.01 * KM_PER_MILE)

    # the accepted DynoSpeedFb frames, in order, are a stretch of those on the bus, and /dyno/feedback is
    # their decoding: mph -> km/h, daN -> N, m/s^2
    rx = [base64.b64decode(f["data"]) for f in logged_frames
          if f["direction"] == "rx" and f["id"] == SPEED_FB.frame_id]
    on_bus = [bytes(f.data) for f in frames_of(frames, SPEED_FB)]
    assert len(rx) == len(topics["/dyno/feedback"]) == summary["feedback_accepted"]
    assert any(on_bus[i:i + len(rx)] == rx for i in range(len(on_bus) - len(rx) + 1))
    for logged, data in zip(topics["/dyno/feedback"], rx):
        decoded = SPEED_FB.decode(data, decode_choices=False)
        assert logged["counter"] == decoded["Alive"]
        assert logged["speed_kmh"] == pytest.approx(decoded["RollerSpeed"] * KM_PER_MILE, abs=1e-9)
        assert logged["force_n"] == pytest.approx(decoded["TractiveForce"] * DAN_IN_N, abs=1e-9)
        assert logged["accel_mps2"] == pytest.approx(decoded["MeasAccel"], abs=1e-9)
    assert max(abs(m["force_n"]) for m in topics["/dyno/feedback"]) > 500.0   # accelerating 1624 kg
    return topics


def compare_log(log):
    """``dynotools compare LOG --json``, run as the user would."""
    done = subprocess.run(dynotools_command("compare", log, "--json"), capture_output=True, text=True,
                          timeout=PROCESS_TIMEOUT_S, cwd=REPO)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def check_compare(report, setpoints):
    """The compare report rates the vendor run like any other."""
    assert report["run"]["outcome"] == "completed"
    assert report["run"]["cycle_time_reached_s"] == pytest.approx(CYCLE_TIME_S[-1])
    quality = report["drive_quality"]
    assert quality is not None
    assert quality["target"]["duration_s"] == pytest.approx(CYCLE_TIME_S[-1])
    assert quality["j2951"]["rmsse_kmh"] < 2.0
    assert quality["bands"]["wltp"]["ok"]
    assert report["protocol"]["profile"] == "vendor_example"
    assert report["protocol"]["frames_by_message"]["tx CtrlSpeedCmd"] == len(setpoints)
    assert report["rejected"]["total"] == 0


# ------------------------------------------------------------------------------------------ the run

@pytest.fixture(scope="module")
def vendor_run(tmp_path_factory):
    """One run of the loop on a udp_multicast group and port of its own: (frames, summaries, log)."""
    group = multicast_group()
    port = random.randint(40000, 49999)
    recorder = FrameRecorder(can.Bus(interface="udp_multicast", channel=group, port=port))
    bus_options = ["--interface", "udp_multicast", "--channel", group, "--bus-kwargs", f"port={port}"]
    try:
        summary, dyno_summary, log = run_vendor_loop(bus_options, recorder, tmp_path_factory.mktemp("vendor"))
    finally:
        recorder.close()
    return recorder.frames, summary, dyno_summary, log


@pytest.fixture(scope="module")
def compare_report(vendor_run):
    return compare_log(vendor_run[3])


pytestmark = pytest.mark.slow


def test_vendor_run_completes_with_no_frame_rejected(vendor_run):
    _, summary, dyno_summary, _ = vendor_run
    assert summary["outcome"] == "completed" and summary["profile"] == "vendor_example"
    assert summary["rate_hz"] == pytest.approx(1.0 / SETPOINT_PERIOD_S)
    assert summary["feedback_rejected_total"] == 0
    assert dyno_summary["runs_completed"] == 1 and dyno_summary["setpoints_rejected"] == {}
    assert dyno_summary["max_speed_kmh"] == pytest.approx(TOP_KMH, abs=3.0)


def test_vendor_frames_on_the_bus_are_29_bit_messages_of_the_dbc(vendor_run):
    check_frame_ids(vendor_run[0])


def test_vendor_setpoints_decode_with_cantools_in_mph_with_autosar_p2(vendor_run):
    frames, summary, _, _ = vendor_run
    check_setpoints(frames, summary)


def test_vendor_feedback_decodes_with_cantools(vendor_run):
    check_feedback_on_bus(vendor_run[0])


def test_vendor_log_holds_the_bus_frames_and_the_profile(vendor_run):
    frames, summary, _, log = vendor_run
    check_log(log, frames, summary)


def test_vendor_log_compares(vendor_run, compare_report):
    check_compare(compare_report, frames_of(vendor_run[0], SPEED_CMD))


def test_vendor_log_compare_times_the_stream_at_the_profile_period(vendor_run, compare_report):
    """Timed against the profile's 20 ms, not the dynotools profile's 10 ms, though replay had no --rate-hz."""
    summary = vendor_run[1]
    timing = compare_report["setpoint_timing"]
    assert timing["nominal_period_ms"] == pytest.approx(SETPOINT_PERIOD_S * 1e3)
    assert timing["late_frames"] == summary["timing"]["late_frames"]
