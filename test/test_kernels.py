"""The compiled banded Cholesky and triangular solves against LAPACK (scipy)."""

import numpy as np
import pytest
from scipy.linalg import cho_solve_banded, cholesky_banded

from dea_twin.model import kernels

pytestmark = pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba not installed')
U = 10


def _spd_band(n, rng):
    """A random SPD matrix of bandwidth U in LAPACK upper band storage (U + 1, n)."""
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(max(0, i - U // 2), i + 1):
            L[i, j] = rng.normal()
        L[i, i] = abs(L[i, i]) + 3.0      # well conditioned: the factor is well determined
    A = L @ L.T
    ab = np.zeros((U + 1, n))
    for d in range(min(U, n - 1) + 1):
        ab[U - d, d:] = np.diag(A, d)
    return A, ab


@pytest.mark.parametrize('n', [1, 5, 10, 11, 12, 25, 200])
def test_cholesky_and_solve_match_lapack(n):
    rng = np.random.default_rng(n)
    A, ab = _spd_band(n, rng)
    s = rng.uniform(0.5, 2.0, n)
    e_ref = 3.0
    Az = A * np.outer(s, s) / e_ref
    abz = np.zeros_like(ab)
    for d in range(min(U, n - 1) + 1):
        abz[U - d, d:] = np.diag(Az, d)
    b = rng.normal(size=n)
    R = np.empty((n, U + 1))
    Hz = np.empty((n, U + 1))
    dinv = np.empty(n)
    y = b.copy()
    assert kernels._cholesky(np.ascontiguousarray(ab.T), R, Hz, dinv, s, e_ref, y,
                             kernels.local_scratch())
    np.testing.assert_allclose(Hz.T, abz, rtol=1e-14, atol=0)
    ref = cholesky_banded(abz, lower=False)
    np.testing.assert_allclose(R.T, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    x_ref = cho_solve_banded((ref, False), b)
    kernels._back_solve(R, dinv, y)            # the fused forward solve, then back
    np.testing.assert_allclose(y, x_ref, rtol=1e-10, atol=1e-12)
    x = b.copy()
    kernels._cho_solve(R, dinv, x)
    np.testing.assert_allclose(x, x_ref, rtol=1e-10, atol=1e-12)
    # in place (R is A), as _newton does
    A_in = np.ascontiguousarray(ab.T).copy()
    assert kernels._cholesky(A_in, A_in, Hz, dinv, s, e_ref, b.copy(), kernels.local_scratch())
    np.testing.assert_array_equal(A_in, R)


def test_cholesky_rejects_indefinite():
    n = 30
    A, ab = _spd_band(n, np.random.default_rng(1))
    ab[U, 17] = -1.0
    out = np.empty((n, U + 1))
    assert not kernels._cholesky(np.ascontiguousarray(ab.T), out, np.empty((n, U + 1)),
                                 np.empty(n), np.ones(n), 1.0, np.zeros(n),
                                 kernels.local_scratch())


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba is not installed')
def test_compiled_and_lapack_positive_definiteness_agree_on_the_pivot_floor():
    """One rule in both: a pivot below PIVOT_FLOOR x the largest diagonal entry (anywhere in
    the matrix, also after the pivot) is not positive definite."""
    from dea_twin.model.solver import positive_definite_factor
    n = 30
    for small in (1e-13, 1e-11):                 # below / above the floor (largest entry 1)
        diag = np.full(n, 1e-3)
        diag[0] = small
        diag[-1] = 1.0                           # the largest entry comes 29 rows later
        band = np.zeros((11, n))
        band[10] = diag
        expected = small >= kernels.PIVOT_FLOOR
        assert (positive_definite_factor(band) is not None) == expected
        A = np.ascontiguousarray(band.T)         # transposed band storage of the kernel
        ok = kernels._cholesky(A.copy(), A.copy(), np.empty_like(A), np.empty(n), np.ones(n),
                               1.0, np.zeros(n), kernels.local_scratch())
        assert ok == expected


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba is not installed')
def test_hot_kernels_are_compiled_without_reference_counts():
    """The kernels of the hot paths are compiled with numba's ``_nrt`` off (an atomic
    increment and decrement per array per call otherwise: a quarter of an integration);
    what they compute is checked by the rest of the suite against references."""
    from dea_twin.model.integrator import march, stage
    hot = (kernels._evaluate, kernels._cholesky, kernels._cho_solve, kernels._back_solve,
           kernels._newton, kernels._newton_short, kernels._newton_command,
           stage.solve_stage, march.march)
    for f in hot:
        assert f.targetoptions.get('_nrt') is False, f.py_func.__name__
    # the allocating entry points keep numba's runtime (they own the work arrays)
    assert march.compiled_integrate.targetoptions.get('_nrt', True) is not False
