"""Equilibrium solver: a scaled, modified-Cholesky Newton method with a safeguarded line search.

Finds a local minimum of V(q) (MODEL.md eq. 15 plus a positive-definite Hessian).

Numerics, and why:

* **Scaling.** The raw Hessian mixes N/m (positions) with N m/rad (rotations), and
  the stiffnesses span 1e-2 .. 2e10 N/m. The solver works in dimensionless
  z = q / s with s = L_ref for positions and s = L_ref / r_i for theta_i (so a
  rotation is measured as the arc length r theta it sweeps), and V / E_ref with
  E_ref = k_ref L_ref^2. Then a unit of z is the same displacement everywhere and
  the diagonal of the scaled Hessian is a stiffness ratio k / k_ref.
* **Indefinite Hessians.** A cold start from the flat state (b) has compressed
  bias springs, which are laterally unstable: the Hessian is indefinite there.
  We factor H + tau I with the smallest tau found by doubling (Nocedal & Wright,
  Alg. 3.3), so every step is a descent direction. Only an unshifted factor
  (tau = 0) can certify convergence, which makes the certificate a Cholesky
  factorisation of the true Hessian at the returned point.
* **Steps.** Steps are capped at ``max_step`` (in units of L_ref), so a cold start
  cannot jump past the physical branch (e.g. through a bias anchor).
* **Line search near the answer.** |V| is large (stiff, compressed bias springs)
  while the last Newton steps change V by less than its rounding error, so an
  Armijo test on V alone would reject good steps and stall. When the predicted
  decrease is below the rounding level of V, a step is judged by the scaled
  gradient norm instead.
* **Convergence** is judged by the Newton correction itself, ||dz||_inf <= tol,
  computed with the unshifted Hessian. The correction estimates the distance to
  the minimum, in units of L_ref; a gradient norm would not, since soft modes let
  a small residual hide a large displacement error.
* **Saddles.** A stationary point whose Hessian is indefinite (a symmetric saddle)
  is left along the eigenvector of the lowest eigenvalue, a bounded number of
  times; if that fails the result says so (``stable`` False), it is never
  reported as a minimum.

The Hessian is banded (half-bandwidth 10 in the taxel-major layout), so one
iteration costs O(N) time and memory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import LinAlgError, cho_solve_banded, cholesky_banded, eig_banded, eigvals_banded

from .energy import Energy
from .geometry import BANDWIDTH, BLOCK, Q_TH

# Status codes of SolveResult.status.
CONVERGED = 0
MAX_ITERATIONS = 1
LINE_SEARCH_FAILED = 2
SADDLE = 3
NOT_FINITE = 4

MESSAGES = {
    CONVERGED: 'converged to a verified minimum',
    MAX_ITERATIONS: 'iteration limit reached before convergence',
    LINE_SEARCH_FAILED: 'line search found no acceptable step',
    SADDLE: 'stationary point is a saddle (Hessian indefinite); escape failed',
    NOT_FINITE: 'energy or its derivatives are not finite at the start point',
}

_EPS = np.finfo(float).eps
_ARMIJO = 1e-4
_MAX_HALVINGS = 40
_MAX_ESCAPES = 5
THETA_STEP = 0.5        # rad, the largest spacer rotation in one step
_RADIUS_GROWTH = 16.0   # the trust radius may grow to this many max_step


@dataclass
class SolveResult:
    """Outcome of one equilibrium solve (cf. scipy.optimize.OptimizeResult).

    x: (n,) coordinates [m, rad] at the last evaluated point, which is where every
    certificate below was computed. ``converged``: a stationary point to ``tol``;
    ``stable``: the Hessian there is positive definite (Cholesky of the unshifted
    scaled Hessian succeeded). A physical equilibrium needs both (``ok``).
    residual: largest force [N] in ``x`` (torques counted as torque / r_i).
    error_estimate: largest Newton correction at ``x`` [m] (rotations as r_i theta).
    """

    x: np.ndarray
    converged: bool
    stable: bool
    status: int
    message: str
    iterations: int
    residual: float
    error_estimate: float
    energy: float
    evaluations: int
    solve_time: float
    escapes: int = 0
    hessian: np.ndarray | None = field(default=None, repr=False)   # scaled band at x
    stiffness_scale: float = field(default=1.0, repr=False)

    @property
    def ok(self) -> bool:
        """A verified minimum: converged and stable."""
        return self.converged and self.stable

    def smallest_eigenvalue(self) -> float:
        """Lowest eigenvalue of the scaled Hessian at x, in N/m (computed on demand, O(N))."""
        if self.hessian is None:
            return float('nan')
        w = eigvals_banded(self.hessian, lower=False, select='i', select_range=(0, 0),
                           check_finite=False)
        return float(w[0]) * self.stiffness_scale


class Scaling:
    """The diagonal change of variables z = q / s and the energy unit E_ref (see module doc)."""

    def __init__(self, energy: Energy):
        scene = energy.geometry.scene
        self.length = float(np.mean(scene.de_length))            # L_ref [m]
        self.stiffness = float(np.mean(scene.de_stiffness))       # k_ref [N/m]
        self.energy = self.stiffness * self.length**2             # E_ref [J]
        n = energy.n
        s = np.full(n, self.length)
        s[Q_TH::BLOCK] = self.length / scene.spacer_radius
        self.s = s
        # A step turns no spacer by more than THETA_STEP rad, whatever the trust
        # radius: far from the answer the soft rotation mode makes Newton steps of
        # several turns, and a spacer flipped by pi is another (unphysical) minimum.
        self.theta_limit = np.full(n, np.inf)
        self.theta_limit[Q_TH::BLOCK] = THETA_STEP * scene.spacer_radius / self.length
        # band_scale[u + i - j, j] = s_i s_j / E_ref, zero outside the matrix.
        u = BANDWIDTH
        self.band_scale = np.zeros((u + 1, n))
        for d in range(min(u, n - 1) + 1):
            self.band_scale[u - d, d:] = s[:n - d] * s[d:] / self.energy

    def gradient(self, g: np.ndarray) -> np.ndarray:
        return g * self.s / self.energy

    def force(self, gz: np.ndarray) -> float:
        """Largest force [N] from a scaled gradient."""
        return float(np.max(np.abs(gz), initial=0.0)) * self.stiffness * self.length


def modified_cholesky(band: np.ndarray):
    """Cholesky factor of band + tau I with the smallest tau >= 0 found by doubling.

    Returns (factor, tau). tau == 0 means the matrix itself is positive definite.
    """
    try:
        return cholesky_banded(band, lower=False, check_finite=False), 0.0
    except LinAlgError:
        pass
    diag = band[-1]
    beta = 1e-3 * max(1.0, float(np.max(np.abs(diag))) * 1e-6)
    tau = max(beta, beta - float(np.min(diag)))
    shifted = band.copy()
    for _ in range(200):
        shifted[-1] = diag + tau
        try:
            return cholesky_banded(shifted, lower=False, check_finite=False), tau
        except LinAlgError:
            tau *= 2.0
    raise LinAlgError('no positive shift made the Hessian factorisable')


def minimize(energy: Energy, q0: np.ndarray, *, tol: float = 1e-10, max_iter: int = 100,
             max_step: float = 0.25) -> SolveResult:
    """Find a local minimum of ``energy`` from ``q0`` (n,). See the module docstring.

    tol: largest scaled Newton correction at convergence (units of L_ref).
    max_step: largest scaled step (units of L_ref).
    """
    if not (tol > 0 and max_iter >= 1 and max_step > 0):
        raise ValueError(f'tol={tol!r}, max_iter={max_iter!r}, max_step={max_step!r} must be > 0')
    t0 = time.perf_counter()
    sc = Scaling(energy)
    q = np.array(q0, dtype=float)
    if q.shape != (energy.n,):
        raise ValueError(f'q0 has shape {q.shape}, expected ({energy.n},)')
    evaluations = escapes = iterations = 0
    status = MAX_ITERATIONS
    stable = False
    pz_norm = float('inf')
    radius = max_step
    while True:
        V, g, band = energy.evaluate(q)
        evaluations += 1
        if not (np.isfinite(V) and np.all(np.isfinite(g)) and np.all(np.isfinite(band))):
            status, Hz, gz, stable = NOT_FINITE, None, None, False
            break
        Hz = band * sc.band_scale
        gz = sc.gradient(g)
        factor, tau = modified_cholesky(Hz)
        stable = tau == 0.0
        pz = cho_solve_banded((factor, False), -gz, check_finite=False)
        pz_norm = float(np.max(np.abs(pz)))
        escape = False
        if pz_norm <= tol:
            if stable:
                status = CONVERGED
                break
            # Stationary but indefinite: leave along the lowest-curvature direction.
            if escapes >= _MAX_ESCAPES:
                status = SADDLE
                break
            escapes += 1
            escape = True
            _, v = eig_banded(Hz, lower=False, select='i', select_range=(0, 0),
                              check_finite=False)
            pz = v[:, 0] * (0.5 * max_step / float(np.max(np.abs(v[:, 0]))))
            if gz @ pz > 0:
                pz = -pz
        if iterations >= max_iter:
            status = MAX_ITERATIONS
            break
        iterations += 1
        limit = np.minimum(radius, sc.theta_limit)
        restricted = not escape and float(np.max(np.abs(pz) / limit)) > 1.0
        if restricted:
            pz, mu = _restricted_step(Hz, gz, tau, limit)
        q_new, V_new, alpha, evals = _line_search(energy, sc, q, V, g, gz, pz, escape)
        evaluations += evals
        if q_new is None:
            status = LINE_SEARCH_FAILED
            break
        if restricted:
            # Trust-radius update from the quadratic model of the shifted step,
            # (H + mu I) p = -g: predicted decrease -g.p/2 + mu |p|^2/2.
            predicted = 0.5 * float(-(gz @ pz) + mu * (pz @ pz))
            rho = (V - V_new) / sc.energy / predicted if alpha == 1.0 else 0.0
            if rho > 0.75:
                radius = min(2.0 * radius, _RADIUS_GROWTH * max_step)
            elif rho < 0.25:
                radius = max(0.5 * alpha * float(np.max(np.abs(pz))), 1e-3 * max_step)
        q = q_new
    # A saddle is stationary (converged) but never stable; everything below was
    # evaluated at the returned x.
    converged = status in (CONVERGED, SADDLE)
    return SolveResult(
        x=q, converged=converged, stable=bool(stable and status != SADDLE), status=status,
        message=MESSAGES[status], iterations=iterations,
        residual=sc.force(gz) if gz is not None else float('nan'),
        error_estimate=pz_norm * sc.length, energy=V, evaluations=evaluations,
        solve_time=time.perf_counter() - t0, escapes=escapes,
        hessian=Hz, stiffness_scale=sc.stiffness)


def _restricted_step(Hz: np.ndarray, gz: np.ndarray, tau: float, limit: np.ndarray):
    """A Levenberg-Marquardt step p = -(H + mu I)^-1 g with max |p| / limit in [1/2, 1].

    Returns (p, mu).

    Cutting a long Newton step back along its own direction is slow when the
    Hessian has a soft mode (a free spacer rotation makes the Newton step huge in
    theta and tiny elsewhere). Raising the shift mu instead damps the softest
    modes first, the trust-region step. mu is found by bisection on log(mu),
    one banded Cholesky per trial.
    """
    scale = float(np.max(np.abs(Hz[-1])))
    lo, hi = max(tau, 1e-12 * scale), None
    mu = max(2.0 * lo, 1e-6 * scale)
    shifted = Hz.copy()
    p = None
    for _ in range(60):
        shifted[-1] = Hz[-1] + mu
        try:
            factor = cholesky_banded(shifted, lower=False, check_finite=False)
        except LinAlgError:
            lo, mu = mu, mu * 4.0 if hi is None else np.sqrt(mu * hi)
            continue
        p = cho_solve_banded((factor, False), -gz, check_finite=False)
        norm = float(np.max(np.abs(p) / limit))
        if norm > 1.0:
            lo = mu
        elif norm < 0.5:
            hi = mu
        else:
            break
        mu = mu * 4.0 if hi is None else np.sqrt(lo * hi)
    norm = float(np.max(np.abs(p) / limit))
    if norm > 1.0:
        p = p / norm
    return p, mu


def _line_search(energy: Energy, sc: Scaling, q, V0, g0, gz0, pz, escape):
    """Backtracking from the full step q + s * pz.

    Returns (accepted q or None, its V, the step fraction alpha, evaluations).

    A step is accepted by Armijo on V while the predicted change of V is above the
    rounding level of V; below it, by a decrease of the scaled gradient norm (with
    V not rising past its rounding level). An escape step from a saddle, where the
    slope is zero, is accepted by a decrease of V alone.
    """
    dq = sc.s * pz
    slope = float(g0 @ dq)
    noise = 1e3 * _EPS * (abs(V0) + sc.energy)
    gnorm0 = float(np.max(np.abs(gz0)))
    alpha = 1.0
    evals = 0
    for _ in range(_MAX_HALVINGS):
        q1 = energy.geometry.step(q, alpha * dq)
        V1 = energy.value(q1)
        evals += 1
        if np.isfinite(V1):
            if escape:
                if V1 < V0 - noise:
                    return q1, V1, alpha, evals
            elif abs(alpha * slope) >= noise:
                if V1 <= V0 + _ARMIJO * alpha * slope:
                    return q1, V1, alpha, evals
            elif V1 <= V0 + 10 * noise:
                g1 = energy.gradient(q1)
                evals += 1
                if np.all(np.isfinite(g1)) and float(np.max(np.abs(sc.gradient(g1)))) < gnorm0:
                    return q1, V1, alpha, evals
        alpha *= 0.5
    return None, V0, 0.0, evals
