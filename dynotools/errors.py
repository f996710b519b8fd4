"""Error types and the process exit codes they map to.

Every error a user can cause is a :class:`DynotoolsError`; the command line prints its message as one
line and exits with its ``exit_code``. Anything else is a bug and keeps its traceback.

Exit codes (also in README.md):

====  ============================================================
0     success
1     internal error (a bug: please report it with the traceback)
2     bad input: a file, an option or a value (``InputError``)
3     transformation infeasible or solver failure (``TransformError``)
4     ``--check``: the cycle is NOT FEASIBLE for the vehicle (``NotFeasible``)
5     replay aborted: feedback lost, bus error or dyno fault (``ReplayAborted``)
6     FMU could not be built, loaded or run (``FmuError``)
7     CAN bus could not be opened or used (``BusError``)
8     the run's log could not be written (disk full, I/O error): the replay ramped down (``LogWriteError``)
130   replay interrupted by SIGINT (after a ramp-down)
143   replay terminated by SIGTERM (after a ramp-down)
====  ============================================================
"""

from __future__ import annotations


class DynotoolsError(Exception):
    """Base of all user-facing errors. ``str(err)`` is the one line to show."""

    exit_code = 1


class InputError(DynotoolsError):
    """A file, option or value the user gave is wrong."""

    exit_code = 2


class ArgumentError(InputError):
    """A value given to a function is wrong. ``argument`` names the function's argument (``"parameters"``,
    ``"variable_map"``, ``"resample_dt_s"``, ...), ``key`` the item of it (a parameter's name) if any, and
    ``detail`` what is wrong. The message is ``ARGUMENT [KEY]: DETAIL``; the command line puts its own
    option for the argument in front of the key instead."""

    def __init__(self, argument: str, detail: str, key: str | None = None):
        self.argument, self.key, self.detail = argument, key, detail
        super().__init__(f"{argument} {key}: {detail}" if key else f"{argument}: {detail}")


class CycleFileError(InputError):
    """A cycle CSV cannot be read. The message names file, line and fault."""

    def __init__(self, path, line, fault):
        self.path, self.line, self.fault = str(path), line, fault
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {fault}")


class VehicleFileError(InputError):
    """A vehicle TOML cannot be used. The message names file and key."""


class TransformError(DynotoolsError):
    """The transformation NLP is infeasible or the solver failed."""

    exit_code = 3


class NotFeasible(DynotoolsError):
    """A feasibility check found that the cycle cannot be driven (only with --check)."""

    exit_code = 4


class ReplayAborted(DynotoolsError):
    """A replay was stopped early after a ramp-down (feedback lost, bus error, dyno fault)."""

    exit_code = 5


class FmuError(DynotoolsError):
    """An FMU cannot be built, loaded or run."""

    exit_code = 6


class BusError(DynotoolsError):
    """A CAN bus cannot be opened or used."""

    exit_code = 7


class LogWriteError(ReplayAborted):
    """The log of a run could not be written (disk full, I/O error); the replay ramped down and stopped.

    A dyno test without its log is worthless, so a failed write ends the run as an abort does.
    """

    exit_code = 8


def checked_number(value, what: str, value_range: tuple, unit: str = "") -> float:
    """``value`` as a float, if it is a finite number in ``value_range`` (low, high; inclusive), else an
    :class:`InputError` naming ``what``: "WHAT must be a number, got 'x'" or "WHAT must be in LOW .. HIGH
    UNIT, got VALUE".

    >>> checked_number("2.5", "margin", (0, 3))
    2.5
    """
    import math

    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {value!r}") from None
    low, high = value_range
    if not (math.isfinite(number) and low <= number <= high):
        unit = f" {unit}" if unit else ""
        raise InputError(f"{what} must be in {low:g} .. {high:g}{unit}, got {number:g}{unit}")
    return number


def cell_number(cell: str) -> float:
    """The finite number a text cell (of a CSV file, say) holds; a ValueError says why not: "empty
    value", "'x' is not a number" or "inf is not a finite number". The caller names where.

    >>> cell_number(" 12.5 ")
    12.5
    """
    import math

    text = cell.strip()
    if not text:
        raise ValueError("empty value")
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{text} is not a finite number")
    return value
