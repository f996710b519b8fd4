"""CAN side of a dyno run: the DBC codec, the setpoint replay and the simulated dyno.

Any python-can bus works (``socketcan`` ``vcan0`` by default, ``virtual`` in one process,
``udp_multicast`` between processes without kernel CAN support).
"""

from .bus import open_bus
from .codec import Feedback, FrameRejected, Protocol, RunMode, Setpoint, crc8_sae_j1850, load_protocol
from .dynosim import DynoSim, Faults, run_dyno_sim
from .replay import (ReplayInterrupted, ReplayOptions, ReplayResult, SetpointProfile, StopRequest,
                     ramp_down_on_signals, run_replay)
from .timing import SetpointTiming, SpeedErrorStats, setpoint_timing

__all__ = [
    "open_bus", "Feedback", "FrameRejected", "Protocol", "RunMode", "Setpoint", "crc8_sae_j1850",
    "load_protocol", "DynoSim", "Faults", "run_dyno_sim", "ReplayInterrupted", "ReplayOptions",
    "ReplayResult", "SetpointProfile", "StopRequest", "ramp_down_on_signals", "run_replay", "setpoint_timing",
    "SetpointTiming", "SpeedErrorStats",
]
