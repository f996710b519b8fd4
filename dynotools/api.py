"""The functions of a notebook or a script, found at the top of the package (``dynotools.measures``, ...).

Wherever a cycle goes, a :class:`~dynotools.cycle.Cycle`, a built-in name (``"nedc"``) or a CSV path
does; wherever a vehicle goes, a :class:`~dynotools.vehicle.Vehicle`, a built-in name (``"paper"``,
the default) or a TOML path does. Every result has ``to_dict()`` (JSON-serialisable, the same as the
command line's ``--json``), ``to_dataframe()`` (pandas, optional) and ``plot()`` (a
:class:`matplotlib.figure.Figure`; ``fig.savefig("x.png")`` writes it). docs/tutorial.md walks
through them.

The heavy parts (casadi for ``transform``, fmpy for ``simulate``, matplotlib for ``plot()``,
python-can and mcap for the logs) are imported when a function needs them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _run_log
from .cycle import KMH_PER_MPS, Cycle, load_cycle
from .fmu import COMMUNICATION_STEP_S
from .vehicle import Vehicle, load_vehicle

__all__ = ["load_cycle", "load_vehicle", "measures", "transform", "simulate", "assess", "compare",
           "CycleMeasures", "Simulation", "DriveQuality", "Comparison"]

#: the vehicle when none is given
DEFAULT_VEHICLE = "paper"


# --------------------------------------------------------------------------------------------- measures

@dataclass(frozen=True, eq=False)
class CycleMeasures:
    """The measures of a cycle for a vehicle (Nyberg et al., IEEE TVT 2017; docs/method.md).

    ``cycle``, ``vehicle``, ``modes`` (operating mode per sample, :data:`dynotools.measures.MODE_NAMES`)
    and ``measures`` (:class:`dynotools.measures.Measures`, SI units); its fields read through, so
    ``m.alpha``, ``m.p_max_w`` work.
    """

    cycle: Cycle
    vehicle: Vehicle
    modes: np.ndarray
    measures: object

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.measures, name)

    def __repr__(self) -> str:
        m = self.measures
        return (f"CycleMeasures({self.cycle.name!r}, vehicle {self.vehicle.name!r}: alpha {m.alpha:.4g} m^2/s^2, "
                f"beta {m.beta:.4g}, gamma {m.gamma:.4g} m/s^2, P_max {m.p_max_w / 1000:.4g} kW)")

    def to_dict(self) -> dict:
        """Every measure by name (SI units), as ``dynotools measures --json`` gives them."""
        return self.measures.to_dict()

    def to_dataframe(self):
        """One row indexed by the cycle's name; concatenate several with ``pandas.concat``."""
        return self.measures.to_dataframe()

    def plot(self, title=None):
        """The speed trace with the traction regions shaded (like Fig. 2 of the paper): a Figure."""
        from .plot import plot_cycle_modes

        return plot_cycle_modes(self.cycle, self.modes,
                                title=title or f"{self.cycle.name}, vehicle {self.vehicle.name}: traction shaded")


def measures(cycle, vehicle=DEFAULT_VEHICLE) -> CycleMeasures:
    """Operating modes and every measure of ``cycle`` for ``vehicle`` (:func:`dynotools.measures.compute_measures`)."""
    from .measures import compute_measures, operating_modes

    cycle = load_cycle(cycle)
    vehicle = load_vehicle(vehicle)
    modes = operating_modes(cycle.speed_mps, cycle.dt_s, vehicle)
    return CycleMeasures(cycle, vehicle, modes, compute_measures(cycle, vehicle, modes=modes))


# --------------------------------------------------------------------------------------------- transform

def transform(cycle, vehicle=DEFAULT_VEHICLE, **requirements):
    """An equivalent cycle: :func:`dynotools.transform.core.transform` (targets ``alpha``, ``beta``,
    ``gamma``, ``like=`` another cycle, ``p_avg_w``, ``p_max_w``, ``e_recup_j``, ``inserts``, ``keep``,
    ...; SI units). Returns its :class:`~dynotools.transform.core.TransformResult` (``.cycle`` is the
    new cycle; ``to_dict()`` the report, ``to_dataframe()`` the speeds, ``plot()`` the figure)."""
    from .transform.core import transform as transform_cycle

    return transform_cycle(cycle, vehicle, **requirements)


# --------------------------------------------------------------------------------------------- drive quality

def _excursion_rows(report: dict) -> list:
    return [{"rule": rule, **exc} for rule, band in report["bands"].items() for exc in band["excursions"]]


@dataclass(frozen=True, eq=False)
class DriveQuality:
    """Drive quality of a driven trace against its target (:func:`dynotools.drivequality.assess`):
    ``report`` (SAE J2951 ratings, WLTP and EPA bands, achieved measures, verdict), ``target``, ``driven``."""

    report: dict
    target: Cycle
    driven: Cycle

    @property
    def feasible(self) -> bool:
        """The verdict: FEASIBLE (True) or NOT FEASIBLE."""
        return bool(self.report["verdict"]["feasible"])

    @property
    def reasons(self) -> list:
        """Why it is NOT FEASIBLE (one line each; empty when feasible)."""
        return list(self.report["verdict"]["reasons"])

    def __repr__(self) -> str:
        j = self.report["j2951"]
        return (f"DriveQuality({self.driven.name!r} against {self.target.name!r}: "
                f"{'FEASIBLE' if self.feasible else 'NOT FEASIBLE'}, RMSSE {j['rmsse_kmh']:.3f} km/h, "
                f"{sum(b['n_excursions'] for b in self.report['bands'].values())} band excursion(s))")

    def __str__(self) -> str:
        from .drivequality import format_assessment

        return format_assessment(self.report)

    def to_dict(self) -> dict:
        return self.report

    def to_dataframe(self):
        """The band excursions, one row each (``rule``, ``start_s``, ``end_s``, ``duration_s``,
        ``max_excess_kmh``, ``side``, ``samples``, ``allowed``)."""
        from .tables import data_frame

        columns = ["rule", "start_s", "end_s", "duration_s", "max_excess_kmh", "side", "samples", "allowed"]
        return data_frame(_excursion_rows(self.report) or {c: [] for c in columns})

    def plot(self, band: str = "wltp", title=None):
        """Target and driven speed in the tolerance band of ``band`` (``"wltp"``/``"epa"``), excursions
        shaded, and the speed error: a Figure."""
        from .plot import plot_replay_comparison

        return plot_replay_comparison(self.target, self.driven, assessment=self.report, band_rule=band,
                                      title=title or f"{self.driven.name} against {self.target.name}")


def assess(target, driven, vehicle=DEFAULT_VEHICLE, limits=None) -> DriveQuality:
    """Drive quality of ``driven`` against ``target`` (both cycles: names, paths or Cycles) for ``vehicle``;
    ``limits``: a :class:`dynotools.drivequality.FeasibilityLimits` (default WLTP and EPA bands, IWR, RMSSE)."""
    from .drivequality import assess as assess_trace

    target, driven = load_cycle(target), load_cycle(driven)
    return DriveQuality(assess_trace(target, driven, load_vehicle(vehicle), limits), target, driven)


def _trace_columns(target: Cycle, driven: Cycle | None, driven_key: str) -> dict:
    """Target and driven speed on the target's grid with the WLTP and EPA band limits, km/h."""
    from .drivequality import BAND_RULES, band_limits_mps

    columns = {"target_speed_kmh": target.speed_kmh}
    speed = np.full(target.n, np.nan)
    if driven is not None:
        n = min(driven.n, target.n)
        speed[:n] = driven.speed_kmh[:n]
    columns[driven_key] = speed
    for rule in BAND_RULES:
        lower, upper = band_limits_mps(target, target.time_s, rule)
        columns[f"{rule}_lower_kmh"] = lower * KMH_PER_MPS
        columns[f"{rule}_upper_kmh"] = upper * KMH_PER_MPS
    return columns


# --------------------------------------------------------------------------------------------- simulate

@dataclass(frozen=True, eq=False)
class Simulation:
    """A closed-loop run of the driver+vehicle FMU and its drive quality.

    ``result``: the :class:`dynotools.fmu.simulate.SimulationResult` (``driven``, ``outputs``, ...);
    ``report``: :func:`dynotools.fmu.simulate.assess_simulation` (as ``dynotools simulate --json``).
    """

    result: object
    report: dict

    @property
    def target(self) -> Cycle:
        return self.result.target

    @property
    def driven(self) -> Cycle:
        """The driven speed at the target's time step."""
        return self.result.driven

    @property
    def drive_quality(self) -> DriveQuality:
        return DriveQuality(self.report, self.result.target, self.result.driven)

    @property
    def feasible(self) -> bool:
        return bool(self.report["verdict"]["feasible"])

    def __repr__(self) -> str:
        sim = self.report["simulation"]
        return (f"Simulation({self.target.name!r}, {sim['fmu_model']}, step {sim['step_s']:g} s: "
                f"{'FEASIBLE' if self.feasible else 'NOT FEASIBLE'})")

    def __str__(self) -> str:
        from .fmu.simulate import format_simulation_report

        return format_simulation_report(self.report)

    def to_dict(self) -> dict:
        return self.report

    def to_dataframe(self):
        """The run at the communication points (:meth:`SimulationResult.to_dataframe`)."""
        return self.result.to_dataframe()

    def plot(self, band: str = "wltp", title=None):
        """Target vs driven speed in the tolerance band, excursions shaded, pedals, wheel power: a Figure."""
        return self.result.plot(assessment=self.report, band_rule=band, title=title)


def simulate(cycle, vehicle=DEFAULT_VEHICLE, *, fmu=None, step_s: float = COMMUNICATION_STEP_S, variable_map=None,
             parameters=None, limits=None, progress=None) -> Simulation:
    """Drive ``cycle`` with the driver+vehicle FMU for ``vehicle`` (:func:`dynotools.fmu.simulate.simulate_cycle`)
    and rate the run (:func:`dynotools.fmu.simulate.assess_simulation`).

    ``fmu``: a ``.fmu`` path, default the DriverVehicle FMU (built and cached on first use);
    ``variable_map``: role -> FMU variable name; ``parameters``: FMU parameter name -> value (SI);
    ``step_s``: communication step, s; ``limits``: :class:`dynotools.drivequality.FeasibilityLimits`.
    """
    from .fmu.simulate import assess_simulation, simulate_cycle

    cycle = load_cycle(cycle)
    vehicle = load_vehicle(vehicle)
    result = simulate_cycle(cycle, vehicle, fmu_path=fmu, step_s=step_s, variable_map=variable_map,
                            parameters=parameters, progress=progress)
    return Simulation(result, assess_simulation(result, vehicle, limits))


# --------------------------------------------------------------------------------------------- logs

@dataclass(frozen=True, eq=False)
class Comparison:
    """A replay log against its target cycle: ``report`` (as ``dynotools compare --json``: run, drive
    quality, setpoint timing, rejected frames), ``target`` and the measured ``driven`` trace (None when
    the run reached too little of the cycle)."""

    report: dict
    target: Cycle
    driven: Cycle | None

    @property
    def drive_quality(self) -> DriveQuality | None:
        dq = self.report["drive_quality"]
        return None if dq is None else DriveQuality(dq, self.target, self.driven)

    def __repr__(self) -> str:
        run = self.report["run"]
        dq = self.drive_quality
        verdict = "no drive quality" if dq is None else ("FEASIBLE" if dq.feasible else "NOT FEASIBLE")
        return f"Comparison({self.report['log']!r}: {run['cycle']}, {run['outcome']}, {verdict})"

    def __str__(self) -> str:
        return _run_log("format_comparison")(self.report)

    def to_dict(self) -> dict:
        return self.report

    def to_dataframe(self):
        """Target and measured speed on the target's grid with the WLTP and EPA band limits (km/h),
        indexed by ``time_s``; the measured speed is NaN beyond the part of the cycle the run reached."""
        from .tables import data_frame

        return data_frame(_trace_columns(self.target, self.driven, "measured_speed_kmh"),
                          index=self.target.time_s, index_name="time_s")

    def plot(self, band: str = "wltp", title=None):
        """Target and measured speed in the tolerance band, excursions shaded, and the speed error: a Figure."""
        from .plot import plot_replay_comparison

        return plot_replay_comparison(self.target, self.driven, assessment=self.report["drive_quality"],
                                      band_rule=band, title=title)


def compare(log, vehicle=None, profile=None) -> Comparison:
    """Compare a replay's MCAP ``log`` with its target cycle (as ``dynotools compare``).

    ``vehicle``: default the vehicle recorded in the log, else ``paper``; ``profile``: the protocol
    profile to name the logged frames by (default the one the log carries).
    """
    report = _run_log("compare_run")(log, vehicle, profile=profile)
    target, driven, _ = _run_log("run_traces")(_run_log("read_run")(log))
    return Comparison(report, target, driven)
