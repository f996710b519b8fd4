"""Benchmark: the replay's setpoint timing against the simulated dyno (FMU) on a python-can bus.

Goals (DESIGN.md, issue "dyno integration"):

- 100 Hz for 60 s of real time: setpoint period jitter (|period - 10 ms|) p99 <= 1 ms, max <= 5 ms,
  no frame lost, drift of the last frame <= 1 ms;
- 1 kHz for 10 s: no frame lost.

Each case runs ``--runs`` times (default 3) with the MCAP log written as in ``dynotools replay --log``;
the row shows the median of each figure over the runs (and the worst max). A third bus, a plain
listener, counts the setpoint frames that arrived ("lost" = sent - arrived; "skipped" = schedule slots
passed without a frame because the process was not running). The last column is the machine's own
lateness (a bare ``time.sleep`` loop, no bus): on a loaded or shared host it bounds what any Python
process can achieve. Prints markdown rows with date and machine:

    python3 bench/bench_replay.py                       # virtual bus
    python3 bench/bench_replay.py --interface socketcan --channel vcan0
    python3 bench/bench_replay.py --quick               # 10 s / 2 s, one run: a smoke test
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from dynotools.can import DynoSim, ReplayOptions, SupervisionLimits, load_profile, open_bus
from dynotools.can.session import make_fmu_model, replay_cycle
from dynotools.cycle import Cycle
from dynotools.units import KMH_PER_MPS
from dynotools.vehicle import load_vehicle

from common import trapezoid_speeds_kmh


def bench_cycle(duration_s: float) -> Cycle:
    """0 -> 50 km/h -> 0 over ``duration_s`` (1 s grid), a trapezoid (:func:`common.trapezoid_speeds_kmh`)."""
    _, v_kmh = trapezoid_speeds_kmh(duration_s)
    return Cycle(f"bench_{int(duration_s)}s", v_kmh / KMH_PER_MPS, 1.0)


class FrameCounter:
    """Counts the frames with one arbitration id that arrive on its own bus."""

    def __init__(self, bus, arbitration_id):
        self.bus, self.arbitration_id = bus, arbitration_id
        self.count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == self.arbitration_id:
                self.count += 1

    def stop(self):
        self._stop.set()
        self._thread.join()
        while (msg := self.bus.recv(timeout=0.2)) is not None:  # what is still queued
            if msg.arbitration_id == self.arbitration_id:
                self.count += 1


def run_case(interface, channel, rate_hz, duration_s, log_dir):
    protocol = load_profile()
    vehicle = load_vehicle("paper")
    cycle = bench_cycle(duration_s)
    model = make_fmu_model(vehicle)
    buses = [open_bus(interface, channel) for _ in range(3)]
    sim = DynoSim(buses[0], protocol, model, speedup=1.0)
    counter = FrameCounter(buses[2], protocol.setpoint_id)
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    sim.ready.wait(5)
    try:
        # a looser watchdog than the default 0.2 s: a stall of this shared machine must not end the measurement;
        # and no speed-error abort: at 1 kHz the simulated dyno shares this process (and its GIL) with the
        # replay and lags behind, and its tracking is not what is measured here
        options = ReplayOptions(rate_hz=rate_hz, feedback_timeout_s=1.0,
                                supervision=SupervisionLimits(speed_error_kmh=1000.0))
        result = replay_cycle(buses[1], protocol, cycle, options,
                              log_path=Path(tempfile.mkdtemp(dir=log_dir)) / f"bench_{rate_hz:g}.mcap",
                              vehicle_name="paper")   # a fresh folder a run: a log is never replaced
    finally:
        sim.stop()
        thread.join(5)
        counter.stop()
        for bus in buses:
            bus.shutdown()
        model.close()
    timing = result.timing()
    return {
        "frames": result.frames_sent,
        "lost": result.frames_sent - counter.count,
        "skipped": timing["skipped_frames"],
        "jitter_p99_ms": timing["jitter_p99_ms"],
        "jitter_max_ms": timing["jitter_max_ms"],
        "drift_end_ms": timing["drift_end_ms"],
        "late": timing["late_frames"],
    }


def sleep_baseline(rate_hz: float, duration_s: float) -> dict:
    """The machine itself: a bare ``time.sleep`` loop to the same absolute schedule, no bus, no threads.

    If this loop is late by milliseconds, so is any Python process on the machine at that moment.
    """
    period = 1.0 / rate_hz
    t0 = time.perf_counter()
    lateness = []
    for k in range(1, int(rate_hz * duration_s) + 1):
        deadline = t0 + k * period
        remaining = deadline - time.perf_counter()
        if remaining > 0:
            time.sleep(remaining)
        lateness.append(time.perf_counter() - deadline)
    late_ms = np.asarray(lateness) * 1e3
    return {"p99_ms": float(np.percentile(late_ms, 99)), "max_ms": float(late_ms.max())}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--interface", default="virtual")
    parser.add_argument("--channel", default=f"bench-{os.getpid()}")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="short cases, one run")
    args = parser.parse_args(argv)
    runs = 1 if args.quick else args.runs
    cases = [(100.0, 10.0 if args.quick else 60.0), (1000.0, 2.0 if args.quick else 10.0)]
    machine = f"{platform.node()} {platform.machine()} {os.cpu_count()} cpu, Python {platform.python_version()}"
    date = datetime.date.today().isoformat()
    print("| date | machine | bus | rate | real time | runs | frames | lost | skipped | late | "
          "jitter p99 | jitter max | drift at end | bare sleep loop lateness p99 / max |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as log_dir:
        for rate_hz, duration_s in cases:
            results = [run_case(args.interface, args.channel, rate_hz, duration_s, log_dir) for _ in range(runs)]

            def med(key):
                return statistics.median(r[key] for r in results)

            base = sleep_baseline(rate_hz, min(duration_s, 10.0))
            print(f"| {date} | {machine} | {args.interface} | {rate_hz:g} Hz | {duration_s:g} s | {runs} | "
                  f"{med('frames'):.0f} | {max(r['lost'] for r in results)} | {med('skipped'):.0f} | "
                  f"{med('late'):.0f} | {med('jitter_p99_ms'):.3f} ms | {med('jitter_max_ms'):.3f} ms "
                  f"(worst {max(r['jitter_max_ms'] for r in results):.3f}) | {med('drift_end_ms'):.3f} ms | "
                  f"{base['p99_ms']:.3f} / {base['max_ms']:.3f} ms |", flush=True)


if __name__ == "__main__":
    main()
