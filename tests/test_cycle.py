"""Cycle CSV loading and saving: every fault named with file, line and reason, exit code 2."""

import numpy as np
import pytest

from dynotools.cycle import (Cycle, builtin_cycle_names, format_cycle_csv, load_cycle, parse_cycle_text,
                             resample, save_cycle)
from dynotools.errors import CycleFileError, InputError

SHIPPED = ["artemis_motorway_130", "artemis_motorway_150", "artemis_rural", "artemis_urban", "cadc", "ece15",
           "eudc", "eudc_hill", "ftp75", "hwfet", "la92", "nedc", "nedc_1220", "nycc", "sc03", "udds",
           "udds_hill_route", "us06", "wltc_class1", "wltc_class2", "wltc_class3a", "wltc_class3b"]


def test_every_shipped_cycle_is_builtin_and_loads():
    assert builtin_cycle_names() == SHIPPED
    for name in SHIPPED:
        cycle = load_cycle(name)
        assert cycle.dt_s == 1.0 and cycle.n > 100
        assert cycle.speed_mps[0] == 0.0 and cycle.speed_mps[-1] == 0.0


def test_builtin_figures_match_provenance():
    ftp = load_cycle("ftp75")
    assert ftp.n == 1875 and ftp.duration_s == 1874
    assert ftp.speed_kmh.max() == pytest.approx(91.25, abs=1e-3)
    nedc = load_cycle("nedc_1220")
    assert nedc.n == 1220 and int(np.count_nonzero(nedc.speed_mps == 0)) == 333


@pytest.mark.parametrize("column,scale", [("speed_kmh", 1 / 3.6), ("speed_mps", 1.0), ("speed_mph", 0.44704)])
def test_units_by_header(column, scale):
    cycle = parse_cycle_text(f"time_s,{column}\n0,0\n0.1,10\n0.2,20\n", "x.csv")
    assert cycle.dt_s == pytest.approx(0.1)
    np.testing.assert_allclose(cycle.speed_mps, [0, 10 * scale, 20 * scale])


def test_round_trip(tmp_path):
    cycle = load_cycle("wltc_class3b")
    path = tmp_path / "out.csv"
    save_cycle(cycle, path)
    again = load_cycle(path)
    np.testing.assert_allclose(again.speed_mps, cycle.speed_mps, atol=1e-6 / 3.6)
    assert again.dt_s == cycle.dt_s and again.n == cycle.n


def test_ten_hz_and_offset_start(tmp_path):
    text = "time_s,speed_kmh\n" + "".join(f"{5 + 0.1 * k:.1f},{k % 7}\n" for k in range(50))
    cycle = parse_cycle_text(text, "ten.csv")
    assert cycle.dt_s == pytest.approx(0.1) and cycle.t0_s == pytest.approx(5.0) and cycle.n == 50


def test_resample_on_request():
    text = "time_s,speed_kmh\n0,0\n1,10\n3,30\n4,40\n"
    with pytest.raises(CycleFileError, match=r"x.csv:4: non-uniform time step.*resample"):
        parse_cycle_text(text, "x.csv")
    cycle = parse_cycle_text(text, "x.csv", resample_dt_s=0.5)
    assert cycle.n == 9 and cycle.dt_s == 0.5
    np.testing.assert_allclose(cycle.speed_kmh, np.arange(9) * 5.0)
    assert resample(load_cycle("nedc"), 0.1).n == 11801


BAD_FILES = {
    "empty": ("", None, "empty file"),
    "blank_only": ("\n\n  \n", None, "empty file"),
    "no_header": ("0,0\n1,5\n2,0\n", 1, "no header"),
    "unknown_column": ("time_s,velocity\n0,0\n1,1\n2,0\n", 1, "speed column 'velocity': names no unit"),
    "extra_column": ("time_s,speed_kmh,gear\n0,0,1\n", 1, "at least 3"),
    "text_number": ("time_s,speed_kmh\n0,0\n1,fast\n2,0\n", 3, "'fast' is not a number"),
    "nan": ("time_s,speed_kmh\n0,0\n1,nan\n2,0\n", 3, "not a finite number"),
    "inf": ("time_s,speed_kmh\n0,0\n1,inf\n2,0\n", 3, "not a finite number"),
    "negative": ("time_s,speed_kmh\n0,0\n1,-3\n2,0\n", 3, "negative speed"),
    "time_back": ("time_s,speed_kmh\n0,0\n2,3\n1,0\n", 4, "does not increase"),
    "time_same": ("time_s,speed_kmh\n0,0\n1,3\n1,0\n", 4, "does not increase"),
    "non_uniform": ("time_s,speed_kmh\n0,0\n1,3\n2,4\n4,0\n", 5, "non-uniform time step"),
    "too_few": ("time_s,speed_kmh\n0,0\n1,3\n", 1, "at least 3"),
    "too_fast": ("time_s,speed_kmh\n0,0\n1,501\n2,0\n", 3, "above 500 km/h"),
    "too_fast_mph": ("time_s,speed_mph\n0,0\n1,320\n2,0\n", 3, "above 500 km/h"),
    "short_row": ("time_s,speed_kmh\n0,0\n1\n2,0\n", 3, "expected 2 values"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_file_one_line_with_file_line_and_fault(case, tmp_path, cli):
    text, line, fault = BAD_FILES[case]
    path = tmp_path / f"{case}.csv"
    path.write_text(text)
    with pytest.raises(CycleFileError) as info:
        load_cycle(path)
    message = str(info.value)
    assert message.startswith(f"{path}:{line}: " if line else f"{path}: ")
    assert fault in message
    # the command line: one line on stderr, exit code 2, no traceback
    result = cli("measures", path)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert str(path) in result.stderr and fault in result.stderr


def test_unknown_name_lists_builtins():
    with pytest.raises(InputError, match="not a built-in cycle.*nedc_1220"):
        load_cycle("no_such_cycle")


def test_cycle_rejects_bad_arrays():
    with pytest.raises(InputError):
        Cycle("x", np.array([0.0, -1.0, 0.0]), 1.0)
    with pytest.raises(InputError):
        Cycle("x", np.array([0.0, 1.0]), 1.0)
    with pytest.raises(InputError):
        Cycle("x", np.array([0.0, 1.0, 0.0]), 0.0)


def test_save_is_atomic_and_keeps_old_file_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "keep.csv"
    path.write_text("good\n")
    cycle = load_cycle("ece15")

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr("dynotools.cycle.format_cycle_csv", broken)
    with pytest.raises(RuntimeError):
        save_cycle(cycle, path)
    assert path.read_text() == "good\n"
    assert list(tmp_path.iterdir()) == [path]


def test_format_has_no_negative_zero():
    text = format_cycle_csv(Cycle("z", np.array([0.0, 1e-12, 0.0]), 1.0))
    assert "-0" not in text
