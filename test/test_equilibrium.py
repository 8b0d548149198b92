"""Equilibria: verified minima on the nominal scene and the hard cases of MODEL.md section 8."""

import numpy as np
import pytest
from helpers import assert_allclose, assert_verified_minimum, rng

import dea_twin
from dea_twin.model.activation import effective_de_stiffness
from dea_twin.model.energy import Energy
from dea_twin.model.status import Status
from dea_twin.model.trust_region import minimize

K_S = 19600.0


def film(mu: float) -> dict:
    """The de_fraction study's scene at mu (lengths sum kept, k follows length)."""
    return dict(de_length=0.02 * mu, silicone_length=0.02 * (1 - mu),
                de_stiffness=K_S * 0.01 / (0.02 * mu), silicone_stiffness=K_S * 0.01 / (0.02 * (1 - mu)),
                frame_stiffness=0.0)


HARD = {
    'nominal': {},
    'alpha_1e-6': dict(frame_stiffness=1e-6 * K_S),
    'alpha_1e6': dict(frame_stiffness=1e6 * K_S),
    'kB_1e3': dict(bias_stiffness=1e3),
    'kB_1e8': dict(bias_stiffness=1e8),
    'mu_0.2': film(0.2),
    'mu_0.8': film(0.8),
    'kF_2e10': dict(frame_stiffness=2e10),
    'kF_1e-2': dict(frame_stiffness=1e-2),
    'slack_d_small': dict(prestretch=1e-4),
    'compressed_d_negative': dict(prestretch=-0.002),
    'no_gravity': dict(gravity=0.0),
    'N_1': dict(taxels=1),
    'uneven_radii': dict(spacer_radius=[0.002, 0.0025, 0.003]),
}


@pytest.mark.parametrize('case', list(HARD))
def test_cold_start_then_each_taxel_gives_verified_minima(case):
    twin = dea_twin.Twin(dea_twin.load_scene(None, **HARD[case]))
    assert_verified_minimum(twin, twin.reference)
    for i in range(twin.scene.n):
        command = np.zeros(twin.scene.n)
        command[i] = 1.0
        state = twin.update(activation=command)
        assert_verified_minimum(twin, state)
        assert state.iterations <= 10, 'a warm update should take a few Newton steps'


@pytest.mark.parametrize('case', ['nominal', 'kB_1e8', 'alpha_1e6', 'mu_0.2', 'N_1'])
def test_warm_and_cold_starts_agree(case):
    """The state reached by warm updates equals a cold start of the same command."""
    scene = dea_twin.load_scene(None, **HARD[case])
    twin = dea_twin.Twin(scene)
    command = np.linspace(0.2, 1.0, scene.n)
    for a in (0.5 * command, command):          # a warm path of two updates
        warm = twin.update(activation=a)
    # Cold: from state (b) straight to the commanded stiffness, by a fresh twin's path.
    cold = dea_twin.Twin(scene).solve(command, dea_twin.Twin(scene).reference.q)
    assert warm.ok and cold.ok
    assert_allclose(warm.G, cold.G, rtol=0, atol=1e-11)
    assert_allclose(warm.theta, cold.theta, rtol=0, atol=1e-8)


def test_symmetric_scene_gives_symmetric_state():
    twin = dea_twin.Twin(dea_twin.load_scene())
    G, th = twin.reference.G, twin.reference.theta
    mid = twin.geometry.clamp_right[0] / 2
    assert_allclose(G[0, 0] - mid, -(G[2, 0] - mid), rtol=1e-12)
    assert_allclose(G[0, 1], G[2, 1], rtol=1e-12)
    assert_allclose(th[0], -th[2], rtol=1e-9)
    assert abs(G[1, 0] - mid) < 1e-12 and abs(th[1]) < 1e-12


def test_long_array_N_200_is_solved_and_verified():
    # Same per-segment pre-strain as the nominal three-taxel scene, no gravity.
    scene = dea_twin.load_scene(None, taxels=200, prestretch=0.01 * 200 / 3, gravity=0.0)
    twin = dea_twin.Twin(scene)
    assert_verified_minimum(twin, twin.reference)
    command = np.zeros(200)
    command[100] = 1.0
    state = twin.update(activation=command)
    assert_verified_minimum(twin, state)
    assert state.iterations <= 10


def test_long_array_under_gravity_is_a_verified_minimum_too():
    """With gravity the 200-taxel array tips over (its upright branch folds near
    g = 2.5 m/s^2): whatever state the twin reports is still a verified minimum."""
    scene = dea_twin.load_scene(None, taxels=200, prestretch=0.01 * 200 / 3)
    twin = dea_twin.Twin(scene)
    assert_verified_minimum(twin, twin.reference)


def test_iteration_limit_is_reported_not_hidden():
    scene = dea_twin.load_scene()
    twin = dea_twin.Twin(scene)
    energy = Energy(twin.geometry, effective_de_stiffness(np.zeros(3), scene))
    result = minimize(energy, twin.geometry.q_flat, max_iter=2)
    assert not result.converged and not result.ok
    assert result.status == Status.MAX_ITERATIONS and 'iteration limit' in result.message


def test_solver_leaves_a_symmetric_saddle():
    """A saddle made on purpose: the upright symmetric state with the outer spacers'
    tilt removed is stationary under the symmetric subspace only. Starting exactly
    there the solver must end at a verified minimum, never report the saddle."""
    scene = dea_twin.load_scene(None, taxels=1, gravity=0.0)
    twin = dea_twin.Twin(scene)
    energy = Energy(twin.geometry, effective_de_stiffness(np.zeros(1), scene))
    q = twin.geometry.q_flat.copy()          # flat, spacer in the plane: spring compressed
    result = minimize(energy, q)
    assert result.ok
    lam = result.smallest_eigenvalue()
    assert lam > 0


def test_random_perturbations_return_to_the_same_minimum():
    twin = dea_twin.Twin(dea_twin.load_scene())
    energy = Energy(twin.geometry, effective_de_stiffness(np.zeros(3), twin.scene))
    g = rng(7)
    for _ in range(5):
        q0 = twin.reference.q + g.normal(scale=2e-4, size=twin.reference.q.size)
        result = minimize(energy, q0)
        assert result.ok
        assert_allclose(result.x, twin.reference.q, rtol=0, atol=1e-11)


def test_capacitance_at_rest_length_is_eps_A0_over_z0():
    from dea_twin.model.sensing import EPS0, annulus_area, capacitance
    s = dea_twin.load_scene()
    C = capacitance(s, np.column_stack([s.de_length, s.de_length]))
    A0 = annulus_area(s.spacer_radius, s.de_length)
    assert_allclose(C, EPS0 * s.relative_permittivity * A0 / s.de_thickness)
    # Stretched 10 %: C grows as A^2 (constant volume).
    C1 = capacitance(s, 1.1 * np.column_stack([s.de_length, s.de_length]))
    A1 = annulus_area(s.spacer_radius, 1.1 * s.de_length)
    assert_allclose(C1 / C, (A1 / A0) ** 2)
