"""FMUs built by other exporters: pythonfmu and pythonfmu3 (PyPI) make FMI 2.0 and FMI 3.0 Co-Simulation
FMUs from a Python class.

The vehicle here is a first-order speed lag behind the target (`speed_target` in, `speed` out, m/s):
what a user's FMU with its own variable names looks like to `dynotools simulate --fmu --map`. It is
built at test time by `pythonfmu build` (and the same model by `pythonfmu3 build`), driven to a SAE
J2951 rating, and refused with one line naming every role it lacks when the map does not fit it."""

import json
import subprocess
import sys
import textwrap

import fmpy
import pytest

VEHICLE_MODEL = '''
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class LagCar(Fmi2Slave):
    author = "dynotools tests"
    description = "A vehicle whose speed follows the target with a first-order lag"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.speed_target = 0.0  # m/s
        self.speed = 0.0  # m/s
        self.distance = 0.0  # m
        self.lag_s = 0.3
        self.register_variable(Real("speed_target", causality=Fmi2Causality.input))
        self.register_variable(Real("speed", causality=Fmi2Causality.output))
        self.register_variable(Real("distance", causality=Fmi2Causality.output))
        self.register_variable(Real("lag_s", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))

    def do_step(self, current_time, step_size):
        before = self.speed
        self.speed = self.speed_target + (before - self.speed_target) * math.exp(-step_size / self.lag_s)
        self.distance += 0.5 * (before + self.speed) * step_size
        return True
'''


VEHICLE_MODEL_FMI3 = '''
import math

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64


class LagCar3(Fmi3Slave):
    author = "dynotools tests"
    description = "A vehicle whose speed follows the target with a first-order lag"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.time = 0.0
        self.speed_target = 0.0  # m/s
        self.speed = 0.0  # m/s
        self.lag_s = 0.3
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous))
        self.register_variable(Float64("speed_target", causality=Fmi3Causality.input, start=0.0))
        self.register_variable(Float64("speed", causality=Fmi3Causality.output))
        self.register_variable(Float64("lag_s", causality=Fmi3Causality.parameter,
                                       variability=Fmi3Variability.tunable, start=0.3))

    def do_step(self, current_time, step_size):
        self.speed = self.speed_target + (self.speed - self.speed_target) * math.exp(-step_size / self.lag_s)
        return True
'''


def export(tmp_path_factory, tool, model, name):
    """``python -m TOOL build -f model.py``: the FMU the exporter makes of ``model``."""
    folder = tmp_path_factory.mktemp(tool)
    script = folder / f"{name.lower()}.py"
    script.write_text(textwrap.dedent(model))
    done = subprocess.run([sys.executable, "-m", tool, "build", "-f", str(script), "-d", str(folder)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    path = folder / f"{name}.fmu"
    assert path.is_file()
    return path


@pytest.fixture(scope="module")
def lag_car(tmp_path_factory):
    return export(tmp_path_factory, "pythonfmu", VEHICLE_MODEL, "LagCar")


@pytest.fixture(scope="module")
def lag_car3(tmp_path_factory):
    return export(tmp_path_factory, "pythonfmu3", VEHICLE_MODEL_FMI3, "LagCar3")


def test_pythonfmu_builds_an_fmi2_cosimulation_fmu(lag_car):
    md = fmpy.read_model_description(str(lag_car))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None and md.generationTool.startswith("PythonFMU")
    assert {v.name: v.causality for v in md.modelVariables} == {
        "speed_target": "input", "speed": "output", "distance": "output", "lag_s": "parameter"}


def test_simulate_rates_a_pythonfmu_vehicle_with_j2951(lag_car, cli, tmp_path):
    out = tmp_path / "driven.csv"
    done = cli("simulate", "ece15", "--fmu", lag_car, "--map", "v_ref=speed_target,v=speed,s=distance",
               "--param", "lag_s=0.2", "--step-s", "0.1", "-o", out, "--json", "--check", "-q")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["simulation"]["fmu_model"] == "LagCar"
    assert report["simulation"]["parameters"] == {"lag_s": 0.2}  # no vehicle parameter of the same name
    j2951 = report["j2951"]
    # a 0.2 s lag drives ECE 15 well, but not perfectly: the rating sees the lag
    assert 0.01 < j2951["rmsse_kmh"] < 1.0
    assert abs(j2951["er_pct"]) < 2.0 and abs(j2951["dr_pct"]) < 0.5
    assert report["verdict"]["feasible"] is True
    assert report["simulation"]["distance_m"] == pytest.approx(j2951["driven"]["distance_m"], rel=0.01)
    assert report["powertrain_limits"] is None  # the FMU reports no limits
    assert out.read_text().startswith("time_s,speed_kmh\n")


def test_a_slower_pythonfmu_vehicle_rates_worse(lag_car, cli):
    rmsse = {}
    for lag in ("0.2", "2.0"):
        done = cli("simulate", "ece15", "--fmu", lag_car, "--map", "v_ref=speed_target,v=speed",
                   "--param", f"lag_s={lag}", "--step-s", "0.1", "--json", "-q")
        assert done.returncode == 0, done.stderr
        rmsse[lag] = json.loads(done.stdout)["j2951"]["rmsse_kmh"]
    assert rmsse["2.0"] > 5 * rmsse["0.2"]


def test_variables_the_map_lacks_are_named_in_one_line(lag_car, cli):
    done = cli("simulate", "ece15", "--fmu", lag_car)
    assert done.returncode == 6
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr
    message = lines[0]
    assert "no variable 'v_ref' for v_ref (map it as v_ref=NAME)" in message
    assert "no variable 'v' for v (map it as v=NAME)" in message
    assert "inputs: speed_target; outputs: speed, distance; parameters: lag_s" in message


def test_a_map_to_names_the_fmu_does_not_have_is_one_line(lag_car, cli):
    done = cli("simulate", "ece15", "--fmu", lag_car, "--map", "v_ref=speed_set,v=speed,a_ref=accel")
    assert done.returncode == 6
    message = done.stderr.strip()
    assert "\n" not in message
    assert "no variable 'speed_set' for v_ref (mapped to 'speed_set')" in message
    assert "no variable 'accel' for a_ref (mapped to 'accel')" in message
    assert "inputs: speed_target" in message


def test_a_param_the_pythonfmu_vehicle_lacks_is_a_usage_error(lag_car, cli):
    done = cli("simulate", "ece15", "--fmu", lag_car, "--map", "v_ref=speed_target,v=speed",
               "--param", "driver_tau_s=0.8")
    assert done.returncode == 2
    assert "--param driver_tau_s" in done.stderr and "parameters: lag_s" in done.stderr


def test_an_fmi3_fmu_of_another_exporter_rates_as_its_fmi2_twin(lag_car, lag_car3, cli):
    """pythonfmu3's FMI 3.0 FMU of the same lag runs through FMU3Slave and rates as the FMI 2.0 one."""
    assert fmpy.read_model_description(str(lag_car3)).fmiVersion == "3.0"
    reports = {}
    for name, path in (("fmi2", lag_car), ("fmi3", lag_car3)):
        done = cli("simulate", "ece15", "--fmu", path, "--map", "v_ref=speed_target,v=speed", "--param", "lag_s=0.2",
                   "--step-s", "0.1", "--json", "--check", "-q")
        assert done.returncode == 0, done.stderr
        reports[name] = json.loads(done.stdout)
    assert reports["fmi3"]["simulation"]["fmu_model"] == "LagCar3"
    for key in ("rmsse_kmh", "er_pct", "dr_pct", "iwr_pct"):
        assert reports["fmi3"]["j2951"][key] == pytest.approx(reports["fmi2"]["j2951"][key], rel=1e-9, abs=1e-12), key
    assert reports["fmi3"]["j2951"]["rmsse_kmh"] > 0.01
