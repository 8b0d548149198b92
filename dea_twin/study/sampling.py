"""Sampling: the scenes of a study, drawn deterministically from its seed, and their order.

Drawn variables take probabilities u in (0, 1)^d, one column per drawn value (a
per-taxel variable has N columns), from ``numpy.random.default_rng(seed)`` (Monte
Carlo) or ``scipy.stats.qmc.LatinHypercube`` (Latin hypercube), and map them through
each distribution's inverse CDF. Grids multiply the draws: every grid point gets the
same ``samples`` draws (common random numbers, so grid points compare without
sampling noise). Scene ``s = g * samples + j`` is draw ``j`` at grid point ``g``
(C order over the grids, in the order the study file names them).

Solve order: the scenes are walked in a snake (boustrophedon) order over the grid,
and, within a grid point, along the first principal axis of the draws; the walk is
cut into chunks of consecutive scenes, and with `warm_start: true` each chunk is walked
along a nearest-neighbour tour (in the worker), so that each solve starts from a
neighbour in parameter space; cold starts are independent of the order.
The order depends only on the study and the chunk size, never on scheduling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .errors import StudyError
from .spec import KEY_BY_NAME, Study, Variable, breaks_rule

# Default chunk: about this many taxel-solves' worth of scenes (N = 3: 1000, the cap;
# N = 100: 200). A chunk's fixed cost (its table, digest and Parquet file: ~7 columns
# per taxel) grows with N as a scene's solve does, ~40 scenes' worth at any N
# (measured at N = 100: ~150 ms a chunk against 3.7 ms a scene), so a chunk of
# 2000 / N scenes (20 at N = 100) cost 3x the loop per scene; 20000 / N keeps it
# within ~20 %.
CHUNK_TAXELS = 20_000
CHUNK_MIN, CHUNK_MAX = 64, 1000
# ... but up to this many chunks (of CHUNK_MIN or more), so that workers share a small study.
MIN_CHUNKS = 16


@dataclass(frozen=True)
class Samples:
    """Every variable's values for every scene of a study.

    values: key -> (scenes,) for a scalar variable (float, or str/bool for a word
    key), (scenes, size) for a per-taxel one [SI unit of the key].
    unit: (scenes, d) coordinates in [0, 1] (probabilities of the draws, grid indices
    scaled to [0, 1]) that define the neighbours of a scene.
    """

    study: Study
    values: Mapping[str, np.ndarray]
    unit: np.ndarray

    @property
    def scenes(self) -> int:
        return self.unit.shape[0]

    def overrides(self, s: int) -> dict[str, Any]:
        """Scene keys of scene s, as ``Scene.replace`` takes them."""
        return overrides_of(self.study.variables, {k: v[s] for k, v in self.values.items()})


def overrides_of(variables: tuple[Variable, ...], row: Mapping[str, Any]) -> dict[str, Any]:
    """{key: float, word or list of floats} from one scene's values."""
    out = {}
    for v in variables:
        x = row[v.key]
        if v.per_taxel:
            out[v.key] = [float(e) for e in x]
        elif isinstance(x, (np.floating, float)):
            out[v.key] = float(x)
        elif isinstance(x, np.bool_):
            out[v.key] = bool(x)
        else:
            out[v.key] = x.item() if isinstance(x, np.generic) else x
    return out


def probabilities(study: Study) -> np.ndarray:
    """(samples, d) probabilities in (0, 1) of the drawn values, from the seed."""
    d = sum(v.size for v in study.drawn)
    rng = np.random.default_rng(study.seed)
    if d == 0:
        return np.zeros((study.samples, 0))
    if study.method == 'latin_hypercube':
        from scipy.stats import qmc
        u = qmc.LatinHypercube(d=d, rng=rng).random(study.samples)
    else:
        u = rng.random((study.samples, d))
    # rng.random may return exactly 0, where a normal's inverse CDF is -inf.
    return np.clip(u, np.finfo(float).tiny, np.nextafter(1.0, 0.0))


def _check_rule(study: Study, v: Variable, x: np.ndarray) -> None:
    """Every draw obeys its key's rule and bounds (spec.breaks_rule), or StudyError
    naming the key."""
    bad, text = breaks_rule(KEY_BY_NAME[v.key], x)
    if bad.any():
        j = int(np.argwhere(bad)[0][0])
        n_bad = int(bad.any(axis=1).sum())
        raise StudyError(f"study file '{study.path}': variable '{v.key}': {n_bad} of "
                         f'{x.shape[0]} draws of {v.distribution} break the rule of the scene '
                         f'key (value must be {text}), e.g. draw {j}: {x[bad][0]:g}')


def draw(study: Study) -> Samples:
    """All scenes of the study (deterministic in the seed). Raises StudyError when a
    draw breaks its key's rule (e.g. a normal that reaches a negative stiffness)."""
    u = probabilities(study)
    shape = study.grid_shape
    n_grid = math.prod(shape)
    s_draws = study.samples
    idx = np.indices(shape).reshape(len(shape), -1).T if shape else np.zeros((1, 0), int)
    values: dict[str, np.ndarray] = {}
    col = 0
    for v in study.variables:
        if v.distribution is not None:
            x = v.distribution.ppf(u[:, col:col + v.size])
            col += v.size
            _check_rule(study, v, x)
            x = np.tile(x, (n_grid, 1))
        else:
            k = study.gridded.index(v)
            points = np.empty(len(v.grid), dtype=object)
            points[:] = list(v.grid)
            chosen = points[idx[:, k]]
            if v.per_taxel:
                x = np.array([list(p) for p in chosen], dtype=float)
            elif all(isinstance(p, float) for p in v.grid):
                x = chosen.astype(float)[:, None]
            else:
                x = chosen[:, None]
            x = np.repeat(x, s_draws, axis=0)
        values[v.key] = x if v.per_taxel else x[:, 0]
    grid_unit = idx / np.maximum(np.array(shape, float) - 1, 1) if shape else idx.astype(float)
    unit = np.hstack([np.repeat(grid_unit, s_draws, axis=0), np.tile(u, (n_grid, 1))])
    return Samples(study=study, values=values, unit=unit)


def default_chunk_size(study: Study) -> int:
    """Scenes per chunk when the study file and the command line give none."""
    k = int(np.clip(round(CHUNK_TAXELS / study.n), CHUNK_MIN, CHUNK_MAX))
    return min(k, max(CHUNK_MIN, math.ceil(study.scenes / MIN_CHUNKS)))


def _snake(idx: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Position of each grid multi-index (rows of idx) on a boustrophedon walk, where
    consecutive positions differ by one step of one grid."""
    pos = np.zeros(idx.shape[0], dtype=np.int64)
    for k, n in enumerate(shape):
        digit = np.where(pos % 2 == 1, n - 1 - idx[:, k], idx[:, k])
        pos = pos * n + digit
    return pos


def solve_order(samples: Samples) -> np.ndarray:
    """(scenes,) scene indices in the order they are walked (before chunking)."""
    study = samples.study
    shape = study.grid_shape
    n_grid, s_draws = math.prod(shape), study.samples
    idx = np.indices(shape).reshape(len(shape), -1).T if shape else np.zeros((1, 0), int)
    grid_pos = _snake(idx, shape)
    u = samples.unit[:s_draws, len(shape):]
    if u.shape[1] and s_draws > 1:
        c = u - u.mean(axis=0)
        axis = np.linalg.svd(c, full_matrices=False)[2][0]
        axis = axis * np.sign(axis[np.argmax(np.abs(axis))])   # a sign of its own
        draw_rank = np.argsort(np.argsort(c @ axis, kind='stable'), kind='stable')
    else:
        draw_rank = np.arange(s_draws)
    g = np.repeat(np.arange(n_grid), s_draws)
    rank = np.tile(draw_rank, n_grid)
    rank = np.where(grid_pos[g] % 2 == 1, s_draws - 1 - rank, rank)
    return np.lexsort((rank, grid_pos[g]))


def tour(unit: np.ndarray) -> np.ndarray:
    """A greedy nearest-neighbour tour through the rows of unit (m, d), from row 0:
    the solve order of a warm-started chunk. O(m^2): ~10 ms for m = 667, so it runs in
    the worker with its chunk, not for every chunk in the client (1500 chunks of a 1e6
    scene study: 15 s of the client's time before the first task)."""
    from scipy.spatial.distance import cdist
    m = unit.shape[0]
    if m <= 2 or unit.shape[1] == 0:
        return np.arange(m)
    dist = cdist(unit, unit)
    seen = np.zeros(m, bool)
    out = np.empty(m, dtype=np.int64)
    i = 0
    for k in range(m):
        out[k] = i
        seen[i] = True
        if k + 1 < m:
            d = np.where(seen, np.inf, dist[i])
            i = int(np.argmin(d))
    return out


def chunks(samples: Samples, chunk_size: int) -> tuple[np.ndarray, ...]:
    """The chunks of a study: scene indices, consecutive pieces of the solve order (a
    warm-started chunk is then walked along :func:`tour`)."""
    if chunk_size < 1:
        raise StudyError(f'chunk size {chunk_size} must be >= 1')
    order = solve_order(samples)
    return tuple(order[start:start + chunk_size] for start in range(0, order.size, chunk_size))
