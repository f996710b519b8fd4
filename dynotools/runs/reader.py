"""Reading a replay's MCAP log back: :func:`read_run` gives a :class:`RunLog`, also of a file cut short."""

from __future__ import annotations

import io
import json
import operator
import os
import struct
from dataclasses import dataclass, field

import orjson
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.opcode import Opcode
from mcap.stream_reader import get_chunk_data_stream

from ..errors import InputError
from .fieldtext import STRING_FIELDS as _STRING_FIELDS, decode_field_block
from .schema import (EVENTS_TOPIC, FEEDBACK_TOPIC, FRAMES_TOPIC, METADATA_NAME, PROCEDURE_EVENTS_TOPIC,
                     SETPOINT_TOPIC, SUMMARY_METADATA_NAME, TOPIC_SCHEMAS, decode_values)

@dataclass
class RunLog:
    """A replay's MCAP log read back.

    ``setpoints``/``feedback``: lists of (log_time_ns, message dict); ``events``: list of
    (log_time_ns, foxglove.Log dict); ``frames``: count per direction; ``metadata``: name -> dict;
    ``attachments``: name -> bytes; ``complete``: the file ends with its footer (False for a run
    that was killed while writing); ``truncated_at_byte``: where the readable part of a file cut inside
    a record ends (None if it is not cut); ``notes``: one line per thing a reader should know (cut,
    no footer).
    """

    path: str
    metadata: dict = field(default_factory=dict)
    attachments: dict = field(default_factory=dict)
    setpoints: list = field(default_factory=list)
    feedback: list = field(default_factory=list)
    events: list = field(default_factory=list)
    procedure_events: list = field(default_factory=list)   # a procedure's boundaries (/procedure/events)
    frames: dict = field(default_factory=lambda: {"tx": 0, "rx": 0})
    frame_ids: dict = field(default_factory=dict)     # (direction, id, extended) -> frames
    schemas: dict = field(default_factory=dict)
    complete: bool = False
    truncated_at_byte: int | None = None
    notes: list = field(default_factory=list)

    @property
    def info(self) -> dict:
        """The ``dynotools`` metadata with JSON values decoded."""
        return decode_values(self.metadata.get(METADATA_NAME, {}))

    @property
    def summary(self) -> dict:
        """The ``dynotools.summary`` metadata (empty if the run did not end cleanly)."""
        return decode_values(self.metadata.get(SUMMARY_METADATA_NAME, {}))


def unfinished_logs(path) -> list:
    """The temporary files a recorder for ``path`` left behind (a killed run), oldest first.

    :class:`Recorder` writes ``.STEM.XXXXXXXX.mcap`` beside ``path`` and renames it on close; after
    a SIGKILL or power cut that file stays, readable by :func:`read_run` up to its last flushed chunk.
    """
    from pathlib import Path

    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    try:
        found = [p for p in directory.glob(f".{path.stem}.*{path.suffix}") if p.is_file()]
    except OSError:
        return []
    return sorted(found, key=lambda p: p.stat().st_mtime)


def read_run(path, sink=None, topics=None, frame_arrays: bool = False, field_arrays=None) -> RunLog:
    """Read a replay's MCAP file (records decoded by the mcap package's record classes).

    ``sink``: called as ``sink(topic, log_times_ns, messages)`` with each batch of messages of the replay
    topics, in file order per topic, instead of keeping them in the :class:`RunLog` and counting the
    frames (an export reads a long run into columns that way); metadata and attachments are kept either
    way. ``topics``: only these topics' messages are decoded (default: all the replay topics); the
    others are passed over undecoded. ``frame_arrays`` (with a ``sink``): ``/can/frames`` batches may
    come as one :class:`~dynotools.runs.frametext.FrameArrays` instead of a list of dicts (the texts in
    the recorder's layout are then parsed with numpy, see :mod:`dynotools.runs.frametext`).
    ``field_arrays`` (with a ``sink``): {topic: field names}; a batch of such a topic may come as one
    :class:`~dynotools.runs.fieldtext.FieldBlock` of those fields instead of a list of dicts.

    A file cut short (a crashed or killed run, a disk that filled up, an interrupted copy) is read up
    to its last complete record: every message before the cut is given back, and
    ``RunLog.truncated_at_byte`` and ``RunLog.notes`` say where the file was cut. ``RunLog.complete``
    tells whether it ends with its footer. A file that is not MCAP, or whose replay topics are not JSON
    objects, is an :class:`InputError`; :func:`require_fields` checks the fields a comparison needs.
    """
    run = RunLog(path=str(path))
    try:
        with open(path, "rb") as handle:
            size = os.fstat(handle.fileno()).st_size
            readable = _complete_prefix(handle, size, path)
            wanted = set(TOPIC_SCHEMAS if topics is None else topics)
            arrays = sink is not None
            _read_records(run, handle, readable, sink or _collect(run), wanted, frame_arrays and arrays,
                          field_arrays if arrays else None)
    except FileNotFoundError:
        unfinished = unfinished_logs(path)
        hint = f" (the unfinished log of a run that did not end is {unfinished[-1]})" if unfinished else ""
        raise InputError(f"{path}: no such file{hint}") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected an MCAP file") from None
    except PermissionError:
        raise InputError(f"{path}: permission denied") from None
    except InputError:
        raise
    except Exception as err:  # mcap raises InvalidMagic, a bad chunk, ... on bad input
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise InputError(f"{path}: not a readable MCAP log: {text}") from None
    if readable < size:
        run.truncated_at_byte = readable
        run.notes.append(f"the file is cut: read up to byte {readable} of {size}, its last complete "
                         f"record; the {size - readable} bytes after it are an incomplete record")
    elif not run.complete:
        run.notes.append("the file ends without its summary and footer (a run that did not end, or a "
                         "copy that was cut at a record boundary)")
    run.setpoints.sort(key=lambda item: item[0])
    run.feedback.sort(key=lambda item: item[0])
    run.events.sort(key=lambda item: item[0])
    run.procedure_events.sort(key=lambda item: item[0])
    return run


_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")   # opcode, content length


def _complete_prefix(handle, size: int, path) -> int:
    """The number of leading bytes of an MCAP file that are whole records (magic included).

    Walks the record framing (opcode, length) without decoding: a record whose length runs past the
    end of the file is where the file was cut. A complete file ends with footer and magic: ``size``.
    """
    head = handle.read(len(_MAGIC))
    if len(head) < len(_MAGIC):
        raise InputError(f"{path}: not a readable MCAP log: {size} bytes, shorter than the MCAP magic")
    if head != _MAGIC:
        raise InputError(f"{path}: not a readable MCAP log: it does not start with the MCAP magic")
    pos = len(_MAGIC)
    while pos + _RECORD_HEADER.size <= size:
        handle.seek(pos)
        opcode, length = _RECORD_HEADER.unpack(handle.read(_RECORD_HEADER.size))
        end = pos + _RECORD_HEADER.size + length
        if opcode == Opcode.FOOTER:
            return end + len(_MAGIC) if end + len(_MAGIC) <= size else pos
        if end > size:
            break
        pos = end
    return pos


#: top-level records read; the rest (message and chunk indexes, statistics, ...) are skipped unread
_READ_OPCODES = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.MESSAGE: Message, Opcode.CHUNK: Chunk,
                 Opcode.METADATA: Metadata, Opcode.ATTACHMENT: Attachment, Opcode.FOOTER: Footer}


def _top_records(handle, limit: int):
    """(opcode, content) of the top-level records of the first ``limit`` bytes (whole records, see
    :func:`_complete_prefix`); message indexes are given too (the messages of the chunk before them
    are then framed with numpy, :func:`_read_indexed_chunk`); the other records not in
    :data:`_READ_OPCODES` are passed over with a seek."""
    pos = len(_MAGIC)
    handle.seek(pos)
    while pos + _RECORD_HEADER.size <= limit:
        opcode, length = _RECORD_HEADER.unpack(handle.read(_RECORD_HEADER.size))
        pos += _RECORD_HEADER.size
        if opcode in _READ_OPCODES or opcode == Opcode.MESSAGE_INDEX:
            yield opcode, handle.read(length)
        else:
            handle.seek(pos + length)
        pos += length


def _read_records(run, handle, limit, sink, wanted, frame_arrays=False, field_arrays=None) -> None:
    reading = _Reading(run, sink, wanted, frame_arrays, field_arrays)
    chunk, indexes = None, []     # a chunk waits for the message indexes that follow it
    for opcode, content in _top_records(handle, limit):
        if opcode == Opcode.MESSAGE_INDEX:
            if chunk is not None:
                indexes.append(content)
            continue
        if chunk is not None:
            reading.add_chunk(chunk, indexes)
            chunk, indexes = None, []
        stream = ReadDataStream(io.BytesIO(content))
        record = (Message.read(stream, len(content)) if opcode == Opcode.MESSAGE
                  else _READ_OPCODES[opcode].read(stream))
        if isinstance(record, Chunk):
            chunk = record
            continue
        reading.flush()
        if isinstance(record, (Schema, Channel)):
            _register(run, record, reading.schemas, reading.channels)
        elif isinstance(record, Message):
            reading.deliver({record.channel_id: ([record.log_time], [record.data])})
        elif isinstance(record, Metadata):
            run.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Attachment):
            run.attachments[record.name] = bytes(record.data)
        elif isinstance(record, Footer):
            run.complete = True
    if chunk is not None:
        reading.add_chunk(chunk, indexes)
    reading.flush()


#: decompressed bytes of indexed chunks framed together (a few large numpy operations instead of many
#: small ones per 64 KiB chunk), and kept in memory until then
_BATCH_BYTES = 4 * 1024 * 1024


class _Reading:
    """The chunks of one file being read: indexed chunks wait in a batch that is framed with numpy from
    their message indexes (:func:`_frame_batch`); a chunk without index, or one that holds other records
    than messages (schemas, channels), is read record by record (:func:`_read_chunk`)."""

    def __init__(self, run, sink, wanted, frame_arrays, field_arrays=None):
        self.run, self.sink, self.wanted, self.frame_arrays = run, sink, wanted, frame_arrays
        self.field_arrays = field_arrays or {}
        self.schemas, self.channels = {}, {}
        self.batch, self.batch_bytes = [], 0

    def add_chunk(self, chunk, indexes) -> None:
        data_stream, length = get_chunk_data_stream(chunk)
        data = data_stream.read(length)
        if not indexes:
            self.flush()
            _read_chunk(self, data)
            return
        self.batch.append((data, indexes))
        self.batch_bytes += len(data)
        if self.batch_bytes >= _BATCH_BYTES:
            self.flush()

    def flush(self) -> None:
        """Frame and deliver the batch, in file order: runs of chunks that are messages only together,
        the others record by record."""
        if not self.batch:
            return
        batch, self.batch, self.batch_bytes = self.batch, [], 0
        framed = _frame_batch(batch)
        chunk_ok = framed.chunk_ok
        k = 0
        while k < len(batch):
            if not chunk_ok[k]:
                _read_chunk(self, batch[k][0])
                k += 1
                continue
            last = k
            while last + 1 < len(batch) and chunk_ok[last + 1]:
                last += 1
            self.deliver_framed(framed, k, last)
            k = last + 1

    def deliver_framed(self, framed, first: int, last: int) -> None:
        """Deliver the messages of chunks ``first``..``last`` of a framed batch, per channel in file order."""
        import numpy as np

        offset, length, channel_ids = framed.offset, framed.length, framed.channel
        if first > 0 or last < len(framed.chunk_ok) - 1:
            inside = (framed.chunk >= first) & (framed.chunk <= last)
            offset, length, channel_ids = offset[inside], length[inside], channel_ids[inside]
        present, first_at = np.unique(channel_ids, return_index=True)
        for channel_id in present[np.argsort(first_at)].tolist():
            channel = self.channels.get(channel_id)
            if channel is None or channel.topic not in self.wanted:
                continue
            mine = channel_ids == channel_id
            at = offset[mine]
            starts = at + _MESSAGE_START
            sizes = length[mine] - (_MESSAGE_START - _RECORD_HEADER.size)
            times = _u64_at(framed.data, at + _LOG_TIME_AT).astype(np.int64)
            if self.frame_arrays and channel.topic == FRAMES_TOPIC:
                self.sink(channel.topic, times, self.decode_frames(channel, framed, times, starts, sizes))
                continue
            time_list = times.tolist()
            datas = _slices(framed.data, starts, sizes)
            fields = self.field_arrays.get(channel.topic)
            if fields and channel.message_encoding == "json":
                block = decode_field_block(datas, fields)
                if block is not None:
                    self.sink(channel.topic, time_list, block)
                    continue
            self.sink(channel.topic, time_list, _decode_messages(self.run, channel, time_list, datas))

    def decode_frames(self, channel, framed, times, starts, sizes):
        """The :class:`~dynotools.runs.frametext.FrameArrays` of ``/can/frames`` texts: the recorder's
        layout parsed with numpy, the others as JSON."""
        import numpy as np

        from .frametext import frame_arrays, parse_frame_texts

        parsed = parse_frame_texts(framed.raw, starts, sizes)
        left = np.flatnonzero(~parsed[0])
        fallback = (_decode_messages(self.run, channel, times[left].tolist(),
                                     _slices(framed.data, starts[left], sizes[left])) if left.size else [])
        return frame_arrays(times, *parsed, fallback)

    def deliver(self, batch) -> None:
        """Decode the messages of the wanted topics in ``batch`` (channel id -> (log times, data)) and
        hand them on per topic."""
        for channel_id, (times, datas) in batch.items():
            channel = self.channels.get(channel_id)
            if channel is not None and channel.topic in self.wanted:
                self.sink(channel.topic, times, _decode_messages(self.run, channel, times, datas))


_INDEX_HEADER = struct.Struct("<HI")    # channel id, byte length of the (log time, offset) pairs
_MESSAGE_START = 31                     # record header, channel id, sequence, log and publish time
_LOG_TIME_AT = 15                       # record header, channel id, sequence


@dataclass
class _Framed:
    """The messages of a batch of chunks located by their message indexes: ``data`` the chunks' bytes one
    after the other (``raw`` the same as a uint8 array); per message, sorted by position: ``offset`` in
    ``data``, ``length`` of its record's content, ``chunk`` and ``channel``; ``chunk_ok`` per chunk: its
    indexed messages make up all of it (else it holds other records, or its index is wrong)."""

    data: bytes
    raw: object
    offset: object
    length: object
    chunk: object
    channel: object
    chunk_ok: object


def _frame_batch(batch) -> _Framed:
    """Locate the messages of ``batch`` (chunk data, message indexes) with numpy."""
    import numpy as np

    data = b"".join(d for d, _ in batch)
    raw = np.frombuffer(data, dtype=np.uint8)
    sizes = np.array([len(d) for d, _ in batch], dtype=np.int64)
    bases = np.cumsum(sizes) - sizes
    chunk_ok = np.ones(len(batch), dtype=bool)
    pairs, counts, channel_ids, chunk_ids = [], [], [], []
    for k, (_data, indexes) in enumerate(batch):
        for content in indexes:
            channel_id, size = _INDEX_HEADER.unpack_from(content)
            if size % 16 or _INDEX_HEADER.size + size > len(content):
                chunk_ok[k] = False
                continue
            pairs.append(np.frombuffer(content, dtype="<u8", count=size // 8, offset=_INDEX_HEADER.size))
            counts.append(size // 16)
            channel_ids.append(channel_id)
            chunk_ids.append(k)
    local = np.concatenate(pairs)[1::2].astype(np.int64) if pairs else np.zeros(0, dtype=np.int64)
    chunk = np.repeat(np.array(chunk_ids, dtype=np.int64), counts)
    channel = np.repeat(np.array(channel_ids, dtype=np.int64), counts)
    fits = (local >= 0) & (local + _MESSAGE_START <= sizes[chunk])
    offset = np.where(fits, local, 0) + bases[chunk]
    length = _u64_at(data, offset + 1).astype(np.int64)
    fits &= (raw[offset] == int(Opcode.MESSAGE)) & (length >= _MESSAGE_START - _RECORD_HEADER.size) & (
        length <= sizes[chunk] - local - _RECORD_HEADER.size)
    order = np.argsort(offset, kind="stable")
    offset, length, chunk, channel, fits = offset[order], length[order], chunk[order], channel[order], fits[order]
    ends = offset + _RECORD_HEADER.size + length
    chunk_ok[chunk[~fits]] = False
    chunk_ok[np.bincount(chunk, minlength=len(batch)) == 0] = False     # no messages: other records
    same = chunk[1:] == chunk[:-1]
    chunk_ok[chunk[1:][same & (ends[:-1] != offset[1:])]] = False       # a gap or an overlap
    first = np.ones(len(chunk), dtype=bool)
    first[1:] = ~same
    chunk_ok[chunk[first][offset[first] != bases[chunk[first]]]] = False
    last = np.ones(len(chunk), dtype=bool)
    last[:-1] = ~same
    chunk_ok[chunk[last][ends[last] != (bases + sizes)[chunk[last]]]] = False
    return _Framed(data, raw, offset, length, chunk, channel, chunk_ok)


def _slices(data: bytes, starts, sizes) -> list:
    """The bytes of ``sizes`` at ``starts`` (numpy arrays) in ``data``."""
    return list(map(data.__getitem__, map(slice, starts.tolist(), (starts + sizes).tolist())))


def _u64_at(data: bytes, offsets):
    """The little-endian uint64 at each of ``offsets`` in ``data`` (clipped to its last eight bytes),
    gathered from a view of ``data`` with one (unaligned) uint64 starting at every byte."""
    import numpy as np

    if len(data) < 8:
        return np.zeros(len(offsets), dtype=np.uint64)
    every_byte = np.ndarray(shape=(len(data) - 7,), dtype="<u8", buffer=data, strides=(1,))
    return every_byte[np.minimum(offsets, len(data) - 8)]


def _register(run, record, schemas, channels) -> None:
    if isinstance(record, Schema):
        schemas[record.id] = record
    else:
        channels[record.id] = record
        schema = schemas.get(record.schema_id)
        run.schemas[record.topic] = schema.name if schema is not None else None


_MESSAGE_HEADER = struct.Struct("<HIQQ")   # channel id, sequence, log time, publish time


def _read_chunk(reading, data) -> None:
    """The records of one chunk's ``data``: messages framed with ``struct`` (the per-record objects of
    ``mcap``'s chunk reader would cost most of the reading), schemas and channels read by ``mcap``'s
    record classes."""
    length = len(data)
    batch, pos = {}, 0
    header, message_header = _RECORD_HEADER.size, _MESSAGE_HEADER.size
    record_at, message_at = _RECORD_HEADER.unpack_from, _MESSAGE_HEADER.unpack_from
    message, schema, channel = int(Opcode.MESSAGE), int(Opcode.SCHEMA), int(Opcode.CHANNEL)
    while pos + header <= length:
        opcode, size = record_at(data, pos)
        pos += header
        end = pos + size
        if opcode == message:
            channel_id, _sequence, log_time, _publish_time = message_at(data, pos)
            entry = batch.get(channel_id)
            if entry is None:
                entry = batch[channel_id] = ([], [])
            entry[0].append(log_time)
            entry[1].append(data[pos + message_header:end])
        elif opcode in (schema, channel):
            reading.deliver(batch)
            batch = {}
            content = ReadDataStream(io.BytesIO(data[pos:end]))
            _register(reading.run, (Schema if opcode == schema else Channel).read(content), reading.schemas,
                      reading.channels)
        pos = end
    reading.deliver(batch)


def _decode_messages(run, channel, times, datas) -> list:
    """The JSON objects of messages of one channel, parsed as one JSON array (one call, not one per
    message) by orjson (the standard library's ``json`` when orjson refuses it: ``NaN``, integers past
    64 bits); anything wrong is then found message by message, for an error that names it."""
    if channel.message_encoding != "json":
        raise InputError(f"{run.path}: {channel.topic} is encoded as {channel.message_encoding!r}, not "
                         f"JSON: not a dynotools replay log")
    text = b"[" + b",".join(datas) + b"]"
    try:
        payloads = orjson.loads(text)
    except ValueError:          # orjson.JSONDecodeError is a ValueError
        try:
            payloads = json.loads(text)
        except ValueError:
            payloads = None
    name = _STRING_FIELD_OF.get(channel.topic)
    if (payloads is None or len(payloads) != len(datas) or set(map(type, payloads)) != {dict}
            or not set(map(type, map(operator.methodcaller("get", name, ""), payloads))) <= {str}):
        payloads = [_decode_message(run, channel, t, d) for t, d in zip(times, datas)]
    return payloads


def _count_frames(run, payloads) -> None:
    frames, frame_ids = run.frames, run.frame_ids
    for payload in payloads:
        key = payload.get("direction", "rx")
        frames[key] = frames.get(key, 0) + 1
        ident = (key, payload.get("id"), bool(payload.get("is_extended_id", False)))
        frame_ids[ident] = frame_ids.get(ident, 0) + 1


def _collect(run):
    """The sink of :func:`read_run` that keeps the messages in the :class:`RunLog`."""
    lists = {SETPOINT_TOPIC: run.setpoints, FEEDBACK_TOPIC: run.feedback, EVENTS_TOPIC: run.events,
             PROCEDURE_EVENTS_TOPIC: run.procedure_events}

    def sink(topic, times, payloads):
        if topic == FRAMES_TOPIC:
            _count_frames(run, payloads)
        else:
            lists[topic].extend(zip(times, payloads))
    return sink


#: the fields of each topic that comparing a run relies on (see :func:`require_fields`)
REQUIRED_FIELDS = {
    SETPOINT_TOPIC: ("scheduled_s", "sent_s"),
    FEEDBACK_TOPIC: ("cycle_time_s", "speed_mps"),
}
#: the one of the string fields (:data:`dynotools.runs.fieldtext.STRING_FIELDS`: matched against names and
#: prefixes) each topic's messages carry
_STRING_FIELD_OF = {SETPOINT_TOPIC: "phase", FEEDBACK_TOPIC: "phase", FRAMES_TOPIC: "direction",
                    EVENTS_TOPIC: "message"}


def require_fields(run, topic: str) -> None:
    """Refuse a log whose ``topic`` messages lack a number :data:`REQUIRED_FIELDS` names (another
    tool's log on the same topic names): one-line :class:`InputError` naming log, topic and field."""
    items = run.setpoints if topic == SETPOINT_TOPIC else run.feedback
    for log_time, message in items:
        for name in REQUIRED_FIELDS[topic]:
            value = message.get(name)
            if value is None:
                raise InputError(f"{run.path}: {topic} message at log time {log_time} ns has no field "
                                 f"{name!r}: not a dynotools replay log")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
                raise InputError(f"{run.path}: {topic} message at log time {log_time} ns: field {name!r} "
                                 f"is {value!r}, not a number: not a dynotools replay log")


def _decode_message(run, channel, log_time, data) -> dict:
    """The JSON object of one message (else InputError naming log and topic)."""
    where = f"{run.path}: {channel.topic} message at log time {log_time} ns"
    if channel.message_encoding != "json":
        raise InputError(f"{run.path}: {channel.topic} is encoded as {channel.message_encoding!r}, not "
                         f"JSON: not a dynotools replay log")
    try:
        payload = json.loads(data)
    except ValueError:
        raise InputError(f"{where}: not valid JSON: not a dynotools replay log") from None
    if not isinstance(payload, dict):
        raise InputError(f"{where}: not a JSON object: not a dynotools replay log")
    for name in _STRING_FIELDS:
        if name in payload and not isinstance(payload[name], str):
            raise InputError(f"{where}: field {name!r} is {payload[name]!r}, not a string: "
                             f"not a dynotools replay log")
    return payload
