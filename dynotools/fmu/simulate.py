"""Closed-loop simulation of a driving cycle: the driver+vehicle FMU follows the target speed.

The target is handed to the FMU at each communication point t_k = t0 + k h:

    v_ref(t_k) = target speed, linearly interpolated in the cycle                          [m/s]
    a_ref_k    = the cycle's target acceleration at t_k + h/2                               [m/s^2]

with the target acceleration of :func:`dynotools.physics.target_acceleration` (the one replay sends):
inside a cycle interval j it is (v[j+1] - v[j]) / dt, the exact slope of the linear interpolation. The
DriverVehicle FMU extrapolates v_ref with it inside the step, so with h dividing dt the driver sees the
interpolated cycle exactly. The driver's feed-forward (value reference 5 of the DriverVehicle FMU, a
user's FMU with a Real input named ``a_ff``) is the target acceleration as a driver anticipates it:

    a_ff_k     = a_W(t_k + h/2 + T_p)                                                       [m/s^2]

the smoothed target acceleration of :func:`dynotools.physics.smoothed_target_acceleration` (window W,
default 0.25 s) read ahead by the preview time T_p (default :data:`DRIVER_PREVIEW_S`), as a robot driver
reads the trace ahead of the cursor. A graded cycle also feeds its grade to the FMU's ``grade`` input (value
reference 4 of the DriverVehicle FMU; a user's FMU with a Real input named ``grade``):

    grade_k    = the cycle's grade of the interval holding t_k + h/2                          [-]

(grade_j is the grade of the cycle interval into sample j, :attr:`dynotools.cycle.Cycle.grade`), so the
road load the FMU drives against is the one ``measures`` computes with. The FMU (FMI 2.0 or 3.0) is
stepped one communication step at a time through FMPy's ``FMU2Slave`` / ``FMU3Slave`` (one instance,
``fmi2SetReal`` / ``fmi2DoStep`` / ``fmi2GetReal`` or their FMI 3.0 counterparts by value reference).

:func:`assess_simulation` rates the driven trace against the target with
:func:`dynotools.drivequality.assess` and explains a NOT FEASIBLE verdict with the powertrain limits
the FMU reports (``limit_power``, ``limit_force``, ``limit_brake``): where the driver had the pedal
at its stop and which limit held the vehicle back.
"""

from __future__ import annotations

import ctypes
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..cycle import KMH_PER_MPS, Cycle
from ..errors import InputError
from ..physics import TARGET_SMOOTHING_WINDOW_S, smoothed_target_acceleration, target_acceleration
from ..vehicle import Vehicle, load_vehicle
from . import COMMUNICATION_STEP_S
from .runtime import FmuModel, vehicle_parameters

#: limit outputs of the DriverVehicle FMU and how a report names them
LIMIT_OUTPUTS = {"limit_power": "power limit", "limit_force": "tractive force limit",
                 "limit_brake": "brake force limit"}
#: limit episodes closer than this are merged, s
LIMIT_MERGE_GAP_S = 0.5
#: longest communication step, s
MAX_STEP_S = 1.0
#: how far ahead in the trace the driver reads the feed-forward acceleration, s (README of the FMU, Driver)
DRIVER_PREVIEW_S = 0.1
#: longest preview and smoothing window, s
MAX_PREVIEW_S = 10.0
#: most communication steps of one run (a day at 100 Hz): the outputs of a run are held in memory,
#: about 8 bytes x (outputs + inputs + 1) per step, so this bounds a run to about 1.5 GB
MAX_STEPS = 8_640_000
#: a run may use at most this share of the machine's available memory
MAX_MEMORY_SHARE = 0.5


def simulation_steps(duration_s: float, step_s: float, values_per_step: int = 20) -> int:
    """Number of communication steps of a run over ``duration_s`` with step ``step_s``.

    Refuses (:class:`~dynotools.errors.InputError`) a step that is not a finite number in
    (0, :data:`MAX_STEP_S`] s, a run of more than :data:`MAX_STEPS` steps, and a run whose arrays
    (``values_per_step`` float64 per step) would need more than :data:`MAX_MEMORY_SHARE` of the
    memory the machine has available.
    """
    if isinstance(step_s, bool) or not isinstance(step_s, (int, float)) or not math.isfinite(step_s) \
            or not 0 < step_s <= MAX_STEP_S:
        raise InputError(f"the communication step must be a finite number > 0 and <= {MAX_STEP_S:g} s, got {step_s}")
    n_steps = max(1, int(math.ceil(duration_s / step_s - 1e-9)))
    if n_steps > MAX_STEPS:
        raise InputError(f"a communication step of {step_s:g} s gives {n_steps} steps over {duration_s:g} s "
                         f"(at most {MAX_STEPS}; use a larger step)")
    need = 8.0 * values_per_step * (n_steps + 1)
    available = _available_memory_bytes()
    if available is not None and need > MAX_MEMORY_SHARE * available:
        raise InputError(f"a communication step of {step_s:g} s over {duration_s:g} s needs about {need / 2**20:.0f} "
                         f"MiB, more than {MAX_MEMORY_SHARE:.0%} of the {available / 2**20:.0f} MiB available")
    return n_steps


def _available_memory_bytes() -> float | None:
    """Memory the machine has available now (Linux MemAvailable), bytes; None where unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return 1024.0 * float(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


@dataclass
class SimulationResult:
    """A closed-loop run of a cycle.

    ``time_s``: the communication points t0 + k h (k = 0..n), s. ``outputs``: FMU outputs at those
    points by role / name (``v`` [m/s], ``a`` [m/s^2], ``s`` [m], ``F_wheel`` [N], ``P_wheel`` [W],
    ``pedal_acc``, ``pedal_brake`` [0..1], ...); a step's mean values (a, F_wheel, P_wheel, pedals)
    are stored at the step's end. ``inputs``: ``v_ref``, ``a_ref`` (and ``grade`` for a graded cycle)
    given at each point (applied over the following step). ``driven``: the driven speed at the
    target's dt, named ``<cycle>_driven``. ``grade``: None for a flat cycle, else whether the grade
    was fed (``fed``, ``input``: the FMU variable) and its range in %.
    """

    target: Cycle
    time_s: np.ndarray
    outputs: dict
    inputs: dict
    driven: Cycle
    step_s: float
    fmu_path: Path
    fmu_name: str
    parameters: dict = field(default_factory=dict)
    wall_time_s: float = 0.0
    grade: dict | None = None

    @property
    def real_time_factor(self) -> float:
        """Simulated time / wall-clock time."""
        span = float(self.time_s[-1] - self.time_s[0])
        return span / self.wall_time_s if self.wall_time_s > 0 else math.inf

    def summary(self) -> dict:
        """Plain dict of the run (no arrays)."""
        out = {"fmu": str(self.fmu_path), "fmu_model": self.fmu_name, "step_s": self.step_s,
               "n_steps": int(self.time_s.size - 1), "simulated_s": float(self.time_s[-1] - self.time_s[0]),
               "wall_time_s": self.wall_time_s, "real_time_factor": self.real_time_factor,
               "parameters": dict(self.parameters)}
        if "s" in self.outputs:
            out["distance_m"] = float(self.outputs["s"][-1])
        if self.grade is not None:
            out["grade"] = dict(self.grade)
        return out

    def to_dict(self) -> dict:
        """The run as a plain dict (:meth:`summary`)."""
        return self.summary()

    def to_dataframe(self):
        """The run at the communication points as a pandas DataFrame indexed by ``time_s``: target and
        driven speed in km/h, then the FMU inputs and outputs by role in SI units (pandas is optional)."""
        from ..tables import data_frame

        columns = {"target_speed_kmh": self.inputs["v_ref"] * KMH_PER_MPS,
                   "speed_kmh": self.outputs["v"] * KMH_PER_MPS}
        columns.update(self.inputs)
        columns.update(self.outputs)
        return data_frame(columns, index=self.time_s, index_name="time_s")

    def plot(self, assessment=None, band_rule: str = "wltp", title=None):
        """Target vs driven speed in the tolerance band, excursions shaded, pedals and wheel power
        (:func:`dynotools.plot.plot_simulation`): a Figure. ``assessment``: the run's
        :func:`assess_simulation` report (its band excursions are shaded), else they are computed."""
        from ..plot import plot_simulation

        return plot_simulation(self.target, self.time_s, self.outputs,
                               max_power_w=self.parameters.get("max_power_w"), title=title,
                               assessment=assessment, band_rule=band_rule, driven=self.driven)


def target_inputs(cycle: Cycle, time_s: np.ndarray, step_s: float):
    """``(v_ref, a_ref)`` at the communication points ``time_s`` (absolute, s), see the module docstring."""
    v_ref = np.interp(time_s, cycle.time_s, cycle.speed_mps)
    a_ref = target_acceleration(cycle.speed_mps, cycle.dt_s, time_s + 0.5 * step_s - cycle.t0_s)
    return v_ref, a_ref


def feedforward_inputs(cycle: Cycle, time_s: np.ndarray, step_s: float, preview_s: float = None,
                       window_s: float = None) -> np.ndarray:
    """``a_ff`` at the communication points ``time_s`` (absolute, s): the driver's feed-forward, see
    the module docstring. ``preview_s`` (>= 0, default :data:`DRIVER_PREVIEW_S`) and ``window_s``
    (>= 0, default :data:`~dynotools.physics.TARGET_SMOOTHING_WINDOW_S`; 0 = not smoothed, the interval
    slopes of :func:`~dynotools.physics.target_acceleration`)."""
    preview_s = DRIVER_PREVIEW_S if preview_s is None else preview_s
    window_s = TARGET_SMOOTHING_WINDOW_S if window_s is None else window_s
    for name, value in (("preview", preview_s), ("smoothing window", window_s)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not 0.0 <= value <= MAX_PREVIEW_S:
            raise InputError(f"the driver's {name} must be a number in 0 .. {MAX_PREVIEW_S:g} s, got {value}")
    at_s = np.asarray(time_s, dtype=float) + 0.5 * step_s + preview_s - cycle.t0_s
    if window_s == 0.0:
        return target_acceleration(cycle.speed_mps, cycle.dt_s, at_s)
    return smoothed_target_acceleration(cycle.speed_mps, cycle.dt_s, at_s, window_s)


def grade_inputs(cycle: Cycle, time_s: np.ndarray, step_s: float) -> np.ndarray:
    """The cycle's grade (fraction) over each communication step [t_k, t_k + h]: the grade of the cycle
    interval that holds the step's middle, grade_j for (t_{j-1}, t_j]."""
    j = np.ceil((np.asarray(time_s, dtype=float) + 0.5 * step_s - cycle.t0_s) / cycle.dt_s - 1e-9).astype(int)
    return cycle.grade[np.clip(j, 1, cycle.n - 1)]


GRADE_INPUT = "grade"
FEEDFORWARD_INPUT = "a_ff"


def _real_input(model: FmuModel, name: str):
    """The FMU's Real input named ``name`` (fmpy ScalarVariable), or None."""
    variable = model.info.variables.get(name)
    if variable is None or variable.causality != "input" or variable.type not in ("Real", "Float64"):
        return None
    return variable


def simulation_parameters(vehicle: Vehicle, cycle: Cycle) -> dict:
    """The DriverVehicle parameters for a run: the vehicle's plus ``v_start_mps`` = the cycle's first speed."""
    values = vehicle_parameters(vehicle)
    values["v_start_mps"] = float(cycle.speed_mps[0])
    return values


def simulate_cycle(cycle: Cycle, vehicle, fmu_path=None, step_s: float = COMMUNICATION_STEP_S, variable_map=None,
                   parameters=None, progress=None, preview_s: float | None = None,
                   smoothing_s: float | None = None) -> SimulationResult:
    """Drive ``cycle`` with the driver+vehicle FMU in closed loop; see the module docstring.

    ``vehicle``: a Vehicle (or name / TOML path) whose parameters go to the FMU (to a user's FMU only
    those it has). ``fmu_path``: None for the DriverVehicle FMU. ``step_s``: communication step, s
    (0 < step <= 1, at most :data:`MAX_STEPS` steps, see :func:`simulation_steps`).
    ``variable_map``: role -> FMU variable name. ``parameters``: FMU parameter
    name -> value, applied over the vehicle's (must exist in the FMU). ``progress``: called with the
    fraction done (0..1) about a hundred times. ``preview_s``, ``smoothing_s``: the driver's preview
    and smoothing window of ``a_ff`` (:func:`feedforward_inputs`; fed where the FMU has a Real input
    ``a_ff``). Raises :class:`~dynotools.errors.FmuError` if the FMU
    cannot be loaded or fails during the run.
    """
    vehicle = load_vehicle(vehicle)
    n_steps = simulation_steps(cycle.duration_s, step_s)
    time_s = cycle.t0_s + step_s * np.arange(n_steps + 1)
    v_ref, a_ref = target_inputs(cycle, time_s, step_s)
    a_ff = feedforward_inputs(cycle, time_s, step_s, preview_s, smoothing_s)
    defaults = simulation_parameters(vehicle, cycle)
    started = time.perf_counter()
    grade = grade_inputs(cycle, time_s, step_s) if cycle.has_grade else None
    with FmuModel(fmu_path, parameters=parameters, variable_map=variable_map, defaults=defaults,
                  instance_name=f"simulate_{cycle.name}") as model:
        columns = {"v_ref": v_ref, "a_ref": a_ref}
        in_roles = [r for r in ("v_ref", "a_ref") if r in model.input_roles]
        in_vrs = [model.roles[r].valueReference for r in in_roles]
        feedforward_variable = _real_input(model, FEEDFORWARD_INPUT)
        if feedforward_variable is not None:
            columns[FEEDFORWARD_INPUT] = a_ff
            in_roles.append(FEEDFORWARD_INPUT)
            in_vrs.append(feedforward_variable.valueReference)
        grade_variable = _real_input(model, GRADE_INPUT) if grade is not None else None
        if grade_variable is not None:
            columns[GRADE_INPUT] = grade
            in_roles.append(GRADE_INPUT)
            in_vrs.append(grade_variable.valueReference)
        inputs = np.ascontiguousarray(np.column_stack([columns[r] for r in in_roles]), dtype=np.float64)
        names = model.output_names
        simulation_steps(cycle.duration_s, step_s, values_per_step=2 * len(names) + 4)  # this FMU's outputs
        out = np.empty((n_steps + 1, len(names)), dtype=np.float64)
        out[0] = [model.outputs()[n] for n in names]
        _run_loop(model, in_vrs, inputs, len(names), out, n_steps, step_s, progress)
        used_parameters = {name: value for name, (_, value) in model.parameters.items()}
        fmu_name, path = model.info.name, model.path
    wall = time.perf_counter() - started
    outputs = {name: out[:, j].copy() for j, name in enumerate(names)}
    speed = np.maximum(outputs["v"], 0.0)
    driven = Cycle(f"{cycle.name}_driven", np.interp(cycle.time_s, time_s, speed), cycle.dt_s, cycle.t0_s,
                   source=f"simulated:{fmu_name}")
    fed = {"v_ref": v_ref, "a_ref": a_ref}
    if feedforward_variable is not None:
        fed[FEEDFORWARD_INPUT] = a_ff
    grade_note = None
    if grade is not None:
        fed[GRADE_INPUT] = grade
        grade_note = {"fed": grade_variable is not None, "input": GRADE_INPUT if grade_variable is not None else None,
                      "min_pct": float(grade.min()) * 100.0, "max_pct": float(grade.max()) * 100.0}
    return SimulationResult(target=cycle, time_s=time_s, outputs=outputs, inputs=fed,
                            driven=driven, step_s=float(step_s), fmu_path=Path(path), fmu_name=fmu_name,
                            parameters=used_parameters, wall_time_s=wall, grade=grade_note)


def _run_loop(model: FmuModel, in_vrs, inputs: np.ndarray, n_out: int, out: np.ndarray, n_steps: int,
              step_s: float, progress) -> None:
    """Step the FMU n_steps times: inputs row k, do_step(t_k, h), outputs into row k + 1.

    Pointers into the numpy arrays go straight to the FMI functions: no per-step Python lists.
    """
    component, set_real, do_step, get_real = model.raw_functions()
    names = model.fmi_functions
    n_in = len(in_vrs)
    in_vr = (ctypes.c_uint * max(n_in, 1))(*in_vrs)
    out_vr = (ctypes.c_uint * n_out)(*model.output_vrs)
    in_vr_p, out_vr_p = ctypes.addressof(in_vr), ctypes.addressof(out_vr)
    in_p, out_p = inputs.ctypes.data, out.ctypes.data
    in_stride, out_stride = 8 * n_in, 8 * n_out
    chunk = max(1, n_steps // 100)
    for start in range(0, n_steps, chunk):
        stop = min(start + chunk, n_steps)
        for k in range(start, stop):
            if set_real(component, in_vr_p, n_in, in_p + k * in_stride) > 1:
                model.time_s = k * step_s
                raise model.mark_failed(names["set_real"])
            if do_step(component, k * step_s, step_s, 1) > 1:
                model.time_s = k * step_s
                raise model.mark_failed(names["do_step"])
            if get_real(component, out_vr_p, n_out, out_p + (k + 1) * out_stride) > 1:
                model.time_s = (k + 1) * step_s
                raise model.mark_failed(names["get_real"])
        if progress is not None:
            progress(stop / n_steps)
    model.time_s = n_steps * step_s


# --------------------------------------------------------------------------------------------- limits

def limit_episodes(result: SimulationResult, merge_gap_s: float = LIMIT_MERGE_GAP_S) -> list[dict] | None:
    """Spans in which the driver asked for more than a limit of the vehicle (pedal at its stop).

    From the FMU outputs ``limit_power``, ``limit_force``, ``limit_brake`` (fraction of each step the
    limit held). Each episode: ``limit`` (its name), ``start_s``, ``end_s``, ``duration_s``, the largest
    speed deficit against the target in it (``max_deficit_kmh``: target - driven for the powertrain
    limits, driven - target for the brake limit) and the largest wheel power in it (``p_wheel_max_kw``). None if the FMU reports no limits.
    """
    present = [k for k in LIMIT_OUTPUTS if k in result.outputs]
    if not present:
        return None
    t = result.time_s
    v = result.outputs["v"]
    target = np.interp(t, result.target.time_s, result.target.speed_mps)
    power = result.outputs.get("P_wheel")
    episodes = []
    h = result.step_s
    for key in present:
        active = np.asarray(result.outputs[key][1:] > 0.0)  # step k -> row k + 1, over [t_k, t_k+1]
        if not active.any():
            continue
        idx = np.flatnonzero(active)
        groups = [[idx[0], idx[0]]]
        gap = max(1, int(round(merge_gap_s / h)))
        for i in idx[1:]:
            if i - groups[-1][1] <= gap:
                groups[-1][1] = i
            else:
                groups.append([i, i])
        for first, last in groups:
            rows = slice(first, last + 2)
            deficit = (target[rows] - v[rows]) * KMH_PER_MPS
            episodes.append({
                "limit": LIMIT_OUTPUTS[key],
                "start_s": float(t[first]), "end_s": float(t[last + 1]),
                "duration_s": float(t[last + 1] - t[first]),
                "max_deficit_kmh": float(np.max(deficit)) if key != "limit_brake" else float(np.max(-deficit)),
                "p_wheel_max_kw": None if power is None else float(np.max(power[first + 1:last + 2]) / 1000.0),
            })
    episodes.sort(key=lambda e: e["start_s"])
    return episodes


def _limit_reason(episode: dict, parameters: dict) -> str:
    limit = episode["limit"]
    if limit == "power limit" and "max_power_w" in parameters:
        what = f"power limit ({parameters['max_power_w'] / 1000:.0f} kW): accelerator floored"
    elif limit == "tractive force limit" and "max_tractive_force_n" in parameters:
        what = f"tractive force limit ({parameters['max_tractive_force_n']:.0f} N): accelerator floored"
    elif limit == "brake force limit" and "max_brake_force_n" in parameters:
        what = f"brake force limit ({parameters['max_brake_force_n']:.0f} N): brake pedal floored"
    else:
        what = f"{limit}: pedal floored"
    side = "behind" if limit != "brake force limit" else "ahead of"
    return (f"{what} from t = {episode['start_s']:.2f} s to {episode['end_s']:.2f} s, "
            f"up to {episode['max_deficit_kmh']:.2f} km/h {side} the target")


def assess_simulation(result: SimulationResult, vehicle, limits=None) -> dict:
    """Drive quality of a simulated run (:func:`dynotools.drivequality.assess`) plus the run itself
    (``simulation``), the powertrain limits hit (``powertrain_limits``, see :func:`limit_episodes`)
    and the driver's pedal activity (``pedal_activity``, :func:`dynotools.drivequality.pedal_activity`
    over the whole run; None for an FMU without a ``pedal_acc`` output).

    A NOT FEASIBLE verdict gets one more reason per limit episode that overlaps (within 1 s) a band
    excursion the rules do not allow: it says which limit, when, and how far the vehicle fell behind.
    """
    from ..drivequality import assess, pedal_activity

    report = assess(result.target, result.driven, vehicle, limits)
    episodes = limit_episodes(result)
    report["simulation"] = result.summary()
    report["powertrain_limits"] = episodes
    pedal = result.outputs.get("pedal_acc")
    report["pedal_activity"] = None if pedal is None else pedal_activity(
        result.time_s, pedal, result.outputs.get("pedal_brake"))
    verdict = report["verdict"]
    if episodes and not verdict["feasible"]:
        excursions = [exc for band in report["bands"].values() for exc in band["excursions"] if not exc["allowed"]]
        cited = []
        for ep in episodes:
            if any(ep["start_s"] - 1.0 <= exc["end_s"] and exc["start_s"] <= ep["end_s"] + 1.0 for exc in excursions):
                cited.append(_limit_reason(ep, result.parameters))
        if not cited:  # no overlap (e.g. an IWR/RMSSE verdict): cite the longest limit episodes
            cited = [_limit_reason(ep, result.parameters)
                     for ep in sorted(episodes, key=lambda e: -e["duration_s"])[:3] if ep["duration_s"] >= 1.0]
        verdict["reasons"] = verdict["reasons"] + cited
        verdict["limit_reasons"] = cited
    return report


def format_simulation_report(report: dict, max_limits: int = 8) -> str:
    """Human text: the run, :func:`dynotools.drivequality.format_assessment` (whose verdict reasons
    include the limits that explain it), and the limit episodes of the run."""
    from ..drivequality import format_assessment, format_pedal_activity

    sim = report["simulation"]
    lines = [f"simulated {sim['simulated_s']:.1f} s with {sim['fmu_model']} at a {sim['step_s'] * 1000:g} ms step "
             f"in {sim['wall_time_s']:.2f} s ({sim['real_time_factor']:.0f}x real time)"]
    grade = sim.get("grade")
    if grade is not None:
        lines.append(f"road grade {grade['min_pct']:+.2f} .. {grade['max_pct']:+.2f} %: " +
                     (f"fed to the FMU's {grade['input']!r} input" if grade["fed"] else
                      "NOT fed (the FMU has no Real input 'grade'): the run is on the flat"))
    lines.append(format_assessment(report))
    if report.get("pedal_activity"):
        lines.append(format_pedal_activity(report["pedal_activity"]))
    episodes = report.get("powertrain_limits")
    if episodes:
        total = {}
        for ep in episodes:
            total[ep["limit"]] = total.get(ep["limit"], 0.0) + ep["duration_s"]
        lines.append("limits hit: " + ", ".join(f"{name} {seconds:.1f} s" for name, seconds in total.items())
                     + f" in {len(episodes)} episode(s)")
        longest = sorted(episodes, key=lambda e: -e["duration_s"])[:max_limits]
        for ep in sorted(longest, key=lambda e: e["start_s"]):
            lines.append(f"  t = {ep['start_s']:8.2f} .. {ep['end_s']:8.2f} s  {ep['limit']}, "
                         f"up to {ep['max_deficit_kmh']:.2f} km/h off the target")
        if len(episodes) > len(longest):
            lines.append(f"  ... {len(episodes) - len(longest)} shorter episode(s)")
    elif episodes is not None:
        lines.append("limits hit: none")
    return "\n".join(lines)
