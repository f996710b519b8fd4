"""Runs recorded by other systems: the measured speed of a drive on the time of the cycle it drove.

A test cell's automation system, a data logger or CANalyzer records a run as ASAM MDF4, a CAN log (BLF,
ASC, TRC, candump) or a CSV; dynotools' own exports are such files too. :func:`read_recording` reads the
measured speed from any of them:

- MDF4 (``.mf4``, ``.mdf``): a speed channel (named, else the only one in a speed unit, else the only one
  named like a measured speed: ``measured_speed`` of a dynotools export) on its group's time base;
- a CSV or workbook (:mod:`dynotools.labfiles`): a time and a speed column; rows without a speed are
  another signal's rows (a dynotools CSV export) and are skipped;
- a CAN log: the frames decoded with a protocol profile (the feedback's measured speed, checked as
  replay checks it) or with a DBC signal named ``MESSAGE.SIGNAL``.

The recording's time is mapped onto the cycle's (:func:`align`) by the first of:

1. the cycle time the recording carries per sample (a channel or column named ``*cycle_time*`` beside the
   speed, as dynotools' MF4 and CSV exports have it): "aligned on the recorded cycle time";
2. the cycle time of the setpoint frames of a CAN log (run mode ``run``, and ``stop`` after a cycle that
   ended): a feedback frame takes the cycle time of the setpoint that follows it, as replay logs it;
3. the recording's own time from its first sample, in real time (1 s of recording is 1 s of cycle), and
   when the recording starts earlier than the cycle (its first movement comes more than
   :data:`ALIGN_TOLERANCE_S` after the target's), on the first movement (the first crossing of
   :data:`MOVING_KMH`); the report says which and by how much.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..labfiles import (MDF_SUFFIXES, XLSX_SUFFIXES, LabColumns, add_note, active_columns, mdf_channels,
                        mdf_signal, open_mdf, pick_speed_channel, read_csv_sheet, read_xlsx, sheet_trace)
from ..units import KMH_PER_MPS, known_units, si_factor

CAN_LOG_SUFFIXES = (".blf", ".asc", ".trc", ".log")
SHEET_SUFFIXES = (".csv", ".txt") + XLSX_SUFFIXES
RECORDING_SUFFIXES = (".mcap",) + MDF_SUFFIXES + CAN_LOG_SUFFIXES + SHEET_SUFFIXES
#: a speed above this is moving, for the first movement of a trace, km/h
MOVING_KMH = 1.0
#: a recording whose first movement comes later than the target's by more than this started earlier, s
ALIGN_TOLERANCE_S = 2.0


@dataclass
class Recording:
    """The measured speed of a recorded run.

    ``time_s``: the recording's time of each speed sample (s, from its own origin); ``speed_mps``: the
    speed; ``cycle_time_s``: the cycle time of each sample when the recording carries it, else None;
    ``speed_source`` and ``cycle_time_source`` say where they came from; ``notes``: what a reader
    should know (frames that failed their checks, ...).
    """

    path: str
    format: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    speed_source: str
    cycle_time_s: np.ndarray | None = None
    cycle_time_source: str | None = None
    notes: list = field(default_factory=list)

    def summary(self) -> dict:
        """The JSON-ready description of the recording for a report."""
        span = float(self.time_s[-1] - self.time_s[0]) if self.time_s.size else 0.0
        return {"path": self.path, "format": self.format, "speed": self.speed_source, "samples": int(self.time_s.size),
                "duration_s": span, "cycle_time": self.cycle_time_source}


def recording_format(path) -> str:
    """The kind of recording ``path`` is by its suffix: mcap, mdf, can, sheet (else InputError)."""
    suffix = Path(path).suffix.lower()
    for kind, suffixes in (("mcap", (".mcap",)), ("mdf", MDF_SUFFIXES), ("can", CAN_LOG_SUFFIXES),
                           ("sheet", SHEET_SUFFIXES)):
        if suffix in suffixes:
            return kind
    raise InputError(f"{path}: unknown recording format {suffix or '(no suffix)'!r}; the suffix picks it: "
                     f"{', '.join(RECORDING_SUFFIXES)}")


def read_recording(path, measured_speed: str | None = None, profile=None, dbc=None,
                   columns: LabColumns | None = None) -> Recording:
    """The measured speed of the recording ``path`` (an MDF4, CAN log, CSV or workbook; by suffix).

    ``measured_speed``: the speed's channel (MDF), column (CSV, workbook) or DBC signal (CAN log,
    ``MESSAGE.SIGNAL`` or a signal name unique in the DBC); default: found by name and unit (MDF, CSV)
    or the profile's measured speed (CAN). ``profile``, ``dbc``: how a CAN log is decoded (default
    the shipped ``dynotools`` profile). ``columns``: the time column and sheet of a CSV or workbook, and
    the speed channel or column when ``measured_speed`` is not given (default: the active
    :func:`dynotools.labfiles.reading`'s).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file" if not path.exists() else f"{path}: not a file")
    kind = recording_format(path)
    columns = columns or active_columns()
    if kind == "mdf":
        return read_mdf_recording(path, measured_speed or columns.speed_channel)
    if kind == "sheet":
        return read_sheet_recording(path, measured_speed or columns.speed_column, columns)
    if kind == "can":
        return read_can_recording(path, measured_speed, profile, dbc)
    raise InputError(f"{path}: a dynotools MCAP log is read by compare itself, not as a foreign recording")


def _is_cycle_time_name(name: str) -> bool:
    key = name.lower().replace(" ", "_").replace("-", "_")
    return "cycle_time" in key or "cycletime" in key


# ------------------------------------------------------------------------------------------ MDF

def read_mdf_recording(path, measured_speed=None) -> Recording:
    """The speed channel of an MDF file, with the cycle-time channel of its group if it has one."""
    mdf = open_mdf(path)
    try:
        channels = mdf_channels(mdf)
        channel = pick_speed_channel(channels, path, measured_speed, measured=True)
        t, v = mdf_signal(mdf, path, channel, "speed")
        recording = Recording(str(path), "mdf", t, v, f"channel {channel[0]!r} [{channel[3]}]")
        clock = [c for c in channels if c[1] == channel[1] and c is not channel and _is_cycle_time_name(c[0])
                 and si_factor("time", c[3])]
        if clock:
            ct, cycle_time = mdf_signal(mdf, path, clock[0], "time")
            if ct.shape == t.shape:
                recording.cycle_time_s = cycle_time
                recording.cycle_time_source = f"channel {clock[0][0]!r}"
    finally:
        mdf.close()
    _check_finite(recording)
    return recording


def _check_finite(recording) -> None:
    bad = ~np.isfinite(recording.speed_mps) | ~np.isfinite(recording.time_s)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(f"{recording.path}: {recording.speed_source} sample {k}: not a finite number")
    if recording.time_s.size < 2:
        raise InputError(f"{recording.path}: {recording.speed_source}: {recording.time_s.size} sample(s), "
                         f"too few to rate")


# ------------------------------------------------------------------------------------------ CSV, xlsx

def read_sheet_recording(path, measured_speed=None, columns: LabColumns | None = None) -> Recording:
    """The time and speed columns of a CSV or workbook, with a cycle-time column if it has one."""
    columns = columns or LabColumns()
    suffix = Path(path).suffix.lower()
    sheet = read_xlsx(path, columns.sheet) if suffix in XLSX_SUFFIXES else read_csv_sheet(None, path)
    trace = sheet_trace(sheet, columns.time_column, measured_speed, measured=True)
    ti, vi = trace.extra["columns"]
    kept = trace.extra["kept_rows"]
    recording = Recording(str(path), "csv" if suffix not in XLSX_SUFFIXES else "xlsx", trace.time_s,
                          trace.speed_mps, f"column {sheet.header[vi].strip()!r}")
    for i, cell in enumerate(sheet.header):
        name, unit = sheet.name_unit(i)
        if i in (ti, vi) or not _is_cycle_time_name(name) or not si_factor("time", unit or "s"):
            continue
        values = sheet.numbers(i, allow_empty=True)[kept] * si_factor("time", unit or "s")
        if np.isfinite(values).all():
            recording.cycle_time_s, recording.cycle_time_source = values, f"column {cell.strip()!r}"
            break
    _check_finite(recording)
    return recording


# ------------------------------------------------------------------------------------------ CAN logs

def _can_messages(path):
    import can

    try:
        reader = can.LogReader(str(path))
    except Exception as err:  # python-can raises ValueError, struct.error, ... on a bad file
        raise InputError(f"{path}: not a readable CAN log: {err}") from None
    try:
        yield from reader
    except Exception as err:
        raise InputError(f"{path}: not a readable CAN log: {err}") from None
    finally:
        reader.stop()


def read_can_recording(path, measured_speed=None, profile=None, dbc=None) -> Recording:
    """The measured speed of a CAN log: the profile's feedback speed (with the setpoints' cycle time as
    the clock), or the DBC signal ``measured_speed``."""
    if measured_speed:
        return _signal_recording(path, measured_speed, profile, dbc)
    from ..can.profile import load_profile
    from ..can.protocol import FrameRejected, Protocol

    protocol = profile if isinstance(profile, Protocol) else load_profile(profile, dbc=dbc)
    receiver = protocol.feedback_receiver()
    has_clock = "cycle_time" in protocol.setpoint.roles
    feedback, setpoints, rejected = [], [], 0
    for msg in _can_messages(path):
        codec = receiver.codec_for(msg)
        if codec is not None:
            try:
                fb = receiver.receive_from(codec, bytes(msg.data))
            except FrameRejected:
                rejected += 1
                continue
            if fb is not None:
                feedback.append((msg.timestamp, fb.speed_mps))
        elif has_clock and protocol.setpoint.frame.matches(msg):
            try:
                sp = protocol.decode_setpoint(bytes(msg.data))
            except FrameRejected:
                continue
            setpoints.append((msg.timestamp, sp.cycle_time_s, int(sp.run_mode)))
    if len(feedback) < 2:
        raise InputError(f"{path}: {len(feedback)} frame(s) of {protocol.feedback_frame.describe()} (profile "
                         f"{protocol.name}): nothing to rate")
    t = np.array([f[0] for f in feedback])
    v = np.array([f[1] for f in feedback])
    recording = Recording(str(path), "can", t, v, f"{protocol.feedback_frame.name}."
                          f"{protocol.feedback.roles['speed'].signal.name} (profile {protocol.name})")
    if rejected:
        add_note(recording.notes, f"{path}: {rejected} feedback frame(s) failed their checksum or counter "
                                  f"check and were left out")
    _setpoint_clock(recording, setpoints, protocol)
    return recording


def _setpoint_clock(recording, setpoints, protocol) -> None:
    """Map the feedback onto the cycle time of the setpoint frames in run mode (and stop after a cycle
    that ended, not after a ramp-down); the feedback outside that span is dropped."""
    from ..can.protocol import RunMode

    if not setpoints or not protocol.run_mode_values:
        return
    t = np.array([s[0] for s in setpoints])
    cycle_time = np.array([s[1] for s in setpoints])
    mode = np.array([s[2] for s in setpoints])
    running = np.flatnonzero(mode == RunMode.RUN)
    if running.size < 2:
        return
    first, last = running[0], running[-1]
    ramp = np.flatnonzero(mode[first:] == RunMode.RAMP_DOWN)
    if ramp.size == 0:
        stops = np.flatnonzero(mode[last:] == RunMode.STOP)
        last = last + stops[-1] if stops.size else last
    keep = slice(first, last + 1)
    t_clock, c_clock = t[keep], cycle_time[keep]
    inside = (recording.time_s >= t_clock[0]) & (recording.time_s <= t_clock[-1])
    recording.time_s, recording.speed_mps = recording.time_s[inside], recording.speed_mps[inside]
    # a feedback frame belongs to the setpoint that follows it (replay logs the cycle time of the setpoint
    # it is about to send); a cycle-time signal coarser than the setpoint step repeats its value over
    # several frames: the clock runs linearly between the frames where each value was first reached
    reached = np.concatenate([[True], np.diff(c_clock) != 0])
    following = t_clock[np.searchsorted(t_clock, recording.time_s, side="left").clip(max=t_clock.size - 1)]
    recording.cycle_time_s = np.interp(following, t_clock[reached], c_clock[reached])
    recording.cycle_time_source = (f"{protocol.setpoint_frame.name}."
                                   f"{protocol.setpoint.roles['cycle_time'].signal.name} of the setpoints in run mode")


def _signal_recording(path, name, profile, dbc) -> Recording:
    """The values of one DBC signal (``MESSAGE.SIGNAL`` or a unique signal name) in a CAN log."""
    import cantools

    if dbc is None:
        from ..can.profile import load_profile

        dbc = load_profile(profile).dbc_path
    try:
        db = cantools.database.load_file(str(dbc))
    except Exception as err:
        raise InputError(f"{dbc}: not a readable DBC: {err}") from None
    message, signal = _find_signal(db, name, dbc)
    factor = si_factor("speed", signal.unit or "")
    if factor is None:
        raise InputError(f"{dbc}: signal {message.name}.{signal.name}: unit {signal.unit!r} is not a speed unit "
                         f"({known_units('speed')})")
    times, values = [], []
    for msg in _can_messages(path):
        if msg.arbitration_id == message.frame_id and bool(msg.is_extended_id) == message.is_extended_frame:
            try:
                decoded = message.decode(bytes(msg.data), decode_choices=False)
            except Exception:
                continue
            times.append(msg.timestamp)
            values.append(float(decoded[signal.name]) * factor)
    if len(times) < 2:
        raise InputError(f"{path}: {len(times)} frame(s) of {message.name} (id 0x{message.frame_id:x}): nothing to rate")
    return Recording(str(path), "can", np.array(times), np.array(values), f"{message.name}.{signal.name} ({dbc})")


def _find_signal(db, name, dbc):
    msg_name, sep, sig_name = name.rpartition(".")
    found = []
    for message in db.messages:
        if sep and message.name != msg_name:
            continue
        found += [(message, s) for s in message.signals if s.name == (sig_name if sep else name)]
    if len(found) == 1:
        return found[0]
    if found:
        raise InputError(f"{dbc}: signal {name!r} is in {len(found)} messages "
                         f"({', '.join(m.name for m, _ in found)}): name it as MESSAGE.SIGNAL")
    raise InputError(f"{dbc}: no signal {name!r}")


# ------------------------------------------------------------------------------------------ alignment

def first_movement_s(time_s, speed_mps, moving_kmh: float = MOVING_KMH):
    """The time the speed first rises above ``moving_kmh`` (interpolated), or None if it never does."""
    time_s, speed_kmh = np.asarray(time_s, dtype=float), np.asarray(speed_mps, dtype=float) * KMH_PER_MPS
    above = np.flatnonzero(speed_kmh > moving_kmh)
    if above.size == 0:
        return None
    k = int(above[0])
    if k == 0:
        return float(time_s[0])
    frac = (moving_kmh - speed_kmh[k - 1]) / (speed_kmh[k] - speed_kmh[k - 1])
    return float(time_s[k - 1] + frac * (time_s[k] - time_s[k - 1]))


def align(recording: Recording, target) -> tuple:
    """(cycle time of each sample, speeds, alignment report) of a recording against its ``target`` Cycle.

    The alignment report: ``method`` (``cycle time``, ``time`` or ``first movement``), ``offset_s`` (the
    recording time at the cycle's start, for the last two), ``text`` (one line for the report).
    """
    if recording.cycle_time_s is not None:
        return recording.cycle_time_s, recording.speed_mps, {
            "method": "cycle time", "offset_s": None,
            "text": f"on the cycle time the recording carries ({recording.cycle_time_source})"}
    t = recording.time_s - recording.time_s[0]
    moved = first_movement_s(t, recording.speed_mps)
    target_moved = first_movement_s(target.time_s - target.t0_s, target.speed_mps)
    out = {"method": "time", "offset_s": 0.0, "recording_first_movement_s": moved,
           "target_first_movement_s": target_moved,
           "text": "on time: the recording's first sample is the cycle's start (1 s of recording = 1 s of cycle)"}
    if moved is None or target_moved is None:
        return t, recording.speed_mps, out
    lead = moved - target_moved
    if lead > ALIGN_TOLERANCE_S:
        out.update(method="first movement", offset_s=lead,
                   text=f"on the first movement: the recording starts {lead:.2f} s before the cycle (it moves "
                        f"at {moved:.2f} s, the target at {target_moved:.2f} s)")
        return t - lead, recording.speed_mps, out
    if lead < -ALIGN_TOLERANCE_S:
        out["text"] += (f"; the recording moves {-lead:.2f} s before the target does: it may have started "
                        f"after the cycle")
    return t, recording.speed_mps, out

