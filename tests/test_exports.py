"""Run logs in other formats, read back by the real readers: asammdf (MF4, bus logging with the DBC),
python-can (BLF, ASC, TRC, candump, and dynotools' own MCAP reader), cantools, csv.

Two runs: recordings/example.mcap (a real NEDC run) exported with ``dynotools export``, and a fresh
short replay against the simulated dyno that writes MCAP, MF4, CSV, BLF, ASC, TRC and candump at once.
"""

from __future__ import annotations

import csv
import importlib
import importlib.metadata
import json
import os
import tomllib
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from asammdf import MDF

from dynotools.pipelines.demo import replay_against_sim
from dynotools.cycle import Cycle
from dynotools.errors import InputError
from dynotools.runs import read_run
from dynotools.runs.canreader import McapCanReader
from dynotools.runs.columns import CHANNELS
from dynotools.runs.export import export_run
from dynotools.runs.formats import run_dbc
from dynotools.vehicle import load_vehicle

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_LOG = ROOT / "recordings" / "example.mcap"
FRAME_FORMATS = (".blf", ".asc", ".trc", ".log")
LIVE_FORMATS = (".mcap", ".mf4", ".csv", *FRAME_FORMATS)
#: timestamp resolution of each frame format, s (TRC 1.1 keeps 0.1 ms of its offsets in ms)
TIME_RESOLUTION_S = {".blf": 1e-5, ".asc": 1e-6, ".trc": 1e-3, ".log": 1e-6}


def logged_frames(path):
    """(log time s, id, rx, data) of every /can/frames message of an MCAP log, by the project's reader
    kept aside: the mcap package's own reader and json."""
    import base64
    import json

    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=["/can/frames"]):
            m = json.loads(message.data)
            out.append((message.log_time / 1e9, m["id"], m["direction"] == "rx", base64.b64decode(m["data"])))
    out.sort(key=lambda frame: frame[0])
    return out


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """recordings/example.mcap exported to every format: {suffix: (path, report)}."""
    folder = tmp_path_factory.mktemp("example")
    return {s: (folder / f"example{s}", export_run(EXAMPLE_LOG, folder / f"example{s}"))
            for s in (".mf4", ".csv", *FRAME_FORMATS)}


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A fresh replay against the simulated dyno, recorded to every format at once: {suffix: path}."""
    folder = tmp_path_factory.mktemp("live")
    v = np.concatenate([np.zeros(2), np.linspace(0, 40, 9), np.full(6, 40.0), np.linspace(40, 0, 9), np.zeros(2)])
    paths = {s: folder / f"run{s}" for s in LIVE_FORMATS}
    result, _sim = replay_against_sim(Cycle("hill", v / 3.6, 1.0), load_vehicle("paper"), list(paths.values()),
                                      speedup=8.0)
    assert result.outcome == "completed"
    return paths


# ------------------------------------------------------------------------------------------ MF4

def test_mf4_channels_are_the_logged_samples_with_units(example):
    path, report = example[".mf4"]
    run = read_run(EXAMPLE_LOG)
    assert report["written"] == {"setpoint": len(run.setpoints), "feedback": len(run.feedback),
                                 "frames": sum(run.frames.values())}
    with MDF(path) as mdf:
        assert mdf.version == "4.10"
        target, measured, force = mdf.get("target_speed"), mdf.get("measured_speed"), mdf.get("force")
        assert (target.unit, measured.unit, force.unit) == ("km/h", "km/h", "N")
        assert target.samples == pytest.approx([m["speed_kmh"] for _, m in run.setpoints])
        assert measured.samples == pytest.approx([m["speed_kmh"] for _, m in run.feedback])
        assert force.samples == pytest.approx([m["force_n"] for _, m in run.feedback])
        assert mdf.get("run_mode").samples.tolist() == [m["run_mode"] for _, m in run.setpoints]
        t0 = min(run.setpoints[0][0], run.feedback[0][0])
        assert target.timestamps == pytest.approx([(t - t0) / 1e9 for t, _ in run.setpoints], abs=1e-9)
        assert abs(mdf.header.start_time.timestamp() - t0 / 1e9) < 1e-3
        names = {mdf.extract_attachment(i)[1] for i in range(len(mdf.attachments))}
        assert {"target_cycle.csv", "dynotools.dbc", "dynotools.json"} <= {str(n) for n in names}


def _attached_dbc(mdf, folder) -> Path:
    for i in range(len(mdf.attachments)):
        data, name, _md5 = mdf.extract_attachment(i)
        if str(name).endswith(".dbc"):
            target = folder / Path(str(name)).name
            target.write_bytes(data)
            return target
    raise AssertionError("no DBC attached")


def test_asammdf_extract_bus_logging_with_the_attached_dbc_gives_back_the_setpoints(example, tmp_path):
    path, _report = example[".mf4"]
    run = read_run(EXAMPLE_LOG)
    with MDF(path) as mdf:
        dbc = _attached_dbc(mdf, tmp_path)
        decoded = mdf.extract_bus_logging({"CAN": [(str(dbc), 0)]})
        speed = decoded.get("SP_TargetSpeed")
        measured = decoded.get("FB_MeasuredSpeed")
        decoded.close()
    # the DBC's resolution is 0.01 km/h
    assert speed.samples == pytest.approx([m["speed_kmh"] for _, m in run.setpoints], abs=0.006)
    assert measured.samples == pytest.approx([m["speed_kmh"] for _, m in run.feedback], abs=0.006)


def test_python_can_reads_the_mf4_bus_logging(example):
    path, _report = example[".mf4"]
    frames = logged_frames(EXAMPLE_LOG)
    read = list(can.LogReader(path))
    assert len(read) == len(frames)
    assert [bytes(m.data) for m in read] == [f[3] for f in frames]


# ------------------------------------------------------------------------------------------ frame formats

@pytest.mark.parametrize("suffix", FRAME_FORMATS)
def test_python_can_reads_every_frame_of_the_export(example, suffix):
    path, report = example[suffix]
    frames = logged_frames(EXAMPLE_LOG)
    read = list(can.LogReader(path))
    assert report["written"] == {"frames": len(frames)}
    assert len(read) == len(frames)
    assert [(m.arbitration_id, bytes(m.data)) for m in read] == [(f[1], f[3]) for f in frames]
    if suffix != ".log":     # candump keeps no direction
        assert [m.is_rx for m in read] == [f[2] for f in frames]
    offsets = np.array([m.timestamp for m in read]) - read[0].timestamp
    expected = np.array([f[0] for f in frames]) - frames[0][0]
    assert np.abs(offsets - expected).max() <= TIME_RESOLUTION_S[suffix]


def test_cantools_decodes_the_exported_frames(example):
    path, _report = example[".blf"]
    run = read_run(EXAMPLE_LOG)
    db = cantools.database.load_string(run_dbc(run.attachments)[1].decode(), database_format="dbc")
    setpoint = db.get_message_by_name("DynoSetpoint")
    speeds = [db.decode_message(m.arbitration_id, bytes(m.data))["SP_TargetSpeed"]
              for m in can.LogReader(path) if m.arbitration_id == setpoint.frame_id]
    assert speeds == pytest.approx([m["speed_kmh"] for _, m in run.setpoints], abs=0.006)


# ------------------------------------------------------------------------------------------ ASC, TRC, candump

def _frames_columns(frames):
    """RunColumns holding ``frames``: (log time ns, id, extended, rx, data) each."""
    import base64

    from dynotools.runs.columns import RunColumns
    from dynotools.runs.schema import FRAMES_TOPIC

    columns = RunColumns()
    columns.add(FRAMES_TOPIC, [f[0] for f in frames], [
        {"direction": "rx" if f[3] else "tx", "id": f[1], "is_extended_id": f[2],
         "data": base64.b64encode(f[4]).decode()} for f in frames])
    return columns


def _one_by_one(columns, path):
    """The frames of ``columns`` written by python-can's writer for ``path``'s suffix, one message at a time."""
    with can.Logger(path) as writer:
        for message in columns.can_messages():
            writer.on_message_received(message)


def _same_text(ours: Path, theirs: Path) -> None:
    """The two files are equal, byte for byte, but for the ASC header's date line (the time of writing)
    and the TRC header's path line (the file python-can wrote: an export's temporary name)."""
    a, b = ours.read_bytes().split(b"\n"), theirs.read_bytes().split(b"\n")
    skip = {".asc": (0, b"date "), ".trc": (4, b";   /")}.get(ours.suffix)
    if skip:
        line, start = skip
        assert a[line].startswith(start) and b[line].startswith(start)
        a[line] = b[line] = b""
    assert a == b


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".log"])
def test_text_logs_equal_python_cans_writers_byte_for_byte(example, suffix, tmp_path):
    from dynotools.runs.columns import read_columns

    columns, _run = read_columns(EXAMPLE_LOG, topics=["/can/frames"])
    _one_by_one(columns, tmp_path / f"reference{suffix}")
    _same_text(example[suffix][0], tmp_path / f"reference{suffix}")


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".log"])
def test_text_logs_of_mixed_frames_over_many_blocks_equal_python_cans(suffix, tmp_path, monkeypatch):
    """29-bit and 11-bit ids, rx and tx, 0 to 8 data bytes, times out of order and equal, over blocks of 7."""
    from dynotools.runs import textlogs
    from dynotools.runs.formats import write_can_log

    rng = np.random.default_rng(5)
    t0 = 1_700_000_000_123_456_789
    frames = [(t0 + int(rng.integers(0, 5_000_000_000)) // 7 * 7, int(rng.integers(0, 2 ** 29)) if ext
               else int(rng.integers(0, 2 ** 11)), ext, bool(rng.integers(2)), rng.bytes(int(rng.integers(0, 9))))
              for ext in rng.integers(0, 2, 200).astype(bool).tolist()]
    frames.append(frames[10][:1] + frames[11][1:])     # two frames at one time
    monkeypatch.setattr(textlogs, "BLOCK_FRAMES", 7)
    columns = _frames_columns(frames)
    write_can_log(columns, tmp_path / f"ours{suffix}")
    _one_by_one(columns, tmp_path / f"reference{suffix}")
    _same_text(tmp_path / f"ours{suffix}", tmp_path / f"reference{suffix}")
    assert len(list(can.LogReader(tmp_path / f"ours{suffix}"))) == len(frames)


def test_a_can_fd_frame_leaves_the_text_log_to_python_can(tmp_path):
    from dynotools.runs.formats import write_can_log

    frames = [(1_700_000_000_000_000_000 + k * 10_000_000, 0x100 + k, False, True, bytes(range(12 if k == 2 else 8)))
              for k in range(5)]
    columns = _frames_columns(frames)
    write_can_log(columns, tmp_path / "ours.asc")
    _one_by_one(columns, tmp_path / "reference.asc")
    _same_text(tmp_path / "ours.asc", tmp_path / "reference.asc")
    assert b"CANFD" in (tmp_path / "ours.asc").read_bytes()


# ------------------------------------------------------------------------------------------ CSV

def test_csv_has_every_sample_on_one_time_base_with_units(example):
    path, report = example[".csv"]
    run = read_run(EXAMPLE_LOG)
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["time_s", *(c.column for c in CHANNELS)]
    assert {"target_speed_kmh", "measured_speed_kmh", "speed_error_kmh", "force_n", "cycle_time_s"} <= set(rows[0])
    assert len(rows) == len(run.setpoints) + len(run.feedback) == report["written"]["rows"]
    times = [float(r["time_s"]) for r in rows]
    assert times == sorted(times) and times[0] == 0.0
    target = [float(r["target_speed_kmh"]) for r in rows if r["target_speed_kmh"]]
    force = [float(r["force_n"]) for r in rows if r["force_n"]]
    assert target == pytest.approx([m["speed_kmh"] for _, m in run.setpoints])
    assert force == pytest.approx([m["force_n"] for _, m in run.feedback])


# ------------------------------------------------------------------------------------------ the run's own files

def test_a_replay_writes_every_format_at_once_with_the_same_frames(live):
    frames = logged_frames(live[".mcap"])
    run = read_run(live[".mcap"])
    assert run.complete and len(frames) == sum(run.frames.values()) > 200
    for suffix in FRAME_FORMATS:
        read = list(can.LogReader(live[suffix]))
        assert [(m.arbitration_id, bytes(m.data)) for m in read] == [(f[1], f[3]) for f in frames], suffix
    with MDF(live[".mf4"]) as mdf:
        assert mdf.get("target_speed").samples == pytest.approx([m["speed_kmh"] for _, m in run.setpoints])
        assert mdf.get("measured_speed").samples == pytest.approx([m["speed_kmh"] for _, m in run.feedback])
        dbc = _attached_dbc(mdf, live[".mcap"].parent)
        decoded = mdf.extract_bus_logging({"CAN": [(str(dbc), 0)]})
        speed = decoded.get("SP_TargetSpeed").samples
        decoded.close()
    assert speed == pytest.approx([m["speed_kmh"] for _, m in run.setpoints], abs=0.006)
    assert max(speed) == pytest.approx(40.0, abs=0.01)
    with open(live[".csv"], newline="") as f:
        assert sum(1 for _ in csv.DictReader(f)) == len(run.setpoints) + len(run.feedback)
    assert not [p for p in os.listdir(live[".mcap"].parent) if p.startswith(".")]   # all renamed into place


def test_an_unknown_log_suffix_is_refused_before_any_file_is_written(tmp_path):
    from dynotools.runs import Recorder

    with pytest.raises(InputError, match=r"run\.xyz: unknown log format '\.xyz'"):
        Recorder([tmp_path / "run.mcap", tmp_path / "run.xyz"], {})
    assert os.listdir(tmp_path) == []


def test_replay_refuses_an_unknown_log_suffix_before_it_runs(cli, tmp_path):
    good, bad = tmp_path / "run.mcap", tmp_path / "run.mp4"
    done = cli("replay", "ece15", "--interface", "virtual", "--channel", "suffix", "--log", good, "--log", bad)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f"dynotools: error: {bad}: unknown log format '.mp4'; the suffix picks the writer: "
        ".mcap, .blf, .asc, .trc, .log, .mf4, .csv"]
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------------------------------ export's rules

def test_export_refuses_to_overwrite_and_never_replaces_a_good_file_with_a_bad_one(example, tmp_path):
    path, _report = example[".blf"]
    with pytest.raises(InputError, match="exists"):
        export_run(EXAMPLE_LOG, path)
    good = tmp_path / "good.blf"
    good.write_bytes(path.read_bytes())
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an MCAP file")
    with pytest.raises(InputError, match="not a readable MCAP log"):
        export_run(broken, good, overwrite=True)
    assert good.read_bytes() == path.read_bytes()
    assert sorted(os.listdir(tmp_path)) == ["broken.mcap", "good.blf"]
    with pytest.raises(InputError, match=r"unknown export format '\.mp4'"):
        export_run(EXAMPLE_LOG, tmp_path / "run.mp4")


def test_export_of_a_cut_log_keeps_every_frame_before_the_cut(tmp_path):
    data = EXAMPLE_LOG.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    report = export_run(cut, tmp_path / "cut.asc")
    run = read_run(cut)
    assert report["written"]["frames"] == sum(run.frames.values()) > 1000
    assert report["notes"] and "cut" in report["notes"][0]
    assert sum(1 for _ in can.LogReader(tmp_path / "cut.asc")) == report["written"]["frames"]


def test_export_command_says_what_it_wrote(cli, tmp_path):
    out = tmp_path / "run.trc"
    done = cli("export", EXAMPLE_LOG, "-o", out, "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["format"] == "trc" and report["written"]["frames"] == report["log_counts"]["frames"] == 8863
    assert report["bytes"] == out.stat().st_size


# ------------------------------------------------------------------------------------------ python-can reads MCAP

def test_the_mcap_reader_gives_every_frame_as_a_python_can_message():
    frames = logged_frames(EXAMPLE_LOG)
    with McapCanReader(EXAMPLE_LOG) as reader:
        read = list(reader)
    assert isinstance(reader, can.io.generic.MessageReader)
    assert len(read) == len(frames) == 8863
    assert [(m.timestamp, m.arbitration_id, m.is_rx, bytes(m.data)) for m in read] == \
        [(pytest.approx(f[0], abs=1e-9), f[1], f[2], f[3]) for f in frames]


def test_pyproject_registers_the_mcap_reader_on_python_cans_entry_point():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    target = project["entry-points"]["can.io.message_reader"][".mcap"]
    module, _, name = target.partition(":")
    reader = getattr(importlib.import_module(module), name)
    assert issubclass(reader, can.io.generic.MessageReader)
    assert any(dep.startswith("asammdf") for dep in project["dependencies"])
    assert "dynotools.runs" in tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]


def _installed_mcap_reader() -> bool:
    return any(ep.value == "dynotools.runs.canreader:McapCanReader"
               for ep in importlib.metadata.entry_points(group="can.io.message_reader"))


@pytest.mark.skipif(not _installed_mcap_reader(), reason="dynotools installed without the can.io entry point")
def test_can_logreader_reads_an_mcap_log_through_the_entry_point(tmp_path):
    assert sum(1 for _ in can.LogReader(str(EXAMPLE_LOG))) == 8863


