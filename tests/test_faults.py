"""Faults during a replay against the simulated dyno (the real FMU) on real python-can buses.

Each fault must end the same way: the replay ramps down, the event is in the log, the exit code is the
documented one (``dynotools/errors.py``), and the MCAP log is complete (footer, summary) and reads back.

- the dyno process killed with SIGKILL: feedback lost, exit 5;
- the bus fails under the replay (a virtual bus, a udp_multicast bus shut down from another thread):
  python-can raises ``CanOperationError``/``OSError``; exit 5 with the error named;
- frames with foreign ids, remote frames and frames of the wrong length on the feedback id;
- a flood at 10 x the feedback rate;
- the replay process itself stalled (SIGSTOP) for longer than the feedback timeout.
"""

import json
import random
import signal
import subprocess
import sys
import threading
import time

import can
import numpy as np
import pytest

from dynotools.can import SupervisionLimits, Faults, ReplayOptions, RunMode
from dynotools.can.bus import open_bus
from dynotools.can import load_profile
from dynotools.runs.compare import compare_run
from dynotools.can.session import replay_cycle
from dynotools.cycle import save_cycle
from dynotools.errors import ReplayAborted
from dynotools.runs import read_run
from dynotools.vehicle import load_vehicle
from rig import BusWatcher, SimulatedDyno, multicast_group, trapezoid

VEHICLE = load_vehicle("paper")
PROTOCOL = load_profile()
SPEEDUP = 8.0
RAMP_MPS2 = 1.5


def messages(run):
    return [e["message"] for _, e in run.events]


class Rig:
    """The simulated dyno on its own thread and the replay, each on its own bus of one channel."""

    def __init__(self, interface="virtual", channel=None, faults=None):
        self.interface = interface
        self.channel = channel or f"faults-{random.getrandbits(40):x}"
        self.sim_bus = open_bus(interface, self.channel)
        self.replay_bus = open_bus(interface, self.channel)
        self.extra = []
        self.dyno = SimulatedDyno(self.sim_bus, PROTOCOL, SPEEDUP, faults=faults, once=True)
        self.sim = self.dyno.sim

    def bus(self):
        """One more node on the same bus."""
        bus = open_bus(self.interface, self.channel)
        self.extra.append(bus)
        return bus

    def replay(self, log, **options):
        options = ReplayOptions(speedup=SPEEDUP, ramp_decel_mps2=RAMP_MPS2, **options)
        return replay_cycle(self.replay_bus, PROTOCOL, trapezoid(), options, log_path=log, vehicle_name="paper")

    def close(self):
        self.dyno.close()
        for bus in [self.replay_bus, self.sim_bus, *self.extra]:
            bus.shutdown()


@pytest.fixture
def rig():
    rigs = []

    def make(**kwargs):
        rigs.append(Rig(**kwargs))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def assert_ramped_down_and_logged(log, reason_start):
    """The log is complete, names the abort, and the target speed never jumps (ramps at RAMP_MPS2)."""
    run = read_run(log)
    assert run.complete and run.summary["outcome"] == "aborted"
    assert any(m.startswith(f"abort: {reason_start}") for m in messages(run)), messages(run)
    speeds = np.array([m["speed_mps"] for _, m in run.setpoints])
    assert np.max(np.abs(np.diff(speeds))) <= VEHICLE.a_max(0.0) * SPEEDUP / 100.0 * 1.01 + 0.01 / 3.6
    return run


# ------------------------------------------------------------------------------------------ bus errors

def test_bus_shut_down_under_the_replay_ramps_down_exits_5_and_names_the_error(tmp_path, rig):
    """python-can's virtual bus raises CanOperationError("Cannot operate on a closed bus") on send and
    recv once it is shut down (here from another thread, as a driver losing its device would). Nothing
    can be sent any more: the replay still walks the ramp-down on its schedule (each frame tried once,
    counted as not sent), then exits 5 with the error in the message and the log."""
    r = rig()
    log = tmp_path / "closed.mcap"
    timer = threading.Timer(2.0, r.replay_bus.shutdown)
    timer.start()
    try:
        with pytest.raises(ReplayAborted) as info:
            r.replay(log)
    finally:
        timer.cancel()
    err = info.value
    assert err.exit_code == 5
    assert "CAN bus error" in str(err) and "Cannot operate on a closed bus" in str(err)
    result = err.result
    assert result.bus_error and "closed bus" in result.bus_error
    # everything after the failure was attempted and counted: the ramp from the last speed, the stop frames
    run = assert_ramped_down_and_logged(log, "CAN bus error")
    v_at_failure = run.setpoints[-1][1]["speed_mps"]
    # the run frame that failed, the ramp from about its speed, the stop frames
    expected_unsent = 1 + int(np.ceil(v_at_failure / (RAMP_MPS2 * SPEEDUP / 100.0))) + 5
    assert v_at_failure > 5.0                                          # it failed while driving
    assert abs(result.send_errors - expected_unsent) <= 1
    # the ramp is walked on its schedule, not cut short (longer only if this loaded machine stalls us)
    ramp_s = v_at_failure / (RAMP_MPS2 * SPEEDUP)
    assert ramp_s - 0.05 <= result.ramp_down_s <= ramp_s + 2.0
    assert any(m.startswith("bus error: ") and "closed bus" in m for m in messages(run))
    assert run.summary["send_errors"] == result.send_errors
    assert compare_run(log)["run"]["outcome"] == "aborted"


def test_udp_socket_closed_from_another_thread_ramps_down_and_exits_5(tmp_path, rig):
    """udp_multicast (the inter-process bus): shut down from another thread under the running replay, so
    its socket is closed and python-can's send/recv fail (CanOperationError / OSError)."""
    group = multicast_group()
    r = rig(interface="udp_multicast", channel=group)
    log = tmp_path / "udp.mcap"
    timer = threading.Timer(2.0, r.replay_bus.shutdown)
    timer.start()
    try:
        with pytest.raises(ReplayAborted) as info:
            r.replay(log)
    finally:
        timer.cancel()
    assert info.value.exit_code == 5 and "CAN bus error" in str(info.value)
    assert info.value.result.send_errors >= 5
    assert_ramped_down_and_logged(log, "CAN bus error")


# ------------------------------------------------------------------------------------------ foreign frames

class Injector:
    """A node that sends given frames at a fixed rate on its own bus, counting what it sent."""

    def __init__(self, bus, frames, rate_hz, start_s, duration_s):
        self.bus, self.frames, self.period = bus, frames, 1.0 / rate_hz
        self.start_s, self.duration_s = start_s, duration_s
        self.sent = {}
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        t0 = time.perf_counter() + self.start_s
        k = 0
        while time.perf_counter() < t0 + self.duration_s:
            deadline = t0 + k * self.period
            if deadline > time.perf_counter():
                time.sleep(max(0.0, deadline - time.perf_counter()))  # the deadline may pass meanwhile
            kind, msg = self.frames[k % len(self.frames)]
            self.bus.send(msg)
            self.sent[kind] = self.sent.get(kind, 0) + 1
            k += 1

    def join(self):
        self.thread.join()


def foreign_frames():
    fb = PROTOCOL.feedback_id
    good = PROTOCOL.encode_feedback(10.0, 100.0, 0.5, counter=3, running=True)
    return [
        ("foreign", can.Message(arbitration_id=0x7DF, data=bytes([2, 1, 0x0D, 0, 0, 0, 0, 0]), is_extended_id=False)),
        ("foreign", can.Message(arbitration_id=0x18FEF100, data=bytes(8), is_extended_id=True)),
        ("foreign", can.Message(arbitration_id=fb, data=good, is_extended_id=True)),   # same number, extended
        ("foreign", can.Message(arbitration_id=fb, is_remote_frame=True, dlc=8, is_extended_id=False)),
        ("wrong length", can.Message(arbitration_id=fb, data=good[:7], is_extended_id=False)),
        ("wrong length", can.Message(arbitration_id=fb, data=good[:3], is_extended_id=False)),
        ("wrong length", can.Message(arbitration_id=fb, data=b"", is_extended_id=False)),
    ]


def test_foreign_ids_are_ignored_and_wrong_lengths_rejected_and_counted(tmp_path, rig):
    """Expected: frames on other ids (also the feedback id as an extended id, and remote frames) are
    not feedback: counted as foreign, nothing else; frames on the feedback id with 7, 3 or 0 bytes are
    rejected as "wrong length", each one counted and logged; the dyno's own feedback is accepted as if
    they were not there, and the cycle completes. The injector stops well before the replay ends, so on
    the loss-free virtual bus every injected frame is received: the counts are exact."""
    r = rig()
    log = tmp_path / "foreign.mcap"
    injector = Injector(r.bus(), foreign_frames(), rate_hz=100.0, start_s=0.3, duration_s=2.5)
    # about 45 % of the frames on the feedback id are cut: below the rejection share that aborts, but
    # close to it; this test counts frames, the share is tested on its own
    result = r.replay(log, supervision=SupervisionLimits(reject_share=1.0))
    injector.join()
    assert result.outcome == "completed"
    assert result.foreign_frames == injector.sent["foreign"] > 100
    assert result.rejected == {"wrong length": injector.sent["wrong length"]}
    assert result.feedback_accepted >= r.sim.result.feedback_sent - 5   # those sent after the replay ended
    run = read_run(log)
    rejected_events = [m for m in messages(run) if m.startswith("rejected feedback frame: wrong length")]
    assert len(rejected_events) == injector.sent["wrong length"]
    assert run.summary["foreign_frames"] == result.foreign_frames
    assert compare_run(log)["rejected"]["by_reason"] == {"wrong length": injector.sent["wrong length"]}


def test_frames_of_the_wrong_length_do_not_feed_the_watchdog(tmp_path, rig):
    """The dyno falls silent; a node keeps sending the dyno's last frame cut to 7 bytes at the feedback
    rate. The watchdog must not take those for feedback: feedback lost, ramp-down, exit 5."""
    r = rig(faults=Faults(silent_after_s=1.5))
    good = PROTOCOL.encode_feedback(10.0, 100.0, 0.5, counter=3, running=True)
    truncated = [("wrong length", can.Message(arbitration_id=PROTOCOL.feedback_id, data=good[:7],
                                              is_extended_id=False))]
    injector = Injector(r.bus(), truncated, rate_hz=50.0, start_s=0.0, duration_s=4.0)
    log = tmp_path / "truncated.mcap"
    with pytest.raises(ReplayAborted, match="feedback lost") as info:
        r.replay(log, supervision=SupervisionLimits(reject_share=1.0))   # the watchdog alone
    injector.join()
    assert info.value.exit_code == 5
    assert info.value.result.rejected["wrong length"] > 20
    assert_ramped_down_and_logged(log, "feedback lost")


class Babbler(BusWatcher):
    """A faulty node that repeats every feedback frame it sees ``copies`` times (a 10 x flood on the
    feedback id, with valid checksums but stale counters)."""

    def __init__(self, bus, copies):
        self.copies, self.sent = copies, 0
        super().__init__(bus, self._repeat)

    def _repeat(self, msg):
        if msg.arbitration_id == PROTOCOL.feedback_id:
            for _ in range(self.copies):
                self.bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False))
                self.sent += 1


def test_a_flood_at_ten_times_the_feedback_rate_breaks_neither_schedule_nor_counters(tmp_path, rig):
    """Two floods at once, each 10 x the dyno's 50 Hz: a node sending foreign frames at 500 Hz, and a
    babbling node repeating each feedback frame 9 times (so the feedback id carries 10 x its rate).

    Expected: every repeat is rejected by the alive counter (repeated counter) - so a babbler cannot
    keep a dead dyno looking alive - while every genuine frame is still accepted (a repeat does not
    advance the counter, so the next genuine frame is one step ahead as usual); the foreign frames are
    only counted; the setpoint schedule keeps its absolute slots (no drift) because receiving a frame
    costs microseconds and the wait is to an absolute deadline."""
    r = rig()
    log = tmp_path / "flood.mcap"
    foreign = [("foreign", can.Message(arbitration_id=0x321, data=bytes(range(8)), is_extended_id=False))]
    injector = Injector(r.bus(), foreign, rate_hz=500.0, start_s=0.2, duration_s=3.0)
    babbler = Babbler(r.bus(), copies=9)
    try:
        result = r.replay(log)
    finally:
        babbler.stop()
        injector.join()
    assert result.outcome == "completed"
    assert result.foreign_frames == injector.sent["foreign"] >= 1000
    assert set(result.rejected) == {"counter"}
    # the repeats the replay saw: all but those still in flight when it stopped listening
    assert babbler.sent - 9 * 3 <= result.rejected["counter"] <= babbler.sent
    assert result.feedback_accepted >= r.sim.result.feedback_sent - 5
    # the schedule stays absolute: every frame sits on its own slot k / rate of the one grid, each slot
    # is either sent or counted as skipped, and the cycle is sent to its last sample. (How late a frame
    # leaves depends on the machine - the flood sources share this process and its two cores - and is
    # measured in bench/, not asserted here.)
    run = read_run(log)
    k = np.array([m["scheduled_s"] for _, m in run.setpoints]) * 100.0
    assert k.size == result.frames_sent
    assert np.allclose(k, np.round(k), atol=1e-6) and np.all(np.diff(np.round(k)) >= 1)
    assert result.frames_sent + result.skipped_frames == int(round(k[-1])) + 1
    assert result.cycle_time_reached_s == pytest.approx(trapezoid().duration_s)
    assert run.complete and run.frames["rx"] >= injector.sent["foreign"] + babbler.sent - 27


# ------------------------------------------------------------------------------------------ dyno killed

def _cli(*args):
    return subprocess.Popen([sys.executable, "-m", "dynotools", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_dyno_process_killed_with_sigkill_ramps_down_and_exits_5(tmp_path):
    """dyno-sim and replay as two processes on udp_multicast; the dyno gets SIGKILL mid-run (no
    goodbye on the bus): the watchdog ends the run, the replay ramps down and exits 5, the log is
    complete."""
    group = multicast_group()
    cycle_csv = tmp_path / "trapezoid.csv"
    save_cycle(trapezoid(), cycle_csv)
    bus = ["--interface", "udp_multicast", "--channel", group]
    sim = _cli("dyno-sim", *bus, "--speedup", SPEEDUP, "--duration-s", 60)
    log = tmp_path / "killed.mcap"
    replay = _cli("replay", cycle_csv, *bus, "--speedup", SPEEDUP, "--log", log, "--ramp-decel", RAMP_MPS2,
                  "--connect-timeout-s", 30)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any(p.name.startswith(".killed") for p in tmp_path.iterdir()):
            time.sleep(0.05)
        time.sleep(2.0)
        sim.send_signal(signal.SIGKILL)
        out, err = replay.communicate(timeout=60)
    finally:
        for proc in (sim, replay):
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
    assert sim.returncode == -signal.SIGKILL
    assert replay.returncode == 5, err
    assert "feedback lost" in err and err.count("\n") == 1
    run = assert_ramped_down_and_logged(log, "feedback lost")
    modes = [m["run_mode"] for _, m in run.setpoints]
    assert RunMode.RAMP_DOWN in modes and modes[-1] == RunMode.STOP
    assert "ramp-down took" in out


def test_a_stalled_replay_process_counts_the_feedback_that_queued_meanwhile(tmp_path):
    """The replay process stopped (SIGSTOP) for 0.4 s - longer than the 0.2 s feedback timeout - while
    the dyno keeps sending: its frames wait in the socket's queue. Expected: on SIGCONT the replay reads
    them before it judges the feedback lost, so the run goes on (the missed slots are counted as
    skipped, the cycle continues where it was) and completes with exit 0. (0.4 s stays below the
    dyno's own setpoint timeout of 0.5 s.)"""
    group = multicast_group()
    cycle_csv = tmp_path / "trapezoid.csv"
    save_cycle(trapezoid(), cycle_csv)
    bus = ["--interface", "udp_multicast", "--channel", group]
    sim = _cli("dyno-sim", *bus, "--speedup", SPEEDUP, "--once", "--duration-s", 60)
    log = tmp_path / "stalled.mcap"
    replay = _cli("replay", cycle_csv, *bus, "--speedup", SPEEDUP, "--log", log, "--json", "--connect-timeout-s", 30)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any(p.name.startswith(".stalled") for p in tmp_path.iterdir()):
            time.sleep(0.05)
        time.sleep(2.0)
        replay.send_signal(signal.SIGSTOP)
        time.sleep(0.4)
        replay.send_signal(signal.SIGCONT)
        out, err = replay.communicate(timeout=60)
        sim.communicate(timeout=30)
    finally:
        for proc in (sim, replay):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert replay.returncode == 0, err
    summary = json.loads(out)
    assert summary["outcome"] == "completed"
    assert summary["timing"]["skipped_frames"] >= 30                     # the stall itself
    run = read_run(log)
    assert run.complete and not any("feedback lost" in m for m in messages(run))
