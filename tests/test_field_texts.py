"""The fast reading of a log's setpoint and feedback channels (msgspec structs of the wanted fields) gives
what JSON objects give, and any message it cannot take (a missing field, null, NaN, a string number, a
non-string phase) sends its batch to JSON: the same values, or the same one-line error."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from dynotools.errors import InputError
from dynotools.runs.columns import CHANNEL_TOPICS, CHANNELS, RunColumns, channel_fields, read_columns
from dynotools.runs.fieldtext import decode_field_block
from dynotools.runs.reader import read_run

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_LOG = ROOT / "recordings" / "example.mcap"


def _by_json(path):
    """The columns of a log read with dicts only (no field blocks)."""
    columns = RunColumns()
    read_run(path, sink=columns.add, topics=CHANNEL_TOPICS, frame_arrays=True)
    return columns


def _same_columns(a, b):
    for topic in CHANNEL_TOPICS:
        assert list(a.times[topic]) == list(b.times[topic])
    for channel in CHANNELS:
        x, y = np.asarray(a.values[channel]), np.asarray(b.values[channel])
        assert np.array_equal(x, y, equal_nan=True), channel.name


def test_the_example_log_reads_the_same_as_through_json():
    fast, _ = read_columns(EXAMPLE_LOG, topics=CHANNEL_TOPICS)
    slow = _by_json(EXAMPLE_LOG)
    assert fast.sample_count("/dyno/setpoint") > 1000
    _same_columns(fast, slow)


def test_a_block_holds_numbers_and_booleans_as_floats():
    fields = ("speed_kmh", "ready", "counter")
    texts = [b'{"speed_kmh":1.5,"ready":true,"counter":3,"other":[1,{"x":null}],"phase":"run"}',
             b'{"counter":4,"ready":false,"speed_kmh":-0.0}']
    block = decode_field_block(texts, fields)
    assert block.fields == fields
    assert block.values.tolist() == [[1.5, 1.0, 3.0], [-0.0, 0.0, 4.0]]


@pytest.mark.parametrize("text", [
    b'{"speed_kmh":null,"ready":true}', b'{"ready":true}', b'{"speed_kmh":NaN,"ready":true}',
    b'{"speed_kmh":"1.5","ready":true}', b'{"speed_kmh":1,"ready":true,"phase":3}', b'[1]', b'{"speed_kmh":1',
])
def test_what_a_block_cannot_take_is_left_to_json(text):
    good = b'{"speed_kmh":1.0,"ready":true}'
    assert decode_field_block([good, good], ("speed_kmh", "ready")) is not None
    assert decode_field_block([good, text], ("speed_kmh", "ready")) is None


def _log(path, setpoint):
    """A log of another writer (the mcap package's) with 200 setpoints, one of them ``setpoint(k)``."""
    with open(path, "wb") as handle:
        writer = Writer(handle, compression=CompressionType.ZSTD)
        writer.start(profile="", library="another logger")
        schema = writer.register_schema("other.Message", "jsonschema", b'{"type": "object"}')
        channel = writer.register_channel("/dyno/setpoint", "json", schema)
        for k in range(200):
            t = 1_700_000_000_000_000_000 + k * 10_000_000
            writer.add_message(channel, t, setpoint(k).encode(), t)
        writer.finish()


def _setpoint(k, **changes):
    message = {"cycle_time_s": k * 0.01, "speed_kmh": 30.0 + k, "accel_mps2": 0.1, "run_mode": 2, "counter": k % 16,
               "lateness_ms": 0.01, "phase": "run"}
    message.update(changes)
    return json.dumps(message)


@pytest.mark.parametrize("odd, expect", [
    ({"speed_kmh": None}, math.nan), ({"speed_kmh": "31.5"}, 31.5), ({"speed_kmh": float("nan")}, math.nan),
    ({"run_mode": True}, 1.0), ({"speed_kmh": 10 ** 30}, 1e30),
])
def test_a_batch_with_an_odd_message_reads_as_through_json(tmp_path, odd, expect):
    path = tmp_path / "odd.mcap"
    _log(path, lambda k: _setpoint(k, **odd) if k == 77 else _setpoint(k))
    fast, _ = read_columns(path, topics=CHANNEL_TOPICS)
    _same_columns(fast, _by_json(path))
    field = next(iter(odd))
    channel = next(c for c in CHANNELS if c.topic == "/dyno/setpoint" and c.field == field)
    value = fast.values[channel][77]
    assert (math.isnan(value) and math.isnan(expect)) or value == expect
    assert channel_fields("/dyno/setpoint")[0] == "cycle_time_s"


def test_a_message_with_a_phase_that_is_not_a_string_is_the_same_error(tmp_path):
    path = tmp_path / "bad.mcap"
    _log(path, lambda k: _setpoint(k, phase=3) if k == 5 else _setpoint(k))
    with pytest.raises(InputError) as fast:
        read_columns(path, topics=CHANNEL_TOPICS)
    with pytest.raises(InputError) as slow:
        _by_json(path)
    assert str(fast.value) == str(slow.value) and "'phase'" in str(fast.value)
