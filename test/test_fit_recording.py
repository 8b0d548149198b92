"""Calibration from a recording of the twin's topics (dea_twin/calibration/bag.py).

Oracles: recordings written here with the project's MCAP writer and ``rosbags``' CDR
serializer (not the node's code path), holding what a node publishes: the commands at
their log times and the stamped outputs of a twin at *other* parameter values than the
fit starts from, made with Twin.advance / Twin.update; the fit must give those values
back. The end-to-end path (a lockstep node recorded by `dea-twin record`) is
test/ros/test_fit_bag_ros.py.
"""

import os

import numpy as np
import pytest

import dea_twin
from dea_twin.calibration import DataError, fit, is_recording, read_recording
from helpers import Recording

rosbags = pytest.importorskip('rosbags.typesys', reason='rosbags is not installed')
TS = rosbags.get_typestore(rosbags.Stores.ROS2_JAZZY)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STATIC = os.path.join(ROOT, 'config', 'three_taxel.yaml')
DYNAMIC = os.path.join(ROOT, 'config', 'three_taxel_dynamic.yaml')
F64 = 'std_msgs/msg/Float64MultiArray'
JS = 'sensor_msgs/msg/JointState'


def _f64(values) -> bytes:
    M = TS.types
    layout = M['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    return bytes(TS.serialize_cdr(M[F64](layout=layout, data=np.asarray(values, float)), F64))


def _joint(values, stamp_ns: int) -> bytes:
    M = TS.types
    stamp = M['builtin_interfaces/msg/Time'](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    header = M['std_msgs/msg/Header'](stamp=stamp, frame_id='dea_array')
    msg = M[JS](header=header, name=[f'taxel_{i + 1}' for i in range(len(values))],
                position=np.asarray(values, float), velocity=np.array([], float),
                effort=np.array([], float))
    return bytes(TS.serialize_cdr(msg, JS))


def _states(bag: Recording, state, stamp_ns: int, log_ns: int, ns='/dea_twin') -> None:
    bag.write(f'{ns}/strokes_stamped', JS, _joint(state.stroke, stamp_ns), log_ns)
    bag.write(f'{ns}/capacitance_stamped', JS, _joint(state.capacitance, stamp_ns), log_ns)


def _lockstep_bag(tmp_path, truth, commands, *, epoch=0, drop=None, name='lock.mcap',
                  with_start=False):
    """A lockstep twin at ``truth``: each command message, then its step's state (and
    first the start's state at t = 0, as a node publishes it, with ``with_start``)."""
    twin = dea_twin.Twin(truth)
    bag, dt = Recording(tmp_path / name), float(truth.time_step)
    log = 10**12
    if with_start:
        _states(bag, twin.state, epoch, log - 10**6)
    for k, c in enumerate(commands):
        log += 3_000_000
        bag.write('/dea_twin/voltage', F64, _f64(c), log)
        state = twin.advance(dt, voltage=c)
        if drop is None or k != drop:
            _states(bag, state, epoch + int(round((k + 1) * dt * 1e9)), log + 400_000)
    return bag.close()


STEP = [3500.0, 0.0, 1000.0]


@pytest.fixture(scope='module')
def dynamic():
    return dea_twin.load_scene(DYNAMIC, dynamics_rtol=1e-7)


@pytest.fixture(scope='module')
def lockstep(dynamic):
    return dynamic.replace(lockstep=True)


@pytest.mark.parametrize('with_start', [False, True], ids=['steps', 'start_and_steps'])
def test_a_lockstep_recording_gives_the_device_back(tmp_path, lockstep, with_start):
    dynamic = lockstep
    truth = dynamic.replace(mass_damping=55.0, de_damping=0.22)
    commands = [STEP] * 60 + [[0.0, 2500.0, 0.0]] * 40
    path = _lockstep_bag(tmp_path, truth, commands, epoch=1_700_000_000_123_456_789,
                         with_start=with_start)
    assert is_recording(path)
    data = read_recording(path, dynamic, outputs=['stroke'])
    assert data.rows == len(commands) + with_start
    assert data.t[0] == pytest.approx(0.0 if with_start else 1e-3, abs=1e-12)
    # a row holds the command acting on the next step; without the start's row, the
    # first step's command is held from t = 0
    if with_start:
        assert data.initial is None and np.array_equal(data.commands[:-1], np.array(commands))
    else:
        assert np.array_equal(data.initial, commands[0])
        assert np.array_equal(data.commands[:-1], np.array(commands[1:]))
    r = fit(dynamic, data, 'mass_damping,de_damping', {'stroke': 1e-9})
    assert r.identifiable, r.warnings
    for name, value in (('mass_damping', 55.0), ('de_damping', 0.22)):
        assert abs(r.estimates[name] - value) <= max(3 * r.std_errors[name], 1e-4 * value), \
            r.estimates


def test_a_real_time_recording_times_commands_by_arrival(tmp_path, dynamic):
    """Steps in batches, a command logged between two batches acts on the next batch's
    first step: the rows' commands say so, and the fit still finds the device."""
    truth = dynamic.replace(de_damping=0.3)
    twin = dea_twin.Twin(truth)
    bag, dt = Recording(tmp_path / 'rt.mcap'), 1e-3
    epoch, log, held, k = 1_700_000_000 * 10**9, 2 * 10**15, [0.0] * 3, 0
    switches = {7: STEP, 45: [0.0, 3000.0, 0.0]}
    acting = []
    for batch in range(30):
        if k in switches:
            held = switches[k]
            bag.write('/ns/twin/voltage', F64, _f64(held), log + 100)
        for _ in range(3):                                  # a batch of 3 steps
            k += 1
            acting.append(held)
            _states(bag, twin.advance(dt, voltage=held), epoch + k * 10**6, log + 1000 * k,
                    ns='/ns/twin')
        log += 3 * 10**6
    path = bag.close()
    data = read_recording(path, dynamic, outputs=['stroke'])
    assert data.rows == 90
    assert np.array_equal(data.initial, acting[0])
    assert np.array_equal(data.commands[:-1], np.array(acting[1:]))
    r = fit(dynamic, data, 'de_damping', {'stroke': 1e-9})
    assert abs(r.estimates['de_damping'] - 0.3) <= max(3 * r.std_errors['de_damping'], 3e-5)


def test_a_static_recording_gives_steady_state_rows(tmp_path):
    base = dea_twin.load_scene(STATIC, bias_stiffness=2e4)
    truth = base.replace(de_stiffness=[15000.0, 21000.0, 18000.0])
    twin = dea_twin.Twin(truth)
    bag = Recording(tmp_path / 'static.mcap')
    log = 10**15
    levels = [np.eye(3)[i] * v for v in np.linspace(500, 4000, 6) for i in range(3)]
    for c in levels:
        log += 10**8
        bag.write('/dea_twin/voltage', F64, _f64(c), log)
        state = twin.update(voltage=c)
        for j in range(3):                    # the heartbeat re-sends the state
            _states(bag, state, log + 10**6 * (j + 1), log + 10**6 * (j + 1))
    bag.write('/dea_twin/voltage', F64, _f64([100.0, 0, 0]), log + 10**8)   # no state after it
    bag.close()
    data = read_recording(tmp_path / 'static.mcap', base)
    assert data.t is None and data.rows == len(levels)
    r = fit(base, data, 'de_stiffness:per_taxel', {'stroke': 1e-8, 'capacitance': 1e-15})
    for i, k in enumerate([15000.0, 21000.0, 18000.0]):
        assert abs(r.estimates[f'de_stiffness_{i + 1}'] - k) <= 1e-5 * k, r.estimates


@pytest.mark.parametrize('case, needle', [
    ('missing', 'no such bag'),
    ('no_commands', 'no command recorded'),
    ('both_kinds', 'both voltage and activation'),
    ('wrong_taxels', 'has 2 values, the scene 3'),
    ('dropped_step', 'misses steps'),
    ('not_finite', 'is not finite'),
    ('bad_cdr', 'is not a valid std_msgs/msg/Float64MultiArray'),
    ('repeated_stamp', 'repeats'),
])
def test_hostile_recordings_give_one_clear_error(tmp_path, lockstep, case, needle):
    dynamic = lockstep
    commands = [STEP] * 5
    if case == 'missing':
        path = str(tmp_path / 'nothing.mcap')
    elif case == 'dropped_step':
        path = _lockstep_bag(tmp_path, dynamic, commands, drop=2)
    else:
        bag = Recording(tmp_path / 'h.mcap')
        twin = dea_twin.Twin(dynamic)
        for k, c in enumerate(commands):
            log = 10**12 + k * 10**6
            if case == 'both_kinds' and k == 3:
                bag.write('/dea_twin/activation', F64, _f64([0, 1.0, 0]), log)
            elif case == 'bad_cdr' and k == 1:
                bag.write('/dea_twin/voltage', F64, b'\x00\x01\x00\x00\xff\xff\xff\x7f', log)
            elif case != 'no_commands':
                bag.write('/dea_twin/voltage', F64,
                          _f64(c[:2] if case == 'wrong_taxels' else c), log)
            state = twin.advance(1e-3, voltage=c)
            stamp = (k if case == 'repeated_stamp' and k == 4 else k + 1) * 10**6
            values = state.stroke.copy()
            if case == 'not_finite' and k == 2:
                values[1] = np.nan
            bag.write('/dea_twin/strokes_stamped', JS, _joint(values, stamp), log + 1000)
        path = bag.close()
    with pytest.raises(DataError) as e:
        read_recording(path, dynamic)
    assert needle in str(e.value) and '\n' not in str(e.value), str(e.value)


def test_the_cli_fits_a_recording(tmp_path, lockstep, capsys):
    dynamic = lockstep
    from dea_twin.cli import main
    truth = dynamic.replace(de_damping=0.21)
    path = _lockstep_bag(tmp_path, truth, [STEP] * 80)
    scene = tmp_path / 'scene.yaml'
    from dea_twin.calibration.scene_file import scene_yaml
    scene.write_text(scene_yaml(dynamic, 'the fit starts here'))
    code = main(['fit', str(scene), path, '--free', 'de_damping', '--sigma', 'stroke=1e-9',
                 '-o', str(tmp_path / 'fitted.yaml'), '--report', str(tmp_path / 'r.json')])
    out = capsys.readouterr()
    assert code == 0, out.err
    fitted = dea_twin.load_scene(str(tmp_path / 'fitted.yaml'))
    assert fitted.de_damping[0] == pytest.approx(0.21, rel=1e-4)
