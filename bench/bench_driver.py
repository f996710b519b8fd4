"""Benchmark: the DriverVehicle driver's pedal activity and tracking, against the driver of commit 22efb58.

Goal (US06, vehicles ``weak30kw`` and ``paper``): pedal reversals per minute at cruise (t = 150-470 s)
at least 5x fewer than the baseline, J2951 RMSSE at most 110 % of the baseline's, and the same
FEASIBLE / NOT FEASIBLE verdict on every shipped cycle for both vehicles.

Measured in one run, at the default 10 ms communication step:

- ``baseline``: the model of commit 22efb58 (its sources from git, built into a temporary folder with
  today's build code): feed-forward of the unsmoothed interval slope, no pedal actuator;
- ``default``: today's model with its defaults (preview, smoothed feed-forward, pedal lag and rate limit);
- ``smooth``: today's model with a long preview and window and a soft speed loop (``SMOOTH``), to show
  what fewer reversals cost;
- ``sample-exact bound``: no simulation; the pedal a driver needs to hold in each 1 s interval of the
  cycle to reach every sample exactly (m_eff a_j + F_road over F_avail, or over the brake force),
  counted with the same gap: the fewest reversals of any driver that follows the cycle's samples.

Reversals: :func:`dynotools.drivequality.pedal_reversals` on u = pedal_acc - pedal_brake with a gap of
5 % (and 10 %) of full travel.

    python3 bench/bench_driver.py            (about 3-5 minutes on 2 cores)
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, today  # noqa: E402

from dynotools.cycle import builtin_cycle_names, load_cycle  # noqa: E402
from dynotools.drivequality import pedal_activity, pedal_reversals  # noqa: E402
from dynotools.fmu.build import build_fmu  # noqa: E402
from dynotools.fmu.runtime import vehicle_parameters  # noqa: E402
from dynotools.fmu.simulate import assess_simulation, simulate_cycle  # noqa: E402
from dynotools.physics import road_load_n  # noqa: E402
from dynotools.vehicle import load_vehicle  # noqa: E402

BASELINE_COMMIT = "22efb58"
VEHICLES = ("weak30kw", "paper")
CRUISE_S = (150.0, 470.0)
GAPS = (0.05, 0.10)
SMOOTH = {"preview_s": 1.0, "smoothing_s": 3.0, "parameters": {"driver_tau_s": 3.0, "driver_ti_s": 20.0}}
ROOT = Path(__file__).resolve().parent.parent


def baseline_sources(folder: Path) -> Path:
    """The DriverVehicle sources of :data:`BASELINE_COMMIT`, written to ``folder``."""
    names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "-r", "--name-only", BASELINE_COMMIT,
                            "fmus/DriverVehicle/"], check=True, capture_output=True, text=True).stdout.split()
    for name in names:
        target = folder / Path(name).relative_to("fmus/DriverVehicle")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(subprocess.run(["git", "-C", str(ROOT), "show", f"{BASELINE_COMMIT}:{name}"],
                                          check=True, capture_output=True).stdout)
    return folder


def sample_exact_pedal(cycle, vehicle) -> np.ndarray:
    """The pedal (-1..1) held over each interval that reaches every sample of ``cycle``."""
    p = vehicle_parameters(vehicle)
    v = cycle.speed_mps
    v_mid = 0.5 * (v[1:] + v[:-1])
    accel = np.diff(v) / cycle.dt_s
    force = p.get("rotating_inertia_factor", 1.0) * p["mass_kg"] * accel + np.where(v_mid > 0, road_load_n(v_mid, vehicle), 0.0)
    available = np.minimum(p["max_tractive_force_n"], p["max_power_w"] / np.maximum(v_mid, 1e-6))
    return np.clip(np.where(force >= 0, force / available, force / p["max_brake_force_n"]), -1.0, 1.0)


def run(cycle, vehicle, fmu, options) -> dict:
    result = simulate_cycle(cycle, vehicle, fmu_path=fmu, **options)
    report = assess_simulation(result, vehicle)
    u = result.outputs["pedal_acc"] - result.outputs["pedal_brake"]
    cruise = (result.time_s >= CRUISE_S[0]) & (result.time_s <= CRUISE_S[1])
    minutes = (CRUISE_S[1] - CRUISE_S[0]) / 60.0
    return {"feasible": report["verdict"]["feasible"], "rmsse_kmh": report["j2951"]["rmsse_kmh"],
            "iwr_pct": report["j2951"]["iwr_pct"], "activity": report["pedal_activity"],
            "cruise": [pedal_reversals(u[cruise], gap) / minutes for gap in GAPS],
            "cruise_activity": pedal_activity(result.time_s, result.outputs["pedal_acc"],
                                              result.outputs["pedal_brake"], span_s=CRUISE_S)}


def us06_table(fmus) -> list[str]:
    cycle = load_cycle("us06")
    lines = ["| vehicle | driver | reversals/min at cruise, gap 5 % | gap 10 % | reversals/min whole run (5 %) | "
             "full load s (%) | pedal rate p95 1/s | RMSSE km/h | IWR % | verdict | reversals vs baseline | "
             "RMSSE vs baseline |", "|" + "---|" * 12]
    goals = []
    for name in VEHICLES:
        vehicle = load_vehicle(name)
        bound = sample_exact_pedal(cycle, vehicle)[int(CRUISE_S[0]):int(CRUISE_S[1])]
        rows = {label: run(cycle, vehicle, fmu, options) for label, (fmu, options) in fmus.items()}
        base = rows["baseline"]
        for label, r in rows.items():
            a = r["activity"]
            ratio = base["cruise"][0] / r["cruise"][0] if r["cruise"][0] else float("inf")
            lines.append(f"| {name} | {label} | {r['cruise'][0]:.1f} | {r['cruise'][1]:.1f} | "
                         f"{a['reversals_per_min']:.1f} | {a['full_load_s']:.1f} ({a['full_load_pct']:.1f}) | "
                         f"{a['pedal_rate_p95_per_s']:.2f} | {r['rmsse_kmh']:.3f} | {r['iwr_pct']:+.2f} | "
                         f"{'FEASIBLE' if r['feasible'] else 'NOT FEASIBLE'} | {ratio:.2f}x fewer | "
                         f"{100 * r['rmsse_kmh'] / base['rmsse_kmh']:.0f} % |")
            if label != "baseline":
                goals.append((name, label, ratio >= 5.0, r["rmsse_kmh"] <= 1.1 * base["rmsse_kmh"]))
        minutes = (CRUISE_S[1] - CRUISE_S[0]) / 60.0
        lines.append(f"| {name} | sample-exact bound | {pedal_reversals(bound, GAPS[0]) / minutes:.1f} | "
                     f"{pedal_reversals(bound, GAPS[1]) / minutes:.1f} | | | | 0 | | | | |")
    return lines, goals


def verdict_table(fmus) -> list[str]:
    labels = list(fmus)
    lines = ["| cycle | vehicle | " + " | ".join(labels) + " | same as baseline |",
             "|" + "---|" * (len(labels) + 3)]
    changed = {label: [] for label in labels[1:]}
    for cycle_name in builtin_cycle_names():
        cycle = load_cycle(cycle_name)
        for name in VEHICLES:
            vehicle = load_vehicle(name)
            verdicts = {}
            for label, (fmu, options) in fmus.items():
                result = simulate_cycle(cycle, vehicle, fmu_path=fmu, **options)
                verdicts[label] = assess_simulation(result, vehicle)["verdict"]["feasible"]
            for label in labels[1:]:
                if verdicts[label] != verdicts["baseline"]:
                    changed[label].append(f"{cycle_name}/{name}")
            same = ", ".join(label for label in labels[1:] if verdicts[label] == verdicts["baseline"]) or "none"
            lines.append(f"| {cycle_name} | {name} | " + " | ".join(
                "FEASIBLE" if verdicts[label] else "NOT FEASIBLE" for label in labels) + f" | {same} |")
            print(lines[-1], file=sys.stderr, flush=True)
    return lines, changed


def main():
    with tempfile.TemporaryDirectory(prefix="bench-driver-") as tmp:
        tmp = Path(tmp)
        old = build_fmu(tmp / "baseline.fmu", source_dir=baseline_sources(tmp / "baseline"))
        new = build_fmu(tmp / "default.fmu")
        fmus = {"baseline": (old, {}), "default": (new, {}), "smooth": (new, SMOOTH)}
        table, goals = us06_table(fmus)
        verdicts, changed = verdict_table(fmus)
    print(f"# driver benchmark, {today()}, {machine()}")
    print(f"baseline: DriverVehicle of commit {BASELINE_COMMIT}; smooth: {SMOOTH}; 10 ms step; "
          f"cruise = t {CRUISE_S[0]:g}-{CRUISE_S[1]:g} s")
    print()
    print("\n".join(table))
    print()
    for name, label, reversals_ok, rmsse_ok in goals:
        print(f"- {name}, {label}: reversals 5x fewer {'met' if reversals_ok else 'MISSED'}, "
              f"RMSSE <= 110 % {'met' if rmsse_ok else 'MISSED'}")
    for label, cases in changed.items():
        print(f"- {label}: verdicts changed on {len(cases)} of {2 * len(builtin_cycle_names())} runs"
              + (f" ({', '.join(cases)})" if cases else ""))
    print()
    print("\n".join(verdicts))


if __name__ == "__main__":
    main()
