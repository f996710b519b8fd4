"""Supervision: what makes a replay ramp down and exit 5, against the simulated dyno on real python-can buses.

Each case: the fault is made real (the simulated dyno's runaway fault, a second controller sending on the
setpoint id, a rogue feedback sender with valid checksums and a stuck counter, feedback with most
checksums wrong); the replay must ramp down (the target never jumps), log the reason as an event, and
end with exit 5. A second and a third stop request shorten the ramp-down and stop at once.
"""

import threading

import numpy as np
import pytest

from dynotools.can import Faults, ReplayOptions, RunMode, StopRequest, SupervisionLimits, load_profile
from dynotools.can.bus import make_message, open_bus
from dynotools.can.replay import FASTEST_RAMP_DECEL_MPS2, ReplayInterrupted
from dynotools.can.session import replay_cycle
from dynotools.can.supervision import Supervisor
from dynotools.errors import ReplayAborted
from dynotools.runs import read_run
from dynotools.vehicle import load_vehicle
from rig import SimulatedDyno, trapezoid

VEHICLE = load_vehicle("paper")
SPEEDUP = 8.0
RATE_HZ = 100.0
RAMP_MPS2 = 1.5


def cycle():
    return trapezoid(hold_s=30)


class Loop:
    """The simulated dyno on a thread and the replay, each on its own virtual bus of one channel."""

    def __init__(self, protocol, faults=None):
        self.protocol = protocol
        self.channel = f"supervision-{id(self):x}"
        self.buses = [open_bus("virtual", self.channel) for _ in range(2)]
        self.dyno = SimulatedDyno(self.buses[0], protocol, SPEEDUP, faults=faults, once=True)
        self.sim = self.dyno.sim

    def node(self):
        self.buses.append(open_bus("virtual", self.channel))
        return self.buses[-1]

    def replay(self, log, stop=None, **limits):
        options = ReplayOptions(rate_hz=RATE_HZ, speedup=SPEEDUP, ramp_decel_mps2=RAMP_MPS2,
                                supervision=SupervisionLimits(**limits))
        return replay_cycle(self.buses[1], self.protocol, cycle(), options, log_path=log, stop=stop)

    def close(self):
        self.dyno.close()
        for bus in self.buses:
            bus.shutdown()


@pytest.fixture(params=["dynotools", "vendor_example"])
def loop(request):
    made = []

    def make(**kwargs):
        made.append(Loop(load_profile(request.param), **kwargs))
        return made[-1]

    yield make
    for m in made:
        m.close()


def aborted_with(log, info, reason_start):
    assert info.value.exit_code == 5
    run = read_run(log)
    events = [e["message"] for _, e in run.events]
    assert any(m.startswith(f"abort: {reason_start}") for m in events), events
    speeds = np.array([m["speed_mps"] for _, m in run.setpoints])
    assert np.max(np.abs(np.diff(speeds))) <= VEHICLE.a_max(0.0) * SPEEDUP / RATE_HZ * 1.01 + 0.01 / 3.6
    assert run.setpoints[-1][1]["run_mode"] == RunMode.STOP and speeds[-1] == 0.0
    return run


class Sender:
    """A node that sends frames made by ``make(k)`` at ``rate_hz`` from ``start_s`` on."""

    def __init__(self, bus, make, rate_hz, start_s):
        self.bus, self.make, self.period, self.start_s = bus, make, 1.0 / rate_hz, start_s
        self._stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        if self._stop.wait(self.start_s):
            return
        k = 0
        while not self._stop.wait(self.period):
            for msg in self.make(k):
                self.bus.send(msg)
            self.sent += 1
            k += 1

    def stop(self):
        self._stop.set()
        self.thread.join()


def test_a_measured_speed_that_runs_away_is_a_speed_error_abort(tmp_path, loop):
    loop = loop(faults=Faults(runaway_after_s=1.0))
    log = tmp_path / "runaway.mcap"
    with pytest.raises(ReplayAborted, match="speed error") as info:
        loop.replay(log, overspeed_margin_kmh=200.0)        # isolate the speed-error rule
    aborted_with(log, info, "speed error")


def test_a_measured_speed_far_above_the_cycle_is_an_overspeed_abort(tmp_path, loop):
    loop = loop(faults=Faults(runaway_after_s=1.0))
    log = tmp_path / "overspeed.mcap"
    with pytest.raises(ReplayAborted, match="overspeed") as info:
        loop.replay(log, speed_error_after_s=60.0)          # isolate the overspeed rule
    aborted_with(log, info, "overspeed")


def test_a_second_controller_on_the_setpoint_id_is_an_abort(tmp_path, loop):
    loop = loop()
    protocol = loop.protocol
    other = Sender(loop.node(), lambda k: [make_message(protocol.setpoint_frame, protocol.encode_setpoint(
        20.0, 0.0, 5.0, RunMode.RUN, k))], rate_hz=50.0, start_s=1.0)
    log = tmp_path / "two_controllers.mcap"
    try:
        with pytest.raises(ReplayAborted, match="another controller sends on the setpoint message") as info:
            loop.replay(log)
    finally:
        other.stop()
    aborted_with(log, info, "another controller")


def test_a_rogue_feedback_sender_with_valid_checksums_and_a_stuck_counter_is_an_abort(tmp_path, loop):
    """A rogue node sends the speed feedback message with a valid checksum, 200 km/h and its counter stuck
    at 7, at the dyno's rate: some of its frames pass the counter check by chance, but the interleaved
    counters (or the 200 km/h) end the run; it never completes."""
    loop = loop()
    protocol = loop.protocol
    rogue_frame, rogue_data = protocol.feedback_frames(200 / 3.6, 0.0, 0.0, counter=7, running=True)[0]
    rogue = Sender(loop.node(), lambda k: [make_message(rogue_frame, rogue_data)], rate_hz=50.0, start_s=1.0)
    log = tmp_path / "rogue.mcap"
    try:
        with pytest.raises(ReplayAborted, match="feedback from two sources|overspeed") as info:
            loop.replay(log)
    finally:
        rogue.stop()
    aborted_with(log, info, "")


def test_feedback_that_keeps_failing_its_checksum_is_an_abort(tmp_path):
    made = Loop(load_profile(), faults=Faults(corrupt_fraction=0.8, seed=1))
    log = tmp_path / "corrupt.mcap"
    try:
        with pytest.raises(ReplayAborted, match="feedback keeps failing its checks") as info:
            made.replay(log)
    finally:
        made.close()
    aborted_with(log, info, "feedback keeps failing its checks")


def test_second_request_steepens_the_ramp_and_third_stops_at_once(tmp_path):
    made = Loop(load_profile())
    stop = StopRequest()
    log = tmp_path / "three_requests.mcap"
    # cycle time 20 s (60 km/h hold) is 2.5 s real at speedup 8; ramp at 1.5 m/s^2 from 60 km/h takes ~11 s
    # of cycle time (1.4 s real): the second request comes during it, the third a little later
    timers = [threading.Timer(t, stop.request, ("SIGINT", 130)) for t in (2.5, 2.8, 3.0)]
    try:
        for t in timers:
            t.start()
        with pytest.raises(ReplayInterrupted, match="stopped at once") as info:
            made.replay(log, stop=stop)
    finally:
        for t in timers:
            t.cancel()
        made.close()
    assert info.value.exit_code == 130
    run = read_run(log)
    rows = [m for _, m in run.setpoints]
    ramp = np.array([m["speed_mps"] for m in rows if m["phase"] == "ramp-down"])
    steps = -np.diff(ramp) * RATE_HZ / SPEEDUP                 # m/s^2 of cycle time
    assert steps[0] == pytest.approx(RAMP_MPS2, rel=1e-6)
    assert steps.max() == pytest.approx(FASTEST_RAMP_DECEL_MPS2, rel=1e-6)
    assert ramp[-1] > 0                                          # the third request cut the ramp short
    assert rows[-1]["run_mode"] == RunMode.STOP
    events = [e["message"] for _, e in run.events]
    assert any("second stop request" in m for m in events) and any("third stop request" in m for m in events)


def test_supervisor_tells_interleaved_counters_from_lost_frames():
    sup = Supervisor(SupervisionLimits(), 30.0, 16)
    t = 0.0
    for c in [0, 1, 2, 4, 5, 6, 9, 10, 11, 12, 13, 14, 15, 0, 2, 3]:        # losses, wraps: one source
        t += 0.02
        assert sup.counter(t, c) is None
    rogue = Supervisor(SupervisionLimits(), 30.0, 16)
    reasons = [rogue.counter(0.02 * i, c) for i, c in enumerate([3, 4, 7, 5, 7, 6, 7, 7, 8, 7, 9])]
    assert any(r and r.startswith("feedback from two sources") for r in reasons)
