"""What the tests on real python-can buses share: a udp_multicast group of their own, a node that reads the
bus on a thread, the simulated dyno (the real FMU) on a thread, and the trapezoid cycle they drive."""

from __future__ import annotations

import random
import signal
import threading
import time

import numpy as np

from dynotools.can import DynoSim
from dynotools.can.session import make_fmu_model
from dynotools.cycle import Cycle
from dynotools.vehicle import load_vehicle


def multicast_group() -> str:
    """A random IPv4 multicast group (239.x.y.z), so that concurrent runs do not share one.

    Files that call this are put on one pytest-xdist worker by conftest.py: udp_multicast binds its port
    on all addresses, so buses on different groups still hear each other's frames.
    """
    return f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"


def trapezoid(top_kmh=60.0, ramp_s=12, hold_s=10, idle_s=3, name="trapezoid") -> Cycle:
    """Idle, a linear ramp to ``top_kmh`` over ``ramp_s`` s, a hold, the ramp back, idle; 1 s samples."""
    up = np.linspace(0.0, top_kmh, ramp_s + 1)
    v_kmh = np.concatenate([np.zeros(idle_s), up, np.full(hold_s, top_kmh), up[::-1], np.zeros(idle_s)])
    return Cycle(name, v_kmh / 3.6, 1.0)


class BusWatcher:
    """A node that reads a python-can bus of its own on a thread and hands every frame to ``on_frame``."""

    def __init__(self, bus, on_frame):
        self.bus, self.on_frame = bus, on_frame
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                self.on_frame(msg)

    def stop(self):
        self._stop.set()
        self.thread.join(5)


class SimulatedDyno:
    """The simulated dyno on a thread of this process, on its own bus, driving the vehicle's real FMU."""

    def __init__(self, bus, protocol, speedup, vehicle="paper", **options):
        self.model = make_fmu_model(load_vehicle(vehicle))
        self.sim = DynoSim(bus, protocol, self.model, speedup=speedup, **options)
        self.thread = threading.Thread(target=self.sim.run, daemon=True)
        self.thread.start()
        self.sim.ready.wait(5)

    def close(self):
        self.sim.stop("test ends")
        self.thread.join(10)
        self.model.close()


def sigkill_when(process, done, timeout_s: float) -> str:
    """SIGKILL ``process`` once ``done()`` is true (or after ``timeout_s``), wait for it and for the frames
    still in flight; its stderr."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not done():
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    _out, err = process.communicate(timeout=30)
    time.sleep(0.3)
    return err
