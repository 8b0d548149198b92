"""Issue 22 over real loopback DDS: the measured topics (MODEL.md 12) at the sensor rate
and within the noise's bounds of the exact ones, a fault injected by a parameter set at a
simulated time shown per taxel in /diagnostics after that time and not before, the
``faults`` parameter's refusals, and the faults in the bag.

Oracles: the exact outputs the same node publishes at the same stamps (the measured
minus the exact is the noise: its mean and standard deviation against the scene's
sigma within 5-sigma sampling bounds), the sample times k / sensor_rate, the injection
time the test chose, and the bag read back with rosbags.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np
import yaml
from conftest import ROOT, diag_values
from test_node import _call

from dea_twin.ros.topics import COMMAND_QOS, STATE_QOS

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

DYNAMIC = ROOT / 'config' / 'three_taxel_dynamic.yaml'
# Every state kept: the twin publishes bursts of steps (a batch) at once.
EVERY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
SENSOR_RATE = 100.0              # [Hz] of simulated time; time_step 1 ms: every 10th step
C_NOISE, C_BIAS, S_NOISE = 3.0e-14, 8.0e-14, 2.0e-7     # [F], [F], [m]


def stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _scene(tmp_path: pathlib.Path, name: str, **extra) -> pathlib.Path:
    """config/three_taxel_dynamic.yaml with ``extra``, the twin as the clock source (its
    stamps are simulated time from 0) at half real time."""
    params = yaml.safe_load(DYNAMIC.read_text())['dea_twin']['ros__parameters']
    params.update(publish_clock=True, real_time_factor=0.5, **extra)
    path = tmp_path / f'{name}.yaml'
    path.write_text(yaml.safe_dump({'dea_twin': {'ros__parameters': params}}))
    return path


def _set(probe, client, *params: Parameter):
    return _call(probe, client, SetParameters.Request(
        parameters=[p.to_parameter_msg() for p in params])).results[0]


def _get_faults(probe, client):
    value = _call(probe, client, GetParameters.Request(names=['faults'])).values[0]
    return value.type, list(value.string_array_value)


def _taxels(msg) -> dict[int, DiagnosticStatus]:
    """{taxel: its DiagnosticStatus} of one DiagnosticArray (the twin's status first)."""
    out = {}
    for s in msg.status[1:]:
        assert s.hardware_id.startswith('taxel '), s.hardware_id
        out[int(s.hardware_id.split()[1])] = s
    return out


def test_measured_topics_carry_the_noise_at_the_sensor_rate(procs, probe, tmp_path):
    scene = _scene(tmp_path, 'noisy', sensor_rate=SENSOR_RATE, capacitance_noise=C_NOISE,
                   capacitance_bias=C_BIAS, stroke_noise=S_NOISE, noise_seed=11)
    procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(scene)])
    voltage = probe.pub(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    exact_s = probe.sub(JointState, '/dea_twin/strokes_stamped', EVERY)
    exact_c = probe.sub(JointState, '/dea_twin/capacitance_stamped', EVERY)
    meas_s = probe.sub(JointState, '/dea_twin/measured/joint_states', EVERY)
    meas_c = probe.sub(JointState, '/dea_twin/measured/capacitance_stamped', EVERY)
    plain_s = probe.sub(Float64MultiArray, '/dea_twin/measured/strokes', EVERY)
    plain_c = probe.sub(Float64MultiArray, '/dea_twin/measured/capacitance', EVERY)
    probe.wait_for(lambda: voltage.get_subscription_count() and meas_s and meas_c
                   and plain_s and plain_c and exact_s, timeout=120, what='the twin in time')
    voltage.publish(Float64MultiArray(data=[4000.0, 0.0, 2500.0]))   # so the strokes move
    probe.wait_for(lambda: len(meas_s) >= 160 and len(meas_c) >= 160, timeout=60,
                   what='160 measured samples')
    probe.spin_for(0.3)

    # at the sensor rate of simulated time: one sample every 1 / rate, at k / rate
    t = np.array([stamp_ns(m) for m in meas_s])
    assert np.all(np.diff(t) == round(1e9 / SENSOR_RATE)), np.unique(np.diff(t))
    assert np.all(t % round(1e9 / SENSOR_RATE) == 0)
    tc = np.array([stamp_ns(m) for m in meas_c])
    assert np.all(np.diff(tc) == round(1e9 / SENSOR_RATE)) and np.all(tc % np.diff(tc)[0] == 0)
    steps = sorted({stamp_ns(m) for m in exact_s if t[0] <= stamp_ns(m) <= t[-1]})
    assert len(steps) == 10 * (len(t) - 1) + 1        # every exact step, 1 ms apart

    # the measured minus the exact at the same stamp is the sensors' noise (and bias)
    by_stamp_s = {stamp_ns(m): np.array(m.position) for m in exact_s}
    by_stamp_c = {stamp_ns(m): np.array(m.position) for m in exact_c}
    ds = np.array([np.array(m.position) - by_stamp_s[stamp_ns(m)] for m in meas_s
                   if stamp_ns(m) in by_stamp_s])
    dc = np.array([np.array(m.position) - by_stamp_c[stamp_ns(m)] for m in meas_c
                   if stamp_ns(m) in by_stamp_c])
    for d, sigma, bias in ((ds, S_NOISE, 0.0), (dc, C_NOISE, C_BIAS)):
        z = (d.ravel() - bias) / sigma
        m = len(z)
        assert m >= 3 * 150
        assert abs(z.mean()) < 5 / math.sqrt(m), z.mean()
        assert abs(z.std(ddof=1) - 1) < 5 / math.sqrt(2 * m), z.std(ddof=1)
        assert np.all(np.abs(z) < 6)
    # the exact outputs unchanged: the strokes moved (the step), the noise is not in them
    moved = np.array([m.position for m in exact_s])
    assert np.ptp(moved[:, 0]) > 50 * S_NOISE

    # the unstamped forms carry the same samples
    stamped = {tuple(m.position) for m in meas_s}
    assert sum(tuple(m.data) in stamped for m in plain_s) >= len(plain_s) - 3
    stamped = {tuple(m.position) for m in meas_c}
    assert sum(tuple(m.data) in stamped for m in plain_c) >= len(plain_c) - 3
    assert abs(len(plain_s) - len(meas_s)) <= 5


def test_a_fault_set_for_a_simulated_time_shows_from_then_on(procs, probe, tmp_path):
    scene = _scene(tmp_path, 'faulty')
    proc = procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(scene)])
    diag = probe.sub(DiagnosticArray, '/diagnostics', EVERY)
    setp = probe.node.create_client(SetParameters, '/dea_twin/set_parameters')
    getp = probe.node.create_client(GetParameters, '/dea_twin/get_parameters')
    sim = lambda m: float(diag_values(m)['sim_time'])        # noqa: E731
    probe.wait_for(lambda: diag and diag_values(diag[-1]).get('sim_time', '') != '',
                   timeout=120, what='the twin in time')
    probe.spin_for(1.2)
    first = diag[-1]
    assert len(first.status) == 4
    assert {s.name for s in first.status[1:]} == {f'/dea_twin: taxel {i}' for i in (1, 2, 3)}
    assert all(s.level == DiagnosticStatus.OK and s.message == 'OK' for s in first.status[1:])
    events_before = int(diag_values(first)['events'])

    onset = round(sim(first) + 1.5, 3)
    text = f'short:1@{onset!r}'
    res = _set(probe, setp, Parameter('faults', value=[text]))
    assert res.successful, res.reason
    assert _get_faults(probe, getp) == (ParameterType.PARAMETER_STRING_ARRAY, [text])
    probe.wait_for(lambda: sim(diag[-1]) > onset + 0.5, timeout=60, what='past the onset')

    # a bad entry is refused with the entry named; the node steps on with its faults
    bad = _set(probe, setp, Parameter('faults', value=['short:9@1.0']))
    assert not bad.successful and "'short:9@1.0'" in bad.reason and 'taxel 9' in bad.reason
    assert '\n' not in bad.reason
    assert _get_faults(probe, getp) == (ParameterType.PARAMETER_STRING_ARRAY, [text])
    now = sim(diag[-1])
    probe.wait_for(lambda: sim(diag[-1]) > now + 0.3, timeout=30, what='steps after the refusal')
    assert proc.poll() is None

    seen = [(sim(m), _taxels(m), diag_values(m)) for m in diag if m is not first
            and 'sim_time' in diag_values(m)]
    before = [x for x in seen if x[0] < onset]
    after = [x for x in seen if x[0] >= onset]
    assert before and after
    for _, taxels, _ in before:
        assert taxels[1].level == DiagnosticStatus.OK, taxels[1].message
    for _, taxels, values in after:
        assert taxels[1].level == DiagnosticStatus.ERROR
        assert taxels[1].message == f'short (since {onset:.9g} s)'
        assert taxels[1].hardware_id == 'taxel 1'
        assert dict((kv.key, kv.value) for kv in taxels[1].values)['conditions'] == 'short'
        assert taxels[2].level == taxels[3].level == DiagnosticStatus.OK
        assert values['faults'] == text
    # the onset is news: published at once, not at the next 1 Hz tick
    assert after[0][0] - onset < 0.1, after[0][0] - onset
    assert int(after[-1][2]['events']) > events_before


def test_faults_parameter_takes_texts_and_empty_lists_and_refuses_bad_entries(procs, probe,
                                                                              tmp_path):
    procs.twin()
    strokes = probe.sub(Float64MultiArray, '/dea_twin/strokes', STATE_QOS)
    measured = probe.sub(Float64MultiArray, '/dea_twin/measured/capacitance', EVERY)
    diag = probe.sub(DiagnosticArray, '/diagnostics', EVERY)
    setp = probe.node.create_client(SetParameters, '/dea_twin/set_parameters')
    getp = probe.node.create_client(GetParameters, '/dea_twin/get_parameters')
    probe.wait_for(lambda: strokes and diag and measured, timeout=60, what='the twin')
    assert _get_faults(probe, getp) == (ParameterType.PARAMETER_STRING_ARRAY, [])

    res = _set(probe, setp, Parameter('faults', value=['open:2']))
    assert res.successful, res.reason
    assert _get_faults(probe, getp) == (ParameterType.PARAMETER_STRING_ARRAY, ['open:2'])
    probe.wait_for(lambda: _taxels(diag[-1])[2].level == DiagnosticStatus.ERROR, timeout=10,
                   what='taxel 2 open in /diagnostics')
    taxels = _taxels(diag[-1])
    assert taxels[2].message == 'open (from the start)'
    assert taxels[1].level == taxels[3].level == DiagnosticStatus.OK
    assert diag[-1].status[0].name == '/dea_twin: twin'

    # [] as rclpy types it (BYTE_ARRAY) and as `ros2 param set` does (BOOL_ARRAY): cleared
    for empty in (Parameter('faults', value=[]), Parameter('faults', Parameter.Type.BOOL_ARRAY, [])):
        res = _set(probe, setp, Parameter('faults', value=['open:2']))
        assert res.successful
        res = _set(probe, setp, empty)
        assert res.successful, res.reason
        assert _get_faults(probe, getp) == (ParameterType.PARAMETER_STRING_ARRAY, [])
    probe.wait_for(lambda: _taxels(diag[-1])[2].level == DiagnosticStatus.OK, timeout=10,
                   what='taxel 2 OK again')

    for value, named in ((['melt:2'], "'melt:2'"), (['open:4'], 'taxel 4'),
                         (['open:2', 'open:2'], 'named twice'), (['stuck:1@-1'], "'stuck:1@-1'")):
        bad = _set(probe, setp, Parameter('faults', value=value))
        assert not bad.successful and named in bad.reason, bad.reason
        assert "scene key 'faults'" in bad.reason and '\n' not in bad.reason
    bad = _set(probe, setp, Parameter('faults', value=5))
    assert not bad.successful and 'STRING_ARRAY' in bad.reason, bad.reason
    assert _get_faults(probe, getp) == (ParameterType.PARAMETER_STRING_ARRAY, [])
    # one text is a list of one
    res = _set(probe, setp, Parameter('faults', value='sensor_dropout:3'))
    assert res.successful, res.reason
    assert _get_faults(probe, getp) == (ParameterType.PARAMETER_STRING_ARRAY,
                                        ['sensor_dropout:3'])
    probe.wait_for(lambda: _taxels(diag[-1])[3].level == DiagnosticStatus.WARN, timeout=10,
                   what='taxel 3 WARN')
    # the other keys of MODEL.md 12 are live too, each refusal one line
    for name, value, named in (('amplifier_bits', 64, 'amplifier_bits'),
                               ('capacitance_noise', float('nan'), 'capacitance_noise'),
                               ('amplifier_current_limit', 1e-3, 'electrode_resistance'),
                               ('sensor_rate', 5000.0, "static twin's timer range")):
        bad = _set(probe, setp, Parameter(name, value=value))
        assert not bad.successful and named in bad.reason, (name, bad.reason)
        assert '\n' not in bad.reason
    res = _set(probe, setp, Parameter('sensor_rate', value=50.0))
    assert res.successful, res.reason
    # a static twin's measured outputs then go on a 50 Hz timer (the heartbeat is 10 Hz)
    probe.spin_for(0.5)
    k = len(measured)
    probe.spin_for(1.0)
    assert 20 <= len(measured) - k <= 60, len(measured) - k
    n = len(strokes)
    probe.wait_for(lambda: len(strokes) > n + 2, timeout=10, what='the heartbeat goes on')


def test_faults_are_recorded_in_the_bag(procs, probe, tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    procs.twin()
    out = tmp_path / 'bag'
    rec = procs.start('rec', ['-m', 'dea_twin.cli', 'record', '-o', str(out)])
    strokes = probe.sub(Float64MultiArray, '/dea_twin/strokes', STATE_QOS)
    cmd = probe.pub(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    setp = probe.node.create_client(SetParameters, '/dea_twin/set_parameters')
    probe.wait_for(lambda: cmd.get_subscription_count() >= 2 and strokes, timeout=60,
                   what='the twin and the recorder')
    probe.spin_for(1.0)
    res = _set(probe, setp, Parameter('faults', value=['open:2', 'stuck:1@0.5']))
    assert res.successful, res.reason
    probe.spin_for(1.0)
    assert procs.stop(rec) == 0, procs.log(rec)
    ts = get_typestore(Stores.ROS2_JAZZY)
    changed, measured = [], 0
    with AnyReader([out], default_typestore=ts) as r:
        for c, _, raw in r.messages():
            if c.topic == '/parameter_events':
                ev = r.deserialize(raw, c.msgtype)
                changed += [(ev.node, p.name, p.value.type, list(p.value.string_array_value))
                            for p in ev.changed_parameters]
            elif c.topic == '/dea_twin/measured/capacitance':
                measured += 1
    assert ('/dea_twin', 'faults', ParameterType.PARAMETER_STRING_ARRAY,
            ['open:2', 'stuck:1@0.5']) in changed, changed
    assert measured > 0
    # the one decoder of the twin's topics (recording/samples.py, as plot reads it): the
    # measured outputs apart from the exact ones, at their stamps; the open taxel 2 reads 0
    from dea_twin.cli.plot import HEADER_TIME, read_series
    series = read_series(str(out))
    m, c = series['measured/capacitance'], series['capacitance']
    assert m.time == c.time == HEADER_TIME and m.taxels == c.taxels == 3
    assert np.any(m.values[:, 1] == 0.0) and np.all(c.values[:, 1] > 0), (m.values, c.values)
