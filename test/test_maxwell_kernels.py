"""The Maxwell enthalpy in the compiled statics (MODEL.md 11; issue 21): kernels._evaluate
with the Maxwell weights, and the compiled Newton of an energy with DE voltages.

Oracles: the numpy energy (energy.py, its own batched formulas: value, gradient, band to
rounding); the trust region run on the numpy backend; Pi written in test/helpers.py from
MODEL.md 1-3, 5 and 11 and minimised by dense scipy.optimize; the fold that ``trace``
reports (test_maxwell.py checks it against an eigenvalue bisection). The scene differs
from the defaults in every term the kernel reads: N = 4, the law 'gent' with a low
locking J_m, a thin film, unequal radii, frame springs and non-nominal voltages.
"""

import numpy as np
import pytest

from dea_twin import load_scene
from dea_twin.model import fidelity, kernels
from dea_twin.model.continuation import PULL_IN, trace
from dea_twin.model.energy import Energy
from dea_twin.model.errors import CommandError
from dea_twin.model.geometry import BLOCK, Q_BX, Q_EX, Q_TH
from dea_twin.model.linalg import band_to_dense
from dea_twin.model.status import Status
from dea_twin.model.trust_region import Scaling, minimize
from dea_twin.model.twin import Twin

from helpers import dense_maxwell_minimum

pytestmark = pytest.mark.skipif(kernels.backend() != 'numba', reason='needs the compiled backend')

SCENE = dict(taxels=4, electromechanics='maxwell', membrane_model='gent', de_locking=6.0,
             silicone_locking=9.0, de_thickness=2.0e-5, frame_stiffness=[40.0, 90.0, 60.0],
             spacer_radius=[0.0025, 0.0022, 0.0028, 0.0024], max_voltage=8000.0)
VOLTS = np.array([2500.0, 4700.0, 1300.0, 3600.0])
# A soft-bias scene whose voltage branch of taxel 2 folds (pull-in) below max_voltage.
SOFT = dict(electromechanics='maxwell', bias_stiffness=300.0, de_stiffness=2000.0,
            max_voltage=30000.0)


def _numpy(f, *args):
    prev = kernels.set_backend('numpy')
    try:
        return f(*args)
    finally:
        kernels.set_backend(prev)


@pytest.fixture(scope='module')
def twin():
    return Twin(load_scene(None, **SCENE))


def test_compiled_enthalpy_is_the_numpy_enthalpy(twin):
    rng = np.random.default_rng(11)
    q = twin.reference.q + 3e-5 * rng.standard_normal(twin.system.n)
    for v in (VOLTS, np.array([7000.0, 0.0, 5200.0, 900.0])):
        e = twin.system.energy(np.zeros(4), voltage=v)
        assert kernels.supports(e) and kernels.maxwell_weights(e).shape == (4,)
        V, g, band = e.evaluate(q)                       # compiled
        Vn, gn, bandn = _numpy(e.evaluate, q)            # numpy
        assert V == pytest.approx(Vn, rel=1e-13, abs=1e-18)
        np.testing.assert_allclose(g, gn, rtol=0, atol=1e-11 * np.max(np.abs(gn)))
        np.testing.assert_allclose(band, bandn, rtol=0, atol=1e-11 * np.max(np.abs(bandn)))
        for order in (0, 1):                             # the lower orders: the same value
            Vo, go, _ = e.evaluate(q, order)
            assert Vo == V
            if order:
                np.testing.assert_array_equal(go, g)
        # Not empty: the electrical part is far above the rounding tolerance above, and
        # the DE_i1-DE_i2 cross term (B_i with E_i: no element of V joins them) is in.
        e0 = twin.system.energy(np.zeros(4))
        V0, g0, band0 = e0.evaluate(q)
        H, Hn, H0 = (band_to_dense(b) for b in (band, bandn, band0))
        assert np.max(np.abs(g - g0)) > 1e4 * 1e-11 * np.max(np.abs(gn))
        # the electrical part alone (the bias springs' 1e7 N/m dominate H), to rounding
        H_el = H - H0
        np.testing.assert_allclose(H_el, Hn - H0, rtol=0, atol=1e-9 * np.max(np.abs(H_el)))
        for i in range(4):
            b, x = BLOCK * i + Q_BX, BLOCK * i + Q_EX
            if v[i]:
                assert H0[b, x] == 0.0 and abs(H[b, x]) > 1e-3 * np.max(np.abs(H_el))
                assert H[b, x] == pytest.approx(Hn[b, x], rel=1e-10)


def test_maxwell_weights_are_half_v_squared_times_the_capacitance_scale(twin):
    """m A^2 = 1/2 C v^2 with C = eps A^2 / (z0 A0) (MODEL.md 5), written out here."""
    s = twin.scene
    e = twin.system.energy(np.zeros(4), voltage=VOLTS)
    r, l0 = s.spacer_radius, s.de_length
    A0 = np.pi * ((r + l0) ** 2 - r ** 2)
    want = 0.5 * VOLTS ** 2 * 8.8541878128e-12 * s.relative_permittivity / (s.de_thickness * A0)
    np.testing.assert_allclose(kernels.maxwell_weights(e), want, rtol=1e-12)
    assert kernels.maxwell_weights(twin.system.energy(np.zeros(4))).shape == (0,)


def test_gent_past_locking_under_maxwell_is_infinite_never_nan(twin):
    e = twin.system.energy(np.zeros(4), voltage=VOLTS)
    q = twin.reference.q.copy()
    q[BLOCK + Q_BX] -= 2.0 * twin.scene.de_length[1]      # DE_21 stretched past J_m = 6
    V, g, _ = e.evaluate(q, 1)
    Vn = _numpy(e.value, q)
    assert V == np.inf and Vn == np.inf
    m = Scaling(e)
    status = kernels.newton_solve(e, q, m.s, m.energy, m.norm_scale, 1e-10, 50, 0.25)[0]
    assert status == Status.NOT_FINITE


def test_the_update_under_maxwell_takes_the_compiled_newton(twin, monkeypatch):
    """No trust region is called, and the state is the trust region's (numpy backend,
    1e-12 m) and the dense scipy.optimize minimum of Pi (1e-9 m)."""
    def no_trust_region(*args, **kw):
        raise AssertionError('the trust region was called')

    fresh = Twin(twin.scene)
    monkeypatch.setattr(fidelity, 'minimize', no_trust_region)
    state = fresh.update(voltage=VOLTS)
    monkeypatch.undo()
    assert state.ok and state.result.status == Status.CONVERGED
    moved = np.max(np.abs(state.G - fresh.reference.G))
    assert moved > 1e-6
    e = fresh.system.energy(state.activation, voltage=VOLTS)
    tr = _numpy(lambda: minimize(e, fresh.reference.q, tol=fresh.options.tol,
                                 max_iter=fresh.options.max_iter, max_step=0.25))
    assert tr.ok
    np.testing.assert_allclose(state.q, tr.x, rtol=0, atol=1e-12)
    G = dense_maxwell_minimum(fresh.scene, VOLTS, fresh.reference.points)
    np.testing.assert_allclose(state.G, G, rtol=0, atol=1e-9)


def test_linear_fidelity_under_maxwell_is_the_numpy_tangent_step(twin):
    """fidelity 'linear' (one compiled tangent step) against the same step by LAPACK."""
    e = twin.system.energy(np.zeros(4), voltage=VOLTS)
    m = fidelity._model(e.geometry, e)
    q0 = twin.reference.q
    pd, x, V, gz, Hz, p = kernels.tangent_step(e, q0, m.s, m.energy)
    assert pd
    pdn, xn, Vn, gzn, Hzn, pn = _numpy(fidelity.newton_step, e, q0, m)
    assert pdn and V == pytest.approx(Vn, rel=1e-13)
    np.testing.assert_allclose(p, pn, rtol=0, atol=1e-10 * np.max(np.abs(pn)))
    np.testing.assert_allclose(x, xn, rtol=0, atol=1e-15)


@pytest.mark.parametrize('volts, pinned', [([1500.0, 3000.0, 1500.0], True),
                                           ([1500.0, 3000.0, 1400.0], False)])
def test_the_mirror_pin_needs_mirrored_voltages(volts, pinned):
    """fidelity 'reduced' holds the middle rotation at 0 only when the voltages mirror too;
    either way its answer is the full model's."""
    scene = load_scene(None, electromechanics='maxwell', de_thickness=2.0e-5, gravity=0.0)
    e = Twin(scene).system.energy(np.zeros(3), voltage=np.array(volts))
    assert bool(len(fidelity.mirror_pins(e))) is pinned
    full = Twin(scene).update(voltage=volts)
    reduced = Twin(load_scene(None, electromechanics='maxwell', de_thickness=2.0e-5,
                              gravity=0.0, fidelity='reduced')).update(voltage=volts)
    assert full.ok and reduced.ok
    np.testing.assert_allclose(reduced.q, full.q, rtol=0, atol=1e-12)
    assert bool(reduced.q[BLOCK + Q_TH] == 0.0) is pinned


@pytest.fixture(scope='module')
def soft_fold():
    scene = load_scene(None, **SOFT)
    branch = trace(scene, 'voltage:2', 0.0, 30000.0, max_points=120)
    return scene, [e for e in branch.events if e.kind == PULL_IN][0].lam


def test_past_the_fold_the_fast_path_hands_over_and_the_fold_is_named(soft_fold, monkeypatch):
    scene, v_fold = soft_fold
    twin = Twin(scene)
    calls = []
    real = fidelity.minimize
    monkeypatch.setattr(fidelity, 'minimize', lambda *a, **k: calls.append(1) or real(*a, **k))
    below = twin.update(voltage=[0.0, 0.9 * v_fold, 0.0])
    assert below.ok and below.result.status == Status.CONVERGED
    # The compiled Newton alone, from the state below, at a voltage past the fold: no
    # certified minimum there, so it hands over.
    past_v = np.array([0.0, 1.1 * v_fold, 0.0])
    e = twin.system.energy((past_v / scene.full_activation_voltage) ** 2, voltage=past_v)
    m = Scaling(e)
    fast = kernels.newton_solve(e, below.q, m.s, m.energy, m.norm_scale, 1e-10, 100, 0.25)
    assert fast[0] == Status.FALLBACK
    n_before = len(calls)
    past = twin.update(voltage=past_v)
    assert len(calls) > n_before                     # the trust region decided
    assert not past.ok and past.status == Status.FOLD
    assert 'pull-in' in past.message and 'taxel 2' in past.message
    named = float(past.message.split('taxel 2 at ')[1].split(' V')[0])
    assert named == pytest.approx(v_fold, rel=1e-4)
    assert twin.state is below


@pytest.mark.parametrize('voltage', [[0.0, np.nan, 0.0, 0.0], [0.0, np.inf, 0.0, 0.0],
                                     [0.0, 1.0, 2.0]])
def test_hostile_voltages_are_one_clear_error_each(twin, voltage):
    with pytest.raises(ValueError, match='Energy voltage must be 4 finite numbers'):
        Energy(twin.geometry, np.full((4, 2), 19600.0), voltage=voltage)
    with pytest.raises(CommandError):
        twin.update(voltage=voltage)


def test_a_voltage_far_past_every_fold_is_never_a_published_number(twin):
    fresh = Twin(load_scene(None, **{**SCENE, 'max_voltage': 2.0e5}))
    st = fresh.update(voltage=[0.0, 2.0e5, 0.0, 0.0])
    assert not st.ok and st.status == Status.FOLD and 'pull-in' in st.message
    named = float(st.message.split('taxel 2 at ')[1].split(' V')[0])
    assert 0.0 < named < 2.0e5
    assert fresh.state is fresh.reference            # nothing past the fold was adopted
