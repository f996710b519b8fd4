"""Benchmark: the python sender against the kernel sender (``replay --sender bcm``) over SocketCAN vcan0.

In one boot of the guest (or on a native vcan0), runs by turns ``dynotools replay --sender python`` and
``--sender bcm`` against ``dynotools dyno-sim --once`` (two processes) at 100 Hz for 30 s of real time,
three runs each; this process listens on vcan0 with its own socket and takes the kernel's receive
timestamp of every setpoint frame. A row gives, per sender,

- frames: setpoint frames on the bus (median); stale: frames whose alive counter repeated the one before
  (the kernel's stale copies after a stall; worst run); skipped: slots the replay counted as skipped;
- the period on the bus (kernel timestamps): p50, p99 and max, each the median over the runs, and the
  worst max of all runs;
- cycle stretched by: how much longer the run phase took in real time than the cycle (the kernel's
  timer re-arms relative to its own latency, so the bcm stream runs a little slow).

After each pair, the bare kernel BCM task of ``bench/bench_socketcan.py`` (python-can ``send_periodic``)
runs as long: the floor, what the machine does to a kernel timer that no Python process feeds. Prints
markdown rows for BENCHMARKS.md:

    python3 bench/bench_bcm_sender.py              # 100 Hz, 30 s, 3 runs per sender
    python3 bench/bench_bcm_sender.py --quick      # 5 s, one run per sender
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests" / "socketcan"))

from bench_socketcan import (FEEDBACK_ID, Listener, replay_against_dyno_sim,  # noqa: E402
                             read_setpoints, run_bcm_case, write_cycle)
from common import machine, today  # noqa: E402

SENDERS = ("python", "bcm")


class CountingListener(Listener):
    """The benchmark's listener, also counting setpoint frames whose alive counter repeats the last one."""

    def __init__(self):
        self.repeats, self._last_counter = 0, None
        super().__init__()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            if msg.arbitration_id == self.arbitration_id:
                self.stamps.append(msg.timestamp)
                counter = msg.data[1] & 0x0F
                self.repeats += counter == self._last_counter
                self._last_counter = counter
            elif msg.arbitration_id == FEEDBACK_ID:
                self.feedback_seen.set()


def run_case(sender: str, rate_hz: float, duration_s: float, folder: Path, index: int) -> dict:
    cycle = write_cycle(folder / f"bench_{duration_s:g}s.csv", duration_s)
    log = folder / f"{sender}_{index}.mcap"
    listener = CountingListener()
    summary = replay_against_dyno_sim(listener, cycle, rate_hz, duration_s, log, "--sender", sender)
    periods_ms = np.diff(listener.stamps) * 1e3
    run_sent_s = [m["sent_s"] for m in read_setpoints(log) if m["phase"] == "run"]
    return {
        "outcome": summary["outcome"], "reason": summary["reason"],
        "frames": len(listener.stamps),
        "stale": listener.repeats,
        "skipped": summary["timing"]["skipped_frames"],
        "p50": float(np.percentile(periods_ms, 50)), "p99": float(np.percentile(periods_ms, 99)),
        "max": float(periods_ms.max()),
        "stretch": (run_sent_s[-1] - run_sent_s[0]) - duration_s,
    }



HEADER = ("| date | machine | bus | sender | rate | real time | runs | frames | stale | skipped | period p50 | "
          "period p99 | period max (median of runs) | worst max | cycle stretched by |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def row(date, machine_text, bus, sender, rate_hz, duration_s, results):
    def med(key):
        return statistics.median(r[key] for r in results)

    aborted = sum(r["outcome"] != "completed" for r in results)
    runs = f"{len(results)}" + (f" ({aborted} aborted)" if aborted else "")
    return (f"| {date} | {machine_text} | {bus} | {sender} | {rate_hz:g} Hz | {duration_s:g} s | {runs} | "
            f"{med('frames'):.0f} | {max(r['stale'] for r in results)} | {med('skipped'):.0f} | "
            f"{med('p50'):.3f} ms | {med('p99'):.3f} ms | {med('max'):.3f} ms | "
            f"{max(r['max'] for r in results):.3f} ms | {med('stretch'):.2f} s |")


def plain_bcm_case(duration_s: float) -> dict:
    """bench_socketcan's kernel BCM task (python-can ``send_periodic``, no Python in the loop)."""
    r = run_bcm_case(100.0, duration_s)
    return {"outcome": "completed", "reason": "", "frames": r["frames"], "stale": 0, "skipped": 0,
            "p50": r["p50"], "p99": r["p99"], "max": r["max"], "stretch": float("nan")}


def bench(runs: int, duration_s: float, machine_text: str, bus: str) -> None:
    results = {sender: [] for sender in (*SENDERS, "plain")}
    with tempfile.TemporaryDirectory(prefix="dynotools-bench-") as name:
        for index in range(runs):
            for sender in SENDERS:      # by turns, so both see the same moments of the machine
                results[sender].append(run_case(sender, 100.0, duration_s, Path(name), index))
                print(f"# {sender} run {index + 1}: {results[sender][-1]}", file=sys.stderr, flush=True)
            results["plain"].append(plain_bcm_case(duration_s))
            print(f"# plain BCM task run {index + 1}: {results['plain'][-1]}", file=sys.stderr, flush=True)
    print(HEADER)
    for sender in SENDERS:
        print(row(today(), machine_text, bus, f"replay --sender {sender}", 100.0, duration_s, results[sender]))
    print(row(today(), machine_text, bus, "kernel BCM task, no Python (reference)", 100.0, duration_s,
              results["plain"]).replace("| nan s |", "| n/a |"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="5 s, one run per sender")
    parser.add_argument("--mode", choices=("auto", "native", "uml"), default="auto",
                        help="where vcan0 comes from (see tests/socketcan/run.py)")
    parser.add_argument("--machine", default=None, help=argparse.SUPPRESS)  # set when re-run in the guest
    parser.add_argument("--here", action="store_true", help=argparse.SUPPRESS)  # vcan0 is here: run
    args = parser.parse_args(argv)
    runs, duration_s = (1, 5.0) if args.quick else (args.runs, 30.0)
    if args.here:
        where = os.environ.get("DYNOTOOLS_SOCKETCAN_MODE", "native")
        bench(runs, duration_s, args.machine or machine(), "vcan0 in UML guest" if where == "uml" else "vcan0")
        return 0

    import run as socketcan_runner

    argv_here = [sys.executable, str(Path(__file__).resolve()), "--here", "--runs", str(runs),
                 "--machine", machine()] + (["--quick"] if args.quick else [])
    result = socketcan_runner.run_on_vcan(argv_here, timeout_s=runs * len(SENDERS) * (duration_s + 90) + 300,
                                          mode=args.mode)
    if result.mode == "skipped":
        print(f"SocketCAN benchmark not run: {result.reason}", file=sys.stderr)
        return 4
    sys.stdout.write(result.output)
    return result.status


if __name__ == "__main__":
    sys.exit(main())
