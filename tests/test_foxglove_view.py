"""The driver's view in the logs: look-ahead and band topics, and the Foxglove layout that shows them."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from dynotools import runs as rec
from dynotools.can import ReplayOptions
from dynotools.cycle import Cycle
from dynotools.drivequality import band_limits_mps
from dynotools.errors import InputError
from dynotools.pipelines.demo import replay_against_sim
from dynotools.runs.schema import BAND_TOPIC, LOOK_AHEAD_TOPIC
from dynotools.runs.targetview import TargetView
from dynotools.vehicle import load_vehicle

LAYOUT = Path(__file__).resolve().parent.parent / "recordings" / "foxglove-layout.json"
KMH = 3.6


def short_cycle():
    """0 -> 40 km/h -> 20 km/h -> 0 on a 1 s grid, 24 s."""
    v = np.concatenate([np.zeros(2), np.linspace(0, 40, 7), np.full(4, 40.0), np.linspace(40, 20, 4)[1:],
                        np.linspace(20, 0, 6)[1:], np.zeros(3)])
    return Cycle("view_test", v / KMH, 1.0)


def read_topics(path):
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        out = {}
        for _schema, channel, message in reader.iter_messages():
            out.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
    return out, channels


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    cycle = short_cycle()
    log = tmp_path_factory.mktemp("view") / "run.mcap"
    options = ReplayOptions(speedup=8.0, band="epa", look_ahead_s=6.0)
    result, _sim = replay_against_sim(cycle, load_vehicle("paper"), log, options=options)
    assert result.outcome == "completed"
    return cycle, log, read_topics(log)


def test_the_log_carries_the_look_ahead_of_the_cycle_over_the_horizon(replayed):
    cycle, _log, (topics, _channels) = replayed
    looks = [m for _, m in topics[LOOK_AHEAD_TOPIC]]
    run_s = cycle.duration_s / 8.0
    assert len(looks) >= 0.8 * run_s * 5            # about 5 Hz of wall time, standby and ramp-down too
    nows = [m["cycle_time_s"] for m in looks]
    assert min(nows) == 0.0 and max(nows) == pytest.approx(cycle.duration_s, abs=0.5)
    for m in looks:
        now, t = m["cycle_time_s"], np.array(m["time_s"])
        assert m["rule"] == "epa" and m["look_ahead_s"] == 6.0
        assert t[0] == pytest.approx(min(max(now - m["look_back_s"], 0.0), cycle.duration_s), abs=1e-3)
        assert t[-1] == pytest.approx(min(now + 6.0, cycle.duration_s), abs=1e-3)
        assert np.all(np.diff(t) > 0) and np.all(np.diff(t) <= 0.5 + 1e-9)
        np.testing.assert_allclose(m["offset_s"], t - now, atol=2e-3)
        np.testing.assert_allclose(m["target_kmh"], np.interp(t, cycle.time_s, cycle.speed_kmh), atol=1e-3)
        lower, upper = band_limits_mps(cycle, t, "epa")
        np.testing.assert_allclose(m["upper_kmh"], upper * KMH, atol=1e-3)
        np.testing.assert_allclose(m["lower_kmh"], lower * KMH, atol=1e-3)
        assert m["cursor_offset_s"] == [0.0, 0.0] and m["cursor_kmh"][1] > cycle.speed_kmh.max()
        assert all(-m["look_back_s"] - 1e-9 <= x <= 1e-9 for x in m["measured_offset_s"])
    assert max(len(m["measured_kmh"]) for m in looks) >= 10       # the measured speed behind now
    # the band is the rule's: +-2 mph around the highest / lowest target point within +-1 s
    mid = next(m for m in looks if 10 < m["cycle_time_s"] < 12)
    k = int(np.argmin(np.abs(np.array(mid["time_s"]) - 11.0)))
    assert mid["upper_kmh"][k] - 40.0 == pytest.approx(2 * 1.609344, abs=1e-3)


def test_the_log_carries_the_band_at_each_setpoints_cycle_time(replayed):
    cycle, _log, (topics, _channels) = replayed
    bands = [m for _, m in topics[BAND_TOPIC]]
    assert len(bands) >= 0.8 * cycle.duration_s / 8.0 * 20          # about 20 Hz during the run
    t = np.array([m["cycle_time_s"] for m in bands])
    lower, upper = band_limits_mps(cycle, t, "epa")
    np.testing.assert_allclose([m["upper_kmh"] for m in bands], upper * KMH, atol=1e-3)
    np.testing.assert_allclose([m["lower_kmh"] for m in bands], lower * KMH, atol=1e-3)
    np.testing.assert_allclose([m["target_kmh"] for m in bands], np.interp(t, cycle.time_s, cycle.speed_kmh),
                               atol=1e-3)
    # the band messages follow the setpoints they were made from
    setpoints = topics[rec.SETPOINT_TOPIC]
    times = {lt for lt, _ in setpoints}
    assert all(lt in times for lt, _ in topics[BAND_TOPIC])


def test_the_layout_shows_topics_of_the_log_with_titles_foxglove_reads(replayed):
    _cycle, _log, (_topics, channels) = replayed
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    paths = []
    for panel_id, config in panels.items():
        assert config.get("foxglovePanelTitle"), panel_id           # the key current Foxglove reads
        assert "title" not in config, panel_id
        for series in config.get("paths", []):
            paths += [series["value"]] + ([series["xValuePath"]] if "xValuePath" in series else [])
        if "xAxisPath" in config:
            paths.append(config["xAxisPath"]["value"])
        if "topicToRender" in config:
            paths.append(config["topicToRender"])
    topics = {re.match(r"(/[\w/]+)", p).group(1).rsplit(".", 1)[0] for p in paths}
    assert {BAND_TOPIC, LOOK_AHEAD_TOPIC, rec.SETPOINT_TOPIC, rec.FEEDBACK_TOPIC} <= topics
    assert topics <= set(channels)
    for p in paths:                                                   # each field is in the topic's schema
        topic, _, field = p.partition(".")
        if field:
            schema = rec.schema.LOGGED_TOPIC_SCHEMAS[topic]
            assert field.removesuffix("[:]") in schema["properties"], p
    # the look-ahead plot draws the latest message against its offsets from now
    look = panels["Plot!lookahead"]
    assert look["xAxisVal"] == "currentCustom" and look["xAxisPath"]["value"] == "/dyno/lookahead.offset_s[:]"


def test_a_view_that_fails_is_dropped_with_a_warning_and_the_log_goes_on(tmp_path):
    def broken(topic, log_time_ns, message):
        raise ValueError("no band here")

    path = tmp_path / "run.mcap"
    recorder = rec.Recorder(path, {}, views=[broken])
    for k in range(3):
        recorder.put(rec.SETPOINT_TOPIC, 1000 + k, {"cycle_time_s": k, "phase": "run"})
    recorder.close()
    run = rec.read_run(path)
    assert len(run.setpoints) == 3
    (_, event), = run.events
    assert event["level"] == rec.WARNING and "no band here" in event["message"]


def test_view_options_are_checked():
    with pytest.raises(InputError, match="unknown tolerance rule 'nedc'"):
        TargetView(short_cycle(), "nedc")
    with pytest.raises(InputError, match="look_ahead_s"):
        ReplayOptions(look_ahead_s=0.0).validate()


def test_the_live_view_streams_the_view_topics():
    from dynotools.can.live import LiveView

    live = LiveView(port=0)
    try:
        assert {BAND_TOPIC, LOOK_AHEAD_TOPIC} <= set(live.channels)
        view = TargetView(short_cycle())
        for topic, t, message in view(rec.SETPOINT_TOPIC, 5, {"cycle_time_s": 3.0, "phase": "run"}):
            live(topic, t, message)                                   # JSON the channel accepts
    finally:
        live.close()
