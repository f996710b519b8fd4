"""The DriverVehicle FMU as FMI 3.0 Co-Simulation: built from the same C model as the FMI 2.0 FMU, valid
for FMPy and for fmu-manipulation-toolbox, run by FmuModel / `simulate --fmu` through FMPy's FMU3Slave,
and equal to the FMI 2.0 FMU on NEDC."""

import ctypes
import json
import re
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from dynotools.cycle import load_cycle
from dynotools.errors import FmuError
from dynotools.fmu import build
from dynotools.fmu.runtime import FmuModel
from dynotools.fmu.simulate import simulate_cycle


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fmu")
    return {v: build.build_fmu(folder / f"DriverVehicle{v}.fmu", fmi_version=v) for v in ("2", "3")}


def fmutool_check(path):
    """fmu-manipulation-toolbox's checker (the FMI XSD schema and the standard's semantic rules)."""
    return subprocess.run([sys.executable, "-m", "fmu_manipulation_toolbox.cli.fmutool", "-input", str(path),
                           "-check"], capture_output=True, text=True, timeout=300)


def test_fmi3_layout_has_its_interface_and_build_description(fmus):
    with zipfile.ZipFile(fmus["3"]) as archive:
        names = set(archive.namelist())
        md = ET.fromstring(archive.read("modelDescription.xml"))
        build_description = ET.fromstring(archive.read("sources/buildDescription.xml"))
    assert f"binaries/{fmpy.platform_tuple}/DriverVehicle{fmpy.sharedLibraryExtension}" in names
    assert {"sources/model.c", "sources/physics.c", "sources/cosimulation.c", "sources/cosimulation.h",
            "sources/fmi3Functions.c"} <= names
    assert "sources/fmi2Functions.c" not in names
    assert md.get("fmiVersion") == "3.0" and md.find("CoSimulation") is not None
    assert {f.get("name") for f in build_description.iter("SourceFile")} == {"model.c", "physics.c",
                                                                            "cosimulation.c", "fmi3Functions.c"}
    with zipfile.ZipFile(fmus["2"]) as archive:
        names2 = set(archive.namelist())
    assert "sources/fmi3Functions.c" not in names2 and "sources/fmi2Functions.c" in names2


def test_fmi2_source_files_list_what_is_compiled():
    """fmpy compiles an FMI 2.0 FMU from <SourceFiles>: they must be the files build.py compiles."""
    md = ET.parse(build.fmu_source_dir() / "modelDescription.xml").getroot()
    listed = {f.get("name") for f in md.iter("File")}
    compiled = {p.name for p in build.interface_sources(build.fmu_source_dir(), "2") if p.suffix == ".c"}
    assert listed == compiled


@pytest.mark.parametrize("version", ["2", "3"])
def test_fmpy_validation_finds_no_problems(fmus, version):
    assert validate_fmu(str(fmus[version])) == []


@pytest.mark.parametrize("version", ["2", "3"])
def test_fmu_manipulation_toolbox_check_passes(fmus, version):
    done = fmutool_check(fmus[version])
    output = done.stdout + done.stderr
    assert done.returncode == 0, output
    assert f"This FMU seems to be compliant with FMI-{version}.0" in output
    assert f"No semantic error against the FMI-{version} standard" in output
    assert "ERROR" not in output


def test_fmu_manipulation_toolbox_check_fails_a_broken_description(fmus, tmp_path):
    """The checker is not a rubber stamp: an output with a start value and initial="calculated" fails."""
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(fmus["3"]) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                data, n = re.subn(rb'(<Float64 name="v" [^>]*?)/>', rb'\1 start="1"/>', data)
                assert n == 1
            dst.writestr(item, data)
    done = fmutool_check(broken)
    assert done.returncode != 0
    assert "ERROR" in done.stdout + done.stderr


def test_fmi3_exports_every_function_of_the_header(fmus, tmp_path):
    header = (build.fmi_headers_dir("3") / "fmi3Functions.h").read_text()
    names = re.findall(r"FMI3_Export\s+fmi3\w+TYPE\s+(fmi3\w+);", header)
    assert len(names) > 70
    with zipfile.ZipFile(fmus["3"]) as archive:
        archive.extractall(tmp_path)
    dll = ctypes.CDLL(str(tmp_path / "binaries" / fmpy.platform_tuple / f"DriverVehicle{fmpy.sharedLibraryExtension}"))
    assert [n for n in names if not hasattr(dll, n)] == []


def test_fmi3_description_renders_the_same_variables(fmus):
    md2 = fmpy.read_model_description(str(fmus["2"]))
    md3 = fmpy.read_model_description(str(fmus["3"]))
    assert md3.fmiVersion == "3.0" and md3.guid == md2.guid
    v3 = {v.name: v for v in md3.modelVariables}
    time = v3.pop("time")
    assert (time.valueReference, time.causality) == (0, "independent")
    assert list(v3) == [v.name for v in md2.modelVariables]
    types = {"Real": "Float64", "Boolean": "Boolean"}
    for v in md2.modelVariables:
        w = v3[v.name]
        assert (w.valueReference, w.causality, w.variability, w.type) == \
               (v.valueReference, v.causality, v.variability, types[v.type]), v.name
        assert (w.unit, w.start, w.min, w.max) == (v.unit, v.start, v.min, v.max), v.name
    assert [u.variable.name for u in md3.outputs] == [u.variable.name for u in md2.outputs]
    assert md3.coSimulation.canGetAndSetFMUstate and md3.coSimulation.canSerializeFMUstate


def test_fmi3_reads_back_its_start_values(fmus):
    md = fmpy.read_model_description(str(fmus["3"]))
    with FmuModel(fmus["3"]) as model:
        assert model.fmi_version == "3.0"
        fmu = model._fmu
        for v in md.modelVariables:
            if v.causality in ("parameter", "input") and v.type == "Boolean":
                assert fmu.getBoolean([v.valueReference]) == [v.start == "true"], v.name
            elif v.causality in ("parameter", "input"):
                assert fmu.getFloat64([v.valueReference])[0] == pytest.approx(float(v.start), rel=1e-12), v.name
        assert fmu.getFloat64([0]) == [0.0]
        model.step(0.5, {"v_ref": 3.0})
        assert fmu.getFloat64([0]) == [0.5]  # time


#: FMPy's methods for the FMU state: get, set, free, serialize, deserialize (FMI 3.0 spells them otherwise)
STATE_METHODS = {"2": ("getFMUstate", "setFMUstate", "freeFMUstate", "serializeFMUstate", "deSerializeFMUstate"),
                 "3": ("getFMUState", "setFMUState", "freeFMUState", "serializeFMUState", "deserializeFMUState")}
#: the first four bytes of a serialized state: which interface made it (cosimulation.c)
STATE_MAGIC = {"2": 0x44560001, "3": 0x44560003}


def state_methods(model, version):
    return [getattr(model._fmu, name) for name in STATE_METHODS[version]]


@pytest.mark.parametrize("version", ["2", "3"])
def test_fmu_state_get_set_and_serialize(fmus, version):
    with FmuModel(fmus[version]) as model:
        get, set_, free, serialize, deserialize = state_methods(model, version)
        for _ in range(100):
            model.step(0.01, {"v_ref": 5.0, "a_ref": 0.0})
        state = get()
        blob = serialize(state)
        first = [model.step(0.01, {"v_ref": 8.0, "a_ref": 1.0})["v"] for _ in range(50)]
        set_(state)
        again = [model.step(0.01, {"v_ref": 8.0, "a_ref": 1.0})["v"] for _ in range(50)]
        restored = deserialize(blob)
        set_(restored)
        third = [model.step(0.01, {"v_ref": 8.0, "a_ref": 1.0})["v"] for _ in range(50)]
        free(state)
        free(restored)
    assert first == again == third
    assert first[-1] > first[0]
    assert struct.unpack_from("<I", blob)[0] == STATE_MAGIC[version]


def test_a_state_of_one_fmi_version_is_refused_by_the_other(fmus):
    """Each interface stamps its states with its own magic number: a state does not cross FMI versions."""
    with FmuModel(fmus["2"]) as two, FmuModel(fmus["3"]) as three:
        get2, _, free2, serialize2, deserialize2 = state_methods(two, "2")
        get3, _, free3, serialize3, deserialize3 = state_methods(three, "3")
        state2, state3 = get2(), get3()
        blob2, blob3 = serialize2(state2), serialize3(state3)
        free2(state2)
        free3(state3)
        assert len(blob2) == len(blob3)
        with pytest.raises(FMICallException, match="fmi2DeSerializeFMUstate"):
            deserialize2(blob3)
        with pytest.raises(FMICallException, match="fmi3DeserializeFMUState"):
            deserialize3(blob2)


def test_fmi3_results_equal_fmi2_on_nedc(fmus):
    cycle = load_cycle("nedc")
    results = {v: simulate_cycle(cycle, "paper", fmu_path=fmus[v]) for v in ("2", "3")}
    two, three = results["2"], results["3"]
    assert two.outputs.keys() == three.outputs.keys()
    for name in two.outputs:
        a, b = two.outputs[name], three.outputs[name]
        scale = max(1.0, float(np.max(np.abs(a))))
        assert float(np.max(np.abs(a - b))) <= 1e-12 * scale, name
    assert float(two.outputs["s"][-1]) == pytest.approx(11013.4, abs=1.0)


def test_fmi3_coasts_with_driver_enable_false(fmus):
    """The Boolean input of the FMI 3.0 FMU through FmuModel.set_inputs (fmi3SetBoolean)."""
    speeds = {}
    for enable in (True, False):
        with FmuModel(fmus["3"], parameters={"v_start_mps": 20.0}) as model:
            for _ in range(20):
                out = model.step(0.5, {"v_ref": 20.0, "a_ref": 0.0, "driver_enable": enable})
            speeds[enable] = out["v"]
            assert model._fmu.getBoolean([3]) == [enable]
    assert speeds[True] == pytest.approx(20.0, abs=0.05)
    assert speeds[False] < 19.0


def test_fmi_version_is_part_of_the_cache_key(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert build.source_hash(fmi_version="3") != build.source_hash(fmi_version="2")
    two, three = build.default_fmu("2"), build.default_fmu("3")
    assert two != three and two.parent == three.parent
    assert "fmi3" in three.name and build.source_hash(fmi_version="3")[:16] in three.name
    assert fmpy.read_model_description(str(three)).fmiVersion == "3.0"
    assert fmpy.read_model_description(str(two)).fmiVersion == "2.0"


def test_unknown_fmi_version_is_one_line_fmu_error(tmp_path):
    with pytest.raises(FmuError, match="FMI version '4'.*builds as FMI 2 or 3"):
        build.build_fmu(tmp_path / "x.fmu", fmi_version="4")
    assert not (tmp_path / "x.fmu").exists()


def test_cli_builds_fmi3_and_simulates_with_it(tmp_path, cli):
    out = tmp_path / "dv3.fmu"
    done = cli("fmu", "build", "--fmi-version", "3", "--out", out, "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["fmi_version"] == "3.0"
    info = cli("fmu", "info", out)
    assert info.returncode == 0 and "FMI 3.0 Co-Simulation" in info.stdout
    done = cli("simulate", "ece15", "--fmu", out, "--json", "--check", "-q")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["verdict"]["feasible"] is True and report["j2951"]["rmsse_kmh"] < 0.5
    bad = cli("fmu", "build", "--fmi-version", "4", "--out", tmp_path / "x.fmu")
    assert bad.returncode == 2 and "--fmi-version" in bad.stderr
