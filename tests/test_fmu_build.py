"""Building the DriverVehicle FMU: gcc, zip layout, FMI validation, exported symbols, cache, errors."""

import ctypes
import re
import shutil
import subprocess
import sys
import zipfile

import fmpy
import pytest
from fmpy.validation import validate_fmu

from dynotools.errors import FmuError
from dynotools.fmu import build
from dynotools.resources import fmu_source_dir


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory):
    return build.build_fmu(tmp_path_factory.mktemp("fmu") / "DriverVehicle.fmu")


def _declared_functions():
    """The common and Co-Simulation fmi2 function names declared in fmpy's fmi2Functions.h."""
    header = (build.fmi_headers_dir() / "fmi2Functions.h").read_text()
    names = re.findall(r"FMI2_Export\s+fmi2\w+TYPE\s+(fmi2\w+);", header)
    model_exchange = {"fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
                      "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates",
                      "fmi2GetDerivatives", "fmi2GetEventIndicators", "fmi2GetContinuousStates",
                      "fmi2GetNominalsOfContinuousStates"}
    return [n for n in names if n not in model_exchange]


def test_fmu_layout(fmu_path):
    with zipfile.ZipFile(fmu_path) as archive:
        names = set(archive.namelist())
    assert "modelDescription.xml" in names
    assert f"binaries/{fmpy.platform}/DriverVehicle{fmpy.sharedLibraryExtension}" in names
    assert {"sources/model.c", "sources/model.h", "sources/cosimulation.c", "sources/cosimulation.h",
            "sources/fmi2Functions.c"} <= names


def test_validate_fmu_finds_no_problems(fmu_path):
    assert validate_fmu(str(fmu_path)) == []


def test_every_common_and_cosimulation_function_is_exported(fmu_path, tmp_path):
    names = _declared_functions()
    assert len(names) == 34  # 25 common + 9 Co-Simulation functions of FMI 2.0
    with zipfile.ZipFile(fmu_path) as archive:
        archive.extractall(tmp_path)
    library = tmp_path / "binaries" / fmpy.platform / f"DriverVehicle{fmpy.sharedLibraryExtension}"
    dll = ctypes.CDLL(str(library))
    missing = [n for n in names if not hasattr(dll, n)]
    assert missing == []
    if shutil.which("nm"):
        out = subprocess.run(["nm", "-D", "--defined-only", str(library)], capture_output=True, text=True).stdout
        exported = set(re.findall(r"\bT (fmi2\w+)", out))
        assert set(names) <= exported


def test_model_description_matches_the_binary(fmu_path):
    """Every parameter and input reads back its start value: the value references agree with model.c."""
    from dynotools.fmu.runtime import FmuModel

    md = fmpy.read_model_description(str(fmu_path))
    with FmuModel(fmu_path) as model:
        fmu = model._fmu
        for v in md.modelVariables:
            if v.causality in ("parameter", "input") and v.type == "Boolean":
                assert fmu.getBoolean([v.valueReference])[0] == (v.start in ("true", True)), v.name
            elif v.causality in ("parameter", "input"):
                assert fmu.getReal([v.valueReference])[0] == pytest.approx(float(v.start), rel=1e-12), v.name
    # and the C defaults' road load is Table I of the paper (c_r = 0.013)
    starts = {v.name: float(v.start) for v in md.modelVariables if v.start is not None and v.type == "Real"}
    assert starts["f0_n"] == pytest.approx(1600 * 9.81 * 0.013)
    assert starts["f2_n_per_mps2"] == pytest.approx(0.5 * 1.29 * 0.4 * 2.15)


def test_source_hash_follows_the_sources(tmp_path):
    copy = tmp_path / "DriverVehicle"
    shutil.copytree(fmu_source_dir(), copy)
    assert build.source_hash(copy) == build.source_hash()
    model_c = copy / "model.c"
    model_c.write_text(model_c.read_text() + "\n/* changed */\n")
    assert build.source_hash(copy) != build.source_hash()
    assert build.cached_fmu_path(copy) != build.cached_fmu_path()


def test_default_fmu_builds_once_into_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    first = build.default_fmu()
    assert first.is_file() and first.parent == tmp_path / "cache" / "dynotools" / "fmu"
    assert build.source_hash()[:16] in first.name
    stamp = first.stat().st_mtime_ns
    second = build.default_fmu()
    assert second == first and second.stat().st_mtime_ns == stamp
    assert validate_fmu(str(first)) == []


def test_two_processes_building_at_once_leave_one_good_fmu(tmp_path):
    out = tmp_path / "shared.fmu"
    code = f"from dynotools.fmu.build import build_fmu; build_fmu({str(out)!r})"
    procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(2)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    assert validate_fmu(str(out)) == []
    assert [p.name for p in tmp_path.iterdir()] == ["shared.fmu"]  # no temporary files left


def test_compile_error_is_one_line_fmu_error(tmp_path):
    copy = tmp_path / "DriverVehicle"
    shutil.copytree(fmu_source_dir(), copy)
    model_c = copy / "model.c"
    source = model_c.read_text()
    assert "return physics_road_load_n(m->f0_n," in source
    model_c.write_text(source.replace("return physics_road_load_n(m->f0_n,", "return m->f0_n +* ;", 1))
    out = tmp_path / "broken.fmu"
    with pytest.raises(FmuError) as err:
        build.build_fmu(out, source_dir=copy)
    message = str(err.value)
    assert "\n" not in message and "error" in message and "model.c" in message
    assert not out.exists()


def test_missing_compiler_is_one_line_fmu_error(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-xyz")
    with pytest.raises(FmuError, match="no-such-compiler-xyz.*not found") as err:
        build.build_fmu(tmp_path / "x.fmu")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "x.fmu").exists()


def test_fmu_build_command(tmp_path, cli):
    out = tmp_path / "cli.fmu"
    done = cli("fmu", "build", "--out", out, "--json")
    assert done.returncode == 0, done.stderr
    assert validate_fmu(str(out)) == []
    assert str(out) in done.stdout
    bad = cli("fmu", "build", "--out", tmp_path / "y.fmu", env={"CC": "no-such-compiler-xyz"})
    assert bad.returncode == 6
    assert bad.stderr.count("\n") == 1 and "not found" in bad.stderr
