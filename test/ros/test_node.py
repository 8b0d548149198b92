"""The twin node over real loopback DDS: outputs equal dea_twin.Twin, names, parameters, bad commands."""

from __future__ import annotations

import math

import numpy as np
from conftest import SCENE, diag_values
from helpers import assert_allclose

import dea_twin
from dea_twin.ros.topics import COMMAND_QOS, STATE_QOS, MARKER_QOS

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

ATOL_M = 1e-11      # two warm-started solves agree to the solver tolerance (1e-10 l_DE0)


class Twinside:
    """Probe wiring for one twin node at ``prefix`` (e.g. '/dea_twin')."""

    def __init__(self, probe, prefix: str = '/dea_twin', strokes_topic: str | None = None):
        self.probe, self.prefix = probe, prefix
        self.activation = probe.pub(Float64MultiArray, f'{prefix}/activation', COMMAND_QOS)
        self.voltage = probe.pub(Float64MultiArray, f'{prefix}/voltage', COMMAND_QOS)
        self.taxel = probe.pub(JointState, f'{prefix}/taxel_commands', COMMAND_QOS)
        self.strokes = probe.sub(Float64MultiArray, strokes_topic or f'{prefix}/strokes', STATE_QOS)
        self.poses = probe.sub(PoseArray, f'{prefix}/spacer_poses', STATE_QOS)
        self.joints = probe.sub(JointState, f'{prefix}/joint_states', STATE_QOS)
        self.capacitance = probe.sub(Float64MultiArray, f'{prefix}/capacitance', STATE_QOS)
        self.markers = probe.sub(MarkerArray, f'{prefix}/markers', MARKER_QOS)
        self.diag = probe.sub(DiagnosticArray, '/diagnostics', STATE_QOS)

    def wait_ready(self) -> None:
        self.probe.wait_for(lambda: (self.activation.get_subscription_count() > 0
                                     and self.voltage.get_subscription_count() > 0
                                     and self.taxel.get_subscription_count() > 0
                                     and self.strokes and self.joints and self.poses
                                     and self.capacitance and self.diag),
                            timeout=20, what=f'the twin at {self.prefix}')
        self.probe.spin_for(0.3)

    def counters(self) -> dict[str, str]:
        return diag_values(self.diag[-1])

    def wait_counter(self, key: str, value: int, timeout: float = 10) -> dict[str, str]:
        self.probe.wait_for(lambda: self.diag and int(self.counters()[key]) >= value,
                            timeout=timeout, what=f'{key} >= {value}')
        return self.counters()

    def settle(self) -> None:
        """Let the messages of the last solve arrive on every topic (a heartbeat repeats them)."""
        n = len(self.strokes)
        self.probe.wait_for(lambda: len(self.strokes) > n + 1, timeout=5, what='a heartbeat')
        self.probe.spin_for(0.05)


def expected_de_voltage(state, v_full: float = 4000.0) -> np.ndarray:
    """The DE voltage of a static state [V]: the command, or V_full sqrt(a) (MODEL.md 4, 10)."""
    if state.voltage is not None:
        return np.asarray(state.voltage)
    return v_full * np.sqrt(state.activation)


def assert_state_equal(side: Twinside, state, v_full: float = 4000.0) -> None:
    """The latest message of every output topic equals a dea_twin State."""
    assert_allclose(side.strokes[-1].data, state.stroke, rtol=1e-6, atol=ATOL_M)
    js = side.joints[-1]
    assert list(js.name) == [f'taxel_{i + 1}' for i in range(len(state.stroke))]
    assert_allclose(js.position, state.stroke, rtol=1e-6, atol=ATOL_M)
    assert list(js.velocity) == [0.0] * len(state.stroke)      # a static twin is at rest
    assert_allclose(js.effort, expected_de_voltage(state, v_full), rtol=1e-12)
    poses = side.poses[-1]
    assert poses.header.frame_id == 'dea_array'
    xyz = np.array([[p.position.x, p.position.y, p.position.z] for p in poses.poses])
    assert_allclose(xyz[:, 0], state.G[:, 0], rtol=1e-9, atol=ATOL_M)
    assert_allclose(xyz[:, 1], 0.0, atol=0)
    assert_allclose(xyz[:, 2], state.G[:, 1], rtol=1e-9, atol=ATOL_M)
    # rotation about -y by theta: (w, y) = (cos theta/2, -sin theta/2)
    theta = np.array([2 * math.atan2(-p.orientation.y, p.orientation.w) for p in poses.poses])
    assert_allclose(theta, state.theta, rtol=1e-6, atol=1e-9)
    for p in poses.poses:
        assert p.orientation.x == 0.0 and p.orientation.z == 0.0
    assert_allclose(side.capacitance[-1].data, state.capacitance, rtol=1e-9)


def test_commands_in_states_out_equal_the_twin(procs, probe):
    procs.twin()
    side = Twinside(probe)
    side.wait_ready()
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE))
    assert_state_equal(side, twin.reference)

    side.activation.publish(Float64MultiArray(data=[0.0, 1.0, 0.0]))
    side.wait_counter('commands_solved', 1)
    side.settle()
    assert_state_equal(side, twin.update(activation=[0.0, 1.0, 0.0]))

    # the per-taxel path (effort = voltage): taxel_1 to 2000 V, the others keep their
    # last command, as its voltage equivalent V_full sqrt(a)
    side.taxel.publish(JointState(name=['taxel_1'], effort=[2000.0]))
    side.wait_counter('commands_solved', 2)
    side.settle()
    assert_state_equal(side, twin.update(voltage=[2000.0, 4000.0, 0.0]))

    side.voltage.publish(Float64MultiArray(data=[4000.0, 0.0, 2000.0]))
    side.wait_counter('commands_solved', 3)
    side.settle()
    assert_state_equal(side, twin.update(voltage=[4000.0, 0.0, 2000.0]))

    side.taxel.publish(JointState(name=['taxel_2', 'taxel_3'], effort=[1000.0, 0.0]))
    c = side.wait_counter('commands_solved', 4)
    side.settle()
    assert_state_equal(side, twin.update(voltage=[4000.0, 1000.0, 0.0]))
    assert c['commands_received'] == '4' and c['commands_refused'] == '0'
    status = side.diag[-1].status[0]
    assert status.level == DiagnosticStatus.OK
    assert status.name == '/dea_twin: twin' and status.hardware_id == '/dea_twin'
    assert c['physical'] == 'True' and c['violations'] == ''

    # markers: membrane, spacers, bias springs drawn in the array frame
    m = {mk.ns: mk for mk in side.markers[-1].markers}
    assert {'membrane', 'spacers', 'bias_springs'} <= set(m)
    assert all(mk.header.frame_id == 'dea_array' for mk in m.values())
    assert len(m['membrane'].points) == 3 * 4 * 2 and len(m['spacers'].points) == 3 * 2
    pts = twin.state.points
    assert_allclose([m['spacers'].points[0].x, m['spacers'].points[0].z], pts.C[0], atol=ATOL_M)
    assert_allclose([m['bias_springs'].points[1].x, m['bias_springs'].points[1].z],
                    twin.geometry.bias_anchor[0], atol=1e-12)


def test_namespace_and_remap(procs, probe):
    procs.twin('-r', '__ns:=/left', '-r', '/left/dea_twin/strokes:=/left/strokes_out')
    side = Twinside(probe, '/left/dea_twin', strokes_topic='/left/strokes_out')
    default = probe.sub(Float64MultiArray, '/dea_twin/strokes', STATE_QOS)
    side.wait_ready()
    side.activation.publish(Float64MultiArray(data=[0.0, 0.0, 1.0]))
    side.wait_counter('commands_solved', 1)
    side.settle()
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE))
    assert_state_equal(side, twin.update(activation=[0.0, 0.0, 1.0]))
    assert default == [], 'the namespaced twin published on the default name'
    names = dict(probe.node.get_topic_names_and_types())
    assert '/left/dea_twin/strokes' not in names


def _call(probe, client, request, timeout=10.0):
    assert client.wait_for_service(timeout_sec=timeout), f'service {client.srv_name} not found'
    future = client.call_async(request)
    probe.wait_for(future.done, timeout=timeout, what=f'{client.srv_name} response')
    return future.result()


def _param(name: str, value) -> ParameterMsg:
    """A parameter message whose type follows the Python value (float, int, str)."""
    return Parameter(name, value=value).to_parameter_msg()


def _set_parameters(probe, client, name: str, value):
    """One SetParameters call; returns its result (successful, reason)."""
    return _call(probe, client, SetParameters.Request(parameters=[_param(name, value)])).results[0]


def test_parameters_live_update_and_rejection(procs, probe):
    procs.twin()
    side = Twinside(probe)
    side.wait_ready()
    setp = probe.node.create_client(SetParameters, '/dea_twin/set_parameters')
    getp = probe.node.create_client(GetParameters, '/dea_twin/get_parameters')
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE))

    side.activation.publish(Float64MultiArray(data=[0.0, 1.0, 0.0]))
    side.wait_counter('commands_solved', 1)
    twin.update(activation=[0.0, 1.0, 0.0])

    res = _call(probe, setp, SetParameters.Request(parameters=[_param('bias_stiffness', 1e4)]))
    assert res.results[0].successful, res.results[0].reason
    side.wait_counter('reconfigured', 1)
    side.settle()
    assert_state_equal(side, twin.reconfigure(bias_stiffness=1e4))

    bad = _call(probe, setp, SetParameters.Request(parameters=[_param('bias_stiffness', -5.0)]))
    r = bad.results[0]
    assert not r.successful
    assert 'bias_stiffness' in r.reason and '-5' in r.reason, r.reason

    ro = _call(probe, setp, SetParameters.Request(parameters=[_param('taxels', 4)]))
    assert not ro.results[0].successful and 'read-only' in ro.results[0].reason

    got = _call(probe, getp, GetParameters.Request(names=['bias_stiffness', 'taxels']))
    assert got.values[0].double_value == 1e4 and got.values[1].integer_value == 3
    side.settle()
    assert_state_equal(side, twin.state)        # the rejected change left the twin as it was


def test_bad_commands_refused_good_ones_served(procs, probe):
    procs.twin()
    side = Twinside(probe)
    side.wait_ready()
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE))
    bad = [
        (side.activation, Float64MultiArray(data=[0.0, 1.0])),              # wrong length
        (side.activation, Float64MultiArray(data=[0.0, math.nan, 0.0])),    # NaN
        (side.activation, Float64MultiArray(data=[0.0, math.inf, 0.0])),    # inf
        (side.activation, Float64MultiArray(data=[0.0, 1.5, 0.0])),         # above 1
        (side.activation, Float64MultiArray(data=[-0.1, 0.0, 0.0])),        # below 0
        (side.voltage, Float64MultiArray(data=[0.0, 6000.0, 0.0])),         # above max_voltage
        (side.voltage, Float64MultiArray(data=[-1.0, 0.0, 0.0])),           # negative
        (side.taxel, JointState(name=['taxel_7'], effort=[0.5])),           # unknown taxel
        (side.taxel, JointState(name=['taxel_1'], position=[0.5])),  # no effort (voltage interface)
        (side.taxel, JointState(name=['taxel_1', 'taxel_1'], effort=[1.0, 2.0])),  # repeated
        (side.taxel, JointState(name=['taxel_1'], effort=[6000.0])),        # above max_voltage
    ]
    good = Float64MultiArray(data=[1.0, 0.0, 0.0])
    side.activation.publish(good)
    side.wait_counter('commands_solved', 1)
    # The bad ones after the good one is solved: the health then ends at WARN
    # (a solve finishing after a refusal would set it back to OK).
    for pub, msg in bad:
        pub.publish(msg)
    c = side.wait_counter('commands_refused', len(bad))
    side.settle()
    assert_state_equal(side, twin.update(activation=[1.0, 0.0, 0.0]))
    c = side.counters()
    assert int(c['commands_received']) == len(bad) + 1
    assert 'command refused' in c['last_error']
    assert side.diag[-1].status[0].level == DiagnosticStatus.WARN

    # good commands go on being served after the bad ones
    side.activation.publish(Float64MultiArray(data=[0.0, 0.0, 1.0]))
    side.wait_counter('commands_solved', 2)
    side.settle()
    assert_state_equal(side, twin.update(activation=[0.0, 0.0, 1.0]))
    assert side.diag[-1].status[0].level == DiagnosticStatus.OK


def test_failed_solve_is_not_published(procs, probe):
    procs.twin()
    side = Twinside(probe)
    side.wait_ready()
    # A soft bias spring (full activation then moves the spacers far), then one
    # Newton iteration: the reference (already converged) re-solves, a big command
    # cannot.
    setp = probe.node.create_client(SetParameters, '/dea_twin/set_parameters')
    for k, (name, value) in enumerate([('bias_stiffness', 1e3), ('max_iterations', 1)]):
        res = _set_parameters(probe, setp, name, value)
        assert res.successful, res.reason
        side.wait_counter('reconfigured', k + 1)
    side.settle()
    before = list(side.strokes[-1].data)
    n_before = len(side.strokes)
    side.activation.publish(Float64MultiArray(data=[1.0, 1.0, 1.0]))
    c = side.wait_counter('solves_failed', 1)
    assert c['converged'] == 'False'
    assert side.diag[-1].status[0].level == DiagnosticStatus.ERROR
    assert 'previous state stands' in side.diag[-1].status[0].message
    side.settle()
    assert len(side.strokes) > n_before          # heartbeats go on ...
    for msg in side.strokes[n_before:]:          # ... with the previous state only
        assert list(msg.data) == before


def test_linear_fidelity_is_published_flagged_not_verified(procs, probe):
    """fidelity 'linear' (one tangent step, for high command rates): the node shows
    the step's state, flags it WARN in /diagnostics, and keeps the verified state."""
    procs.twin()
    side = Twinside(probe)
    side.wait_ready()
    setp = probe.node.create_client(SetParameters, '/dea_twin/set_parameters')
    res = _set_parameters(probe, setp, 'fidelity', 'linear')
    assert res.successful, res.reason
    side.wait_counter('reconfigured', 1)
    side.activation.publish(Float64MultiArray(data=[0.0, 1.0, 0.0]))
    side.wait_counter('commands_solved', 1)
    side.settle()
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE, fidelity='linear'))
    linear = twin.update(activation=[0.0, 1.0, 0.0])
    assert not linear.ok and twin.state is twin.reference
    assert_allclose(side.strokes[-1].data, linear.stroke, rtol=0, atol=ATOL_M)
    status = side.diag[-1].status[0]
    assert status.level == DiagnosticStatus.WARN and 'not a verified equilibrium' in status.message
    assert int(side.counters()['solves_failed']) == 0


def test_publish_rate_that_would_break_the_timer_is_rejected_and_the_node_stays_up(procs, probe):
    """Issue 10: 1e-10 Hz (a period past int64 ns) and 1e12 Hz (a 0 ns period) are
    rejected through the parameter service with a reason; a good rate is taken."""
    proc = procs.twin()
    side = Twinside(probe)
    side.wait_ready()
    setp = probe.node.create_client(SetParameters, '/dea_twin/set_parameters')
    for rate in (1e-10, 1e12):
        r = _set_parameters(probe, setp, 'publish_rate', rate)
        assert not r.successful and 'publish_rate' in r.reason, r.reason
    n = len(side.strokes)
    side.probe.spin_for(1.0)
    assert proc.poll() is None, procs.log(proc)
    assert 4 <= len(side.strokes) - n <= 20      # still the 10 Hz heartbeat
    r = _set_parameters(probe, setp, 'publish_rate', 50.0)
    assert r.successful, r.reason
    side.wait_counter('reconfigured', 1)
    n = len(side.strokes)
    side.probe.spin_for(1.0)
    assert len(side.strokes) - n > 20, 'the 50 Hz heartbeat'
    assert 'Traceback' not in procs.log(proc)


def test_publish_rate_out_of_range_at_start_is_one_line_exit_2(ros_env):
    import subprocess
    import sys
    # through dea-twin run (the scene's validation) and the bare node (its own guard)
    for rate, entry in (('1e-10', ['dea_twin.cli', 'run', str(SCENE)]),
                        ('1e12', ['dea_twin.ros.twin_node'])):
        r = subprocess.run([sys.executable, '-m', *entry, '--ros-args',
                            '-p', f'publish_rate:={rate}'], env=ros_env, capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and 'publish_rate' in lines[0], r.stderr


def test_reset_service_returns_to_the_reference_and_keeps_counters(procs, probe):
    from std_srvs.srv import Trigger
    procs.twin()
    side = Twinside(probe)
    side.wait_ready()
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE))
    side.voltage.publish(Float64MultiArray(data=[3000.0, 0.0, 4500.0]))
    side.wait_counter('commands_solved', 1)
    side.settle()
    assert_state_equal(side, twin.update(voltage=[3000.0, 0.0, 4500.0]))
    assert max(abs(x) for x in side.strokes[-1].data) > 1e-6

    reset = probe.node.create_client(Trigger, '/dea_twin/reset')
    res = _call(probe, reset, Trigger.Request())
    assert res.success and 'reference state (c)' in res.message, res.message
    assert '[3000.0, 0.0, 4500.0]' in res.message and 'counters kept' in res.message
    c = side.wait_counter('resets', 1)
    side.settle()
    assert_state_equal(side, twin.reference)
    assert c['commands_solved'] == '1' and c['commands_received'] == '1'
    # after the reset the taxels not named are at 0, not at the dropped command
    side.taxel.publish(JointState(name=['taxel_2'], effort=[2500.0]))
    side.wait_counter('commands_solved', 2)
    side.settle()
    twin.state = twin.reference
    assert_state_equal(side, twin.update(voltage=[0.0, 2500.0, 0.0]))


def _non_physical_scene():
    """A scene of issue 10 whose reference the model flags non-physical, or None."""
    for overrides in ({'prestretch': -0.2}, {'taxels': 100}):
        try:
            state = dea_twin.Twin(dea_twin.load_scene(SCENE, **overrides)).reference
        except dea_twin.DeaTwinError:
            continue
        if not getattr(state, 'physical', True):
            return overrides, state
    return None


def test_non_physical_state_is_published_flagged(procs, probe, tmp_path):
    import pytest
    import yaml
    found = _non_physical_scene()
    if found is None:
        pytest.skip('the model flags no state of issue 10 non-physical (State.physical missing?)')
    overrides, state = found
    params = yaml.safe_load(SCENE.read_text())['dea_twin']['ros__parameters']
    params.update(overrides)
    scene = tmp_path / 'non_physical.yaml'
    scene.write_text(yaml.safe_dump({'dea_twin': {'ros__parameters': params}}))
    procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(scene)])
    side = Twinside(probe)
    side.wait_ready()
    assert_allclose(side.strokes[-1].data, state.stroke, rtol=1e-6, atol=ATOL_M)
    status = side.diag[-1].status[0]
    values = diag_values(side.diag[-1])
    assert status.level == DiagnosticStatus.WARN, status.message
    assert 'non-physical' in status.message and state.violations[0] in status.message
    assert values['physical'] == 'False'
    assert values['violations'] == '; '.join(state.violations)


def test_the_heartbeat_guard_refuses_what_create_timer_cannot_take():
    import pytest
    from dea_twin.ros.params import PUBLISH_RATE_RANGE, heartbeat_period
    lo, hi = PUBLISH_RATE_RANGE
    assert heartbeat_period(50.0) == 0.02 and heartbeat_period(hi) == 1.0 / hi
    for rate in (1e-10, lo / 2, hi * 2, 1e12, float('nan')):
        with pytest.raises(dea_twin.SceneError, match='publish_rate'):
            heartbeat_period(rate)


def test_a_signal_during_the_start_up_solve_ends_cleanly(procs, tmp_path):
    """SIGTERM while the reference of a long array is being solved (N = 2000): the
    process ends at once, exit 0, no traceback, and the node never came up."""
    import signal
    import time
    scene = tmp_path / 'long.yaml'
    scene.write_text('dea_twin:\n  ros__parameters:\n    taxels: 2000\n')
    proc = procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(scene)])
    time.sleep(2.5)
    assert proc.poll() is None, procs.log(proc)
    t0 = time.monotonic()
    assert procs.stop(proc, signal.SIGTERM) == 0, procs.log(proc)
    assert time.monotonic() - t0 < 3.0, 'the solve went on after the signal'
    log = procs.log(proc)
    assert 'Traceback' not in log and 'reference solved' not in log, log


def test_the_outputs_add_no_event_handlers_to_the_executors_walk(ros_env):
    """rclpy gives a publisher two default event handlers, waitables that every spin of
    the executor walks; the node's outputs take none (twin_node.OUTPUT_EVENTS), the
    command subscriptions keep theirs (a controller's incompatible QoS is logged by the
    twin too)."""
    from rclpy.event_handler import EventHandler

    from dea_twin.ros.topics import TOPICS
    from dea_twin.ros.twin_node import TwinNode
    node = TwinNode(namespace='/walk')
    try:
        pubs = {p.topic_name: p for p in node.publishers}
        outputs = {t.resolve('/walk/dea_twin') for t in TOPICS if t.direction == 'out'}
        assert outputs <= set(pubs), sorted(outputs - set(pubs))
        assert [name for name in sorted(outputs) if pubs[name].event_handlers] == []
        inputs = {t.resolve('/walk/dea_twin') for t in TOPICS if t.direction == 'in'}
        subs = [s for s in node.subscriptions if s.topic_name in inputs]
        assert len(subs) == len(inputs) and all(len(s.event_handlers) == 2 for s in subs)
        # the commands' and rclpy's own /parameter_events publisher's, nothing else
        handlers = [w for w in node.waitables if isinstance(w, EventHandler)]
        assert len(handlers) == 2 * len(inputs) + len(pubs['/parameter_events'].event_handlers)
    finally:
        node.destroy_node()
