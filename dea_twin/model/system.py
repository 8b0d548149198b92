"""The static physics of one scene: its geometry and the energies it gives (MODEL.md 1-4).

A :class:`System` is the *problem* (cf. scipy's problem/solver split, PyElastica's
system/stepper split): it knows the scene, its geometry and how a command becomes an
:class:`~dea_twin.model.energy.Energy`; it holds no state and solves nothing. The
ways a system is advanced (the static solve of :mod:`dea_twin.model.static`, the
time steppers of :mod:`dea_twin.model.dynamics`) take it as an argument.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from . import kernels
from .activation import coupling, effective_de_stiffness
from .energy import Energy
from .geometry import Geometry
from .scene import Scene


class System:
    """The physics of ``scene``: geometry (clamps, state (b), anchors) and energies.

    scene: a validated :class:`Scene`. Immutable: a changed scene is a new System.
    """

    def __init__(self, scene: Scene):
        if not isinstance(scene, Scene):
            raise TypeError(f'scene must be a dea_twin.Scene, got {type(scene).__name__}')
        self.scene = scene
        self.geometry = Geometry(scene)

    @property
    def n(self) -> int:
        """Number of coordinates, 9N - 2."""
        return self.geometry.layout.size

    def energy(self, activation: np.ndarray, voltage: np.ndarray | None = None, *,
               bias_free_length: np.ndarray | None = None,
               gravity_scale: float = 1.0) -> Energy:
        """V(q) at activations (N,) (MODEL.md 3-4); PullInError where s a_i >= 1.

        voltage: (N,) [V] when the command was a voltage (named in a pull-in error).
        bias_free_length: (N,) d_i0 [m] instead of the scene's (the cold start's path).
        gravity_scale: the fraction of the scene's g to apply (the cold start's path).
        Under ``electromechanics: maxwell`` (MODEL.md 11) the energy is the enthalpy
        Pi = V - sum_i 1/2 C_i v_i^2 at the DE voltages v (the voltage, or
        V_full sqrt(a)), with unscaled DE stiffnesses and no s a >= 1 rule
        (:func:`~dea_twin.model.activation.coupling`).
        """
        if self.scene.electromechanics == 'maxwell':
            return self._maxwell_energy(activation, voltage, bias_free_length, gravity_scale)
        if bias_free_length is not None or gravity_scale != 1.0:
            return Energy(self.geometry, effective_de_stiffness(activation, self.scene, voltage),
                          bias_free_length=bias_free_length, gravity_scale=gravity_scale)
        # A command (the warm update's path): the template's tables with the DE column
        # pair k_DE,i (1 - s a_i) put in, its packed arrays shared.
        s, t = self.scene, self.template
        a = np.asarray(activation, dtype=float)
        if a.shape != (s.n,):
            raise ValueError(f'activation has shape {a.shape}, expected ({s.n},)')
        k = t.k.copy()
        if not kernels.soften(k, s.de_stiffness, s.activation_drop, a) < 1.0:
            effective_de_stiffness(activation, s, voltage)      # raises PullInError, named
        return Energy(self.geometry, None, stiffness=k, like=t)

    def _maxwell_energy(self, activation, voltage, bias_free_length, gravity_scale) -> Energy:
        s = self.scene
        a = np.asarray(activation, dtype=float)
        if a.shape != (s.n,):
            raise ValueError(f'activation has shape {a.shape}, expected ({s.n},)')
        k_de, v = coupling(a, s, voltage)
        if bias_free_length is not None or gravity_scale != 1.0:
            return Energy(self.geometry, k_de, bias_free_length=bias_free_length,
                          gravity_scale=gravity_scale, voltage=v)
        t = self.template                   # unscaled stiffnesses: its table as it is
        return Energy(self.geometry, None, stiffness=t.k.copy(), like=t, voltage=v)

    @cached_property
    def template(self) -> Energy:
        """The energy at zero activation, its packed arrays built: what the energies of
        commands share (all but the stiffness table; see :meth:`energy`). Never written
        to."""
        e = Energy(self.geometry, effective_de_stiffness(np.zeros(self.scene.n), self.scene))
        if kernels.backend() == 'numba' and kernels.supports(e):
            e.packed()
        return e
