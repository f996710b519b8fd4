"""The ``dynotools`` click group and the helpers every command shares.

Commands live in the sibling modules (one per area) and attach themselves to :data:`main` when
imported. The group imports a command's module only when that command runs (:data:`COMMANDS` says
which module holds which command, and its one-line help for ``dynotools --help``), so a command
pays only for the libraries it uses: ``dynotools measures`` imports neither casadi, fmpy,
matplotlib nor python-can.
A :class:`~dynotools.errors.DynotoolsError` becomes one line on stderr and its exit code.
"""

from __future__ import annotations

import importlib
import json
import sys

import click

from .. import __version__
from ..errors import ArgumentError, DynotoolsError
from ..pipelines.workers import pin_blas_threads


def one_line(text) -> str:
    """``text`` on one line: line breaks (a file name may hold one) become spaces."""
    return " ".join(str(text).split("\n")).replace("\r", " ")


class OneLineUsageError(click.ClickException):
    """A click usage error (missing or invalid option, unknown command) shown as the one line
    ``dynotools: error: MESSAGE`` (the message names the option) with exit code 2, like every bad input."""

    exit_code = 2

    def show(self, file=None) -> None:
        click.echo(f"dynotools: error: {one_line(self.format_message())}", err=True, file=file)


def _usage_errors_in_one_line(run):
    """Call ``run()``; a click UsageError (BadParameter, MissingParameter, NoSuchOption, ...) or FileError
    becomes a :class:`OneLineUsageError` that names the command. Bare `dynotools` keeps its help text."""
    try:
        return run()
    except click.exceptions.NoArgsIsHelpError:
        raise
    except (click.UsageError, click.FileError) as err:
        names, ctx = [], getattr(err, "ctx", None)
        while ctx is not None and ctx.parent is not None:  # the subcommands, not the program's name
            names.insert(0, ctx.info_name)
            ctx = ctx.parent
        prefix = f"{' '.join(names)}: " if names else ""
        raise OneLineUsageError(prefix + err.format_message()) from None


#: top-level command -> (module that defines it, the first paragraph of its help for ``dynotools --help``).
#: A module is imported when one of its commands runs; tests/test_startup.py checks this table against
#: the commands themselves.
COMMANDS = {
    "compare": ("dynotools.cli.runs",
                "Compare a replay's MCAP LOG with its target cycle, or rate a RECORDING with --target."),
    "cycles": ("dynotools.cli.cycles",
               "List the built-in cycles: samples, duration, distance, max and mean speed, source."),
    "demo": ("dynotools.cli.dyno", "The whole chain, with no hardware."),
    "driver-aid": ("dynotools.cli.driveraid", "The driver's-aid page without a dyno."),
    "dyno-sim": ("dynotools.cli.dyno", "A simulated chassis dyno on the CAN bus."),
    "export": ("dynotools.cli.runs",
               "Export a replay's MCAP LOG to another format, picked by the output's suffix."),
    "fmu": ("dynotools.cli.fmu",
            "Build and inspect FMUs (the driver+vehicle FMU and any FMI 2.0 or 3.0 Co-Simulation FMU)."),
    "generate": ("dynotools.cli.generate", "Generate driving cycles from recorded drives with a Markov chain "
                                           "(Nyberg, Frisk, Nielsen, IFAC World Congress 2014)."),
    "measures": ("dynotools.cli.cycles",
                 "The characterizing measures of each CYCLE for a vehicle (Nyberg et al., IEEE TVT 2017)."),
    "procedure": ("dynotools.cli.procedures", "Test procedures: cycles, phases of cycles and soaks in the order a "
                                              "lab drives them (`replay PROCEDURE` runs one). Shipped: ftp75_lab "
                                              "(40 CFR 86.137), wltp_class3b (UN GTR No. 15, Annex 6)."),
    "replay": ("dynotools.cli.dyno", "Replay CYCLE, or the steps of a PROCEDURE, to a dyno over CAN."),
    "resample": ("dynotools.cli.cycles", "Interpolate CYCLE (any step, uniform or not) linearly onto a uniform "
                                         "step of --step-s seconds."),
    "roadload": ("dynotools.cli.roadload", "Road load from coastdowns (GTR 15 Annex 4, SAE J2263) and the dyno "
                                           "setting that reproduces it."),
    "show": ("dynotools.cli.cycles",
             "Plot CYCLE's speed trace with its traction regions shaded (like Fig. 2 of Nyberg et al.)."),
    "simulate": ("dynotools.cli.fmu",
                 "Drive CYCLE with a driver+vehicle FMU in closed loop and report the drive quality."),
    "sweep": ("dynotools.cli.sweep",
              "Measures, transformations (--like) and FMU checks (--simulate) over every cycle x vehicle pair."),
    "transform": ("dynotools.cli.transform",
                  "Transform CYCLE into an equivalent cycle (Nyberg, Frisk, Nielsen, IEEE TVT 2017)."),
    "variants": ("dynotools.cli.variants", "N different cycles, each equivalent to CYCLE for the vehicle."),
    "wltc": ("dynotools.cli.procedures", "The WLTC the vehicle must drive (UN GTR No. 15, Amendment 5, Annex 1)."),
}


def load_all_commands() -> None:
    """Import every command module (each attaches its commands to :data:`main`)."""
    for module, _help in COMMANDS.values():
        importlib.import_module(module)


#: the options that give a library function's argument (:class:`~dynotools.errors.ArgumentError`), by the
#: name of the command's parameter; the first one the failing command has is named in front of the message
ARGUMENT_OPTIONS = {
    "parameters": ("params",),
    "variable_map": ("variable_map",),
    "resample_dt_s": ("resample_s", "step_s"),
    "live_port": ("live_port",),
}


def _command_params(command) -> list:
    """The parameters of ``command`` and, for a group, of its subcommands."""
    params = list(command.params)
    for sub in getattr(command, "commands", {}).values():
        params += _command_params(sub)
    return params


def message_with_option(err: ArgumentError, command) -> str:
    """``--OPTION [KEY]: detail`` when ``command`` has an option for the argument ``err`` is about."""
    by_name = {p.name: p for p in _command_params(command) if isinstance(p, click.Option)} if command else {}
    for name in ARGUMENT_OPTIONS.get(err.argument, ()):
        if name in by_name:
            option = max(by_name[name].opts, key=len)
            return f"{option} {err.key}: {err.detail}" if err.key else f"{option}: {err.detail}"
    return str(err)


class DynotoolsGroup(click.Group):
    """A click group that turns user errors into one line and a documented exit code, and imports a
    command's module only when the command is looked up (``lazy_commands``: name -> (module, help)).

    Errors from the package (:class:`~dynotools.errors.DynotoolsError`) and click's usage errors alike:
    ``dynotools: error: ...`` on stderr, one line, no traceback. ``--help`` lists the lazy commands
    with their help from the table, without importing them.
    """

    def __init__(self, *args, lazy_commands=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy_commands = dict(lazy_commands or {})

    def list_commands(self, ctx):
        return sorted({*self.commands, *self.lazy_commands})

    def get_command(self, ctx, cmd_name):
        if cmd_name not in self.commands:
            if cmd_name in self.lazy_commands:
                importlib.import_module(self.lazy_commands[cmd_name][0])  # attaches its commands to this group
            else:  # not in the table (or a typo): every module, so that no command is out of reach
                load_all_commands()
        return self.commands.get(cmd_name)

    def format_commands(self, ctx, formatter) -> None:
        """click's command list, with a stand-in that carries the table's help for a command not imported."""
        stand_ins = {name: click.Command(name, help=text) for name, (_module, text) in self.lazy_commands.items()
                     if name not in self.commands}
        click.Group(self.name, commands={**stand_ins, **self.commands}).format_commands(ctx, formatter)

    def main(self, *args, **kwargs):
        """Run the command line: BLAS on one thread (:func:`dynotools.pipelines.workers.pin_blas_threads`,
        before a command imports numpy; its extra threads only spin on this package's small problems)."""
        pin_blas_threads()
        return super().main(*args, **kwargs)

    def make_context(self, info_name, args, parent=None, **extra):
        return _usage_errors_in_one_line(lambda: super(DynotoolsGroup, self).make_context(
            info_name, args, parent=parent, **extra))

    def invoke(self, ctx):
        try:
            return _usage_errors_in_one_line(lambda: super(DynotoolsGroup, self).invoke(ctx))
        except DynotoolsError as err:
            text = str(err)
            if isinstance(err, ArgumentError):
                text = message_with_option(err, self.commands.get(ctx.invoked_subcommand or ""))
            click.echo(f"dynotools: error: {one_line(text)}", err=True)
            sys.exit(err.exit_code)
        except OSError as err:
            if err.filename is None:  # not about a file: a bug or the system, keep the traceback
                raise
            # a file the user named or the system refused (permissions, disk full): one line
            click.echo(f"dynotools: error: {one_line(err.filename)}: {err.strerror or err}", err=True)
            sys.exit(2)


@click.group(cls=DynotoolsGroup, lazy_commands=COMMANDS, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="dynotools")
def main():
    """Driving cycles on a chassis dynamometer.

    Measures of Nyberg, Frisk and Nielsen (IEEE TVT 2017), equivalent-cycle transformation,
    driver+vehicle FMU feasibility checks, CAN setpoint replay to a dyno, MCAP logs for Foxglove.

    A CYCLE argument is a built-in name (see `dynotools cycles`) or a file: a CSV (time_s,speed_kmh, a
    lab's export with other separators, units or columns, or distance_m,speed_kmh), an MDF4 or an .xlsx;
    a VEHICLE is a TOML path or a built-in name (`paper`, ...). Speeds are km/h at the command line and
    in files, SI inside.
    """


def vehicle_option(default: str = "paper"):
    """The shared --vehicle option."""
    return click.option("--vehicle", "-V", "vehicle_spec", default=default, show_default=True,
                        metavar="NAME|FILE", help="Vehicle: built-in name or TOML file.")


def json_option():
    return click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON on stdout.")


def echo_json(obj) -> None:
    """Print ``obj`` as JSON (NaN/inf become null)."""
    click.echo(json.dumps(_finite(obj), indent=2))


def echo_report(report, format_text, as_json, written=()) -> None:
    """The report as JSON, or as text (``format_text(report)``) and a line per file written: ``written``
    holds (label, path) pairs, a None path is left out."""
    if as_json:
        echo_json(report)
        return
    click.echo(format_text(report))
    for label, path in written:
        if path:
            click.echo(f"{label}: {path}")


def _finite(obj):
    if isinstance(obj, float):
        return obj if obj == obj and obj not in (float("inf"), float("-inf")) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def format_table(header, rows, align=None) -> str:
    """A plain text table; ``align`` is a string of 'l'/'r' per column (default: first left)."""
    cells = [list(map(str, header))] + [[str(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    align = align or ("l" + "r" * (len(header) - 1))
    lines = []
    for j, row in enumerate(cells):
        parts = [c.ljust(w) if a == "l" else c.rjust(w) for c, w, a in zip(row, widths, align)]
        lines.append("  ".join(parts).rstrip())
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


class ProgressBar:
    """A one-line progress bar on stderr (redrawn in place on a terminal, a line per step otherwise).

    ``update(done, text)``; ``close()`` ends the line. Quiet bars print nothing.
    """

    def __init__(self, total: int, label: str = "", quiet: bool = False, width: int = 28):
        self.total, self.label, self.quiet, self.width = max(int(total), 1), label, quiet, width
        self.tty = sys.stderr.isatty()
        self.started = __import__("time").perf_counter()

    def update(self, done: int, text: str = "") -> None:
        if self.quiet:
            return
        frac = min(max(done / self.total, 0.0), 1.0)
        filled = int(round(frac * self.width))
        elapsed = __import__("time").perf_counter() - self.started
        line = (f"{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {done}/{self.total} "
                f"{elapsed:5.1f} s {text}")
        if self.tty:
            click.echo("\r" + line[:160].ljust(100), nl=False, err=True)
        else:
            click.echo(line, err=True)

    def close(self) -> None:
        if not self.quiet and self.tty:
            click.echo("", err=True)


