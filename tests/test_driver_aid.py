"""The driver's aid: the band it draws, its live state, and the page in headless Chromium during a replay."""

import json
import threading
import time
import urllib.request

import numpy as np
import pytest

from dynotools.can import Faults, ReplayOptions, SupervisionLimits
from dynotools.pipelines.demo import replay_against_sim
from dynotools.cycle import Cycle, load_cycle
from dynotools.drivequality import band_envelope
from dynotools.driveraid import DriverAidServer, DriverAidState, band_trace
from dynotools.errors import ReplayAborted
from dynotools.runs import read_run
from dynotools.vehicle import load_vehicle

from headless_chromium import HeadlessChromium, chromium_path

needs_chromium = pytest.mark.skipif(chromium_path() is None, reason="needs Debian's chromium")


def ramp_cycle():
    """0 -> 50 km/h at 5 km/h/s, 5 s at 50, back to 0 at 5 km/h/s: a 1 s lag is 5 km/h behind."""
    up = list(range(0, 55, 5))
    kmh = [0, 0, 0] + up + [50] * 5 + up[::-1] + [0, 0, 0]
    return Cycle("ramp50", np.array(kmh, dtype=float) / 3.6, 1.0)


# ------------------------------------------------------------------------------------ without a browser

def test_band_is_the_tolerance_band_of_drivequality():
    cycle = load_cycle("ece15")
    for rule, tol_kmh in (("wltp", 2.0), ("epa", 2.0 * 1.609344)):
        trace = band_trace(cycle, rule)
        t = np.asarray(trace["band_time_s"])
        highest, lowest = band_envelope(cycle, t + cycle.t0_s, 1.0)
        assert trace["tolerance_kmh"] == pytest.approx(tol_kmh)
        assert np.allclose(trace["upper_kmh"], highest * 3.6 + tol_kmh, atol=1e-3)
        assert np.allclose(trace["lower_kmh"], lowest * 3.6 - tol_kmh, atol=1e-3)
        assert t[0] == 0 and t[-1] == pytest.approx(cycle.duration_s) and np.all(np.diff(t) <= 0.1 + 1e-9)
    # ece15 accelerates 0 -> 15 km/h from 11 s to 15 s: at 11 s the band reaches 1 s ahead (3.75 km/h)
    wltp = band_trace(cycle, "wltp")
    k = wltp["band_time_s"].index(11.0)
    assert wltp["upper_kmh"][k] == pytest.approx(3.75 + 2.0) and wltp["lower_kmh"][k] == pytest.approx(-2.0)


def test_state_marks_an_excursion_and_keeps_its_start_then_the_ending():
    state = DriverAidState(band_trace(ramp_cycle(), "wltp"))
    state("/dyno/setpoint", 1, {"cycle_time_s": 8.0, "speed_kmh": 25.0, "phase": "run"})
    state("/dyno/feedback", 2, {"cycle_time_s": 8.0, "speed_kmh": 19.5, "phase": "run"})
    snap = state.snapshot()
    # band at 8 s: lowest target within 7..9 s is 20 km/h, less 2 km/h
    assert snap["lower_kmh"] == pytest.approx(18.0) and snap["excursion"] is None
    state("/dyno/feedback", 3, {"cycle_time_s": 8.5, "speed_kmh": 17.0, "phase": "run"})
    state("/dyno/feedback", 4, {"cycle_time_s": 9.0, "speed_kmh": 16.0, "phase": "run"})
    exc = state.snapshot()["excursion"]
    assert exc["side"] == "below" and exc["since_s"] == 8.5 and exc["excess_kmh"] == pytest.approx(23.0 - 16.0)
    state("/dyno/feedback", 5, {"cycle_time_s": 9.5, "speed_kmh": 30.0, "phase": "run"})
    assert state.snapshot()["excursion"] is None
    snap = state.snapshot()
    assert snap["run_state"] == "run" and snap["time_left_s"] == pytest.approx(ramp_cycle().duration_s - 8.0)
    state("/events", 6, {"message": "abort: feedback lost: no valid frame for 0.3 s; ramping down from 30 km/h"})
    state("/dyno/setpoint", 7, {"cycle_time_s": 9.6, "speed_kmh": 29.0, "phase": "ramp-down"})
    snap = state.snapshot()
    assert snap["run_state"] == "aborted" and snap["reason"] == "feedback lost: no valid frame for 0.3 s"
    assert snap["phase"] == "ramp-down"


def test_server_serves_the_page_its_files_and_a_stream():
    server = DriverAidServer(ramp_cycle(), port=0, look_ahead_s=7.0)
    try:
        assert server.host == "127.0.0.1"
        page = urllib.request.urlopen(server.url, timeout=5).read().decode()
        assert '<canvas id="trace"' in page and "app.js" in page and "http" not in page.split("<body>")[1]
        for name in ("app.js", "style.css"):
            assert urllib.request.urlopen(server.url + name, timeout=5).status == 200
        trace = json.load(urllib.request.urlopen(server.url + "trace", timeout=5))
        assert trace["look_ahead_s"] == 7.0 and trace["duration_s"] == ramp_cycle().duration_s == 32.0
        stream = urllib.request.urlopen(server.url + "stream", timeout=5)
        first = json.loads(stream.readline().decode()[len("data: "):])
        assert first["run_state"] == "waiting"
        stream.readline()
        server("/dyno/setpoint", time.time_ns(), {"cycle_time_s": 3.0, "speed_kmh": 5.0, "phase": "run"})
        second = json.loads(stream.readline().decode()[len("data: "):])
        assert second["seq"] == first["seq"] + 1 and second["target_kmh"] == 5.0
    finally:
        server.close()


def test_port_in_use_is_a_one_line_error():
    server = DriverAidServer(ramp_cycle(), port=0)
    try:
        with pytest.raises(Exception) as err:
            DriverAidServer(ramp_cycle(), port=server.port)
        assert err.value.__class__.__name__ == "InputError" and str(server.port) in str(err.value)
    finally:
        server.close()


# ------------------------------------------------------------------------------------ in the browser

def _replay_in_thread(cycle, log_path, server, outcome, **kwargs):
    def replay():
        try:
            outcome["result"], _ = replay_against_sim(cycle, load_vehicle("paper"), log_path, live=server, **kwargs)
        except ReplayAborted as err:
            outcome["aborted"] = err
        except Exception as err:   # reported by the test's assertions
            outcome["error"] = err
    thread = threading.Thread(target=replay, daemon=True)
    thread.start()
    return thread


def _watch(browser, thread, poll_s=0.05):
    """Poll what the page shows while the replay runs: list of window.driverAid.view copies."""
    views = []
    while thread.is_alive():
        views.append(browser.evaluate("JSON.parse(JSON.stringify(driverAid.view))"))
        time.sleep(poll_s)
    return views


@needs_chromium
@pytest.mark.slow
def test_page_follows_the_replay_and_shows_the_excursion_of_a_lagging_dyno(tmp_path):
    cycle = ramp_cycle()
    server = DriverAidServer(cycle, port=0)
    outcome = {}
    # the dyno's feedback 0.5 s late at speedup 4: the measured speed is 2 s of cycle behind, 5 km/h
    # below the target on the ramps, 3 km/h below the band; the supervision is set not to abort on it.
    # The replay shares this process with the page's server and the simulated dyno: a feedback timeout
    # of 1 s (not 0.2 s) keeps a stall of a loaded machine from aborting a test of the page
    options = ReplayOptions(speedup=4.0, supervision=SupervisionLimits(speed_error_kmh=40.0),
                            feedback_timeout_s=1.0)
    try:
        with HeadlessChromium(server.url) as browser:
            browser.wait_for("window.driverAid && driverAid.connected && driverAid.frames > 2")
            thread = _replay_in_thread(cycle, tmp_path / "run.mcap", server, outcome, options=options,
                                       faults=Faults(delay_s=0.5))
            views = _watch(browser, thread)
            thread.join(30)
            final = browser.wait_for("driverAid.view.run_state_text.startsWith('run ') && driverAid.view",
                                     timeout_s=20)
            drawn = browser.evaluate("driverAid.drawn")
            browser.screenshot(tmp_path / "driver_aid.png")
    finally:
        server.close()
    assert not outcome.get("error") and not outcome.get("aborted"), outcome
    assert outcome["result"].outcome == "completed"
    assert final["run_state_text"] == "run completed", final

    run = read_run(tmp_path / "run.mcap")
    sent = {m["cycle_time_s"]: m["speed_kmh"] for _, m in run.setpoints if m["phase"] == "run"}
    on_run = [d for d in drawn if d["phase"] == "run" and d["run_state"] == "run"]
    assert len(on_run) > 50
    deviation = [abs(d["cursor_target_kmh"] - sent[d["cycle_time_s"]]) for d in on_run]
    assert max(deviation) <= 0.5, max(deviation)
    # the cursor moved through the whole cycle, at least 20 drawn updates a second
    times = [d["cycle_time_s"] for d in on_run]
    assert min(times) < 2.0 and max(times) > cycle.duration_s - 2.0
    span_s = (on_run[-1]["drawn_ms"] - on_run[0]["drawn_ms"]) / 1e3
    assert len(on_run) / span_s >= 20.0, (len(on_run), span_s)
    # the lag shows: an excursion below the band on the ramps, drawn and in the numbers
    shown = [v for v in views if v.get("excursion_shown")]
    assert shown and any(v["excursion_text"].startswith("below band") for v in shown)
    assert any(d["excursion"] for d in on_run)
    assert all(v["time_left_text"] for v in views)
    assert (tmp_path / "driver_aid.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@needs_chromium
@pytest.mark.slow
def test_page_says_the_run_aborted_and_why(tmp_path):
    cycle = ramp_cycle()
    server = DriverAidServer(cycle, port=0, rule="epa")
    outcome = {}
    try:
        with HeadlessChromium(server.url) as browser:
            browser.wait_for("window.driverAid && driverAid.connected && driverAid.frames > 2")
            thread = _replay_in_thread(cycle, tmp_path / "run.mcap", server, outcome, speedup=4.0,
                                       faults=Faults(silent_after_s=1.0))
            views = _watch(browser, thread)
            thread.join(30)
            final = browser.wait_for("driverAid.view.run_state_text === 'run aborted' && driverAid.view",
                                     timeout_s=5)
            banner = browser.evaluate("document.getElementById('banner').className")
    finally:
        server.close()
    assert "aborted" in outcome, outcome
    assert final["reason_text"].startswith("feedback lost"), final
    assert banner == "banner aborted"
    running = [v for v in views if v.get("run_state_text") == "run"]
    assert running and not any(v["excursion_shown"] for v in running)   # no lag: no excursion


def test_driver_aid_command_plays_a_recorded_run_back(tmp_path, cli):
    cycle = ramp_cycle()
    log = tmp_path / "run.mcap"
    replay_against_sim(cycle, load_vehicle("paper"), log, speedup=10.0)
    result = cli(*["driver-aid", str(log), "--port", "0", "--speedup", "20", "--start-delay-s", "0",
                  "--hold-s", "0", "--json"])
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["kind"] == "recorded run" and report["run_state"] == "completed"
    assert report["cycle_time_s"] == pytest.approx(cycle.duration_s)


def test_driver_aid_command_rehearses_a_cycle(cli):
    result = cli(*["driver-aid", "ece15", "--port", "0", "--speedup", "200", "--start-delay-s", "0",
                  "--hold-s", "0", "--band", "epa", "--json"])
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["kind"] == "rehearsal" and report["run_state"] == "completed"
    assert report["cycle_time_s"] == pytest.approx(load_cycle("ece15").duration_s)


@pytest.mark.parametrize("args, text", [
    (["driver-aid", "ece15", "--look-ahead-s", "0.1"], "--look-ahead-s"),
    (["driver-aid", "ece15", "--port", "70000"], "--port"),
    (["driver-aid", "nothere.mcap"], "nothere.mcap"),
    (["replay", "ece15", "-i", "virtual", "--driver-aid", "--driver-aid-port", "-1"], "--driver-aid-port"),
])
def test_bad_driver_aid_options_are_one_line_errors(cli, args, text):
    result = cli(*args)
    output = result.stdout + result.stderr
    assert result.returncode == 2 and text in output and "Traceback" not in output


@needs_chromium
@pytest.mark.slow
def test_replay_command_serves_the_page_beside_the_live_view(tmp_path):
    """dyno-sim and `replay --driver-aid --live` as two processes over udp_multicast; the page in Chromium."""
    import random
    import subprocess
    import sys

    from dynotools.cycle import save_cycle

    group = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    bus = ["--interface", "udp_multicast", "--channel", group]
    save_cycle(ramp_cycle(), tmp_path / "ramp50.csv")

    def dynotools(*args):
        return subprocess.Popen([sys.executable, "-m", "dynotools", *map(str, args)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)

    sim = dynotools("dyno-sim", *bus, "--speedup", 4, "--once", "--duration-s", 60)
    replay = dynotools("replay", tmp_path / "ramp50.csv", *bus, "--speedup", 4, "--log", tmp_path / "run.mcap",
                       "--driver-aid", "--driver-aid-port", 0, "--band", "epa", "--look-ahead-s", 15,
                       "--live", "--live-port", 0, "--json")
    try:
        first = replay.stderr.readline()
        assert first.startswith("driver's aid: open http://127.0.0.1:"), first
        url = first.split()[3]
        with HeadlessChromium(url) as browser:
            try:
                # three processes (replay, dyno-sim, browser) on a shared machine: allow for a slow start
                trace = browser.wait_for("window.driverAid && driverAid.trace", timeout_s=60)
            except TimeoutError:
                raise AssertionError(browser.evaluate("JSON.stringify([document.readyState, document.body.innerText, "
                                                      "window.driverAid && driverAid.errors])"))
            assert trace["rule"] == "epa" and trace["look_ahead_s"] == 15.0
            browser.wait_for("driverAid.view.run_state_text === 'run'", timeout_s=60)
            final = browser.wait_for("driverAid.view.run_state_text.startsWith('run ') && driverAid.view",
                                     timeout_s=60)
            out, err = replay.communicate(timeout=30)
            assert final["run_state_text"] == "run completed", (final, err)
            # the server has gone with the replay; the page keeps the last picture and says so
            link = browser.wait_for("driverAid.streamClosed && driverAid.view.link_text", timeout_s=10)
        sim.communicate(timeout=30)
    finally:
        for process in (replay, sim):
            if process.poll() is None:
                process.kill()
                process.communicate()
    assert replay.returncode == 0, err
    assert json.loads(out)["outcome"] == "completed"
    assert "live view: open ws://127.0.0.1:" in err
    assert final["time_left_text"] == "00:00" and final["phase_text"] == "stop"
    assert link == "run over; the server has stopped"
    assert read_run(tmp_path / "run.mcap").setpoints


@pytest.mark.slow
def test_the_wheel_carries_the_page_and_an_installed_copy_serves_it(tmp_path):
    import os
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(root)],
                   check=True, capture_output=True, timeout=300)
    (wheel,) = tmp_path.glob("dynotools-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {f"dynotools/driveraid/static/{n}" for n in ("index.html", "app.js", "style.css")} <= names
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    script = ("import urllib.request, dynotools.driveraid as d; from dynotools.cycle import load_cycle\n"
              "s = d.DriverAidServer(load_cycle('ece15'), port=0)\n"
              "print(d.__file__); print(len(urllib.request.urlopen(s.url + 'app.js').read())); s.close()")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path,
                            env=dict(os.environ, PYTHONPATH=str(site)), timeout=120)
    assert result.returncode == 0, result.stderr
    where, size = result.stdout.split()
    assert where.startswith(str(site)) and int(size) == len((root / "dynotools/driveraid/static/app.js").read_bytes())
