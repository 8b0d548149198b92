"""The band linear algebra (dea_twin/model/linalg.py) against LAPACK and dense solves.

Independent references: scipy.linalg.cholesky_banded / cho_solve_banded (LAPACK's
banded Cholesky), scipy.linalg.solve and numpy.linalg.eigvalsh on the dense matrix.
The matrices are SPD with the full half-bandwidth u = 10 (A = L L^T, L lower with
bandwidth 5) and diagonals spread over decades, or indefinite.
"""

import numpy as np
import pytest
from scipy.linalg import cho_solve_banded, cholesky_banded, solve

from dea_twin.model import linalg
from dea_twin.model.geometry import BANDWIDTH
from dea_twin.model.jit import HAVE_NUMBA
from helpers import dense_to_band

U = BANDWIDTH
needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason='numba not installed')
SIZES = [1, 5, 10, 11, 12, 25, 200]


def _band(A: np.ndarray) -> np.ndarray:
    """LAPACK upper band storage (U + 1, n) of a symmetric band matrix (the oracle's own)."""
    return dense_to_band(A, U)


def _spd(n: int, rng, decades: float = 4.0) -> np.ndarray:
    """A random SPD matrix of half-bandwidth U, rows and columns scaled over ``decades``."""
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(max(0, i - U // 2), i + 1):
            L[i, j] = rng.normal()
        L[i, i] = abs(L[i, i]) + 3.0      # well conditioned: the factor is well determined
    D = np.diag(10.0 ** rng.uniform(-decades / 2, decades / 2, n))
    return D @ L @ L.T @ D


def _indefinite(n: int, rng) -> np.ndarray:
    A = rng.standard_normal((n, n))
    return np.triu(np.tril(A + A.T, U), -U)


def _close(actual, desired, rtol=1e-10):
    np.testing.assert_allclose(actual, desired, rtol=rtol,
                               atol=rtol * max(np.abs(desired).max(), 1e-300))


@needs_numba
@pytest.mark.parametrize('n', SIZES)
def test_scaled_factor_and_solves_match_lapack_and_a_dense_solve(n):
    rng = np.random.default_rng(n)
    A = _spd(n, rng)
    s = rng.uniform(0.5, 2.0, n)
    e_ref = 3.0
    Az = A * np.outer(s, s) / e_ref
    abz = _band(Az)
    b = rng.normal(size=n)
    R, Hz, dinv = np.empty((n, U + 1)), np.empty((n, U + 1)), np.empty(n)
    y = b.copy()
    assert linalg.cholesky_scaled(np.ascontiguousarray(_band(A).T), R, Hz, dinv, s, e_ref, y,
                                  np.empty(U + 1))
    np.testing.assert_allclose(Hz.T, abz, rtol=1e-14, atol=0)   # the scaled matrix
    ref = cholesky_banded(abz, lower=False)
    _close(R.T, ref, 1e-12)
    np.testing.assert_array_equal(dinv, 1.0 / R[:, U])
    x_dense = solve(Az, b, assume_a='pos')
    linalg.back_solve(R, dinv, y)              # the fused forward solve, then back
    _close(y, x_dense)
    x = b.copy()
    linalg.cho_solve(R, dinv, x)
    _close(x, x_dense)
    _close(x, cho_solve_banded((ref, False), b))
    assert linalg.forward_norm2(R, dinv, b) == pytest.approx(b @ x_dense, rel=1e-10)


@needs_numba
def test_scaled_factor_in_place_and_without_a_right_hand_side():
    n = 40
    rng = np.random.default_rng(7)
    T = np.ascontiguousarray(_band(_spd(n, rng)).T)
    s = rng.uniform(0.5, 2.0, n)
    R, Hz, dinv, y = np.empty_like(T), np.empty_like(T), np.empty(n), rng.normal(size=n)
    assert linalg.cholesky_scaled(T, R, Hz, dinv, s, 2.0, y, np.empty(U + 1))
    A_in, Hz2, dinv2 = T.copy(), np.empty_like(T), np.empty(n)
    assert linalg.cholesky_scaled(A_in, A_in, Hz2, dinv2, s, 2.0, np.empty(0), np.empty(U + 1))
    np.testing.assert_array_equal(A_in, R)     # in place (R is A), as the Newton kernels do
    np.testing.assert_array_equal(Hz2, Hz)
    np.testing.assert_array_equal(dinv2, dinv)


@needs_numba
@pytest.mark.parametrize('n', SIZES)
def test_both_factorisations_run_one_elimination(n):
    """cholesky_scaled with s = 1, e_ref = 1 and cholesky_shifted with shift 0 factorise
    the same matrix with the same core: bitwise the same factor."""
    T = np.ascontiguousarray(_band(_spd(n, np.random.default_rng(100 + n))).T)
    R1, Hz, d1 = np.empty_like(T), np.empty_like(T), np.empty(n)
    assert linalg.cholesky_scaled(T, R1, Hz, d1, np.ones(n), 1.0, np.zeros(n), np.empty(U + 1))
    R2, d2 = np.empty_like(T), np.empty(n)
    assert linalg.cholesky_shifted(T, 0.0, linalg.PIVOT_FLOOR, R2, d2)
    np.testing.assert_array_equal(R1, R2)
    np.testing.assert_array_equal(d1, d2)


@needs_numba
@pytest.mark.parametrize('n', [5, 11, 200])
def test_shifted_factor_matches_lapack_on_both_sides_of_the_lowest_eigenvalue(n):
    """band_factor: the same positive-definiteness verdict as LAPACK (with the pivot
    floor) on both sides of -lambda_min, and the same solves and |R^-T b|^2."""
    rng = np.random.default_rng(n)
    H = _indefinite(n, rng)
    lam = np.linalg.eigvalsh(H)[0]
    band = _band(H)
    T = np.ascontiguousarray(band.T)
    b = rng.standard_normal(n)
    for shift in (-lam - 1e-6, -lam + 1e-6, -lam + 1.0):
        F = linalg.band_factor(T, shift)
        R = linalg.positive_definite_factor(band, shift)
        assert (F is None) == (R is None) == (shift < -lam)
        if F is not None:
            x = solve(H + shift * np.eye(n), b)
            _close(F.solve(b), x, 1e-7)
            _close(cho_solve_banded((R, False), b), x, 1e-7)
            assert F.inverse_norm2(b) == pytest.approx(b @ x, rel=1e-7)
            assert F.shift == shift


@needs_numba
def test_not_positive_definite_is_refused_by_every_factorisation():
    n = 30
    A = _spd(n, np.random.default_rng(1))
    A[17, 17] = -1.0
    T = np.ascontiguousarray(_band(A).T)
    assert not linalg.cholesky_scaled(T, np.empty_like(T), np.empty_like(T), np.empty(n),
                                      np.ones(n), 1.0, np.zeros(n), np.empty(U + 1))
    assert linalg.band_factor(T) is None
    assert linalg.positive_definite_factor(_band(A)) is None
    assert linalg.band_factor(np.full((n, U + 1), np.nan)) is None     # NaN: no pivot > 0


@needs_numba
def test_the_pivot_floor_is_one_rule_in_every_factorisation():
    """A pivot below PIVOT_FLOOR x the largest diagonal entry (anywhere in the matrix, also
    after the pivot) is not positive definite, in LAPACK's path and both compiled ones."""
    n = 30
    for small in (1e-13, 1e-11):                 # below / above the floor (largest entry 1)
        diag = np.full(n, 1e-3)
        diag[0] = small
        diag[-1] = 1.0                           # the largest entry comes 29 rows later
        band = np.zeros((U + 1, n))
        band[U] = diag
        expected = small >= linalg.PIVOT_FLOOR
        assert (linalg.positive_definite_factor(band) is not None) == expected
        T = np.ascontiguousarray(band.T)
        ok = linalg.cholesky_scaled(T.copy(), T.copy(), np.empty_like(T), np.empty(n),
                                    np.ones(n), 1.0, np.zeros(n), np.empty(U + 1))
        assert ok == expected
        assert (linalg.band_factor(T) is not None) == expected
        assert linalg.band_factor(T, floor=0.0) is not None     # floor 0: LAPACK's own rule


def test_band_storage_products_and_the_lowest_eigenvalue():
    rng = np.random.default_rng(3)
    for n in (1, 12, 60):
        H = _indefinite(n, rng)
        band = _band(H)
        np.testing.assert_array_equal(linalg.band_to_dense(band), H)
        x = rng.normal(size=n)
        _close(linalg.band_matvec(band, x), H @ x, 1e-13)
        assert linalg.lowest_eigenvalue(band) == pytest.approx(np.linalg.eigvalsh(H)[0],
                                                               rel=1e-10)


def test_lowest_eigenvalue_of_a_long_band_by_shift_invert():
    """Above n = 600 the ARPACK path (shift-invert about a Gershgorin bound), on a matrix
    with one low, isolated (negative) eigenvalue."""
    n = 700
    H = _spd(n, np.random.default_rng(4), decades=0.0)
    H[350, 350] -= 60.0
    want = np.linalg.eigvalsh(H)[0]
    assert linalg.lowest_eigenvalue(_band(H)) == pytest.approx(want, rel=1e-8, abs=1e-10)


@needs_numba
def test_dot():
    a, b = np.random.default_rng(0).standard_normal((2, 50))
    assert linalg.dot(a, b) == pytest.approx(a @ b, rel=1e-12)
    assert linalg.dot(a[:0], b[:0]) == 0.0
