"""Fidelity levels of a solve: what the twin computes for one command (scene key ``fidelity``).

``'full'`` (default)
    The full model (MODEL.md section 3), solved to ``solver_tolerance``. With the
    compiled backend a warm start first tries plain Newton steps in one compiled
    call (:func:`dea_twin.model.kernels.newton_solve`); anything that needs a trust
    region (an indefinite Hessian, a long step, a rising energy) falls back to
    :func:`dea_twin.model.solver.minimize` from the same start. Either way the state is certified the
    same way: Cholesky of the unshifted Hessian at the returned point and a largest
    Newton correction <= tol.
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
    The full model without the gravity terms (V_RF and the mass terms of V_DE, V_S).
    Gravity is linear in q, so it is one constant force f and adds nothing to the
    Hessian; dropping it shifts the minimum by dz = H^-1 f (scaled units). The
    reduced solve is then checked against the full model at no extra evaluation:
    the full gradient at the reduced answer is the reduced one plus f, and the
    solve's last Cholesky factor is the full model's too, so the full model's
    Newton correction costs one banded solve. ``ok`` is True only when that
    correction is <= tol (the same certificate as 'full'); else status
    :data:`REDUCED_UNVERIFIED`, ``converged`` False, and ``error_estimate`` says how far
    the reduced answer is from the full equilibrium.
``'auto'``
    'reduced' where the gravity shift, bounded at the reference state by the
    Newton correction |H^-1 f|_inf, is below tol / 10, else 'full'. The choice is
    re-proven on every solve by the full-model certificate above: an auto solve
    whose reduced answer fails it is finished by the full solve from there, so
    'auto' never returns an unverified state it could have verified.

Scene keys may contain a level; the node takes it as the live parameter ``fidelity``.
"""

from __future__ import annotations

import dataclasses
import time
import weakref

import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded, LinAlgError

from . import kernels
from .activation import effective_de_stiffness
from .energy import Energy
from .solver import CONVERGED, SolveResult, Scaling, minimize

LEVELS = ('full', 'linear', 'reduced', 'auto')
LINEARISED = 5
REDUCED_UNVERIFIED = 6
# Statuses of states that are unverified by design (an approximation the scene asked
# for), as opposed to a failed solve: shown, flagged, never adopted as twin.state.
APPROXIMATE = (LINEARISED, REDUCED_UNVERIFIED)
MESSAGES = {
    LINEARISED: 'linearised update: one tangent step from the last equilibrium, not a verified '
                'equilibrium',
    REDUCED_UNVERIFIED: 'equilibrium of the reduced model (gravity dropped), not within tol of '
                        'the full model',
}
AUTO_MARGIN = 0.1     # auto picks 'reduced' when the gravity shift <= AUTO_MARGIN * tol


@dataclasses.dataclass
class _Model:
    """Per-geometry constants of the fast path (the Scaling, the gravity-shift bound)."""

    s: np.ndarray
    length: float
    stiffness: float
    e_ref: float
    norm_scale: float
    gravity_shift: float | None = None     # |H^-1 f|_inf at the reference, units of L_ref


_MODELS: 'weakref.WeakKeyDictionary' = weakref.WeakKeyDictionary()


def _model(geometry, energy: Energy) -> _Model:
    m = _MODELS.get(geometry)
    if m is None:
        sc = Scaling(energy)
        m = _MODELS[geometry] = _Model(sc.s, sc.length, sc.stiffness, sc.energy, sc.norm_scale)
    return m


def solve_full(energy: Energy, q0: np.ndarray, *, tol: float, max_iter: int, max_step: float,
               model: _Model | None = None) -> SolveResult:
    """The full model to tol: the compiled Newton fast path, else the trust-region solver."""
    if kernels.backend() != 'numba' or not kernels.supports(energy):
        return minimize(energy, q0, tol=tol, max_iter=max_iter, max_step=max_step)
    t0 = time.perf_counter()
    m = model or _model(energy.geometry, energy)
    status, q, it, ev, V, gmax, Hz, pn, first = kernels.newton_solve(
        energy, q0, m.s, m.e_ref, m.norm_scale, tol, max_iter, max_step)
    if status != CONVERGED:
        # The trust-region solver from the same start: the fallback is exactly the
        # solver the project had without the fast path (its iterations are added).
        r = minimize(energy, q0, tol=tol, max_iter=max_iter, max_step=max_step)
        return dataclasses.replace(r, iterations=r.iterations + it,
                                   evaluations=r.evaluations + ev,
                                   solve_time=time.perf_counter() - t0)
    return SolveResult(x=q, converged=True, stable=True, status=CONVERGED,
                       message='converged to a verified minimum', iterations=it,
                       residual=gmax * m.stiffness * m.length, error_estimate=pn * m.length,
                       energy=V, evaluations=ev, solve_time=time.perf_counter() - t0,
                       hessian=Hz, stiffness_scale=m.stiffness,
                       first_correction=first * m.length)


def solve_linear(energy: Energy, q0: np.ndarray, *, tol: float,
                 model: _Model | None = None) -> SolveResult:
    """One tangent Newton step from q0 (see the module docstring for its flags)."""
    t0 = time.perf_counter()
    m = model or _model(energy.geometry, energy)
    R = x = p = None
    if kernels.backend() == 'numba' and kernels.supports(energy):
        pd, x, V, gz, Hz, p = kernels.tangent_step(energy, q0, m.s, m.e_ref)
        if not pd:     # the numpy path below, for the scaled Hessian the result reports
            x = p = None
    if p is None:
        V, g, band = energy.evaluate(q0)
        gz = g * m.s / m.e_ref
        Hz = band * _band_scale(m, band.shape[1])
        try:
            R = cholesky_banded(Hz, lower=False, check_finite=False)
        except (LinAlgError, ValueError):
            R = None
    common = dict(iterations=1, energy=V, evaluations=1, hessian=Hz, stiffness_scale=m.stiffness)
    if p is None and R is None:      # not even a local minimum to linearise about
        return SolveResult(x=np.array(q0, float), converged=False, stable=False, status=3,
                           message='linearised update: the Hessian at the last equilibrium is '
                                   'not positive definite', residual=_force(gz, m),
                           error_estimate=float('nan'), solve_time=time.perf_counter() - t0,
                           **common)
    if p is None:
        p = cho_solve_banded((R, False), -gz, check_finite=False)
        x = energy.geometry.step(np.asarray(q0, float), m.s * p)
    pn = float(np.max(np.abs(p)))
    common['first_correction'] = pn * m.length     # Twin's snap-through detection reads it
    if pn <= tol:      # q0 is already an equilibrium of the new stiffness: verified
        return SolveResult(x=np.array(q0, float), converged=True, stable=True, status=CONVERGED,
                           message='converged to a verified minimum (no step needed)',
                           residual=_force(gz, m), error_estimate=pn * m.length,
                           solve_time=time.perf_counter() - t0, **common)
    return SolveResult(x=x, converged=False, stable=True, status=LINEARISED,
                       message=MESSAGES[LINEARISED], residual=float('nan'),
                       error_estimate=float('nan'), solve_time=time.perf_counter() - t0,
                       **common)


def _band_scale(m: _Model, n: int) -> np.ndarray:
    bs = getattr(m, '_band_scale', None)
    if bs is None:
        u = 10
        bs = np.zeros((u + 1, n))
        for d in range(min(u, n - 1) + 1):
            bs[u - d, d:] = m.s[:n - d] * m.s[d:] / m.e_ref
        m._band_scale = bs
    return bs


def _force(gz: np.ndarray, m: _Model) -> float:
    return float(np.max(np.abs(gz), initial=0.0)) * m.stiffness * m.length


def reduced_energy(energy: Energy) -> Energy:
    """A copy of ``energy`` without the gravity terms (before its first evaluation)."""
    red = Energy.__new__(Energy)
    red.__dict__.update({k: v for k, v in energy.__dict__.items() if k != '_packed'})
    red.gravity_gradient = None
    return red


def solve_reduced(energy: Energy, q0: np.ndarray, *, tol: float, max_iter: int, max_step: float,
                  model: _Model | None = None, finish: bool = False) -> SolveResult:
    """The reduced model, certified against the full one (finish: full solve if it fails)."""
    t0 = time.perf_counter()
    m = model or _model(energy.geometry, energy)
    if energy.gravity_gradient is None:          # nothing to drop: the full model
        return solve_full(energy, q0, tol=tol, max_iter=max_iter, max_step=max_step, model=m)
    r = solve_full(reduced_energy(energy), q0, tol=tol, max_iter=max_iter, max_step=max_step,
                   model=m)
    if not r.ok:
        return r
    # Full-model certificate at the reduced answer: gradient + f, the same Hessian.
    V_full = r.energy + float(energy.gravity_gradient @ r.x)
    fz = energy.gravity_gradient * m.s / m.e_ref
    R = cholesky_banded(r.hessian, lower=False, check_finite=False)
    gz_red = _gz_at(energy, r, m)
    gz = gz_red + fz
    pn = float(np.max(np.abs(cho_solve_banded((R, False), -gz, check_finite=False))))
    out = dataclasses.replace(r, energy=V_full, residual=_force(gz, m), error_estimate=pn * m.length,
                              solve_time=time.perf_counter() - t0)
    if pn <= tol:
        return dataclasses.replace(out, message='converged to a verified minimum (reduced model: '
                                                'gravity dropped, within tol of the full model)')
    if finish:
        f = solve_full(energy, r.x, tol=tol, max_iter=max_iter, max_step=max_step, model=m)
        return dataclasses.replace(f, iterations=f.iterations + r.iterations,
                                   evaluations=f.evaluations + r.evaluations,
                                   solve_time=time.perf_counter() - t0)
    return dataclasses.replace(out, converged=False, status=REDUCED_UNVERIFIED,
                               message=MESSAGES[REDUCED_UNVERIFIED])


def _gz_at(energy: Energy, r: SolveResult, m: _Model) -> np.ndarray:
    """Scaled gradient of the reduced model at r.x (one gradient evaluation)."""
    _, g, _ = reduced_energy(energy).evaluate(r.x, 1)
    return g * m.s / m.e_ref


def gravity_shift(twin) -> float:
    """|H^-1 f|_inf at the twin's reference state: gravity's shift of the minimum, units of L_ref."""
    m = _MODELS.get(twin.geometry)
    if m is not None and m.gravity_shift is not None:
        return m.gravity_shift
    k_de = effective_de_stiffness(np.zeros(twin.scene.n), twin.scene)
    energy = Energy(twin.geometry, k_de)
    m = _model(twin.geometry, energy)
    if energy.gravity_gradient is None:
        m.gravity_shift = 0.0
        return 0.0
    _, _, band = energy.evaluate(twin.reference.q)
    Hz = band * _band_scale(m, band.shape[1])
    R = cholesky_banded(Hz, lower=False, check_finite=False)
    fz = energy.gravity_gradient * m.s / m.e_ref
    m.gravity_shift = float(np.max(np.abs(cho_solve_banded((R, False), fz, check_finite=False))))
    return m.gravity_shift


def choose(twin) -> str:
    """The level 'auto' resolves to for this twin: 'reduced' or 'full'."""
    return ('reduced' if gravity_shift(twin) <= AUTO_MARGIN * twin.scene.solver_tolerance
            else 'full')


def solve_result(twin, energy: Energy, q0: np.ndarray, level: str | None = None) -> SolveResult:
    """One solve of ``energy`` from q0 at a fidelity level (default: the scene's)."""
    s = twin.scene
    level = level or getattr(s, 'fidelity', 'full')
    kw = dict(tol=s.solver_tolerance, max_iter=s.max_iterations, max_step=twin.max_step)
    if level == 'full':
        return solve_full(energy, q0, **kw)
    if level == 'linear':
        return solve_linear(energy, q0, tol=s.solver_tolerance)
    if level == 'reduced':
        return solve_reduced(energy, q0, **kw)
    if level == 'auto':
        if choose(twin) == 'reduced':
            return solve_reduced(energy, q0, finish=True, **kw)
        return solve_full(energy, q0, **kw)
    raise ValueError(f'fidelity {level!r} must be one of {LEVELS}')


def solve_state(twin, activation, q0, voltage=None, level: str | None = None):
    """Twin.solve: a State for activations (N,) from q0 at the scene's fidelity level."""
    a = np.asarray(activation, dtype=float)
    k_de = effective_de_stiffness(a, twin.scene, voltage)
    result = solve_result(twin, Energy(twin.geometry, k_de), q0, level)
    return twin._state(result, a, voltage, twin.reference.G[:, 1])
