"""Any FMU through --map, and every way an FMU can be unusable: one line, FmuError, exit code 6.

The broken FMUs are made here from the real DriverVehicle FMU: variables renamed, the binary
stripped, the model description rewritten to Model Exchange, the archive truncated or damaged,
the C model changed to fail during the run."""

import re
import shutil
import zipfile

import numpy as np
import pytest

from dynotools.cycle import KMH_PER_MPS, load_cycle
from dynotools.errors import ArgumentError, FmuError, InputError
from dynotools.fmu.build import build_fmu
from dynotools.fmu.runtime import FmuModel, parse_parameters, parse_variable_map
from dynotools.fmu.simulate import simulate_cycle
from dynotools.resources import fmu_source_dir


@pytest.fixture(scope="module")
def fmu_path(tmp_path_factory):
    return build_fmu(tmp_path_factory.mktemp("fmu") / "DriverVehicle.fmu")


def rewrite_fmu(source, target, edit_xml=None, drop=lambda name: False):
    """Copy an FMU, optionally editing modelDescription.xml and dropping members."""
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if drop(item.filename):
                continue
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml" and edit_xml:
                data = edit_xml(data.decode()).encode()
            dst.writestr(item, data)
    return target


def rename_variables(xml, renames):
    for old, new in renames.items():
        xml, n = re.subn(rf'name="{old}"', f'name="{new}"', xml)
        assert n == 1
    return xml.replace('modelName="DriverVehicle"', 'modelName="UserCar"')


@pytest.fixture(scope="module")
def user_fmu(fmu_path, tmp_path_factory):
    """A 'user' FMU: the same binary with other variable names and no a_ref the tool knows."""
    out = tmp_path_factory.mktemp("user") / "UserCar.fmu"
    return rewrite_fmu(fmu_path, out, lambda x: rename_variables(
        x, {"v_ref": "speed_target", "a_ref": "accel_target", "v": "speed", "F_wheel": "wheel_force"}))


def test_user_fmu_needs_a_map_and_lists_its_variables(user_fmu):
    with pytest.raises(FmuError) as err:
        simulate_cycle(load_cycle("ece15"), "paper", fmu_path=user_fmu)
    message = str(err.value)
    assert "\n" not in message
    assert "no variable 'v_ref' for v_ref" in message and "map it as v_ref=NAME" in message
    assert "inputs: speed_target, accel_target, driver_enable" in message and "outputs: speed, a, s" in message


def test_user_fmu_runs_through_the_map(user_fmu, fmu_path):
    cycle = load_cycle("ece15")
    mapping = parse_variable_map("v_ref=speed_target,v=speed,F_wheel=wheel_force")
    result = simulate_cycle(cycle, "paper", fmu_path=user_fmu, variable_map=mapping)
    assert result.fmu_name == "UserCar"
    assert {"v", "F_wheel", "a", "s"} <= set(result.outputs) and "speed" not in result.outputs
    # a_ref was not mapped, so the driver got no feed-forward: it follows, but less closely
    err_user = np.abs(result.driven.speed_mps - cycle.speed_mps).max()
    assert err_user < 3.0 / KMH_PER_MPS
    full = simulate_cycle(cycle, "paper", fmu_path=user_fmu,
                          variable_map={**mapping, "a_ref": "accel_target"})
    ours = simulate_cycle(cycle, "paper", fmu_path=fmu_path)
    np.testing.assert_allclose(full.driven.speed_mps, ours.driven.speed_mps, atol=1e-12)
    assert np.abs(full.driven.speed_mps - cycle.speed_mps).max() < err_user


def test_map_to_a_missing_variable_or_wrong_causality(fmu_path):
    with pytest.raises(FmuError, match=r"no variable 'speed' for v \(mapped to 'speed'\); inputs: v_ref"):
        FmuModel(fmu_path, variable_map={"v": "speed"})
    with pytest.raises(FmuError, match="variable 'v' for v_ref has causality output, expected input"):
        FmuModel(fmu_path, variable_map={"v_ref": "v"})
    with pytest.raises(InputError, match="unknown role 'speed'"):
        parse_variable_map("speed=v")
    with pytest.raises(InputError, match="not ROLE=NAME"):
        parse_variable_map("v_ref")


def test_unknown_and_bad_parameters(fmu_path):
    # a parameter name the FMU does not have is a bad option (exit 2), listing the ones it has
    with pytest.raises(InputError, match=r"^parameters mass: .* has no Real parameter of that name \(parameters: mass_kg, "):
        FmuModel(fmu_path, parameters={"mass": 1500})
    # outside the min/max the model description declares: a bad option too, before the FMU is instantiated
    with pytest.raises(InputError, match=r"^parameters mass_kg: -5 kg is outside the range of mass_kg that .* "
                                         r"declares \(minimum 0 kg\)"):
        FmuModel(fmu_path, parameters={"mass_kg": -5})
    with pytest.raises(InputError, match=r"^parameters rotating_inertia_factor: 0.5 is outside .* \(minimum 1\)"):
        FmuModel(fmu_path, parameters={"rotating_inertia_factor": 0.5})
    with pytest.raises(InputError, match=r"^parameters brake_hold_fraction: 1.5 is outside .* \(maximum 1\)"):
        FmuModel(fmu_path, parameters={"brake_hold_fraction": 1.5})
    with pytest.raises(InputError, match=r"^parameters driver_tau_s: nan is not a finite number"):
        FmuModel(fmu_path, parameters={"driver_tau_s": float("nan")})
    # inside the declared range but refused by the model itself at initialisation (mass must be > 0; FMI
    # bounds are inclusive): still the caller's value that is wrong, named with what the model says
    with pytest.raises(ArgumentError) as err:
        FmuModel(fmu_path, parameters={"mass_kg": 0})
    assert err.value.argument == "parameters" and err.value.key == "mass_kg"
    assert str(err.value).endswith("refuses it: mass_kg = 0: must be > 0")
    # a value the model refuses that the caller did not give stays a failure of the FMU
    with pytest.raises(FmuError, match="mass_kg = 0: must be > 0"):
        FmuModel(fmu_path, defaults={"mass_kg": 0})
    with pytest.raises(InputError, match="^parameters driver_tau_s: 'fast' is not a number"):
        parse_parameters(["driver_tau_s=fast"])


def test_model_exchange_only(fmu_path, tmp_path):
    def to_model_exchange(xml):
        xml, n = re.subn(r"<CoSimulation.*?</CoSimulation>", '<ModelExchange modelIdentifier="DriverVehicle"/>',
                         xml, flags=re.S)
        assert n == 1
        return xml

    me = rewrite_fmu(fmu_path, tmp_path / "me.fmu", to_model_exchange)
    with pytest.raises(FmuError, match="Model Exchange only; dynotools needs an FMI 2.0 Co-Simulation FMU"):
        FmuModel(me)


def test_missing_binary_for_this_platform(fmu_path, tmp_path):
    stripped = rewrite_fmu(fmu_path, tmp_path / "nobin.fmu", drop=lambda n: n.startswith("binaries/"))
    with pytest.raises(FmuError, match=r"no binary for this platform \(binaries/linux64/DriverVehicle.so is "
                                       r"missing; it has no binaries and sources/"):
        FmuModel(stripped)


def test_corrupt_archives(fmu_path, tmp_path):
    data = fmu_path.read_bytes()
    truncated = tmp_path / "truncated.fmu"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(FmuError, match="not an FMU|corrupt"):
        FmuModel(truncated)
    # damage the compressed binary in the middle: the archive opens, the CRC check fails
    with zipfile.ZipFile(fmu_path) as archive:
        info = archive.getinfo("binaries/linux64/DriverVehicle.so")
    damaged = bytearray(data)
    middle = info.header_offset + 30 + len(info.filename) + info.compress_size // 2
    damaged[middle:middle + 16] = bytes(16)
    bad = tmp_path / "damaged.fmu"
    bad.write_bytes(bytes(damaged))
    with pytest.raises(FmuError, match="corrupt FMU archive"):
        FmuModel(bad)
    text = tmp_path / "text.fmu"
    text.write_text("not a zip")
    with pytest.raises(FmuError, match="not an FMU \\(not a zip archive\\)"):
        FmuModel(text)
    with pytest.raises(InputError, match="no such FMU file"):  # a path typo is bad input (exit 2)
        FmuModel(tmp_path / "missing.fmu")


def test_broken_model_description(fmu_path, tmp_path):
    broken = rewrite_fmu(fmu_path, tmp_path / "xml.fmu", lambda x: x.replace("</ModelVariables>", "", 1))
    with pytest.raises(FmuError, match="cannot read modelDescription.xml") as err:
        FmuModel(broken)
    assert "\n" not in str(err.value)


def test_fmu_that_fails_during_the_run(tmp_path):
    """The C model changed to return fmi2Error from fmi2DoStep once t reaches 5 s."""
    sources = tmp_path / "DriverVehicle"
    shutil.copytree(fmu_source_dir(), sources)
    model_c = sources / "model.c"
    text = model_c.read_text()
    marker = "    n = (long)ceil(step_s / m->substep_s - 1e-9);"
    assert marker in text
    model_c.write_text(text.replace(
        marker, '    if (m->time_s >= 4.999) return fail(message, size, "sensor fault", "time_s", m->time_s);\n' + marker))
    faulty = build_fmu(tmp_path / "faulty.fmu", source_dir=sources)
    with pytest.raises(FmuError) as err:
        simulate_cycle(load_cycle("ece15"), "paper", fmu_path=faulty, step_s=0.1)
    message = str(err.value)
    assert "\n" not in message
    assert message.endswith("fmi2DoStep failed at t = 5.000 s: time_s = 5: sensor fault")
    # the same through FmuModel.step: it raises once, then refuses until reset
    with FmuModel(faulty) as model:
        for _ in range(50):
            model.step(0.1, {"v_ref": 1.0})
        with pytest.raises(FmuError, match="fmi2DoStep \\(error\\) failed at t = 5.000 s: time_s = 5: sensor fault"):
            model.step(0.1, {"v_ref": 1.0})
        with pytest.raises(FmuError, match="failed earlier"):
            model.step(0.1, {"v_ref": 1.0})
        model.reset()
        assert model.time_s == 0.0
        assert model.step(0.5, {"v_ref": 1.0})["v"] > 0.0  # from the brake held at rest to moving off


def test_fmu_model_reset_repeats_the_run(fmu_path):
    with FmuModel(fmu_path, parameters={"mass_kg": 1200.0}) as model:
        first = [model.step(0.02, {"v_ref": 10.0, "a_ref": 0.0})["v"] for _ in range(100)]
        model.reset()
        second = [model.step(0.02, {"v_ref": 10.0, "a_ref": 0.0})["v"] for _ in range(100)]
    assert first == second
    assert model._closed
    with pytest.raises(FmuError, match="closed"):
        model.step(0.02, {"v_ref": 1.0})


def test_bad_input_values_fail_in_the_model(fmu_path):
    with FmuModel(fmu_path) as model:
        with pytest.raises(FmuError, match="v_ref = -1: target speed must be finite and >= 0 m/s"):
            model.step(0.01, {"v_ref": -1.0})
    with FmuModel(fmu_path) as model:
        with pytest.raises(FmuError, match="no input 'throttle'"):
            model.step(0.01, {"throttle": 1.0})
