"""``dynotools demo``: transform, check on the FMU, replay over a virtual bus to the simulated dyno, compare.

No hardware: the replay and the simulated dyno share one process and a python-can ``virtual`` bus,
the dyno on its own thread.
"""

from __future__ import annotations

import os
import threading

from ..cycle import load_cycle
from ..units import KMH_PER_MPS
from ..vehicle import load_vehicle
from ..can.bus import open_bus
from ..can.profile import load_profile
from ..runs.compare import compare_run
from ..can.dynosim import DynoSim
from ..can.replay import ReplayOptions
from ..can.session import make_fmu_model, replay_cycle


#: the demo's transformed cycle keeps its samples this far from their mode boundaries, km/h
DEMO_MODE_MARGIN_KMH = 0.5


def replay_against_sim(cycle, vehicle, log_path, speedup: float = 20.0, rate_hz: float | None = None,
                       vehicle_name: str | None = None, faults=None, protocol=None, stop=None,
                       options: ReplayOptions | None = None, live=None, overwrite: bool = False):
    """Replay ``cycle`` over a fresh virtual bus to a :class:`DynoSim` running the FMU for ``vehicle``.

    ``live``: a :class:`dynotools.can.live.LiveView` to stream to; ``overwrite``: replace an existing
    ``log_path``. Returns (replay result, dyno-sim
    result). A replay abort is raised after the dyno has stopped.
    """
    protocol = protocol or load_profile()
    channel = f"dynotools-{os.getpid()}-{id(cycle):x}"
    options = options or ReplayOptions(rate_hz=rate_hz, speedup=speedup)
    model = make_fmu_model(vehicle)
    sim_bus = open_bus("virtual", channel)
    replay_bus = open_bus("virtual", channel)
    sim = DynoSim(sim_bus, protocol, model, speedup=options.speedup, faults=faults, once=True)
    thread = threading.Thread(target=sim.run, name="dyno-sim", daemon=True)
    thread.start()
    sim.ready.wait(5.0)
    try:
        result = replay_cycle(replay_bus, protocol, cycle, options, log_path=log_path,
                              vehicle_name=vehicle_name or vehicle.name, stop=stop, live=live,
                              overwrite=overwrite)
    finally:
        sim.stop("replay ended")
        thread.join(10.0)
        replay_bus.shutdown()
        sim_bus.shutdown()
        model.close()
    return result, sim.result


def run_demo(out_path, speedup: float = 20.0, cycle="ftp75", like="nedc", vehicle="paper", say=print,
             protocol=None) -> dict:
    """The demo chain; returns ``{"transform", "simulation", "comparison"}`` reports."""
    from ..drivequality import assess
    from ..fmu.simulate import simulate_cycle
    from ..transform import transform

    vehicle_obj = load_vehicle(vehicle)
    original = load_cycle(cycle)
    reference = load_cycle(like)
    say(f"1/4 transform {original.name} to be {reference.name}-equivalent for vehicle {vehicle_obj.name} "
        f"(CasADi + IPOPT, modes kept {DEMO_MODE_MARGIN_KMH:g} km/h from their boundaries)")
    # a margin from the mode boundaries keeps the measures when the cycle is driven with small errors
    result = transform(original, vehicle_obj, like=reference, mode_margin_mps=DEMO_MODE_MARGIN_KMH / KMH_PER_MPS)
    transformed = result.cycle
    say(f"2/4 check {transformed.name} on the driver+vehicle FMU")
    simulation = simulate_cycle(transformed, vehicle_obj)
    check = assess(transformed, simulation.driven, vehicle_obj)
    say(f"    verdict: {'FEASIBLE' if check['verdict']['feasible'] else 'NOT FEASIBLE'}")
    say(f"3/4 replay at speedup {speedup:g} over a virtual CAN bus to the simulated dyno "
        f"({transformed.duration_s / speedup:.0f} s, profile {(protocol.name if protocol else 'dynotools')}) "
        f"-> {out_path}")
    protocol = protocol or load_profile()
    # the demo's own output is replaced on every run (it is the demo's product, not a test record)
    replay_against_sim(transformed, vehicle_obj, out_path, speedup=speedup, vehicle_name=str(vehicle),
                       protocol=protocol, overwrite=True)
    say("4/4 compare the log with the target")
    comparison = compare_run(out_path, vehicle_obj)
    return {"transform": result.report, "simulation": check, "comparison": comparison}
