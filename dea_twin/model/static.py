"""The static solve: one typed options object and the solver every static path goes through.

:class:`SolveOptions` holds what a solve is asked to do (tolerance, iteration limit,
trust radius, fidelity level, positive-definiteness floor); :class:`StaticSolver`
advances a :class:`~dea_twin.model.system.System` to a minimum of one of its
energies. :class:`~dea_twin.model.twin.Twin` owns one of each, and every static path
(the reference state, commands, reconfigure and its re-walks, the node, the bench)
calls :meth:`StaticSolver.solve`, or, for the energy of a command,
:meth:`StaticSolver.solve_command` (the same solve; at fidelity 'full' the command's
energy is made inside the compiled call, the warm update's path: no Energy object is
built unless the trust region takes over); the fidelity levels behind them are in
:mod:`dea_twin.model.fidelity`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from . import fidelity
from .energy import Energy
from .linalg import PIVOT_FLOOR
from .scene import Scene
from .trust_region import SolveResult
from .system import System


@dataclass(frozen=True)
class SolveOptions:
    """What one static solve is asked to do.

    tol: largest Newton correction at convergence, relative to the mean l_DE0.
    max_iter: iteration limit. max_step: initial trust radius (RMS over taxels), in
    units of the mean l_DE0. fidelity: 'full' | 'linear' | 'reduced' | 'auto'
    (:mod:`dea_twin.model.fidelity`). pivot_floor: of the positive-definiteness
    certificate (0 accepts a neutral stationary point; only the cold start's
    intermediate load steps ask for that).
    """

    tol: float = 1e-10
    max_iter: int = 100
    max_step: float = 0.25
    fidelity: str = 'full'
    pivot_floor: float = PIVOT_FLOOR

    def __post_init__(self):
        if not (self.tol > 0 and self.max_iter >= 1 and self.max_step > 0):
            raise ValueError(f'tol={self.tol!r}, max_iter={self.max_iter!r}, '
                             f'max_step={self.max_step!r} must be > 0')
        if self.fidelity not in fidelity.LEVELS:
            raise ValueError(f'fidelity {self.fidelity!r} must be one of {fidelity.LEVELS}')

    @classmethod
    def of(cls, scene: Scene, max_step: float = 0.25) -> 'SolveOptions':
        """The options a scene asks for (solver_tolerance, max_iterations, fidelity)."""
        return cls(tol=scene.solver_tolerance, max_iter=scene.max_iterations,
                   max_step=max_step, fidelity=scene.fidelity)

    def replace(self, **changes) -> 'SolveOptions':
        return dataclasses.replace(self, **changes)


class StaticSolver:
    """The static stepper: from q0 to an equilibrium of one energy of a system."""

    def solve(self, system: System, energy: Energy, q0: np.ndarray, options: SolveOptions,
              reference_q: np.ndarray | None = None) -> SolveResult:
        """Minimise ``energy`` (of ``system``) from q0 (n,) as ``options`` say.

        reference_q: (n,) the system's reference state (c), where 'auto' bounds what
        it may neglect; without one 'auto' solves the full model.
        """
        o = options
        level = o.fidelity
        if level == 'full':          # the default, first
            return fidelity.solve_full(energy, q0, tol=o.tol, max_iter=o.max_iter,
                                       max_step=o.max_step, pivot_floor=o.pivot_floor)
        if level == 'auto':
            level = ('full' if reference_q is None
                     else fidelity.choose(system, reference_q, o.tol))
            finish = True
        else:
            finish = False
        if level == 'linear':
            return fidelity.solve_linear(energy, q0, tol=o.tol)
        kw = dict(tol=o.tol, max_iter=o.max_iter, max_step=o.max_step)
        if level == 'full':
            return fidelity.solve_full(energy, q0, pivot_floor=o.pivot_floor, **kw)
        # 'reduced' holds the mirror-fixed rotation; 'auto' only drops gravity (see
        # fidelity's module docstring: the pin saves nothing there).
        pins = fidelity.mirror_pins(energy) if not finish else fidelity.NO_PINS
        return fidelity.solve_reduced(energy, q0, finish=finish, pins=pins, **kw)

    def solve_command(self, system: System, activation: np.ndarray, voltage: np.ndarray | None,
                      q0: np.ndarray, options: SolveOptions,
                      reference_q: np.ndarray | None = None) -> SolveResult:
        """:meth:`solve` of the energy of a command, system.energy(activation, voltage) (N,)
        (voltage [V] or None: named in a pull-in error): the warm update's path. At
        fidelity 'full' the energy is made inside the compiled solve
        (:func:`dea_twin.model.fidelity.solve_command`); the same answer either way."""
        o = options
        if o.fidelity == 'full' and o.pivot_floor == PIVOT_FLOOR:
            return fidelity.solve_command(system, activation, voltage, q0, tol=o.tol,
                                          max_iter=o.max_iter, max_step=o.max_step)
        return self.solve(system, system.energy(activation, voltage), q0, o, reference_q)
