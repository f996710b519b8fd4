"""``dynotools sweep``: every cycle x vehicle pair, on a local process pool or a Dask cluster."""

from __future__ import annotations

from pathlib import Path

import click

from ..cycle import load_cycle
from ..errors import InputError
from ..fileio import check_distinct_paths, make_output_dir
from ..fmu import COMMUNICATION_STEP_S
from ..pipelines.sweep import MAX_PAIRS, TABLE_COLUMNS, run_sweep, sweep_items, write_table
from ..pipelines.workers import check_workers, dask_executor, local_executor, usable_cpus
from ..vehicle import load_vehicle
from .fmu import check_step_option
from .app import ProgressBar, echo_json, format_table, main
from .cyclefiles import cycle_file_options


def _workers_option(workers) -> int:
    """--workers, default the usable CPUs; refused above :func:`dynotools.pipelines.workers.max_workers`."""
    if workers is None:
        return usable_cpus()
    try:
        return check_workers(workers)
    except InputError as err:
        raise InputError(f"--workers: {err}") from None


def _split(values):
    out = []
    for value in values:
        out.extend(v.strip() for v in value.split(",") if v.strip())
    return out


@main.command("sweep")
@cycle_file_options
@click.option("--cycles", "cycles", multiple=True, required=True, metavar="CYCLE[,CYCLE...]",
              help="Cycles (names or CSV paths), separated by commas or the option repeated.")
@click.option("--vehicles", "vehicles", multiple=True, required=True, metavar="VEHICLE[,VEHICLE...]",
              help="Vehicles (names or TOML paths), separated by commas or the option repeated.")
@click.option("--like", "like", default=None, metavar="CYCLE",
              help="Also transform each cycle to be equivalent to this one (alpha, beta, gamma) for each vehicle.")
@click.option("--drivable", is_flag=True,
              help="With --like: bound the transformed cycle's wheel force, power and brake force by each vehicle's "
                   "limits (as `transform --drivable`), so that --simulate can drive it.")
@click.option("--simulate", is_flag=True,
              help="Also run the FMU feasibility check (on the transformed cycle with --like, else the original).")
@click.option("--step-s", type=float, default=COMMUNICATION_STEP_S, show_default=True,
              help="FMU communication step, s.")
@click.option("--workers", type=int, default=None, metavar="N",
              help="Local worker processes (default: the number of CPUs; at most 4 per CPU, more is refused). "
                   "Workers die with the sweep.")
@click.option("--dask-scheduler", "dask_address", default=None, metavar="ADDRESS",
              help="Run on a Dask distributed cluster (e.g. tcp://10.0.0.5:8786) instead of local processes.")
@click.option("-o", "--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder: results.csv plus one folder per pair.")
@click.option("--json", "as_json", is_flag=True, help="Print the rows as JSON on stdout.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def sweep_command(cycles, vehicles, like, drivable, simulate, step_s, workers, dask_address, out_dir, as_json, quiet):
    """Measures, transformations (--like) and FMU checks (--simulate) over every cycle x vehicle pair.

    Writes OUT/results.csv (one row per pair; a failed pair has status 'error' and its error, and does
    not stop the sweep) and each pair's outputs in OUT/<cycle>__<vehicle>/.
    """
    cycles, vehicles = _split(cycles), _split(vehicles)
    if not dask_address:
        workers = _workers_option(workers)
    if len(cycles) * len(vehicles) > MAX_PAIRS:  # before loading them all
        raise InputError(f"--cycles x --vehicles: {len(cycles)} x {len(vehicles)} = {len(cycles) * len(vehicles)} "
                         f"pairs (at most {MAX_PAIRS} in one sweep)")
    _check_inputs(cycles, vehicles, like, drivable, step_s, out_dir)
    items = sweep_items(cycles, vehicles, like=like, simulate=simulate, out_dir=out_dir.resolve(), step_s=step_s,
                        drivable=drivable)
    bar = ProgressBar(len(items), "sweep", quiet=quiet)

    def progress(done, total, row):
        bar.update(done, f"{row['cycle']} x {row['vehicle']}: {row['status']}")

    rows = _run_pairs(items, workers, dask_address, out_dir, progress, bar)
    write_table(rows, out_dir / "results.csv")
    failed = sum(1 for r in rows if r["status"] != "ok")
    if as_json:
        echo_json([{k: r.get(k) for k in TABLE_COLUMNS} for r in rows])
    else:
        _echo_rows(rows, like, simulate)
        click.echo(f"wrote {out_dir / 'results.csv'} ({len(rows)} pairs, {failed} failed)")


def _check_inputs(cycles, vehicles, like, drivable, step_s, out_dir) -> None:
    """Refuse bad inputs before any work is sent out: every cycle, vehicle and --like loaded, the
    communication step checked against each cycle, the outputs apart from the inputs."""
    for spec in cycles:
        check_step_option(load_cycle(spec), step_s)
    for spec in vehicles:
        load_vehicle(spec)
    if like:
        load_cycle(like)
    check_distinct_paths(inputs=[("--cycles", c) for c in cycles] + [("--vehicles", v) for v in vehicles]
                         + [("--like", like)], outputs={"results.csv": out_dir / "results.csv"})
    if drivable and not like:
        raise InputError("--drivable: only with --like (it bounds the transformation)")


def _run_pairs(items, workers, dask_address, out_dir, progress, bar) -> list:
    """The rows of ``items`` run on a Dask cluster (``dask_address``) or a local pool of ``workers``;
    the pool is shut down however the sweep ends (the items not yet started dropped on an error)."""
    client = None
    if dask_address:
        executor, client = dask_executor(dask_address)
    else:
        executor = local_executor(workers)
    finished = False
    try:
        make_output_dir(out_dir)
        rows = run_sweep(items, executor, progress)
        finished = True
    finally:
        if client is None:  # a local pool: on an error or Ctrl-C, drop the items not yet started
            executor.shutdown(wait=True, cancel_futures=not finished)
        else:
            executor.shutdown(wait=True)
            client.close()
        bar.close()
    return rows


def _echo_rows(rows, like, simulate) -> None:
    """The rows as a text table (the transformation and FMU columns when asked for), failures on stderr."""
    header = ["cycle", "vehicle", "status", "alpha", "beta", "gamma", "P_avg kW"]
    if like:
        header += ["transform", "max dev %"]
    if simulate:
        header += ["feasible", "RMSSE km/h"]
    table = []
    for r in rows:
        line = [r["cycle"], r["vehicle"], r["status"], _f(r["alpha"], ".2f"), _f(r["beta"], ".4f"),
                _f(r["gamma"], ".4f"), _f(r["p_avg_w"], ".3f", 1e-3)]
        if like:
            line += [r["transform_status"], _f(r["max_deviation_pct"], ".1e")]
        if simulate:
            line += [r["feasible"], _f(r["rmsse_kmh"], ".3f")]
        table.append(line)
    click.echo(format_table(header, table, align="lll" + "r" * (len(header) - 3)))
    for r in rows:
        if r["status"] != "ok":
            click.echo(f"{r['cycle']} x {r['vehicle']}: {r['error']}", err=True)


def _f(value, spec, scale=1.0):
    if value == "" or value is None:
        return ""
    return format(value * scale, spec)
