"""Commands: activation and voltage validation, pull-in, and the twin keeping its last good state."""

import numpy as np
import pytest
from helpers import assert_allclose
from hypothesis import given, settings
from hypothesis import strategies as st

import dea_twin


@pytest.fixture(scope='module')
def twin():
    return dea_twin.Twin(dea_twin.load_scene())


@pytest.mark.parametrize('kwargs, words', [
    (dict(activation=[0, 1]), ['2 values', '3 taxels']),
    (dict(activation=[0, float('nan'), 0]), ['taxel 2', 'nan', 'not finite']),
    (dict(activation=[0, 1.5, 0]), ['taxel 2', '1.5', '[0, 1]']),
    (dict(activation=[-0.1, 0, 0]), ['taxel 1', '-0.1']),
    (dict(voltage=[0, 0, 6000]), ['taxel 3', '6000.0', 'max_voltage=5000.0']),
    (dict(voltage=[-1, 0, 0]), ['taxel 1', '-1.0']),
    (dict(voltage=[0, float('inf'), 0]), ['taxel 2', 'inf']),
    (dict(activation=['a', 0, 0]), ['not a list of numbers']),
    (dict(), ['exactly one']),
    (dict(activation=[0, 0, 0], voltage=[0, 0, 0]), ['exactly one']),
])
def test_bad_commands_raise_and_keep_the_state(twin, kwargs, words):
    before = twin.state
    with pytest.raises(dea_twin.CommandError) as info:
        twin.update(**kwargs)
    for w in words:
        assert w in str(info.value), (w, str(info.value))
    assert twin.state is before


def test_voltage_maps_to_activation_by_the_square_law(twin):
    s = twin.scene
    v = np.array([0.0, 2000.0, 4000.0])
    by_voltage = twin.update(voltage=v)
    assert_allclose(by_voltage.activation, (v / s.full_activation_voltage) ** 2)
    by_activation = twin.update(activation=[0.0, 0.25, 1.0])
    assert_allclose(by_voltage.G, by_activation.G, rtol=0, atol=1e-12)


def test_pull_in_is_refused_with_the_pull_in_voltage():
    # s = 0.2: pull-in at V_full / sqrt(s) = 8944 V; raise max_voltage to reach it.
    twin = dea_twin.Twin(dea_twin.load_scene(None, max_voltage=1e4))
    with pytest.raises(dea_twin.PullInError) as info:
        twin.update(voltage=[0, 9000, 0])
    assert 'taxel 2' in str(info.value) and '8944.27' in str(info.value)
    assert twin.update(voltage=[0, 8900, 0]).ok


def test_full_drop_activation_is_pull_in():
    twin = dea_twin.Twin(dea_twin.load_scene(None, activation_drop=1.0))
    with pytest.raises(dea_twin.PullInError):
        twin.update(activation=[0, 1, 0])


def test_failed_solve_is_flagged_and_state_kept():
    # A soft bias spring: full activation moves the spacers far, one step is not enough.
    twin = dea_twin.Twin(dea_twin.load_scene(None, bias_stiffness=1e3, max_iterations=1))
    before = twin.state
    state = twin.update(activation=[1, 1, 1])
    assert not state.ok and state.status == 1
    assert twin.state is before


def test_reconfigure_resolves_and_rolls_back_on_error():
    twin = dea_twin.Twin(dea_twin.load_scene())
    twin.update(activation=[0, 1, 0])
    soft = twin.reconfigure(bias_stiffness=1e4)
    assert soft.ok and twin.scene.bias_stiffness[0] == 1e4
    fresh = dea_twin.Twin(dea_twin.load_scene(None, bias_stiffness=1e4)).update(activation=[0, 1, 0])
    assert_allclose(soft.G, fresh.G, rtol=0, atol=1e-11)
    before = (twin.scene, twin.state)
    with pytest.raises(dea_twin.SceneError):
        twin.reconfigure(bias_stiffness=-1.0)
    assert (twin.scene, twin.state) == before


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3))
def test_any_activation_is_solved_or_refused_never_nan(values):
    twin = _shared_twin()
    try:
        state = twin.update(activation=values)
    except dea_twin.CommandError:
        assert not all(np.isfinite(v) and 0 <= v <= 1 for v in values)
        return
    assert all(0 <= v <= 1 for v in values)
    assert np.all(np.isfinite(state.G)) and state.ok


_TWIN = []


def _shared_twin():
    if not _TWIN:
        _TWIN.append(dea_twin.Twin(dea_twin.load_scene()))
    return _TWIN[0]


# -- issue 18: one validation of a command on every path ---------------------------------
BAD_HELD = [None, 'x', '4000', [4000], ['4000', 0, 0], [0, float('nan'), 0], [[0, 3000, 0]],
            [0, 3000, 0, 0], [True, False, True], {'a': 1}]


@pytest.mark.parametrize('bad', BAD_HELD, ids=[repr(b)[:20] for b in BAD_HELD])
def test_advance_on_a_held_command_checks_a_new_one_as_a_fresh_twin_does(bad):
    # A held command compared its items with float() before any check: None, 'x',
    # [4000] raised TypeError / ValueError, and '4000' was taken for [4000] while a
    # fresh twin refused it.
    scene = dea_twin.load_scene(None, dynamics='inertial', mass_damping=40.0)
    held = dea_twin.Twin(scene)
    for _ in range(2):                       # the second call is the held path
        assert held.advance(1e-4, voltage=[0, 3000, 0]).ok
    before = held.state
    fresh = dea_twin.Twin(scene)
    with pytest.raises(dea_twin.CommandError) as want:
        fresh.advance(1e-4, voltage=bad)
    with pytest.raises(dea_twin.CommandError) as got:
        held.advance(1e-4, voltage=bad)
    assert str(got.value) == str(want.value)
    assert held.state is before
    assert held.advance(1e-4, voltage=np.array([0, 3000, 0], dtype=np.int64)).ok


def test_a_nested_command_is_named_by_its_shape(twin):
    with pytest.raises(dea_twin.CommandError, match=r'shape \(1, 3\) is not a flat list of 3'):
        twin.update(voltage=[[0, 3000, 0]])   # was 'has 3 values, the scene has 3 taxels'


@pytest.mark.parametrize('activation, q0, words', [
    (np.zeros(5), None, ['5 values', '3 taxels']),
    ('x', None, ['not a list of numbers']),
    (np.zeros(3), 'short', ['q0 has shape (5,)', '25 coordinates']),
    (np.zeros(3), 'nan', ['q0 is not finite']),
])
def test_solve_checks_its_command_and_start(twin, activation, q0, words):
    # Twin.solve took a q0 of 5 coordinates for 25 and solved from it; a NaN q0 was
    # searched from; a bad activation raised numpy's ValueError.
    q = twin.reference.q
    q = q if q0 is None else q[:5] if q0 == 'short' else q * np.nan
    with pytest.raises(dea_twin.CommandError) as info:
        twin.solve(activation, q)
    for w in words:
        assert w in str(info.value), (w, str(info.value))


@pytest.mark.parametrize('max_step', [0, -1, float('nan'), float('inf'), 'a', True])
def test_twin_max_step_is_a_finite_positive_number(max_step):
    with pytest.raises(dea_twin.SceneError, match='max_step'):
        dea_twin.Twin(dea_twin.load_scene(), max_step=max_step)
