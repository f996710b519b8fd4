"""``compare --target``: a run exported to MF4, BLF and CSV (by ``dynotools export``, read back by
asammdf, python-can and the CSV reader) is rated with the same J2951 ratings, bands and measures as
``compare`` of its MCAP log; a recording from another system (time and speed only, started earlier) is
aligned on its first movement.

Tolerances: MF4 carries the logged values and cycle times as doubles (ratings equal to 1e-9); CSV with
10 significant digits (1e-4 percentage points); a CAN log carries the measured speed at the DBC's 0.01 km/h resolution and
the cycle time of the setpoint frames (ratings within 0.005 percentage points, RMSSE within 0.002 km/h);
a recording with time and speed alone, in real time from the cycle's start, within 0.01, and one that
starts earlier, aligned on its first movement, within 0.25 (RMSSE 0.15 km/h).
"""

import json
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run_cli
from dynotools.errors import InputError
from dynotools.runs import read_run
from dynotools.runs.compare import compare_run, compare_target
from dynotools.runs.export import export_run

EXAMPLE = Path(__file__).resolve().parent.parent / "recordings" / "example.mcap"
RATINGS = ("er_pct", "dr_pct", "eer_pct", "ascr_pct", "iwr_pct", "rmsse_kmh")


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    folder = tmp_path_factory.mktemp("exports")
    paths = {}
    for suffix in (".mf4", ".blf", ".csv"):
        paths[suffix] = folder / f"example{suffix}"
        export_run(EXAMPLE, paths[suffix])
    return paths


@pytest.fixture(scope="module")
def reference():
    """The drive quality of ``compare`` on the MCAP log (target: the cycle it carries, nedc)."""
    return compare_run(EXAMPLE)["drive_quality"]


def assert_same_rating(report, reference, tol, rmsse_tol=None):
    quality = report["drive_quality"]
    for key in RATINGS:
        limit = rmsse_tol if key == "rmsse_kmh" and rmsse_tol is not None else tol
        assert quality["j2951"][key] == pytest.approx(reference["j2951"][key], abs=limit), key
    for rule in ("wltp", "epa"):
        assert quality["bands"][rule]["n_not_allowed"] == reference["bands"][rule]["n_not_allowed"], rule
    assert quality["verdict"]["feasible"] == reference["verdict"]["feasible"]
    keys = ("deviation_on_target_modes_pct",) + (("deviation_pct",) if tol <= 1e-4 else ())
    for key in keys:
        for name, value in reference["measures"][key].items():
            assert quality["measures"][key][name] == pytest.approx(value, abs=max(10 * tol, 1e-6)), (key, name)


def test_mf4_export_rated_by_target_is_the_mcap_rating(exports, reference):
    report = compare_target("nedc", exports[".mf4"])
    assert report["alignment"]["method"] == "cycle time"
    assert "feedback_cycle_time" in report["alignment"]["text"]
    assert report["recording"]["speed"] == "channel 'measured_speed' [km/h]"
    assert report["run"]["cycle_time_reached_s"] == pytest.approx(1180.0)
    assert_same_rating(report, reference, 1e-9)


def test_can_log_export_decoded_with_the_profile_is_the_mcap_rating(exports, reference):
    report = compare_target("nedc", exports[".blf"], profile="dynotools")
    # the feedback frames of the run are rated (each takes the cycle time of the setpoint after it), not
    # those before the run's first setpoint (standby); the last, at the stop, only if a setpoint follows it
    phases = [m["phase"] for _, m in read_run(EXAMPLE).feedback]
    assert phases.count("run") <= report["recording"]["samples"] <= phases.count("run") + phases.count("stop")
    assert "SP_CycleTime" in report["alignment"]["text"]
    assert_same_rating(report, reference, 0.005, rmsse_tol=0.002)


def test_csv_export_rated_by_target_is_the_mcap_rating(exports, reference):
    report = compare_target("nedc", exports[".csv"])
    assert report["recording"]["speed"] == "column 'measured_speed_kmh'"
    assert report["recording"]["cycle_time"] == "column 'feedback_cycle_time_s'"
    assert_same_rating(report, reference, 1e-4)


def test_mcap_with_target_is_the_mcap_rating(reference):
    report = compare_target("nedc", EXAMPLE)
    assert report["alignment"]["method"] == "cycle time"
    assert_same_rating(report, reference, 1e-12)


def foreign_csv(path, lead_s):
    """A recording from another system: 'Zeit [s];v_Rolle [km/h];Gang', decimal commas, real time, the
    first ``lead_s`` seconds before the cycle at standstill (the run's feedback on its cycle time)."""
    run = read_run(EXAMPLE)
    rows = [(m["cycle_time_s"], m["speed_kmh"]) for _, m in run.feedback if m.get("phase") in ("standby", "run", "stop")]
    lines = ["Zeit [s];v_Rolle [km/h];Gang"]
    lines += [f"{t:.3f};0;0".replace(".", ",") for t in np.arange(0.0, lead_s, 0.5)]
    lines += [f"{t + lead_s:.3f};{v:.4f};1".replace(".", ",") for t, v in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_foreign_recording_on_time(tmp_path, reference):
    report = compare_target("nedc", foreign_csv(tmp_path / "cell.csv", 0.0))
    assert report["alignment"]["method"] == "time" and report["alignment"]["offset_s"] == 0.0
    assert_same_rating(report, reference, 0.01, rmsse_tol=0.01)


def test_foreign_recording_that_starts_earlier_is_aligned_on_the_first_movement(tmp_path, reference):
    result = run_cli("compare", "--target", "nedc", foreign_csv(tmp_path / "cell.csv", 30.0), "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["alignment"]["text"].startswith("on the first movement: the recording starts 29.9")
    assert report["alignment"]["method"] == "first movement"
    # the first movements are matched, so the recording's lead of 0.07 s on the target goes, and the
    # 2.5 Hz feedback is interpolated at other points: the ratings are those of the log within 0.25
    # percentage points (RMSSE within 0.15 km/h)
    assert report["alignment"]["offset_s"] == pytest.approx(30.0, abs=0.1)
    assert_same_rating(report, reference, 0.25, rmsse_tol=0.15)


def test_dbc_signal_of_a_can_log(exports):
    report = compare_target("nedc", exports[".blf"], measured_speed="DynoFeedback.FB_MeasuredSpeed",
                            dbc=Path(__file__).resolve().parent.parent / "dbc" / "dynotools.dbc")
    assert report["recording"]["samples"] == len(read_run(EXAMPLE).feedback)   # every feedback frame
    assert report["alignment"]["method"] == "time"       # a signal alone carries no cycle time
    with pytest.raises(InputError, match="no signal 'FB_Nope'"):
        compare_target("nedc", exports[".blf"], measured_speed="FB_Nope")


def test_recording_without_target_is_refused_in_one_line(exports):
    result = run_cli("compare", exports[".mf4"])
    assert result.returncode == 2
    assert result.stderr.strip() == (f"dynotools: error: {exports['.mf4']}: a recording from another system is "
                                     f"rated against a cycle: give --target CYCLE")
