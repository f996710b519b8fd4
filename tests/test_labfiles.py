"""Cycles from the files labs have: lab CSV (';', decimal commas, BOM, units in the header, other
columns), MDF4 written by asammdf and Excel workbooks written by openpyxl, read back by the real readers
through ``load_cycle`` and the command line."""

import json

import numpy as np
import pytest

from cli_runner import run_cli
from dynotools.cycle import MPH_TO_MPS, load_cycle
from dynotools.errors import InputError
from dynotools.labfiles import LabColumns, is_strict_csv, reading


@pytest.fixture(scope="module")
def ece15():
    return load_cycle("ece15")


def lab_csv_text(cycle, header="Time [s];Speed [km/h];gear", scale=1.0, bom=True, units_row=None):
    """A lab export of ``cycle``: ';' separated, decimal commas, a gear column."""
    lines = [header] + ([units_row] if units_row else [])
    for k, (t, v) in enumerate(zip(cycle.time_s, cycle.speed_kmh * scale)):
        lines.append(f"{t:g};{v:.6f};{1 + k % 5}".replace(".", ","))
    return ("\ufeff" if bom else "") + "\n".join(lines) + "\n"


def test_lab_csv_with_bom_semicolons_decimal_commas_and_a_gear_column(tmp_path, ece15):
    path = tmp_path / "export.csv"
    path.write_text(lab_csv_text(ece15), encoding="utf-8")
    cycle = load_cycle(path)
    assert cycle.dt_s == ece15.dt_s and cycle.n == ece15.n
    np.testing.assert_allclose(cycle.speed_mps, ece15.speed_mps, atol=1e-9)
    assert cycle.meta["read_from"] == "'Time [s]' and 'Speed [km/h]'"


@pytest.mark.parametrize("header,scale", [("t (s);v (mph);gear", 1 / 1.609344), ("time_s;speed_kph;gear", 1.0),
                                          ("Zeit [s];Geschwindigkeit [m/s];Gang", 1 / 3.6)])
def test_speed_units_from_the_header(tmp_path, ece15, header, scale):
    path = tmp_path / "units.csv"
    path.write_text(lab_csv_text(ece15, header=header, scale=scale), encoding="utf-8")
    np.testing.assert_allclose(load_cycle(path).speed_mps, ece15.speed_mps, atol=1e-6)


def test_units_row_and_columns_named_by_option(tmp_path, ece15):
    lines = ["t_rel;v_target;v_actual;gear", "ms;mph;mph;-"]
    for t, v in zip(ece15.time_s, ece15.speed_mps / MPH_TO_MPS):
        lines.append(f"{t * 1000:g};{v:.6f};{v + 1:.6f};3".replace(".", ","))
    path = tmp_path / "two_speeds.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(InputError, match="several speed columns .*'v_target', 'v_actual'"):
        load_cycle(path)
    cycle = load_cycle(path, columns=LabColumns(time_column="t_rel", speed_column="v_target"))
    np.testing.assert_allclose(cycle.speed_mps, ece15.speed_mps, atol=1e-6)
    assert cycle.dt_s == pytest.approx(1.0)


def test_strict_csv_keeps_its_reader():
    from dynotools.resources import cycles_dir

    for path in sorted(cycles_dir().glob("*.csv")):
        assert is_strict_csv(path.read_text(encoding="utf-8")), path
    assert not is_strict_csv("time_s;speed_kmh\n0;0\n")
    assert not is_strict_csv("time_s,speed_kmh\n0,0\n", LabColumns(speed_column="speed_kmh"))


@pytest.mark.parametrize("text,where,fault", [
    ("Time [s];Speed [km/h]\n0;0\n1;2,5\n2;abc\n3;0\n", ":4:", "Speed [km/h]: 'abc' is not a number"),
    ("Time [s];Speed\n0;0\n1;2\n2;0\n", ":1:", "speed column 'Speed': names no unit"),
    ("Time [s];Speed [furlong/h]\n0;0\n1;2\n2;0\n", ":1:", "unit 'furlong/h' is not a speed unit"),
    ("# export of bench 4\nTime [s];Drehzahl [1/min]\n0;0\n1;2\n2;0\n", ":2:", "no speed column: none names"),
    ("Time [s];Speed [km/h]\n0;0\n1;-2\n2;0\n", ":3:", "negative speed -2 km/h"),
    ("Time [s];Speed [km/h]\n0;0\n2;2\n1;0\n", ":4:", "time 1 s does not increase"),
    ("Speed [km/h];gear\n0;0\n2;2\n1;0\n", ":1:", "no time column"),
])
def test_bad_lab_csv_is_one_line_naming_file_and_line(tmp_path, text, where, fault):
    path = tmp_path / "bad.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputError) as err:
        load_cycle(path)
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{path}{where}") and fault in message


# ------------------------------------------------------------------------------------------ MDF4

def write_mf4(path, signals):
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    for group in signals:
        mdf.append([Signal(v, t, name=name, unit=unit) for name, unit, t, v in group])
    mdf.save(path, overwrite=True)
    mdf.close()


def test_mf4_uniform_channel_is_the_cycle(tmp_path, ece15):
    path = tmp_path / "cycle.mf4"
    t = ece15.time_s
    write_mf4(path, [[("VehicleSpeed", "km/h", t, ece15.speed_kmh), ("Gear", "", t, np.ones(t.size))]])
    cycle = load_cycle(path)
    np.testing.assert_allclose(cycle.speed_mps, ece15.speed_mps, atol=1e-12)
    assert cycle.dt_s == pytest.approx(1.0) and cycle.meta["notes"] == []


def test_mf4_logger_time_base_is_resampled_with_a_note(tmp_path, ece15):
    path = tmp_path / "logger.mf4"
    t = np.arange(0.0, ece15.duration_s, 0.1)
    t = t + np.random.default_rng(7).uniform(-0.003, 0.003, t.size)
    v = np.interp(t, ece15.time_s, ece15.speed_kmh)
    write_mf4(path, [[("v_set", "km/h", t, v)], [("v_roll", "mph", t, v / 1.609344)]])
    with pytest.raises(InputError, match="several speed channels \\(v_set, v_roll\\)"):
        load_cycle(path)
    notes = []
    with reading(LabColumns(speed_channel="v_roll"), note=notes.append):
        cycle = load_cycle(path)
    assert cycle.dt_s == pytest.approx(0.1)
    assert len(notes) == 1 and "resampled linearly onto a uniform 0.1 s step" in notes[0] and "'v_roll'" in notes[0]
    np.testing.assert_allclose(cycle.speed_mps, np.interp(cycle.time_s, t, v / 3.6), atol=1e-9)
    with pytest.raises(InputError, match="no channel 'v_dyno' \\(speed channels: v_set, v_roll\\)"):
        load_cycle(path, columns=LabColumns(speed_channel="v_dyno"))


def test_mf4_that_is_not_mdf(tmp_path):
    path = tmp_path / "garbage.mf4"
    path.write_bytes(b"MDF     not really" + bytes(200))
    with pytest.raises(InputError, match=f"^{path}: not a readable MDF file"):
        load_cycle(path)


# ------------------------------------------------------------------------------------------ xlsx

def write_xlsx(path, sheets):
    import openpyxl

    book = openpyxl.Workbook()
    book.remove(book.active)
    for name, rows in sheets.items():
        sheet = book.create_sheet(name)
        for row in rows:
            sheet.append(row)
    book.save(path)


def test_xlsx_first_sheet_and_named_sheet(tmp_path, ece15):
    rows = [["Time", "Speed", "Gear"], ["s", "km/h", ""]] + [[float(t), float(v), 2] for t, v in
                                                           zip(ece15.time_s, ece15.speed_kmh)]
    path = tmp_path / "cycle.xlsx"
    write_xlsx(path, {"Cycle": rows, "Notes": [["written by the test bench"]]})
    np.testing.assert_allclose(load_cycle(path).speed_mps, ece15.speed_mps, atol=1e-12)
    path2 = tmp_path / "notes_first.xlsx"
    write_xlsx(path2, {"Notes": [["written by the test bench"]], "Cycle": rows})
    with pytest.raises(InputError, match="sheet 'Notes': no data rows"):
        load_cycle(path2)
    np.testing.assert_allclose(load_cycle(path2, columns=LabColumns(sheet="Cycle")).speed_mps, ece15.speed_mps)
    with pytest.raises(InputError, match="no sheet 'Drive' \\(sheets: 'Notes', 'Cycle'\\)"):
        load_cycle(path2, columns=LabColumns(sheet="Drive"))


def test_xlsx_bad_cell_names_sheet_and_row(tmp_path):
    path = tmp_path / "bad.xlsx"
    write_xlsx(path, {"Run": [["Time [s]", "Speed [km/h]"], [0, 0], [1, 5], [2, "fast"], [3, 0]]})
    with pytest.raises(InputError, match=f"^{path}: sheet 'Run' row 4: Speed \\[km/h\\]: 'fast' is not a number$"):
        load_cycle(path)
    (tmp_path / "zip.xlsx").write_bytes(b"not a zip archive")
    with pytest.raises(InputError, match="not a readable Excel workbook"):
        load_cycle(tmp_path / "zip.xlsx")


# ------------------------------------------------------------------------------------------ command line

#: the commands that take a cycle (a CYCLE argument, --like, --from or --cycles)
CYCLE_COMMANDS = ("measures", "show", "resample", "simulate", "transform", "variants", "sweep", "generate",
                  "replay", "demo", "driver-aid", "compare")


def test_every_command_that_takes_a_cycle_has_the_lab_options():
    from dynotools.cli import main

    for name in CYCLE_COMMANDS:
        options = {o for p in main.get_command(None, name).params for o in p.opts}
        assert {"--time-column", "--speed-column", "--speed-channel", "--sheet"} <= options, name


def test_cli_measures_of_a_lab_csv_and_an_mdf_with_a_note(tmp_path, ece15):
    csv_path = tmp_path / "lab.csv"
    csv_path.write_text(lab_csv_text(ece15, header="t [s];v_soll [km/h];v_ist [km/h]"), encoding="utf-8")
    result = run_cli("measures", csv_path, "--speed-column", "v_soll", "--json")
    assert result.returncode == 0, result.stderr
    from dynotools.measures import compute_measures
    from dynotools.vehicle import load_vehicle

    alpha = compute_measures(ece15, load_vehicle("paper")).alpha
    assert json.loads(result.stdout)[0]["alpha"] == pytest.approx(alpha, rel=1e-6)
    mf4 = tmp_path / "jitter.mf4"
    t = np.sort(np.arange(0.0, 195.0, 0.5) + np.random.default_rng(3).uniform(-0.01, 0.01, 390))
    write_mf4(mf4, [[("speed", "km/h", t, np.interp(t, ece15.time_s, ece15.speed_kmh))]])
    result = run_cli("measures", mf4, "--json")
    assert result.returncode == 0, result.stderr
    assert "note: " in result.stderr and "onto a uniform 0.5 s step" in result.stderr
