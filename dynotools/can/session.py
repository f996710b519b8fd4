"""A whole replay run: bus, protocol, MCAP log, live view and the simulated dyno's model, wired up.

The command line (``dynotools replay``, ``dyno-sim``, ``demo``) and the tests use these functions;
each piece also works alone (:func:`dynotools.can.replay.run_replay`, :class:`dynotools.can.DynoSim`).
"""

from __future__ import annotations

import dataclasses
import platform
from pathlib import Path

from .. import __version__
from ..cycle import format_cycle_csv
from ..errors import InputError, LogWriteError
from ..runs import CYCLE_ATTACHMENT, INFO, Recorder
from ..runs.schema import PROCEDURE_ATTACHMENT
from ..runs.targetview import TargetView
from ..units import KMH_PER_MPS
from .procedure import run_procedure
from .replay import ReplayOptions, ReplayState, StopRequest, run_replay


def check_cycle_fits(cycle, protocol) -> None:
    """Refuse a cycle the protocol cannot carry or the dyno cannot start on.

    - faster than the target-speed signal's DBC range (it would be clamped);
    - longer than the cycle-time signal's DBC range (the cycle time would freeze at its maximum);
    - starting above standstill: the run phase starts from the standby setpoint of 0 km/h, and a
      setpoint never jumps.
    """
    v_max = float(cycle.speed_mps.max())
    where = f"profile {protocol.name}, {protocol.dbc_path.name}"
    if v_max > protocol.max_speed_mps + 1e-6:
        raise InputError(f"cycle {cycle.name!r}: {v_max * KMH_PER_MPS:.1f} km/h exceeds the target-speed signal's "
                         f"range (max {protocol.max_speed_mps * KMH_PER_MPS:.1f} km/h, {where})")
    t_end = cycle.t0_s + cycle.duration_s
    if t_end > protocol.max_cycle_time_s + 1e-9:
        raise InputError(f"cycle {cycle.name!r}: ends at {t_end:g} s, beyond the cycle-time signal's range "
                         f"(max {protocol.max_cycle_time_s:g} s, {where}); split it")
    if cycle.speed_mps[0] > 0.0:
        raise InputError(f"cycle {cycle.name!r}: starts at {cycle.speed_kmh[0]:.1f} km/h; a replay starts from "
                         "standstill (the setpoint never jumps): begin the cycle at 0 km/h")


def replay_cycle(bus, protocol, cycle, options: ReplayOptions | None = None, log_path=None,
                 vehicle_name: str | None = None, live=None, extra_metadata: dict | None = None,
                 stop: StopRequest | None = None, state: ReplayState | None = None, overwrite: bool = False,
                 sinks=(), procedure=None):
    """Replay ``cycle`` on ``bus``, logging to ``log_path`` (a path or a list of paths, each written by the
    writer of its suffix, see :class:`dynotools.runs.Recorder`; optional), to ``live`` (a
    :class:`dynotools.can.live.LiveView`, optional) and to the further recorder ``sinks`` (such as
    :class:`dynotools.driveraid.DriverAidServer`).

    The logs are finished and moved into place also when the replay aborts (the abort is in them as an
    event); the abort's exception is raised afterwards. An existing log file is replaced only with
    ``overwrite``. A log that could not be written is a :class:`LogWriteError` (exit 8). Returns the
    :class:`~dynotools.can.replay.ReplayResult`.

    ``procedure``: a :class:`dynotools.procedures.sequence.Procedure` to run instead of one cycle
    (:func:`dynotools.can.procedure.run_procedure`; ``cycle`` None or its drive trace): the log's
    target cycle is then the drive trace, its metadata ``procedure`` the steps
    (:meth:`~dynotools.procedures.sequence.Procedure.as_dict`), and the procedure file is attached.
    """
    if procedure is not None:
        cycle = procedure.drive_trace()
    options = options or ReplayOptions()
    if options.rate_hz is None:     # the protocol's own period; the log records the rate actually used
        options = dataclasses.replace(options, rate_hz=1.0 / protocol.setpoint_period_s)
    check_cycle_fits(cycle, protocol)
    metadata = {
        "tool": "dynotools",
        "tool_version": __version__,
        "cycle": cycle.name,
        "cycle_source": cycle.source,
        "cycle_duration_s": cycle.duration_s,
        "vehicle": vehicle_name or "",
        "options": options.as_dict(),
        "interface": str(getattr(bus, "channel_info", "")),
        "dbc": str(protocol.dbc_path.name),
        "profile": protocol.name,
        "protocol": protocol.capabilities(),
        "host": platform.node(),
        "python": platform.python_version(),
    }
    metadata.update(extra_metadata or {})
    attachments = [(CYCLE_ATTACHMENT, "text/csv", format_cycle_csv(cycle).encode()), *protocol.attachments()]
    if procedure is not None:
        metadata["procedure"] = procedure.as_dict()
        attachments.append((PROCEDURE_ATTACHMENT, "application/toml", Path(procedure.source).read_bytes()))
    sinks = [sink for sink in (live, *sinks) if sink is not None]
    views = [TargetView(cycle, options.band, options.look_ahead_s)]   # the driver's view, in log and live view
    recorder = (Recorder(log_path, metadata, attachments, sinks=sinks, overwrite=overwrite, views=views)
                if (log_path or sinks) else None)
    result, failed = None, False
    try:
        try:
            if procedure is not None:
                result = run_procedure(bus, protocol, procedure, options, recorder=recorder, stop=stop, state=state)
            else:
                result = run_replay(bus, protocol, cycle, options, recorder=recorder, stop=stop, state=state)
        except Exception as err:
            failed = True
            result = getattr(err, "result", None)
            raise
    finally:
        write_error = _close_recorder(recorder, result)
    if write_error is not None and not failed:
        # the run ended, but the end of its log did not reach the disk
        err = LogWriteError(f"the replay {result.outcome}, but its log is incomplete: {write_error}")
        err.result = result
        raise err
    return result


def _close_recorder(recorder, result):
    """Summary (or a note) into the log, then close it; returns the recorder's write error, if any."""
    if recorder is None:
        return None
    if result is not None:
        recorder.add_summary(result.summary())
    else:
        recorder.event(INFO, "stop: the replay ended without a result (see the error)")
    return recorder.close()


def make_fmu_model(vehicle, fmu_path=None):
    """The driver+vehicle FMU as the simulated dyno's model, parameterised for ``vehicle``.

    ``fmu_path`` None: the shipped DriverVehicle FMU (built and cached on first use).
    """
    from ..fmu.build import default_fmu
    from ..fmu.runtime import FmuModel, vehicle_parameters

    path = fmu_path if fmu_path is not None else default_fmu()
    # as defaults: a user's FMU gets only the vehicle parameters it has
    return FmuModel(path, defaults=vehicle_parameters(vehicle), instance_name="dyno_sim")
