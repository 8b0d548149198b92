"""Issue 18, hostile input on the model API and the time-response commands: a harness.

Every case is a call a careless user or an attacker could make (odd types, numpy
scalars, booleans, huge or negative sizes, text for numbers, values at and past the
limits) with what it must do: work, or raise one of the project's errors
(dea_twin.model.errors) with a message naming the problem, within LIMIT_S of wall
clock. API cases run in this process under a SIGALRM guard; CLI cases through
``dea_twin.cli.main`` the same way, and the ones that could take memory as child
processes under RLIMIT_AS (test_hostile_cli's helpers). The count of cases and of the
defects they found before the fixes is in docs/DYNAMICS.md ("Hostile input").
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import dea_twin
from dea_twin.model.errors import CommandError, DeaTwinError, PullInError, SceneError
from dea_twin.yamlio import parse_value, read_yaml
from dea_twin.ros.params import check_node_scene, node_arguments, split_ros_args

from test_hostile_cli import PY, ROOT, _limit_memory, _run, assert_one_line, cli

LIMIT_S = 10.0
SCENE = str(ROOT / 'config' / 'three_taxel.yaml')
DYNAMIC = dict(dynamics='inertial', mass_damping=35.0, spacer_mass=0.0065)
HUGE = '9' * 5000           # past Python's int-string limit (4300 digits)


class _Slow(Exception):
    pass


def _alarm(signum, frame):
    raise _Slow()


def bounded(call):
    """call() within LIMIT_S seconds of wall clock (pytest.fail otherwise)."""
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, LIMIT_S)
    try:
        return call()
    except _Slow:
        pytest.fail(f'took more than {LIMIT_S} s')
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def fresh():
    return dea_twin.Twin(dea_twin.load_scene(None, **DYNAMIC))


@pytest.fixture(scope='module', autouse=True)
def compiled():
    """The compiled paths the cases take, loaded (or compiled, on a fresh clone: minutes)
    outside the cases' time bound, which is for the input's handling, not numba's."""
    twin = fresh()
    twin.modes(count=1)
    twin.linearize()
    twin.simulate([1e-3], voltage=[0.0, 2500.0, 0.0])
    twin.advance(1e-4, voltage=[0.0, 2500.0, 0.0])
    twin.advance(1e-4, voltage=[0.0, 2500.0, 0.0])


# ---------------------------------------------------------------- the API table
# (name, call(twin), expected: None = works, else the error class, and words of its message)
V = [0.0, 2500.0, 0.0]
API = [
    # Twin.simulate: times
    ('simulate t=True', lambda tw: tw.simulate(True, voltage=V), CommandError, 'not a list'),
    ('simulate t=None', lambda tw: tw.simulate(None, voltage=V), CommandError, 'not a list'),
    ('simulate t=text', lambda tw: tw.simulate('abc', voltage=V), CommandError, 'not a list'),
    ("simulate t=['0.1']", lambda tw: tw.simulate(['0.1'], voltage=V), CommandError,
     'not a list'),
    ('simulate t=[[1e-3]]', lambda tw: tw.simulate([[1e-3]], voltage=V), CommandError, '1-D'),
    ('simulate t=[]', lambda tw: tw.simulate([], voltage=V), CommandError, 'non-empty'),
    ('simulate t=inf', lambda tw: tw.simulate([np.inf], voltage=V), CommandError, 'finite'),
    ('simulate t=np.float64', lambda tw: tw.simulate(np.float64(1e-3), voltage=V), None, ''),
    ('simulate t=range', lambda tw: tw.simulate(range(1, 3), voltage=[0.0] * 3), None, ''),
    ('simulate 10^7 times', lambda tw: tw.simulate(range(1, 10**7), voltage=V), CommandError,
     'more than 167772'),
    ('simulate t=[1e15]', lambda tw: tw.simulate([1e15], voltage=V), None, ''),
    ('simulate t=[1e-300]', lambda tw: tw.simulate([1e-300], voltage=V), None, ''),
    # Twin.simulate: rtol
    ('simulate rtol=1e-16', lambda tw: tw.simulate([1e-3], voltage=V, rtol=1e-16),
     CommandError, '[1e-09, 1)'),
    ('simulate rtol=True', lambda tw: tw.simulate([1e-3], voltage=V, rtol=True),
     CommandError, 'rtol=True'),
    ('simulate rtol=text', lambda tw: tw.simulate([1e-3], voltage=V, rtol='1e-3'),
     CommandError, "rtol='1e-3'"),
    ('simulate rtol=np.float32', lambda tw: tw.simulate([1e-3], voltage=V,
                                                        rtol=np.float32(1e-4)), None, ''),
    ('simulate rtol=np.int64(1)', lambda tw: tw.simulate([1e-3], voltage=V, rtol=np.int64(1)),
     CommandError, 'rtol='),
    # Twin.advance: dt
    ('advance dt=0', lambda tw: tw.advance(0, voltage=V), CommandError, 'dt=0'),
    ('advance dt=-1', lambda tw: tw.advance(-1, voltage=V), CommandError, 'dt=-1'),
    ('advance dt=nan', lambda tw: tw.advance(float('nan'), voltage=V), CommandError, 'dt=nan'),
    ('advance dt=True', lambda tw: tw.advance(True, voltage=V), CommandError, 'dt=True'),
    ("advance dt='1'", lambda tw: tw.advance('1', voltage=V), CommandError, "dt='1'"),
    ('advance dt=None', lambda tw: tw.advance(None, voltage=V), CommandError, 'dt=None'),
    ('advance dt=[1e-3]', lambda tw: tw.advance([1e-3], voltage=V), CommandError, 'one finite'),
    ('advance dt=np.float32', lambda tw: tw.advance(np.float32(1e-4), voltage=V), None, ''),
    # commands, fresh and held
    ('update voltage=bools', lambda tw: tw.update(voltage=[True, False, True]), CommandError,
     'not a list of numbers'),
    ('update voltage=[[..]]', lambda tw: tw.update(voltage=[V]), CommandError, 'shape (1, 3)'),
    ('update voltage=10^400', lambda tw: tw.update(voltage=[0, 10**400, 0]), CommandError,
     'not a list of numbers'),
    ('update voltage=complex', lambda tw: tw.update(voltage=[0, 1j, 0]), CommandError,
     'not a list of numbers'),
    ('update voltage=generator', lambda tw: tw.update(voltage=(x for x in V)), CommandError,
     'not a list of numbers'),
    ('update voltage=object array', lambda tw: tw.update(voltage=np.array([0, 1, None])),
     CommandError, 'not a list of numbers'),
    ('update voltage=int64 array', lambda tw: tw.update(voltage=np.array([0, 2500, 0])), None,
     ''),
    ('update activation=uint8', lambda tw: tw.update(activation=np.array([0, 1, 0], np.uint8)),
     None, ''),
    ('advance held then None', lambda tw: (tw.advance(1e-4, voltage=V), tw.advance(1e-4, voltage=V),
                                           tw.advance(1e-4, voltage=[0, None, 0])),
     CommandError, 'not a list of numbers'),
    ("advance held then '2500'", lambda tw: (tw.advance(1e-4, voltage=V),
                                             tw.advance(1e-4, voltage=V),
                                             tw.advance(1e-4, voltage=['0', '2500', '0'])),
     CommandError, 'not a list of numbers'),
    # Twin.solve, the seam
    ('solve activation of 5', lambda tw: tw.solve(np.zeros(5), tw.state.q), CommandError,
     '5 values'),
    ('solve q0 of 5', lambda tw: tw.solve(np.zeros(3), tw.state.q[:5]), CommandError,
     'q0 has shape (5,)'),
    ('solve q0 NaN', lambda tw: tw.solve(np.zeros(3), tw.state.q * np.nan), CommandError,
     'not finite'),
    ('solve activation NaN', lambda tw: tw.solve(np.array([0, np.nan, 0]), tw.state.q),
     CommandError, 'not finite'),
    ('solve activation 5', lambda tw: tw.solve(np.array([0, 5.0, 0]), tw.state.q), PullInError,
     'pull-in'),
    # modes and linearize
    ('modes count=0', lambda tw: tw.modes(count=0), CommandError, 'whole number >= 1'),
    ('modes count=np.True_', lambda tw: tw.modes(count=np.bool_(True)), CommandError,
     'whole number'),
    ('modes count=10^30', lambda tw: tw.modes(count=10**30), None, ''),
    ('modes count=np.int64(2)', lambda tw: tw.modes(count=np.int64(2)), None, ''),
    ('linearize', lambda tw: tw.linearize(), None, ''),
    # reconfigure and scenes
    ('reconfigure unknown key', lambda tw: tw.reconfigure(nope=1), SceneError, "'nope'"),
    ('reconfigure taxels=text', lambda tw: tw.reconfigure(taxels='a'), SceneError,
     'not a number'),
    ('reconfigure max_iterations=2.5', lambda tw: tw.reconfigure(max_iterations=2.5),
     SceneError, 'whole number'),
    ('reconfigure nothing', lambda tw: tw.reconfigure(), None, ''),
    ('scene taxels=True', lambda tw: dea_twin.load_scene(None, taxels=True), SceneError,
     'not a number'),
    ('scene taxels=-1', lambda tw: dea_twin.load_scene(None, taxels=-1), SceneError,
     'whole number'),
    ('scene taxels=10^9', lambda tw: dea_twin.load_scene(None, taxels=10**9), SceneError,
     'whole number'),
    ('scene taxels=10^5000', lambda tw: dea_twin.load_scene(None, taxels=10**5000), SceneError,
     'an integer of 5001 digits'),
    ('scene taxels=np.int64(2)', lambda tw: dea_twin.load_scene(None, taxels=np.int64(2)), None,
     ''),
    ('scene path=5', lambda tw: dea_twin.load_scene(5), SceneError, 'not a path'),
    ('Twin max_step=nan', lambda tw: dea_twin.Twin(tw.scene, max_step=float('nan')), SceneError,
     'max_step=nan'),
    ("Twin max_step='a'", lambda tw: dea_twin.Twin(tw.scene, max_step='a'), SceneError,
     "max_step='a'"),
    # YAML values (one reader: --set, -p, scene and study files, metadata)
    ('parse_value 5000 digits', lambda tw: parse_value(HUGE), SceneError, '5000 digits'),
    ('parse_value -5000 digits', lambda tw: parse_value('-' + HUGE), SceneError, '5000 digits'),
    ('parse_value in a list', lambda tw: parse_value(f'[1, {HUGE}]'), SceneError, '5000 digits'),
    ('parse_value 4300 digits', lambda tw: parse_value('9' * 4300), None, ''),
    ('scene key 4300 digits', lambda tw: dea_twin.load_scene(None,
                                                             taxels=parse_value('9' * 4300)),
     SceneError, 'an integer of 4300 digits'),
]


@pytest.mark.parametrize('name, call, error, words', API, ids=[c[0] for c in API])
def test_api_case(name, call, error, words):
    tw = fresh()
    before = tw.state
    if error is None:
        bounded(lambda: call(tw))
        return
    with pytest.raises(error) as info:
        bounded(lambda: call(tw))
    message = str(info.value)
    assert words in message, message
    assert '\n' not in message and len(message) < 1500
    if name.startswith(('update', 'solve', 'simulate', 'modes')):
        assert tw.state is before


# ---------------------------------------------------------------- YAML on every path
def test_a_5000_digit_integer_is_one_scene_error_on_every_reader(tmp_path):
    # int() past 4300 digits raised ValueError: 12 tracebacks, one cause, one fix.
    scene = tmp_path / 'scene.yaml'
    scene.write_text(f'dea_twin:\n  ros__parameters:\n    taxels: {HUGE}\n')
    with pytest.raises(SceneError, match=f"scene file '{scene}': an integer of 5000 digits "
                                         'at line 3 is longer than 4300 digits'):
        dea_twin.load_scene(scene)
    study = tmp_path / 'study.yaml'
    study.write_text(f'scene: {SCENE}\nsamples: {HUGE}\n')
    with pytest.raises(DeaTwinError, match='5000 digits'):
        from dea_twin.study import load_study
        load_study(str(study))
    with pytest.raises(SceneError, match='5000 digits'):
        read_yaml(study, 'study file')
    with pytest.raises(SceneError, match='5000 digits'):
        split_ros_args(['--ros-args', '-p', f'taxels:={HUGE}'])
    with pytest.raises(SceneError, match='5000 digits'):
        with node_arguments(['twin', '--ros-args', '--params-file', str(scene)]):
            pass
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'metadata.yaml').write_text(f'rosbag2_bagfile_information:\n  version: {HUGE}\n')
    from dea_twin.recording.metadata import read_metadata_yaml
    with pytest.raises(DeaTwinError, match='5000 digits'):
        read_metadata_yaml(bag)


def test_base_60_is_text_as_rcl_reads_it():
    # YAML 1.1 read '1:40' as 100 (and '1:30.5' as 90.5) silently.
    assert parse_value('1:40') == '1:40' and parse_value('-1:30.5') == '-1:30.5'
    assert parse_value('0x1F') == 31 and parse_value('017') == 15 and parse_value('1e3') == 1e3
    with pytest.raises(SceneError, match="'max_iterations': value '1:40' is not a number"):
        dea_twin.load_scene(None, max_iterations=parse_value('1:40'))
    with pytest.raises(SceneError, match="value '1:40' is not a number"):
        Scene_from_ros = split_ros_args(['--ros-args', '-p', 'max_iterations:=1:40'])
        dea_twin.load_scene(None, **Scene_from_ros.overrides)


RCL_PROBE = textwrap.dedent('''
    import sys, rclpy
    from rclpy.node import Node
    rclpy.init(args=['probe', '--ros-args', '-p', 'a:=1:40', '-p', 'b:=1:30.5', '-p', 'c:=017'])
    node = Node('probe', automatically_declare_parameters_from_overrides=True,
                start_parameter_services=False)
    print(repr(node.get_parameter('a').value), repr(node.get_parameter('b').value),
          repr(node.get_parameter('c').value))
    node.destroy_node()
    rclpy.shutdown()
''')


def test_rcl_reads_base_60_as_text_too():
    """The reference: rcl_yaml_param_parser's reading of a -p value (strtol, strtod)."""
    env = {'ROS_DOMAIN_ID': '62', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
           'FASTRTPS_DEFAULT_PROFILES_FILE': str(ROOT / 'config' / 'fastdds_loopback.xml')}
    r = subprocess.run([sys.executable, '-c', RCL_PROBE], capture_output=True, text=True,
                       timeout=60, env={**os.environ, **env})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["'1:40'", "'1:30.5'", '15']
    assert [parse_value(v) for v in ('1:40', '1:30.5', '017')] == ['1:40', '1:30.5', 15]


# ---------------------------------------------------------------- reconfigure, node checks
BISTABLE = dict(taxels=1, bias_model='bistable', bias_stiffness=1e5, bistable_gap=0.003,
                bias_free_length=0.008, gravity=0.0)


def test_a_count_key_is_not_interpolated_along_a_snap_through():
    # reconfigure walks a change that snaps through along the scenes between the two;
    # max_iterations 100 -> 57 was walked through 93.875 ("must be a whole number").
    twin = dea_twin.Twin(dea_twin.load_scene(None, **BISTABLE))
    for lc in np.linspace(0.008, 0.018, 6):
        twin.reconfigure(bias_free_length=float(lc))
    assert not twin.snap_throughs
    state = bounded(lambda: twin.reconfigure(bias_free_length=0.02, max_iterations=57))
    assert state.ok and twin.scene.max_iterations == 57
    assert twin.snap_throughs and twin.snap_throughs[-1].jump > 3e-3      # it did snap through


def test_the_node_s_start_up_checks_are_one_pure_function():
    # Used by the node at start-up and by its live parameter callback: a live change
    # to all masses 0 under 'inertial', or use_sim_time with publish_clock, was taken.
    scene = dea_twin.load_scene(None, dynamics='inertial')
    check_node_scene(scene, use_sim_time=False)
    with pytest.raises(SceneError, match='needs every lumped mass > 0'):
        check_node_scene(scene.replace(de_mass=0.0, silicone_mass=0.0, spacer_mass=0.0), False)
    with pytest.raises(SceneError, match='publish_clock and use_sim_time'):
        check_node_scene(scene.replace(publish_clock=True), True)
    with pytest.raises(SceneError, match='time_step / real_time_factor'):
        check_node_scene(scene.replace(time_step=100.0, real_time_factor=1e-6), False)
    check_node_scene(scene.replace(publish_clock=True), False)
    massless = scene.replace(dynamics='quasi_static', de_mass=0.0, silicone_mass=0.0,
                             spacer_mass=0.0)
    check_node_scene(massless, False)
    with pytest.raises(SceneError, match='needs every lumped mass > 0'):
        check_node_scene(massless.replace(dynamics='auto'), False)    # R = 0: inertial
    check_node_scene(massless.replace(dynamics='auto', electrode_resistance=1e6), False)
    with pytest.raises(SceneError, match="'dynamics_rtol': value 1e-12"):
        scene.replace(dynamics_rtol=1e-12)       # each node step took ~15 s


# ---------------------------------------------------------------- the command line
CLI = [
    (['modes', SCENE, '--count', '0'], 'whole number >= 1'),
    (['modes', SCENE, '--count', '-1'], 'whole number >= 1'),
    (['modes', SCENE, '--set', 'de_mass=0', '--set', 'silicone_mass=0', '--set',
      'spacer_mass=0'], 'modes need a lumped mass > 0'),
    (['bode', SCENE, '--taxel', '2', '--check', '0'], '--check 0.0 Hz'),
    (['bode', SCENE, '--taxel', '2', '--check', 'nan'], '--check nan Hz'),
    (['bode', SCENE, '--taxel', '2', '--check', 'inf'], '--check inf Hz'),
    (['bode', SCENE, '--taxel', '2', '--check', '1e9'], 'must be in (0, 2000] Hz'),
    (['bode', SCENE, '--taxel', '2', '--check', ','.join(['10'] * 9)], 'at most 8'),
    (['bode', SCENE, '--taxel', '2', '--fmax', 'inf'], 'finite'),
    (['bode', SCENE, '--taxel', '2', '--fmin', 'nan'], 'need 0 < fmin < fmax'),
    (['bode', SCENE, '--taxel', '0'], 'taxels 1..3'),
    (['bode', SCENE, '--taxel', '2', '--bias', '0,nan,0', '--check', ''], 'not finite'),
    (['bode', SCENE, '--taxel', '2', '--set', 'dynamics=inertial', '--set', 'de_mass=0',
      '--set', 'silicone_mass=0', '--set', 'spacer_mass=0', '--check', ''],
     'needs every lumped mass > 0'),
    (['simulate', SCENE, '--voltage', '0,3000,0', '--duration', '0.01', '--samples',
      '10000000'], '--samples: 10000000 output times'),
    (['simulate', SCENE, '--voltage', '0,3000,0', '--duration', '0.01', '--rtol', '1e-16'],
     'rtol=1e-16'),
    (['simulate', SCENE, '--voltage', '0,3000,0', '--duration', '0.01', '--rtol', 'nan'],
     'rtol=nan'),
    (['simulate', SCENE, '--voltage', '0,3000,0', '--duration', 'inf'], '--duration inf'),
    (['simulate', SCENE, '--voltage', '0,3000,0', '--duration', '0.01', '--samples', '1'],
     '--samples 1'),
    (['simulate', SCENE, '--voltage', '0,,0', '--duration', '0.01'], 'comma-separated'),
    (['solve', SCENE, '--set', 'taxels=1:40'], "'1:40' is not a number"),
    (['solve', SCENE, '--set', f'taxels={HUGE}'], 'longer than 4300 digits'),
    (['solve', SCENE, '--voltage', '0,1e400,0'], 'not finite'),
    (['trace', SCENE, 'voltage:0', '0', '1'], 'taxel 0'),
    (['trace', SCENE, 'bias_stiffness', 'nan', '1'], 'two different numbers'),
    (['trace', SCENE, 'bias_stiffness', '1e4', '2e4', '--step', 'nan'], '--step nan'),
    (['trace', SCENE, 'bias_stiffness', '1e4', '2e4', '--max-points', '0'], '--max-points 0'),
]


@pytest.mark.parametrize('argv, words', CLI, ids=[' '.join(a[:1] + a[2:])[:60] for a, _ in CLI])
def test_cli_case(capsys, tmp_path, argv, words):
    out = [] if argv[0] in ('solve', 'modes') else ['-o', str(tmp_path / 'o')]
    code, err, seconds = cli(capsys, argv + out)
    assert_one_line(code, err, seconds, [words])
    if out:     # refused before any output
        assert not any((tmp_path / 'o').glob('*.csv')), list((tmp_path / 'o').iterdir())


def test_numeric_warnings_add_no_line(capsys, tmp_path):
    # A gain of 0 (bias 0 V) and a range to 1e300 Hz: matplotlib's UserWarning and
    # numpy's overflow RuntimeWarning were printed on stderr.
    for extra in (['--bias', '0,0,0'], ['--fmin', '1e-300', '--fmax', '1e300']):
        code, err, _ = cli(capsys, ['bode', SCENE, '--taxel', '2', '--check', '',
                                    '-o', str(tmp_path / 'b'), *extra])
        assert code == 0 and err == '', err


def test_cli_cases_that_could_take_memory_are_bounded():
    t0 = time.monotonic()
    r = _run(f'{PY} simulate {SCENE} --voltage 0,3000,0 --duration 1 --samples 1000000000 '
             f'-o /tmp/dea_twin_hostile_api_never', limit=_limit_memory)
    assert r.returncode == 2 and 'Traceback' not in r.stderr, r.stderr
    assert r.stderr.splitlines()[0].startswith('dea-twin simulate: error: --samples: '
                                               '1000000000 output times')
    assert len(r.stderr.splitlines()) == 1
    assert not Path('/tmp/dea_twin_hostile_api_never').exists()
    assert time.monotonic() - t0 < 60


NODE_PROBE = textwrap.dedent('''
    import rclpy
    from rclpy.parameter import Parameter
    from dea_twin.ros.twin_node import TwinNode
    rclpy.init(args=['twin', '--ros-args', '-p', 'dynamics:=inertial', '-p',
                     'publish_clock:=true'])
    node = TwinNode()
    masses = [Parameter(k, value=0.0) for k in ('de_mass', 'silicone_mass', 'spacer_mass')]
    for params in (masses, [Parameter('use_sim_time', value=True)],
                   [Parameter('dynamics_rtol', value=1e-12)],
                   [Parameter('max_iterations', value=57)]):
        r = node.set_parameters_atomically(params)
        print(int(r.successful), ' '.join(r.reason.split())[:120])
    print(node.get_parameter('de_mass').value, node.get_parameter('use_sim_time').value)
    node.destroy_node()
    rclpy.shutdown()
''')


def test_the_live_node_refuses_what_its_start_up_refuses():
    env = {'ROS_DOMAIN_ID': '62', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
           'FASTRTPS_DEFAULT_PROFILES_FILE': str(ROOT / 'config' / 'fastdds_loopback.xml'),
           'AMENT_PREFIX_PATH': str(ROOT / '.venv')}
    r = subprocess.run([sys.executable, '-c', NODE_PROBE], capture_output=True, text=True,
                       timeout=120, env={**os.environ, **env}, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.splitlines()
    assert lines[0].startswith('0 ') and 'needs every lumped mass > 0' in lines[0], lines
    assert lines[1].startswith('0 ') and 'publish_clock and use_sim_time' in lines[1], lines
    assert lines[2].startswith('0 ') and 'dynamics_rtol' in lines[2], lines
    assert lines[3] == '1 ', lines
    de_mass, use_sim_time = lines[4].split()
    assert float(de_mass) > 0 and use_sim_time == 'False', lines   # neither change taken


@pytest.mark.parametrize('kwargs, needle', [
    (dict(spec=3), 'must be text'),
    (dict(start='0'), 'two different numbers'),
    (dict(stop=float('nan')), 'two different numbers'),
    (dict(start=True), 'two different numbers'),
    (dict(step=0.0), 'step'),
    (dict(step=float('nan')), 'step'),
    (dict(max_points=0), 'max_points'),
    (dict(max_points=True), 'max_points'),
    (dict(base_activation='x'), 'base_activation'),
    (dict(base_activation=[0, 0]), 'base_activation'),
])
def test_trace_arguments_are_checked_before_any_solve(kwargs, needle):
    from dea_twin.model.continuation import trace
    from dea_twin.model.scene import Scene
    args = dict(spec='voltage:1', start=0.0, stop=1000.0)
    args.update({k: v for k, v in kwargs.items() if k in args})
    extra = {k: v for k, v in kwargs.items() if k not in args}
    with pytest.raises(SceneError, match=needle):
        trace(Scene.from_params(), args['spec'], args['start'], args['stop'], **extra)


def test_an_output_that_is_not_a_regular_file_is_refused_and_left(tmp_path):
    import os
    import subprocess
    import sys
    fifo = tmp_path / 'out.csv'
    os.mkfifo(fifo)
    data = tmp_path / 'd.csv'
    data.write_text('voltage_1,voltage_2,voltage_3,stroke_1,stroke_2,stroke_3\n'
                    + '0,0,0,0,0,0\n1000,0,0,1e-7,0,0\n2000,0,0,4e-7,0,0\n')
    out = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'fit', SCENE,
                          str(data), '--free', 'de_stiffness', '--sigma', 'stroke=1e-7', '-o',
                          str(fifo), '--report', str(tmp_path / 'r.json')],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and 'not a regular file' in out.stderr, out.stderr
    assert os.path.exists(fifo) and not os.path.isfile(fifo)


def test_a_live_reconfigure_of_a_twin_in_time_keeps_no_old_system():
    """Issue 18: each live change of a twin that had stepped kept its old System (and the
    DynamicSystem built for it) for good. Weak references show every old one collected."""
    import gc
    import weakref
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE, **DYNAMIC))
    old = []
    for k in range(12):
        twin.advance(1e-3, voltage=[0.0, 1000.0 + 100 * k, 0.0])
        old.append(weakref.ref(twin.system))
        twin.reconfigure(bias_stiffness=1e7 * (1 + 0.01 * (k + 1)))
    twin.advance(1e-3, voltage=[0.0, 1000.0, 0.0])
    gc.collect()
    alive = [r for r in old if r() is not None]
    assert not alive, f'{len(alive)} of {len(old)} old systems still alive'
