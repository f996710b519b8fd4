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
import functools
import math
import operator
from array import array
from dataclasses import dataclass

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

FLAG_RX, FLAG_EXTENDED = 1, 2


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
        """Add a batch of messages of ``topic`` (a sink of :func:`dynotools.runs.read_run`)."""
        if topic == FRAMES_TOPIC:
            self._add_frames(log_times_ns, messages)
        elif topic in self.times:
            self.times[topic].extend(log_times_ns)
            channels = self._by_topic[topic]
            for channel, values in zip(channels, self._field_values(channels, messages)):
                try:
                    self.values[channel].extend(values)
                except TypeError:      # None, a string: not a number
                    self.values[channel].extend(_number(v) for v in values)
        elif topic == EVENTS_TOPIC:
            self.events.extend((t, m.get("level", 0), m.get("message", "")) for t, m in zip(log_times_ns, messages))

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
        texts = [m.get("data", "") for m in messages]
        data = _decode_base64(texts)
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

    # ------------------------------------------------------------------ views

    @property
    def frame_count(self) -> int:
        return len(self.frame_times)

    def sample_count(self, topic: str) -> int:
        return len(self.times[topic])

    @property
    def start_ns(self) -> int | None:
        """The earliest log time of any sample or frame (the time origin of the exports), or None."""
        firsts = [min(t) for t in (*self.times.values(), self.frame_times) if len(t)]
        return min(firsts) if firsts else None

    def frames(self):
        """(log time ns, id, extended, rx, data bytes) of every frame, in the order logged."""
        data = memoryview(self.frame_data)
        offset = 0
        for t, ident, flags, length in zip(self.frame_times, self.frame_ids, self.frame_flags, self.frame_lengths):
            yield t, ident, bool(flags & FLAG_EXTENDED), bool(flags & FLAG_RX), bytes(data[offset:offset + length])
            offset += length

    def can_messages(self):
        """Every frame as a ``can.Message`` (:func:`can_message`), in log time order (a stable sort of
        the order logged)."""
        import can
        import numpy as np

        n = self.frame_count
        if not n:
            return
        times = np.frombuffer(self.frame_times, dtype=np.int64)
        order = np.argsort(times, kind="stable")
        lengths = np.frombuffer(self.frame_lengths, dtype=np.uint8)
        starts = (np.cumsum(lengths, dtype=np.int64) - lengths)[order].tolist()
        flags = np.frombuffer(self.frame_flags, dtype=np.uint8)[order]
        data, message = bytes(self.frame_data), can.Message
        for t, ident, extended, rx, start, length in zip(
                (times[order] / 1e9).tolist(), np.frombuffer(self.frame_ids, dtype=np.uint32)[order].tolist(),
                ((flags & FLAG_EXTENDED) != 0).tolist(), ((flags & FLAG_RX) != 0).tolist(), starts,
                lengths[order].tolist()):
            yield message(timestamp=t, arbitration_id=ident, is_extended_id=extended, is_rx=rx, dlc=length,
                          data=data[start:start + length], channel=0)


def can_message(log_time_ns: int, message: dict):
    """The ``can.Message`` of one ``/can/frames`` message: timestamp in s since the Unix epoch, ``is_rx``
    from its direction, channel 0 (a run has one bus)."""
    import can

    data = base64.b64decode(message.get("data", ""))
    return can.Message(timestamp=log_time_ns / 1e9, arbitration_id=int(message.get("id", 0)),
                       is_extended_id=bool(message.get("is_extended_id")), is_rx=message.get("direction") == "rx",
                       dlc=len(data), data=data, channel=0)


_ALPHABET = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"


@functools.lru_cache(maxsize=1)
def _base64_table():
    """Character code -> 6-bit value (``=`` 0, anything else 255)."""
    import numpy as np

    table = np.full(256, 255, dtype=np.uint8)
    table[np.frombuffer(_ALPHABET, dtype=np.uint8)] = np.arange(64, dtype=np.uint8)
    table[ord("=")] = 0
    return table


def _decode_base64(texts):
    """The bytes of base64 strings of one length (the frames of a run are mostly 8 bytes each), decoded
    together with numpy; None when their lengths or padding differ or a character is not base64 (the
    caller then decodes them one by one)."""
    import numpy as np

    if len(texts) < 16:         # a few: one by one is quicker than setting up the arrays
        return None
    lengths = set(map(len, texts))
    width = len(texts[0])
    if len(lengths) != 1 or width % 4:
        return None
    if width == 0:
        return b""
    pad = len(texts[0]) - len(texts[0].rstrip("="))
    try:
        raw = np.frombuffer("".join(texts).encode("ascii"), dtype=np.uint8).reshape(len(texts), width // 4, 4)
    except UnicodeEncodeError:
        return None
    values = _base64_table()[raw]
    padding = raw == ord("=")
    if (values == 255).any() or padding.sum() != pad * len(texts) or (pad and not padding[:, -1, 4 - pad:].all()):
        return None
    v = values.astype(np.uint32)
    triple = (v[..., 0] << 18) | (v[..., 1] << 12) | (v[..., 2] << 6) | v[..., 3]
    out = np.stack([triple >> 16, (triple >> 8) & 255, triple & 255], axis=-1).astype(np.uint8)
    return out.reshape(len(texts), -1)[:, :width // 4 * 3 - pad].tobytes()


def read_columns(path, topics=None) -> tuple:
    """(:class:`RunColumns`, :class:`~dynotools.runs.reader.RunLog` without its messages) of a log;
    ``topics``: only these (default: all)."""
    from .reader import read_run

    columns = RunColumns()
    run = read_run(path, sink=columns.add, topics=topics)
    return columns, run
