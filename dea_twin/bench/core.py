"""Solve time and iterations of the core: cold start (reference state c) and warm updates.

Every number is a median over repeats measured in one run, so ratios between rows
are fair even on a shared, noisy machine.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass

import numpy as np

from ..model.scene import load_scene
from ..model.twin import Twin


@dataclass(frozen=True)
class CoreTiming:
    """One scene size. Times in seconds (medians), iterations of the median-time solve."""

    taxels: int
    coordinates: int
    cold_time: float
    cold_iterations: int
    warm_time: float
    warm_iterations: float
    residual: float


def scene_for(n: int):
    """N taxels with the nominal per-segment pre-strain (d scales with N), no gravity:
    under gravity a long array tips over (docs/PHYSICS.md), which is not a timing case."""
    return load_scene(None, taxels=n, prestretch=0.01 * n / 3, gravity=0.0 if n > 3 else 9.81)


def time_core(n: int, repeats: int = 5, updates: int = 20) -> CoreTiming:
    scene = scene_for(n)
    cold = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        twin = Twin(scene)
        cold.append(time.perf_counter() - t0)
    warm, iters, residual = [], [], 0.0
    g = np.random.default_rng(0)
    for k in range(updates):
        command = np.zeros(n)
        command[g.integers(n)] = g.uniform(0.2, 1.0)
        t0 = time.perf_counter()
        state = twin.update(activation=command)
        warm.append(time.perf_counter() - t0)
        if not state.ok:
            raise RuntimeError(f'N={n}: warm update {k} not a verified minimum: {state.message}')
        iters.append(state.iterations)
        residual = max(residual, state.residual)
    return CoreTiming(n, 9 * n - 2, statistics.median(cold), twin.reference.iterations,
                      statistics.median(warm), statistics.median(iters), residual)


def markdown(rows: list[CoreTiming]) -> str:
    lines = ['| N | coordinates | cold start (c) [ms] | last load step iterations | '
             'warm update [ms] | warm iterations (median) | max residual [N] |',
             '|---:|---:|---:|---:|---:|---:|---:|']
    for r in rows:
        lines.append(f'| {r.taxels} | {r.coordinates} | {r.cold_time * 1e3:.2f} | '
                     f'{r.cold_iterations} | {r.warm_time * 1e3:.3f} | {r.warm_iterations:g} | '
                     f'{r.residual:.1e} |')
    return '\n'.join(lines)
