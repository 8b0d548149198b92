"""Analytic gradient and Hessian of V against central finite differences, N = 1, 3, 7."""

import numpy as np
import pytest
from helpers import assert_allclose, rng

from dea_twin.model import kernels
from dea_twin.model.energy import Energy
from dea_twin.model.linalg import band_to_dense
from dea_twin.model.geometry import Geometry
from dea_twin.model.scene import load_scene
from dea_twin.model.trust_region import Scaling

CASES = {
    'nominal': {},
    'frame_and_gravity': {'frame_stiffness': 3e4, 'gravity': 9.81},
    'no_gravity': {'gravity': 0.0},
    'varied': {'bias_stiffness': 1e4, 'spacer_mass': 0.05, 'frame_stiffness': 50.0},
    'tension_only_slack': {'membrane_model': 'tension_only', 'prestretch': -0.004},
    'bistable': {'bias_model': 'bistable', 'bistable_gap': 0.003, 'bias_stiffness': 1e5},
}


def random_state(geometry: Geometry, generator) -> np.ndarray:
    """A generic state near state (b): every coordinate perturbed, spacers lifted and turned."""
    q = geometry.q_flat.copy()
    q += generator.normal(scale=1e-3, size=q.size)
    q[3::9] += generator.uniform(2e-3, 8e-3, size=geometry.scene.n)   # G_y
    q[4::9] = generator.uniform(-0.5, 0.5, size=geometry.scene.n)      # theta
    return q


BACKENDS = ['numpy'] + (['numba'] if kernels.HAVE_NUMBA else [])


@pytest.fixture(params=BACKENDS)
def backend(request):
    """Run a test on each energy backend (dea_twin.model.kernels), restoring the default."""
    old = kernels.set_backend(request.param)
    yield request.param
    kernels.set_backend(old)


@pytest.mark.parametrize('n', [1, 3, 7])
@pytest.mark.parametrize('case', sorted(CASES))
def test_gradient_and_hessian_match_finite_differences(n, case, backend):
    scene = load_scene(None, taxels=n, **CASES[case])
    geometry = Geometry(scene)
    g_rng = rng(100 * n + len(case))
    k_de = scene.de_stiffness[:, None] * g_rng.uniform(0.8, 1.0, size=(n, 2))
    energy = Energy(geometry, k_de)
    for _ in range(3):
        q = random_state(geometry, g_rng)
        _, g, band = energy.evaluate(q)
        H = band_to_dense(band)
        h = 1e-7
        fd_g = np.empty_like(q)
        fd_H = np.empty((q.size, q.size))
        for j in range(q.size):
            e = np.zeros_like(q)
            e[j] = h
            fd_g[j] = (energy.value(q + e) - energy.value(q - e)) / (2 * h)
            fd_H[:, j] = (energy.gradient(q + e) - energy.gradient(q - e)) / (2 * h)
        # Compare in the solver's scaled variables, where rotations and positions
        # share one unit: raw entries span 1e7 N/m (k_B) down to 1e-2 N m/rad, and
        # a tolerance on raw entries would hide errors in the theta terms.
        # Central differences: truncation O(h^2 V'''), rounding O(eps |V| / h).
        sc = Scaling(energy)
        S = np.outer(sc.s, sc.s) / sc.energy
        gz, fd_gz = sc.gradient(g), sc.gradient(fd_g)
        assert_allclose(gz, fd_gz, rtol=1e-5, atol=1e-6 * np.max(np.abs(gz)))
        assert_allclose(H * S, fd_H * S, rtol=1e-5, atol=1e-7 * np.max(np.abs(H * S)))
        assert_allclose(H, H.T, rtol=0, atol=0)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba not installed')
@pytest.mark.parametrize('n', [1, 3, 7, 40])
@pytest.mark.parametrize('case', sorted(CASES))
def test_backends_agree(n, case):
    """The compiled kernel and the numpy path give the same V, gradient and band."""
    scene = load_scene(None, taxels=n, **CASES[case])
    geometry = Geometry(scene)
    g_rng = rng(7 * n + len(case))
    energy = Energy(geometry, scene.de_stiffness[:, None] * g_rng.uniform(0.8, 1.0, (n, 2)))
    q = random_state(geometry, g_rng)
    out = {}
    for b in ('numpy', 'numba'):
        old = kernels.set_backend(b)
        try:
            out[b] = [energy.evaluate(q, order) for order in (0, 1, 2)]
        finally:
            kernels.set_backend(old)
    for order in (0, 1, 2):
        for a, c in zip(out['numpy'][order], out['numba'][order]):
            if a is None:
                assert c is None
            else:
                assert_allclose(c, a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)))


def test_hessian_is_banded_and_never_dense():
    scene = load_scene(None, taxels=50)
    energy = Energy(Geometry(scene), np.column_stack([scene.de_stiffness] * 2))
    _, _, band = energy.evaluate(Geometry(scene).q_flat + 1e-4)
    assert band.shape == (11, 9 * 50 - 2)


def test_gravity_term_is_linear_and_dropped_when_g_is_zero():
    scene = load_scene(None, gravity=0.0)
    energy = Energy(Geometry(scene), np.column_stack([scene.de_stiffness] * 2))
    assert energy.gravity_gradient is None
    assert energy.k_frame is None
    with_g = Energy(Geometry(load_scene(None)), np.column_stack([scene.de_stiffness] * 2))
    q = with_g.geometry.q_flat + 1e-3
    # V_grav = c . q exactly: total minus elastic part is linear in q.
    V = with_g.value(q)
    diff = V - energy.value(q)
    # The difference of two energies of |V| ~ 1e2 J carries their rounding, ~eps |V|.
    assert_allclose(diff, with_g.gravity_gradient @ q, rtol=1e-9, atol=1e-13 * abs(V))
    # Every spacer weighs m_RF g plus its two DE halves: sum over G_y of c.
    s = load_scene(None)
    assert_allclose(with_g.gravity_gradient[3::9].sum(),
                    s.n * (s.spacer_mass[0] + s.de_mass[0]) * s.gravity)


def test_paper_ordering_round_trips():
    from dea_twin.model.geometry import from_paper_order, to_paper_order
    q = rng(1).normal(size=25)
    p = to_paper_order(q, 3)
    assert p.shape == (25,)
    assert_allclose(from_paper_order(p, 3), q, rtol=0)
    # The paper's eq. 1 starts with B_1x, B_2x, B_3x.
    assert_allclose(p[:3], q[[0, 9, 18]], rtol=0)
