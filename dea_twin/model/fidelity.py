"""Fidelity levels of a solve: what the twin computes for one command (scene key ``fidelity``).

``'full'`` (default)
    The full model (MODEL.md section 3), solved to ``solver_tolerance``. With the
    compiled backend a warm start first tries plain Newton steps in one compiled
    call (:func:`dea_twin.model.kernels.newton_solve`); anything that needs a trust
    region (an indefinite Hessian, a long step, a rising energy) falls back to
    :func:`dea_twin.model.trust_region.minimize` from the same start. Either way the state
    is certified the same way: a Cholesky factor of the unshifted Hessian at the
    returned point, every pivot >= ``PIVOT_FLOOR`` (1e-12) times the largest diagonal
    entry (a matrix singular to float64, a neutral mode, is not a minimum), and a
    largest Newton correction <= tol.
``'linear'``
    One tangent Newton step from ``q0`` (the last verified equilibrium) with the new
    DE stiffness: one energy evaluation and one banded Cholesky, for very high
    command rates. Its result is **not** a verified equilibrium: ``converged`` is
    False, ``ok`` is False, status :data:`LINEARISED`, ``error_estimate`` NaN (the
    Newton correction at the new point is not computed, that would cost a second
    evaluation). So :meth:`Twin.update` publishes it but keeps ``twin.state`` at the
    last verified equilibrium, and every linear update is a tangent step from there.
    Only when the step itself is below the tolerance (q0 already is an equilibrium
    of the new stiffness to tol) is the state verified: then ``x`` = q0, ``ok`` True.
``'reduced'``
    The full model without what the scene makes negligible or fixes: the gravity
    terms (V_RF and the mass terms of V_DE, V_S; linear in q, one constant force f,
    nothing in the Hessian, so dropping them shifts the minimum by dz = H^-1 f), and
    the rotation a mirror symmetry fixes (:func:`mirror_pins`: for odd N, a scene and
    a command that read the same from either clamp, the middle spacer's theta, held
    at 0). The reduced answer is then checked against the full model with one
    evaluation and one factorisation of the full model there: ``ok`` is True only when
    its Hessian is positive definite and its Newton correction <= tol (the certificate
    of 'full'); else status :data:`REDUCED_UNVERIFIED`, ``converged`` False, and
    ``error_estimate`` says how far the reduced answer is from the full equilibrium.
``'auto'``
    'reduced' without the mirror pin where the gravity shift, bounded at the reference
    state by the Newton correction |H^-1 f|_inf, is below tol / 10, else 'full'. The
    choice is re-proven on every solve by the full-model certificate above: an auto
    solve whose reduced answer fails it is finished by the full solve from there, so
    'auto' never returns an unverified state it could have verified. The mirror pin
    is exact, but auto leaves it out: it saves nothing (one coordinate of 9N - 2, which
    the full solve returns as 0 to rounding) and its certificate costs a factorisation.

Scene keys may contain a level; the node takes it as the live parameter ``fidelity``.
"""

from __future__ import annotations

import dataclasses
import time
import weakref

import numpy as np
from scipy.linalg import cho_solve_banded

from . import kernels
from .energy import Energy
from .geometry import BLOCK, Q_TH
from .scene import JUNCTION, KEYS, TAXEL
from .linalg import PIVOT_FLOOR, positive_definite_factor
from .trust_region import SolveResult, Scaling, minimize
from .status import MESSAGES, Status

CONVERGED = Status.CONVERGED

LEVELS = ('full', 'linear', 'reduced', 'auto')
LINEARISED = Status.LINEARISED
REDUCED_UNVERIFIED = Status.REDUCED_UNVERIFIED
NO_PINS = kernels.NO_PINS
AUTO_MARGIN = 0.1     # auto picks 'reduced' when the gravity shift <= AUTO_MARGIN * tol
CONVERGED_MESSAGE = MESSAGES[CONVERGED]
# SolveResult's fields in order: the fast path builds its result with positional
# arguments (matching 15 keywords costs ~0.4 us, a third of the Python around a warm
# N = 3 solve), so the order is checked here, once.
_RESULT_FIELDS = ('x', 'converged', 'stable', 'status', 'message', 'iterations', 'residual',
                  'error_estimate', 'energy', 'evaluations', 'solve_time', 'indefinite_steps',
                  'first_correction', 'hessian', 'stiffness_scale', 'start', 'moved')
if tuple(f.name for f in dataclasses.fields(SolveResult)) != _RESULT_FIELDS:
    raise ImportError('SolveResult fields changed: update fidelity._RESULT_FIELDS and '
                      'fidelity._fast_result')


class _Model(Scaling):
    """The Scaling of one geometry, with what the fast path proves about it once: the
    gravity-shift bound and the scene's part of the mirror pins; and the constants of the
    compiled command solve (kernels.command_constants)."""

    def __init__(self, energy: Energy):
        super().__init__(energy)
        self.gravity_shift: float | None = None   # |H^-1 f|_inf at the reference, L_ref units
        self.mirror_pins: np.ndarray | None = None
        self.command_constants: np.ndarray | None = None   # of solve_command, once


_MODELS: 'weakref.WeakKeyDictionary' = weakref.WeakKeyDictionary()


_last: tuple = (lambda: None, None)   # (weak reference to a geometry, its model): the last hit


def _model(geometry, energy: Energy) -> _Model:
    global _last
    last = _last                     # one read: another thread may replace it
    if last[0]() is geometry:        # the warm update's case, without a weak-key lookup
        return last[1]
    m = _MODELS.get(geometry)
    if m is None:
        m = _MODELS[geometry] = _Model(energy)
    _last = (weakref.ref(geometry), m)
    return m


def solve_full(energy: Energy, q0: np.ndarray, *, tol: float, max_iter: int, max_step: float,
               model: _Model | None = None, pins: np.ndarray = kernels.NO_PINS,
               pivot_floor: float = PIVOT_FLOOR) -> SolveResult:
    """``energy`` minimised to tol: the compiled Newton fast path, else the trust-region solver.

    pins: coordinates held at their q0 values, on the compiled path only (the
    trust-region fallback minimises over all of them). pivot_floor: of the
    certificate; a floor other than PIVOT_FLOOR (the cold start's intermediate
    steps) goes straight to the trust-region solver, which takes it.
    """
    if (kernels.backend() != 'numba' or not kernels.supports(energy)
            or pivot_floor != PIVOT_FLOOR):
        return minimize(energy, q0, tol=tol, max_iter=max_iter, max_step=max_step,
                        pivot_floor=pivot_floor)
    t0 = time.perf_counter()
    m = model or _model(energy.geometry, energy)
    fast = kernels.newton_solve(energy, q0, m.s, m.energy, m.norm_scale, tol, max_iter,
                                max_step, pins)
    return _fast_result(fast, m, t0, lambda: energy, q0, tol, max_iter, max_step)


def solve_command(system, activation: np.ndarray, voltage: np.ndarray | None, q0: np.ndarray,
                  *, tol: float, max_iter: int, max_step: float) -> SolveResult:
    """solve_full(system.energy(activation, voltage), q0, ...) for a command of ``system``
    (a System), the warm update's path: with the compiled backend the command's
    stiffness table is made in the compiled solve itself
    (:func:`kernels.newton_solve_command`), and an Energy is built only when the
    trust-region fallback needs one. The same answer, certificate and errors
    (PullInError where s a_i >= 1) as solve_full of that energy.
    """
    t0 = time.perf_counter()
    t = system.template
    m = _model(t.geometry, t)
    c = m.command_constants               # built once the kernel is known to cover t
    # (never under electromechanics 'maxwell': the compiled command solve softens the
    # DEs by s a; system.energy is then the enthalpy, which solve_full hands to the
    # compiled Newton of the energy, kernels.newton_solve)
    if kernels.backend() != 'numba' or c is None and not (
            kernels.supports(t) and system.scene.electromechanics != 'maxwell'):
        return solve_full(system.energy(activation, voltage), q0, tol=tol, max_iter=max_iter,
                          max_step=max_step)
    scene = system.scene
    if c is None:
        c = m.command_constants = kernels.command_constants(t, m.s, m.energy, m.norm_scale,
                                                            scene.activation_drop)
    a = np.asarray(activation, dtype=float)
    if a.shape != (scene.n,):
        system.energy(activation, voltage)        # raises ValueError
    fast = kernels.newton_solve_command(c, a, q0, tol, max_iter, max_step)
    if fast[0] == Status.SOFTENED_AWAY:
        system.energy(activation, voltage)        # raises PullInError, named
    return _fast_result(fast, m, t0, lambda: system.energy(activation, voltage), q0, tol,
                        max_iter, max_step)


def _fast_result(fast: tuple, m: _Model, t0: float, energy_of, q0: np.ndarray, tol: float,
                 max_iter: int, max_step: float) -> SolveResult:
    """The SolveResult of a compiled Newton solve from q0 (``fast``: newton_solve's tuple),
    or, when it did not converge, of the trust-region solver from the same start on
    energy_of() (its iterations are added): the fallback is exactly the solver the
    project had without the fast path."""
    status, q, it, ev, V, gmax, Hz, pn, first, move = fast
    if status != CONVERGED:
        r = minimize(energy_of(), q0, tol=tol, max_iter=max_iter, max_step=max_step)
        return dataclasses.replace(r, iterations=r.iterations + it,
                                   evaluations=r.evaluations + ev,
                                   solve_time=time.perf_counter() - t0)
    L = m.length
    # Positional, in _RESULT_FIELDS' order: x, converged, stable, status, message,
    # iterations, residual, error_estimate, energy, evaluations, solve_time,
    # indefinite_steps, first_correction, hessian, stiffness_scale, start, moved.
    return SolveResult(q, True, True, CONVERGED, CONVERGED_MESSAGE, it, gmax * m.stiffness * L,
                       pn * L, V, ev, time.perf_counter() - t0, 0, first * L, Hz,
                       m.stiffness, q0, move * L)


def newton_step(energy: Energy, q: np.ndarray, m: _Model):
    """One evaluation and one factorisation of ``energy`` at q: (positive definite, q plus
    the Newton step along the arcs or None, V [J], scaled gradient gz (n,), scaled band Hz
    (11, n), scaled Newton step p (n,) or None). Compiled where the kernel covers the
    energy, else numpy/LAPACK."""
    if kernels.backend() == 'numba' and kernels.supports(energy):
        pd, x, V, gz, Hz, p = kernels.tangent_step(energy, q, m.s, m.energy)
        if pd:
            return True, x, V, gz, Hz, p
        # Not positive definite (the same test as below): the kernel stopped at the
        # failing pivot, so the scaled band it wrote is partial; the path below
        # reports the whole one.
    V, g, band = energy.evaluate(q)
    gz = m.gradient(g)
    Hz = band * m.band_scale
    R = positive_definite_factor(Hz) if np.all(np.isfinite(Hz)) else None
    if R is None:
        return False, None, V, gz, Hz, None
    p = cho_solve_banded((R, False), -gz, check_finite=False)
    return True, energy.geometry.step(np.asarray(q, float), m.s * p), V, gz, Hz, p


def solve_linear(energy: Energy, q0: np.ndarray, *, tol: float,
                 model: _Model | None = None) -> SolveResult:
    """One tangent Newton step from q0 (see the module docstring for its flags)."""
    t0 = time.perf_counter()
    m = model or _model(energy.geometry, energy)
    pd, x, V, gz, Hz, p = newton_step(energy, q0, m)
    common = dict(iterations=1, energy=V, evaluations=1, hessian=Hz, stiffness_scale=m.stiffness)
    if not pd:      # not even a local minimum to linearise about
        return SolveResult(x=np.array(q0, float), converged=False, stable=False, status=Status.SADDLE,
                           message='linearised update: the Hessian at the last equilibrium is '
                                   'not positive definite', residual=m.force(gz),
                           error_estimate=float('nan'), solve_time=time.perf_counter() - t0,
                           **common)
    pn = float(np.max(np.abs(p)))
    common['first_correction'] = pn * m.length     # Twin's snap-through detection reads it
    if pn <= tol:      # q0 is already an equilibrium of the new stiffness: verified
        return SolveResult(x=np.array(q0, float), converged=True, stable=True, status=CONVERGED,
                           message='converged to a verified minimum (no step needed)',
                           residual=m.force(gz), error_estimate=pn * m.length,
                           solve_time=time.perf_counter() - t0, **common)
    return SolveResult(x=x, converged=False, stable=True, status=LINEARISED,
                       message=MESSAGES[LINEARISED], residual=float('nan'),
                       error_estimate=float('nan'), solve_time=time.perf_counter() - t0,
                       **common)


def mirror_pins(energy: Energy) -> np.ndarray:
    """Rotations that a mirror symmetry fixes at 0: (k,) int64 indices into q.

    When the scene (every per-taxel and per-junction key) and the command (the DE
    stiffnesses of ``energy``) read the same from either clamp, V is invariant under the
    mirror x -> L + d - x, theta -> -theta, taxel i <-> N + 1 - i; for odd N that maps
    the middle spacer onto itself with theta -> -theta, so on the symmetric branch its
    rotation is exactly 0. (The outer spacers rotate, ~0.2 rad at nominal values.)
    Empty for even N, any asymmetry (of the scene, the DE stiffnesses or, under
    'maxwell', the DE voltages), or where the compiled kernel (which holds pins) does not
    cover the energy.
    """
    if kernels.backend() != 'numba' or not kernels.supports(energy):
        return kernels.NO_PINS
    m = _model(energy.geometry, energy)
    if m.mirror_pins is None:           # the scene's part, once per geometry
        scene = energy.geometry.scene
        N = scene.n
        symmetric = N % 2 == 1 and all(
            np.array_equal(v, v[::-1]) for key in KEYS if key.shape in (TAXEL, JUNCTION)
            for v in [np.asarray(getattr(scene, key.name))] if v.dtype.kind == 'f')
        m.mirror_pins = (kernels.pins(BLOCK * (N // 2) + Q_TH) if symmetric
                         else kernels.NO_PINS)
    if not len(m.mirror_pins):
        return kernels.NO_PINS
    k_de = energy.k[:, 1:3]
    if not np.array_equal(k_de, k_de[::-1, ::-1]):     # DE_i1 <-> DE_(N+1-i)2
        return kernels.NO_PINS
    v = energy.voltage                                  # the Maxwell coupling's (or None)
    if v is not None and not np.array_equal(v, v[::-1]):
        return kernels.NO_PINS
    return m.mirror_pins


def _dropped(gravity: bool, pins: np.ndarray) -> str:
    parts = (['gravity dropped'] if gravity else []) + (
        ['the mirror-fixed rotation held at 0'] if len(pins) else [])
    return ', '.join(parts)


def solve_reduced(energy: Energy, q0: np.ndarray, *, tol: float, max_iter: int, max_step: float,
                  model: _Model | None = None, finish: bool = False, drop_gravity: bool = True,
                  pins: np.ndarray = kernels.NO_PINS) -> SolveResult:
    """The reduced model, certified against the full one (finish: full solve if it fails).

    Reduced: without gravity (``drop_gravity``, when the scene has any) and with the
    coordinates ``pins`` held at 0 (:func:`mirror_pins`), where the start is already
    within tol of 0 there (the twin is on the symmetric branch: a pin must not move it
    to another one). The certificate is one evaluation and one factorisation of the
    *full* model at the reduced answer: its Hessian positive definite and its Newton
    correction <= tol, exactly what 'full' requires of its own answer. A pinned answer
    whose full Hessian is not positive definite (the symmetric branch is unstable, an
    antisymmetric mode the pin cannot see) is solved again without the pin.
    """
    t0 = time.perf_counter()
    m = model or _model(energy.geometry, energy)
    drop_gravity = drop_gravity and energy.gravity_gradient is not None
    q0 = np.asarray(q0, dtype=float)
    if len(pins) and not np.all(np.abs(q0[pins] / m.s[pins]) <= tol):
        pins = kernels.NO_PINS
    if not drop_gravity and not len(pins):       # nothing to drop: the full model
        return solve_full(energy, q0, tol=tol, max_iter=max_iter, max_step=max_step, model=m)
    start = q0.copy()
    start[pins] = 0.0
    r = solve_full(energy.without_gravity() if drop_gravity else energy, start, tol=tol,
                   max_iter=max_iter, max_step=max_step, model=m, pins=pins)
    if not r.ok:
        return r
    if len(pins) and not np.all(r.x[pins] == 0.0):
        pins = kernels.NO_PINS     # the trust-region fallback took over: it does not pin
    pd, _, V_full, gz, Hz, p = newton_step(energy, r.x, m)
    if len(pins) and not pd:
        return solve_reduced(energy, q0, tol=tol, max_iter=max_iter, max_step=max_step,
                             model=m, finish=finish, drop_gravity=drop_gravity)
    pn = float(np.max(np.abs(p))) if pd else float('inf')
    verified = pd and pn <= tol
    if not verified and finish:
        f = solve_full(energy, r.x, tol=tol, max_iter=max_iter, max_step=max_step, model=m)
        return dataclasses.replace(f, iterations=f.iterations + r.iterations,
                                   evaluations=f.evaluations + r.evaluations + 1,
                                   solve_time=time.perf_counter() - t0)
    what = _dropped(drop_gravity, pins)
    return dataclasses.replace(
        r, energy=V_full, residual=m.force(gz), error_estimate=pn * m.length, hessian=Hz,
        stable=pd, converged=verified, status=CONVERGED if verified else REDUCED_UNVERIFIED,
        message=(f'converged to a verified minimum (reduced model: {what}; within tol of the '
                 f'full model)' if verified else f'{MESSAGES[REDUCED_UNVERIFIED]} ({what})'),
        evaluations=r.evaluations + 1, solve_time=time.perf_counter() - t0)


def gravity_shift(system, reference_q: np.ndarray) -> float:
    """|H^-1 f|_inf at the reference state (c) of ``system`` (a System): gravity's shift of
    the minimum, in units of L_ref. Computed once per geometry."""
    geometry = system.geometry
    m = _MODELS.get(geometry)
    if m is not None and m.gravity_shift is not None:
        return m.gravity_shift
    energy = system.energy(np.zeros(system.scene.n))
    m = _model(geometry, energy)
    if energy.gravity_gradient is None:
        m.gravity_shift = 0.0
        return 0.0
    _, _, band = energy.evaluate(reference_q)
    Hz = band * m.band_scale
    R = positive_definite_factor(Hz)
    if R is None:           # a reference that is no minimum: no bound, never 'reduced'
        m.gravity_shift = float('inf')
        return m.gravity_shift
    fz = m.gradient(energy.gravity_gradient)
    m.gravity_shift = float(np.max(np.abs(cho_solve_banded((R, False), fz, check_finite=False))))
    return m.gravity_shift


def choose(system, reference_q: np.ndarray, tol: float) -> str:
    """The level 'auto' resolves to for a system and its reference: 'reduced' or 'full'."""
    return 'reduced' if gravity_shift(system, reference_q) <= AUTO_MARGIN * tol else 'full'
