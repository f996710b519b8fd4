"""Sweep throughput: ``dynotools sweep --simulate`` on a local Dask cluster, warm FMUs against today's code.

Both codes run the same sweep in the same run, by turns, each on its own fresh cluster: a ``dask
scheduler`` process and a ``dask worker`` process with ``--nworkers`` worker processes of one thread
each (through the nanny, Dask's default), and the ``dynotools sweep ... --dask-scheduler ADDRESS``
process, all importing the code under test from their tree:

- this tree: one FMU instance per worker, reset between pairs (``warm_instances``);
- today's code: the base commit (``--base REV``, default the fork point of this branch and ``main``)
  exported with ``git archive``: a new FMU instance (unpack, load, instantiate) for every pair.

With ``--local`` the same two codes also run the sweep on a local process pool (``--workers``), where
today's workers are forked with the parent's multi-threaded BLAS and this tree's are spawned with one
BLAS thread.

The sweep: ``--pairs`` cycle x vehicle pairs (default 500): ECE 15 speed-scaled by distinct factors
(0.80 .. 1.10, one CSV each) x the vehicles ``paper`` and ``weak30kw``, FMU check at the default 10 ms
step. Pairs per second = pairs / wall time of the whole ``sweep`` process (start-up included). CPU
time: all the processes of the configuration (scheduler, workers, sweep), from their rusage; on a
machine that others load too it is the steadier figure. ``--rounds N`` repeats the comparison with the
order of the two codes swapped each round (base first in odd rounds).

    python3 bench/bench_sweep_dask.py [--pairs 500] [--nworkers 2] [--rounds 1] [--local] [--base REV]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, today  # noqa: E402

TREE = Path(__file__).resolve().parent.parent
VEHICLES = ["paper", "weak30kw"]


def export_tree(rev: str, into: Path) -> Path:
    """The package and its data folders at ``rev``, unpacked under ``into`` (git archive)."""
    archive = into / "base.tar"
    with open(archive, "wb") as handle:
        subprocess.run(["git", "-C", str(TREE), "archive", rev, "dynotools", "cycles", "dbc", "fmus"],
                       stdout=handle, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into / "base", filter="data")
    return into / "base"


def fork_point() -> str:
    return subprocess.run(["git", "-C", str(TREE), "merge-base", "HEAD", "main"], capture_output=True, text=True,
                          check=True).stdout.strip()


def write_cycles(folder: Path, n: int) -> list[str]:
    """``n`` ECE 15 cycles, speeds scaled by distinct factors in 0.80 .. 1.10 (one CSV each)."""
    import numpy as np

    from dynotools.cycle import load_cycle

    base = load_cycle("ece15")
    folder.mkdir(parents=True)
    paths = []
    for k, factor in enumerate(np.linspace(0.80, 1.10, n)):
        path = folder / f"ece15_x{k:04d}.csv"
        rows = "".join(f"{t:g},{v:.4f}\n" for t, v in zip(base.time_s, base.speed_mps * 3.6 * factor))
        path.write_text("time_s,speed_kmh\n" + rows)
        paths.append(str(path))
    return paths


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def environment(tree: Path, tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "PYTHONPATH")}
    env["PYTHONPATH"] = str(tree)  # ahead of the editable install's path
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    return env


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def sweep_args(cycles, out: Path) -> list[str]:
    return [sys.executable, "-m", "dynotools", "sweep", "--cycles", ",".join(cycles), "--vehicles",
            ",".join(VEHICLES), "--simulate", "-q", "-o", str(out)]


def run_on_dask(tree: Path, tmp: Path, cycles, nworkers: int, label: str) -> dict:
    env = environment(tree, tmp)
    scheduler_file = tmp / f"scheduler-{label}.json"
    cpu0 = children_cpu_s()
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--port", "0",
                                  "--no-dashboard", "--scheduler-file", str(scheduler_file)], cwd=tree, env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers",
                                   str(nworkers), "--nthreads", "1", "--no-dashboard"], cwd=tree, env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        blas = wait_for_workers(address, nworkers)
        out = tmp / f"out-dask-{label}"
        started = time.perf_counter()
        done = subprocess.run([*sweep_args(cycles, out), "--dask-scheduler", address], cwd=tree, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - started
        if done.returncode != 0:
            raise SystemExit(f"{label}: sweep failed: {done.stderr.strip()}")
    finally:
        if worker is not None:
            stop(worker)
        stop(scheduler)
    return {"wall_s": wall, "cpu_s": children_cpu_s() - cpu0, "rows": read_rows(out), "blas": blas}


def wait_for_workers(address: str, n: int) -> str:
    """Wait until ``n`` workers are up; their OPENBLAS_NUM_THREADS (as Dask's nanny set it)."""
    from distributed import Client

    with Client(address, timeout=60) as client:
        client.wait_for_workers(n, timeout=120)
        values = client.run(lambda: os.environ.get("OPENBLAS_NUM_THREADS"))
    return ",".join(sorted({str(v) for v in values.values()}))


def run_local(tree: Path, tmp: Path, cycles, workers: int, label: str) -> dict:
    env = environment(tree, tmp)
    out = tmp / f"out-local-{label}"
    cpu0 = children_cpu_s()
    started = time.perf_counter()
    done = subprocess.run([*sweep_args(cycles, out), "--workers", str(workers)], cwd=tree, env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"{label}: sweep failed: {done.stderr.strip()}")
    return {"wall_s": wall, "cpu_s": children_cpu_s() - cpu0, "rows": read_rows(out), "blas": "-"}


def read_rows(out: Path) -> list[str]:
    return (out / "results.csv").read_text().splitlines()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=500)
    parser.add_argument("--nworkers", type=int, default=2)
    parser.add_argument("--local", action="store_true", help="also compare on a local process pool")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--base", default=None)
    opts = parser.parse_args()
    base_rev = opts.base or fork_point()
    n_cycles = -(-opts.pairs // len(VEHICLES))
    pairs = n_cycles * len(VEHICLES)
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-sweep-dask-") as tmp:
        tmp = Path(tmp)
        base_tree = export_tree(base_rev, tmp)
        cycles = write_cycles(tmp / "cycles", n_cycles)
        trees = {f"base {base_rev[:10]} (cold FMU per pair)": base_tree,
                 "this tree (warm FMU per worker)": TREE}
        for name, tree in trees.items():  # compile the bytecode and build the FMU once, outside the timing
            run_local(tree, tmp, cycles[:1], 1, "warmup")
            subprocess.run(["rm", "-rf", str(tmp / "out-local-warmup")], check=True)
        runs = [("dask", run_on_dask)] + ([("local", run_local)] if opts.local else [])
        for round_no in range(1, opts.rounds + 1):
            order = list(trees.items()) if round_no % 2 else list(trees.items())[::-1]
            for executor, run in runs:
                for name, tree in order:
                    label = f"{executor}-{'base' if tree == base_tree else 'new'}-{round_no}"
                    result = run(tree, tmp, cycles, opts.nworkers, label)
                    result["round"] = round_no
                    results.append((executor, name, result))
                    print(f"round {round_no} {executor} {name}: {result['wall_s']:.1f} s wall, "
                          f"{result['cpu_s']:.1f} s CPU, load {os.getloadavg()[0]:.1f}", file=sys.stderr)
    print(f"# sweep --simulate, {pairs} pairs ({n_cycles} cycles x {len(VEHICLES)} vehicles), {today()}, "
          f"{machine()}, {opts.nworkers} workers x 1 thread, load average {os.getloadavg()[0]:.1f}\n")
    print("| date | machine | executor | code | round | pairs | wall s | pairs/s | CPU s | CPU ms/pair "
          "| worker OPENBLAS_NUM_THREADS |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    short = machine().split(",")[0] + f", {os.cpu_count()} cores"
    for executor, name, r in results:
        print(f"| {today()} | {short} | {executor} | {name} | {r['round']} | {pairs} | {r['wall_s']:.1f} | "
              f"{pairs / r['wall_s']:.2f} | {r['cpu_s']:.1f} | {1000 * r['cpu_s'] / pairs:.0f} | {r['blas']} |")
    for executor in sorted({e for e, _, _ in results}):
        base = [r for e, n, r in results if e == executor and n.startswith("base")]
        new = [r for e, n, r in results if e == executor and not n.startswith("base")]
        same = all(r["rows"] == base[0]["rows"] for r in base + new)
        wall = statistics.median(r["wall_s"] for r in base) / statistics.median(r["wall_s"] for r in new)
        cpu = statistics.median(r["cpu_s"] for r in base) / statistics.median(r["cpu_s"] for r in new)
        print(f"\n{executor}: this tree {wall:.2f}x the pairs/s of the base (median wall times), "
              f"{cpu:.2f}x the pairs per CPU second; results.csv {'identical' if same else 'DIFFERENT'}")


if __name__ == "__main__":
    main()
