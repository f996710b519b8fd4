"""Start-up of the command line: a command imports what it needs and nothing else.

``dynotools measures`` needs numpy and click; it must not pay for casadi, fmpy, matplotlib, python-can,
cantools, asammdf or mcap (bench/bench_startup.py times it; this keeps the imports from creeping back).
``dynotools --help`` lists every command with its help from :data:`dynotools.cli.app.COMMANDS`
without importing them, and that table must say what the commands themselves say.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: libraries `measures` does not use (top-level module names)
UNUSED_BY_MEASURES = ("casadi", "fmpy", "matplotlib", "can", "cantools", "asammdf", "mcap")

MEASURES = """
import json, os, sys
from dynotools.cli import main
before = sorted(m for m in sys.modules if m == "numpy" or m.startswith("numpy."))
main(["measures", "nedc_1220"], standalone_mode=False)
print(json.dumps({"numpy_before_main": before, "modules": sorted(sys.modules),
                  "openblas": os.environ.get("OPENBLAS_NUM_THREADS")}))
"""

HELP = """
import inspect, json, sys
from click.testing import CliRunner
from dynotools.cli import main
from dynotools.cli.app import COMMANDS, load_all_commands
lazy = CliRunner().invoke(main, ["--help"]).output
imported = sorted(m for m in sys.modules if m.startswith("dynotools.cli.") and m != "dynotools.cli.app")
load_all_commands()
full = CliRunner().invoke(main, ["--help"]).output
commands = {name: {"module": cmd.callback.__module__,
                   "help": " ".join((cmd.short_help or inspect.cleandoc(cmd.help or "")).split("\\n\\n")[0].split())}
            for name, cmd in main.commands.items()}
print(json.dumps({"lazy": lazy, "full": full, "imported": imported, "commands": commands,
                  "table": {name: {"module": m, "help": h} for name, (m, h) in COMMANDS.items()}}))
"""


def _python(code: str) -> tuple[dict, str]:
    """Run ``code`` in a new interpreter from the tree: (its last stdout line as JSON, its stdout)."""
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                             "MKL_NUM_THREADS")}
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120,
                          env=env)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1]), done.stdout


def test_measures_imports_none_of_the_heavy_libraries():
    result, stdout = _python(MEASURES)
    assert "alpha" in stdout and "nedc_1220" in stdout  # it did run the command
    assert result["numpy_before_main"] == []  # the CLI pins BLAS to one thread before numpy loads
    assert result["openblas"] == "1"
    heavy = sorted({m.split(".")[0] for m in result["modules"]} & set(UNUSED_BY_MEASURES))
    assert heavy == [], f"`dynotools measures` imports {', '.join(heavy)}"


def test_help_lists_every_command_without_importing_them():
    result, _ = _python(HELP)
    assert result["imported"] == []
    assert result["lazy"] == result["full"]  # the same listing as with every command imported
    assert result["table"] == result["commands"]  # the table says what the commands say, where they are
