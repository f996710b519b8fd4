"""How a replay and a simulated dyno end when the disk fills or the operator presses Ctrl-C more than once.

- the log's disk full (a real 96 KiB tmpfs): the replay notices within about a second, says so on stderr
  with the path, ramps down, prints its summary and exits 8; the part already written stays readable;
- dyno-sim given SIGINT twice in a row ends cleanly with its summary (exit 0), not killed by the signal.
"""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dynotools.runs import read_run

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def dynotools(*args):
    return [sys.executable, "-m", "dynotools", *map(str, args)]


def test_a_full_log_disk_ramps_down_and_exits_8_with_the_summary(tmp_path, small_disk):
    channel = f"full-disk-{time.monotonic_ns() % 10**9}"
    bus = ["-i", "udp_multicast", "-c", "239.74.163.9", "--bus-kwargs", f"port={43000 + hash(channel) % 1000}"]
    sim = subprocess.Popen(dynotools("dyno-sim", *bus, "--speedup", 10, "--once", "--duration-s", 120),
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)       # the FMU is loaded
        log = small_disk / "run.mcap"
        t0 = time.monotonic()
        done = subprocess.run(dynotools("replay", "wltc_class3b", *bus, "--speedup", 10, "--log", log, "--json",
                                        "--feedback-timeout-s", 1.0), cwd=ROOT, capture_output=True, text=True,
                              timeout=300)
        elapsed = time.monotonic() - t0
    finally:
        sim.send_signal(signal.SIGINT)
        sim.communicate(timeout=30)
    assert done.returncode == 8, done.stderr
    summary = json.loads(done.stdout)
    assert summary["outcome"] == "aborted" and summary["reason"].startswith("the log cannot be written")
    assert summary["cycle_time_reached_s"] < 1800 and elapsed < 120          # stopped early, not at the end
    error = done.stderr.strip().splitlines()[-1]
    assert error.startswith("dynotools: error: replay aborted at cycle time") and str(log) in error
    assert "Traceback" not in done.stderr
    kept = [p for p in small_disk.iterdir() if p.name.startswith(".run.")]
    assert not log.exists() and len(kept) == 1             # the part written, under its temporary name
    run = read_run(kept[0])
    assert len(run.setpoints) > 100


def test_dyno_sim_given_sigint_twice_ends_cleanly():
    sim = subprocess.Popen(dynotools("dyno-sim", "-i", "virtual", "-c", "twice", "--json"), cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert sim.stderr.readline().startswith("dyno-sim: ")    # it listens: its signal handlers are set
    time.sleep(0.5)
    sim.send_signal(signal.SIGINT)
    sim.send_signal(signal.SIGINT)
    out, err = sim.communicate(timeout=30)
    assert sim.returncode == 0, err
    assert json.loads(out)["stopped_by"] == "SIGINT" and "Traceback" not in err
