"""Test procedures: cycles, parts of cycles (their phases) and soak periods, in the order a lab drives them.

A procedure file (TOML) lists its steps as ``[[step]]`` tables; each is a drive or a soak::

    name = "ftp75_lab"
    description = "FTP-75 as driven in the lab"
    rule = "40 CFR 86.137"

    [[step]]
    name = "cold start"
    drive = "ftp75"                 # a cycle: built-in name or CSV path (relative to this file)
    phases = ["bag1", "bag2"]       # optional: consecutive phases of the cycle; default the whole cycle

    [[step]]
    name = "hot soak"
    soak_s = 600                    # the soak, s (scaled by the replay's speedup like the cycles)
    run_mode = "standby"            # optional: standby (default; key off) or stop
    min_s = 540                     # optional: the shortest and longest soak the rule allows, s
    max_s = 660

    [[step]]
    name = "hot start"
    drive = "ftp75"
    phases = ["bag3"]

Further optional keys: ``note`` on any step (shown and logged), ``description`` and ``rule`` at the top.

A drive step's part is cut from its cycle as the phases define it (docs/method.md, "Phases"): from
the sample before the first phase's first sample (the interval into that sample belongs to the phase)
to the last phase's last sample, re-timed from 0 s. It must start at standstill, as every replay does.
All drives of a procedure share one time step. The drives strung together, in order, are the
procedure's *drive trace* (:meth:`Procedure.drive_trace`): the replay sends it as the cycle time of the
setpoints (the clock stands still during a soak), and ``compare`` rates it whole and by step.

A soak is a period at setpoint 0 km/h in the run mode it names: ``standby`` (the dyno holds the
rollers, the vehicle's key is off: FTP-75's hot soak, WLTP's soak) or ``stop``.

The shipped procedures (``cycles/procedures/``): ``ftp75_lab`` (40 CFR 86.137: bags 1 and 2, key off,
a 10-minute soak of 540-660 s, bag 3 as the hot start) and ``wltp_class3b`` (UN GTR No. 15,
Annex 6: the preconditioning WLTC, a soak of 6 to 36 h, the type 1 test WLTC).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from ..cycle import MIN_SAMPLES, Cycle, concatenate, load_cycle, phase_label_fault, read_text_file
from ..errors import InputError
from ..resources import named_file, procedures_dir, shipped_names
from ..units import KMH_PER_MPS

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

#: the run modes a soak may ask for (names of :class:`dynotools.can.protocol.RunMode`)
SOAK_RUN_MODES = ("standby", "stop")
DEFAULT_SOAK_RUN_MODE = "standby"
#: the longest soak a procedure may hold, s (a week: longer is a typo)
MAX_SOAK_S = 7 * 24 * 3600.0
TOP_KEYS = {"name", "description", "rule", "step"}
DRIVE_KEYS = {"drive", "phases", "name", "note"}
SOAK_KEYS = {"soak_s", "run_mode", "min_s", "max_s", "name", "note"}
#: a drive must start at standstill (the replay starts from 0 km/h and never jumps), km/h
STANDSTILL_KMH = 1e-6


@dataclass(frozen=True)
class DriveStep:
    """Drive ``cycle`` (the part of the cycle ``source`` that ``phases`` name, re-timed from 0 s).

    ``cycle_phases``: the names of the cycle's phases in the part (empty for a cycle without phases);
    ``trace_start_s``/``trace_end_s``: where the part lies in the procedure's drive trace, s;
    ``first_sample``/``last_sample``: its samples there (both included).
    """

    index: int
    name: str
    cycle: Cycle
    source: str
    phases: tuple = ()
    note: str = ""
    cycle_phases: tuple = ()
    first_sample: int = 0
    last_sample: int = 0
    trace_start_s: float = 0.0
    trace_end_s: float = 0.0

    kind = "drive"

    @property
    def duration_s(self) -> float:
        return self.cycle.duration_s

    def as_dict(self) -> dict:
        return {"index": self.index, "kind": self.kind, "name": self.name, "cycle": self.source,
                "phases": list(self.cycle_phases), "whole_cycle": not self.phases,
                "duration_s": self.duration_s, "distance_m": self.cycle.distance_m,
                "max_speed_kmh": float(self.cycle.speed_mps.max() * KMH_PER_MPS),
                "first_sample": self.first_sample, "last_sample": self.last_sample,
                "trace_start_s": self.trace_start_s, "trace_end_s": self.trace_end_s, "note": self.note}


@dataclass(frozen=True)
class SoakStep:
    """Stand still for ``duration_s`` in run mode ``run_mode`` (``standby`` or ``stop``); ``min_s`` and
    ``max_s``: the soak the rule allows (None: not bounded)."""

    index: int
    name: str
    duration_s: float
    run_mode: str = DEFAULT_SOAK_RUN_MODE
    min_s: float | None = None
    max_s: float | None = None
    note: str = ""

    kind = "soak"

    def as_dict(self) -> dict:
        return {"index": self.index, "kind": self.kind, "name": self.name, "duration_s": self.duration_s,
                "run_mode": self.run_mode, "min_s": self.min_s, "max_s": self.max_s, "note": self.note}


@dataclass(frozen=True)
class Procedure:
    """A test procedure: its steps in order (:class:`DriveStep`, :class:`SoakStep`)."""

    name: str
    source: str
    steps: tuple
    description: str = ""
    rule: str = ""
    _trace: Cycle | None = field(default=None, compare=False, repr=False)

    @property
    def drives(self) -> list:
        return [s for s in self.steps if s.kind == "drive"]

    @property
    def soaks(self) -> list:
        return [s for s in self.steps if s.kind == "soak"]

    @property
    def drive_s(self) -> float:
        return float(sum(s.duration_s for s in self.drives))

    @property
    def soak_s(self) -> float:
        return float(sum(s.duration_s for s in self.soaks))

    def drive_trace(self) -> Cycle:
        """The drives strung together in order (each next part's first sample one step after the last
        one's end), named after the procedure; its phases are the cycles' own, a part of a cycle
        without phases is one phase named after its step."""
        return self._trace

    def as_dict(self) -> dict:
        """The procedure as JSON (``procedure show --json``, and the log's metadata)."""
        return {"name": self.name, "source": self.source, "description": self.description, "rule": self.rule,
                "duration_s": self.drive_s + self.soak_s, "drive_s": self.drive_s, "soak_s": self.soak_s,
                "time_step_s": self._trace.dt_s, "steps": [s.as_dict() for s in self.steps]}


# ------------------------------------------------------------------------------------------ files

def builtin_procedure_names() -> list[str]:
    """Names of the shipped procedures, sorted."""
    return shipped_names(procedures_dir())


def load_procedure(spec) -> Procedure:
    """Load and validate a procedure from a TOML path or a shipped name (``ftp75_lab``, ``wltp_class3b``).

    Anything wrong is one :class:`InputError` line naming the file, the key and the fault.
    """
    path = named_file(spec, procedures_dir(), "shipped procedure")
    text = read_text_file(path, "procedure file (TOML)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputError(f"{path}: not valid TOML: {err}") from None
    return procedure_from_dict(data, path)


def procedure_from_dict(data: dict, path) -> Procedure:
    """A :class:`Procedure` from the parsed TOML of the file ``path`` (cycle paths relative to it)."""
    path = Path(path)
    _unknown_keys(data, TOP_KEYS, path, "")
    name = _text(data, "name", path, "", default=path.stem)
    steps_data = data.get("step")
    if not isinstance(steps_data, list) or not steps_data or not all(isinstance(s, dict) for s in steps_data):
        raise InputError(f"{path}: step: expected one or more [[step]] tables (each a drive or a soak)")
    steps = [_step(i, table, path) for i, table in enumerate(steps_data, start=1)]
    drives = [s for s in steps if s.kind == "drive"]
    if not drives:
        raise InputError(f"{path}: step: no drive step (a procedure drives at least one cycle)")
    try:
        trace = concatenate([s.cycle for s in drives], name)
    except InputError as err:
        bad = next(s for s in drives if abs(s.cycle.dt_s - drives[0].cycle.dt_s) > 1e-9 * drives[0].cycle.dt_s)
        raise InputError(f"{path}: step[{bad.index}].drive: {err} (the cycles of a procedure share one "
                         f"time step)") from None
    trace = trace.renamed(source=str(path))
    placed, first = [], 0
    for step in steps:
        if step.kind == "drive":
            last = first + step.cycle.n - 1
            step = dataclasses.replace(step, first_sample=first, last_sample=last, trace_start_s=first * trace.dt_s,
                                       trace_end_s=last * trace.dt_s)
            first = last + 1
        placed.append(step)
    return Procedure(name, str(path), tuple(placed), _text(data, "description", path, ""),
                     _text(data, "rule", path, ""), _trace=trace)


def _unknown_keys(table, allowed, path, where):
    for key in table:
        if key not in allowed:
            raise InputError(f"{path}: {where}{key}: unknown key (allowed: {', '.join(sorted(allowed))})")


def _text(table, key, path, where, default=""):
    value = table.get(key, default)
    if not isinstance(value, str):
        raise InputError(f"{path}: {where}{key}: expected a string, got {value!r}")
    return value


def _number(table, key, path, where, default=None):
    value = table.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{path}: {where}{key}: expected a finite number of seconds, got {value!r}")
    return float(value)


def _step(index, table, path):
    where = f"step[{index}]."
    if ("drive" in table) == ("soak_s" in table):
        raise InputError(f"{path}: step[{index}]: a step has either drive = CYCLE or soak_s = SECONDS")
    if "drive" in table:
        _unknown_keys(table, DRIVE_KEYS, path, where)
        return _drive_step(index, table, path, where)
    _unknown_keys(table, SOAK_KEYS, path, where)
    return _soak_step(index, table, path, where)


def _soak_step(index, table, path, where):
    duration = _number(table, "soak_s", path, where)
    if not 0 < duration <= MAX_SOAK_S:
        raise InputError(f"{path}: {where}soak_s: must be > 0 and <= {MAX_SOAK_S:g} s, got {duration:g}")
    mode = _text(table, "run_mode", path, where, DEFAULT_SOAK_RUN_MODE)
    if mode not in SOAK_RUN_MODES:
        raise InputError(f"{path}: {where}run_mode: {mode!r} is not a soak's run mode ({', '.join(SOAK_RUN_MODES)})")
    lo, hi = _number(table, "min_s", path, where), _number(table, "max_s", path, where)
    if lo is not None and hi is not None and lo > hi:
        raise InputError(f"{path}: {where}min_s: {lo:g} s is above max_s {hi:g} s")
    if (lo is not None and duration < lo) or (hi is not None and duration > hi):
        bounds = f"{'-' if lo is None else f'{lo:g}'}..{'-' if hi is None else f'{hi:g}'} s"
        raise InputError(f"{path}: {where}soak_s: {duration:g} s is outside the soak the step allows "
                         f"(min_s..max_s: {bounds})")
    name = _label(table, path, where, "soak")
    return SoakStep(index, name, duration, mode, lo, hi, _text(table, "note", path, where))


def _label(table, path, where, default):
    name = _text(table, "name", path, where, default)
    fault = phase_label_fault(name)
    if fault:
        raise InputError(f"{path}: {where}name: {name!r}: {fault.replace('a phase label', 'a step name')}")
    return name


def _drive_step(index, table, path, where):
    spec = _text(table, "drive", path, where)
    candidate = Path(spec)
    if not candidate.is_absolute() and (path.parent / candidate).exists():
        spec = str(path.parent / candidate)
    try:
        cycle = load_cycle(spec)
    except InputError as err:
        raise InputError(f"{path}: {where}drive: {err}") from None
    phases = table.get("phases", [])
    if not isinstance(phases, list) or not all(isinstance(p, str) for p in phases):
        raise InputError(f"{path}: {where}phases: expected a list of phase names, got {phases!r}")
    default = f"{cycle.name} {'+'.join(phases)}" if phases else cycle.name
    name = _label(table, path, where, default)
    part = cut_phases(cycle, phases, f"{path}: {where}phases")
    if part.speed_mps[0] * KMH_PER_MPS > STANDSTILL_KMH:
        raise InputError(f"{path}: {where}phases: the part starts at {part.speed_kmh[0]:.1f} km/h; a drive "
                         "starts at standstill")
    own = tuple(p.name for p in part.phases)
    labels = part.phase_labels if part.phase_labels is not None else (name,) * part.n
    part = Cycle(name, part.speed_mps, part.dt_s, 0.0, cycle.source, grade_profile=part.grade_profile,
                 phase_labels=labels)
    return DriveStep(index, name, part, str(table["drive"]), tuple(phases), _text(table, "note", path, where),
                     cycle_phases=own)


def cut_phases(cycle: Cycle, names, where: str) -> Cycle:
    """The part of ``cycle`` that its consecutive phases ``names`` span (all of it for no names): from
    the sample before the first phase's first sample to the last phase's last sample, the first sample
    labelled with the first phase. ``where`` starts the one-line error (unknown or non-consecutive)."""
    if not names:
        return cycle
    phases = cycle.phases
    known = [p.name for p in phases]
    for name in names:
        if name not in known:
            listed = ", ".join(known) if known else "none: the cycle has no phase column"
            raise InputError(f"{where}: {name!r} is not a phase of cycle {cycle.name!r} (phases: {listed})")
    positions = [known.index(name) for name in names]
    if positions != list(range(positions[0], positions[0] + len(positions))):
        raise InputError(f"{where}: {', '.join(names)} are not consecutive phases of cycle {cycle.name!r} in "
                         f"order ({', '.join(known)}); drive them as separate steps")
    first, last = phases[positions[0]].first, phases[positions[-1]].last
    start = max(first - 1, 0)
    if last + 1 - start < MIN_SAMPLES:
        raise InputError(f"{where}: {', '.join(names)} span {last + 1 - start} sample(s) of cycle {cycle.name!r}; "
                         f"a drive needs at least {MIN_SAMPLES}")
    labels = list(cycle.phase_labels[start:last + 1])
    labels[0] = labels[min(1, len(labels) - 1)]
    grade = None if cycle.grade_profile is None else cycle.grade_profile[start:last + 1]
    return Cycle(cycle.name, cycle.speed_mps[start:last + 1], cycle.dt_s, 0.0, cycle.source,
                 grade_profile=grade, phase_labels=tuple(labels))
