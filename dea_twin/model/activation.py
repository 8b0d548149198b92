"""The activation law: what a command does to the DEs (MODEL.md sections 4 and 11).

Two couplings, by the scene key ``electromechanics``:

- ``stiffness_drop`` (default, the paper's "equivalent stiffness" model): activation
  a_i in [0, 1] scales both DE segments of taxel i, k_DE,ij -> (1 - s a_i) k_DE,ij. A
  voltage V_i maps to a_i = (V_i / V_full)^2, the Maxwell-stress softening being
  proportional to V^2. s a_i >= 1 leaves the DE with no stiffness (pull-in): refused,
  never solved.
- ``maxwell``: the DE keeps its stiffness and carries the voltage v_i, the energy
  being the electrical enthalpy V - sum_i 1/2 C_i v_i^2 (dea_twin/model/energy.py). A
  voltage command is v itself, an activation a maps to v = V_full sqrt(a). There is no
  s a >= 1 rule: pull-in is the fold where the voltage branch ends
  (dea_twin/model/branch.py names it).

A command itself is checked and held in dea_twin/model/command.py.
"""

from __future__ import annotations

import numpy as np

from .errors import CommandError, PullInError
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


def de_voltage(activation: np.ndarray, scene: Scene,
               voltage: np.ndarray | None = None) -> np.ndarray:
    """(N,) the DE voltages [V] of a command: ``voltage`` as given, or V_full sqrt(a_i)
    of the activations (N,) (CommandError for an a_i < 0). The field of the breakdown
    rule uses it under either coupling; under ``maxwell`` it is what the enthalpy takes."""
    if voltage is not None:
        return np.asarray(voltage, dtype=float)
    a = np.asarray(activation, dtype=float)
    if np.any(a < 0):
        i = int(np.flatnonzero(a < 0)[0])
        raise CommandError(f'taxel {i + 1}: activation {float(a[i])!r} < 0 has no voltage '
                           '(v = V_full sqrt(a))')
    return scene.full_activation_voltage * np.sqrt(a)


def coupling(activation: np.ndarray, scene: Scene, voltage: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray | None]:
    """What a command (activations (N,), voltage (N,) [V] or None) does to the DEs under the
    scene's ``electromechanics``: (k_de (N, 2) [N/m], v (N,) [V] or None), the arguments
    of :class:`~dea_twin.model.energy.Energy`. ``stiffness_drop``: the softened
    stiffnesses, no voltage (PullInError where s a_i >= 1). ``maxwell``: the unscaled
    stiffnesses and the DE voltages, None when every one is 0 (then the energy is the
    old model exactly)."""
    if scene.electromechanics != 'maxwell':
        return effective_de_stiffness(activation, scene, voltage), None
    v = de_voltage(activation, scene, voltage)
    k = scene.de_stiffness
    return np.column_stack((k, k)), (v if np.any(v) else None)
