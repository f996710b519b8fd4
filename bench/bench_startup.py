"""Start-up of the command line: ``python -m dynotools measures nedc_1220`` as a whole process.

Goal: <= 0.12 s. Measured in the same run, by turns (so a loaded machine slows all of them alike):

- ``python -c pass`` and ``python -c "import numpy"``: the interpreter and the one library ``measures``
  cannot do without (the floor), numpy also with ``OPENBLAS_NUM_THREADS=1`` as the command line sets it
  (OpenBLAS then starts no threads when it loads);
- ``measures`` from this tree;
- ``measures`` from a base commit (``--base REV``, default the fork point of this branch and ``main``),
  exported with ``git archive`` into a temporary folder: today's code, which imports every command's
  module (casadi, fmpy, matplotlib, ...) before it runs one.

Bytecode is compiled once into a private cache (``PYTHONPYCACHEPREFIX``, as an installed package has its
``.pyc`` files) and every figure is the median of ``--runs`` wall times (default 20).

    python3 bench/bench_startup.py [--runs N] [--base REV]
"""

from __future__ import annotations

import argparse
import os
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
GOAL_S = 0.12
COMMAND = ["-m", "dynotools", "measures", "nedc_1220"]


def export_tree(rev: str, into: Path) -> Path:
    """The tree at ``rev`` (the package and the data folders it reads in a checkout) unpacked under
    ``into`` (git archive)."""
    archive = into / "base.tar"
    with open(archive, "wb") as handle:
        subprocess.run(["git", "-C", str(TREE), "archive", rev, "dynotools", "cycles", "dbc", "fmus"], stdout=handle, check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into / "base", filter="data")
    return into / "base"


def fork_point() -> str:
    out = subprocess.run(["git", "-C", str(TREE), "merge-base", "HEAD", "main"], capture_output=True, text=True,
                         check=True)
    return out.stdout.strip()


def timed(args, cwd, env, extra_env=None) -> float:
    env = {**env, **(extra_env or {})}
    start = time.perf_counter()
    subprocess.run([sys.executable, *args], cwd=cwd, env=env, stdout=subprocess.DEVNULL, check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--base", default=None, help="git revision of today's code (default: fork point with main)")
    opts = parser.parse_args()
    base_rev = opts.base or fork_point()
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        tmp = Path(tmp)
        base_tree = export_tree(base_rev, tmp)
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
        cases = {
            "python -c pass": (["-c", "pass"], TREE),
            'python -c "import numpy"': (["-c", "import numpy"], TREE),
            'OPENBLAS_NUM_THREADS=1 python -c "import numpy"': (["-c", "import numpy"], TREE,
                                                              {"OPENBLAS_NUM_THREADS": "1"}),
            "dynotools measures nedc_1220 (this tree)": (COMMAND, TREE),
            f"dynotools measures nedc_1220 (base {base_rev[:10]})": (COMMAND, base_tree),
        }
        for case in cases.values():  # compile the bytecode once, outside the timing
            timed(*case[:2], env, *case[2:])
        times = {name: [] for name in cases}
        for _ in range(opts.runs):
            for name, case in cases.items():
                times[name].append(timed(*case[:2], env, *case[2:]))
    load = os.getloadavg()[0]
    print(f"# start-up, {today()}, {machine()}, load average {load:.1f}, median of {opts.runs} runs each\n")
    print("| date | machine | process | median wall s | min wall s |")
    print("|---|---|---|---|---|")
    short = machine().split(",")[0] + f", {os.cpu_count()} cores"
    for name, runs in times.items():
        print(f"| {today()} | {short} | `{name}` | {statistics.median(runs):.3f} | {min(runs):.3f} |")
    new = statistics.median(times["dynotools measures nedc_1220 (this tree)"])
    floor = statistics.median(times['OPENBLAS_NUM_THREADS=1 python -c "import numpy"'])
    print(f"\nmeasures: {new:.3f} s (goal <= {GOAL_S} s: {'met' if new <= GOAL_S else 'not met'}), "
          f"{new - floor:+.3f} s over `import numpy` with one BLAS thread")


if __name__ == "__main__":
    main()
