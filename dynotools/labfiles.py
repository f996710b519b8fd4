"""Cycles and speed traces from the files test cells have: lab CSV, ASAM MDF4 and Excel workbooks.

Besides the strict cycle CSV of :mod:`dynotools.cycle` (``time_s,speed_kmh``), which stays the fast path,
a cycle may come as

- a **lab CSV**: ``;``, tab or ``,`` separated (``;`` and tabs allow decimal commas, ``12,5``), a UTF-8
  BOM, any number of other columns, and a header that names the time and speed columns with their units:
  ``Time [s];Speed [km/h];gear``, ``t (s),v (mph)``, ``time_s,speed_kph``, or a second header line that
  holds only units (``s;km/h;-``). Speed units: km/h, kph, mph, m/s (:data:`dynotools.units.UNIT_TO_SI`);
  time in s (default), ms or min. Optional ``grade [%]`` (or ``grade_pct``) and ``phase`` columns are
  kept as in the strict CSV;
- an **MDF4** file (``.mf4``, ``.mdf``, through asammdf): one speed channel (named, or the only channel
  with a speed unit) on the time base of its channel group;
- an **Excel workbook** (``.xlsx``, ``.xlsm``): the first sheet or a named one, laid out as a lab CSV.
  It is read as the zipped XML it is (no spreadsheet library needed).

:class:`LabColumns` says where time and speed are when the header does not (a column, a channel, a
sheet). A trace with a non-uniform time base (an MDF channel sampled by a logger, a CSV with jittery
timestamps) is interpolated linearly onto a uniform step (the median step, to three significant digits)
and a note says so. Every fault is one :class:`~dynotools.errors.InputError` line naming the file, the
line, row, sheet or channel, and what is wrong.
"""

from __future__ import annotations

import contextlib
import contextvars
import csv
import io
import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CycleFileError, InputError
from .units import KMH_PER_MPS, known_units, si_factor

MDF_SUFFIXES = (".mf4", ".mdf")
XLSX_SUFFIXES = (".xlsx", ".xlsm")
#: header names (lower case, unit removed) taken as the time column when none is named
TIME_NAMES = ("time", "t", "time_s", "zeit", "timestamp", "time stamp", "elapsed time", "test time",
              "cycle time", "seconds", "sec")
#: words in a header name that mean a speed (a speed column also needs a speed unit)
SPEED_WORDS = ("speed", "velocity", "geschwindigkeit", "v", "vehicle speed")
#: words in a header or channel name of a recording's measured speed, preferred over other speed columns
MEASURED_WORDS = ("measured", "actual", "ist", "roller", "roll")
#: a header that names no unit after the name: the unit given in square brackets or parentheses
_UNIT_RE = re.compile(r"^(.*?)\s*[\[(]\s*([^\])]*?)\s*[\])]\s*$")
#: unit suffixes of snake_case names (``speed_kph``, ``time_ms``)
_SUFFIX_UNITS = {"kmh": "km/h", "kph": "kph", "mph": "mph", "mps": "m/s", "s": "s", "ms": "ms", "min": "min",
                 "pct": "%"}
#: the longest workbook part read, bytes uncompressed (a zip bomb is refused)
MAX_XLSX_PART_BYTES = 512 * 2**20
_MAX_SPEED_KMH = 500.0
_MIN_SAMPLES = 3


@dataclass(frozen=True)
class LabColumns:
    """Where a lab file keeps time and speed; None: found from the header, units and channel names.

    Attributes
    ----------
    time_column : str or None
        The time column of a CSV or sheet (its header text, with or without the unit).
    speed_column : str or None
        The speed column of a CSV or sheet.
    speed_channel : str or None
        The speed channel of an MDF file (its time base is the channel group's master channel).
    sheet : str or None
        The sheet of a workbook (default: the first).
    """

    time_column: str | None = None
    speed_column: str | None = None
    speed_channel: str | None = None
    sheet: str | None = None

    @property
    def names_columns(self) -> bool:
        """True if a CSV column is named (such a CSV is always read by the lab reader)."""
        return bool(self.time_column or self.speed_column)


_ACTIVE = contextvars.ContextVar("dynotools_lab_columns", default=(LabColumns(), None))


@contextlib.contextmanager
def reading(columns: LabColumns | None = None, note=None):
    """Within this block, :func:`dynotools.cycle.load_cycle` reads lab files with ``columns`` and hands
    each note (a resampled time base, ...) to ``note(text)`` as it reads (the command line shows them)."""
    token = _ACTIVE.set((columns or LabColumns(), note))
    try:
        yield
    finally:
        _ACTIVE.reset(token)


def active_columns() -> LabColumns:
    """The :class:`LabColumns` of the innermost :func:`reading` block (all None outside one)."""
    return _ACTIVE.get()[0]


def add_note(notes: list, text: str) -> None:
    """Append ``text`` to ``notes`` and hand it to the note callback of the active :func:`reading`."""
    notes.append(text)
    callback = _ACTIVE.get()[1]
    if callback is not None:
        callback(text)


# --------------------------------------------------------------------------------------------- dispatch

def is_lab_path(path) -> bool:
    """True for a file the lab readers read by its suffix (MDF, workbook)."""
    return Path(path).suffix.lower() in MDF_SUFFIXES + XLSX_SUFFIXES


def is_strict_csv(text: str, columns: LabColumns | None = None) -> bool:
    """True if ``text`` is for the strict cycle reader: its header is comma-separated and names only the
    strict columns (``time_s``, a ``speed_*`` column, ``phase``, ``grade_pct``, ``altitude_m``), in any
    order, or those of a distance-based cycle (:mod:`dynotools.distance_cycle`), or it has no header at all
    (the strict reader says so). No column may be named in ``columns``."""
    from .cycle import OPTIONAL_COLUMNS, SPEED_COLUMNS
    from .distance_cycle import is_distance_based

    if (columns or active_columns()).names_columns:
        return False
    header = _first_line(text)
    if header is None or ";" in header or "\t" in header:
        return header is None
    cells = [c.strip().strip('"').lower() for c in header.split(",")]
    if _is_number(cells[0]) or is_distance_based(text):
        return True
    strict = {"time_s", *SPEED_COLUMNS, *OPTIONAL_COLUMNS}
    return all(c in strict for c in cells)


def _first_line(text: str):
    for line in io.StringIO(text):
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            return stripped.lstrip("\ufeff")
    return None


def _is_number(text: str) -> bool:
    try:
        float(text.replace(",", "."))
    except ValueError:
        return False
    return True


def load_lab_cycle(path, resample_dt_s: float | None = None, columns: LabColumns | None = None,
                   text: str | None = None, name: str | None = None):
    """The :class:`~dynotools.cycle.Cycle` of a lab file: MDF or workbook by suffix, else a lab CSV
    (``text``: its content, already read)."""
    columns = columns or active_columns()
    path = Path(path)
    suffix = path.suffix.lower()
    notes: list = []
    if suffix in MDF_SUFFIXES:
        trace = mdf_speed(path, columns.speed_channel, notes=notes)
    else:
        sheet = read_xlsx(path, columns.sheet) if suffix in XLSX_SUFFIXES else read_csv_sheet(text, path)
        trace = sheet_trace(sheet, columns.time_column, columns.speed_column, notes=notes)
    return trace_cycle(trace, resample_dt_s, name=name)


# --------------------------------------------------------------------------------------------- sheets

@dataclass
class Sheet:
    """A table read from a lab CSV or a workbook sheet: header cells, an optional units row, and the
    data rows as text cells (``numbers`` of a column parses them); ``rows``: the file's line (CSV) or
    sheet row (workbook) of each data row."""

    path: str
    header: list
    units: list | None
    cells: list                   # data rows, each a list of strings as wide as the header
    rows: list
    where_word: str = "line"      # "line" for a CSV, "sheet 'NAME' row" for a workbook
    decimal_comma: bool = False
    header_row: int | None = None  # where the header is (a fault of the columns is said there)

    def where(self, k: int) -> str:
        return f"{self.where_word} {self.rows[k]}"

    def fail(self, k, text: str):
        """Raise the one-line error of data row ``k`` (None: the file as a whole)."""
        if self.where_word == "line":
            raise CycleFileError(self.path, self.header_row if k is None else self.rows[k], text)
        where = self.where_word.rsplit(" row", 1)[0] if k is None else self.where(k)
        raise InputError(f"{self.path}: {where}: {text}")

    def name_unit(self, index: int):
        """(name, unit) of column ``index``: the unit from the units row, else from the header text."""
        name, unit = split_header(self.header[index])
        if self.units is not None and self.units[index].strip():
            unit = self.units[index].strip().strip("[]()")
        return name, unit

    def numbers(self, index: int, allow_empty: bool = False) -> np.ndarray:
        """The values of column ``index`` as floats (NaN for an empty cell if ``allow_empty``)."""
        if self.decimal_comma:
            column = [row[index].strip().replace(",", ".") for row in self.cells]
        else:
            column = [row[index].strip() for row in self.cells]
        try:
            values = np.array(column, dtype=float)
        except ValueError:
            values = np.array([self._number(k, c, index, allow_empty) for k, c in enumerate(column)], dtype=float)
        bad = ~np.isfinite(values) & ~(allow_empty & np.array([not c for c in column]))
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            self.fail(k, f"{self.header[index].strip()}: {column[k]} is not a finite number")
        return values

    def _number(self, k, cell, index, allow_empty):
        if not cell:
            if allow_empty:
                return math.nan
            self.fail(k, f"{self.header[index].strip()}: empty value")
        try:
            return float(cell)
        except ValueError:
            self.fail(k, f"{self.header[index].strip()}: {cell!r} is not a number")


def split_header(cell: str):
    """(name, unit) of a header cell: ``Speed [km/h]``, ``v (mph)``, ``speed_kph``; unit '' if none."""
    text = cell.strip().strip('"').lstrip("\ufeff").strip()
    match = _UNIT_RE.match(text)
    if match and match.group(1):
        return match.group(1).strip(), match.group(2).strip()
    base, sep, suffix = text.rpartition("_")
    if sep and base and suffix.lower() in _SUFFIX_UNITS:
        return base, _SUFFIX_UNITS[suffix.lower()]
    return text, ""


def _separator(line: str) -> str:
    for sep in (";", "\t"):
        if sep in line:
            return sep
    return ","


def read_csv_sheet(text: str | None, path) -> Sheet:
    """The :class:`Sheet` of a lab CSV (``text``: the file's content; read from ``path`` if None)."""
    from .cycle import read_text_file

    if text is None:
        text = read_text_file(Path(path), "CSV file")
    text = text.lstrip("\ufeff")
    header_line = _first_line(text)
    if header_line is None:
        raise CycleFileError(path, None, "empty file (expected a header naming the time and speed columns)")
    sep = _separator(header_line)
    reader = csv.reader(io.StringIO(text, newline=None), delimiter=sep)
    header, units, cells, rows, header_row = None, None, [], [], None
    try:
        for row in reader:   # blank lines (also ';;;') and comments before the header are skipped
            if header is None or not cells:
                if not any(c.strip() for c in row) or (header is None and row[0].lstrip().startswith("#")):
                    continue
                if header is None:
                    header, width, header_row = row, len(row), reader.line_num
                    continue
                if units is None and _is_units_row(row):
                    units = (row + [""] * width)[:width]
                    continue
            elif not any(row):
                continue
            cells.append(row if len(row) == width else _fit_row(row, width, path, reader.line_num))
            rows.append(reader.line_num)
    except csv.Error as err:
        raise CycleFileError(path, reader.line_num, f"malformed CSV: {err}") from None
    if header is not None and _is_number(header[0].strip().lstrip("\ufeff")):
        raise CycleFileError(path, 1, "no header: the first line must name the columns, e.g. 'Time [s];Speed [km/h]'")
    return Sheet(str(path), header, units, cells, rows, "line", decimal_comma=sep != ",", header_row=header_row)


def _is_units_row(row) -> bool:
    """A second header line that holds units only (``s;km/h;-``)."""
    cells = [c.strip().strip("[]()").lower() for c in row]
    return (not any(_is_number(c) for c in cells if c)
            and any(si_factor("speed", c) or si_factor("time", c) for c in cells))


def _fit_row(row, width, path, line):
    if len(row) == width:
        return row
    if len(row) > width and not any(c.strip() for c in row[width:]):
        return row[:width]
    if len(row) < width:
        return row + [""] * (width - len(row))
    raise CycleFileError(path, line, f"expected {width} values (as the header has), got {len(row)}")


# --------------------------------------------------------------------------------------------- columns

def find_column(sheet: Sheet, wanted: str, what: str) -> int:
    """Index of the column named ``wanted``: the header text or the name without its unit (any case)."""
    key = wanted.strip().lower()
    for i, cell in enumerate(sheet.header):
        if cell.strip().lower() == key or split_header(cell)[0].lower() == key:
            return i
    names = ", ".join(repr(c.strip()) for c in sheet.header)
    sheet.fail(None, f"no {what} column {wanted!r} (columns: {names})")


def time_column(sheet: Sheet, wanted: str | None = None) -> int:
    """Index of the time column: ``wanted``, else a column named like time, else the first with a time unit."""
    if wanted:
        return find_column(sheet, wanted, "time")
    names = [sheet.name_unit(i) for i in range(len(sheet.header))]
    for i, (name, _unit) in enumerate(names):
        if name.lower() in TIME_NAMES:
            return i
    for i, (_name, unit) in enumerate(names):
        if unit and si_factor("time", unit):
            return i
    sheet.fail(None, f"no time column: name one, or give it a header such as 'Time [s]' "
               f"(columns: {', '.join(repr(c.strip()) for c in sheet.header)})")


def speed_column(sheet: Sheet, wanted: str | None = None, measured: bool = False) -> int:
    """Index of the speed column: ``wanted``, else the only column with a speed unit (``measured``: the
    one named like a measured speed first); several or none is an error that lists them."""
    if wanted:
        return find_column(sheet, wanted, "speed")
    names = [sheet.name_unit(i) for i in range(len(sheet.header))]
    speeds = [i for i, (_n, unit) in enumerate(names) if unit and si_factor("speed", unit)]
    if measured and len(speeds) > 1:
        preferred = [i for i in speeds if any(w in names[i][0].lower() for w in MEASURED_WORDS)]
        speeds = preferred if len(preferred) == 1 else speeds
    if len(speeds) == 1:
        return speeds[0]
    if speeds:
        listed = ", ".join(repr(sheet.header[i].strip()) for i in speeds)
        sheet.fail(None, f"several speed columns ({listed}): name the one to use")
    named = [i for i, (n, _u) in enumerate(names) if n.lower() in SPEED_WORDS]
    if named:
        cell, unit = sheet.header[named[0]].strip(), names[named[0]][1]
        fault = f"unit {unit!r} is not a speed unit" if unit else "names no unit"
        sheet.fail(None, f"speed column {cell!r}: {fault}: give it in the header, e.g. 'Speed [km/h]' "
                   f"({known_units('speed')})")
    sheet.fail(None, f"no speed column: none names a speed unit ({known_units('speed')}), e.g. 'Speed [km/h]' "
               f"(columns: {', '.join(repr(c.strip()) for c in sheet.header)})")


def column_factor(sheet: Sheet, index: int, quantity: str, default_unit: str | None = None) -> float:
    """The factor to SI of column ``index``'s unit for ``quantity`` (``default_unit`` if it names none)."""
    name, unit = sheet.name_unit(index)
    unit = unit or default_unit or ""
    factor = si_factor(quantity, unit)
    if factor is None:
        what = f"unit {unit!r}" if unit else "no unit"
        sheet.fail(None, f"column {sheet.header[index].strip()!r}: {what} is not a {quantity} unit "
                   f"({known_units(quantity)})")
    return factor


@dataclass
class Trace:
    """A speed trace read from a lab file: times (s, increasing) and speeds (m/s), with what it came from.

    ``where(k)`` names sample ``k`` in the file (a line, a sheet row or a channel sample) for messages;
    ``fail(k, text)`` raises the one-line error there. ``grade`` (fractions) and ``phase`` labels are
    per sample or None. ``notes``: what a reader should know (resampling, ...).
    """

    path: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    source: str
    fail: object
    grade: np.ndarray | None = None
    phase: list | None = None
    notes: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)


def sheet_trace(sheet: Sheet, time_name=None, speed_name=None, measured: bool = False, notes=None) -> Trace:
    """The time and speed (and grade and phase, if the sheet has them) of a :class:`Sheet`.

    ``measured``: a recording's measured speed (empty speed cells drop their rows; a column named like a
    measured speed is preferred). Raises InputError naming the file, the row and the fault.
    """
    if not sheet.cells:
        sheet.fail(None, "no data rows after the header")
    ti = time_column(sheet, time_name)
    vi = speed_column(sheet, speed_name, measured)
    t = sheet.numbers(ti, allow_empty=measured) * column_factor(sheet, ti, "time", "s")
    v = sheet.numbers(vi, allow_empty=measured) * column_factor(sheet, vi, "speed")
    keep = np.isfinite(v) & np.isfinite(t) if measured else None
    grade = phase = None
    names = [sheet.name_unit(i) for i in range(len(sheet.header))]
    for i, (name, unit) in enumerate(names):
        if name.lower() == "grade" and unit == "%" and not measured:
            grade = sheet.numbers(i) / 100.0
        elif name.lower() == "phase" and not measured:
            phase = [row[i].strip() for row in sheet.cells]
    source = f"{sheet.header[ti].strip()!r} and {sheet.header[vi].strip()!r}"
    trace = Trace(sheet.path, t, v, source, sheet.fail, grade, phase, notes if notes is not None else [])
    trace.extra["sheet"], trace.extra["columns"] = sheet, (ti, vi)
    if keep is not None:
        trace.extra["kept_rows"] = np.flatnonzero(keep)
        trace.time_s, trace.speed_mps = t[keep], v[keep]
    return trace


# --------------------------------------------------------------------------------------------- xlsx

_NS = "{http://schemas.openxmlformats.org/spreadsheetml/2006/main}"
_REL_ID = "{http://schemas.openxmlformats.org/officeDocument/2006/relationships}id"
_CELL_RE = re.compile(r"([A-Z]+)(\d+)")


def read_xlsx(path, sheet_name: str | None = None) -> Sheet:
    """The :class:`Sheet` of a workbook's first sheet (or ``sheet_name``): the first non-empty row is the
    header, a row of units only may follow."""
    from xml.etree import ElementTree

    path = Path(path)
    try:
        with zipfile.ZipFile(path) as book:
            name, part = _sheet_part(book, path, sheet_name)
            strings = _shared_strings(book, path)
            table = list(_sheet_rows(book, part, strings, path))
    except (zipfile.BadZipFile, OSError) as err:
        raise InputError(f"{path}: not a readable Excel workbook (.xlsx is a zip archive): {err}") from None
    except ElementTree.ParseError as err:
        raise InputError(f"{path}: not a readable Excel workbook: bad XML ({err})") from None
    table = [(r, cells) for r, cells in table if any(c.strip() for c in cells)]
    if not table:
        raise InputError(f"{path}: sheet {name!r} is empty")
    width = len(table[0][1])
    header, rest = table[0][1], table[1:]
    units = None
    if rest and _is_units_row(rest[0][1]):
        units, rest = (rest[0][1] + [""] * width)[:width], rest[1:]
    cells = [(row + [""] * width)[:width] for _r, row in rest]
    return Sheet(str(path), header, units, cells, [r for r, _ in rest], f"sheet {name!r} row", decimal_comma=True)


def _read_part(book, part: str, path) -> bytes:
    info = book.getinfo(part)
    if info.file_size > MAX_XLSX_PART_BYTES:
        raise InputError(f"{path}: {part} is {info.file_size / 2**20:.0f} MiB unpacked: too large")
    return book.read(part)


def _sheet_part(book, path, wanted):
    """(sheet name, the zip member of its XML) of ``wanted`` (None: the first sheet)."""
    from xml.etree import ElementTree

    try:
        workbook = ElementTree.fromstring(_read_part(book, "xl/workbook.xml", path))
        rels = ElementTree.fromstring(_read_part(book, "xl/_rels/workbook.xml.rels", path))
    except KeyError as err:
        raise InputError(f"{path}: not an Excel workbook: no {err.args[0]}") from None
    targets = {r.get("Id"): r.get("Target", "") for r in rels}
    sheets = [(s.get("name", ""), targets.get(s.get(_REL_ID))) for s in workbook.iter(f"{_NS}sheet")]
    if not sheets:
        raise InputError(f"{path}: the workbook has no sheets")
    if wanted is None:
        name, target = sheets[0]
    else:
        found = [s for s in sheets if s[0] == wanted] or [s for s in sheets if s[0].lower() == wanted.lower()]
        if not found:
            raise InputError(f"{path}: no sheet {wanted!r} (sheets: {', '.join(repr(s[0]) for s in sheets)})")
        name, target = found[0]
    if not target:
        raise InputError(f"{path}: sheet {name!r} has no part in the workbook")
    part = target.lstrip("/") if target.startswith("/") else f"xl/{target}"
    return name, part


def _shared_strings(book, path) -> list:
    from xml.etree import ElementTree

    if "xl/sharedStrings.xml" not in book.namelist():
        return []
    root = ElementTree.fromstring(_read_part(book, "xl/sharedStrings.xml", path))
    return ["".join(t.text or "" for t in si.iter(f"{_NS}t")) for si in root.iter(f"{_NS}si")]


def _column_index(letters: str) -> int:
    index = 0
    for ch in letters:
        index = index * 26 + ord(ch) - 64
    return index - 1


def _sheet_rows(book, part, strings, path):
    """(row number, cells as text) of each row of a sheet part."""
    from xml.etree import ElementTree

    try:
        handle = book.open(part)
    except KeyError:
        raise InputError(f"{path}: the workbook has no part {part}") from None
    with handle:
        row_number = 0
        for _event, element in ElementTree.iterparse(handle):
            if element.tag != f"{_NS}row":
                continue
            row_number = int(element.get("r") or row_number + 1)
            cells = {}
            for position, cell in enumerate(element.iter(f"{_NS}c")):
                match = _CELL_RE.match(cell.get("r") or "")
                column = _column_index(match.group(1)) if match else position
                cells[column] = _cell_text(cell, strings)
            element.clear()
            width = max(cells) + 1 if cells else 0
            yield row_number, [cells.get(i, "") for i in range(width)]


def _cell_text(cell, strings) -> str:
    kind = cell.get("t")
    if kind == "inlineStr":
        return "".join(t.text or "" for t in cell.iter(f"{_NS}t"))
    value = cell.find(f"{_NS}v")
    text = value.text if value is not None and value.text is not None else ""
    if kind == "s" and text:
        index = int(text)
        return strings[index] if 0 <= index < len(strings) else ""
    return text


# --------------------------------------------------------------------------------------------- MDF

def open_mdf(path):
    """An asammdf ``MDF`` of ``path`` (close it), else InputError naming the file."""
    from asammdf import MDF

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file" if not path.exists() else f"{path}: not a file")
    try:
        return MDF(path)
    except Exception as err:  # asammdf raises MdfException, struct.error, ... on a file that is not MDF
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise InputError(f"{path}: not a readable MDF file: {text}") from None


def mdf_channels(mdf) -> list:
    """(name, group, index, unit) of every channel that is not its group's master (time) channel."""
    out = []
    for name, places in mdf.channels_db.items():
        for group, index in places:
            if mdf.masters_db.get(group) == index:
                continue
            out.append((name, group, index, mdf.get_channel_unit(name, group, index)))
    return sorted(out, key=lambda c: (c[1], c[2]))


def pick_speed_channel(channels, path, wanted=None, measured: bool = False):
    """The (name, group, index, unit) of the speed channel: ``wanted`` (any case), else the only channel
    with a speed unit (``measured``: one named like a measured speed first)."""
    if wanted:
        found = ([c for c in channels if c[0] == wanted]
                 or [c for c in channels if c[0].lower() == wanted.strip().lower()])
        if not found:
            speeds = [c[0] for c in channels if si_factor("speed", c[3])]
            hint = f"speed channels: {', '.join(speeds)}" if speeds else f"{len(channels)} channels, none in a speed unit"
            raise InputError(f"{path}: no channel {wanted!r} ({hint})")
        return found[0]
    speeds = [c for c in channels if si_factor("speed", c[3])]
    if measured and len(speeds) > 1:
        preferred = [c for c in speeds if any(w in c[0].lower() for w in MEASURED_WORDS)]
        speeds = preferred if len(preferred) == 1 else speeds
    if len(speeds) == 1:
        return speeds[0]
    if speeds:
        raise InputError(f"{path}: several speed channels ({', '.join(c[0] for c in speeds)}): name the one to use")
    raise InputError(f"{path}: no channel in a speed unit ({known_units('speed')}) among its {len(channels)} "
                     f"channels: name the speed channel")


def mdf_signal(mdf, path, channel, quantity: str):
    """(timestamps s, values SI) of ``channel`` (name, group, index, unit), else InputError naming it."""
    name, group, index, unit = channel
    factor = si_factor(quantity, unit)
    if factor is None:
        raise InputError(f"{path}: channel {name!r}: unit {unit!r} is not a {quantity} unit ({known_units(quantity)})")
    try:
        signal = mdf.get(name, group=group, index=index)
    except Exception as err:  # a damaged data block
        raise InputError(f"{path}: channel {name!r} cannot be read: {err}") from None
    samples = np.asarray(signal.samples)
    if samples.dtype.kind not in "fiub" or samples.ndim != 1:
        raise InputError(f"{path}: channel {name!r} holds {samples.dtype} values, not numbers")
    return np.asarray(signal.timestamps, dtype=float), samples.astype(float) * factor


def mdf_speed(path, channel_name=None, notes=None) -> Trace:
    """The speed trace of an MDF file's speed channel, on its group's time base."""
    mdf = open_mdf(path)
    try:
        channel = pick_speed_channel(mdf_channels(mdf), path, channel_name)
        t, v = mdf_signal(mdf, path, channel, "speed")
    finally:
        mdf.close()
    return channel_trace(path, channel, t, v, notes)


def channel_trace(path, channel, t, v, notes=None) -> Trace:
    """A :class:`Trace` of one MDF channel (name, group, index, unit) with times ``t`` and SI values ``v``."""
    name = channel[0]

    def fail(k, text):
        where = "" if k is None else f" sample {k} (t = {t[k]:g} s)"
        raise InputError(f"{path}: channel {name!r}{where}: {text}")

    bad = ~np.isfinite(v) | ~np.isfinite(t)
    if bad.any():
        fail(int(np.flatnonzero(bad)[0]), "not a finite number")
    return Trace(str(path), t, v, f"channel {name!r} [{channel[3]}]", fail, notes=notes if notes is not None else [])


# --------------------------------------------------------------------------------------------- cycles

def nominal_step(steps) -> float:
    """The uniform step a non-uniform time base is resampled onto: the median step, rounded to the fewest
    significant digits (1 to 3) that stay within 0.5 % of it (0.09995 s -> 0.1 s, 1/30 s -> 0.0333 s)."""
    step = float(np.median(steps))
    for digits in (1, 2, 3):
        rounded = round(step, digits - 1 - int(math.floor(math.log10(step))))
        if abs(rounded - step) <= 0.005 * step:
            return rounded
    return rounded


def check_trace(trace: Trace, cycle: bool = True) -> None:
    """Refuse a trace whose times do not increase or whose speeds are negative (``cycle``) or too high."""
    t, v = trace.time_s, trace.speed_mps
    if t.size < _MIN_SAMPLES:
        trace.fail(None, f"only {t.size} sample(s); a trace needs at least {_MIN_SAMPLES}")
    steps = np.diff(t)
    if (steps <= 0).any():
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        trace.fail(k, f"time {t[k]:g} s does not increase (previous {t[k - 1]:g} s)")
    if cycle and (v < 0).any():
        k = int(np.flatnonzero(v < 0)[0])
        trace.fail(k, f"negative speed {v[k] * KMH_PER_MPS:g} km/h")
    if (v * KMH_PER_MPS > _MAX_SPEED_KMH).any():
        k = int(np.flatnonzero(v * KMH_PER_MPS > _MAX_SPEED_KMH)[0])
        trace.fail(k, f"speed {v[k] * KMH_PER_MPS:g} km/h is above {_MAX_SPEED_KMH:g} km/h")


def uniform_grid(trace: Trace, resample_dt_s: float | None = None):
    """(t0, dt, indices or None) of a trace's uniform grid: its own step when the step is uniform (None:
    no resampling), else ``resample_dt_s`` or :func:`nominal_step`, with a note in ``trace.notes``."""
    from .cycle import DT_REL_TOL, resampled_count

    t = trace.time_s
    steps = np.diff(t)
    uniform = not np.any(np.abs(steps - steps[0]) > DT_REL_TOL * steps[0] + 1e-9)
    if uniform and resample_dt_s is None:
        return float(t[0]), float((t[-1] - t[0]) / (t.size - 1)), None
    dt = float(resample_dt_s) if resample_dt_s is not None else nominal_step(steps)
    count = resampled_count(float(t[-1] - t[0]), dt, what=f"{trace.path}: resampling")
    if count < _MIN_SAMPLES:
        trace.fail(None, f"resampled to {dt:g} s the trace has only {count} sample(s)")
    if not uniform:
        add_note(trace.notes, f"{trace.path}: {trace.source}: time steps of {steps.min():g} to {steps.max():g} s; "
                              f"resampled linearly onto a uniform {dt:g} s step ({count} samples)")
    return float(t[0]), dt, t[0] + dt * np.arange(count)


def trace_cycle(trace: Trace, resample_dt_s: float | None = None, name: str | None = None):
    """The :class:`~dynotools.cycle.Cycle` of a lab trace (resampled onto a uniform step if it is not
    uniform, or onto ``resample_dt_s``)."""
    from .cycle import Cycle, labels_at

    check_trace(trace)
    t0, dt, grid = uniform_grid(trace, resample_dt_s)
    speed, grade, labels = trace.speed_mps, trace.grade, trace.phase
    if grid is not None:
        speed = np.interp(grid, trace.time_s, speed)
        grade = None if grade is None else np.interp(grid, trace.time_s, grade)
        labels = None if labels is None else labels_at(trace.time_s, labels, grid)
    path = Path(trace.path)
    try:
        cycle = Cycle(name or path.stem, speed, dt, t0, str(path), grade_profile=grade,
                      phase_labels=None if labels is None else tuple(labels))
    except InputError as err:
        raise InputError(f"{path}: {err}") from None
    cycle.meta["notes"] = list(trace.notes)
    cycle.meta["read_from"] = trace.source
    return cycle
