"""The fast reading of a log's /can/frames (numpy over the recorder's texts) gives what JSON gives, and a log
written by another MCAP writer, in other JSON layouts, reads the same (through JSON)."""

from __future__ import annotations

import base64
import json
import random

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from dynotools.runs.canreader import McapCanReader
from dynotools.runs.columns import read_columns
from dynotools.runs.export import export_run
from dynotools.runs.frametext import frame_arrays, parse_frame_texts
from dynotools.runs.schema import frame_message

COMPACT = {"separators": (",", ":")}      # the recorder's JSON


def _texts(count: int, seed: int = 7):
    """Frame texts: mostly the recorder's layout (ids of 1 to 9 digits, 0 to 64 data bytes, both
    directions, extended ids), some in other writers' layouts."""
    rng = random.Random(seed)
    texts = []
    for k in range(count):
        data = bytes(rng.randrange(256) for _ in range(rng.choice([0, 1, 7, 8, 8, 8, 12, 48, 64])))
        ident = rng.choice([0, 7, 0x100, 0x7FF, 0x1FFFFFFF, rng.randrange(1 << 29)])
        message = frame_message(rng.choice(["tx", "rx"]), ident, data, is_extended_id=ident > 0x7FF)
        if k % 17 == 0:
            text = json.dumps(message)                                  # spaces after , and :
        elif k % 19 == 0:
            text = json.dumps(dict(reversed(list(message.items()))), **COMPACT)   # other key order
        elif k % 23 == 0:
            text = json.dumps({**message, "channel": 1}, **COMPACT)     # an extra field
        else:
            text = json.dumps(message, **COMPACT)
        texts.append(text.encode())
    return texts


def _expected(text: bytes):
    m = json.loads(text)
    flags = (m["direction"] == "rx") | (m["is_extended_id"] << 1)
    return m["id"], flags, base64.b64decode(m["data"])


def test_parsed_frame_texts_are_what_json_gives_and_the_rest_is_left_to_json():
    texts = _texts(3000)
    raw = np.frombuffer(b"".join(b"\x00" * 3 + t for t in texts), dtype=np.uint8)   # between: other bytes
    sizes = np.array([len(t) for t in texts])
    starts = np.cumsum(sizes + 3) - sizes
    parsed = parse_frame_texts(raw, starts, sizes)
    keys = ("direction", "id", "is_extended_id", "dlc", "data")
    recorder_layout = [json.dumps({k: json.loads(t)[k] for k in keys}, **COMPACT).encode() == t for t in texts]
    assert parsed[0].tolist() == recorder_layout
    fallback = [json.loads(t) for t, done in zip(texts, parsed[0]) if not done]
    frames = frame_arrays(np.arange(len(texts)), *parsed, fallback)
    expected = [_expected(t) for t in texts]
    assert frames.ids.tolist() == [e[0] for e in expected]
    assert frames.flags.tolist() == [e[1] for e in expected]
    assert frames.lengths.tolist() == [len(e[2]) for e in expected]
    assert frames.data == b"".join(e[2] for e in expected)


def test_texts_that_only_look_like_the_layout_are_left_to_json():
    good = json.dumps(frame_message("tx", 0x100, b"\x01\x02"), **COMPACT).encode()
    odd = [good.replace(b'"tx"', b'"xx"'), good.replace(b"256", b"0256"), good.replace(b"AQI=", b"A=I="),
           good.replace(b"AQI=", b"AQ!="), good.replace(b"false", b"fals3")]
    texts = [good] * 20 + odd
    raw = np.frombuffer(b"".join(texts), dtype=np.uint8)
    sizes = np.array([len(t) for t in texts])
    parsed = parse_frame_texts(raw, np.cumsum(sizes) - sizes, sizes)[0]
    assert parsed.tolist() == [True] * 20 + [False] * len(odd)


def _foreign_log(path, texts):
    """An MCAP log of ``texts`` on /can/frames and setpoints (one with NaN, which orjson refuses), written
    by the mcap package's writer (its channels inside the chunks, small chunks) instead of the recorder."""
    with open(path, "wb") as f:
        writer = Writer(f, chunk_size=4096, compression=CompressionType.ZSTD)
        writer.start()
        schema = writer.register_schema("x", "jsonschema", b"{}")
        frames = writer.register_channel("/can/frames", "json", schema)
        setpoints = writer.register_channel("/dyno/setpoint", "json", schema)
        t0 = 1_700_000_000_000_000_000
        for k, text in enumerate(texts):
            writer.add_message(frames, log_time=t0 + k * 10_000_000, data=text, publish_time=t0)
            if k % 2 == 0:
                speed = "NaN" if k == 10 else repr(k / 10)
                writer.add_message(setpoints, log_time=t0 + k * 10_000_000, publish_time=t0,
                                   data=f'{{"cycle_time_s": {k / 100}, "speed_kmh": {speed}}}'.encode())
        writer.finish()


def test_a_log_from_another_writer_in_other_layouts_reads_every_frame(tmp_path):
    texts = _texts(1500, seed=3)
    log = tmp_path / "foreign.mcap"
    _foreign_log(log, texts)
    with open(log, "rb") as f:
        expected = [(m.log_time / 1e9, *_expected(m.data))
                    for _s, _c, m in make_reader(f).iter_messages(topics=["/can/frames"])]
    with McapCanReader(log) as reader:
        read = [(m.timestamp, m.arbitration_id, m.is_rx | m.is_extended_id << 1, bytes(m.data)) for m in reader]
    assert read == expected
    columns, _run = read_columns(log)
    speeds = np.frombuffer(columns.values[[c for c in columns.values if c.name == "target_speed"][0]])
    assert len(speeds) == 750 and np.isnan(speeds[5]) and speeds[4] == 0.8
    report = export_run(log, tmp_path / "foreign.log")
    assert report["written"]["frames"] == report["log_counts"]["frames"] == 1500
    assert len(list(__import__("can").LogReader(tmp_path / "foreign.log"))) == 1500
