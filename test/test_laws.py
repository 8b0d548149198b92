"""Membrane laws and the Maxwell coupling (MODEL.md 11, dea_twin/model/laws.py).

Oracles: central differences of each law's own energy (gradient) and gradient (Hessian)
on non-default values; the closed limits MODEL.md 11 states (Gent -> neo-Hookean as
J -> infinity; every law is the linear spring to first order at rest); the capacitance of
dea_twin/model/sensing.py (written for MODEL.md 5, not for this module).
"""

import numpy as np
import pytest

from dea_twin import load_scene
from dea_twin.model import laws
from dea_twin.model.sensing import EPS0, capacitance

K = np.array([15000.0, 21000.0, 8000.0])
L0 = np.array([0.008, 0.011, 0.013])
STRETCHES = np.array([0.55, 0.9, 1.0, 1.2, 1.9])


def _laws():
    return {'linear': laws.linear_law, 'tension_only': laws.tension_only_law,
            'neo_hookean': laws.neo_hookean_law,
            'gent': lambda l, k, l0: laws.gent_law(l, k, l0, 7.5)}


@pytest.mark.parametrize('name', ['linear', 'neo_hookean', 'gent'])
def test_each_law_differentiates_as_its_energy_says(name):
    law = _laws()[name]
    for lam in STRETCHES[STRETCHES != 1.0]:
        l = lam * L0
        h = 1e-6 * L0
        phi, dphi, ddphi = (np.broadcast_to(a, l.shape) for a in law(l, K, L0))
        fd1 = (law(l + h, K, L0)[0] - law(l - h, K, L0)[0]) / (2 * h)
        fd2 = (law(l + h, K, L0)[1] - law(l - h, K, L0)[1]) / (2 * h)
        assert np.allclose(dphi, fd1, rtol=1e-7, atol=1e-9 * np.max(np.abs(fd1)))
        assert np.allclose(ddphi, fd2, rtol=1e-7)


def test_every_law_is_the_linear_spring_near_rest():
    for name, law in _laws().items():
        phi, dphi, ddphi = law(L0, K, L0)
        assert np.all(phi == 0) and np.all(dphi == 0)
        if name != 'tension_only':          # one-sided at the kink, k above it
            assert np.allclose(ddphi, K, rtol=1e-12)
        l = L0 * (1 + 1e-4)
        assert np.allclose(law(l, K, L0)[1], K * (l - L0), rtol=1e-3)


def test_gent_with_a_large_locking_parameter_is_neo_hookean():
    for lam in STRETCHES:
        l = lam * L0
        nh = laws.neo_hookean_law(l, K, L0)
        g = laws.gent_law(l, K, L0, 1e9)
        for a, b in zip(nh, g):
            assert np.allclose(a, b, rtol=1e-8, atol=1e-12)


def test_gent_is_infinite_at_and_past_its_locking_stretch_never_nan_energy():
    J = 4.0
    lam_lock = laws.locking_stretch(J)
    assert lam_lock**2 + lam_lock**-2 - 2 == pytest.approx(J)
    for lam in (lam_lock * (1 + 1e-12), lam_lock * 1.5, 1 / lam_lock / 1.01):
        phi, dphi, ddphi = laws.gent_law(lam * L0, K, L0, J)
        assert np.all(np.isposinf(phi)) and np.all(np.isnan(dphi))
    phi = laws.gent_law(0.999 * lam_lock * L0, K, L0, J)[0]
    assert np.all(np.isfinite(phi)) and np.all(phi > laws.neo_hookean_law(0.999 * lam_lock * L0, K, L0)[0])


def test_the_capacitance_terms_are_sensings_capacitance_and_its_derivatives():
    scene = load_scene('config/three_taxel.yaml', spacer_radius=[0.002, 0.003, 0.0025],
                       de_thickness=[4e-5, 6e-5, 5e-5], relative_permittivity=3.1)
    eps = EPS0 * scene.relative_permittivity
    l1 = np.array([0.0104, 0.0098, 0.012])
    l2 = np.array([0.0101, 0.0107, 0.0111])
    args = (scene.spacer_radius, scene.de_length, scene.de_thickness, eps)
    t = laws.capacitance_terms(l1, l2, *args)
    assert np.allclose(t.C, capacitance(scene, np.column_stack([l1, l2])), rtol=1e-14)
    h = 1e-7
    fd = (laws.capacitance_terms(l1 + h, l2, *args).C - laws.capacitance_terms(l1 - h, l2, *args).C) / (2 * h)
    assert np.allclose(t.dC, fd, rtol=1e-8)
    fd2 = (laws.capacitance_terms(l1, l2 + h, *args).dC - laws.capacitance_terms(l1, l2 - h, *args).dC) / (2 * h)
    assert np.allclose(t.ddC, fd2, rtol=1e-6)
    # the field at the rest lengths is v / z0; thinner film (stretched) means a larger field
    E0 = laws.field(np.full(3, 1000.0), scene.de_length, scene.de_length, scene.spacer_radius,
                    scene.de_length, scene.de_thickness)
    assert np.allclose(E0, 1000.0 / scene.de_thickness, rtol=1e-14)
    assert np.all(laws.field(np.full(3, 1000.0), l1 * 1.1, l2 * 1.1, *args[:3]) > E0)


# -- the laws in the twin's statics (MODEL.md 11) ------------------------------------------
from dea_twin import Twin  # noqa: E402
from dea_twin.model.energy import Energy  # noqa: E402
from dea_twin.model.errors import DeaTwinError, SceneError  # noqa: E402
from helpers import assert_verified_minimum, energy_of  # noqa: E402

STRETCHED = dict(prestretch=0.03, bias_stiffness=3e4)     # ~40 % stretch: the laws differ


def test_energy_differentiates_with_the_nonlinear_laws():
    for model in ('neo_hookean', 'gent'):
        scene = load_scene('config/three_taxel.yaml', membrane_model=model, de_locking=6.0,
                           silicone_locking=9.0, **STRETCHED)
        twin = Twin(scene)
        e = Energy(twin.geometry, np.repeat(scene.de_stiffness[:, None], 2, axis=1))
        q = twin.state.q + 1e-4 * np.sin(np.arange(twin.state.q.size))
        V, g, _ = e.evaluate(q)
        h = 1e-8
        fd = np.array([(e.value(q + h * d) - e.value(q - h * d)) / (2 * h)
                       for d in np.eye(q.size)])
        assert np.allclose(g, fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(g)))


def test_a_neo_hookean_array_is_a_verified_minimum_that_scipy_agrees_with():
    from scipy.optimize import minimize
    scene = load_scene('config/three_taxel.yaml', membrane_model='neo_hookean', **STRETCHED)
    twin = Twin(scene)
    st = twin.update(activation=[0.0, 1.0, 0.3])
    assert st.ok and st.physical
    assert_verified_minimum(twin, st)
    e = energy_of(twin, st)
    x0 = st.q + 2e-5 * np.cos(np.arange(st.q.size))
    r = minimize(e.value, x0, jac=e.gradient, method='BFGS', options={'gtol': 1e-10})
    assert np.max(np.abs(r.x - st.q)) < 1e-8
    lin = Twin(load_scene('config/three_taxel.yaml', **STRETCHED)).update(activation=[0.0, 1.0, 0.3])
    assert np.max(np.abs(lin.stroke - st.stroke)) > 1e-6     # the law is not ignored


def test_gent_far_from_locking_is_neo_hookean_and_near_it_is_stiffer():
    act = [1.0, 0.0, 1.0]
    nh = Twin(load_scene('config/three_taxel.yaml', membrane_model='neo_hookean', **STRETCHED))
    g_far = Twin(load_scene('config/three_taxel.yaml', membrane_model='gent', de_locking=1e9,
                            silicone_locking=1e9, **STRETCHED))
    g_near = Twin(load_scene('config/three_taxel.yaml', membrane_model='gent', de_locking=0.5,
                             silicone_locking=0.5, **STRETCHED))
    a, b, c = (t.update(activation=act) for t in (nh, g_far, g_near))
    assert np.max(np.abs(a.stroke - b.stroke)) < 1e-10
    assert np.max(np.abs(a.stroke - c.stroke)) > 1e-7 and c.ok


@pytest.mark.parametrize('value', [0.0, -1.0, float('nan'), float('inf')])
def test_hostile_locking_values_are_refused(value):
    with pytest.raises(SceneError) as e:
        load_scene('config/three_taxel.yaml', membrane_model='gent', de_locking=value)
    assert 'de_locking' in str(e.value) and '\n' not in str(e.value)


def test_a_prestretch_past_locking_is_refused_never_a_nan():
    scene = load_scene('config/three_taxel.yaml', membrane_model='gent', de_locking=1e-3,
                       silicone_locking=1e-3, **STRETCHED)
    with pytest.raises(DeaTwinError) as e:
        Twin(scene)
    assert '\n' not in str(e.value) and 'nan' not in str(e.value).lower()
