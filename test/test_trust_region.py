"""The trust-region step and the cold start after the shift search was warm-started and
compiled (issue 12 item 2), and the warm update's lean path (item 3).

Independent references: dense ``scipy.linalg.eigh`` (the exact More-Sorensen solution of
the subproblem), LAPACK's banded Cholesky, the numpy backend of the energy. (The compiled
factors themselves: test_linalg.py.)
"""

import numpy as np
import pytest
from scipy.linalg import cho_solve_banded, eigh

from dea_twin.model import kernels, linalg, trust_region
from dea_twin.model.energy import Energy
from dea_twin.model.errors import CommandError, PullInError
from dea_twin import load_scene
from dea_twin.model.system import System
from dea_twin.model.twin import Twin
from helpers import dense_to_band

U = 10
needs_numba = pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba is not installed')


def _band(H: np.ndarray) -> np.ndarray:
    return dense_to_band(H, U)


def _random_banded(n: int, rng, shift: float = 0.0) -> np.ndarray:
    A = rng.standard_normal((n, n))
    H = np.triu(np.tril(A + A.T, U), -U)
    return H + shift * np.eye(n)


def _exact_step(H: np.ndarray, g: np.ndarray, radius: float) -> np.ndarray:
    """The exact solution of min g.p + p.H.p/2, |p| <= radius, by eigh: p(mu) =
    -(H + mu I)^-1 g with |p(mu)| = radius, mu > -lambda_min (the easy case)."""
    w, V = eigh(H)
    c = V.T @ g

    def norm(mu):
        return float(np.linalg.norm(c / (w + mu)))

    if w[0] > 0 and norm(0.0) <= radius:
        return -V @ (c / w)
    lo = max(0.0, -w[0]) + 1e-15 * max(1.0, abs(w[0]))
    hi = lo + 1.0
    while norm(hi) > radius:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if norm(mid) > radius else (lo, mid)
    return -V @ (c / (w + hi))


def _model_value(H, g, p):
    return float(g @ p + 0.5 * p @ H @ p)


@pytest.mark.parametrize('backend', ['numpy', pytest.param('numba', marks=needs_numba)])
def test_step_is_the_exact_solution_for_its_own_radius(backend):
    """On indefinite and positive-definite banded H, the step is the exact trust-region
    solution (dense eigh) for the radius |p| it reached, and |p| is within 10 % of the
    radius; warm-started from the memory of the step before (the Hessian moved a little)
    it still is, both when the warm shift is below the solution and above it."""
    old = kernels.set_backend(backend)
    try:
        rng = np.random.default_rng(7)
        n, ns = 60, 1.0
        memory: dict = {}
        H0 = _random_banded(n, rng)
        g = rng.standard_normal(n)
        cases = [(H0, 0.5), (H0 + 0.01 * np.eye(n), 0.5), (H0 + 0.02 * np.eye(n), 2.0),
                 (H0 + 0.03 * np.eye(n), 0.05), (_random_banded(n, rng, 12.0), 0.3)]
        for H, radius in cases:
            band = _band(H)
            R = linalg.positive_definite_factor(band)
            p = trust_region.trust_region_step(band, g, radius, ns, R, memory=memory)
            pn = float(np.linalg.norm(p))
            assert abs(pn - radius) <= 0.1 * radius + 1e-12 or (R is not None and pn < radius)
            exact = _exact_step(H, g, pn)
            assert np.linalg.norm(p - exact) <= 1e-7 * max(1.0, pn)
            if R is None:
                assert memory['mu'] > -np.linalg.eigvalsh(H)[0]    # a positive-definite shift
    finally:
        kernels.set_backend(old)


@needs_numba
def test_hard_case_reaches_the_radius_along_the_lowest_mode():
    """g orthogonal to the lowest eigenvector (the hard case): the step reaches the radius
    and its model value is the dense optimum (the lowest mode added) to 1e-3 (the shift is
    bracketed to 2 % above -lambda_min, so p is p(mu) there, not on the eigenspace's
    complement exactly), and far below the best step without the lowest mode."""
    rng = np.random.default_rng(3)
    n = 40
    H = _random_banded(n, rng)
    w, V = eigh(H)
    g = rng.standard_normal(n)
    g -= (V[:, 0] @ g) * V[:, 0]
    c = V.T @ g
    radius = 2.0 * float(np.linalg.norm(c[1:] / (w[1:] - w[0])))   # beyond p(-lambda_min)
    p = trust_region.trust_region_step(_band(H), g, radius, 1.0, None)
    assert abs(np.linalg.norm(p) - radius) <= 0.1 * radius
    p0 = -V[:, 1:] @ (c[1:] / (w[1:] - w[0]))
    tau = np.sqrt(radius**2 - p0 @ p0)
    best = min(_model_value(H, g, p0 + s * tau * V[:, 0]) for s in (-1, 1))
    # the solver's |p| is within 10 % of radius: compare with the optimum at its own |p|
    tau_p = np.sqrt(max(np.linalg.norm(p)**2 - p0 @ p0, 0.0))
    best_p = min(_model_value(H, g, p0 + s * tau_p * V[:, 0]) for s in (-1, 1))
    assert _model_value(H, g, p) <= best_p + 1e-3 * abs(best)
    assert _model_value(H, g, p) < _model_value(H, g, p0) - 0.1 * abs(best)


@needs_numba
def test_small_helpers_against_numpy():
    rng = np.random.default_rng(0)
    a, b, w = rng.standard_normal((3, 50))
    assert kernels.bounds(a) == (a.min(), a.max())
    assert all(np.isnan(kernels.bounds(np.array([0.0, np.nan, 1.0]))))
    assert kernels.largest_move(a, b, np.abs(w)) == np.max(np.abs(a - b) * np.abs(w))
    k = rng.uniform(1, 2, (50, 5))
    de, act = rng.uniform(1e3, 2e3, 50), rng.uniform(0, 1, 50)
    k0 = k.copy()
    worst = kernels.soften(k, de, 0.7, act)
    assert worst == pytest.approx(np.max(0.7 * act))
    assert np.array_equal(k[:, [0, 3, 4]], k0[:, [0, 3, 4]])
    assert np.allclose(k[:, 1], de * (1 - 0.7 * act)) and np.array_equal(k[:, 1], k[:, 2])


@pytest.mark.parametrize('backend', ['numpy', pytest.param('numba', marks=needs_numba)])
def test_command_energy_equals_a_fresh_energy(backend):
    """System.energy for a command (the template's tables, one column pair replaced, the
    packed arrays shared) evaluates exactly as an Energy built from scratch; the template
    is never written to."""
    old = kernels.set_backend(backend)
    try:
        scene = load_scene(None, taxels=5, frame_stiffness=50.0, de_stiffness=[1.9e4, 2e4,
                                                                              2.1e4, 2e4, 1.8e4])
        system = System(scene)
        q = system.geometry.q_flat + 1e-4 * np.random.default_rng(2).standard_normal(system.n)
        template_k = system.energy(np.zeros(5)).k.copy()
        from dea_twin.model.activation import effective_de_stiffness
        for a in (np.array([0, 0.3, 1.0, 0.2, 0.0]), np.array([0.9, 0, 0, 0, 0.1])):
            fast = system.energy(a)
            fresh = Energy(system.geometry, effective_de_stiffness(a, scene))
            for x, y in zip(fast.evaluate(q), fresh.evaluate(q)):
                assert np.array_equal(x, y)
            assert np.array_equal(fast.k, fresh.k)
        assert np.array_equal(system.energy(np.zeros(5)).k, template_k)
        assert np.array_equal(system.template.k, template_k)
        with pytest.raises(PullInError, match='taxel 2'):
            system.energy(np.array([0, 1.0 / scene.activation_drop, 0, 0, 0]))
    finally:
        kernels.set_backend(old)


def test_command_errors_name_the_value():
    twin = Twin(load_scene(None))
    for bad, words in (([0, np.nan, 0], 'taxel 2 value nan is not finite'),
                       ([0, 0, np.inf], 'taxel 3 value inf is not finite'),
                       ([0, 1.5, 0], 'taxel 2 value 1.5 is outside [0, 1]'),
                       ([-0.1, 0, 0], 'taxel 1 value -0.1 is outside')):
        with pytest.raises(CommandError, match=words.replace('[', r'\[').replace(']', r'\]')):
            twin.update(activation=bad)
    with pytest.raises(CommandError, match='taxel 1 value -1.0 V is outside'):
        twin.update(voltage=[-1.0, 0, 0])
    a, v = twin.command(voltage=[0.0, 1000.0, 0.0])
    assert a[1] == pytest.approx((1000.0 / twin.scene.full_activation_voltage) ** 2)


def _certified_by_lapack(scene, q) -> None:
    """q is a minimum by the numpy backend and LAPACK: Hessian positive definite (pivot
    floor) and largest Newton correction <= tol L_ref (the solver's certificate, computed
    without any of the compiled code)."""
    old = kernels.set_backend('numpy')
    try:
        system = System(scene)
        energy = system.energy(np.zeros(scene.n))
        sc = trust_region.Scaling(energy)
        _, g, band = energy.evaluate(q)
        Hz = band * sc.band_scale
        R = linalg.positive_definite_factor(Hz)
        assert R is not None
        dz = cho_solve_banded((R, False), -sc.gradient(g))
        assert np.max(np.abs(dz)) <= 10 * scene.solver_tolerance
    finally:
        kernels.set_backend(old)


@needs_numba
@pytest.mark.parametrize('n, prestretch', [(1000, 'scaled'), (1000, 0.01), (10000, 'scaled')])
def test_cold_start_reaches_the_state_of_the_old_mechanism(n, prestretch, monkeypatch):
    """Gravity off, where the cold start reaches a verified physical state: the compiled
    factors with warm-started shifts reach the state of the mechanism they replace (the
    numpy backend, LAPACK factors, every shift searched from zero: no memory between
    steps) to 1e-9 m, certified by LAPACK."""
    pre = 0.01 * n / 3 if prestretch == 'scaled' else prestretch
    scene = load_scene(None, taxels=n, prestretch=pre, gravity=0.0)
    fast = Twin(scene).reference
    assert fast.ok and fast.physical
    step = trust_region.trust_region_step
    monkeypatch.setattr(trust_region, 'trust_region_step',
                        lambda *args, memory=None, **kw: step(*args, **kw))
    old = kernels.set_backend('numpy')
    try:
        slow = Twin(scene).reference
    finally:
        kernels.set_backend(old)
    assert slow.ok
    assert np.max(np.abs(fast.q - slow.q)) <= 1e-9
    _certified_by_lapack(scene, fast.q)


@needs_numba
def test_long_array_under_gravity_is_verified_and_flagged():
    """N = 1000 with gravity: no upright stable state; the cold start ends in a verified
    minimum (LAPACK certificate) flagged by the validity rules."""
    scene = load_scene(None, taxels=1000, prestretch=0.01 * 1000 / 3, gravity=9.81)
    ref = Twin(scene).reference
    assert ref.ok and not ref.physical and ref.violations
    _certified_by_lapack(scene, ref.q)


def test_soft_mode_below_the_rounding_of_v_converges():
    """The folded array (prestretch -0.2), at the cold start's load step 1/8 from state (b):
    a minimum with two soft modes (lambda ~1e-7 k_ref). Displaced 1e-3 L_ref along either,
    the remaining decrease (~1e-13 E_ref) is below V's rounding bound, and the steps on a
    small trust radius lower V but raise the largest gradient entry: judged by that, each
    was rejected and the radius collapsed (STEP_TOO_SMALL, Newton correction ~1e-3); judged
    by the trapezoid estimate of the decrease from the gradients, it converges in ~10."""
    from dea_twin.model.linalg import band_to_dense
    scene = load_scene(None, prestretch=-0.2)
    system = System(scene)
    d_b = np.full(scene.n, scene.bias_anchor_depth)
    lam = 0.125
    energy = system.energy(np.zeros(scene.n), gravity_scale=lam,
                           bias_free_length=d_b + lam * (scene.bias_free_length - d_b))
    base = trust_region.minimize(energy, system.geometry.q_flat, max_iter=1000, pivot_floor=0.0)
    assert base.ok
    sc = trust_region.Scaling(energy)
    w, modes = np.linalg.eigh(band_to_dense(base.hessian))
    assert 0 < w[1] < 1e-6
    for k in (0, 1):
        for delta in (1e-3, -1e-3):
            q0 = base.x + sc.s * delta * modes[:, k]
            r = trust_region.minimize(energy, q0, max_iter=200, max_step=1e-4, pivot_floor=0.0)
            assert r.ok, (k, delta, r.message, r.iterations)
            assert r.iterations <= 50
            assert np.max(np.abs((r.x - base.x) / sc.s)) <= 1e-6
            # a minimum by LAPACK's own eigenvalues, not the solver's Cholesky certificate
            assert np.linalg.eigvalsh(band_to_dense(energy.hessian_band(r.x)))[0] > 0
