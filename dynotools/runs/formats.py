"""The file formats a run is written to besides MCAP, picked by suffix (as python-can's ``Logger`` does).

- ``.mf4``: ASAM MDF 4.10 through asammdf: one channel group per topic with the physical channels
  (:data:`dynotools.runs.columns.CHANNELS`, with units), and the raw frames as CAN bus logging in the
  MDF bus-logging layout (a ``CAN_DataFrame`` channel group with a CAN bus source, the layout python-can's
  ``MF4Writer`` and Vector tools write), so that ``MDF.extract_bus_logging`` with the DBC decodes them.
  The log's attachments (cycle CSV, profile and DBC) and its metadata (``dynotools.json``) are attached.
- ``.blf``, ``.asc``, ``.trc``, ``.log`` (candump): the raw frames through python-can's writers
  (``can.Logger`` picks the writer by suffix); the text formats' lines after the first frame are
  formatted in blocks in the writer's layout (:mod:`.textlogs`).
- ``.csv``: the physical channels on one time base (the log times of all setpoints and feedback,
  merged), ``time_s`` since the first sample, units in the column names; a channel's cell is empty in
  the rows of the other topic's samples; each number the shortest text that reads back to its double.

Every function writes the file it is given (the callers write to a temporary file and rename it).
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path

import numpy as np
import orjson

from .columns import CHANNEL_TOPICS, CHANNELS, FLAG_EXTENDED, FLAG_RX
from .frametext import CLASSIC_MAX_BYTES
from .schema import DBC_ATTACHMENT

#: suffixes whose files hold the raw frames only, written by python-can
CAN_LOG_SUFFIXES = (".blf", ".asc", ".trc", ".log")
#: suffixes written from the columns of a whole run
COLUMN_SUFFIXES = (".mf4", ".csv")
EXPORT_SUFFIXES = COLUMN_SUFFIXES + CAN_LOG_SUFFIXES

#: the MF4 channel group of each topic
GROUP_NAMES = {CHANNEL_TOPICS[0]: "setpoint", CHANNEL_TOPICS[1]: "feedback"}
METADATA_ATTACHMENT = "dynotools.json"


def run_dbc(attachments: dict):
    """(name, bytes) of the DBC a run's log carries (its profile's, else the one older logs attach),
    or None."""
    names = sorted(n for n in attachments if n.startswith("profile/") and n.lower().endswith(".dbc"))
    if names:
        return names[0], attachments[names[0]]
    if DBC_ATTACHMENT in attachments:
        return DBC_ATTACHMENT, attachments[DBC_ATTACHMENT]
    return None


def _seconds(times, start_ns: int) -> np.ndarray:
    return (np.frombuffer(times, dtype=np.int64) - start_ns) / 1e9


def _sorted_topic(columns, topic, start_ns):
    """(seconds since ``start_ns``, {channel: values}) of one topic, in log time order."""
    t = _seconds(columns.times[topic], start_ns)
    order = np.argsort(t, kind="stable")
    values = {c: np.frombuffer(columns.values[c], dtype=np.float64)[order] for c in CHANNELS if c.topic == topic}
    return t[order], values


# ------------------------------------------------------------------------------------------ MF4

#: the CAN_DataFrame record of the MDF bus-logging layout (as python-can's MF4Writer writes it)
CAN_DATA_FRAME = np.dtype([
    ("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.IDE", "<u1"),
    ("CAN_DataFrame.DLC", "<u1"), ("CAN_DataFrame.DataLength", "<u1"), ("CAN_DataFrame.DataBytes", "(64,)u1"),
    ("CAN_DataFrame.Dir", "<u1"), ("CAN_DataFrame.EDL", "<u1"), ("CAN_DataFrame.BRS", "<u1"),
    ("CAN_DataFrame.ESI", "<u1"),
])

#: DLC of each data length, 0..64 bytes (CAN FD lengths between its steps take the next step)
_DLC_OF_LENGTH = np.searchsorted(np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]),
                                 np.arange(256)).clip(max=15).astype(np.uint8)


def can_data_frames(columns, start_ns: int):
    """(timestamps s, CAN_DataFrame records) of every frame, in log time order."""
    n = columns.frame_count
    records = np.zeros(n, dtype=CAN_DATA_FRAME)
    lengths = np.frombuffer(columns.frame_lengths, dtype=np.uint8)
    flags = np.frombuffer(columns.frame_flags, dtype=np.uint8)
    records["CAN_DataFrame.BusChannel"] = 1
    records["CAN_DataFrame.ID"] = np.frombuffer(columns.frame_ids, dtype=np.uint32)
    records["CAN_DataFrame.IDE"] = (flags & FLAG_EXTENDED) >> 1
    records["CAN_DataFrame.Dir"] = 1 - (flags & FLAG_RX)       # MDF: 0 rx, 1 tx
    records["CAN_DataFrame.DataLength"] = lengths
    records["CAN_DataFrame.DLC"] = _DLC_OF_LENGTH[lengths]
    records["CAN_DataFrame.EDL"] = lengths > CLASSIC_MAX_BYTES
    data = np.frombuffer(bytes(columns.frame_data), dtype=np.uint8)
    if n and (lengths == lengths[0]).all():
        records["CAN_DataFrame.DataBytes"][:, :lengths[0]] = data.reshape(n, int(lengths[0]))
    else:
        offsets = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)])
        for i in range(n):
            records["CAN_DataFrame.DataBytes"][i, :lengths[i]] = data[offsets[i]:offsets[i + 1]]
    t = _seconds(columns.frame_times, start_ns)
    order = np.argsort(t, kind="stable")
    return t[order], records[order]


def write_mf4(columns, path, attachments: dict, metadata: dict) -> dict:
    """Write the run to ``path`` as ASAM MDF 4.10; returns what was written."""
    from asammdf import MDF, Signal, Source

    start_ns = columns.start_ns or 0
    mdf = MDF(version="4.10")
    try:
        mdf.header.start_time = datetime.datetime.fromtimestamp(start_ns / 1e9, tz=datetime.timezone.utc)
        mdf.header.comment = "dynotools run log"
        written = {}
        for topic in CHANNEL_TOPICS:
            t, values = _sorted_topic(columns, topic, start_ns)
            mdf.append([Signal(v, t, name=c.name, unit=c.unit, comment=c.description) for c, v in values.items()],
                       acq_name=GROUP_NAMES[topic], comment=f"{topic} of the run log")
            written[GROUP_NAMES[topic]] = len(t)
        t, records = can_data_frames(columns, start_ns)
        bus = Source(name="CAN", path="CAN", comment="the run's CAN bus", source_type=Source.SOURCE_BUS,
                     bus_type=Source.BUS_TYPE_CAN)
        mdf.append(Signal(records, t, name="CAN_DataFrame", source=bus), acq_name="CAN", acq_source=bus,
                   comment="CAN bus logging")
        written["frames"] = len(t)
        for name, data in {**attachments, METADATA_ATTACHMENT: json.dumps(metadata, indent=1).encode()}.items():
            mdf.attach(bytes(data), file_name=name, comment="from the run's log", compression=True, embedded=True)
        with open(path, "wb") as handle:   # a file object: asammdf would give a path the suffix .mf4
            mdf.save(handle, compression=1)
    finally:
        mdf.close()
    return written


# ------------------------------------------------------------------------------------------ CSV

def _csv_rows(t, values, before: int, after: int) -> list:
    """The CSV rows of one topic's samples (``t`` and its channels' ``values``), ``before`` and ``after``
    empty cells around its channels: each number the shortest text that reads back to the same double
    (orjson's formatting of the rows as JSON arrays, an integral value without ``.0``), NaN an empty cell."""
    if not len(t):
        return []
    table = np.ascontiguousarray(np.column_stack([t, *values]))
    text = orjson.dumps(table, option=orjson.OPT_SERIALIZE_NUMPY)[2:-2] + b"],["
    if b"null" in text:
        text = text.replace(b"null", b"")
    text = text.replace(b".0,", b",").replace(b".0]", b"]")
    rows = text.replace(b"],[", b"," * after + b"\n").decode().split("\n")[:-1]
    if before:
        rows = [row.replace(",", "," * (before + 1), 1) for row in rows]
    return rows


def write_csv(columns, path) -> dict:
    """Write the physical channels to ``path`` as CSV (``time_s`` plus one column per channel, units in
    the names); the rows of both topics merged in log time order (a stable sort: a setpoint before a
    feedback of the same time). Returns the rows and the samples per topic written."""
    start_ns = columns.start_ns or 0
    rows, times, counts = [], [], {}
    for topic in CHANNEL_TOPICS:
        t, values = _sorted_topic(columns, topic, start_ns)
        places = [i for i, c in enumerate(CHANNELS) if c.topic == topic]   # contiguous
        rows += _csv_rows(t, values.values(), places[0], len(CHANNELS) - places[-1] - 1)
        times.append(t)
        counts[GROUP_NAMES[topic]] = len(t)
    order = np.argsort(np.concatenate(times), kind="stable").tolist()
    header = ",".join(["time_s", *(c.column for c in CHANNELS)])
    with open(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write("\n".join([header, *map(rows.__getitem__, order)]) + "\n")
    return {"rows": len(rows), **counts}


# ------------------------------------------------------------------------------------------ CAN logs

#: BLF container size of a log written during a run, bytes of frames before compression: python-can
#: writes a BLF container only when it is full, so a killed run loses the frames of the last one;
#: 8 KiB is about a second of a 100 Hz replay (python-can's default of 128 KiB is some 18 s)
LIVE_BLF_CONTAINER_BYTES = 8 * 1024


#: zlib level of an exported BLF's containers: the fastest (python-can's default, 6, takes 0.2 s more
#: for a 30-minute 100 Hz run, for a file 11 % smaller); any level reads the same
EXPORT_BLF_COMPRESSION_LEVEL = 1


def open_can_log(path, live: bool = False):
    """python-can's writer for ``path``, picked by its suffix (``can.Logger``); ``live``: for a run being
    recorded (small BLF containers), else for an export (fast BLF compression)."""
    import can

    if str(path).lower().endswith(".blf"):
        if live:
            return can.Logger(path, max_container_size=LIVE_BLF_CONTAINER_BYTES)
        return can.Logger(path, compression_level=EXPORT_BLF_COMPRESSION_LEVEL)
    return can.Logger(path)


def write_can_log(columns, path) -> dict:
    """Write every frame to ``path`` with python-can's writer for its suffix; timestamps in s since the
    Unix epoch. The text formats' lines between the first frame and the end are formatted in blocks in
    the writer's layout (:mod:`.textlogs`)."""
    from .textlogs import BLOCKS, write_text_log

    suffix = Path(path).suffix.lower()
    writer = open_can_log(path)
    try:
        frames = columns.sorted_frames()
        if len(frames) and suffix in BLOCKS and int(frames.lengths.max()) <= CLASSIC_MAX_BYTES:
            write_text_log(writer, frames, BLOCKS[suffix])
        else:       # BLF, or CAN FD frames in a text format: python-can's writer frame by frame
            for message in frames.messages():
                writer.on_message_received(message)
    finally:
        writer.stop()
    return {"frames": columns.frame_count}
