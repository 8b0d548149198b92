"""Activation and voltage commands (MODEL.md section 4).

The paper's "equivalent stiffness" model: activation a_i in [0, 1] scales both DE
segments of taxel i, k_DE,ij -> (1 - s a_i) k_DE,ij. A voltage V_i maps to
a_i = (V_i / V_full)^2, the Maxwell-stress softening being proportional to V^2.
s a_i >= 1 leaves the DE with no stiffness (pull-in): refused, never solved.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .errors import CommandError, PullInError
from .kernels import bounds
from .scene import Scene, shown


def as_floats(values, what: str) -> np.ndarray:
    """``values`` as a float array, or CommandError "{what} ... is not a list of numbers":
    text, booleans, None and objects are not numbers (np.asarray would take '4000')."""
    try:
        raw = np.asarray(values)
        if raw.dtype.kind not in 'iuf':
            raise TypeError
        return raw.astype(float)
    except (TypeError, ValueError, OverflowError):
        raise CommandError(f'{what} {shown(values)} is not a list of numbers') from None


def _command(values, n: int, name: str) -> tuple[np.ndarray, float, float]:
    """(a (n,) float, min, max): ``values`` as a finite float array, or CommandError naming
    the problem. One compiled pass finds both bounds and any NaN; inf shows in them."""
    a = as_floats(values, f'{name} command')
    if a.ndim != 1:     # [[0, 3000, 0]] was 'has 3 values, the scene has 3 taxels'
        raise CommandError(f'{name} command of shape {a.shape} is not a flat list of {n} '
                           'numbers')
    if a.shape[0] != n:
        raise CommandError(f'{name} command has {a.size} values, the scene has {n} taxels')
    lo, hi = bounds(a)
    if not (-np.inf < lo and hi < np.inf):
        i = int(np.flatnonzero(~np.isfinite(a))[0])
        raise CommandError(f'{name} command: taxel {i + 1} value {float(a[i])!r} is not finite')
    return a, lo, hi


def as_command(values: Sequence[float] | np.ndarray, n: int, name: str) -> np.ndarray:
    """``values`` as a finite float array of shape (n,), or CommandError naming the problem."""
    return _command(values, n, name)[0]


def voltage_command(voltage, scene: Scene) -> tuple[np.ndarray, np.ndarray, float]:
    """(v (N,) [V], a (N,) = (v / V_full)^2, max a): a checked voltage command."""
    v, lo, hi = _command(voltage, scene.n, 'voltage')
    if not (lo >= 0 and hi <= scene.max_voltage):
        i = int(np.flatnonzero((v < 0) | (v > scene.max_voltage))[0])
        raise CommandError(f'voltage command: taxel {i + 1} value {float(v[i])!r} V is outside '
                           f'[0, max_voltage={scene.max_voltage!r}] V')
    full = scene.full_activation_voltage
    return v, (v / full) ** 2, (hi / full) ** 2


def activation_command(activation, scene: Scene, name: str = 'activation'
                       ) -> tuple[np.ndarray, float]:
    """(a (N,), max a): a checked activation command, each a_i in [0, 1]."""
    a, lo, hi = _command(activation, scene.n, name)
    if not (lo >= 0 and hi <= 1):
        i = int(np.flatnonzero((a < 0) | (a > 1))[0])
        raise CommandError(f'{name} command: taxel {i + 1} value {float(a[i])!r} is outside [0, 1]')
    return a, hi


def activation_from_voltage(voltage: Sequence[float] | np.ndarray, scene: Scene) -> np.ndarray:
    """a_i = (V_i / V_full)^2 for V_i in [0, max_voltage] [V]; (N,) activations."""
    return voltage_command(voltage, scene)[1]


def check_activation(activation: Sequence[float] | np.ndarray, scene: Scene,
                     name: str = 'activation') -> np.ndarray:
    """Activations as (N,), each >= 0, each <= 1 for an activation command."""
    return activation_command(activation, scene, name)[0]


def effective_de_stiffness(activation: np.ndarray, scene: Scene,
                           voltage: np.ndarray | None = None) -> np.ndarray:
    """(N, 2) k_DE,ij (1 - s a_i) [N/m]; PullInError where s a_i >= 1."""
    drop = scene.activation_drop * np.asarray(activation, dtype=float)
    if not drop.max() < 1.0:
        i = int(np.flatnonzero(~(drop < 1.0))[0])         # NaN too
        cause = (f'voltage {float(voltage[i])!r} V' if voltage is not None
                 else f'activation {float(activation[i])!r}')
        v_pull = scene.full_activation_voltage / np.sqrt(scene.activation_drop)
        raise PullInError(f'taxel {i + 1}: {cause} gives s*a = {drop[i]:.3g} >= 1, the DE '
                          f'would lose all stiffness (pull-in at {v_pull:.6g} V)')
    k1 = scene.de_stiffness * (1.0 - drop)
    return np.column_stack((k1, k1))
