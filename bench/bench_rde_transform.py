"""Benchmark of RDE-constrained transformations of WLTC class 3b (goal: build + solve <= 1 s).

Each case is `transform` of wltc_class3b for the paper's vehicle (modes, a_max, alpha, beta, gamma kept),
run in one process: build + solve as the solver report gives them (wall time, median of --runs, after one
warm-up solve that loads the IPOPT plugin), and the whole call with the check of the written cycle, in
wall and in process CPU time (the machine is shared: the CPU time and the 1-minute load average before
and after each case say how much of the wall time was waiting for a core). The
baseline is the same transform without RDE requirements, measured in the same run. The binding case
moves v*a_pos[95] of the urban and motorway bins below the source's (11.23 -> 9, 13.86 -> 12 m^2/s^3)
and the rural RPA above it (0.1146 -> 0.12 m/s^2) together with valid RDE dynamics.

    python3 bench/bench_rde_transform.py [--runs 7] [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import machine, today  # noqa: E402

from dynotools.cycle import load_cycle  # noqa: E402
from dynotools.transform import transform  # noqa: E402

GOAL_S = 1.0
CASES = [
    ("baseline: no RDE requirement", {}, ""),
    ("--rde-dynamics valid", {"rde_valid": True}, "--rde-dynamics valid"),
    ("binding: valid + v*a_pos[95] urban <= 9, motorway <= 12 + RPA rural >= 0.12",
     {"rde_valid": True, "va_pos95_max_m2ps3": {"urban": 9.0, "motorway": 12.0}, "rpa_min_mps2": {"rural": 0.12}},
     "--rde-dynamics valid --va-pos95-max urban=9 --va-pos95-max motorway=12 --rpa-min rural=0.12"),
]


def run_case(cycle, kwargs, runs):
    build, solve, total, cpu = [], [], [], []
    result = None
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        result = transform(cycle, "paper", **kwargs)
        total.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        assert result.ok, result.failures
        build.append(result.report["solver"]["build_s"])
        solve.append(result.report["solver"]["solve_s"])
    solver = result.report["solver"]
    rde = result.report.get("rde")
    va = "" if rde is None else " / ".join(f"{rde[b]['va_pos95_m2ps3']:.2f}" for b in ("urban", "rural", "motorway"))
    rpa = "" if rde is None else " / ".join(f"{rde[b]['rpa_mps2']:.4f}" for b in ("urban", "rural", "motorway"))
    return dict(build=statistics.median(build), solve=statistics.median(solve),
                build_solve=statistics.median(b + s for b, s in zip(build, solve)), total=statistics.median(total),
                cpu=statistics.median(cpu),
                iterations=solver["iterations"], rows=sum(solver["constraint_blocks"].values()), va=va, rpa=rpa,
                runs=[b + s for b, s in zip(build, solve)])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="runs per case (median)")
    parser.add_argument("--quick", action="store_true", help="1 run each (smoke test)")
    args = parser.parse_args(argv)
    runs = 1 if args.quick else args.runs
    cycle = load_cycle("wltc_class3b")
    transform(load_cycle("ece15"), "paper")  # warm-up: loads the IPOPT plugin once
    rows = []
    for label, kwargs, flags in CASES:
        load_before = os.getloadavg()[0]
        r = run_case(cycle, kwargs, runs)
        r["load"] = f"{load_before:.1f}-{os.getloadavg()[0]:.1f}"
        rows.append((label, flags, r))
        print(f"{label}: build+solve {r['build_solve']:.3f} s (runs {', '.join(f'{x:.3f}' for x in r['runs'])})",
              file=sys.stderr)
    print(f"| date | machine | WLTC class 3b (1801 samples), paper vehicle | rows | iterations | build s | solve s | "
          f"build + solve s (median of {runs}) | whole call s | whole call CPU s | load | v*a_pos[95] u/r/m m^2/s^3 | RPA u/r/m m/s^2 | goal |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for label, flags, r in rows:
        goal = "baseline" if not flags else f"<= {GOAL_S:g} s: {'met' if r['build_solve'] <= GOAL_S else 'MISSED'}"
        print(f"| {today()} | {machine()} | {label} | {r['rows']} | {r['iterations']} | {r['build']:.3f} | "
              f"{r['solve']:.3f} | {r['build_solve']:.3f} | {r['total']:.3f} | {r['cpu']:.3f} | {r['load']} | {r['va']} | {r['rpa']} | {goal} |")


if __name__ == "__main__":
    main()
