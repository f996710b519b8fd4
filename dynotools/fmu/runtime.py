"""Run one FMI 2.0 or FMI 3.0 Co-Simulation FMU step by step with FMPy.

:class:`FmuModel` opens an FMU (the DriverVehicle FMU by default, or a user's FMU with a speed input
and a speed output), sets its parameters, initializes it and then advances it by value::

    with FmuModel(parameters=vehicle_parameters(load_vehicle("paper"))) as model:
        out = model.step(0.01, {"v_ref": 10.0, "a_ref": 0.5})
        out["v"], out["F_wheel"], model.time_s

Variables are addressed by *role*: the inputs ``v_ref`` (target speed, m/s), ``a_ref`` (target
acceleration, m/s^2), ``driver_enable`` and the outputs ``v``, ``a``, ``s``, ``F_wheel``, ``P_wheel``,
``pedal_acc``, ``pedal_brake``. A role is the FMU variable of the same name unless ``variable_map``
maps it to another (``{"v_ref": "speed_target", "v": "speed"}``). ``v_ref`` and ``v`` are required;
the other roles are used when the FMU has them. The speed and acceleration roles are Real (FMI 2.0)
or Float64 (FMI 3.0) variables; ``driver_enable`` is a Boolean (the DriverVehicle FMU's; a user's
FMU may have a Real one) and takes True/False (or 1/0). Every problem with the FMU (not a zip, Model
Exchange only, no binary for this platform, a missing variable, a failing FMI call) is an
:class:`~dynotools.errors.FmuError` with one line that names the FMU.

Inside :func:`warm_instances` a thread keeps its FMU instances warm: closing an :class:`FmuModel`
terminates the instance and keeps it, and the next :class:`FmuModel` of the same FMU file in that thread
resets it (fmi2Reset / fmi3Reset: every variable back to its start value) and initializes it with its
own parameters, instead of unpacking the archive, loading the binary and instantiating again. A sweep's
worker drives all its cycles on one instance this way (:mod:`dynotools.pipelines.sweep`).
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import math
import re
import shutil
import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path

from ..errors import ArgumentError, FmuError, InputError
from ..vehicle import Vehicle, powertrain_limits

INPUT_ROLES = ("v_ref", "a_ref", "a_ff", "driver_enable")
OUTPUT_ROLES = ("v", "a", "s", "F_wheel", "P_wheel", "pedal_acc", "pedal_brake")
REQUIRED_ROLES = ("v_ref", "v")
ROLE_UNITS = {"v_ref": "m/s", "a_ref": "m/s^2", "a_ff": "m/s^2 (the driver's feed-forward)", "driver_enable": "true = driver on, false = pedals released",
              "v": "m/s", "a": "m/s^2", "s": "m", "F_wheel": "N", "P_wheel": "W", "pedal_acc": "0..1",
              "pedal_brake": "0..1"}

#: the FMI versions FmuModel runs (Co-Simulation)
FMI_VERSIONS = ("2.0", "3.0")
#: variable types that hold a float64, by FMI version's naming
REAL_TYPES = ("Real", "Float64")
#: roles that are Booleans in the DriverVehicle FMU (a user's FMU may declare them Real)
BOOLEAN_ROLES = ("driver_enable",)
#: the FMI functions behind FmuModel's calls, for messages
FMI_FUNCTIONS = {
    "2.0": {"set_real": "fmi2SetReal", "get_real": "fmi2GetReal", "set_boolean": "fmi2SetBoolean",
            "do_step": "fmi2DoStep", "instantiate": "fmi2Instantiate", "reset": "fmi2Reset",
            "enter_init": "fmi2EnterInitializationMode", "exit_init": "fmi2ExitInitializationMode"},
    "3.0": {"set_real": "fmi3SetFloat64", "get_real": "fmi3GetFloat64", "set_boolean": "fmi3SetBoolean",
            "do_step": "fmi3DoStep", "instantiate": "fmi3InstantiateCoSimulation", "reset": "fmi3Reset",
            "enter_init": "fmi3EnterInitializationMode", "exit_init": "fmi3ExitInitializationMode"},
}
#: FMI status codes
#: the most an FMU may hold unpacked: its archive is refused above this (a zip bomb), before extraction
MAX_FMU_UNPACKED_BYTES = 512 * 1024 * 1024
_FMI_STATUS = {0: "OK", 1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}


# --------------------------------------------------------------------------------------------- parameters

def vehicle_parameters(vehicle: Vehicle) -> dict[str, float]:
    """DriverVehicle FMU parameters (name -> SI value) of a vehicle.

    Road load and mass are taken as they are. Limits the vehicle file leaves out are derived by
    :func:`dynotools.vehicle.powertrain_limits`: tractive force ``m_eff a_max(0) + f0`` (the launch the
    a_max law asks for), power :func:`~dynotools.vehicle.implied_max_power_w`, brake force ``m g`` (1 g).
    The driver parameters keep the FMU's start values (``driver_tau_s`` 0.5 s, ``driver_ti_s`` 4 s, ...) unless given in ``parameters``.
    """
    limits = powertrain_limits(vehicle)
    force, power, brake = limits.max_tractive_force_n, limits.max_power_w, limits.max_brake_force_n
    return {
        "mass_kg": float(vehicle.mass_kg),
        "rotating_inertia_factor": float(vehicle.rotating_inertia_factor),
        "f0_n": float(vehicle.f0_n),
        "f1_n_per_mps": float(vehicle.f1_n_per_mps),
        "f2_n_per_mps2": float(vehicle.f2_n_per_mps2),
        "max_tractive_force_n": float(force),
        "max_power_w": float(power),
        "max_brake_force_n": float(brake),
    }


def parse_variable_map(text: str | None) -> dict[str, str]:
    """``"v_ref=NAME,a_ref=NAME,v=NAME"`` -> ``{"v_ref": "NAME", ...}`` (roles checked)."""
    if not text:
        return {}
    mapping = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        role, sep, name = item.partition("=")
        role, name = role.strip(), name.strip()
        if not sep or not role or not name:
            raise ArgumentError("variable_map", f"{item!r} is not ROLE=NAME (e.g. v_ref=speed_target,v=speed)")
        if role not in INPUT_ROLES + OUTPUT_ROLES:
            raise ArgumentError("variable_map", f"unknown role {role!r} (roles: {', '.join(INPUT_ROLES + OUTPUT_ROLES)})")
        mapping[role] = name
    return mapping


def parse_parameters(items) -> dict[str, float]:
    """``["NAME=VALUE", ...]`` -> ``{NAME: float(VALUE)}``."""
    values = {}
    for item in items or ():
        name, sep, value = str(item).partition("=")
        name = name.strip()
        if not sep or not name:
            raise ArgumentError("parameters", f"{item!r} is not NAME=VALUE (e.g. driver_tau_s=0.8)")
        try:
            values[name] = float(value)
        except ValueError:
            raise ArgumentError("parameters", f"{value.strip()!r} is not a number", key=name) from None
    return values


# --------------------------------------------------------------------------------------------- the FMU file

@dataclass(frozen=True)
class FmuInfo:
    """What :func:`read_fmu` found in an FMU: its model description and its Real variables by name."""

    path: Path
    model_description: object
    variables: dict

    @property
    def name(self) -> str:
        return self.model_description.modelName

    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.model_description.modelVariables if v.causality == causality]

    def variable_list(self) -> str:
        """``inputs: a, b; outputs: c; parameters: d`` for error messages."""
        parts = []
        for causality, label in (("input", "inputs"), ("output", "outputs"), ("parameter", "parameters")):
            names = self.names(causality)
            parts.append(f"{label}: {', '.join(names) if names else '(none)'}")
        return "; ".join(parts)


def _declared_fmi_version(path: Path):
    """The fmiVersion attribute of the archive's modelDescription.xml root, read before fmpy parses it
    (fmpy's parser fails with unhelpful errors on descriptions of another FMI version)."""
    import xml.etree.ElementTree as ET

    try:
        with zipfile.ZipFile(path) as archive, archive.open("modelDescription.xml") as handle:
            for _event, element in ET.iterparse(handle, events=("start",)):
                return element.get("fmiVersion")
    except (KeyError, ET.ParseError, zipfile.BadZipFile, OSError):
        return None
    return None


def read_fmu(fmu_path) -> FmuInfo:
    """Open an FMU's model description and check that it can run here (FMI 2.0 or 3.0 Co-Simulation
    with a binary for this platform). Raises :class:`FmuError` with one line otherwise."""
    import fmpy
    from fmpy import read_model_description

    path = Path(fmu_path)
    if not path.exists():
        raise InputError(f"{path}: no such FMU file")
    if path.is_dir():
        raise FmuError(f"{path}: is a directory, expected an .fmu file")
    if not zipfile.is_zipfile(path):
        raise FmuError(f"{path}: not an FMU (not a zip archive)")
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            _check_unpacked_size(path, archive)
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise FmuError(f"{path}: corrupt FMU archive: {err}") from None
    if bad is not None:
        raise FmuError(f"{path}: corrupt FMU archive: member {bad} fails its CRC check")
    if "modelDescription.xml" not in names:
        raise FmuError(f"{path}: not an FMU (no modelDescription.xml in the archive)")
    version = _declared_fmi_version(path)
    if version is not None and version not in FMI_VERSIONS:
        raise FmuError(f"{path}: FMI version {version}; dynotools runs FMI 2.0 and 3.0 Co-Simulation FMUs")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as err:  # fmpy raises plain Exceptions and lxml errors
        text = " ".join(str(err).split())
        declared = f" (it declares FMI version {version})" if version else ""
        raise FmuError(f"{path}: cannot read modelDescription.xml{declared}: {text}") from None
    if md.fmiVersion not in FMI_VERSIONS:
        raise FmuError(f"{path}: FMI version {md.fmiVersion}; dynotools runs FMI 2.0 and 3.0 Co-Simulation FMUs")
    if md.coSimulation is None:
        raise FmuError(f"{path}: Model Exchange only; dynotools needs an FMI {md.fmiVersion} Co-Simulation FMU")
    identifier = md.coSimulation.modelIdentifier
    platform = fmpy.platform if md.fmiVersion == "2.0" else fmpy.platform_tuple
    binary = f"binaries/{platform}/{identifier}{fmpy.sharedLibraryExtension}"
    if binary not in names:
        platforms = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2
                            and n.split("/")[1]})
        has = f"it has binaries for {', '.join(platforms)}" if platforms else "it has no binaries"
        sources = " and sources/ (compile them for this platform)" if any(n.startswith("sources/") and
                                                                           n.endswith(".c") for n in names) else ""
        raise FmuError(f"{path}: no binary for this platform ({binary} is missing; {has}{sources})")
    variables = {v.name: v for v in md.modelVariables}
    return FmuInfo(path, md, variables)


def _resolve_roles(info: FmuInfo, variable_map: dict | None):
    """Role -> variable for inputs and outputs; errors list the FMU's variables."""
    variable_map = dict(variable_map or {})
    for role in variable_map:
        if role not in INPUT_ROLES + OUTPUT_ROLES:
            raise FmuError(f"{info.path}: unknown role {role!r} in the variable map "
                           f"(roles: {', '.join(INPUT_ROLES + OUTPUT_ROLES)})")
    resolved, missing = {}, []
    for role in INPUT_ROLES + OUTPUT_ROLES:
        name = variable_map.get(role, role)
        variable = info.variables.get(name)
        explicit = role in variable_map
        if variable is None:
            if explicit or role in REQUIRED_ROLES:
                how = f"mapped to {name!r}" if explicit else f"map it as {role}=NAME"
                missing.append(f"no variable {name!r} for {role} ({how})")
            continue
        want_input = role in INPUT_ROLES
        real = "Real" if info.model_description.fmiVersion == "2.0" else "Float64"
        allowed = (real, "Boolean") if role in BOOLEAN_ROLES else (real,)
        if variable.type not in allowed:
            raise FmuError(f"{info.path}: variable {name!r} for {role} is {variable.type}, "
                           f"expected {' or '.join(allowed)}")
        if want_input and variable.causality != "input":
            raise FmuError(f"{info.path}: variable {name!r} for {role} has causality {variable.causality}, "
                           f"expected input; {info.variable_list()}")
        if not want_input and variable.causality not in ("output", "local"):
            raise FmuError(f"{info.path}: variable {name!r} for {role} has causality {variable.causality}, "
                           f"expected output; {info.variable_list()}")
        resolved[role] = variable
    if missing:  # every role the FMU lacks, in one line
        raise FmuError(f"{info.path}: {', '.join(missing)}; {info.variable_list()}")
    return resolved


# --------------------------------------------------------------------------------------------- the instance

def _check_declared_range(variable, value: float, where: str | None, fmu_path, argument: str | None = None,
                          key: str | None = None) -> None:
    """Refuse ``value`` outside the ``min``/``max`` the model description declares for ``variable``
    (FMI 2.0 section 2.2.7: the bounds are inclusive), so that a bad value is a usage error (exit 2)
    before the FMU is instantiated, not a failure of the model at initialisation. ``argument``: the
    caller's argument the value came from and ``key`` its item (an :class:`~dynotools.errors.ArgumentError`
    then; else an InputError naming ``where``)."""
    def refuse(message):
        return InputError(f"{where}: {message}") if argument is None else ArgumentError(argument, message, key)

    if not math.isfinite(value):
        raise refuse(f"{value!r} is not a finite number")
    unit = f" {variable.unit}" if getattr(variable, "unit", None) else ""
    if variable.min is not None and value < float(variable.min):
        bound = f"minimum {float(variable.min):g}{unit}"
    elif variable.max is not None and value > float(variable.max):
        bound = f"maximum {float(variable.max):g}{unit}"
    else:
        return
    raise refuse(f"{value:g}{unit} is outside the range of {variable.name} that "
                 f"{fmu_path} declares ({bound})")


class FmuModel:
    """One FMI 2.0 or 3.0 Co-Simulation FMU instance, stepped by value through FMPy's ``FMU2Slave``
    or ``FMU3Slave``.

    Parameters
    ----------
    fmu_path : path or None
        The ``.fmu``; None is the DriverVehicle FMU (:func:`dynotools.fmu.build.default_fmu`).
    parameters : dict or None
        FMU variable name -> value, set before initialization. Every name must be a parameter (or
        input) of the FMU.
    variable_map : dict or None
        Role -> FMU variable name (see the module docstring).
    defaults : dict or None
        Like ``parameters`` but set only where the FMU has such a parameter (vehicle parameters for a
        user's FMU); ``parameters`` win.
    instance_name : str
        Instance name given to the FMU (it appears in its log messages).

    Attributes: ``time_s`` (simulated time, s), ``fmi_version`` (``"2.0"`` or ``"3.0"``),
    ``fmi_functions`` (what the FMI functions behind the calls are named, for messages: ``set_real``,
    ``get_real``, ``do_step`` ...), ``roles`` (role -> fmpy ScalarVariable),
    ``input_roles`` (the input roles the FMU has), ``output_names`` and ``output_vrs`` (what
    :meth:`outputs` returns, in order, and their value references), ``parameters`` (name ->
    (value reference, value) as set), ``messages`` (the FMU's last warning and error log lines),
    ``reused_instance`` (True when the model took a warm instance and reset it, see :func:`warm_instances`).
    """

    def __init__(self, fmu_path=None, parameters=None, variable_map=None, defaults=None,
                 instance_name: str = "dynotools"):
        if fmu_path is None:
            from .build import default_fmu

            fmu_path = default_fmu()
        self._warm_key = _warm_key(fmu_path) if _warm.active else None
        self.info = _warm_info(self._warm_key, fmu_path) if self._warm_key else read_fmu(fmu_path)
        self.path = self.info.path
        self.fmi_version = self.info.model_description.fmiVersion
        self.fmi_functions = FMI_FUNCTIONS[self.fmi_version]
        self.roles = _resolve_roles(self.info, variable_map)
        self.parameters = self._check_parameters(parameters or {}, defaults or {})
        self._given_parameters = frozenset(parameters or ())
        self.instance_name = instance_name
        self.time_s = 0.0
        self.messages: list[str] = []
        self._fmu = None
        self._unzip_dir = None
        self._initialized = False
        self._failed = False
        self._closed = False
        self.reused_instance = False
        self._keep_alive = None  # a warm instance's ctypes callbacks (see _take_warm)
        md = self.info.model_description
        self.input_roles = [r for r in INPUT_ROLES if r in self.roles]
        # every Real output of the FMU is read; roles come first under their role names
        role_vars = [self.roles[r] for r in OUTPUT_ROLES if r in self.roles]
        role_names = [r for r in OUTPUT_ROLES if r in self.roles]
        taken = {v.name for v in role_vars}
        extra = [v for v in md.modelVariables if v.causality == "output" and v.type in REAL_TYPES
                 and v.name not in taken]
        self.output_names = role_names + [v.name for v in extra]
        self.output_vrs = [v.valueReference for v in role_vars + extra]
        self._input_vr = {r: self.roles[r].valueReference for r in self.input_roles}
        self._input_vr_by_name = {v.name: v.valueReference for v in md.modelVariables if v.causality == "input"
                                  and v.type in REAL_TYPES + ("Boolean",)}
        self._input_vr_by_name.update(self._input_vr)
        self._boolean_inputs = {v.valueReference for v in md.modelVariables
                                if v.causality == "input" and v.type == "Boolean"}
        self._out_vr_array = (ctypes.c_uint * len(self.output_vrs))(*self.output_vrs)
        self._out_values = (ctypes.c_double * len(self.output_vrs))()
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    # -- setup

    def _check_parameters(self, parameters: dict, defaults: dict) -> dict:
        settable = {v.name: v for v in self.info.model_description.modelVariables
                    if v.causality in ("parameter", "input") and v.type in REAL_TYPES
                    and v.variability in ("fixed", "tunable", "continuous", "discrete")}
        values = {name: float(value) for name, value in defaults.items() if name in settable}
        for name, value in values.items():
            if name not in parameters:  # a value from the vehicle: say so, not a flag the user never gave
                _check_declared_range(settable[name], value, f"vehicle parameter {name}", self.path)
        for name, value in parameters.items():
            if name not in settable:
                params = self.info.names("parameter")
                raise ArgumentError("parameters", key=name, detail=f"{self.path} has no Real parameter of that name "
                                 f"(parameters: {', '.join(params) if params else '(none)'})")
            value = float(value)
            _check_declared_range(settable[name], value, None, self.path, argument="parameters", key=name)
            values[name] = value
        return {name: (settable[name].valueReference, value) for name, value in values.items()}

    def _logger(self, env, instance_name, status, category, message):
        self._log(status, message)

    def _log(self, status, message) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        if status >= 1:  # warnings and errors
            self.messages.append(" ".join(text.split()))
            del self.messages[:-20]

    def _open(self) -> None:
        if self._warm_key is not None and self._take_warm():
            return
        md = self.info.model_description
        self._unzip_dir = _extract(self.path)
        if self.fmi_version == "2.0":
            from fmpy.fmi2 import FMU2Slave as Slave
        else:
            from fmpy.fmi3 import FMU3Slave as Slave
        try:
            self._fmu = Slave(guid=md.guid, unzipDirectory=self._unzip_dir,
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=self.instance_name)
        except AttributeError as err:
            raise FmuError(f"{self.path}: the binary lacks an FMI {self.fmi_version} function ({err})") from None
        except Exception as err:
            raise FmuError(f"{self.path}: cannot load the binary: {' '.join(str(err).split())}") from None
        try:
            if self.fmi_version == "2.0":
                self._instantiate2()
            else:
                self._fmu.instantiate(logMessage=lambda env, status, category, message: self._log(status, message))
        except Exception:
            self._fmu.component = None
            raise FmuError(self._failure(self.fmi_functions["instantiate"])) from None
        self._raw = self.raw_functions()
        self._initialize()

    def _instantiate2(self) -> None:
        from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        callbacks = fmi2CallbackFunctions()
        self._log_callback = fmi2CallbackLoggerTYPE(self._logger)
        callbacks.logger = self._log_callback
        callbacks.allocateMemory = defaultCallbacks.allocateMemory
        callbacks.freeMemory = defaultCallbacks.freeMemory
        self._callbacks = callbacks
        self._fmu.instantiate(callbacks=callbacks)

    def _call(self, what: str, function, *args):
        try:
            return function(*args)
        except Exception:
            self._failed = True
            raise FmuError(self._failure(what)) from None

    def _failure(self, what: str) -> str:
        detail = self.messages[-1] if self.messages else "no message from the FMU"
        return f"{self.path}: {what} failed at t = {self.time_s:.3f} s: {detail}"

    def _refuse_given_parameter(self) -> None:
        """An initialisation the model refused because of a parameter the caller gave (inside the declared
        range, e.g. a minimum the model excludes: mass_kg = 0) is bad input, not a failed FMU."""
        detail = self.messages[-1] if self.messages else ""
        named = [name for name in self._given_parameters if re.search(rf"\b{re.escape(name)}\b", detail)]
        if named:
            raise ArgumentError("parameters", f"{self.path} refuses it: {detail}", key=named[0]) from None

    def _initialize(self) -> None:
        fmu, names = self._fmu, self.fmi_functions
        self.time_s = 0.0
        if self.fmi_version == "2.0":
            self._call("fmi2SetupExperiment", fmu.setupExperiment, None, 0.0)
        if self.parameters:
            vrs = [vr for vr, _ in self.parameters.values()]
            values = [value for _, value in self.parameters.values()]
            self._call(f"{names['set_real']} (parameters)", self._set_real, vrs, values)
        try:
            if self.fmi_version == "2.0":
                self._call(names["enter_init"], fmu.enterInitializationMode)
            else:
                self._call(names["enter_init"], fmu.enterInitializationMode, None, 0.0)
            self._call(names["exit_init"], fmu.exitInitializationMode)
        except FmuError:
            self._refuse_given_parameter()
            raise
        self._initialized = True
        self._failed = False

    # -- running

    def outputs(self) -> dict[str, float]:
        """Current values of the outputs (roles under their role names, other outputs by name)."""
        self._check_open()
        component, _, _, get_real = self._raw
        status = get_real(component, ctypes.addressof(self._out_vr_array), len(self.output_vrs),
                          ctypes.addressof(self._out_values))
        if status > 1:
            self._failed = True
            raise FmuError(self._failure(self.fmi_functions["get_real"]))
        return dict(zip(self.output_names, self._out_values))

    def _set_real(self, vrs, values) -> None:
        if self.fmi_version == "2.0":
            self._fmu.setReal(vrs, values)
        else:
            self._fmu.setFloat64(vrs, values)

    def set_inputs(self, inputs: dict) -> None:
        """Set inputs by role (``v_ref``, ``a_ref``, ``driver_enable``) or by FMU input name; a
        Boolean input takes True/False (or 1/0)."""
        self._check_open()
        vrs, values, bool_vrs, bool_values = [], [], [], []
        for key, value in inputs.items():
            vr = self._input_vr_by_name.get(key)
            if vr is None:
                if key in INPUT_ROLES:
                    continue  # an optional role the FMU does not have (e.g. a_ref)
                raise FmuError(f"{self.path}: no input {key!r} (inputs: {', '.join(self.info.names('input'))})")
            if vr in self._boolean_inputs:
                bool_vrs.append(vr)
                bool_values.append(bool(value))
            else:
                vrs.append(vr)
                values.append(float(value))
        if vrs:
            self._call(self.fmi_functions["set_real"], self._set_real, vrs, values)
        if bool_vrs:
            self._call(self.fmi_functions["set_boolean"], self._fmu.setBoolean, bool_vrs, bool_values)

    def step(self, dt_s: float, inputs: dict | None = None) -> dict[str, float]:
        """Set ``inputs``, advance by ``dt_s`` (s) from :attr:`time_s`, return :meth:`outputs`."""
        if inputs:
            self.set_inputs(inputs)
        self._check_open()
        component, _, do_step, _ = self._raw
        status = do_step(component, self.time_s, float(dt_s), 1)
        if status > 1:
            self._failed = True
            raise FmuError(self._failure(f"{self.fmi_functions['do_step']} ({_FMI_STATUS.get(status, status)})"))
        self.time_s += float(dt_s)
        return self.outputs()

    def reset(self) -> None:
        """Back to the start: fmi2Reset / fmi3Reset, the same parameters again, initialize; :attr:`time_s` = 0."""
        self._check_open(allow_failed=True)
        self._call(self.fmi_functions["reset"], self._fmu.reset)
        self.messages.clear()
        self._initialize()

    def close(self) -> None:
        """Terminate and free the instance, unload the library, remove the extracted files (inside
        :func:`warm_instances`: terminate it and keep it for the next model of the same FMU file)."""
        if self._closed:
            return
        self._closed = True
        if self._warm_key is not None and self._release_warm():
            self._fmu = None
            return
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            try:
                if fmu.component is not None:
                    if self._initialized and not self._failed:
                        try:
                            fmu.terminate()
                        except Exception:
                            pass
                    fmu.freeInstance()
                else:
                    fmu.freeLibrary()
            except Exception:
                pass
        if self._unzip_dir:
            shutil.rmtree(self._unzip_dir, ignore_errors=True)

    @property
    def unpacked_dir(self) -> Path | None:
        """The folder the FMU archive is unpacked into (removed when the instance is freed)."""
        return Path(self._unzip_dir) if self._unzip_dir else None

    # -- warm instances (see warm_instances)

    def _take_warm(self) -> bool:
        """Take this thread's idle instance of the same FMU file, reset it and initialize it with this
        model's parameters. False if there is none or it does not come back (it is freed then)."""
        idle = _warm.idle.pop(self._warm_key, None)
        if idle is None:
            return False
        self._fmu, self._unzip_dir, self._keep_alive = idle.fmu, idle.unzip_dir, idle.keep_alive
        self.messages = idle.messages  # the list the instance's logger callback appends to
        self.messages.clear()
        try:
            self._raw = self.raw_functions()
            self._call(self.fmi_functions["reset"], self._fmu.reset)
            self._initialize()
        except FmuError:
            self._fmu = self._unzip_dir = None
            self.messages = []
            idle.free()
            return False
        self.reused_instance = True
        return True

    def _release_warm(self) -> bool:
        """Terminate the instance and keep it idle for this thread (one per FMU file); False (the caller
        frees it) if the run failed, it was never initialized, or an idle one is already kept."""
        fmu = self._fmu
        if fmu is None or not self._initialized or self._failed or self._warm_key in _warm.idle:
            return False
        try:
            fmu.terminate()
        except Exception:
            self._failed = True  # freed by close() without a second fmi2Terminate
            return False
        keep_alive = self._keep_alive or (getattr(self, "_log_callback", None), getattr(self, "_callbacks", None))
        _warm.idle[self._warm_key] = _IdleInstance(fmu, self._unzip_dir, keep_alive, self.messages)
        return True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def _check_open(self, allow_failed: bool = False) -> None:
        if self._closed or self._fmu is None:
            raise FmuError(f"{self.path.name}: the FMU instance is closed")
        if self._failed and not allow_failed:
            raise FmuError(f"{self.path.name}: the FMU failed earlier; reset() or open it again")

    # -- raw calls (fast path: plain addresses, no argument conversion)

    def raw_functions(self):
        """``(component, set_real, do_step, get_real)``: the instance address and the FMI functions
        taking plain addresses, with the FMI 2.0 signatures whatever the FMU's version
        (``set_real(c, vr*, n, double*)``, ``do_step(c, t, h, noSetPrior)``, ``get_real(c, vr*, n, double*)``):
        the FMI 2.0 functions themselves as ctypes prototypes, or for FMI 3.0 thin wrappers of
        ``fmi3SetFloat64`` / ``fmi3DoStep`` / ``fmi3GetFloat64`` (a do_step that asks to terminate
        the simulation returns 3, an error).

        For tight loops (:func:`dynotools.fmu.simulate.simulate_cycle`) that pass pointers into numpy
        arrays; the caller checks the returned status (> 1 is a failure).
        """
        self._check_open()
        dll = self._fmu.dll
        setget = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p)

        def address(name):
            return ctypes.cast(getattr(dll, name), ctypes.c_void_p).value

        component = self._fmu.component
        component = component.value if isinstance(component, ctypes.c_void_p) else component
        if self.fmi_version == "2.0":
            step = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
            return (component, setget(address("fmi2SetReal")), step(address("fmi2DoStep")),
                    setget(address("fmi2GetReal")))
        return (component, *_fmi3_raw_functions(address))

    def mark_failed(self, what: str) -> FmuError:
        """Record a failure seen by a raw call and return the error to raise."""
        self._failed = True
        return FmuError(self._failure(what))


# --------------------------------------------------------------------------------------------- warm instances

class _WarmState(threading.local):
    """Per thread: whether :func:`warm_instances` is active, the idle instances and the FMU descriptions
    read, by FMU file (:func:`_warm_key`)."""

    def __init__(self):
        self.active = False
        self.idle: dict = {}
        self.infos: dict = {}
        with _ALL_IDLE_LOCK:
            _ALL_IDLE.append(self.idle)


#: every thread's idle instances, so that they are freed at exit
_ALL_IDLE: list = []
_ALL_IDLE_LOCK = threading.Lock()
_warm = _WarmState()


@dataclass
class _IdleInstance:
    """A terminated FMU instance kept for reuse: the FMPy slave, its unpacked folder, the ctypes
    callbacks the FMU holds pointers to, and the list its logger writes to."""

    fmu: object
    unzip_dir: str
    keep_alive: object
    messages: list

    def free(self) -> None:
        try:
            self.fmu.freeInstance()
        except Exception:
            pass
        shutil.rmtree(self.unzip_dir, ignore_errors=True)


def _warm_key(fmu_path):
    """An FMU file as a key of the warm pools: resolved path, modification time and size (a rebuilt
    file is another FMU). None when it cannot be read (the cold path then says why)."""
    try:
        path = Path(fmu_path).resolve()
        stat = path.stat()
    except OSError:
        return None
    return (str(path), stat.st_mtime_ns, stat.st_size)


def _warm_info(key, fmu_path) -> FmuInfo:
    """:func:`read_fmu` of a warm pool's FMU, read once per thread."""
    info = _warm.infos.get(key)
    if info is None:
        info = _warm.infos[key] = read_fmu(fmu_path)
    return info


@contextlib.contextmanager
def warm_instances():
    """Keep this thread's FMU instances warm while the block runs (see the module docstring).

    An :class:`FmuModel` opened in the block takes the thread's idle instance of its FMU file, if there
    is one, and resets it (fmi2Reset / fmi3Reset, then its parameters and initialization as for a new
    instance: FMI 2.0 section 4.2.4, FMI 3.0 section 4.2.4); closing it terminates the instance and keeps
    it. The instance keeps the name it was instantiated with. A run that failed is not kept. Results
    equal those of a fresh instance for an FMU whose reset restores its start values, as the FMI standard
    requires (tests/test_warm_fmu.py checks it for the DriverVehicle FMU). Idle instances stay with the
    thread after the block, for its next block, and are freed by :func:`close_warm_instances` or at exit.
    """
    previous = _warm.active
    _warm.active = True
    try:
        yield
    finally:
        _warm.active = previous


def close_warm_instances() -> None:
    """Free this thread's idle FMU instances (and forget the FMU descriptions it read)."""
    idle = list(_warm.idle.values())
    _warm.idle.clear()
    _warm.infos.clear()
    for instance in idle:
        instance.free()


@atexit.register
def _free_all_idle() -> None:
    with _ALL_IDLE_LOCK:
        pools = list(_ALL_IDLE)
    for pool in pools:
        while pool:
            _key, instance = pool.popitem()
            instance.free()


def _fmi3_raw_functions(address):
    """``(set_real, do_step, get_real)`` over fmi3SetFloat64 / fmi3DoStep / fmi3GetFloat64 with the
    FMI 2.0 signatures (see :meth:`FmuModel.raw_functions`)."""
    c = ctypes
    array = c.CFUNCTYPE(c.c_int, c.c_void_p, c.c_void_p, c.c_size_t, c.c_void_p, c.c_size_t)
    step = c.CFUNCTYPE(c.c_int, c.c_void_p, c.c_double, c.c_double, c.c_bool,
                       c.c_void_p, c.c_void_p, c.c_void_p, c.c_void_p)
    set64, get64, step3 = array(address("fmi3SetFloat64")), array(address("fmi3GetFloat64")), step(address("fmi3DoStep"))
    flags = (c.c_bool * 3)()  # eventHandlingNeeded, terminateSimulation, earlyReturn
    last_time = c.c_double()
    base = c.addressof(flags)
    pointers = (base, base + c.sizeof(c.c_bool), base + 2 * c.sizeof(c.c_bool), c.addressof(last_time))

    def set_real(component, vrs, n, values):
        return set64(component, vrs, n, values, n)

    def get_real(component, vrs, n, values):
        return get64(component, vrs, n, values, n)

    def do_step(component, t, h, no_set_prior):
        status = step3(component, t, h, bool(no_set_prior), *pointers)
        return 3 if status <= 1 and flags[1] else status

    do_step.buffers = (flags, last_time)  # the FMU writes into them: they live as long as the function
    return set_real, do_step, get_real


def _check_unpacked_size(path, archive) -> None:
    """Refuse an FMU archive that unpacks to more than :data:`MAX_FMU_UNPACKED_BYTES` (the sizes the
    archive declares bound what zipfile extracts, so this is checked before anything is unpacked)."""
    total = sum(item.file_size for item in archive.infolist())
    if total > MAX_FMU_UNPACKED_BYTES:
        raise FmuError(f"{path}: the FMU unpacks to {total / 2**20:.0f} MiB, more than the "
                       f"{MAX_FMU_UNPACKED_BYTES / 2**20:.0f} MiB an FMU may hold")


def _extract(path) -> str:
    """Unpack the FMU into a new temporary folder (fmpy.extract); on any failure the folder is removed."""
    import tempfile

    import fmpy

    try:
        with zipfile.ZipFile(path) as archive:
            _check_unpacked_size(path, archive)
        unzip_dir = tempfile.mkdtemp(prefix="dynotools-fmu-")
    except (zipfile.BadZipFile, OSError) as err:
        raise FmuError(f"{path}: cannot extract the FMU: {err}") from None
    try:
        return str(fmpy.extract(str(path), unzipdir=unzip_dir))
    except BaseException as err:
        shutil.rmtree(unzip_dir, ignore_errors=True)
        if isinstance(err, Exception):
            raise FmuError(f"{path}: cannot extract the FMU: {err}") from None
        raise
