"""The reference state (c) of a scene: the cold start and the warm re-solve (MODEL.md Fig. 2).

    ref = solve_reference(system, solver, options, None)     # cold start from nothing
    ref = solve_reference(system, solver, options, old.q)    # warm, after a key changed

State (c) is the array at rest at the zero command: the membrane over the spacers on
their bias springs, under gravity. From nothing it is found along a load path
(:func:`cold_start`); after a parameter change of the same array it is warm-started
from the old reference (a change followed continuously, as on hardware). Either way
the answer is a verified minimum, or :class:`EquilibriumError`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from .errors import EquilibriumError
from .geometry import BLOCK, Q_GY, Q_TH
from .state import State
from .static import SolveOptions, StaticSolver
from .status import Status
from .system import System
from .trust_region import SolveResult
from .validity import check as check_validity, wrap_angle

# Iteration budget of one load step of the cold start: a step that passes a fold
# (a long array tipping over) travels far, unlike a warm update.
COLD_START_ITERATIONS = 1000
# A cold start whose assembled load path ends in a state that breaks a physical-validity
# rule also tries the path from state (b) on scenes up to this size (that path costs
# tens of trust-region steps: a second at N = 100).
ASSEMBLY_RETRY_TAXELS = 20
# The trust radius (units of L_ref, RMS per taxel) of the first solve from the assembled
# predictor.
ASSEMBLED_STEP = 1.0


def solve_reference(system: System, solver: StaticSolver, options: SolveOptions,
                    q0: np.ndarray | None) -> State:
    """State (c) of ``system``: warm-started from q0 (n,), or with q0 None the cold start
    from (b). Strokes of later states are measured from its G_iy. EquilibriumError when
    it is not solved."""
    zero = np.zeros(system.scene.n)
    if q0 is None:
        result = cold_start(system, solver, options)
    else:
        result = solver.solve(system, system.energy(zero), q0, options.replace(fidelity='full'))
    if result.ok:
        # A spacer turned by whole turns on the way is the same configuration (V
        # sees theta only through C_i and D_i): keep q's angles in (-pi, pi].
        th = result.x[Q_TH::BLOCK]
        if np.any(np.abs(th) > np.pi):
            x = result.x.copy()
            x[Q_TH::BLOCK] = wrap_angle(th)
            result = dataclasses.replace(result, x=x, start=None)   # its move is void
    if not result.ok:
        s = system.scene
        if s.membrane_model == 'gent' and result.status == Status.NOT_FINITE:
            raise EquilibriumError(
                "reference state (c) not solved: with membrane_model 'gent' a segment is "
                f'stretched past locking (de_locking {s.de_locking:g}, silicone_locking '
                f'{s.silicone_locking:g}, prestretch {s.prestretch:g} m); raise the locking '
                'parameters or lower the prestretch', result)
        residual = (f', residual {result.residual:.3g} N' if np.isfinite(result.residual)
                    else '')
        raise EquilibriumError(f'reference state (c) not solved: {result.message} '
                               f'(after {result.iterations} iterations{residual})', result)
    return State(q=result.x, activation=zero, voltage=None, result=result,
                 geometry=system.geometry, reference_y=result.x[Q_GY::BLOCK].copy())


def cold_start(system: System, solver: StaticSolver, options: SolveOptions) -> SolveResult:
    """State (c) by a cold start (MODEL.md Fig. 2 b -> c), along one of two load paths.

    1. **Assembled** (:meth:`Geometry.assembled`): the spacers level on their springs
       at the free length, the membrane laid over them; solved without gravity (a
       few Newton steps, O(N) each), then gravity ramped in from 0 in load steps.
    2. **From state (b)**, when 1 ends in no verified minimum, or in one that breaks a
       physical-validity rule (dea_twin/model/validity.py) on a scene small enough
       (N <= ASSEMBLY_RETRY_TAXELS) to try the other path: each bias spring spans
       |G_i - H_i| = w in (b); its free length is raised from w to d_i0 in load
       steps, gravity ramped in with it, so the spacers are pushed up as the springs
       are put in. A direct Newton solve from (b) sees compressed springs (an
       indefinite Hessian); on long arrays, with gravity at full strength from the
       start, it slides down a soft collective mode to spacers hanging below their
       anchors (70 taxels: 42 of them).

    The verified, physical answer of the two is kept (the first path's when both
    are, or neither is). Every load step is warm-started from the last; a step that
    fails is halved; each step's answer is a stationary point without negative
    curvature, the last one a verified minimum. (The intermediate ones may be
    neutral: a compressed membrane without gravity passes through states where a
    junction's segments carry no tension, a zero mode; the strict pivot floor of
    the certificate is kept for state (c) itself.)
    """
    scene, geometry = system.scene, system.geometry
    zero = np.zeros(scene.n)
    d_b = np.full(scene.n, scene.bias_anchor_depth)
    d_c = scene.bias_free_length
    has_gravity = system.energy(zero).gravity_gradient is not None
    first = load_path(
        system, solver, options, geometry.assembled(),
        lambda lam: system.energy(zero, gravity_scale=lam),
        start=0.0 if has_gravity else 1.0, first_step=1.0)
    if first is not None and first.ok and (
            scene.n > ASSEMBLY_RETRY_TAXELS or _physical(system, first)):
        return first
    second = load_path(
        system, solver, options, geometry.q_flat,
        lambda lam: system.energy(zero, bias_free_length=d_b + lam * (d_c - d_b),
                                  gravity_scale=lam),
        start=None)
    if first is None or not first.ok:
        return second
    return second if second.ok and _physical(system, second) else first


def _physical(system: System, result: SolveResult) -> bool:
    geometry = system.geometry
    return check_validity(system.scene, geometry.points(result.x), geometry.bias_anchor).physical


def load_path(system: System, solver: StaticSolver, options: SolveOptions, q: np.ndarray,
              energy_at: Callable[[float], Any], start: float | None,
              first_step: float = 0.25) -> SolveResult | None:
    """Solve energy_at(lam) for lam from ``start`` (None: from the first load step)
    to 1 in load steps (the first one ``first_step``), each warm-started from the
    last, from q (n,); the last step's result."""
    step = options.replace(fidelity='full', pivot_floor=0.0,
                           max_iter=max(options.max_iter, COLD_START_ITERATIONS))
    last = step.replace(pivot_floor=options.pivot_floor)
    lam, dlam, result = 0.0, first_step, None
    if start is not None:
        # The strict certificate and a trust radius of ASSEMBLED_STEP first: the
        # compiled Newton path then takes it (the first Newton step from the
        # assembled predictor, the outer spacers tilting, is ~0.5 L_ref: a few us at
        # N = 3 where the trust region takes a few hundred); else as a load step.
        energy = energy_at(start)
        result = solver.solve(system, energy, q,
                              last.replace(max_step=max(options.max_step, ASSEMBLED_STEP)))
        if not result.ok and start < 1.0:
            result = solver.solve(system, energy, q, step)
        if not result.ok or start >= 1.0:
            return result
        q, lam = result.x, start
    while lam < 1.0:
        trial = min(1.0, lam + dlam)
        result = solver.solve(system, energy_at(trial), q, step if trial < 1.0 else last)
        if result.ok:
            q, lam, dlam = result.x, trial, min(2.0 * dlam, 0.5)
        elif dlam > 1.0 / 64:
            dlam *= 0.5
        else:
            break
    return result
