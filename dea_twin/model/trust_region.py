"""The equilibrium solver: a scaled trust-region Newton method (More-Sorensen steps, banded).

Finds a local minimum of V(q) (MODEL.md eq. 15 with a positive-definite Hessian).

Numerics, and why:

* **Scaling.** The raw Hessian mixes N/m (positions) with N m/rad (rotations), and
  the stiffnesses span 1e-2 .. 2e10 N/m. The solver works in dimensionless
  z = q / s with s = L_ref for positions and s = L_ref / r_i for theta_i (a
  rotation measured as the arc length r theta it sweeps), and V / E_ref with
  E_ref = k_ref L_ref^2 (L_ref, k_ref: the mean l_DE0 and k_DE). A unit of z is then
  the same displacement everywhere, and the scaled Hessian's entries are
  stiffness ratios k / k_ref.
* **Indefinite Hessians.** A cold start meets compressed bias springs (laterally
  unstable) and compressed membranes (buckling): the Hessian is indefinite there.
  Each step solves the trust-region subproblem min g.p + p.H.p/2, |p| <= Delta,
  exactly (More & Sorensen): p = -(H + mu I)^-1 g with mu >= max(0, -lambda_min)
  found by Newton's method on the secular equation, one banded Cholesky per try,
  and the eigenvector of lambda_min added in the "hard case". Negative curvature
  is thus followed with a full-radius step, where a shifted Newton step would creep.
  The norm is the RMS over taxels of the scaled step, so Delta means the same
  displacement for any N.
* **Cost of an indefinite step** (a long array snapping through under gravity takes
  ~100 of them in a row). The shift moves little from one iteration to the next, so
  each step starts where the last one ended (scaled by the radius change): when that
  shift is positive definite and at or below the solution, Newton's iteration on the
  secular equation climbs from it monotonically and -lambda_min need not be bracketed
  (1-2 factorisations a step); otherwise the bracket is searched from the last one in
  steps of 2 %, not by doubling from zero (2-3 tries instead of ~13). With the numba
  backend the factors are compiled (linalg.band_factor: single-threaded, into work
  buffers kept per thread, so no page faults and no BLAS threads stalling on a loaded
  machine), the certificate's too, by LAPACK's rule (PIVOT_FLOOR). At N = 1000 under
  gravity this took the cold start from 1079 factorisations to ~280, the same states.
* **Stiff bias springs** near their free length leave a spacer free on a circle
  about its anchor; trial points are taken along that arc (Geometry.step), so
  long steps do not pay k_B for leaving the circle.
* **Acceptance near the answer.** |V| is large (stiff, compressed bias springs)
  while the last steps change V by less than its rounding error, so a ratio test
  on V alone would reject good steps and stall. When the predicted decrease is
  below the rounding level of V, the decrease is measured from the gradients
  instead: -(g + g_try) . dz / 2 over the chord dz moved (the trapezoid rule, exact
  for a quadratic V, and free of |V|'s cancellation), in the same ratio test and
  radius update as V's; a full Newton step of a positive-definite Hessian is
  accepted regardless. The largest gradient entry, the test before, is no merit
  function on a soft mode: in the folded array's cold start (prestretch -0.2,
  N = 3, load step 1/8: lambda_min ~1e-7 k_ref, |g|_inf ~2e-10, predicted decreases
  1e-13 .. 1e-19 E_ref under a rounding bound of 2.3e-13, which V in fact resolved
  to 3 digits), descent steps on the trust radius raised |g|_inf by ~1 %, each was
  rejected, and the radius fell 4x a step from 2e-4 to 1e-10 (STEP_TOO_SMALL) with
  the Newton correction still 1.4e-3. From the same states (and from that minimum
  displaced 1e-3 along its two softest modes) the trapezoid test converges in 7-45
  iterations where the gradient test ended STEP_TOO_SMALL; the load path then
  halved its step into still flatter valleys and hit the iteration limit, so the
  reference solve failed or not on last-bit changes of the energy kernel.
* **Convergence** is judged by the Newton correction itself, ||dz||_inf <= tol,
  computed with an unshifted Cholesky factor of the true Hessian at the returned
  point: the correction estimates the distance to the minimum (in units of
  L_ref), where a gradient norm would not (soft modes let a small residual hide a
  large displacement error), and the factor certifies positive definiteness.
* **Saddles.** At a stationary point with an indefinite Hessian the subproblem's
  solution is the eigenvector step, so the iteration leaves it; a state whose
  Hessian stays indefinite is reported (``stable`` False), never as a minimum.

The Hessian is banded (half-bandwidth BANDWIDTH = 10 in the taxel-major layout; its
storage and factorisations: :mod:`dea_twin.model.linalg`), so one iteration costs O(N)
time and memory.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cho_solve_banded

from . import kernels, linalg
from .energy import Energy
from .geometry import BANDWIDTH, BLOCK, Q_TH
from .linalg import PIVOT_FLOOR, band_matvec, lowest_eigenvalue, positive_definite_factor
from .status import MESSAGES, Status

_EPS = np.finfo(float).eps
_ETA = 1e-4             # smallest actual / predicted decrease that accepts a step
_RADIUS_GROWTH = 16.0   # the trust radius may grow to this many max_step
_MIN_RADIUS = 1e-10     # a trust radius below this (units of L_ref) has collapsed


@dataclass
class SolveResult:
    """Outcome of one equilibrium solve (cf. scipy.optimize.OptimizeResult).

    x: (n,) coordinates [m, rad] at the last evaluated point, which is where every
    certificate below was computed. ``converged``: a stationary point to ``tol``;
    ``stable``: the Hessian there is positive definite (Cholesky of the unshifted
    scaled Hessian succeeded). A physical equilibrium needs both (``ok``).
    residual: largest force [N] at ``x`` (torques counted as torque / r_i).
    error_estimate: largest Newton correction at ``x`` [m] (rotations as r_i theta).
    """

    x: np.ndarray
    converged: bool
    stable: bool
    status: Status
    message: str
    iterations: int
    residual: float
    error_estimate: float
    energy: float
    evaluations: int
    solve_time: float
    indefinite_steps: int = 0   # iterations that met negative curvature (a fold was crossed)
    first_correction: float = float('inf')   # Newton correction at q0 [m] (inf: indefinite)
    hessian: np.ndarray | None = field(default=None, repr=False)   # scaled band at x
    stiffness_scale: float = field(default=1.0, repr=False)
    # The start q0 (n,) (the caller's array, not a copy) and the largest move from it to x
    # [m], rotations as the arc r theta, where the solve measured it (else None, NaN).
    start: np.ndarray | None = field(default=None, repr=False, compare=False)
    moved: float = field(default=float('nan'), compare=False)

    @property
    def ok(self) -> bool:
        """A verified minimum: converged and stable."""
        return self.converged and self.stable

    def smallest_eigenvalue(self) -> float:
        """Lowest eigenvalue of the scaled Hessian at x, in N/m (computed on demand).

        Dense LAPACK up to n = 600; above, ARPACK in shift-invert mode about a
        Gershgorin lower bound, with banded Cholesky solves: O(N) per iteration.
        """
        if self.hessian is None:
            return float('nan')
        return lowest_eigenvalue(self.hessian) * self.stiffness_scale


def coordinate_scale(length, spacer_radius: np.ndarray) -> np.ndarray:
    """s (..., 9N - 2) of z = q / s: L_ref [m] for positions, L_ref / r_i for the angles
    (length (...), spacer_radius (..., N); leading axes: a stack of scenes)."""
    r = np.asarray(spacer_radius, dtype=float)
    L = np.asarray(length, dtype=float)[..., None]
    s = np.empty(r.shape[:-1] + (9 * r.shape[-1] - 2,))
    s[...] = L
    s[..., Q_TH::BLOCK] = L / r
    return s


def energy_unit(stiffness: float, length: float) -> float:
    """E_ref = k_ref L_ref^2 [J] (Python floats: a float's ** 2 is libm's pow, which can
    differ from numpy's x * x in the last bit)."""
    return stiffness * length**2


class Scaling:
    """The diagonal change of variables z = q / s and the energy unit E_ref (see module doc)."""

    def __init__(self, energy: Energy):
        scene = energy.geometry.scene
        self.length = float(np.mean(scene.de_length))            # L_ref [m]
        self.stiffness = float(np.mean(scene.de_stiffness))       # k_ref [N/m]
        self.energy = energy_unit(self.stiffness, self.length)    # E_ref [J]
        self.s = s = coordinate_scale(self.length, scene.spacer_radius)
        n = energy.n
        # Trust-region norm: RMS over taxels, so a radius means one displacement for any N.
        self.norm_scale = 1.0 / np.sqrt(scene.n)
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


class _Factors:
    """Banded Cholesky factorisations of one scaled Hessian Hz (11, n) and of its shifts
    Hz + mu I, behind one interface: the compiled kernel (linalg.band_factor, into two
    work buffers per thread, single-threaded) with the numba backend, else LAPACK.

    ``base``: the unshifted factor (or None); ``factor``: the current one, the last
    successful :meth:`shift` (or ``base`` after :meth:`use_base`); ``mu``: its shift.
    A factor of a shift that failed leaves the current one as it was.
    """

    def __init__(self, Hz: np.ndarray, base=None, *, floor: float | None = None):
        self.Hz = Hz
        self.compiled = kernels.backend() == 'numba'
        if self.compiled:           # the kernel's layout, once for every shift
            self.T = _buffers(Hz.shape[1])[3]
            self.T[:] = Hz.T
        self._spare = 0
        self.base = base
        if floor is not None:
            self.base = self._factor(0.0, floor, certificate=True)
        self.factor, self.mu = self.base, 0.0

    def _factor(self, mu: float, floor: float, certificate: bool = False):
        if not self.compiled:
            return positive_definite_factor(self.Hz, mu, floor)
        R, dinv = _buffers(self.Hz.shape[1])[2 if certificate else self._spare]
        return linalg.band_factor(self.T, mu, floor, R, dinv)

    def shift(self, mu: float) -> bool:
        """Factorise Hz + mu I (the PIVOT_FLOOR test); on success it becomes current."""
        F = self._factor(mu, PIVOT_FLOOR)
        if F is None:
            return False
        self.factor, self.mu = F, mu
        self._spare = 1 - self._spare
        return True

    def use_base(self) -> None:
        self.factor, self.mu = self.base, 0.0

    def inverse_norm2(self, p: np.ndarray) -> float:
        """p . (Hz + mu I)^-1 p = |R^-T p|^2 with the current factor (one triangular solve
        on the compiled path)."""
        F = self.factor
        if isinstance(F, np.ndarray):
            return _dot(p, cho_solve_banded((F, False), p, check_finite=False))
        return F.inverse_norm2(p)

    def solve(self, b: np.ndarray, factor=None) -> np.ndarray:
        """(Hz + mu I)^-1 b with the current factor (or ``factor``): a new (n,) array."""
        F = self.factor if factor is None else factor
        if isinstance(F, np.ndarray):
            return cho_solve_banded((F, False), b, check_finite=False)
        return F.solve(b)


_tls = threading.local()


def _buffers(n: int):
    """Work buffers of _Factors, kept per thread (fresh ones cost a page fault per 4 kB:
    ~8 MB per factor at N = 10 000): three (R (n, 11), dinv (n,)) and the transposed
    band (n, 11). Nothing in them outlives one iteration of :func:`minimize`."""
    buf = getattr(_tls, 'factors', None)
    if buf is None or buf[3].shape[0] != n:
        B = (n, BANDWIDTH + 1)
        buf = _tls.factors = tuple((np.empty(B), np.empty(n)) for _ in range(3)) + (
            np.empty(B),)
    return buf


def _dot(x: np.ndarray, y: np.ndarray) -> float:
    return linalg.dot(x, y) if kernels.backend() == 'numba' else float(x @ y)


def _norm(x: np.ndarray) -> float:
    return float(np.sqrt(_dot(x, x)))


def _positive_shift(F: _Factors, guess: float | None = None):
    """(lo, mu): Hz + mu I is positive definite (F's current factor), Hz + lo I is not;
    mu - lo <= 2 % of mu, or lo = 0 and mu tiny.

    From ``guess`` (the shift of the last indefinite step: the lowest eigenvalue moves
    little from one iteration to the next), the bracket is found by steps of 2 % of it,
    growing 4x each try; without a guess by doubling from 1e-10 of the diagonal. Then
    bisection. One banded Cholesky per try, O(N) each. (LAPACK's banded eigensolvers
    reduce to tridiagonal form with an O(n^2) transform, too slow for large N.)
    """
    scale = max(1.0, float(np.max(np.abs(F.Hz[-1]))))
    tiny = 1e-10 * scale
    if guess is None or not guess > tiny:
        lo, mu = 0.0, tiny
        while not F.shift(mu):
            lo, mu = mu, 4.0 * mu
    elif F.shift(guess):                       # above -lambda_min: step down
        lo, mu, d = 0.0, guess, 0.02 * guess
        while mu - d > tiny:
            if not F.shift(mu - d):
                lo = mu - d
                break
            mu, d = F.mu, 4.0 * d
    else:                                      # below: step up
        lo, d = guess, 0.02 * guess
        while not F.shift(lo + d):
            lo, d = lo + d, 4.0 * d
        mu = F.mu
    for _ in range(8):                         # tighten to a few per cent of -lambda_min
        if mu - lo <= 0.02 * mu:
            break
        mid = 0.5 * (lo + mu)
        if F.shift(mid):
            mu = mid
        else:
            lo = mid
    return lo, mu


def _lowest_mode(F: _Factors, n: int, iterations: int = 6) -> np.ndarray:
    """Unit eigenvector of the lowest eigenvalue of H, by inverse iteration on the current
    factor of H + mu I. With mu just above -lambda_min the iteration converges in a few
    O(N) solves."""
    x = np.random.default_rng(12345).standard_normal(n)
    for _ in range(iterations):
        x = F.solve(x)
        x /= _norm(x)
    return x


def trust_region_step(Hz: np.ndarray, gz: np.ndarray, radius: float, norm_scale: float,
                      factor=None, *, memory: dict | None = None) -> np.ndarray:
    """Solve min g.p + p.H.p / 2 subject to norm_scale |p|_2 <= radius (More-Sorensen).

    factor: when H is positive definite, its Cholesky factor (LAPACK upper band) or a
    :class:`_Factors` of Hz whose ``base`` is it; else None (or a _Factors without base).
    The subproblem is solved to 10 % in the radius, which is all a trust-region
    method needs.

    memory: a dict carried from one step of :func:`minimize` to the next (warm starts
    for an indefinite H, whose lowest eigenvalue and shift move little between
    iterations): 'mu' and 'delta', the last indefinite step's shift and 2-norm radius,
    and 'shift', the last lower bound on -lambda_min found. The shift is started at
    0.9 mu delta_last / delta (|p| ~ |g| / mu where the shift dominates); when that is
    positive definite with |p| >= 0.9 delta (at or below the solution in mu), Newton's
    iteration on the secular equation climbs from there monotonically and no bracket of
    -lambda_min is needed; else the bracket is searched from 'shift'.
    """
    delta = radius / norm_scale              # the radius in the plain 2-norm
    F = factor if isinstance(factor, _Factors) else _Factors(Hz, factor)
    memory = {} if memory is None else memory
    pd = F.base is not None
    p = pn = None
    if pd:
        F.use_base()
        p = F.solve(-gz)
        pn = _norm(p)
        if pn <= delta:
            return p
    else:
        warm = memory.get('mu')
        if warm is not None and F.shift(0.9 * warm * memory['delta'] / delta):
            p = F.solve(-gz)
            pn = _norm(p)
            if pn < 0.9 * delta:
                p = None                     # above the solution: bracket instead
        if p is None:
            memory['shift'], _ = _positive_shift(F, memory.get('shift'))
            p = F.solve(-gz)
            pn = _norm(p)
    mu = F.mu
    mu_floor = mu if not pd else 0.0
    for _ in range(50):
        if abs(pn - delta) <= 0.1 * delta or (pn < delta and mu == 0.0):
            break
        if pn < delta and mu <= mu_floor:
            break                            # hard case: the radius is out of reach
        # Newton on 1/|p(mu)| - 1/delta = 0 (More & Sorensen 1983, eq. 3.5): with
        # R^T R = H + mu I, d|p|^2/dmu = -2 |R^-T p|^2. It approaches from above, so it
        # never needs a shift below the floor.
        mu_new = max(mu + (pn * pn / F.inverse_norm2(p)) * (pn - delta) / delta, mu_floor)
        if mu_new > 0:
            ok = F.shift(mu_new)
        else:
            F.use_base()
            ok = True
        if not ok:
            mu_floor = mu_new = 0.5 * (mu_new + mu)
            if not F.shift(mu_new):
                break
        mu = F.mu
        p = F.solve(-gz)
        pn = _norm(p)
    if not pd:
        memory['mu'], memory['delta'] = F.mu, delta
    if abs(pn - delta) <= 0.1 * delta or (pn < delta and mu == 0.0):
        return p
    if pd:
        return p * (delta / pn)
    # Hard case: add the lowest mode, with the sign that descends, to reach |p| = delta.
    v = _lowest_mode(F, gz.size)
    pv, pp = _dot(p, v), _dot(p, p)
    root = np.sqrt(pv * pv + max(delta * delta - pp, 0.0))
    tau = -pv - root if _dot(gz, v) > 0 else -pv + root
    return p + tau * v


def minimize(energy: Energy, q0: np.ndarray, *, tol: float = 1e-10, max_iter: int = 100,
             max_step: float = 0.25, pivot_floor: float = PIVOT_FLOOR) -> SolveResult:
    """Find a local minimum of ``energy`` from ``q0`` (n,). See the module docstring.

    tol: largest scaled Newton correction at convergence (units of L_ref).
    max_step: initial trust radius, RMS per taxel (units of L_ref); it may grow
    to 16 max_step. pivot_floor: of the positive-definiteness certificate (see
    :func:`positive_definite_factor`); 0 accepts whatever LAPACK factorises, which
    only the cold start's intermediate load steps do.
    """
    if not (tol > 0 and max_iter >= 1 and max_step > 0):
        raise ValueError(f'tol={tol!r}, max_iter={max_iter!r}, max_step={max_step!r} must be > 0')
    t0 = time.perf_counter()
    sc = Scaling(energy)
    q = np.array(q0, dtype=float)
    if q.shape != (energy.n,):
        raise ValueError(f'q0 has shape {q.shape}, expected ({energy.n},)')
    evaluations = iterations = indefinite = 0
    first = 0.0
    radius = max_step
    pz_norm = float('inf')
    memory: dict = {}          # warm starts of the trust-region steps' shifts
    V, g, band = energy.evaluate(q)
    evaluations += 1
    while True:
        if not (np.isfinite(V) and np.all(np.isfinite(g)) and np.all(np.isfinite(band))):
            status, Hz, gz, stable = Status.NOT_FINITE, None, None, False
            break
        Hz = band * sc.band_scale
        gz = sc.gradient(g)
        factors = _Factors(Hz, floor=pivot_floor)       # the certificate at q
        stable = factors.base is not None
        if stable:
            newton = factors.solve(-gz)
            pz_norm = float(np.max(np.abs(newton)))
            if pz_norm <= tol:
                status = Status.CONVERGED
                break
        if iterations == 0:
            first = pz_norm if stable else float('inf')
        if iterations >= max_iter:
            status = Status.MAX_ITERATIONS
            break
        if radius < _MIN_RADIUS:
            status = Status.STEP_TOO_SMALL if stable else Status.SADDLE
            break
        iterations += 1
        indefinite += not stable
        pz = trust_region_step(Hz, gz, radius, sc.norm_scale, factors, memory=memory)
        step = sc.norm_scale * _norm(pz)
        predicted = -(_dot(gz, pz) + 0.5 * _dot(pz, band_matvec(Hz, pz)))
        q_try = energy.geometry.step(q, sc.s * pz)
        V_try, g_try, band_try = energy.evaluate(q_try)
        evaluations += 1
        # Rounding level of V: a sum of O(n) terms, each rounded relative to |V|.
        noise = (1e3 + energy.n) * _EPS * (abs(V) + sc.energy) / sc.energy
        actual = (V - V_try) / sc.energy
        if not np.isfinite(V_try):
            accept, rho = False, -1.0
        elif predicted > noise:
            rho = actual / predicted
            accept = rho > _ETA
        else:
            # Below V's rounding: V cannot judge the step. The gradients can: the
            # decrease is taken as -(gz + gz_try) . dz / 2 over the chord dz actually
            # moved (the trapezoid rule, exact for a quadratic V; no cancellation of
            # |V|), and rho is its ratio to the predicted decrease. A full Newton step of
            # a positive-definite Hessian is accepted whatever it says (the quadratic
            # model is then reliable, and near the answer the gradients are at their
            # own rounding). V must not rise past its rounding either way. (Not the
            # largest gradient entry: it is no merit function along a soft mode, where a
            # descent step can raise it; see the module docstring.)
            newton_step = stable and step < 0.999 * radius
            finite = bool(np.all(np.isfinite(g_try)))
            rho_g = -1.0
            if finite and predicted > 0:
                dz = (q_try - q) / sc.s
                rho_g = -0.5 * _dot(gz + sc.gradient(g_try), dz) / predicted
            rho = 1.0 if newton_step else rho_g
            accept = actual > -10 * noise and finite and (newton_step or rho_g > _ETA)
        if rho < 0.25 or not accept:
            radius = 0.25 * min(radius, step)
        elif rho > 0.75 and step > 0.8 * radius:
            radius = min(2.0 * radius, _RADIUS_GROWTH * max_step)
        if accept:
            q, V, g, band = q_try, V_try, g_try, band_try
    converged = status in (Status.CONVERGED, Status.SADDLE)
    return SolveResult(
        x=q, converged=converged, stable=bool(stable and status != Status.SADDLE),
        status=status, message=MESSAGES[status], iterations=iterations,
        residual=sc.force(gz) if gz is not None else float('nan'),
        error_estimate=pz_norm * sc.length, energy=V, evaluations=evaluations,
        solve_time=time.perf_counter() - t0, indefinite_steps=indefinite,
        first_correction=first * sc.length, hessian=Hz,
        stiffness_scale=sc.stiffness)
