"""Sweeps: measures, transformations and FMU checks over every cycle x vehicle pair.

One code path for every executor: items are submitted through the ``concurrent.futures.Executor``
interface, which a local ``ProcessPoolExecutor`` and a Dask ``distributed.Client.get_executor()``
both provide. An item that fails is a row with its error; it never stops the sweep. A worker (process,
or thread of a Dask worker) keeps one FMU instance and resets it between pairs
(:func:`dynotools.fmu.runtime.warm_instances`); local workers run BLAS on one thread
(:mod:`dynotools.pipelines.workers`).
"""

from __future__ import annotations

import concurrent.futures
import csv
import io
import json
import re
import time
from dataclasses import dataclass
from pathlib import Path

from ..fileio import atomic_write
from ..fmu import COMMUNICATION_STEP_S

#: most cycle x vehicle pairs of one sweep (each one is a future in memory and a folder on disk)
MAX_PAIRS = 10_000

#: columns of the results table, in order (SI units; the table is the same whatever the executor)
TABLE_COLUMNS = [
    "cycle", "vehicle", "status", "error",
    "alpha", "beta", "gamma", "mtf_n", "p_avg_w", "p_max_w", "e_recup_j", "distance_m",
    "transform_status", "transformed_alpha", "transformed_beta", "transformed_gamma", "max_deviation_pct",
    "transformed_distance_m",
    "feasible", "rmsse_kmh", "iwr_pct", "er_pct", "dr_pct",
]


@dataclass(frozen=True)
class SweepItem:
    """One cycle x vehicle pair and what to do with it."""

    cycle: str
    vehicle: str
    like: str | None
    simulate: bool
    out_dir: str
    step_s: float = COMMUNICATION_STEP_S
    #: how lab files among the cycles are read (a :class:`dynotools.labfiles.LabColumns`; None: by their header)
    lab_columns: object = None
    #: the transformation also bounds force and power by the vehicle's limits (``transform(drivable=True)``)
    drivable: bool = False


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(text).stem if ("/" in text or text.endswith(".csv")
                                                                 or text.endswith(".toml")) else text)


def item_dir(item: SweepItem) -> Path:
    """Folder of one pair's outputs: ``OUT/<cycle>__<vehicle>``."""
    return Path(item.out_dir) / f"{_slug(item.cycle)}__{_slug(item.vehicle)}"


def run_item(item: SweepItem) -> dict:
    """Measures (and with ``like`` a transformation, with ``simulate`` an FMU check) of one pair.

    Runs in a worker process. Returns one table row (see :data:`TABLE_COLUMNS`) and writes the
    pair's outputs (``measures.json``, ``transformed.csv`` + ``transform.json``, ``driven.csv`` +
    ``check.json``) into :func:`item_dir`. Any exception becomes ``status = "error"``.
    """
    from ..labfiles import reading

    with reading(item.lab_columns):   # the lab files are read in the worker as the caller reads them
        return _run_item(item)


def _run_item(item: SweepItem) -> dict:
    from ..cycle import load_cycle, save_cycle
    from ..errors import DynotoolsError
    from ..measures import compute_measures
    from ..vehicle import load_vehicle

    row = {key: "" for key in TABLE_COLUMNS}
    row.update(cycle=item.cycle, vehicle=item.vehicle, status="ok")
    folder = item_dir(item)
    started = time.perf_counter()
    stage = "measures"
    try:
        cycle = load_cycle(item.cycle)
        vehicle = load_vehicle(item.vehicle)
        measures = compute_measures(cycle, vehicle)
        folder.mkdir(parents=True, exist_ok=True)
        _write_json(folder / "measures.json", measures.to_dict())
        for key in ("alpha", "beta", "gamma", "mtf_n", "p_avg_w", "p_max_w", "e_recup_j", "distance_m"):
            row[key] = getattr(measures, key)
        checked = cycle
        if item.like:
            stage = "transform"
            from ..transform import transform

            result = transform(cycle, vehicle, like=item.like, drivable=item.drivable)
            save_cycle(result.cycle, folder / "transformed.csv")
            _write_json(folder / "transform.json", result.report)
            achieved = compute_measures(result.cycle, vehicle)
            row.update(transform_status="ok", transformed_alpha=achieved.alpha, transformed_beta=achieved.beta,
                       transformed_gamma=achieved.gamma, transformed_distance_m=achieved.distance_m,
                       max_deviation_pct=_max_deviation_pct(result.report))
            checked = result.cycle
        if item.simulate:
            stage = "simulate"
            from ..fmu.runtime import warm_instances
            from ..fmu.simulate import assess_simulation, simulate_cycle

            with warm_instances():  # this worker's FMU instance, reset for each pair
                sim = simulate_cycle(checked, vehicle, step_s=item.step_s)
            report = assess_simulation(sim, vehicle)
            save_cycle(sim.driven, folder / "driven.csv")
            _write_json(folder / "check.json", report)
            j2951 = report["j2951"]
            row.update(feasible=bool(report["verdict"]["feasible"]), rmsse_kmh=j2951["rmsse_kmh"],
                       iwr_pct=j2951["iwr_pct"], er_pct=j2951["er_pct"], dr_pct=j2951["dr_pct"])
    except DynotoolsError as err:
        row.update(status="error", error=f"{stage}: {err}")
        if stage == "transform":
            row["transform_status"] = "failed"
    except Exception as err:  # a bug in one item must not stop the sweep; the table says what happened
        row.update(status="error", error=f"{stage}: {type(err).__name__}: {err}")
    row["_seconds"] = time.perf_counter() - started
    return row


def _max_deviation_pct(report: dict) -> float:
    deviations = report.get("deviations_pct") or {}
    values = [abs(v) for v in deviations.values() if isinstance(v, (int, float))]
    return max(values) if values else 0.0


def _write_json(path: Path, obj) -> None:
    with atomic_write(path) as handle:
        json.dump(obj, handle, indent=2, default=float)


def sweep_items(cycles, vehicles, like=None, simulate=False, out_dir="sweep", step_s=COMMUNICATION_STEP_S,
                drivable=False) -> list[SweepItem]:
    """Every cycle x vehicle pair, cycles outermost, in the order given (at most :data:`MAX_PAIRS`)."""
    from ..errors import InputError

    from ..fmu.simulate import simulation_steps

    if simulate:
        simulation_steps(0.0, step_s)  # the step itself; its count per cycle is checked where each one runs
    cycles, vehicles = list(cycles), list(vehicles)
    if not cycles or not vehicles:
        raise InputError("a sweep needs at least one cycle and one vehicle")
    if len(cycles) * len(vehicles) > MAX_PAIRS:
        raise InputError(f"{len(cycles)} cycles x {len(vehicles)} vehicles = {len(cycles) * len(vehicles)} pairs "
                         f"(at most {MAX_PAIRS} in one sweep)")
    from ..labfiles import active_columns

    columns = active_columns()   # the workers read the lab files the way the caller does
    return [SweepItem(str(c), str(v), like, simulate, str(out_dir), step_s, columns, drivable)
            for c in cycles for v in vehicles]


def run_sweep(items, executor: concurrent.futures.Executor, progress=None) -> list[dict]:
    """Run ``items`` on ``executor`` (any ``concurrent.futures.Executor``); rows in item order.

    ``progress(done, total, row)`` is called as each item finishes. A worker that dies (or an item
    that cannot be sent) gives an error row, not an exception.
    """
    items = list(items)
    futures = {executor.submit(run_item, item): k for k, item in enumerate(items)}
    rows: list[dict | None] = [None] * len(items)
    done = 0
    for future in concurrent.futures.as_completed(futures):
        k = futures[future]
        try:
            row = future.result()
        except Exception as err:  # the worker itself failed (killed, unpicklable, lost)
            row = {key: "" for key in TABLE_COLUMNS}
            row.update(cycle=items[k].cycle, vehicle=items[k].vehicle, status="error",
                       error=f"worker: {type(err).__name__}: {err}")
        rows[k] = row
        done += 1
        if progress is not None:
            progress(done, len(items), row)
    return rows


def format_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.10g}"
    return str(value)


def table_csv(rows) -> str:
    """The results table as CSV text (columns :data:`TABLE_COLUMNS`)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(TABLE_COLUMNS)
    for row in rows:
        writer.writerow([format_value(row.get(key, "")) for key in TABLE_COLUMNS])
    return out.getvalue()


def write_table(rows, path) -> None:
    with atomic_write(path) as handle:
        handle.write(table_csv(rows))
