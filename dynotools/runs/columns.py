"""A run as columns: the physical channels of its setpoints and feedback, and its raw CAN frames.

The MCAP log keeps each message as JSON; the exports (MF4, CSV, the CAN log formats) and the python-can
reader want arrays. :class:`RunColumns` takes the messages in batches, as :func:`dynotools.runs.read_run`
hands them to a sink or as the recorder receives them during a run, and keeps them compactly
(``array`` of doubles, the frame bytes in one ``bytearray``): 8 bytes per value and 22 per 8-byte
frame, so an hour's run at 100 Hz fits in some 60 MB.

The channels (:data:`CHANNELS`) are the fields of ``/dyno/setpoint`` and ``/dyno/feedback`` as logged,
with their units: speeds in km/h, as the log and the dyno's displays have them (the edge of the
package), forces in N, accelerations in m/s^2, times in s.
"""

from __future__ import annotations

import base64
import itertools
import math
import operator
from array import array
from dataclasses import dataclass

from .fieldtext import FieldBlock
from .frametext import CLASSIC_MAX_BYTES, FLAG_EXTENDED, FLAG_RX, FrameArrays, decode_base64_texts
from .schema import EVENTS_TOPIC, FEEDBACK_TOPIC, FRAMES_TOPIC, SETPOINT_TOPIC

NAN = math.nan


@dataclass(frozen=True)
class PhysicalChannel:
    """One exported channel: ``name`` and ``unit`` as MF4 shows them, the ``field`` of ``topic`` it
    comes from, and a one-line description."""

    name: str
    unit: str
    topic: str
    field: str
    description: str

    @property
    def column(self) -> str:
        """The CSV column: the name with its unit (``target_speed_kmh``)."""
        suffix = _UNIT_SUFFIX[self.unit]
        return f"{self.name}_{suffix}" if suffix else self.name


_UNIT_SUFFIX = {"km/h": "kmh", "m/s^2": "mps2", "N": "n", "s": "s", "ms": "ms", "": ""}

CHANNELS = (
    PhysicalChannel("cycle_time", "s", SETPOINT_TOPIC, "cycle_time_s", "time into the driving cycle of the setpoint"),
    PhysicalChannel("target_speed", "km/h", SETPOINT_TOPIC, "speed_kmh", "target speed as sent to the dyno"),
    PhysicalChannel("target_accel", "m/s^2", SETPOINT_TOPIC, "accel_mps2", "target acceleration as sent"),
    PhysicalChannel("run_mode", "", SETPOINT_TOPIC, "run_mode", "0 stop, 1 standby, 2 run, 3 ramp-down"),
    PhysicalChannel("setpoint_counter", "", SETPOINT_TOPIC, "counter", "alive counter of the setpoint frame"),
    PhysicalChannel("setpoint_lateness", "ms", SETPOINT_TOPIC, "lateness_ms", "send time - scheduled time"),
    PhysicalChannel("measured_speed", "km/h", FEEDBACK_TOPIC, "speed_kmh", "measured roller speed"),
    PhysicalChannel("force", "N", FEEDBACK_TOPIC, "force_n", "tractive force at the roller"),
    PhysicalChannel("measured_accel", "m/s^2", FEEDBACK_TOPIC, "accel_mps2", "measured acceleration"),
    PhysicalChannel("speed_error", "km/h", FEEDBACK_TOPIC, "speed_error_kmh", "measured - target speed"),
    PhysicalChannel("feedback_target_speed", "km/h", FEEDBACK_TOPIC, "target_speed_kmh",
                    "target speed when the feedback arrived"),
    PhysicalChannel("feedback_cycle_time", "s", FEEDBACK_TOPIC, "cycle_time_s",
                    "cycle time when the feedback arrived"),
    PhysicalChannel("ready", "", FEEDBACK_TOPIC, "ready", "1: the dyno is ready"),
    PhysicalChannel("running", "", FEEDBACK_TOPIC, "running", "1: the dyno follows the target"),
    PhysicalChannel("fault", "", FEEDBACK_TOPIC, "fault", "1: the dyno has a fault"),
    PhysicalChannel("speed_limited", "", FEEDBACK_TOPIC, "speed_limited", "1: the dyno could not follow"),
    PhysicalChannel("feedback_counter", "", FEEDBACK_TOPIC, "counter", "alive counter of the feedback frame"),
)

#: the topics of the channels, in the order of :data:`CHANNELS`
CHANNEL_TOPICS = (SETPOINT_TOPIC, FEEDBACK_TOPIC)


def _number(value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return NAN


class RunColumns:
    """The samples and frames of one run, added in batches (:meth:`add`); times in ns since the epoch.

    ``times[topic]``: log times of the samples of ``topic``; ``values[channel]``: the channel's values
    (NaN where a message lacks the field); ``frame_*``: one entry per frame (``frame_flags`` bit 0 rx,
    bit 1 extended id), the frames' bytes one after the other in ``frame_data``; ``events``: (log time,
    level, text).
    """

    def __init__(self):
        self.times = {topic: array("q") for topic in CHANNEL_TOPICS}
        self.values = {channel: array("d") for channel in CHANNELS}
        self._by_topic = {topic: [c for c in CHANNELS if c.topic == topic] for topic in CHANNEL_TOPICS}
        self.frame_times = array("q")
        self.frame_ids = array("I")     # 29-bit ids fit
        self.frame_flags = array("B")
        self.frame_lengths = array("B")
        self.frame_data = bytearray()
        self.events = []

    def add(self, topic: str, log_times_ns, messages) -> None:
        """Add a batch of messages of ``topic`` (a sink of :func:`dynotools.runs.read_run`): dicts, or
        the frames as one :class:`~dynotools.runs.frametext.FrameArrays`, or a channel topic's fields
        (:func:`channel_fields`) as one :class:`~dynotools.runs.fieldtext.FieldBlock`."""
        if topic == FRAMES_TOPIC:
            self._add_frames(log_times_ns, messages)
        elif topic in self.times:
            self.times[topic].extend(log_times_ns)
            channels = self._by_topic[topic]
            if isinstance(messages, FieldBlock):        # the fields of channel_fields(topic), in order
                block = messages.values
            else:
                block = self._field_block(channels, messages) if len(messages) >= 16 else None
            if block is not None:
                for j, channel in enumerate(channels):
                    self.values[channel].frombytes(block[:, j].tobytes())
                return
            for channel, values in zip(channels, self._field_values(channels, messages)):
                try:
                    self.values[channel].extend(values)
                except TypeError:      # None, a string: not a number
                    self.values[channel].extend(_number(v) for v in values)
        elif topic == EVENTS_TOPIC:
            self.events.extend((t, m.get("level", 0), m.get("message", "")) for t, m in zip(log_times_ns, messages))

    @staticmethod
    def _field_block(channels, messages):
        """The values of the channels' fields in ``messages`` as one messages x channels float array,
        taken with one ``itemgetter`` per message and read by ``numpy.fromiter``; None when a message
        lacks a field or a value is not a number (then :meth:`_field_values` takes them one by one)."""
        import numpy as np

        if len(channels) < 2:       # itemgetter of one field gives values, not tuples
            return None
        try:
            rows = map(operator.itemgetter(*(channel.field for channel in channels)), messages)
            count = len(messages) * len(channels)
            block = np.fromiter(itertools.chain.from_iterable(rows), dtype=np.float64, count=count)
        except (KeyError, TypeError, ValueError):
            return None
        return block.reshape(len(messages), len(channels))

    @staticmethod
    def _field_values(channels, messages):
        """The values of each channel's field in ``messages`` (NaN where a message lacks it): taken with
        one ``itemgetter`` per message when every message has every field (a dynotools log), else field by
        field."""
        fields = [channel.field for channel in channels]
        if not messages:
            return [[] for _ in fields]
        try:
            rows = list(map(operator.itemgetter(*fields), messages))
        except KeyError:
            return [[m.get(name, NAN) for m in messages] for name in fields]
        return list(zip(*rows)) if len(fields) > 1 else [rows]

    def _add_frames(self, log_times_ns, messages) -> None:
        if isinstance(messages, FrameArrays):
            self._add_frame_arrays(messages)
            return
        texts = [m.get("data", "") for m in messages]
        data = decode_base64_texts(texts)
        if data is None:
            chunks = [base64.b64decode(t) for t in texts]
            lengths, data = [len(c) for c in chunks], b"".join(chunks)
        else:
            lengths = [len(data) // len(texts)] * len(texts)
        self.frame_data += data
        self.frame_lengths.extend(lengths)
        self.frame_ids.extend([int(m.get("id", 0)) for m in messages])
        self.frame_flags.extend([(m.get("direction") == "rx") | (bool(m.get("is_extended_id")) << 1)
                                 for m in messages])
        self.frame_times.extend(log_times_ns)

    def _add_frame_arrays(self, frames) -> None:
        import numpy as np

        self.frame_times.frombytes(np.ascontiguousarray(frames.log_times_ns, dtype=np.int64).tobytes())
        self.frame_ids.frombytes(np.ascontiguousarray(frames.ids, dtype=np.uint32).tobytes())
        self.frame_flags.frombytes(np.ascontiguousarray(frames.flags, dtype=np.uint8).tobytes())
        self.frame_lengths.extend(frames.lengths.tolist())     # a length past 255 is refused, as for dicts
        self.frame_data += frames.data

    # ------------------------------------------------------------------ views

    @property
    def frame_count(self) -> int:
        return len(self.frame_times)

    def sample_count(self, topic: str) -> int:
        return len(self.times[topic])

    @property
    def start_ns(self) -> int | None:
        """The earliest log time of any sample or frame (the time origin of the exports), or None."""
        import numpy as np

        firsts = [int(np.frombuffer(t, dtype=np.int64).min()) for t in (*self.times.values(), self.frame_times)
                  if len(t)]
        return min(firsts) if firsts else None

    def frames(self):
        """(log time ns, id, extended, rx, data bytes) of every frame, in the order logged."""
        data = memoryview(self.frame_data)
        offset = 0
        for t, ident, flags, length in zip(self.frame_times, self.frame_ids, self.frame_flags, self.frame_lengths):
            yield t, ident, bool(flags & FLAG_EXTENDED), bool(flags & FLAG_RX), bytes(data[offset:offset + length])
            offset += length

    def sorted_frames(self) -> "SortedFrames":
        """Every frame in log time order (a stable sort of the order logged), as columns."""
        import numpy as np

        times = np.frombuffer(self.frame_times, dtype=np.int64)
        lengths = np.frombuffer(self.frame_lengths, dtype=np.uint8)
        flags = np.frombuffer(self.frame_flags, dtype=np.uint8)
        ids = np.frombuffer(self.frame_ids, dtype=np.uint32)
        datas = _split(self.frame_data, lengths)
        if (times[1:] < times[:-1]).any():
            order = np.argsort(times, kind="stable")
            times, lengths, flags, ids = times[order], lengths[order], flags[order], ids[order]
            datas = [datas[i] for i in order.tolist()]
        return SortedFrames(times / 1e9, ids, (flags & FLAG_EXTENDED) != 0, (flags & FLAG_RX) != 0, lengths, datas)

    def can_messages(self):
        """Every frame as a ``can.Message`` (as :func:`can_message` makes it), in log time order (a stable
        sort of the order logged)."""
        return self.sorted_frames().messages() if self.frame_count else iter(())


@dataclass
class SortedFrames:
    """Frames in log time order as columns: ``timestamps_s`` (float64, s since the Unix epoch, as
    ``can.Message.timestamp`` has them), ``ids``, ``extended`` and ``rx`` (bool), ``lengths`` (data bytes)
    and ``datas`` (one ``bytearray`` per frame)."""

    timestamps_s: object
    ids: object
    extended: object
    rx: object
    lengths: object
    datas: list

    def __len__(self) -> int:
        return len(self.datas)

    def messages(self, start: int = 0, stop: int | None = None):
        """The frames ``start``..``stop`` as ``can.Message`` objects (as :func:`can_message` makes them),
        made by ``map`` over the columns with ``can.Message``'s arguments by position (timestamp,
        arbitration_id, is_extended_id, is_remote_frame, is_error_frame, channel, dlc, data, is_fd, is_rx:
        its documented order); a frame of more than 8 bytes is a CAN FD frame."""
        import can

        part = slice(start, stop)
        no = itertools.repeat(False)
        return map(can.Message, self.timestamps_s[part].tolist(), self.ids[part].tolist(),
                   self.extended[part].tolist(), no, no, itertools.repeat(0), self.lengths[part].tolist(),
                   self.datas[part], (self.lengths[part] > CLASSIC_MAX_BYTES).tolist(), self.rx[part].tolist())


def _split(data: bytearray, lengths) -> list:
    """``data`` cut into one ``bytearray`` per frame of ``lengths`` (numpy array), in order."""
    import numpy as np

    if len(lengths) and (lengths == lengths[0]).all():
        size = int(lengths[0])
        starts = range(0, size * len(lengths), size)
        ends = range(size, size * len(lengths) + size, size)
    else:
        ends = np.cumsum(lengths, dtype=np.int64).tolist()
        starts = [0, *ends[:-1]]
    return list(map(data.__getitem__, map(slice, starts, ends)))   # slices of a bytearray: bytearrays


def can_message(log_time_ns: int, message: dict):
    """The ``can.Message`` of one ``/can/frames`` message: timestamp in s since the Unix epoch, ``is_rx``
    from its direction, channel 0 (a run has one bus), CAN FD when its data is longer than 8 bytes."""
    import can

    data = base64.b64decode(message.get("data", ""))
    return can.Message(timestamp=log_time_ns / 1e9, arbitration_id=int(message.get("id", 0)),
                       is_extended_id=bool(message.get("is_extended_id")), is_rx=message.get("direction") == "rx",
                       dlc=len(data), data=data, channel=0, is_fd=len(data) > CLASSIC_MAX_BYTES)


def read_columns(path, topics=None) -> tuple:
    """(:class:`RunColumns`, :class:`~dynotools.runs.reader.RunLog` without its messages) of a log;
    ``topics``: only these (default: all)."""
    from .reader import read_run

    columns = RunColumns()
    fields = {topic: channel_fields(topic) for topic in CHANNEL_TOPICS}
    run = read_run(path, sink=columns.add, topics=topics, frame_arrays=True, field_arrays=fields)
    return columns, run


def channel_fields(topic: str) -> tuple:
    """The message fields of ``topic``'s channels, in the order of :data:`CHANNELS`."""
    return tuple(channel.field for channel in CHANNELS if channel.topic == topic)
