"""The DriverVehicle FMU's contract as FMI tools read it: documentation/index.html generated from the
variable list, declared ranges on inputs and outputs, driver_enable typed Boolean, and the reference
result on ECE 15 that the built FMU (FMI 2.0 and 3.0) reproduces through fmpy.simulate_fmu."""

import html
import re
import zipfile
from html.parser import HTMLParser

import fmpy
import numpy as np
import pytest

from dynotools.errors import FmuError
from dynotools.fmu import build, reference
from dynotools.fmu.description import read_description
from dynotools.fmu.runtime import FmuModel
from dynotools.resources import fmu_source_dir


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fmu")
    return {v: build.build_fmu(folder / f"DriverVehicle{v}.fmu", fmi_version=v) for v in ("2", "3")}


class _Tables(HTMLParser):
    """Rows of every <table> in a page, as lists of cell texts."""

    def __init__(self):
        super().__init__()
        self.rows, self._row, self._cell = [], None, None

    def handle_starttag(self, tag, attrs):
        if tag == "tr":
            self._row = []
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._row is not None:
            self._row.append("".join(self._cell))
            self._cell = None
        elif tag == "tr":
            self.rows.append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


@pytest.mark.parametrize("version", ["2", "3"])
def test_documentation_page_lists_every_variable_with_unit_and_range(fmus, version):
    with zipfile.ZipFile(fmus[version]) as archive:
        page = archive.read("documentation/index.html").decode("utf-8")
        names = set(archive.namelist())
    assert {"documentation/ece15_input.csv", "documentation/ece15_result.csv", "documentation/README.md"} <= names
    assert page.startswith("<!DOCTYPE html>") and "<title>DriverVehicle</title>" in page
    assert f"this is the FMI {version}.0 build" in page
    # the equations are there (from the README's Vehicle and Driver sections)
    assert "m_eff dv/dt = F_trac - F_brake - F_road(v)" in html.unescape(page)
    assert "F_des = driver_ff_gain" in html.unescape(page)
    parser = _Tables()
    parser.feed(page)
    rows = {r[0]: r for r in parser.rows if r and r[0] != "name"}
    desc = read_description(fmu_source_dir() / "modelDescription.xml")
    assert set(rows) == {v.name for v in desc.variables}
    for v in desc.variables:
        name, vr, typ, unit, start, span, text = rows[v.name]
        want_type = {"Real": "Float64"}.get(v.type, v.type) if version == "3" else v.type
        assert (int(vr), typ, unit, start, text) == (v.value_reference, want_type, v.unit, v.start or "",
                                                     v.description)
    assert rows["pedal_acc"][5] == "0 .. 1" and rows["mass_kg"][5] == "0 .. 1e+06"
    assert rows["v"][5] == "0 .. inf" and rows["v"][3] == "m/s"
    for link in re.findall(r'href="([^"]+)"', page):
        assert f"documentation/{link}" in names, link


def test_inputs_and_outputs_declare_their_ranges(fmus):
    md = fmpy.read_model_description(str(fmus["2"]))
    v = {x.name: x for x in md.modelVariables}
    for name in ("pedal_acc", "pedal_brake", "limit_power", "limit_force", "limit_brake"):
        assert (v[name].min, v[name].max) == ("0", "1"), name
    for name in ("v_ref", "v", "s", "E_traction", "E_brake", "F_available"):
        assert v[name].min == "0", name
    assert (v["grade"].min, v["grade"].max) == ("-1", "1")
    for x in md.modelVariables:  # every parameter has both bounds
        if x.causality == "parameter":
            assert x.min is not None and x.max is not None, x.name


def test_a_run_stays_inside_the_declared_output_ranges(fmus):
    from dynotools.cycle import load_cycle
    from dynotools.fmu.simulate import simulate_cycle

    md = fmpy.read_model_description(str(fmus["2"]))
    result = simulate_cycle(load_cycle("us06"), "weak30kw", fmu_path=fmus["2"], step_s=0.1)
    checked = 0
    for x in md.modelVariables:
        if x.causality == "output" and x.name in result.outputs:
            values = result.outputs[x.name]
            if x.min is not None:
                assert values.min() >= float(x.min) - 1e-12, x.name
            if x.max is not None:
                assert values.max() <= float(x.max) + 1e-12, x.name
            checked += 1
    assert checked == 14
    assert result.outputs["limit_power"].max() > 0  # the weak car hits a limit: the ranges were exercised


@pytest.mark.parametrize("version", ["2", "3"])
def test_driver_enable_is_a_boolean_with_its_value_reference(fmus, version):
    md = fmpy.read_model_description(str(fmus[version]))
    enable = next(x for x in md.modelVariables if x.name == "driver_enable")
    assert (enable.type, enable.valueReference, enable.causality, enable.start) == ("Boolean", 3, "input", "true")
    with FmuModel(fmus[version]) as model:
        fmu = model._fmu
        fmu.setBoolean([3], [False])
        assert fmu.getBoolean([3]) == [False]
        real_get = fmu.getReal if version == "2" else fmu.getFloat64
        with pytest.raises(Exception):
            real_get([3])  # no Real with value reference 3
    assert any("driver_enable" in m and "is not a" in m for m in model.messages)


def test_a_real_driver_enable_from_an_old_caller_still_coasts(fmus):
    """set_inputs takes 0/1 for the Boolean role too (dynotools.fmu.coastdown passes floats)."""
    ends = []
    for enable in (1.0, 0.0):
        with FmuModel(fmus["2"], parameters={"v_start_mps": 20.0}) as model:
            for _ in range(20):
                out = model.step(0.5, {"v_ref": 20.0, "a_ref": 0.0, "driver_enable": enable})
        ends.append(out["v"])
    assert ends[0] == pytest.approx(20.0, abs=0.05) and ends[1] < 19.0


def test_reference_inputs_are_what_simulate_sends():
    shipped = reference.read_csv(fmu_source_dir() / "reference" / reference.INPUT_FILE)
    made = reference.reference_inputs()
    assert shipped.dtype.names == made.dtype.names == ("time", "v_ref", "a_ref", "driver_enable", "grade", "a_ff")
    for name in shipped.dtype.names:
        assert np.array_equal(shipped[name], made[name]), name
    assert shipped["time"][-1] == 195.0 and shipped["v_ref"].max() == pytest.approx(50 / 3.6)


@pytest.mark.parametrize("version", ["2", "3"])
def test_built_fmu_reproduces_the_shipped_reference_result(fmus, version):
    folder = fmu_source_dir() / "reference"
    inputs = reference.read_csv(folder / reference.INPUT_FILE)
    expected = reference.read_csv(folder / reference.RESULT_FILE)
    got = reference.run_reference(fmus[version], inputs, outputs=expected.dtype.names[1:])
    assert np.array_equal(got["time"], expected["time"])
    for name in expected.dtype.names[1:]:
        scale = max(1.0, float(np.max(np.abs(expected[name]))))
        assert float(np.max(np.abs(got[name] - expected[name]))) <= 1e-9 * scale, name
    # the reference is a real drive of ECE 15: the distance of the cycle, the brake held at the stops
    from dynotools.cycle import load_cycle

    cycle = load_cycle(reference.REFERENCE_CYCLE)
    distance_m = float(np.sum(0.5 * (cycle.speed_mps[1:] + cycle.speed_mps[:-1])) * cycle.dt_s)
    assert float(expected["s"][-1]) == pytest.approx(distance_m, rel=0.005)
    assert float(expected["pedal_brake"].max()) > 0.2


def test_reference_csv_reads_back_bit_for_bit(tmp_path):
    rows = reference.reference_inputs()
    reference.write_csv(tmp_path / "in.csv", rows)
    back = reference.read_csv(tmp_path / "in.csv")
    assert all(np.array_equal(rows[n], back[n]) for n in rows.dtype.names)


def test_description_of_another_fmi_version_is_refused(tmp_path):
    bad = tmp_path / "modelDescription.xml"
    bad.write_text('<fmiModelDescription fmiVersion="3.0" modelName="X" instantiationToken="t"/>')
    with pytest.raises(FmuError, match="expected an FMI 2.0 Co-Simulation model description"):
        read_description(bad)


@pytest.mark.parametrize("version, real", [("2", "Real"), ("3", "Float64")])
def test_a_boolean_mapped_to_a_speed_role_is_refused(fmus, version, real):
    with pytest.raises(FmuError, match=f"variable 'driver_enable' for v_ref is Boolean, expected {real}$"):
        FmuModel(fmus[version], variable_map={"v_ref": "driver_enable"})
