"""MCAP logs: written by the recorder, read back with the mcap package's readers."""

import json
import time

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from dynotools import runs as rec
from dynotools.errors import InputError


def _write_run(path, n=500, **kwargs):
    t0 = time.time_ns()
    recorder = rec.Recorder(path, {"cycle": "nedc", "options": {"rate_hz": 100.0}},
                            [(rec.CYCLE_ATTACHMENT, "text/csv", b"time_s,speed_kmh\n0,0\n1,1\n2,0\n"),
                             (rec.DBC_ATTACHMENT, "text/plain", b"VERSION \"\"\n")], **kwargs)
    for k in range(n):
        t = t0 + k * 10_000_000
        recorder.put(rec.SETPOINT_TOPIC, t, {"speed_kmh": k * 0.1, "speed_mps": k * 0.1 / 3.6, "counter": k % 16})
        recorder.put(rec.FRAMES_TOPIC, t, rec.frame_message("tx", 0x100, bytes(range(8))))
        if k % 2 == 0:
            recorder.put(rec.FEEDBACK_TOPIC, t + 1000, {"speed_kmh": k * 0.1, "phase": "run"})
    recorder.event(rec.ERROR, "abort: a test reason", t0 + 5)
    return recorder, t0


def test_log_reads_back_with_topics_schemas_metadata_and_attachments(tmp_path):
    path = tmp_path / "run.mcap"
    recorder, t0 = _write_run(path)
    recorder.add_summary({"outcome": "completed", "feedback_rejected": {"checksum": 2}})
    recorder.close()
    run = rec.read_run(path)
    assert len(run.setpoints) == 500 and len(run.feedback) == 250
    assert run.frames == {"tx": 500, "rx": 0}
    assert run.setpoints[3][0] == t0 + 30_000_000                     # log_time in ns
    assert run.setpoints[3][1]["counter"] == 3
    assert run.schemas[rec.EVENTS_TOPIC] == "foxglove.Log"
    (t_event, event), = run.events
    assert event["level"] == rec.ERROR and event["message"] == "abort: a test reason"
    assert event["timestamp"] == {"sec": (t0 + 5) // 10**9, "nsec": (t0 + 5) % 10**9}
    assert run.info == {"cycle": "nedc", "options": {"rate_hz": 100.0}}
    assert run.summary["feedback_rejected"] == {"checksum": 2}
    assert run.attachments[rec.CYCLE_ATTACHMENT].startswith(b"time_s,speed_kmh")
    assert rec.DBC_ATTACHMENT in run.attachments


def test_log_is_chunked_zstd_with_json_schemas(tmp_path):
    path = tmp_path / "run.mcap"
    recorder, _ = _write_run(path, n=3000, chunk_size=16 * 1024)
    recorder.close()
    with open(path, "rb") as handle:
        summary = make_reader(handle).get_summary()
    assert len(summary.chunk_indexes) >= 2
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert all(c.compressed_size < c.uncompressed_size for c in summary.chunk_indexes)
    schemas = {s.name: s for s in summary.schemas.values()}
    assert {s.encoding for s in schemas.values()} == {"jsonschema"}
    frame_schema = json.loads(schemas["dynotools.CanFrame"].data)
    assert frame_schema["properties"]["data"]["contentEncoding"] == "base64"
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}
    # a channel is written with its topic's first message: the four topics of a run (no procedure events)
    assert {c.topic for c in summary.channels.values()} == {rec.SETPOINT_TOPIC, rec.FEEDBACK_TOPIC,
                                                           rec.FRAMES_TOPIC, rec.EVENTS_TOPIC}


def test_a_crash_loses_at_most_the_last_flush_interval(tmp_path):
    """While a run is being written its temporary file already holds every message older than the
    flush interval, readable without the footer (what a SIGKILL leaves)."""
    path = tmp_path / "run.mcap"
    recorder, _ = _write_run(path, n=200, flush_interval_s=0.2)
    time.sleep(0.8)
    assert not path.exists()                                   # not in place until complete
    records = []
    with open(recorder.temporary_path, "rb") as handle, pytest.raises(EndOfFile):
        for record in StreamReader(handle, skip_magic=False).records:    # the mcap package's reader
            records.append(record)
    messages = [r for r in records if type(r).__name__ == "Message"]
    assert len(messages) == 200 + 200 + 100 + 1
    partial = rec.read_run(recorder.temporary_path)
    assert not partial.complete
    assert (len(partial.setpoints), len(partial.feedback), len(partial.events)) == (200, 100, 1)
    recorder.close()
    assert rec.read_run(path).complete
    assert path.exists() and not recorder.temporary_path.exists()


def test_a_good_log_is_not_replaced_until_the_new_one_is_complete(tmp_path):
    path = tmp_path / "run.mcap"
    recorder, _ = _write_run(path, n=10)
    recorder.close()
    good = path.read_bytes()
    recorder, _ = _write_run(path, n=20, overwrite=True)
    assert path.read_bytes() == good
    recorder.close()
    assert len(rec.read_run(path).setpoints) == 20


def test_reading_a_file_that_is_not_mcap_is_one_line_input_error(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(InputError, match="not a readable MCAP log"):
        rec.read_run(bad)
    with pytest.raises(InputError, match="no such file"):
        rec.read_run(tmp_path / "missing.mcap")


def test_the_log_reads_back_with_the_mcap_readers_summary_and_index(tmp_path):
    """The recorder writes through foxglove-sdk's MCAP writer (a public API that keeps the chunk indexes
    of a long run compactly); mcap's reader finds every chunk in the summary and reads every message
    through the index."""
    path = tmp_path / "run.mcap"
    recorder, _ = _write_run(path, n=3000, chunk_size=4096)
    recorder.close()
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        assert reader.get_header().library.startswith("foxglove-sdk")
        summary = reader.get_summary()
        assert len(summary.chunk_indexes) > 10
        assert summary.statistics.message_count == 3000 + 3000 + 1500 + 1
        counts = {}
        for _schema, channel, _message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts == {rec.SETPOINT_TOPIC: 3000, rec.FRAMES_TOPIC: 3000, rec.FEEDBACK_TOPIC: 1500,
                      rec.EVENTS_TOPIC: 1}
