"""Shared helpers for the benchmarks: medians over repeated runs, machine description."""

from __future__ import annotations

import datetime
import os
import platform
import statistics
import time


def machine() -> str:
    """CPU model, cores and Python version of this machine."""
    model = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()} {platform.release()}"


def today() -> str:
    return datetime.date.today().isoformat()


def median_time(func, repeat: int = 7, warmup: int = 1) -> tuple[float, list[float]]:
    """Median wall time of ``func()`` in s over ``repeat`` runs (after ``warmup`` runs), and all runs."""
    for _ in range(warmup):
        func()
    runs = []
    for _ in range(repeat):
        start = time.perf_counter()
        func()
        runs.append(time.perf_counter() - start)
    return statistics.median(runs), runs


def machine_speed_s(repeat: int = 5) -> float:
    """Median wall time in s of a fixed pure-Python workload (a sum over 3 million squares): a witness of
    how fast this shared machine runs at the time of a benchmark (its speed drifts by up to 2x over a day).
    Absolute figures of two runs compare only together with their witnesses."""
    import statistics
    import time

    runs = []
    for _ in range(repeat):
        start = time.perf_counter()
        sum(i * i for i in range(3_000_000))
        runs.append(time.perf_counter() - start)
    return statistics.median(runs)


#: the steepest ramp of :func:`trapezoid_speeds_kmh`, m/s^2: one every vehicle profile can follow
TRAPEZOID_ACCEL_MPS2 = 2.0


def trapezoid_speeds_kmh(duration_s: float, top_kmh: float = 50.0):
    """(time s, speed km/h) on a 1 s grid: 0 -> ``top_kmh`` -> 0 over ``duration_s``, ramps a fifth of it
    but at most :data:`TRAPEZOID_ACCEL_MPS2` (a short run does not reach the top)."""
    import numpy as np

    from dynotools.units import KMH_PER_MPS

    n = int(duration_s) + 1
    t = np.arange(n, dtype=float)
    ramp_s = max(top_kmh / KMH_PER_MPS / TRAPEZOID_ACCEL_MPS2, duration_s / 5)
    return t, np.clip(np.minimum.reduce([t / ramp_s, np.ones(n), (duration_s - t) / ramp_s]), 0, None) * top_kmh
