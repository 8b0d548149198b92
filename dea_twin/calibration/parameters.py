"""The free parameters of a fit: scene keys, each one value or one value per taxel.

``--free de_stiffness,bias_stiffness:per_taxel`` names them. A fit moves x, the free
values in fit space: log(value) for a 'positive' key (a stiffness is fitted by its
order of magnitude, and stays positive), the value itself otherwise; bounds come from
the key's table entry (dea_twin/model/scene.py, ``Key.bounds``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.errors import SceneError
from ..model.scene import GLOBAL, JUNCTION, Key, Scene, check_key_name
from .errors import CalibrationError

NUMERIC = ('positive', 'nonnegative', 'finite', 'fraction')
"""The key rules a fit can move (counts, choices and flags are not continuous)."""


@dataclass(frozen=True)
class FreeParameter:
    """One fitted number: ``key`` as a whole (index None: every taxel gets the one value)
    or its entry ``index`` (0-based) of a per-taxel or per-junction key."""

    key: Key
    index: int | None = None

    @property
    def name(self) -> str:
        """The key, or ``key_i`` with i 1-based."""
        return self.key.name if self.index is None else f'{self.key.name}_{self.index + 1}'

    @property
    def log(self) -> bool:
        """Fitted as log(value): a 'positive' key."""
        return self.key.rule == 'positive'

    def value(self, scene: Scene) -> float:
        """The scene's value (the mean over the taxels for a shared value of a per-taxel key)."""
        v = getattr(scene, self.key.name)
        if self.key.shape == GLOBAL:
            return float(v)
        return float(np.mean(v)) if self.index is None else float(np.asarray(v)[self.index])

    def to_x(self, value: float) -> float:
        return math.log(value) if self.log else float(value)

    def from_x(self, x: float) -> float:
        return math.exp(x) if self.log else float(x)

    def bounds_x(self) -> tuple[float, float]:
        lo, hi = self.key.bounds
        if self.key.rule == 'fraction':
            hi = 1.0
        return (self.to_x(lo), self.to_x(hi)) if self.log else (float(lo), float(hi))


def parse_free(names: list[str] | str, scene: Scene) -> tuple[FreeParameter, ...]:
    """The free parameters named by ``names`` (comma-separated text or a list; ``key`` or
    ``key:per_taxel``), for ``scene``; CalibrationError naming the first bad one."""
    items = names.split(',') if isinstance(names, str) else list(names)
    out: list[FreeParameter] = []
    for item in (i.strip() for i in items):
        if not item:
            continue
        name, _, mode = item.partition(':')
        if mode not in ('', 'per_taxel'):
            raise CalibrationError(f'--free {item!r}: the only suffix is :per_taxel')
        try:
            key = check_key_name(name)
        except SceneError as e:            # an unknown key, with its "did you mean"
            raise CalibrationError(f'--free {name!r}: {e}') from None
        if key.rule not in NUMERIC:
            raise CalibrationError(f"--free {name!r}: scene key '{name}' is a {key.rule}, not a "
                                   'number a fit can move')
        if mode:
            if key.shape == GLOBAL:
                raise CalibrationError(f"--free {item!r}: scene key '{name}' has one value "
                                       'for the array, not one per taxel')
            size = scene.n - 1 if key.shape == JUNCTION else scene.n
            out += [FreeParameter(key, i) for i in range(size)]
        else:
            out.append(FreeParameter(key))
    if not out:
        raise CalibrationError('--free names no parameter')
    names_seen = [p.name for p in out]
    keys_whole = {p.key.name for p in out if p.index is None}
    for p in out:
        if names_seen.count(p.name) > 1 or (p.index is not None and p.key.name in keys_whole):
            raise CalibrationError(f'--free names {p.key.name!r} twice')
    for p in out:
        v = p.value(scene)
        if p.log and not v > 0:
            raise CalibrationError(f'--free {p.name}: the start value {v!r} must be > 0')
    return tuple(out)


def overrides(params: tuple[FreeParameter, ...], x: np.ndarray, scene: Scene) -> dict:
    """Scene overrides that put the values of x (fit space) into ``scene``."""
    out: dict = {}
    for p, xi in zip(params, x):
        v = p.from_x(float(xi))
        if p.index is None:
            out[p.key.name] = v
        else:
            arr = out.get(p.key.name)
            if arr is None:
                arr = list(np.asarray(getattr(scene, p.key.name), dtype=float))
            arr[p.index] = v
            out[p.key.name] = arr
    return out


def start(params: tuple[FreeParameter, ...], scene: Scene) -> np.ndarray:
    """x of the scene's own values, clipped into the bounds."""
    x = np.array([p.to_x(p.value(scene)) for p in params])
    lo, hi = np.array([p.bounds_x() for p in params]).T
    return np.clip(x, lo, hi)

