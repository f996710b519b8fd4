"""`dynotools simulate` end to end: the real command line, the real FMU, files written and read back."""

import json
import zipfile

import numpy as np
import pytest

from dynotools.cycle import load_cycle
from dynotools.fmu.build import build_fmu


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory):
    return build_fmu(tmp_path_factory.mktemp("fmu") / "DriverVehicle.fmu")


def test_simulate_writes_the_driven_trace_and_reports(tmp_path, cli, fmu_path):
    out = tmp_path / "driven.csv"
    plot = tmp_path / "run.png"
    done = cli("simulate", "nedc", "--vehicle", "paper", "--fmu", fmu_path, "-o", out, "--plot", plot, "--json",
               "--check")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["verdict"]["feasible"] is True
    assert report["j2951"]["rmsse_kmh"] < 0.5
    assert report["simulation"]["step_s"] == 0.01 and report["simulation"]["n_steps"] == 118000
    assert report["powertrain_limits"] == []
    driven = load_cycle(out)
    target = load_cycle("nedc")
    assert driven.n == target.n and driven.dt_s == target.dt_s
    assert np.abs(driven.speed_kmh - target.speed_kmh).max() < 0.5
    assert out.read_text().startswith("time_s,speed_kmh\n")
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_check_not_feasible_exits_4_and_says_where_and_why(tmp_path, cli, fmu_path):
    done = cli("simulate", "us06", "--vehicle", "weak30kw", "--fmu", fmu_path, "--check")
    assert done.returncode == 4
    assert "verdict: NOT FEASIBLE" in done.stdout
    assert "power limit (30 kW): accelerator floored from t = " in done.stdout
    error_lines = [line for line in done.stderr.splitlines() if line.startswith("dynotools: error:")]
    assert len(error_lines) == 1
    assert "us06 is NOT FEASIBLE for weak30kw: power limit (30 kW)" in error_lines[0]
    assert "Traceback" not in done.stderr
    # without --check the same run reports and exits 0
    plain = cli("simulate", "us06", "--vehicle", "weak30kw", "--fmu", fmu_path, "--quiet")
    assert plain.returncode == 0 and "NOT FEASIBLE" in plain.stdout and plain.stderr == ""


def test_param_and_map_options(cli, fmu_path):
    done = cli("simulate", "ece15", "--fmu", fmu_path, "--param", "driver_ff_gain=0", "--param", "mass_kg=1400",
               "--map", "v_ref=v_ref,v=v", "--step-s", "0.05", "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["simulation"]["parameters"]["mass_kg"] == 1400.0
    assert report["simulation"]["parameters"]["driver_ff_gain"] == 0.0
    assert report["simulation"]["step_s"] == 0.05


@pytest.mark.parametrize("args,needle", [
    (["--map", "v=speed"], "no variable 'speed' for v (mapped to 'speed'); inputs: v_ref, a_ref, driver_enable, grade, a_ff;"),
])
def test_fmu_errors_exit_6_with_one_line(cli, fmu_path, args, needle):
    done = cli("simulate", "ece15", "--fmu", fmu_path, *args)
    assert done.returncode == 6, done.stderr
    assert done.stderr.count("\n") == 1 and needle in done.stderr
    assert done.stdout == ""


def test_unknown_parameter_is_a_bad_option_exit_2(cli, fmu_path):
    done = cli("simulate", "ece15", "--fmu", fmu_path, "--param", "mass=1")
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "--param mass:" in done.stderr and "mass_kg" in done.stderr
    assert done.stdout == ""


def test_parameter_the_model_refuses_at_initialisation_is_a_bad_option_exit_2(cli, fmu_path):
    done = cli("simulate", "ece15", "--fmu", fmu_path, "--param", "mass_kg=0")
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "--param mass_kg: " in done.stderr
    assert done.stderr.rstrip().endswith("refuses it: mass_kg = 0: must be > 0") and done.stdout == ""


def test_parameter_outside_the_declared_range_is_a_bad_option_exit_2(cli, fmu_path):
    done = cli("simulate", "ece15", "--fmu", fmu_path, "--param", "mass_kg=-5")
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1, done.stderr
    assert "--param mass_kg: -5 kg is outside the range of mass_kg" in done.stderr and "(minimum 0 kg)" in done.stderr
    assert done.stdout == ""


def test_unusable_fmu_files_exit_6(tmp_path, cli, fmu_path):
    stripped = tmp_path / "stripped.fmu"
    with zipfile.ZipFile(fmu_path) as src, zipfile.ZipFile(stripped, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item.filename))
    junk = tmp_path / "junk.fmu"
    junk.write_bytes(fmu_path.read_bytes()[:500])
    for path, needle in ((stripped, "no binary for this platform"), (junk, "not an FMU")):
        done = cli("simulate", "ece15", "--fmu", path)
        assert done.returncode == 6 and needle in done.stderr and done.stderr.count("\n") == 1


def test_bad_options_exit_2(cli, fmu_path, tmp_path):
    done = cli("simulate", "ece15", "--fmu", fmu_path, "--step-s", "0")
    assert done.returncode == 2 and "--step-s" in done.stderr
    done = cli("simulate", "ece15", "--fmu", fmu_path, "--map", "v_ref")
    assert done.returncode == 2 and "--map" in done.stderr
    done = cli("simulate", "no_such_cycle", "--fmu", fmu_path)
    assert done.returncode == 2


def test_default_fmu_is_built_into_the_cache_on_first_use(tmp_path, cli):
    cache = tmp_path / "cache"
    done = cli("simulate", "ece15", "--json", env={"XDG_CACHE_HOME": str(cache)})
    assert done.returncode == 0, done.stderr
    built = list((cache / "dynotools" / "fmu").glob("DriverVehicle-*.fmu"))
    assert len(built) == 1
    assert json.loads(done.stdout)["simulation"]["fmu"] == str(built[0])
    info = cli("fmu", "info", "--json", env={"XDG_CACHE_HOME": str(cache)})
    names = {v["name"]: v for v in json.loads(info.stdout)["variables"]}
    assert names["v_ref"]["causality"] == "input" and names["v"]["unit"] == "m/s"
    assert names["mass_kg"]["start"] == "1600"


def test_help_texts(cli):
    done = cli("simulate", "--help")
    assert done.returncode == 0
    for needle in ("--map", "--param", "--step-s", "--check", "NOT FEASIBLE", "Exit codes"):
        assert needle in done.stdout
    assert cli("fmu", "build", "--help").returncode == 0


def test_progress_callback_reports_fractions(fmu_path):
    from dynotools.fmu.simulate import simulate_cycle

    seen = []
    simulate_cycle(load_cycle("ece15"), "paper", fmu_path=fmu_path, progress=seen.append)
    assert 50 <= len(seen) <= 101
    assert seen == sorted(seen) and seen[-1] == 1.0 and seen[0] > 0.0


@pytest.mark.slow
def test_progress_on_stderr_for_a_long_run(cli, fmu_path):
    # 1.8 million steps: several seconds on any machine, so progress shows
    done = cli("simulate", "wltc_class3b", "--fmu", fmu_path, "--step-s", "0.001", "--json")
    assert done.returncode == 0, done.stderr
    assert "simulating wltc_class3b: 100 %" in done.stderr
    assert json.loads(done.stdout)["simulation"]["n_steps"] == 1_800_000
