"""Activation and voltage commands (MODEL.md section 4).

The paper's "equivalent stiffness" model: activation a_i in [0, 1] scales both DE
segments of taxel i, k_DE,ij -> (1 - s a_i) k_DE,ij. A voltage V_i maps to
a_i = (V_i / V_full)^2, the Maxwell-stress softening being proportional to V^2.
s a_i >= 1 leaves the DE with no stiffness (pull-in): refused, never solved. A
command itself is checked and held in dea_twin/model/command.py.
"""

from __future__ import annotations

import numpy as np

from .errors import PullInError
from .scene import Scene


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
