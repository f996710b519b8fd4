"""The DriverVehicle FMU's reference result: inputs and outputs of a short cycle, shipped with the model.

As the Modelica Reference-FMUs ship ``<model>_in.csv`` and ``<model>_ref.csv``, the model ships
``fmus/DriverVehicle/reference/ece15_input.csv`` (the inputs at each communication point, as
:func:`dynotools.fmu.simulate.target_inputs` makes them for ECE 15 at a 0.5 s step) and
``ece15_result.csv`` (the outputs at those points with every parameter at its start value, i.e. the
paper vehicle of Nyberg, Frisk and Nielsen, IEEE TVT 2017, Table I). Any FMI importer reproduces the
result from the inputs; :func:`run_reference` does it with ``fmpy.simulate_fmu``, a tool that knows
nothing of dynotools. Regenerate both files (after a deliberate change of the model) with
``python -m dynotools.fmu.reference OUT_DIR``.

CSV format: a header row, ``time`` first (s), then one column per variable in SI units; Booleans
as 1/0; floats with 17 significant digits (they read back bit for bit).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

#: the cycle and communication step of the reference run
REFERENCE_CYCLE = "ece15"
REFERENCE_STEP_S = 0.5
#: the outputs recorded in the reference result
REFERENCE_OUTPUTS = ("v", "a", "s", "F_wheel", "P_wheel", "pedal_acc", "pedal_brake", "F_road", "F_available",
                     "limit_power", "limit_force", "limit_brake", "E_traction", "E_brake")
INPUT_FILE = f"{REFERENCE_CYCLE}_input.csv"
RESULT_FILE = f"{REFERENCE_CYCLE}_result.csv"


def reference_inputs(cycle=REFERENCE_CYCLE, step_s: float = REFERENCE_STEP_S) -> np.ndarray:
    """Structured array ``time, v_ref, a_ref, driver_enable, grade, a_ff`` at the communication points
    (``a_ff`` with the default preview and smoothing of :func:`dynotools.fmu.simulate.feedforward_inputs`)."""
    from ..cycle import load_cycle
    from .simulate import feedforward_inputs, simulation_steps, target_inputs

    cycle = load_cycle(cycle)
    n_steps = simulation_steps(cycle.duration_s, step_s)
    time_s = cycle.t0_s + step_s * np.arange(n_steps + 1)
    v_ref, a_ref = target_inputs(cycle, time_s, step_s)
    rows = np.zeros(time_s.size, dtype=[("time", "f8"), ("v_ref", "f8"), ("a_ref", "f8"),
                                        ("driver_enable", "?"), ("grade", "f8"), ("a_ff", "f8")])
    rows["time"], rows["v_ref"], rows["a_ref"], rows["driver_enable"] = time_s, v_ref, a_ref, True
    rows["a_ff"] = feedforward_inputs(cycle, time_s, step_s)
    return rows


def run_reference(fmu_path, inputs: np.ndarray, outputs=REFERENCE_OUTPUTS) -> np.ndarray:
    """Run an FMU (FMI 2.0 or 3.0 Co-Simulation) on ``inputs`` with ``fmpy.simulate_fmu``: the
    communication step is the inputs' time step, parameters stay at their start values."""
    import fmpy

    time_s = inputs["time"]
    step_s = float(time_s[1] - time_s[0])
    return fmpy.simulate_fmu(str(fmu_path), start_time=float(time_s[0]), stop_time=float(time_s[-1]),
                             step_size=step_s, output_interval=step_s, input=inputs, output=list(outputs),
                             fmi_type="CoSimulation")


def write_csv(path, rows: np.ndarray) -> None:
    """A structured array as CSV (see the module docstring), written atomically."""
    from ..fileio import atomic_path

    names = rows.dtype.names
    with atomic_path(Path(path)) as tmp:
        with open(tmp, "w", encoding="ascii", newline="\n") as handle:
            handle.write(",".join(names) + "\n")
            for row in rows:
                handle.write(",".join(str(int(row[n])) if rows.dtype[n] == np.bool_ else repr(float(row[n]))
                                      for n in names) + "\n")


def read_csv(path, booleans=("driver_enable",)) -> np.ndarray:
    """Read a CSV of :func:`write_csv` back into a structured array (``booleans`` as bool)."""
    with open(path, encoding="ascii") as handle:
        names = handle.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    rows = np.zeros(data.shape[0], dtype=[(n, "?" if n in booleans else "f8") for n in names])
    for j, name in enumerate(names):
        rows[name] = data[:, j] != 0 if name in booleans else data[:, j]
    return rows


def main(argv=None) -> int:
    """``python -m dynotools.fmu.reference OUT_DIR``: build the FMU, run it, write the two files."""
    from .build import build_fmu

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m dynotools.fmu.reference OUT_DIR", file=sys.stderr)
        return 2
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    inputs = reference_inputs()
    fmu = build_fmu(out / "DriverVehicle.fmu")
    try:
        result = run_reference(fmu, inputs)
    finally:
        fmu.unlink()
    write_csv(out / INPUT_FILE, inputs)
    write_csv(out / RESULT_FILE, result)
    print(f"wrote {out / INPUT_FILE} and {out / RESULT_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
