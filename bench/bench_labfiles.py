"""Benchmark: reading a 3-hour 10 Hz lab cycle as CSV and as MDF4 with ``load_cycle``, beside a plain baseline.

The files are what a test cell exports: a CSV with a BOM, ';' separators, decimal commas, units in the
header and a gear column (``Time [s];Speed [km/h];gear``), and an MF4 written by asammdf with the speed
and the gear on a logger's time base (10 Hz with +-2 ms jitter, so ``load_cycle`` resamples it onto a
uniform 0.1 s step). The baseline does the same conversion with the libraries alone, in the same process:
the ``csv`` module and numpy for the CSV (times and speeds as floats, decimal commas, km/h to m/s), and
asammdf's ``MDF.get`` plus ``numpy.interp`` onto the uniform grid for the MF4.

    python bench/bench_labfiles.py [--hours 3] [--repeat 5] [--json]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import machine, median_time, today  # noqa: E402

RATE_HZ = 10.0
LIMIT_S = 2.0


def lab_trace(hours: float):
    """(times s, speeds km/h, gears) of a repeated WLTC class 3b at 10 Hz over ``hours``."""
    from dynotools.cycle import load_cycle

    cycle = load_cycle("wltc_class3b")
    t = np.arange(int(hours * 3600 * RATE_HZ)) / RATE_HZ
    v = np.interp(t % cycle.duration_s, cycle.time_s, cycle.speed_kmh)
    gear = np.clip((v // 20).astype(int) + 1, 1, 6)
    return t, v, gear


def write_files(folder: Path, hours: float):
    t, v, gear = lab_trace(hours)
    csv_path = folder / "lab_cycle.csv"
    rows = "".join(f"{ti:.1f};{vi:.3f};{g}\n".replace(".", ",") for ti, vi, g in zip(t, v, gear))
    csv_path.write_text("\ufeffTime [s];Speed [km/h];gear\n" + rows, encoding="utf-8")
    from asammdf import MDF, Signal

    jitter = np.random.default_rng(1).uniform(-0.002, 0.002, t.size)
    jitter[0] = 0.0
    logged = t + jitter
    mdf_path = folder / "lab_cycle.mf4"
    mdf = MDF(version="4.10")
    mdf.append([Signal(v, logged, name="VehicleSpeed", unit="km/h"),
                Signal(gear.astype(np.uint8), logged, name="Gear", unit="")], acq_name="logger")
    mdf.save(mdf_path, overwrite=True, compression=1)
    mdf.close()
    return csv_path, mdf_path, t.size


def baseline_csv(path):
    with open(path, encoding="utf-8-sig", newline="") as handle:
        reader = csv.reader(handle, delimiter=";")
        next(reader)
        columns = list(zip(*reader))
    t = np.array([c.replace(",", ".") for c in columns[0]], dtype=float)
    v = np.array([c.replace(",", ".") for c in columns[1]], dtype=float) / 3.6
    return t, v


def baseline_mdf(path):
    from asammdf import MDF

    mdf = MDF(path)
    try:
        signal = mdf.get("VehicleSpeed")
        grid = signal.timestamps[0] + 0.1 * np.arange(int(round((signal.timestamps[-1] - signal.timestamps[0]) / 0.1)))
        return np.interp(grid, signal.timestamps, signal.samples / 3.6)
    finally:
        mdf.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=3.0)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from dynotools.cycle import load_cycle
    from dynotools.labfiles import reading

    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-labfiles-") as folder:
        csv_path, mdf_path, samples = write_files(Path(folder), args.hours)
        with reading(note=lambda text: None):
            cases = [("lab CSV (;, decimal commas, BOM, 3 columns)", csv_path, baseline_csv, "csv + numpy"),
                     ("MF4 (asammdf, 10 Hz logger time base, resampled)", mdf_path, baseline_mdf,
                      "asammdf MDF.get + numpy.interp")]
            for what, path, baseline, baseline_name in cases:
                cycle = load_cycle(path)
                ours, _ = median_time(lambda: load_cycle(path), repeat=args.repeat)
                base, _ = median_time(lambda: baseline(path), repeat=args.repeat)
                rows.append({"date": today(), "machine": machine(), "file": what, "samples": samples,
                             "bytes": path.stat().st_size, "cycle_samples": cycle.n, "dt_s": cycle.dt_s,
                             "load_cycle_s": ours, "baseline": baseline_name, "baseline_s": base,
                             "within_limit": ours <= LIMIT_S})
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print("| date | machine | file | samples | size | load_cycle | baseline | baseline time | <= 2 s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['date']} | {r['machine']} | {r['file']} | {r['samples']} | {r['bytes'] / 2**20:.1f} MiB | "
              f"{r['load_cycle_s']:.3f} s | {r['baseline']} | {r['baseline_s']:.3f} s | "
              f"{'yes' if r['within_limit'] else 'NO'} |")


if __name__ == "__main__":
    main()
