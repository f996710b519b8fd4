"""Families of equivalent cycles: N different cycles with the measures of one.

Each variant is the transformation (``dynotools.transform``) of the cycle towards a randomly
perturbed copy of itself, under the constraint that alpha, beta, gamma stay those of the original and
every sample keeps its operating mode. The perturbation is a smooth random gain on each micro-trip's
speed (a few random sinusoids, amplitude ``amplitude``), so the variants are similar to the original
(distance within about 10 %) and different from each other.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass

import numpy as np

from ..cycle import KMH_PER_MPS, Cycle
from ..errors import InputError, TransformError
from ..measures import IDLE, operating_modes
from ..transform import transform

#: the family's requirements (issue: distance within 10 %, pairwise RMSSE >= 2 km/h)
MAX_DISTANCE_CHANGE_PCT = 10.0
MIN_PAIRWISE_RMSSE_KMH = 2.0


def rmsse_kmh(a: Cycle, b: Cycle) -> float:
    """Root mean square speed difference of two cycles on the same grid, km/h."""
    return float(np.sqrt(np.mean((a.speed_mps - b.speed_mps) ** 2))) * KMH_PER_MPS


def micro_trips(modes) -> list[tuple[int, int]]:
    """(start, stop) index ranges of the runs of moving samples."""
    moving = np.asarray(modes) != IDLE
    edges = np.flatnonzero(np.diff(np.concatenate(([0], moving.view(np.int8), [0]))))
    return list(zip(edges[::2], edges[1::2]))


def perturbed_reference(cycle: Cycle, modes, rng: np.random.Generator, amplitude: float = 0.12) -> np.ndarray:
    """A smooth random gain on each micro-trip: v_ref = v (1 + g(t)), |g| <= ``amplitude``.

    g is a sum of three sinusoids with random phases and periods between a quarter of the micro-trip and
    twice its length, plus a random offset; idle samples stay 0.
    """
    v = cycle.speed_mps.copy()
    for start, stop in micro_trips(modes):
        n = stop - start
        x = np.arange(n) / max(n - 1, 1)
        gain = rng.uniform(-0.5, 0.5) * np.ones(n)
        for _ in range(3):
            period = rng.uniform(0.25, 2.0)
            gain += rng.uniform(-0.5, 0.5) * np.sin(2 * np.pi * x / period + rng.uniform(0, 2 * np.pi))
        gain *= amplitude / max(np.max(np.abs(gain)), 1e-9)
        v[start:stop] *= 1.0 + gain
    return v


@dataclass
class Family:
    """The original, its variants (with their transform reports) and the pairwise RMSSE matrix (km/h)."""

    original: Cycle
    variants: list
    reports: list
    pairwise_rmsse_kmh: np.ndarray
    attempts: int

    def summary(self) -> dict:
        n = len(self.variants)
        pairs = [self.pairwise_rmsse_kmh[i, j] for i, j in itertools.combinations(range(n), 2)]
        return {
            "original": self.original.name, "variants": n, "attempts": self.attempts,
            "pairwise_rmsse_kmh": {"min": float(min(pairs)) if pairs else None,
                                   "median": float(np.median(pairs)) if pairs else None,
                                   "max": float(max(pairs)) if pairs else None},
            "max_distance_change_pct": max(abs(r["similarity"]["distance_change_pct"]) for r in self.reports),
            "max_deviation_pct": max(max(abs(d) for d in r["deviations_pct"].values()) for r in self.reports),
        }


def _transform_variant(args):
    """Worker: one variant from one reference trace (module level so a process pool can send it)."""
    cycle, vehicle, reference, name = args
    try:
        result = transform(cycle, vehicle, like=cycle, start=reference, reference=reference, name=name)
    except TransformError as err:
        return None, str(err)
    return result.cycle, result.report


def make_variants(cycle: Cycle, vehicle, n: int, seed: int = 0, amplitude: float = 0.15,
                  max_attempts_per_variant: int = 5, progress=None, executor=None) -> Family:
    """``n`` cycles equivalent to ``cycle`` for ``vehicle`` (same alpha, beta, gamma and modes), each
    within :data:`MAX_DISTANCE_CHANGE_PCT` of its distance and at least :data:`MIN_PAIRWISE_RMSSE_KMH`
    from every other.

    References are drawn from one seeded generator and the candidates are accepted in draw order, so the
    same seed gives the same family whether the transformations run here or on ``executor`` (any
    ``concurrent.futures.Executor``). A candidate that fails a requirement is replaced by a new draw (at
    most ``max_attempts_per_variant`` draws per variant in all, then :class:`TransformError`).
    """
    if n < 1:
        raise InputError(f"-n must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    modes = operating_modes(cycle.speed_mps, cycle.dt_s, vehicle)
    distance = cycle.distance_m
    variants, reports = [], []
    attempts = 0
    while len(variants) < n:
        budget = n * max_attempts_per_variant - attempts
        if budget <= 0:
            raise TransformError(f"could make only {len(variants)} of {n} distinct equivalent variants of "
                                 f"{cycle.name} in {attempts} attempts")
        batch = min(budget, n - len(variants) + max(1, (n - len(variants)) // 10))
        jobs = [(cycle, vehicle, perturbed_reference(cycle, modes, rng, amplitude),
                 f"{cycle.name}_variant_{attempts + k + 1:03d}") for k in range(batch)]
        attempts += batch
        outcomes = executor.map(_transform_variant, jobs) if executor is not None else map(_transform_variant, jobs)
        for candidate, report in outcomes:
            if candidate is None or len(variants) >= n:
                continue
            change = abs(candidate.distance_m - distance) / distance * 100.0
            if change > MAX_DISTANCE_CHANGE_PCT:
                continue
            if any(rmsse_kmh(candidate, other) < MIN_PAIRWISE_RMSSE_KMH for other in variants):
                continue
            name = f"variant_{len(variants) + 1:03d}"  # also its file name, variant_NNN.csv
            variants.append(candidate.with_speed(candidate.speed_mps, name=name, source=f"variant of {cycle.name}"))
            reports.append(report)
            if progress is not None:
                progress(len(variants), n)
    matrix = np.zeros((n, n))
    for i, j in itertools.combinations(range(n), 2):
        matrix[i, j] = matrix[j, i] = rmsse_kmh(variants[i], variants[j])
    return Family(cycle, variants, reports, matrix, attempts)


def is_family_file(file_name: str) -> bool:
    """Whether ``file_name`` is one that a family's folder holds (``variant_NNN.csv``, ``family.json``,
    ``family.png``): a folder of only such files is an older family that a new one may replace whole."""
    return file_name in ("family.json", "family.png") or re.fullmatch(r"variant_\d{3,}\.csv", file_name) is not None
