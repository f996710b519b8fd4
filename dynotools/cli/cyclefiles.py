"""The options every command that reads a cycle shares: where time and speed are in a lab file.

``@cycle_file_options`` adds ``--time-column``, ``--speed-column``, ``--speed-channel`` and ``--sheet`` to a
command and reads every cycle the command loads (its CYCLE, ``--like``, ``--from``, ...) with them
(:func:`dynotools.labfiles.reading`); notes on how a file was read (a resampled time base) go to stderr.
"""

from __future__ import annotations

import functools

import click

CYCLE_FILES_HELP = ("A cycle may also be a lab CSV (';' or tab separated, decimal commas, a header with units "
                    "such as 'Time [s];Speed [km/h];gear'), an MDF4 file (.mf4) or an Excel workbook (.xlsx).")


def note_on_stderr(text: str) -> None:
    """Show a note on how a file was read, on stderr (stdout stays the command's output)."""
    click.echo(f"note: {text}", err=True)


def lab_columns(time_column=None, speed_column=None, speed_channel=None, sheet=None):
    """The :class:`~dynotools.labfiles.LabColumns` of the options."""
    from ..labfiles import LabColumns

    return LabColumns(time_column=time_column or None, speed_column=speed_column or None,
                      speed_channel=speed_channel or None, sheet=sheet or None)


def cycle_file_options(func):
    """Add the lab-file options; the command body runs with them active for every cycle it loads."""

    @functools.wraps(func)
    def wrapper(*args, time_column, speed_column, speed_channel, sheet, **kwargs):
        from ..labfiles import reading

        with reading(lab_columns(time_column, speed_column, speed_channel, sheet), note=note_on_stderr):
            return func(*args, **kwargs)

    options = [
        click.option("--time-column", "time_column", default=None, metavar="NAME",
                     help="Lab CSV or sheet: the time column (header text, with or without its unit; "
                          "default: a column named time/t, else the first with a time unit; seconds unless "
                          "the header names ms or min)."),
        click.option("--speed-column", "speed_column", default=None, metavar="NAME",
                     help="Lab CSV or sheet: the speed column (default: the only column whose header names "
                          "a speed unit: km/h, kph, mph, m/s)."),
        click.option("--speed-channel", "speed_channel", default=None, metavar="NAME",
                     help="MDF4 cycle: the speed channel (default: the only channel in a speed unit); its "
                          "group's time base is resampled onto a uniform step if it is not uniform (a note "
                          "says so)."),
        click.option("--sheet", "sheet", default=None, metavar="NAME",
                     help="Excel cycle: the sheet (default: the first)."),
    ]
    for option in reversed(options):
        wrapper = option(wrapper)
    return wrapper
