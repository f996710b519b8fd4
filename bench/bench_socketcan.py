"""Benchmark: setpoint timing over SocketCAN vcan0, replay and dyno-sim as two processes.

For each rate (100 Hz, 1 kHz) and run: ``dynotools dyno-sim --once`` and ``dynotools replay --log`` run as
separate processes on ``vcan0``; this process listens on the bus with its own socket and takes the kernel's
receive timestamp of every setpoint frame. A row gives the medians over the runs of

- frames sent (replay's ``--json`` summary) and *lost*: sent minus received by the listener (worst run;
  vcan itself drops nothing, so a loss is a receiving socket that overflowed while its process stalled —
  the listener's buffer is 8 MiB to keep that rare);
- *skipped*: schedule slots the replay skipped because it was more than a period late;
- the setpoint period as the replay sent them (``perf_counter`` at ``send``): p50, p99, max;
- the period on the bus (kernel receive timestamps of the listener): p99, max;
- drift at end: how late the last frame left against its absolute schedule slot;
- cycle stretched by: how much longer the run phase took in real time than the cycle (the replay advances
  the cycle per frame sent, so skipped slots make the cycle run on later instead of jumping), from the
  MCAP's setpoints (first and last frame in run mode).

For reference, rows ``kernel BCM`` show python-can's ``send_periodic`` on socketcan (the kernel's broadcast
manager sends; no Python in the loop) at the same rates, measured by the same listener; *lost* there counts
the period slots between the first and the last frame that carried no frame.

Where the host has no vcan0 (and cannot make one), the benchmark boots itself inside user-mode Linux with
``tests/socketcan/run.py`` (the ``bus`` column then says ``vcan0 in UML guest``). Prints markdown rows with
date and machine, for BENCHMARKS.md:

    python3 bench/bench_socketcan.py               # 100 Hz for 30 s, 1 kHz for 10 s, 3 runs each
    python3 bench/bench_socketcan.py --quick       # 5 s / 2 s, one run: a smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO / "tests" / "socketcan"))

from common import machine, today, trapezoid_speeds_kmh  # noqa: E402

CHANNEL = "vcan0"
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
SETPOINT_ID = 0x100
FEEDBACK_ID = 0x200
#: generous, so a stall of the guest does not end a run as "feedback lost" (that is tested elsewhere)
FEEDBACK_TIMEOUT_S = 1.0


class Listener:
    """Kernel receive timestamps (s) of the frames with ``SETPOINT_ID``; also notes any feedback."""

    def __init__(self, arbitration_id=SETPOINT_ID):
        import can

        self.bus = can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=False)
        # a large receive buffer, so a stalled listener does not count its own overflow as lost frames
        try:
            self.bus.socket.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 8 << 20)
        except OSError:  # not root: the ordinary limit
            self.bus.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.arbitration_id = arbitration_id
        self.stamps = []
        self.feedback_seen = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            if msg.arbitration_id == self.arbitration_id:
                self.stamps.append(msg.timestamp)
            elif msg.arbitration_id == FEEDBACK_ID:
                self.feedback_seen.set()

    def close(self):
        self._stop.set()
        self._thread.join(5)
        while (msg := self.bus.recv(0.2)) is not None:
            if msg.arbitration_id == self.arbitration_id:
                self.stamps.append(msg.timestamp)
        self.bus.shutdown()


def write_cycle(path: Path, duration_s: float) -> Path:
    """0 -> 50 km/h -> 0 over ``duration_s`` (1 s grid), a trapezoid (:func:`common.trapezoid_speeds_kmh`)."""
    t, v_kmh = trapezoid_speeds_kmh(duration_s)
    path.write_text("time_s,speed_kmh\n" + "".join(f"{ti:g},{vi:.3f}\n" for ti, vi in zip(t, v_kmh)))
    return path


def dynotools(*args):
    return [sys.executable, "-m", "dynotools", *map(str, args)]


def percentiles_ms(periods_s):
    periods = np.asarray(periods_s) * 1e3
    return float(np.percentile(periods, 50)), float(np.percentile(periods, 99)), float(periods.max())


def read_setpoints(path):
    """The /dyno/setpoint messages of a replay's MCAP, read with the mcap reader."""
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        return [json.loads(message.data)
                for _, _, message in make_reader(stream).iter_messages(topics=["/dyno/setpoint"])]


def replay_against_dyno_sim(listener, cycle, rate_hz: float, duration_s: float, log, *options) -> dict:
    """``replay`` of ``cycle`` against ``dyno-sim --once``, two processes on the channel, once ``listener``
    has seen the dyno's feedback; the replay's JSON summary (a RuntimeError if it printed none)."""
    dyno = subprocess.Popen(dynotools("dyno-sim", "--interface", "socketcan", "--channel", CHANNEL, "--once",
                                      "--duration-s", duration_s + 120, "--json"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        if not listener.feedback_seen.wait(120):
            raise RuntimeError("dyno-sim sent no feedback within 120 s")
        replay = subprocess.run(dynotools("replay", cycle, "--interface", "socketcan", "--channel", CHANNEL,
                                          "--rate-hz", rate_hz, "--feedback-timeout-s", FEEDBACK_TIMEOUT_S,
                                          "--log", log, "--json", "--no-progress", *options),
                                capture_output=True, text=True, timeout=duration_s + 120)
        dyno.communicate(timeout=60)
    finally:
        if dyno.poll() is None:
            dyno.kill()
            dyno.communicate()
        listener.close()
    if not replay.stdout.strip():
        raise RuntimeError(f"replay {' '.join(map(str, options))} exited {replay.returncode}: "
                           f"{replay.stderr.strip()}")
    return json.loads(replay.stdout)


def run_replay_case(rate_hz: float, duration_s: float, folder: Path) -> dict:
    cycle = write_cycle(folder / f"bench_{duration_s:g}s.csv", duration_s)
    listener = Listener()
    log = folder / f"bench_{rate_hz:g}.mcap"
    summary = replay_against_dyno_sim(listener, cycle, rate_hz, duration_s, log)
    timing = summary["timing"]
    run_sent_s = [m["sent_s"] for m in read_setpoints(log) if m["phase"] == "run"]
    bus_periods = np.diff(listener.stamps)
    _, bus_p99, bus_max = percentiles_ms(bus_periods)
    return {
        "outcome": summary["outcome"],
        "frames": summary["frames_sent"],
        "lost": summary["frames_sent"] - len(listener.stamps),
        "skipped": timing["skipped_frames"],
        "p50": timing["period_p50_ms"], "p99": timing["period_p99_ms"], "max": timing["period_max_ms"],
        "bus_p99": bus_p99, "bus_max": bus_max,
        "drift": timing["drift_end_ms"],
        "stretch": (run_sent_s[-1] - run_sent_s[0]) - duration_s,
    }


def run_bcm_case(rate_hz: float, duration_s: float) -> dict:
    import can

    period_s = 1.0 / rate_hz
    listener = Listener(arbitration_id=0x101)
    with can.Bus(interface="socketcan", channel=CHANNEL) as sender:
        task = sender.send_periodic(can.Message(arbitration_id=0x101, is_extended_id=False, data=bytes(8)),
                                    period_s)
        time.sleep(duration_s)
        task.stop()
    time.sleep(0.1)
    listener.close()
    stamps = np.asarray(listener.stamps)
    p50, p99, pmax = percentiles_ms(np.diff(stamps))
    expected = int(round((stamps[-1] - stamps[0]) / period_s)) + 1  # slots between first and last frame
    return {
        "outcome": "completed", "frames": len(stamps), "lost": expected - len(stamps), "skipped": 0,
        "p50": p50, "p99": p99, "max": pmax, "bus_p99": p99, "bus_max": pmax,
        "drift": None,  # the BCM has no schedule of its own to drift from
        "stretch": None,
    }


def row(date, machine_text, bus, what, rate_hz, duration_s, results):
    def med(key):
        return statistics.median(r[key] for r in results)

    aborted = sum(r["outcome"] != "completed" for r in results)
    drift = "n/a" if results[0]["drift"] is None else f"{med('drift'):.3f} ms"
    stretch = "n/a" if results[0]["stretch"] is None else f"{med('stretch'):.2f} s"
    runs = f"{len(results)}" + (f" ({aborted} aborted)" if aborted else "")
    return (f"| {date} | {machine_text} | {bus} | {what} | {rate_hz:g} Hz | {duration_s:g} s | {runs} | "
            f"{med('frames'):.0f} | {max(r['lost'] for r in results)} | {med('skipped'):.0f} | "
            f"{med('p50'):.3f} ms | {med('p99'):.3f} ms | {med('max'):.3f} ms "
            f"(worst {max(r['max'] for r in results):.3f}) | "
            f"{med('bus_p99'):.3f} / {med('bus_max'):.3f} ms | {drift} | {stretch} |")


HEADER = ("| date | machine | bus | sender | rate | real time | runs | frames | lost | skipped | period p50 | "
          "period p99 | period max | on the bus p99 / max | drift at end | cycle stretched by |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def bench(runs: int, cases, machine_text: str, bus: str) -> None:
    date = today()
    print(HEADER, flush=True)
    with tempfile.TemporaryDirectory(prefix="dynotools-bench-") as name:
        folder = Path(name)
        for rate_hz, duration_s in cases:
            results = [run_replay_case(rate_hz, duration_s, folder) for _ in range(runs)]
            print(row(date, machine_text, bus, "dynotools replay", rate_hz, duration_s, results), flush=True)
        for rate_hz, duration_s in cases:
            results = [run_bcm_case(rate_hz, min(duration_s, 10.0)) for _ in range(runs)]
            print(row(date, machine_text, bus, "kernel BCM", rate_hz, min(duration_s, 10.0), results), flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="short cases, one run")
    parser.add_argument("--mode", choices=("auto", "native", "uml"), default="auto",
                        help="where vcan0 comes from (see tests/socketcan/run.py)")
    parser.add_argument("--machine", default=None, help=argparse.SUPPRESS)  # set when re-run in the guest
    parser.add_argument("--here", action="store_true", help=argparse.SUPPRESS)  # vcan0 is here: run
    args = parser.parse_args(argv)
    runs = 1 if args.quick else args.runs
    cases = [(100.0, 5.0 if args.quick else 30.0), (1000.0, 2.0 if args.quick else 10.0)]

    if args.here:
        where = os.environ.get("DYNOTOOLS_SOCKETCAN_MODE", "native")
        bus = "vcan0 in UML guest" if where == "uml" else "vcan0"
        bench(runs, cases, args.machine or machine(), bus)
        return 0

    import run as socketcan_runner

    argv_here = [sys.executable, str(Path(__file__).resolve()), "--here", "--runs", str(runs),
                 "--machine", machine()]
    if args.quick:
        argv_here.append("--quick")
    total_s = sum(duration for _, duration in cases) * runs * 2 + 300
    result = socketcan_runner.run_on_vcan(argv_here, timeout_s=total_s, mode=args.mode)
    if result.mode == "skipped":
        print(f"SocketCAN benchmark not run: {result.reason}", file=sys.stderr)
        return 4
    sys.stdout.write(result.output)
    return result.status


if __name__ == "__main__":
    sys.exit(main())
