"""Scene files: defaults, broadcasting, overrides, and every kind of bad input."""

import math

import numpy as np
import pytest
from helpers import assert_allclose
from hypothesis import given, settings
from hypothesis import strategies as st

import dea_twin
from dea_twin import load_scene
from dea_twin.model.scene import KEY_BY_NAME, KEYS
from dea_twin.yamlio import parse_value

NOMINAL = 'config/three_taxel.yaml'


def write(tmp_path, body: str, name='scene.yaml'):
    path = tmp_path / name
    path.write_text(body)
    return path


def test_nominal_file_matches_the_built_in_defaults():
    from_file = load_scene(NOMINAL)
    built_in = load_scene()
    assert from_file == built_in
    assert from_file.n == 3
    assert_allclose(from_file.total_length, 3 * (0.02 + 0.02 + 0.005))
    assert from_file.frame_stiffness.shape == (2,)


def test_scalars_broadcast_and_lists_are_per_taxel(tmp_path):
    path = write(tmp_path, 'dea_twin:\n  ros__parameters:\n    taxels: 4\n'
                           '    spacer_radius: [0.001, 0.002, 0.003, 0.004]\n'
                           '    frame_stiffness: [1.0, 2.0, 3.0]\n    de_length: 1e-2\n')
    s = load_scene(path)
    assert_allclose(s.spacer_radius, [0.001, 0.002, 0.003, 0.004])
    assert_allclose(s.frame_stiffness, [1.0, 2.0, 3.0])
    assert_allclose(s.de_length, np.full(4, 0.01))


def test_overrides_apply_on_top_and_taxels_resizes_scalar_scenes():
    s = load_scene(NOMINAL, bias_stiffness=1e4, taxels=5)
    assert s.n == 5
    assert_allclose(s.bias_stiffness, np.full(5, 1e4))
    assert s.frame_stiffness.shape == (4,)
    assert s.replace(taxels=2).n == 2


def test_wildcard_and_slash_node_names_are_accepted(tmp_path):
    for node in ('/**', '/dea_twin'):
        path = write(tmp_path, f'"{node}":\n  ros__parameters:\n    taxels: 2\n')
        assert load_scene(path).n == 2


def test_ros_style_floats_are_numbers():
    assert parse_value('1.0e7') == 1e7
    assert parse_value('1e4') == 1e4
    assert parse_value('[0.002,0.0025]') == [0.002, 0.0025]


@pytest.mark.parametrize('override, words', [
    ({'de_length': -0.01}, ["'de_length'", '-0.01', '> 0']),
    ({'de_stiffness': 0.0}, ["'de_stiffness'", '0.0', '> 0']),
    ({'bias_stiffness': float('nan')}, ["'bias_stiffness'", 'nan', 'finite']),
    ({'spacer_radius': [0.002, 0.003]}, ["'spacer_radius'", '2 entries', '3 taxels']),
    ({'frame_stiffness': [1.0, 2.0, 3.0]}, ["'frame_stiffness'", '3 entries', '2 junctions']),
    ({'frame_stiffness': -1.0}, ["'frame_stiffness'", '>= 0']),
    ({'taxels': 0}, ["'taxels'", 'whole number']),
    ({'taxels': 2.5}, ["'taxels'", 'whole number']),
    ({'gravity': True}, ["'gravity'", 'not a number']),
    ({'de_mass': 'heavy'}, ["'de_mass'", "'heavy'", 'not a number']),
    ({'activation_drop': 1.5}, ["'activation_drop'", '(0, 1]']),
    ({'prestretch': [0.01]}, ["'prestretch'", 'single number']),
    ({'de_lenght': 0.01}, ["unknown scene key 'de_lenght'", "did you mean 'de_length'"]),
    ({'spacer_radius': [0.002, -1, 0.003]}, ["'spacer_radius'[1]", '-1', '> 0']),
])
def test_bad_values_raise_scene_error_naming_key_value_and_rule(override, words):
    with pytest.raises(dea_twin.SceneError) as info:
        load_scene(NOMINAL, **override)
    for w in words:
        assert w in str(info.value), (w, str(info.value))


@pytest.mark.parametrize('body, words', [
    (None, ['not found']),
    ('dea_twin: [1, 2\n', ['not valid YAML']),
    ('- 1\n- 2\n', ['expected a mapping']),
    ('other_node:\n  ros__parameters: {}\n', ["no node block applies to node '/dea_twin'",
                                               'other_node']),
    ('dea_twin:\n  params: {}\n', ["no 'ros__parameters'"]),
])
def test_bad_files_raise_scene_error(tmp_path, body, words):
    path = tmp_path / 'missing.yaml' if body is None else write(tmp_path, body)
    with pytest.raises(dea_twin.SceneError) as info:
        load_scene(path)
    for w in words:
        assert w in str(info.value)


def test_scene_arrays_are_read_only():
    s = load_scene()
    with pytest.raises(ValueError):
        s.de_length[0] = 1.0


POSITIVE = [k.name for k in KEYS if k.rule == 'positive']


@settings(max_examples=60, deadline=None)
@given(key=st.sampled_from(POSITIVE),
       value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5)))
def test_positive_keys_accept_exactly_the_finite_positive_numbers(key, value):
    lo, hi = KEY_BY_NAME[key].bounds          # physical bounds (no denormals, no 1e300 m)
    ok = math.isfinite(value) and value > 0 and lo <= value <= hi
    try:
        s = load_scene(None, **{key: value})
    except dea_twin.SceneError as e:
        assert not ok, f'{key}={value!r} refused: {e}'
        assert key in str(e)
    else:
        assert ok, f'{key}={value!r} accepted'
        assert np.all(np.asarray(getattr(s, key)) == value)


def test_replace_validates_like_from_params():
    # replace() validates only the changed keys; it must give what a full validation gives.
    from dea_twin.model.scene import Scene
    base = load_scene(None, taxels=4, bias_stiffness=[1e4, 2e4, 3e4, 4e4])
    for o in ({'de_length': 0.012}, {'frame_stiffness': [1.0, 2.0, 3.0]},
              {'max_iterations': 7, 'gravity': 0.0}, {'spacer_radius': [0.002] * 4},
              {'fidelity': 'auto', 'publish_clock': True}):
        fast, full = base.replace(**o), Scene.from_params(base.params, **o)
        assert fast == full and dict(fast.params) == dict(full.params)
        assert type(fast.max_iterations) is type(full.max_iterations)
    for bad in ({'de_length': -1.0}, {'frame_stiffness': [1.0, 2.0]}, {'nope': 1}):
        with pytest.raises(dea_twin.SceneError) as a:
            base.replace(**bad)
        with pytest.raises(dea_twin.SceneError) as b:
            Scene.from_params(base.params, **bad)
        assert str(a.value) == str(b.value)
