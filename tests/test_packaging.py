"""`pip install .` (not editable) gives a working command with the shipped data inside the package."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(out), str(ROOT)], check=True, capture_output=True, timeout=300)
    wheels = list(out.glob("dynotools-*.whl"))
    assert len(wheels) == 1
    return wheels[0]


def test_wheel_carries_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for cycle in ("nedc_1220", "ftp75", "wltc_class3b", "us06"):
        assert f"dynotools/data/cycles/{cycle}.csv" in names
    assert "dynotools/data/cycles/PROVENANCE.md" in names
    assert {"dynotools/data/cycles/procedures/ftp75_lab.toml", "dynotools/data/cycles/procedures/wltp_class3b.toml"} <= names
    assert "dynotools/data/dbc/dynotools.dbc" in names
    assert "dynotools/vehicles/paper.toml" in names
    assert any(n.startswith("dynotools/data/fmus/DriverVehicle/") and n.endswith(".xml") for n in names)


def test_installed_command_runs_outside_the_tree(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    env = dict(os.environ, PYTHONPATH=str(target), PYTHONDONTWRITEBYTECODE="1")
    result = subprocess.run([sys.executable, "-m", "dynotools", "cycles", "--json"], capture_output=True, text=True,
                            cwd=tmp_path, env=env, timeout=120)
    assert result.returncode == 0, result.stderr
    listing = json.loads(result.stdout)
    assert len(listing) == len(list((ROOT / "cycles").glob("*.csv"))) and {"nedc_1220", "ftp75"} <= {c["name"] for c in listing}
    result = subprocess.run([sys.executable, "-c", "import dynotools, sys; print(dynotools.__file__)"],
                            capture_output=True, text=True, cwd=tmp_path, env=env)
    assert result.stdout.strip().startswith(str(target))
    result = subprocess.run([sys.executable, "-m", "dynotools", "measures", "nedc_1220", "--vehicle", "paper",
                             "--json"], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)[0]["alpha"] == pytest.approx(316.914, rel=1e-4)


def test_installed_package_lets_python_can_read_mcap_logs(wheel, tmp_path):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "dynotools/runs/canreader.py" in names
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    env = dict(os.environ, PYTHONPATH=str(target), PYTHONDONTWRITEBYTECODE="1")
    log = ROOT / "recordings" / "example.mcap"
    count = subprocess.run([sys.executable, "-c", "import can, sys; print(sum(1 for _ in can.LogReader(sys.argv[1])))",
                            str(log)], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    assert count.returncode == 0, count.stderr
    assert int(count.stdout) == 8863
    converted = subprocess.run([sys.executable, "-m", "can.logconvert", str(log), str(tmp_path / "run.asc")],
                               capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    assert converted.returncode == 0, converted.stderr
    import can

    assert sum(1 for _ in can.LogReader(tmp_path / "run.asc")) == 8863
