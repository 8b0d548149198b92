"""Numerical stability on hard cases (issue 5): scalar references, pull-in, folds,
hysteresis with a bistable bias, slack membranes, saddles, and fuzzed scenes."""

import numpy as np
import pytest
from helpers import assert_allclose, assert_verified_minimum, energy_of
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

import dea_twin
from dea_twin.model.continuation import BIFURCATION, FOLD, PULL_IN, trace
from dea_twin.model.trust_region import minimize

MASSLESS = dict(taxels=1, gravity=0.0, de_mass=0.0, silicone_mass=0.0, spacer_mass=0.0)


def scalar_height(scene, activation: float) -> float:
    """G_y of one symmetric taxel from one equation, solved with brentq.

    By symmetry G_x is mid-span and theta = 0, so C = (G_x - r, G_y). Without mass,
    B lies on the straight line A-C and the S and DE springs in series carry one
    tension T = (|AC| - l_S0 - l_DE0) / (1/k_S + 1/k_DE'). Vertical balance:
    k_B (d_0 - (G_y + w)) = 2 T G_y / |AC|.
    """
    r, lS, lD = scene.spacer_radius[0], scene.silicone_length[0], scene.de_length[0]
    kS, kB = scene.silicone_stiffness[0], scene.bias_stiffness[0]
    kD = scene.de_stiffness[0] * (1 - scene.activation_drop * activation)
    X = (scene.total_length + scene.prestretch) / 2 - r
    w, d0 = scene.bias_anchor_depth, scene.bias_free_length[0]

    def balance(y):
        ac = np.hypot(X, y)
        T = (ac - lS - lD) / (1 / kS + 1 / kD)
        return kB * (d0 - (y + w)) - 2 * T * y / ac

    return brentq(balance, 0.0, d0 - w, xtol=1e-16, rtol=1e-15, maxiter=200)


@pytest.mark.parametrize('k_b', [1e3, 1e5, 1e7, 1e8])
@pytest.mark.parametrize('d', [0.002, 0.01, 0.02])
def test_one_taxel_matches_the_scalar_solution(k_b, d):
    scene = dea_twin.load_scene(None, bias_stiffness=k_b, prestretch=d, **MASSLESS)
    twin = dea_twin.Twin(scene)
    for a in (0.0, 0.5, 1.0):
        state = twin.update(activation=[a])
        assert_verified_minimum(twin, state)
        assert_allclose(state.G[0, 1], scalar_height(scene, a), rtol=1e-9)
        assert abs(state.theta[0]) < 1e-9


def test_one_taxel_pull_in_voltage_matches_the_closed_form():
    # s a = 1 at V = V_full / sqrt(s): the DE stiffness, and the lowest eigenvalue,
    # go to zero; stability is lost at (or just before) that voltage.
    scene = dea_twin.load_scene(None, taxels=1, max_voltage=2e4)
    closed = scene.full_activation_voltage / np.sqrt(scene.activation_drop)
    branch = trace(scene, 'voltage:1', 0.0, 1.2 * closed)
    lost = [e.lam for e in branch.events if e.kind in (BIFURCATION, FOLD, PULL_IN)]
    assert lost, branch.events
    assert 0.999 * closed < min(lost) <= closed * 1.0001
    assert branch.stable[0] and np.all(branch.stable[branch.lam < 0.99 * closed])
    assert branch.min_eigenvalue[-1] < 0.02 * branch.min_eigenvalue[0]


def test_twin_refuses_voltages_past_pull_in():
    scene = dea_twin.load_scene(None, taxels=1, max_voltage=2e4)
    twin = dea_twin.Twin(scene)
    with pytest.raises(dea_twin.PullInError, match='pull-in at 8944.27 V'):
        twin.update(voltage=[9000.0])
    assert twin.state is twin.reference


BISTABLE = dict(taxels=1, bias_model='bistable', bias_stiffness=1e5, bistable_gap=0.003,
                bias_free_length=0.008, gravity=0.0)


def test_bistable_bias_hysteresis_and_snap_through():
    twin = dea_twin.Twin(dea_twin.load_scene(None, **BISTABLE))
    ramp = np.linspace(0.008, 0.022, 15)
    up, down = [], []
    for lc in ramp:
        up.append(twin.reconfigure(bias_free_length=float(lc)))
    snaps = list(twin.snap_throughs)
    for lc in ramp[::-1]:
        down.append(twin.reconfigure(bias_free_length=float(lc)))
    down = down[::-1]
    for s in up + down:                      # every reported state is a verified minimum
        assert s.ok
    assert len(snaps) == 1 and snaps[0].jump > 3e-3      # one jump of several mm, going up
    gap = np.array([u.G[0, 1] - d.G[0, 1] for u, d in zip(up, down)])
    assert np.max(np.abs(gap)) > 3e-3        # the down ramp stays on the other branch
    assert abs(gap[-1]) < 1e-9               # where the ramps meet, they agree


def test_trace_finds_the_fold_of_the_bistable_branch():
    scene = dea_twin.load_scene(None, **BISTABLE)
    branch = trace(scene, 'bias_free_length', 0.008, 0.022)
    folds = [e for e in branch.events if e.kind == FOLD]
    assert folds and 0.018 < folds[0].lam < 0.021
    k = folds[0].index
    assert branch.stable[:k - 1].all() and not branch.stable[k + 1:k + 5].any()


def test_solver_never_returns_the_unstable_branch_as_a_minimum():
    """Points of the traced unstable branch are equilibria (saddles). Started exactly
    there, the solver must leave and end at a verified minimum."""
    scene = dea_twin.load_scene(None, **BISTABLE)
    branch = trace(scene, 'bias_free_length', 0.008, 0.022)
    k = int(np.flatnonzero(~branch.stable)[5])
    lc = float(branch.lam[k])
    twin = dea_twin.Twin(scene.replace(bias_free_length=lc))
    energy = energy_of(twin, twin.reference)
    result = minimize(energy, branch.q[k])
    assert result.ok and result.smallest_eigenvalue() > 0
    assert np.max(np.abs(result.x - branch.q[k])) > 1e-4      # it moved off the saddle


@pytest.mark.parametrize('taxels', [1, 3, 4])
@pytest.mark.parametrize('d', [-0.004, -0.002, -0.001])
def test_compressed_scene_without_gravity_cold_starts(taxels, d):
    """The assembly path of a compressed membrane without gravity passes through neutral
    states (a junction's segments without tension); the cold start must still reach (c),
    and (c) itself must pass the strict certificate."""
    twin = dea_twin.Twin(dea_twin.load_scene(None, taxels=taxels, prestretch=d, gravity=0.0))
    assert_verified_minimum(twin, twin.reference)
    state = twin.update(activation=[1.0] * taxels)
    assert state.ok, state.message
    assert_verified_minimum(twin, state)


def test_tension_only_membrane_on_a_slack_scene():
    scene = dea_twin.load_scene(None, prestretch=-0.004, membrane_model='tension_only')
    twin = dea_twin.Twin(scene)
    assert_verified_minimum(twin, twin.reference)
    state = twin.update(activation=[0, 1, 0])
    assert_verified_minimum(twin, state)


# Fuzz: wide physical ranges. Each result is a verified minimum or a clear failure.
scenes = st.fixed_dictionaries({
    'taxels': st.integers(1, 5),
    'prestretch': st.floats(-0.004, 0.03),
    'bias_stiffness': st.floats(1e3, 1e8),
    'frame_stiffness': st.one_of(st.just(0.0), st.floats(1e-2, 1e8)),   # the Key's bounds
    'bias_free_length': st.floats(0.012, 0.03),
    'spacer_radius': st.floats(0.001, 0.005),
    'de_length': st.floats(0.004, 0.016),
    'gravity': st.sampled_from([0.0, 9.81]),
    'membrane_model': st.sampled_from(['linear', 'tension_only']),
})


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(params=scenes, command=st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5))
@example(params={'taxels': 3, 'prestretch': -0.004, 'bias_stiffness': 1e8,
                 'frame_stiffness': 1e8, 'bias_free_length': 0.012, 'spacer_radius': 0.005,
                 'de_length': 0.004, 'gravity': 9.81, 'membrane_model': 'tension_only'},
         command=[1.0] * 5)
# Found by hypothesis: a stiff bias spring (7.2e6 N/m) whose verified reference, 1e-12 m
# from the equilibrium by the solve's tolerance, leaves a residual force of 6.7e-6 N (the
# certificate's force bound scales with the stiffest spring: test/helpers.py)
@example(params={'taxels': 1, 'prestretch': 0.01171875, 'bias_stiffness': 7163361.0,
                 'frame_stiffness': 0.0, 'bias_free_length': 0.01953125,
                 'spacer_radius': 0.00390625, 'de_length': 0.01, 'gravity': 0.0,
                 'membrane_model': 'linear'}, command=[0.0] * 5)
# Found by hypothesis: a compressed single taxel (d = -r, l_DE0 = 2 r) whose reference has
# a neutral mode (smallest scaled eigenvalue -5e-16, then -1.2e-13 with a stiffer bias):
# singular to float64, so it must not pass as a minimum (PIVOT_FLOOR).
@example(params={'taxels': 1, 'prestretch': -0.00390625, 'bias_stiffness': 289278.0,
                 'frame_stiffness': 0.0, 'bias_free_length': 0.015625,
                 'spacer_radius': 0.00390625, 'de_length': 0.0078125, 'gravity': 0.0,
                 'membrane_model': 'linear'}, command=[0.0] * 5)
@example(params={'taxels': 1, 'prestretch': -0.00390625, 'bias_stiffness': 85043226.0,
                 'frame_stiffness': 0.0, 'bias_free_length': 0.013091452222588786,
                 'spacer_radius': 0.00390625, 'de_length': 0.0078125, 'gravity': 0.0,
                 'membrane_model': 'linear'}, command=[0.0] * 5)
def test_fuzzed_scenes_give_verified_minima_or_clear_failures(params, command):
    scene = dea_twin.load_scene(None, **params)
    try:
        twin = dea_twin.Twin(scene)
    except dea_twin.EquilibriumError as e:
        assert not e.result.ok                # a clear failure, with its result
        return
    assert_verified_minimum(twin, twin.reference)
    state = twin.update(activation=command[:scene.n])
    assert np.all(np.isfinite(state.G)) and np.isfinite(state.residual)
    if state.ok:
        assert_verified_minimum(twin, state)
    else:
        assert twin.state is not state        # never adopted


def test_command_crossing_a_fold_snaps_and_the_path_matters():
    """Held at full activation, the upper well survives d_0 = 19.4 mm (its fold moves
    with the membrane's stiffness); switching the activation off then ends that
    branch: the twin snaps to the other well, reports it, and switching on again
    does not bring it back (hysteresis in the command)."""
    twin = dea_twin.Twin(dea_twin.load_scene('config/bistable_one_taxel.yaml'))
    twin.update(activation=[1.0])
    for lc in np.linspace(0.008, 0.0194, 40):
        twin.reconfigure(bias_free_length=float(lc))
    assert not twin.snap_throughs
    high = twin.state.G[0, 1]
    states = [twin.update(activation=[a]) for a in np.linspace(1.0, 0.0, 6)]
    snapped = [s for s in states if s.snap is not None]
    assert len(snapped) == 1 and snapped[0] is states[-1]
    assert snapped[0].snap.jump > 3e-3 and twin.snap_throughs == [snapped[0].snap]
    back = twin.update(activation=[1.0])
    assert back.ok and back.snap is None and high - back.G[0, 1] > 3e-3
    for s in states + [back]:
        assert_verified_minimum(twin, s)
