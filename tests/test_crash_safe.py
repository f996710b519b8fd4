"""A replay killed with SIGKILL mid-run leaves an MCAP log that still holds all but the last second.

The replay runs as its own process (``dynotools replay --log``) on a udp_multicast bus; the simulated
dyno (the real FMU) and an independent listener run in this process on their own sockets of the same
bus. The listener's record of every setpoint frame that went out is the reference: the killed run's
log must hold exactly the first frames of that stream, in order, missing at most the last second's.
"""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from cli_runner import run_cli
from rig import BusWatcher, SimulatedDyno, multicast_group, sigkill_when, trapezoid
from dynotools.can import load_profile
from dynotools.can.bus import open_bus
from dynotools.cycle import save_cycle
from dynotools.errors import InputError
from dynotools.runs import SETPOINT_TOPIC, read_run, unfinished_logs

PROTOCOL = load_profile()
SPEEDUP = 4.0
RATE_HZ = 100.0


def setpoint_messages_by_mcap_reader(path):
    """The /dyno/setpoint messages of an unfinished file, read with the mcap package's own reader."""
    channels, out = {}, []
    with open(path, "rb") as handle, pytest.raises(EndOfFile):
        for record in StreamReader(handle, skip_magic=False).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message) and channels.get(record.channel_id) == SETPOINT_TOPIC:
                out.append(json.loads(record.data))
    return out


def test_replay_killed_with_sigkill_leaves_a_log_that_compare_recovers(tmp_path):
    group = multicast_group()
    cycle_csv = tmp_path / "long.csv"
    save_cycle(trapezoid(50.0, ramp_s=10, hold_s=40, idle_s=2, name="long"), cycle_csv)   # 65 s: 16 s at speedup 4
    sim_bus, listen_bus = open_bus("udp_multicast", group), open_bus("udp_multicast", group)
    dyno = SimulatedDyno(sim_bus, PROTOCOL, SPEEDUP)
    heard = []        # (receive time, counter, speed km/h, cycle time s) of every setpoint frame on the bus

    def on_frame(msg):
        if msg.arbitration_id == PROTOCOL.setpoint_id:
            sp = PROTOCOL.decode_setpoint(msg.data)
            heard.append((time.monotonic(), sp.counter, sp.speed_kmh, sp.cycle_time_s))

    listener = BusWatcher(listen_bus, on_frame)
    log = tmp_path / "crash.mcap"
    replay = subprocess.Popen([sys.executable, "-m", "dynotools", "replay", str(cycle_csv), "--interface",
                               "udp_multicast", "--channel", group, "--speedup", str(SPEEDUP), "--rate-hz",
                               str(RATE_HZ), "--log", str(log), "--vehicle", "paper", "--no-progress",
                               "--feedback-timeout-s", "5"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sigkill_when(replay, lambda: sum(f[3] > 0 for f in heard) >= 400, 30)   # 4 s of real time into the run
    finally:
        if replay.poll() is None:
            replay.kill()
        listener.stop()
        dyno.close()
        for bus in (sim_bus, listen_bus):
            bus.shutdown()
    assert replay.returncode == -signal.SIGKILL
    assert not log.exists()                                       # never renamed into place: not complete
    (partial,) = unfinished_logs(log)                             # the hidden .crash.*.mcap beside it

    # every setpoint up to the last flush is in the log, in order, as the independent listener saw it
    assert len(heard) > 400
    run = read_run(partial)
    assert not run.complete and run.summary == {}
    logged = [m for _, m in run.setpoints]
    assert 0 < len(logged) <= len(heard)
    for i, (m, (_, counter, speed_kmh, cycle_time_s)) in enumerate(zip(logged, heard)):
        assert m["counter"] == counter, (i, [x["counter"] for x in logged[max(0, i - 5):i + 5]],
                                         [x[1] for x in heard[max(0, i - 5):i + 5]])
        assert m["speed_kmh"] == pytest.approx(speed_kmh, abs=0.011)
        assert m["cycle_time_s"] == pytest.approx(cycle_time_s, abs=0.051)
    missing = len(heard) - len(logged)
    assert missing <= RATE_HZ * 1.0, f"{missing} setpoints lost: more than the last second"
    lost_s = heard[-1][0] - heard[len(logged) - 1][0]
    assert lost_s <= 1.0
    # the mcap package's own stream reader finds the same messages
    assert setpoint_messages_by_mcap_reader(partial) == logged
    assert len(run.feedback) > 100 and run.attachments and run.info["cycle"] == "long"

    # `dynotools compare` on the unfinished file: a report of the part that was recorded
    proc = run_cli("compare", partial, "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["run"]["outcome"].startswith("incomplete")
    assert report["setpoint_timing"]["frames"] == len(logged)
    reached = report["run"]["cycle_time_reached_s"]
    assert heard[-1][3] - SPEEDUP * 1.0 - 0.5 <= reached <= heard[-1][3] + 0.1
    assert report["drive_quality"]["j2951"]["rmsse_kmh"] < 2.0    # rated over the part that was driven
    assert report["drive_quality"]["target"]["duration_s"] == pytest.approx(reached, abs=1.0)
    errors = np.array([m["speed_error_kmh"] for _, m in run.feedback if m["phase"] == "run"])
    assert np.sqrt(np.mean(errors ** 2)) < 2.0                    # the recovered part is a real run
    # and the missing complete file points to the unfinished one
    with pytest.raises(InputError, match=r"no such file \(the unfinished log .*\.crash\."):
        read_run(log)
