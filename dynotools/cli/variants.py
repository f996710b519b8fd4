"""``dynotools variants``: a family of cycles equivalent to one cycle."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..cycle import format_cycle_csv, load_cycle
from ..errors import InputError
from ..fileio import atomic_write, check_distinct_paths, check_output_folder, staged_folder
from ..measures import compute_measures
from ..pipelines.workers import check_workers, local_executor
from ..pipelines.variants import is_family_file, make_variants
from ..vehicle import load_vehicle
from .app import ProgressBar, echo_json, format_table, main, vehicle_option
from .cyclefiles import cycle_file_options


#: most variants of one family: the pairwise distances grow with the square of the count
MAX_VARIANTS = 1000


@main.command("variants")
@cycle_file_options
@click.argument("cycle_spec", metavar="CYCLE")
@click.option("-n", "count", type=int, required=True, help="Number of variants (1 to 1000).")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Random seed, 0 .. 2^64-1 (same seed, same family).")
@vehicle_option()
@click.option("--amplitude", type=float, default=0.15, show_default=True,
              help="Size of the random speed gain per micro-trip before the transformation (fraction, 0.01 to 0.5).")
@click.option("--workers", type=int, default=1, show_default=True,
              help="Worker processes for the solves (at most 4 per CPU; they die with the command).")
@click.option("-o", "--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder: variant_NNN.csv, family.json, family.png.")
@click.option("--json", "as_json", is_flag=True, help="Print the family summary and table as JSON.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def variants_command(cycle_spec, count, seed, vehicle_spec, amplitude, workers, out_dir, as_json, quiet):
    """N different cycles, each equivalent to CYCLE for the vehicle.

    Same alpha, beta, gamma (deviations <= 1e-4 %), same operating modes, the vehicle's a_max held;
    each within 10 % of CYCLE's distance; any two at least 2 km/h RMSSE apart. Writes the variants,
    a table of their measures and pairwise distances (family.json) and a plot of the family over the
    original (family.png). The folder appears complete or not at all: an existing folder must be empty
    or hold an older family (which is then replaced whole, no older variant left beside the new ones).
    """
    if not 1 <= count <= MAX_VARIANTS:
        raise InputError(f"-n must be between 1 and {MAX_VARIANTS}, got {count}")
    if not 0 <= seed < 2 ** 64:
        raise InputError(f"--seed must be an integer between 0 and 2^64 - 1, got {seed}")
    if not 0.01 <= amplitude < 0.5:
        raise InputError(f"--amplitude must be at least 0.01 and below 0.5, got {amplitude:g}")
    try:
        check_workers(workers)
    except InputError as err:
        raise InputError(f"--workers: {err}") from None
    cycle = load_cycle(cycle_spec)
    vehicle = load_vehicle(vehicle_spec)
    out_dir = out_dir.resolve()
    check_distinct_paths(inputs={"CYCLE": cycle_spec, "--vehicle": vehicle_spec}, output_dirs={"-o": out_dir})
    check_output_folder(out_dir, is_family_file)  # before the solves: the family is staged beside OUT
    bar = ProgressBar(count, "variants", quiet=quiet)
    executor = local_executor(workers) if workers > 1 else None
    try:
        family = make_variants(cycle, vehicle, count, seed=seed, amplitude=amplitude,
                               progress=lambda done, total: bar.update(done), executor=executor)
    finally:
        if executor is not None:
            executor.shutdown()
        bar.close()
    document = _family_document(family, cycle, vehicle, seed)
    _write_family(out_dir, family, cycle, document)
    if as_json:
        echo_json(document)
        return
    _echo_family(document, count)
    click.echo(f"wrote {count} variants, family.json and family.png to {out_dir}")


def _family_document(family, cycle, vehicle, seed) -> dict:
    """family.json: the summary, the original's and each variant's measures, the pairwise distances."""
    base = compute_measures(cycle, vehicle)
    rows = []
    for variant, report in zip(family.variants, family.reports):
        m = compute_measures(variant, vehicle)
        rows.append({"name": variant.name, "alpha": m.alpha, "beta": m.beta, "gamma": m.gamma,
                     "distance_m": m.distance_m, "max_speed_kmh": m.max_speed_kmh,
                     "max_deviation_pct": max(abs(v) for v in report["deviations_pct"].values()),
                     "distance_change_pct": report["similarity"]["distance_change_pct"],
                     "rmsse_to_original_kmh": report["similarity"]["rmsse_kmh"]})
    return {"summary": family.summary(), "vehicle": vehicle.name, "seed": seed,
                "original": {"name": cycle.name, "alpha": base.alpha, "beta": base.beta, "gamma": base.gamma,
                             "distance_m": base.distance_m},
                "variants": rows, "pairwise_rmsse_kmh": family.pairwise_rmsse_kmh.tolist()}


def _write_family(out_dir, family, cycle, document) -> None:
    """The variants, family.json and family.png written into a temporary folder beside OUT, then moved in
    place (an older family is replaced whole)."""
    from ..plot import plot_family, save_figure

    with staged_folder(out_dir, is_family_file) as staging:
        for k, variant in enumerate(family.variants, start=1):
            (staging / f"variant_{k:03d}.csv").write_text(format_cycle_csv(variant))
        with atomic_write(staging / "family.json") as handle:
            json.dump(document, handle, indent=2)
        save_figure(plot_family(cycle, family.variants), staging / "family.png")


def _echo_family(document, count) -> None:
    """The family as text: the original's measures, a table of the variants, the pairwise distances."""
    base, rows, summary = document["original"], document["variants"], document["summary"]
    click.echo(f"{base['name']}: alpha {base['alpha']:.2f} m^2/s^2, beta {base['beta']:.4f}, "
               f"gamma {base['gamma']:.4f} m/s^2, distance {base['distance_m'] / 1000:.3f} km "
               f"(vehicle {document['vehicle']})")
    table = [[r["name"], f"{r['alpha']:.3f}", f"{r['beta']:.5f}", f"{r['gamma']:.5f}",
              f"{r['distance_m'] / 1000:.3f}", f"{r['distance_change_pct']:+.2f}", f"{r['rmsse_to_original_kmh']:.2f}",
              f"{r['max_deviation_pct']:.1e}"] for r in rows]
    click.echo(format_table(["variant", "alpha", "beta", "gamma", "km", "dist %", "RMSSE km/h", "max dev %"], table))
    p = summary["pairwise_rmsse_kmh"]
    if count > 1:
        click.echo(f"pairwise RMSSE: min {p['min']:.2f}, median {p['median']:.2f}, max {p['max']:.2f} km/h "
                   f"({summary['attempts']} draws for {count} variants)")
