"""dea-twin urdf: the robot_description of a scene for ros2_control's topic bridge."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml
from helpers import assert_allclose

import dea_twin
from dea_twin.cli import main

SCENE = 'config/three_taxel.yaml'
# Non-nominal values: four taxels, a softer bias spring, a lower max_voltage.
OVERRIDES = {'taxels': 4, 'bias_stiffness': 5.0e5, 'max_voltage': 4800.0,
             'spacer_radius': 0.003}


@pytest.fixture
def scene_file(tmp_path):
    params = yaml.safe_load(open(SCENE))['dea_twin']['ros__parameters']
    params.update(OVERRIDES)
    path = tmp_path / 'four.yaml'
    path.write_text(yaml.safe_dump({'dea_twin': {'ros__parameters': params}}))
    return path


def urdf(capsys, *argv) -> tuple[int, str, str]:
    code = main(['urdf', *argv])
    out, err = capsys.readouterr()
    return code, out, err


def swept_strokes(scene) -> np.ndarray:
    """Strokes of every taxel alone and all taxels at full activation and at max_voltage,
    each solved from the reference with Twin.update (M, N), plus the reference's zeros."""
    twin = dea_twin.Twin(scene)
    n = scene.n
    out = [np.zeros(n)]
    for kind, level in (('activation', 1.0), ('voltage', scene.max_voltage)):
        for pattern in [np.ones(n), *np.eye(n)]:
            twin.state = twin.reference
            state = twin.update(**{kind: level * pattern})
            assert state.ok
            out.append(state.stroke)
    return np.array(out)


def test_joints_and_limits_follow_the_scene(capsys, scene_file, tmp_path):
    out_file = tmp_path / 'dea.urdf'
    code, out, err = urdf(capsys, str(scene_file), '-o', str(out_file), '--node', '/left/dea_twin')
    assert code == 0 and out == '' and err == ''
    robot = ET.parse(out_file).getroot()
    assert robot.tag == 'robot'
    scene = dea_twin.load_scene(scene_file)
    reference = dea_twin.Twin(scene).reference
    swept = swept_strokes(scene)
    lo, hi = swept.min(axis=0), swept.max(axis=0)
    assert np.all(hi - lo > 1e-7)            # the sweep moves every taxel

    joints = robot.findall('joint')
    assert [j.get('name') for j in joints] == ['taxel_1', 'taxel_2', 'taxel_3', 'taxel_4']
    links = {link.get('name') for link in robot.findall('link')}
    assert links == {'dea_array', 'spacer_1', 'spacer_2', 'spacer_3', 'spacer_4'}
    for i, j in enumerate(joints):
        assert j.get('type') == 'prismatic'
        assert j.find('parent').get('link') == 'dea_array'
        assert j.find('child').get('link') == f'spacer_{i + 1}'
        assert [float(x) for x in j.find('axis').get('xyz').split()] == [0.0, 0.0, 1.0]
        x, y, z = (float(v) for v in j.find('origin').get('xyz').split())
        assert_allclose([x, y, z], [reference.G[i, 0], 0.0, reference.G[i, 1]], atol=1e-15)
        limit = j.find('limit')
        lower, upper = float(limit.get('lower')), float(limit.get('upper'))
        assert float(limit.get('effort')) == 4800.0          # max_voltage of the scene
        assert float(limit.get('velocity')) > 0
        # every swept stroke inside, with a margin of a quarter span on each side
        assert lower < lo[i] <= 0.0 <= hi[i] < upper
        assert_allclose(upper - lower, 1.5 * (hi[i] - lo[i]), rtol=1e-6)
        box = link_box(robot, f'spacer_{i + 1}')
        assert_allclose(box, [0.006] * 3, rtol=1e-12)

    control = robot.find('ros2_control')
    hardware = control.find('hardware')
    assert hardware.find('plugin').text == 'topic_based_ros2_control/TopicBasedSystem'
    params = {p.get('name'): p.text for p in hardware.findall('param')}
    assert params['joint_commands_topic'] == '/left/dea_twin/taxel_commands'
    assert params['joint_states_topic'] == '/left/dea_twin/joint_states'
    assert float(params['trigger_joint_command_threshold']) < 0   # the bridge sends every cycle
    assert [j.get('name') for j in control.findall('joint')] == [j.get('name') for j in joints]
    for j in control.findall('joint'):
        (command,) = j.findall('command_interface')
        assert command.get('name') == 'effort'                       # command_interface voltage
        bounds = {p.get('name'): float(p.text) for p in command.findall('param')}
        assert bounds == {'min': 0.0, 'max': 4800.0}
        assert [s.get('name') for s in j.findall('state_interface')] == ['position', 'velocity',
                                                                       'effort']


def link_box(robot, name: str) -> list[float]:
    link = next(link for link in robot.findall('link') if link.get('name') == name)
    return [float(v) for v in link.find('visual/geometry/box').get('size').split()]


def test_activation_interface_and_stdout(capsys, scene_file):
    code, out, _ = urdf(capsys, str(scene_file), '--set', 'command_interface=activation')
    assert code == 0
    robot = ET.fromstring(out)
    for j in robot.find('ros2_control').findall('joint'):
        (command,) = j.findall('command_interface')
        assert command.get('name') == 'position'
        assert {p.get('name'): float(p.text) for p in command.findall('param')} == {'min': 0.0,
                                                                                   'max': 1.0}
    params = {p.get('name'): p.text for p in robot.find('ros2_control/hardware').findall('param')}
    assert params['joint_commands_topic'] == '/dea_twin/taxel_commands'
    assert params['joint_states_topic'] == '/dea_twin/joint_states'
    # --measured: the bridge reads the sensors (MODEL.md 12), the commands unchanged
    code, out, _ = urdf(capsys, str(scene_file), '--measured', '--node', '/left/dea_twin')
    assert code == 0
    robot = ET.fromstring(out)
    params = {p.get('name'): p.text for p in robot.find('ros2_control/hardware').findall('param')}
    assert params['joint_states_topic'] == '/left/dea_twin/measured/joint_states'
    assert params['joint_commands_topic'] == '/left/dea_twin/taxel_commands'


def test_topics_are_the_nodes():
    pytest.importorskip('rclpy', reason='rclpy (ros-jazzy-rclpy) is not installed')
    from dea_twin.cli.urdf import COMMANDS_TOPIC, STATES_TOPIC
    from dea_twin.ros.topics import TOPIC_BY_NAME
    assert TOPIC_BY_NAME['~/taxel_commands'].resolve('/a/b') == f'/a/b/{COMMANDS_TOPIC}'
    assert TOPIC_BY_NAME['~/joint_states'].resolve('/a/b') == f'/a/b/{STATES_TOPIC}'
    assert TOPIC_BY_NAME['~/joint_states'].direction == 'out'
    from dea_twin.cli.urdf import MEASURED_STATES_TOPIC
    assert TOPIC_BY_NAME['~/measured/joint_states'].resolve('/a/b') == f'/a/b/{MEASURED_STATES_TOPIC}'


@pytest.mark.parametrize('case', ['missing', 'bad_value', 'bad_node', 'bad_output'])
def test_bad_input_is_one_line_exit_2(capsys, tmp_path, case):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('dea_twin:\n  ros__parameters:\n    taxels: 0\n')
    argv = {'missing': [str(tmp_path / 'nope.yaml')],
            'bad_value': [str(bad)],
            'bad_node': [SCENE, '--node', 'left/dea twin'],
            'bad_output': [SCENE, '-o', str(tmp_path / 'no' / 'such' / 'dir.urdf')]}[case]
    code, out, err = urdf(capsys, *argv)
    assert code == 2 and out == ''
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('dea-twin urdf: error: '), err
    assert {'missing': 'nope.yaml', 'bad_value': 'taxels', 'bad_node': '--node',
            'bad_output': 'cannot write'}[case] in lines[0]
    assert not (tmp_path / 'no').exists()


def test_a_sweep_that_does_not_solve_gives_the_stated_bound(capsys, scene_file):
    """Two Newton iterations per solve: the reference (its cold start has a budget of its
    own) solves, the swept states do not, and the limits are +-bias_free_length."""
    code, out, _ = urdf(capsys, str(scene_file), '--set', 'max_iterations=2',
                        '--set', 'bias_free_length=0.018')
    assert code == 0
    robot = ET.fromstring(out)
    for j in robot.findall('joint'):
        limit = j.find('limit')
        assert (float(limit.get('lower')), float(limit.get('upper'))) == (-0.018, 0.018)
    assert 'did not solve' in out


def test_dynamic_scene_limits_hold_a_full_step(capsys):
    """Issue 19: a 5000 V step on taxel 1 of the twin in time overshoots the static sweep
    on taxels 2 and 3; the dynamic scene's URDF limits hold it (a fine Twin.simulate of
    the step on and off, not the grid urdf uses) and the static limits do not."""
    path = 'config/three_taxel_dynamic.yaml'
    code, out, err = urdf(capsys, path)
    assert code == 0 and err == '', err
    joints = ET.fromstring(out).findall('joint')
    lower = np.array([float(j.find('limit').get('lower')) for j in joints])
    upper = np.array([float(j.find('limit').get('upper')) for j in joints])
    assert 'dynamic envelope' in out
    scene = dea_twin.load_scene(path)
    step = np.array([scene.max_voltage, 0.0, 0.0])
    t = np.arange(1, 6001) * 5e-5                   # 0.3 s at 50 us
    on = dea_twin.Twin(scene).simulate(t, voltage=step)
    twin = dea_twin.Twin(scene)
    twin.update(voltage=step)
    off = twin.simulate(t, voltage=np.zeros(3))
    assert on.ok and off.ok
    strokes = np.vstack([on.stroke, off.stroke])
    assert np.all(strokes.min(axis=0) >= lower) and np.all(strokes.max(axis=0) <= upper)
    # the static sweep's limits (the quarter-span margin) do not hold the step's overshoot
    swept = swept_strokes(scene)
    lo, hi = swept.min(axis=0), swept.max(axis=0)
    pad = 0.25 * (hi - lo)
    assert np.any(strokes.min(axis=0) < lo - pad) or np.any(strokes.max(axis=0) > hi + pad)
