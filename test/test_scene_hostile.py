"""Hostile scene files and values (issue 10 item 4, issue 11 item 1): one YAML reading,
one validator, bounded time, memory and message length, on every path.

Every file of the issue's "Why" is here (bias_anchor_depth 0, integer and null keys,
UTF-16 and binary files, deep nesting, taxels 1e9, max_iterations 1e20, a mixed
int/float list, duplicate keys, the alias bomb, a 10 MB wrong-length list,
publish_rate 1e-10 and 1e12), plus hypothesis-generated YAML shapes. In-process
through ``load_scene``; a handful through ``python -m dea_twin.cli solve`` and
``run`` as child processes, each checked for exit code 2, exactly one line of
stderr (the same line as load_scene's message), no traceback, wall time and peak RSS.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import dea_twin
from dea_twin import load_scene
from dea_twin.model.scene import KEY_BY_NAME, KEYS, Scene
from dea_twin.model.text import MAX_SHOWN
from dea_twin.scenefile import node_blocks, select_block
from dea_twin.yamlio import MAX_FILE_BYTES

ROOT = Path(__file__).resolve().parents[1]
H = 'dea_twin:\n  ros__parameters:\n'
MAX_MESSAGE = 1200          # the longest message: an unknown key, its name shown in full
WALL_S = 5.0                # per refusal, also as a child process
RSS_MB = 600                # peak RSS of a refusing child (the interpreter and numpy ~170 MB)


def _bomb() -> str:
    """The 'billion laughs': nine levels of nine aliases, 9^9 strings if expanded."""
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, name in zip('abcdefgh', 'bcdefghi'):
        lines.append(f'{name}: &{name} [' + ','.join([f'*{prev}'] * 9) + ']')
    return '\n'.join(lines) + '\n'


def _nested_maps(depth: int) -> str:
    keys = ''.join('  ' * (i + 2) + f'k{i}:\n' for i in range(depth))
    return H + keys + '  ' * (depth + 2) + 'x: 1\n'


def _list(n: int) -> str:
    return '[' + ', '.join(['0.0025'] * n) + ']'


# (name, file bytes, words the one-line message must contain)
HOSTILE = [
    ('anchor_depth_zero', H + '    bias_anchor_depth: 0\n', ["'bias_anchor_depth'", '> 0']),
    ('integer_key', H + '    1: 5\n', ['key 1', 'an integer', 'line 3']),
    ('null_key', H + '    ~: 5\n', ['key None', 'null']),
    ('null_node', 'null:\n  ros__parameters: {}\n', ['null']),
    ('utf16', (H + '    taxels: 3\n').encode('utf-16'), ['UTF-16', 'UTF-8']),
    ('utf16_no_bom', (H + '    taxels: 3\n').encode('utf-16-le'), ['NUL byte']),
    ('binary', bytes(range(256)) * 4, ['not text', 'NUL byte']),
    ('latin1', (H + '    membrane_model: lin\xe9ar\n').encode('latin-1'), ['not UTF-8', '0xe9']),
    ('deep_maps', _nested_maps(40), ['nested deeper than 32']),
    ('deep_flow', H + '    taxels: ' + '[' * 100_000 + ']' * 100_000 + '\n', ['nest']),
    ('taxels_1e9', H + '    taxels: 1e9\n', ["'taxels'", '100000', 'GB']),
    ('taxels_huge_int', H + '    taxels: ' + '9' * 400 + '\n', ["'taxels'", 'finite',
                                                                 '400 digits']),
    # issue 18: beyond Python's int-string limit (4300 digits) int() raised ValueError
    ('taxels_int_past_the_limit', H + '    taxels: ' + '9' * 5000 + '\n',
     ['5000 digits', 'line 3', 'longer than 4300 digits']),
    ('hex_past_the_limit', H + '    taxels: 0x' + 'f' * 4400 + '\n', ['4400 digits']),
    # issue 18: YAML 1.1 base 60 read '1:40' as 100; rcl reads it as text
    ('sexagesimal_int', H + '    taxels: 1:40\n', ["'taxels'", "'1:40'", 'not a number']),
    ('sexagesimal_float', H + '    de_stiffness: 1:30.5\n',
     ["'de_stiffness'", "'1:30.5'", 'not a number']),
    ('max_iterations_1e20', H + '    max_iterations: 1e20\n', ["'max_iterations'", 'whole number']),
    ('max_iterations_half', H + '    max_iterations: 2.5\n', ["'max_iterations'", 'whole number']),
    ('duplicate_key', H + '    taxels: 3\n    taxels: 4\n',
     ['duplicate key', "'taxels'", 'line 4']),
    ('duplicate_node', H + '    taxels: 3\n' + H + '    taxels: 4\n', ['duplicate key']),
    ('alias_bomb', _bomb(), ['anchors and aliases']),
    ('merge_key', H + '    <<: {taxels: 4}\n', ['merge keys']),
    ('ten_mb_list', H + f'    spacer_radius: {_list(1_300_000)}\n', ['larger than', '1 MiB']),
    ('wrong_length_list', H + f'    spacer_radius: {_list(60_000)}\n',
     ["'spacer_radius'", '60000 entries', '3 taxels']),
    ('publish_rate_low', H + '    publish_rate: 1e-10\n', ["'publish_rate'", '1e-10', 'Hz']),
    ('publish_rate_high', H + '    publish_rate: 1e12\n', ["'publish_rate'", 'Hz']),
    ('denormal_length', H + '    de_length: 5e-324\n', ["'de_length'", '1e-09']),
    ('denormal_frame', H + '    frame_stiffness: 1e-320\n', ["'frame_stiffness'", '0 or in']),
    ('huge_stiffness', H + '    bias_stiffness: 1e300\n', ["'bias_stiffness'", '1e+12']),
    ('nan_in_list', H + '    de_length: [0.01, .nan, 0.01]\n', ["'de_length'[1]", 'finite']),
    ('string_number', H + '    taxels: "3"\n', ["'taxels'", 'not a number']),
    ('mapping_value', H + '    gravity: {a: 1}\n', ["'gravity'", 'not a number']),
    ('python_tag', H + '    taxels: !!python/object/apply:os.system [ls]\n', ['not valid YAML']),
    ('control_char', H + '    taxels: 3\x07\n', ['not valid YAML']),
    ('two_documents', H + '    taxels: 3\n---\n' + H, ['not valid YAML']),
    ('empty', '', ['is empty']),
    ('a_list', '- 1\n- 2\n', ['expected a mapping']),
    ('params_at_top', 'ros__parameters: {taxels: 3}\n', ['must be under a node name']),
    ('no_block_applies', '/left/dea_twin:\n  ros__parameters: {}\n/right/dea_twin:\n'
     '  ros__parameters: {}\n', ["node '/dea_twin'", "'/left/dea_twin'", "'/right/dea_twin'"]),
    ('long_unknown_key', H + f'    {"k" * 1000}: 1\n', ['unknown scene key', 'characters)']),
    ('too_long_key', H + f'    {"k" * 5000}: 1\n', ['not valid YAML']),     # YAML: <= 1024
    ('misspelt_key', H + '    bias_stifness: 1.0\n', ["did you mean 'bias_stiffness'"]),
]


def _write(tmp_path: Path, name: str, body) -> Path:
    path = tmp_path / f'{name}.yaml'
    if isinstance(body, bytes):
        path.write_bytes(body)
    else:
        path.write_text(body, encoding='utf-8')
    return path


def _assert_one_line(message: str) -> None:
    assert '\n' not in message and len(message) <= MAX_MESSAGE, (len(message), message[:400])


@pytest.mark.parametrize('name, body, words', HOSTILE, ids=[h[0] for h in HOSTILE])
def test_hostile_files_are_one_bounded_line(tmp_path, name, body, words):
    path = _write(tmp_path, name, body)
    t0 = time.perf_counter()
    with pytest.raises(dea_twin.SceneError) as info:
        load_scene(path)
    assert time.perf_counter() - t0 < WALL_S
    message = str(info.value)
    _assert_one_line(message)
    for w in words:
        assert w in message, (w, message)


def test_the_bomb_is_small_and_refused_before_expansion(tmp_path):
    bomb = _bomb()
    assert len(bomb) < 450                       # the issue's 417-byte kind
    t0 = time.perf_counter()
    with pytest.raises(dea_twin.SceneError, match='aliases'):
        load_scene(_write(tmp_path, 'bomb', bomb))
    assert time.perf_counter() - t0 < 2.0        # a scan of 400 bytes, not 9^9 strings


def test_paths_that_are_not_scene_files(tmp_path):
    for path, words in ((tmp_path, ['is a directory']), ('/dev/zero', ['not a regular file']),
                        (tmp_path / ('x' * 5000), ['characters)']),
                        (tmp_path / 'none.yaml', ['not found'])):
        with pytest.raises(dea_twin.SceneError) as info:
            load_scene(path)
        _assert_one_line(str(info.value))
        for w in words:
            assert w in str(info.value), (w, str(info.value))


def test_mixed_int_float_lists_booleans_and_derived_keys_load(tmp_path):
    path = _write(tmp_path, 'mixed', H + '    taxels: 3\n'
                  '    de_stiffness: [19600, 2.0e4, 21000]\n    frame_stiffness: [0, 1.5]\n'
                  '    publish_clock: true\n    spacer_inertia: null\n    max_iterations: 50.0\n')
    s = load_scene(path)
    assert s.de_stiffness.tolist() == [19600.0, 20000.0, 21000.0]
    assert s.frame_stiffness.tolist() == [0.0, 1.5]
    assert s.publish_clock is True and s.spacer_inertia is None
    assert s.max_iterations == 50 and isinstance(s.max_iterations, int)


def test_every_key_states_bounds_that_the_validator_enforces():
    for key in KEYS:
        if key.rule in ('choice', 'flag', 'faults'):
            continue
        lo, hi = key.bounds
        zero_count = key.rule == 'count' and lo == 0          # amplifier_bits, noise_seed
        assert 0 < lo < hi < math.inf or key.rule == 'finite' or zero_count, key
        assert lo >= 1e-300 or key.rule == 'finite' or zero_count, key   # above the denormals
        inside = key.default if key.default is not None else lo
        s = load_scene(None, **{key.name: inside})
        assert np.all(np.asarray(getattr(s, key.name if key.name != 'taxels' else 'n')) == inside)
        for bad in (math.nextafter(lo, -math.inf) if key.rule != 'nonnegative' else -lo,
                    hi * 2 if hi > 0 else hi + 1):
            if key.rule == 'count':
                bad = int(hi) + 1 if bad > hi else int(lo) - 1
            with pytest.raises(dea_twin.SceneError) as info:
                load_scene(None, **{key.name: bad})
            assert f"'{key.name}'" in str(info.value)


# -- node blocks (issue 11 item 1) ------------------------------------------------------
def _blocks(text: str):
    return node_blocks(yaml.safe_load(text), 'f')


@pytest.mark.parametrize('text', [
    'dea_twin:\n  ros__parameters: {taxels: 5}\n',
    '/dea_twin:\n  ros__parameters: {taxels: 5}\n',
    '/left/dea_twin:\n  ros__parameters: {taxels: 5}\n',
    'left:\n  dea_twin:\n    ros__parameters: {taxels: 5}\n',
    '/left:\n  dea_twin:\n    ros__parameters: {taxels: 5}\n',
    '/**:\n  ros__parameters: {taxels: 5}\n',
])
def test_one_block_applies_whatever_the_final_name(text):
    for node in ('/dea_twin', '/left/dea_twin', '/right/dea_twin', '/left/twin2', '/twin2'):
        assert select_block(_blocks(text), node, 'f') == {'taxels': 5}, (text, node)


def test_several_blocks_pick_as_rcl_specific_over_wildcard():
    text = ('/left/dea_twin:\n  ros__parameters: {taxels: 1}\n'
            '/**:\n  ros__parameters: {taxels: 7, gravity: 1.0}\n'
            'right:\n  dea_twin:\n    ros__parameters: {taxels: 5}\n'
            '/*/twin2:\n  ros__parameters: {max_iterations: 9}\n')
    b = _blocks(text)
    assert [name for name, _ in b] == ['/left/dea_twin', '/**', 'right/dea_twin', '/*/twin2']
    assert select_block(b, '/left/dea_twin', 'f') == {'taxels': 1, 'gravity': 1.0}
    assert select_block(b, '/right/dea_twin', 'f') == {'taxels': 5, 'gravity': 1.0}
    assert select_block(b, '/dea_twin', 'f') == {'taxels': 7, 'gravity': 1.0}
    assert select_block(b, '/a/twin2', 'f') == {'taxels': 7, 'gravity': 1.0, 'max_iterations': 9}
    assert select_block(b, '/a/b/twin2', 'f') == {'taxels': 7, 'gravity': 1.0}


def test_no_block_applies_names_the_full_name_and_the_blocks(tmp_path):
    path = _write(tmp_path, 'two', '/left/dea_twin:\n  ros__parameters: {taxels: 1}\n'
                  'right:\n  dea_twin:\n    ros__parameters: {taxels: 5}\n')
    assert load_scene(path, node='/left/dea_twin').n == 1
    assert load_scene(path, node='right/dea_twin').n == 5
    with pytest.raises(dea_twin.SceneError) as info:
        load_scene(path, node='/middle/dea_twin')
    for w in ("'/middle/dea_twin'", "'/left/dea_twin'", "'right/dea_twin'"):
        assert w in str(info.value)
    one = _write(tmp_path, 'other', 'other_node:\n  ros__parameters: {taxels: 2}\n')
    with pytest.raises(dea_twin.SceneError, match="node '/left/twin2'"):
        load_scene(one, node='/left/twin2')
    assert load_scene(one, node='/other_node').n == 2
    with pytest.raises(dea_twin.SceneError, match='not a ROS node name'):
        load_scene(one, node='/left//x y')


# -- generated shapes ------------------------------------------------------------------
_names = st.one_of(st.sampled_from([k.name for k in KEYS]), st.text(max_size=12),
                   st.integers(-3, 3), st.none(), st.booleans())
_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
                     st.sampled_from(['linear', 'bistable', 'auto', 'static']))
_values = st.recursive(_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=6), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=12)
_params = st.dictionaries(_names, _values, max_size=5)
_docs = st.one_of(
    _params.map(lambda p: {'dea_twin': {'ros__parameters': p}}),
    _params.map(lambda p: {'left': {'dea_twin': {'ros__parameters': p}}}),
    st.dictionaries(_names, _values, max_size=3),
    _values)


def _dump(doc) -> str:
    return yaml.safe_dump(doc, default_flow_style=None, allow_unicode=True, sort_keys=False)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=_docs)
def test_generated_files_load_or_refuse_in_one_line(tmp_path_factory, doc):
    path = tmp_path_factory.mktemp('gen') / 'scene.yaml'
    path.write_text(_dump(doc), encoding='utf-8')
    try:
        scene = load_scene(path, node='/left/dea_twin')
    except dea_twin.SceneError as e:
        _assert_one_line(str(e))
        return
    # accepted: the values are those of the mapping, checked by the validator again
    assert isinstance(scene, Scene) and 1 <= scene.n <= KEY_BY_NAME['taxels'].bounds[1]


def test_canonical_params_file_reads_back_as_the_same_scene(tmp_path):
    """What `dea-twin run` hands rcl (typed, one '/**' block) is the scene it validated:
    read back with the scene reader and with rcl's typing rules (no mixed lists,
    doubles with a '.' or an exponent)."""
    params_mod = pytest.importorskip('dea_twin.ros.params', reason='rcl_interfaces missing')
    params = {'taxels': 4, 'de_stiffness': [19600, 2.0e4, 21000, 19600.5],
              'frame_stiffness': [0, 1, 2.5], 'gravity': 0, 'max_iterations': 40.0,
              'publish_clock': True, 'bias_model': 'bistable', 'spacer_inertia': None,
              'prestretch': 1}
    text = params_mod.canonical_params_text(params)
    path = _write(tmp_path, 'canonical', text)
    assert load_scene(path, node='/any/name') == Scene.from_params(params)
    block = json.loads(text)['/**']['ros__parameters']
    assert 'spacer_inertia' not in block
    for name, value in block.items():
        items = value if isinstance(value, list) else [value]
        assert len({type(v) for v in items}) == 1, (name, value)     # homogeneous
        if KEY_BY_NAME[name].rule not in ('count', 'flag', 'choice'):
            assert all(isinstance(v, float) for v in items), (name, value)
    assert block['taxels'] == 4 and block['max_iterations'] == 40


# -- the same refusals through the command line, as child processes ---------------------
def _loopback() -> dict:
    """The environment `dea-twin run` needs to get as far as the scene (loopback DDS, a
    domain of this run's own), as under `make test`."""
    from dea_twin.ros.env import loopback_env, own_domain
    return loopback_env(own_domain('DEA_TWIN_TEST_DOMAIN'))


# The child runs `python -m dea_twin.cli` through this wrapper, which writes its own peak
# RSS (VmHWM of /proc/self/status: the high-water mark of the process image after exec)
# at exit. (wait4's ru_maxrss would not do: it counts the pages of the forked parent, a
# pytest process of several hundred MB, before the exec.)
_PEAK = (
    'import atexit, os, runpy, sys\n'
    'def _peak():\n'
    '    with open("/proc/self/status") as f:\n'
    '        kb = next(int(l.split()[1]) for l in f if l.startswith("VmHWM:"))\n'
    '    with open(os.environ["DEA_TWIN_PEAK_FILE"], "w") as f:\n'
    '        f.write(str(kb))\n'
    'atexit.register(_peak)\n'
    'sys.argv = ["dea_twin.cli", *sys.argv[1:]]\n'
    'runpy.run_module("dea_twin.cli", run_name="__main__", alter_sys=True)\n')


def _child(argv: list[str], env: dict | None = None) -> tuple[int, str, float, float]:
    """(exit code, stderr, wall time [s], peak RSS [MB]) of ``python -m dea_twin.cli ...``."""
    base = Path(os.environ.get('TMPDIR', '/tmp')) / f'dea_twin_child_{os.getpid()}'
    err_path, peak_path = base.with_suffix('.err'), base.with_suffix('.peak')
    env = dict(env or _loopback())
    env['DEA_TWIN_PEAK_FILE'] = str(peak_path)
    with open(err_path, 'w+') as err:
        t0 = time.perf_counter()
        p = subprocess.Popen([sys.executable, '-c', _PEAK, *argv], cwd=ROOT,
                             stdout=subprocess.DEVNULL, stderr=err, env=env)
        killer = threading.Timer(60, p.kill)
        killer.start()
        p.wait()
        killer.cancel()
        wall = time.perf_counter() - t0
        err.seek(0)
        text = err.read()
    err_path.unlink()
    peak_kb = float(peak_path.read_text()) if peak_path.exists() else float('inf')
    peak_path.unlink(missing_ok=True)
    return p.returncode, text, wall, peak_kb / 1024


def _assert_refused_like_load_scene(path: Path, command: str) -> None:
    with pytest.raises(dea_twin.SceneError) as info:
        load_scene(path)
    code, err, wall, rss = _child([command, str(path)])
    assert code == 2, err
    assert 'Traceback' not in err
    assert err.endswith('\n') and err.count('\n') == 1, err[:500]
    assert err == f'dea-twin {command}: error: {info.value}\n'
    assert wall < WALL_S, (command, path.name, wall)
    assert rss < RSS_MB, (command, path.name, rss)


CHILD_FILES = ['alias_bomb', 'ten_mb_list', 'wrong_length_list', 'utf16', 'integer_key',
               'max_iterations_1e20']


@pytest.mark.parametrize('name', CHILD_FILES)
def test_solve_refuses_hostile_files_as_load_scene_does(tmp_path, name):
    body = next(b for n, b, _ in HOSTILE if n == name)
    _assert_refused_like_load_scene(_write(tmp_path, name, body), 'solve')


@pytest.mark.parametrize('name', ['alias_bomb', 'ten_mb_list'])
def test_run_refuses_hostile_files_as_load_scene_does(tmp_path, name):
    pytest.importorskip('rclpy', reason='rclpy (ros-jazzy-rclpy) is not installed')
    body = next(b for n, b, _ in HOSTILE if n == name)
    _assert_refused_like_load_scene(_write(tmp_path, name, body), 'run')


@settings(max_examples=2, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                 HealthCheck.function_scoped_fixture])
@given(doc=_params.map(lambda p: {'dea_twin': {'ros__parameters': p}}))
def test_generated_refusals_are_the_same_line_in_solve_and_run(tmp_path, doc):
    path = tmp_path / 'generated.yaml'
    path.write_text(_dump(doc), encoding='utf-8')
    try:
        load_scene(path)
    except dea_twin.SceneError:
        pass
    else:
        assume(False)               # accepted scenes are solved: not for a child here
    _assert_refused_like_load_scene(path, 'solve')
    if importlib.util.find_spec('rclpy') is not None:
        _assert_refused_like_load_scene(path, 'run')


def test_value_quotes_are_cut_at_the_limit():
    from dea_twin.model.text import shown
    assert len(shown('x' * 10_000)) <= MAX_SHOWN + 40
    assert '(10000 entries)' in shown(list(range(10_000)))
    assert MAX_FILE_BYTES == 1 << 20


def test_docs_scenes_md_is_generated_from_the_key_table():
    from dea_twin.scene_doc import markdown
    text = (ROOT / 'docs' / 'SCENES.md').read_text(encoding='utf-8')
    assert text == markdown(), 'regenerate: python -m dea_twin.scene_doc'
    for key in KEYS:
        assert f'| `{key.name}` |' in text


def test_ros_descriptors_state_the_same_bounds():
    params_mod = pytest.importorskip('dea_twin.ros.params', reason='rcl_interfaces missing')
    from dea_twin.model.scene import rule_text
    for key in KEYS:
        d = params_mod.descriptor(key)
        assert rule_text(key) in d.additional_constraints
        if key.name == 'publish_rate':
            r = d.floating_point_range[0]
            assert (r.from_value, r.to_value) == key.bounds
        if key.name == 'max_iterations':
            r = d.integer_range[0]
            assert (r.from_value, r.to_value) == key.bounds


# -- ROS arguments of `dea-twin run` (read in-process; test/ros runs the node) -----------
@pytest.mark.parametrize('argv, full_name, overrides', [
    ([], '/dea_twin', {}),
    (['--ros-args', '-r', '__ns:=/left'], '/left/dea_twin', {}),
    (['--ros-args', '-r', '__node:=twin2', '-r', '__ns:=/a/b/'], '/a/b/twin2', {}),
    (['--ros-args', '-r', '__name:=nm'], '/nm', {}),
    (['--ros-args', '-r', '__ns:=/a', '-r', '__ns:=/b'], '/a/dea_twin', {}),   # the first wins
    (['--ros-args', '-r', 'other:__ns:=/x', '-r', 'dea_twin:__ns:=/y'], '/y/dea_twin', {}),
    (['--ros-args', '-p', 'taxels:=5', '-p', 'spacer_radius:=[2e-3, 0.0025, 3e-3, 2e-3, 2e-3]'],
     '/dea_twin', {'taxels': 5, 'spacer_radius': [2e-3, 0.0025, 3e-3, 2e-3, 2e-3]}),
    (['--ros-args', '-r', '__ns:=/left', '-p', 'dea_twin:taxels:=4', '-p', '/left/*:gravity:=0',
      '-p', 'use_sim_time:=true'], '/left/dea_twin', {'gravity': 0}),
])
def test_ros_args_give_the_final_full_name_and_scene_overrides(argv, full_name, overrides):
    params_mod = pytest.importorskip('dea_twin.ros.params', reason='rcl_interfaces missing')
    ros = params_mod.split_ros_args(argv)
    assert ros.full_name == full_name and ros.overrides == overrides
    folded = [a for a in argv if any(a.startswith(f'{k}:=') or f':{k}:=' in a for k in overrides)]
    assert not set(folded) & set(ros.rest)       # scene -p are validated here, not by rcl
    assert 'use_sim_time:=true' in ros.rest or 'use_sim_time:=true' not in argv


@pytest.mark.parametrize('argv, error, words', [
    (['--ros-args', '-r', '__ns:=left'], 'ArgumentError', ['absolute']),
    (['--ros-args', '-r', '__node:=a/b'], 'ArgumentError', ['node name']),
    (['--ros-args', '-r'], 'ArgumentError', ['needs a value']),
    (['--ros-args', '-p', 'taxels'], 'ArgumentError', ['NAME:=VALUE']),
    (['--ros-args', '-p', 'bias_stifness:=1.0'], 'SceneError', ["did you mean 'bias_stiffness'"]),
    (['--ros-args', '-p', 'taxels:=&a 5'], 'SceneError', ['aliases']),
])
def test_bad_ros_args_are_one_line_errors(argv, error, words):
    params_mod = pytest.importorskip('dea_twin.ros.params', reason='rcl_interfaces missing')
    with pytest.raises(dea_twin.DeaTwinError) as info:
        params_mod.split_ros_args(argv)
    assert type(info.value).__name__ == error
    _assert_one_line(str(info.value))
    for w in words:
        assert w in str(info.value)


def test_rcl_refusals_are_one_line_errors(tmp_path):
    params_mod = pytest.importorskip('dea_twin.ros.params', reason='rcl_interfaces missing')
    mixed = _write(tmp_path, 'mixed', H + '    spacer_radius: [1, 2.5e-3, 3e-3]\n')
    params_mod.check_with_rcl(['x', '--ros-args', '-r', '__ns:=/left'])
    for argv, word in ((['--bogus'], 'unknown ROS arguments'),
                       (['-r', 'foo:=:bar'], 'remap rule'),
                       (['--params-file', str(mixed)], 'same type')):   # rcl: no mixed lists
        with pytest.raises(dea_twin.DeaTwinError) as info:
            params_mod.check_with_rcl(['x', '--ros-args', *argv])
        _assert_one_line(str(info.value))
        assert word in str(info.value), str(info.value)
    load_scene(mixed)           # while the scene reading takes it


def test_solve_node_option_picks_the_block(tmp_path, capsys):
    from dea_twin.cli import main
    path = _write(tmp_path, 'two', '/left/dea_twin:\n  ros__parameters: {taxels: 1, gravity: 0}\n'
                  'right:\n  dea_twin:\n    ros__parameters: {taxels: 2, gravity: 0}\n')
    assert main(['solve', str(path), '--node', '/right/dea_twin', '--json']) == 0
    assert len(json.loads(capsys.readouterr().out)['taxels']) == 2
    assert main(['solve', str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and "node '/dea_twin'" in err, err


def test_node_arguments_read_every_params_file_with_the_scene_reading(tmp_path):
    params_mod = pytest.importorskip('dea_twin.ros.params', reason='rcl_interfaces missing')
    scene = _write(tmp_path, 'scene', H + '    taxels: 2\n    gravity: 1\n')
    extra = _write(tmp_path, 'extra', '/left/dea_twin:\n  ros__parameters:\n'
                   '    bias_stiffness: [20000, 2.5e4]\n/other:\n  ros__parameters: {x: 1}\n')
    shared = _write(tmp_path, 'shared', '/other:\n  ros__parameters: {x: 1}\n')
    argv = ['dea-twin', '--ros-args', '-r', '__ns:=/left', '--params-file', str(extra),
            '--params-file', str(shared), '-p', 'gravity:=2.5', '-p', 'use_sim_time:=false']
    with params_mod.node_arguments(argv, scene=scene) as (out, validated):
        assert validated == load_scene(scene, node='/left/dea_twin', gravity=2.5,
                                       bias_stiffness=[2e4, 2.5e4])
        assert out.count('--params-file') == 1 and str(extra) not in out
        assert out[-2:] == ['-p', 'use_sim_time:=false'] and '__ns:=/left' in out
        written = Path(out[out.index('--params-file') + 1])
        block = json.loads(written.read_text())['/**']['ros__parameters']
        assert block['bias_stiffness'] == [20000.0, 25000.0] and block['gravity'] == 2.5
    assert not written.exists()                  # the file lives for the with block only
    bomb = _write(tmp_path, 'bomb', _bomb())
    with pytest.raises(dea_twin.SceneError, match='aliases'):
        with params_mod.node_arguments(['x', '--ros-args', '--params-file', str(bomb)]):
            pass
    with pytest.raises(dea_twin.SceneError, match="'publish_rate'"):
        with params_mod.node_arguments(['x', '--ros-args', '-p', 'publish_rate:=1e12'],
                                       scene=scene):
            pass
