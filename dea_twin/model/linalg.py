"""Banded linear algebra of the Hessian: Cholesky factors, triangular solves, products.

The Hessian H (n, n) of V (n = 9 N - 2 coordinates, taxel-major) is symmetric with
half-bandwidth u = :data:`~dea_twin.model.geometry.BANDWIDTH` = 10: a taxel's 11 local
coordinates couple only among themselves. It is stored in one of two layouts, never
dense (but for tests and small n, :func:`band_to_dense`):

* **LAPACK upper band storage** ``band`` (u + 1, n): band[u + i - j, j] = H[i, j] for
  max(0, j - u) <= i <= j (scipy.linalg.cholesky_banded(lower=False)); the entries
  band[c, j] with c < u - j (above the matrix) are 0. The numpy path, the trust region's
  Hz and SolveResult.hessian use it.
* **Transposed band storage** ``T`` (n, u + 1), C-contiguous: T[j, u + i - j] = H[i, j],
  the transpose of the above: row j holds column j of the upper triangle contiguously,
  which is what a column-by-column elimination reads. Entries with i < 0 (T[j, c],
  c < u - j) are ignored on input. The compiled kernels use it.

A Cholesky factor R (upper triangular, R^T R = A) is stored like its matrix, in
transposed band storage (n, u + 1) with the entries above the matrix 0, together with
dinv (n,) = 1 / R_jj (the solves multiply by it). Units: those of the matrix factorised;
the solvers pass the dimensionless scaled Hessian Hz = D H D / E_ref (D = diag(s), see
:class:`dea_twin.model.trust_region.Scaling`), whose entries are stiffness ratios.

Numerics, and why:

* **One elimination** (:func:`eliminate_column`), right-looking: each pivot's column is
  scaled by the reciprocal of the pivot, then a rank-1 update of the u x u block after it,
  so the dependency chain from one pivot to the next is a few operations long. Both
  factorisations run it: :func:`cholesky_scaled` (the Newton steps' factor, scaling the
  matrix as its rows enter and fused with the first triangular solve) and
  :func:`cholesky_shifted` (the trust region's H + shift I). It is inlined into each
  (numba IR inlining), so each keeps its own compile options and the operations of every
  entry happen in the same order in both.
* **Positive definiteness** is one rule everywhere (here, the LAPACK path of
  :func:`positive_definite_factor`, the solvers' certificates): a pivot <= 0, or below
  :data:`PIVOT_FLOOR` times the largest diagonal entry, is not positive definite.
* **Constant loop bounds** inside the band (the full band, then the last u columns
  separately): unrolled, measured 2x faster than one loop with min(u, ...) (N = 3 and
  N = 100). The triangular solves are column-oriented (each solved entry updated into
  the next u), so the chain from one entry to the next is one multiply-add.
* The hot kernels (:func:`cholesky_scaled`, :func:`cho_solve`, :func:`back_solve`,
  :func:`dot`) allocate nothing and are compiled without numba's reference counts
  (:data:`dea_twin.model.jit.BORROWED_OPTIONS`); :func:`cholesky_shifted` and
  :func:`forward_norm2` allocate a small work array and keep them. All are compiled with
  reassociation allowed (:data:`~dea_twin.model.jit.FASTMATH`), single-threaded: BLAS
  threads stall on a loaded machine, and LAPACK's banded routines cost a Python call each.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import LinAlgError, cho_solve_banded, cholesky_banded

from .geometry import BANDWIDTH
from .jit import jit_fast, jit_fast_borrowed, jit_inline

# A Cholesky pivot below PIVOT_FLOOR times the largest diagonal entry is rounding, not
# curvature: the matrix is singular to float64 (a neutral mode), not positive definite.
# Every positive-definiteness test of the project uses it.
PIVOT_FLOOR = 1e-12


# -- the compiled factorisations and solves (transposed band storage) ---------------------

@jit_inline
def eliminate_column(R, dinv, l, y, k, limit):
    """Column k of the right-looking elimination R^T R = A, in place, the one core of both
    factorisations. R: (n, u + 1) transposed band storage whose rows k .. k + u hold A's
    entries as updated by the columns before k (rows that enter later are untouched).
    limit: the smallest pivot accepted (PIVOT_FLOOR times the largest diagonal entry).

    False, with R partly factorised, when the pivot R[k, u] is not > 0 and >= limit (not
    positive definite). Else R[k, u] = sqrt(pivot), dinv[k] = 1 / R[k, u], column k's
    entries below the diagonal (R[k + a, u - a], a = 1 .. u) scaled by it and kept in l
    (u + 1,) as l[a], then the rank-1 update of the u x u block after it, and, when y
    (n,) is not empty, the forward solve's step of column k: y[k] /= R_kk, then
    y[k + a] -= l[a] y[k] (y <- R^-T y once every column is done)."""
    n = R.shape[0]
    U = BANDWIDTH
    d = R[k, U]
    if not (d > 0.0 and d >= limit):
        return False
    dk = np.sqrt(d)
    R[k, U] = dk
    inv = 1.0 / dk
    dinv[k] = inv
    solve = y.shape[0] > 0
    if k + U < n:                   # the full band (constant loop bounds)
        for a in range(1, U + 1):
            la = R[k + a, U - a] * inv
            R[k + a, U - a] = la
            l[a] = la
        if solve:
            yk = y[k] * inv
            y[k] = yk
            for a in range(1, U + 1):
                y[k + a] -= l[a] * yk
        for a in range(1, U + 1):
            la = l[a]
            for b in range(1, a + 1):
                R[k + a, U + b - a] -= la * l[b]
    else:                           # the last U columns
        m = n - 1 - k
        for a in range(1, m + 1):
            la = R[k + a, U - a] * inv
            R[k + a, U - a] = la
            l[a] = la
        if solve:
            yk = y[k] * inv
            y[k] = yk
            for a in range(1, m + 1):
                y[k + a] -= l[a] * yk
        for a in range(1, m + 1):
            la = l[a]
            for b in range(1, a + 1):
                R[k + a, U + b - a] -= la * l[b]
    return True


@jit_fast_borrowed
def cholesky_scaled(A, R, Hz, dinv, s, e_ref, y, l):
    """R^T R = D A D / e_ref (D = diag(s)), the Newton steps' factor, fused with the first
    triangular solve: True when positive definite (:data:`PIVOT_FLOOR`, see
    :func:`eliminate_column`), else False with R, Hz and y partly written.

    A: (n, u + 1) transposed band storage of a symmetric matrix (the unscaled Hessian
    [N/m, N, N m]); s: (n,) the scales [m] (or [rad]), e_ref [J]: Hz and R are then
    dimensionless. R (n, u + 1): the factor; it may be A (factorised in place: each entry
    of A is read before it is overwritten). Hz (n, u + 1): the scaled matrix D A D / e_ref,
    written on the way (the scaling is applied as each row enters the active block: one
    pass over A). dinv (n,): 1 / R_jj. y (n,): y <- R^-T y in place, column by column as
    the pivots are found (the first half of :func:`cho_solve`; the second is
    :func:`back_solve`); an empty y skips it. l (u + 1,): work."""
    n = A.shape[0]
    U = BANDWIDTH
    dmax = 0.0                          # largest scaled diagonal entry (one pass first)
    for j in range(n):
        dmax = max(dmax, A[j, U] * s[j] * s[j] / e_ref)
    for i in range(min(U, n)):          # the first rows, with their unused corner zeroed
        si = s[i] / e_ref
        for c in range(U + 1):
            jc = i - U + c
            v = A[i, c] * s[jc] * si if jc >= 0 else 0.0
            R[i, c] = v
            Hz[i, c] = v
    limit = PIVOT_FLOOR * dmax
    for k in range(n):
        if k + U < n:                   # row k + U enters the active block
            i = k + U
            si = s[i] / e_ref
            for c in range(U + 1):
                v = A[i, c] * s[k + c] * si
                R[i, c] = v
                Hz[i, c] = v
        if not eliminate_column(R, dinv, l, y, k, limit):
            return False
    return True


@jit_fast
def cholesky_shifted(T, shift, floor, R, dinv):
    """R^T R = H + shift I, the trust region's factor: True when positive definite, else
    False (a pivot <= 0 or below floor times the largest diagonal entry of H + shift I).

    T: (n, u + 1) transposed band storage of H (entries above the matrix ignored); shift
    and H in the same units (the trust region's: dimensionless). R (n, u + 1): the factor,
    the same layout (entries above the matrix 0), for :func:`cho_solve`; dinv (n,):
    1 / R_jj."""
    n = T.shape[0]
    U = BANDWIDTH
    l = np.zeros(U + 1)
    dmax = -np.inf
    for j in range(n):
        for c in range(U + 1):
            R[j, c] = T[j, c]
        R[j, U] += shift
        dmax = max(dmax, R[j, U])
    for j in range(min(U, n)):
        for c in range(U - j):
            R[j, c] = 0.0
    limit = floor * dmax
    no_rhs = np.empty(0)
    for k in range(n):
        if not eliminate_column(R, dinv, l, no_rhs, k, limit):
            return False
    return True


@jit_fast_borrowed
def cho_solve(R, dinv, x):
    """x <- (R^T R)^-1 x, in place (x: (n,)), for a factor R (n, u + 1) and dinv (n,) of
    :func:`cholesky_scaled` or :func:`cholesky_shifted`: R^T y = x, then
    :func:`back_solve`."""
    n = R.shape[0]
    U = BANDWIDTH
    full = max(n - U, 0)
    for j in range(full):             # R^T y = b: the full band (constant loop bound)
        xj = x[j] * dinv[j]
        x[j] = xj
        for a in range(1, U + 1):
            x[j + a] -= R[j + a, U - a] * xj
    for j in range(full, n):          # the last U entries
        xj = x[j] * dinv[j]
        x[j] = xj
        for a in range(1, n - j):
            x[j + a] -= R[j + a, U - a] * xj
    back_solve(R, dinv, x)


@jit_fast_borrowed
def back_solve(R, dinv, x):
    """x <- R^-1 x, in place (the second half of :func:`cho_solve`); R (n, u + 1), dinv and
    x (n,)."""
    n = R.shape[0]
    U = BANDWIDTH
    for m in range(n - 1, U - 1, -1):  # R x = y: the full band (constant loop bound)
        xm = x[m] * dinv[m]
        x[m] = xm
        for a in range(1, U + 1):
            x[m - a] -= R[m, U - a] * xm
    for m in range(min(U, n) - 1, -1, -1):   # the first U entries
        xm = x[m] * dinv[m]
        x[m] = xm
        for a in range(1, m + 1):
            x[m - a] -= R[m, U - a] * xm


@jit_fast
def forward_norm2(R, dinv, b):
    """|R^-T b|^2 = b . (R^T R)^-1 b for a factor R (n, u + 1) and dinv (n,) of
    :func:`cholesky_shifted`; b (n,) unchanged."""
    n = R.shape[0]
    U = BANDWIDTH
    y = b.copy()
    s = 0.0
    for j in range(n):
        yj = y[j] * dinv[j]
        s += yj * yj
        for a in range(1, min(U, n - 1 - j) + 1):
            y[j + a] -= R[j + a, U - a] * yj
    return s


@jit_fast_borrowed
def dot(x, y):
    """x . y of two (n,) arrays in one compiled loop (BLAS ddot spawns threads for long
    vectors, which stall on a loaded machine)."""
    s = 0.0
    for j in range(x.shape[0]):
        s += x[j] * y[j]
    return s


class BandFactor:
    """A compiled Cholesky factor R^T R = H + shift I of a symmetric band matrix H.

    R: (n, u + 1) transposed band storage, dinv: (n,) 1 / R_jj (see the module docstring);
    shift in H's units. The arrays may be work buffers of the caller (see
    :func:`band_factor`)."""

    __slots__ = ('R', 'dinv', 'shift')

    def __init__(self, R: np.ndarray, dinv: np.ndarray, shift: float):
        self.R, self.dinv, self.shift = R, dinv, shift

    def solve(self, b: np.ndarray) -> np.ndarray:
        """(H + shift I)^-1 b for b (n,), a new (n,) array."""
        x = np.array(b, dtype=float)
        cho_solve(self.R, self.dinv, x)
        return x

    def inverse_norm2(self, p: np.ndarray) -> float:
        """p . (H + shift I)^-1 p = |R^-T p|^2 for p (n,): one triangular solve."""
        return forward_norm2(self.R, self.dinv, np.ascontiguousarray(p, dtype=float))


def band_factor(HzT: np.ndarray, shift: float = 0.0, floor: float = PIVOT_FLOOR,
                R: np.ndarray | None = None, dinv: np.ndarray | None = None):
    """The compiled counterpart of :func:`positive_definite_factor`: a :class:`BandFactor`
    of H + shift I, or None when that is not positive definite (a pivot <= 0, or a pivot
    R_kk^2 below ``floor`` times the largest diagonal entry: the same rule).

    HzT: (n, u + 1) C-contiguous, the transpose of H's LAPACK upper band storage
    (u + 1, n). R (n, u + 1) and dinv (n,): buffers to factorise into (fresh arrays when
    None)."""
    n = HzT.shape[0]
    if R is None:
        R, dinv = np.empty((n, BANDWIDTH + 1)), np.empty(n)
    if not cholesky_shifted(HzT, float(shift), float(floor), R, dinv):
        return None
    return BandFactor(R, dinv, shift)


# -- the numpy / LAPACK path (LAPACK upper band storage) ----------------------------------

def positive_definite_factor(band: np.ndarray, shift: float = 0.0,
                             floor: float = PIVOT_FLOOR):
    """Upper banded Cholesky factor R (u + 1, n) of band + shift I (band: LAPACK upper
    storage (u + 1, n)), or None when that is not positive definite: LAPACK fails, or a
    pivot R_kk^2 is below ``floor`` times the largest diagonal entry (singular to float64:
    a neutral mode is not a minimum)."""
    if shift:
        band = band.copy()
        band[-1] += shift
    try:
        R = cholesky_banded(band, lower=False, check_finite=False)
    except LinAlgError:
        return None
    if floor and np.any(R[-1] * R[-1] < floor * np.max(band[-1])):
        return None
    return R


def band_matvec(band: np.ndarray, x: np.ndarray) -> np.ndarray:
    """H x (n,) for a symmetric H in LAPACK upper band storage (u + 1, n) and x (n,)."""
    u, n = band.shape[0] - 1, band.shape[1]
    y = band[u] * x
    for d in range(1, min(u, n - 1) + 1):
        a = band[u - d, d:]
        y[:-d] += a * x[d:]
        y[d:] += a * x[:-d]
    return y


def band_to_dense(band: np.ndarray) -> np.ndarray:
    """The dense symmetric matrix (n, n) from LAPACK upper band storage (u + 1, n) (for
    tests and small n)."""
    u, n = band.shape[0] - 1, band.shape[1]
    H = np.zeros((n, n))
    for d in range(u + 1):
        idx = np.arange(d, n)
        H[idx - d, idx] = band[u - d, d:]
    return H + np.triu(H, 1).T


def lowest_eigenvalue(band: np.ndarray) -> float:
    """Smallest eigenvalue of a symmetric matrix in LAPACK upper band storage (u + 1, n),
    in the matrix's units.

    Dense LAPACK up to n = 600; above, ARPACK in shift-invert mode about a Gershgorin
    lower bound, with banded Cholesky solves: O(N) per iteration."""
    n = band.shape[1]
    if n <= 600:
        return float(np.linalg.eigvalsh(band_to_dense(band))[0])
    from scipy.sparse.linalg import LinearOperator, eigsh
    u = band.shape[0] - 1
    off = np.zeros(n)
    for d in range(1, min(u, n - 1) + 1):
        a = np.abs(band[u - d, d:])
        off[:-d] += a
        off[d:] += a
    sigma = float(np.min(band[u] - off)) - 1e-6 * max(1.0, float(np.max(np.abs(band[u]))))
    R = positive_definite_factor(band, -sigma)
    A = LinearOperator((n, n), matvec=lambda x: band_matvec(band, np.ravel(x)), dtype=float)
    inv = LinearOperator((n, n), matvec=lambda x: cho_solve_banded((R, False), np.ravel(x),
                                                                    check_finite=False),
                         dtype=float)
    w = eigsh(A, k=1, sigma=sigma, OPinv=inv, which='LM', return_eigenvectors=False,
              v0=np.ones(n))
    return float(w[0])
