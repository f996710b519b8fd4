"""What each log format keeps when the replay is killed with SIGKILL mid-run (the README's table).

One replay process writes every format at once (``--log run.mcap --log run.mf4 ...``) on a udp_multicast
bus against the simulated dyno in this process; an independent listener counts the setpoint frames that
went out. After ``kill -9`` each hidden ``.run.*.SUFFIX`` file is read back by the real reader (dynotools'
MCAP reader, python-can's BLF/ASC/TRC/candump readers, asammdf, csv).
"""

import signal
import subprocess
import sys
from pathlib import Path

import can

from dynotools.can import load_profile
from dynotools.can.bus import open_bus
from dynotools.cycle import save_cycle
from dynotools.runs import read_run, unfinished_logs
from rig import BusWatcher, SimulatedDyno, multicast_group, sigkill_when, trapezoid

PROTOCOL = load_profile()
SPEEDUP = 4.0
FORMATS = (".mcap", ".blf", ".asc", ".trc", ".log", ".mf4", ".csv")


def _frames_in(path: Path) -> int | str:
    """Setpoint frames the real reader finds in a killed run's file (or why it finds none)."""
    if path.stat().st_size == 0:
        return "empty"
    if path.suffix == ".mcap":
        return read_run(path).frames["tx"]
    try:
        return sum(1 for m in can.LogReader(path) if m.arbitration_id == PROTOCOL.setpoint_id)
    except Exception as err:   # what a reader says about a file it cannot read
        return f"unreadable: {type(err).__name__}"


def test_what_each_format_keeps_when_the_replay_is_killed(tmp_path):
    group = multicast_group()
    cycle_csv = tmp_path / "long.csv"
    save_cycle(trapezoid(50.0, ramp_s=10, hold_s=60, idle_s=2, name="long"), cycle_csv)   # 85 s: 21 s at speedup 4
    sim_bus, listen_bus = open_bus("udp_multicast", group), open_bus("udp_multicast", group)
    dyno = SimulatedDyno(sim_bus, PROTOCOL, SPEEDUP)
    seen = []          # every setpoint frame that went out on the bus

    def on_frame(msg):
        if msg.arbitration_id == PROTOCOL.setpoint_id:
            seen.append(msg)

    listener = BusWatcher(listen_bus, on_frame)
    logs = [tmp_path / f"run{s}" for s in FORMATS]
    args = [sys.executable, "-m", "dynotools", "replay", str(cycle_csv), "--interface", "udp_multicast",
            "--channel", group, "--speedup", str(SPEEDUP), "--vehicle", "paper", "--no-progress",
            "--feedback-timeout-s", "5", "--connect-timeout-s", "30"]
    for log in logs:
        args += ["--log", str(log)]
    replay = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        err = sigkill_when(replay, lambda: len(seen) >= 1000, 60)   # 10 s of real time into the run
    finally:
        if replay.poll() is None:
            replay.kill()
        listener.stop()
        dyno.close()
        for bus in (sim_bus, listen_bus):
            bus.shutdown()
    assert replay.returncode == -signal.SIGKILL, (len(seen), err)
    sent = len(seen)
    kept = {}
    for log in logs:
        assert not log.exists()
        (partial,) = unfinished_logs(log)
        kept[log.suffix] = _frames_in(partial)
    print(f"\nsetpoint frames sent before SIGKILL: {sent}; kept per format: {kept}")
    # MCAP: all but at most the last second (100 frames at 100 Hz)
    assert sent - 100 <= kept[".mcap"] <= sent
    # the text formats: all but at most what was written since their last flush (half a second)
    for suffix in (".asc", ".trc", ".log"):
        assert isinstance(kept[suffix], int) and sent - 100 <= kept[suffix] <= sent, (suffix, kept)
    # MF4 and CSV are written whole at the end of a run: a killed run leaves their file empty
    assert kept[".mf4"] == kept[".csv"] == "empty"
    # BLF: python-can writes a container when it is full (8 KiB of frames during a run): the last is lost
    assert isinstance(kept[".blf"], int) and sent - 300 <= kept[".blf"] <= sent
