"""Benchmark of the equivalence transformation (CasADi + IPOPT) on the paper's problems and on long cycles.

For each problem: build + solve time inside one process (median of --runs, after one warm-up solve
that loads the IPOPT plugin), and the whole `dynotools transform` process (median of --cli-runs),
which includes starting Python, importing, loading the plugin, checking and writing the file.
Prints a markdown table (with date and machine) for BENCHMARKS.md; the paper's Matlab fmincon
solved each of its problems in 60-120 s.

    python3 bench/bench_transform.py [--runs 5] [--cli-runs 3] [--quick]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi

from dynotools.cycle import concatenate, load_cycle, resample, save_cycle
from dynotools.measures import compute_measures
from dynotools.transform import transform
from dynotools.vehicle import load_vehicle

GOALS = {"paper": (0.3, 2.0), "ftp75_10hz": (3.0, None), "ftp75_x8": (2.0, None)}


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, Python "
            f"{platform.python_version()}, CasADi {casadi.__version__} (IPOPT + MUMPS)")


def problems(tmp: Path):
    """(key, label, goal key, python kwargs, cycle, CLI args, samples)."""
    paper = load_vehicle("paper")
    nedc = load_cycle("nedc_1220")
    ftp = load_cycle("ftp75")
    e_p3 = 1.2 * compute_measures(nedc, paper).e_recup_j
    ftp10 = resample(ftp, 0.1)
    ftp8 = concatenate([ftp] * 8, "ftp75_x8")
    save_cycle(ftp10, tmp / "ftp75_10hz.csv")
    save_cycle(ftp8, tmp / "ftp75_x8.csv")
    return [
        ("p1", "P1: NEDC-1220 + 70->120 km/h segment at 1071 s", "paper", nedc,
         dict(inserts=[("p1_70_120kmh", 1071)]), ["nedc_1220", "--insert", "p1_70_120kmh@1071"]),
        ("p2a", "P2: FTP-75 -> measures of NEDC", "paper", ftp, dict(like=nedc), ["ftp75", "--like", "nedc_1220"]),
        ("p2b", "P2: NEDC -> measures of FTP-75", "paper", nedc, dict(like=ftp), ["nedc_1220", "--like", "ftp75"]),
        ("p3", "P3: NEDC, E_recup +20 %, P_max <= 40 kW, P_avg = 4.0 kW", "paper", nedc,
         dict(e_recup_j=e_p3, p_max_w=40e3, p_avg_w=4.0e3),
         ["nedc_1220", "--e-recup-change", "+20%", "--p-max-kw", "40", "--p-avg-kw", "4.0"]),
        ("ftp10", "FTP-75 at 10 Hz -> measures of NEDC", "ftp75_10hz", ftp10, dict(like=nedc),
         [str(tmp / "ftp75_10hz.csv"), "--like", "nedc_1220"]),
        ("ftp8", "FTP-75 x 8 at 1 Hz -> measures of NEDC", "ftp75_x8", ftp8, dict(like=nedc),
         [str(tmp / "ftp75_x8.csv"), "--like", "nedc_1220"]),
    ]


def bench_python(cycle, kwargs, runs):
    build, solve, total, iterations = [], [], [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        result = transform(cycle, "paper", **kwargs)
        total.append(time.perf_counter() - t0)
        build.append(result.report["solver"]["build_s"])
        solve.append(result.report["solver"]["solve_s"])
        iterations = result.report["solver"]["iterations"]
        assert result.ok
    bs = [b + s for b, s in zip(build, solve)]
    return dict(build=statistics.median(build), solve=statistics.median(solve), build_solve=statistics.median(bs),
                total=statistics.median(total), iterations=iterations, variables=result.report["solver"]["variables"],
                max_dev=max(abs(v) for k, v in result.report["deviations_pct"].items() if k != "p_max_w"))


def bench_cli(args, runs, tmp):
    """Median wall time of whole ``dynotools transform`` processes, with the bytecode compiled beforehand
    (as ``pip install`` leaves it: one untimed run fills a cache of its own, whatever PYTHONDONTWRITEBYTECODE
    says)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    times = []
    for k in range(runs + 1):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "dynotools", "transform", *args, "-o", str(tmp / "out.csv"),
                               "--quiet"], capture_output=True, text=True, env=env)
        if k > 0:
            times.append(time.perf_counter() - t0)
        if proc.returncode != 0:
            raise SystemExit(f"CLI failed: {proc.stderr}")
    return statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="in-process runs per problem (median)")
    parser.add_argument("--cli-runs", type=int, default=3, help="CLI processes per problem (median)")
    parser.add_argument("--quick", action="store_true", help="1 run each (smoke test)")
    args = parser.parse_args(argv)
    runs, cli_runs = (1, 1) if args.quick else (args.runs, args.cli_runs)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        cases = problems(tmp)
        transform(load_cycle("ece15"), "paper")  # warm-up: loads the IPOPT plugin once
        rows = []
        for key, label, goal_key, cycle, kwargs, cli_args in cases:
            py = bench_python(cycle, kwargs, runs)
            cli = bench_cli(cli_args, cli_runs, tmp)
            rows.append((key, label, goal_key, cycle, py, cli))
            print(f"{label}: build+solve {py['build_solve']:.3f} s, CLI {cli:.2f} s", file=sys.stderr)
    one_hz_ftp = next(r for r in rows if r[0] == "p2a")
    print(f"## Transformation (CasADi + IPOPT), {datetime.date.today().isoformat()}")
    print()
    print(f"Machine: {machine()}. Median of {runs} in-process runs (build = problem + model + IPOPT setup; "
          f"solve = IPOPT) and of {cli_runs} whole `dynotools transform ... --quiet` processes.")
    print()
    print("| problem | samples | variables | iterations | build s | solve s | build + solve s | goal s | whole CLI s "
          "| CLI goal s | max deviation % | paper (fmincon) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for key, label, goal_key, cycle, py, cli in rows:
        goal, cli_goal = GOALS[goal_key]
        goal_text = f"<= {goal:g}"
        paper_text = "60-120 s" if goal_key == "paper" else "-"
        print(f"| {label} | {cycle.n} | {py['variables']} | {py['iterations']} | {py['build']:.3f} | {py['solve']:.3f} "
              f"| {py['build_solve']:.3f} | {goal_text} | {cli:.2f} | {'<= %g' % cli_goal if cli_goal else '-'} "
              f"| {py['max_dev']:.1e} | {paper_text} |")
    print()
    ftp8 = next(r for r in rows if r[0] == "ftp8")
    ratio = (ftp8[4]["build_solve"] / ftp8[3].n) / (one_hz_ftp[4]["build_solve"] / one_hz_ftp[3].n)
    print(f"Growth with length: FTP-75 x 8 takes {ftp8[4]['build_solve'] / one_hz_ftp[4]['build_solve']:.1f} times "
          f"as long as FTP-75 for 8 times the samples ({ratio:.2f} times the time per sample).")


if __name__ == "__main__":
    main()
