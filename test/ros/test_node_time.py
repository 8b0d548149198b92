"""The node in time (issue 9 items 5 and 6, issue 19): a step command to the running twin
rings as Twin.simulate says, one step per timer callback and in batches of steps (as
fast as it can, or due by the clock); states stamped with simulated time, monotone,
/clock, never behind silently."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import ROOT, diag_values
from helpers import assert_allclose
from test_node import _call, _set_parameters

import dea_twin
from dea_twin.model.geometry import BLOCK, Q_GY
from dea_twin.ros.topics import COMMAND_QOS, STATE_QOS

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

DYNAMIC = ROOT / 'config' / 'three_taxel_dynamic.yaml'
COMMAND = [4000.0, 0.0, 2500.0]
WATCH = 0.2                      # [s] of simulated time after the command
# (time_step [s], real_time_factor, publish_rate [Hz], watch [s] of simulated time).
# Every step is published as it is made (issue 19), so a step costs its publication
# too (~0.5 ms with the joint states subscribed on this 2-core machine, measured).
# Half real time at 1 ms: one step per callback (the timer's period is 2 ms). As fast as
# it can at 1 ms: batches sized by their cost. At 0.1 ms at 1/20 of real time: 500
# steps a second of wall time, in batches of the steps due by the clock (the timer's
# period is the 1 ms floor, two steps due per callback).
PACES = [(1e-3, 0.5, 250.0, WATCH), (1e-3, 0.0, 1000.0, WATCH),
         (1e-4, 0.05, 250.0, WATCH / 4)]


def stamp_s(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


@pytest.fixture(params=PACES, ids=lambda p: f'dt{p[0]:g}-rtf{p[1]:g}')
def dynamic_scene(tmp_path, request):
    if not DYNAMIC.exists() or not hasattr(dea_twin.Twin, 'advance'):
        pytest.skip('no time response in the model (Twin.advance, config/three_taxel_dynamic.yaml)')
    time_step, factor, rate, watch = request.param
    params = yaml.safe_load(DYNAMIC.read_text())['dea_twin']['ros__parameters']
    assert params['time_step'] == 1e-3          # the scene's own, not a default
    params.update(time_step=time_step, publish_rate=rate, publish_clock=True,
                  real_time_factor=factor)
    path = tmp_path / 'dynamic.yaml'
    path.write_text(yaml.safe_dump({'dea_twin': {'ros__parameters': params}}))
    return path, factor, watch


def clock_slope(probe, clock, seconds: float) -> float:
    """Simulated seconds per wall second: the newest /clock over ``seconds`` of spinning."""
    import time
    s0, w0 = clock_s(clock[-1]), time.monotonic()
    probe.spin_for(seconds)
    return (clock_s(clock[-1]) - s0) / (time.monotonic() - w0)


def clock_s(msg) -> float:
    return msg.clock.sec + msg.clock.nanosec * 1e-9


def test_a_step_command_rings_as_simulate_says(procs, probe, dynamic_scene):
    from rosgraph_msgs.msg import Clock
    from std_srvs.srv import Trigger
    dynamic_scene, factor, watch = dynamic_scene
    proc = procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(dynamic_scene)])
    voltage = probe.pub(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    joints = probe.sub(JointState, '/dea_twin/joint_states', STATE_QOS)
    diag = probe.sub(DiagnosticArray, '/diagnostics', STATE_QOS)
    clock = probe.sub(Clock, '/clock', qos_profile_sensor_data)
    probe.wait_for(lambda: voltage.get_subscription_count() and joints and diag and clock,
                   timeout=120, what='the twin in time')   # (a fresh numba cache compiles)
    probe.spin_for(0.3)
    values = lambda: diag_values(diag[-1])  # noqa: E731
    assert values()['dynamics'] == 'inertial'
    at_rest = joints[-1]
    assert max(abs(x) for x in at_rest.position) < 1e-12     # the reference, held at rest
    window = 1.0
    slope = clock_slope(probe, clock, window)
    if factor == 0:
        # as fast as it can: it runs (every step published, so on a loaded machine it
        # may be slower than real time)
        assert slope > 0.01, slope
    else:
        # a node that was late (at its start, on a loaded machine) catches up at most
        # MAX_DEBT of simulated time, by design, and may do so inside the window
        from dea_twin.ros.timing import MAX_DEBT
        assert 0 < slope < 1.1 * factor + MAX_DEBT / window, slope
    # Every step is published (issue 19), so on this shared 2-core machine the node may
    # not keep the factor asked: then it slows simulated time and says so, never
    # silently. What it reports is what the clock shows (both over about a second).
    probe.spin_for(1.1)
    reported = float(values()['real_time_factor'])
    assert 0.3 * slope < reported < 3.0 * slope + 0.05, (reported, slope)
    if factor and reported < 0.9 * factor:
        assert 'behind' in diag[-1].status[0].message, diag[-1].status[0].message

    voltage.publish(Float64MultiArray(data=COMMAND))
    probe.wait_for(lambda: values()['command_time'] != '', timeout=10, what='the command held')
    t_c = float(values()['command_time'])
    probe.wait_for(lambda: stamp_s(joints[-1]) > t_c + watch, timeout=15,
                   what=f'{watch} s of simulated time')

    # the heartbeat repeats a state when no step came between two beats: one per stamp
    # (a node paused by a full garbage-collector pass over its compiled kernels, before
    # it froze them, gave 1 to 4 here: TwinNode.__init__)
    after = list({stamp_s(m): m for m in joints if t_c + 1e-4 < stamp_s(m) <= t_c + watch}
                 .values())
    assert len(after) >= 5
    t_rel = np.array([stamp_s(m) - t_c for m in after])
    traj = dea_twin.Twin(dea_twin.load_scene(dynamic_scene)).simulate(t_rel, voltage=COMMAND)
    assert traj.ok, traj.message
    got = np.array([m.position for m in after])
    scale = float(np.max(np.abs(traj.stroke)))
    assert scale > 1e-6
    # The node integrates in chunks of time_step, simulate in one go; both to rtol 1e-4.
    assert_allclose(got, traj.stroke, rtol=0, atol=2e-3 * scale)
    rate = np.array([m.velocity for m in after])
    assert_allclose(rate, traj.velocity[:, Q_GY::BLOCK][:, :3], rtol=0,
                    atol=1e-2 * float(np.max(np.abs(traj.velocity[:, Q_GY::BLOCK]))))
    assert_allclose(np.array([m.effort for m in after]), traj.voltage, rtol=0, atol=1.0)
    # it rings: the strokes are not monotonic on their way to the new equilibrium
    assert np.any(np.diff(np.sign(np.diff(got[:, 0]))) != 0)
    # /clock is the simulated time the states are stamped with: it only runs forward,
    # and no state is stamped past it
    latest = max(stamp_s(m) for m in joints)
    probe.spin_for(0.1)
    clocks = np.array([clock_s(c) for c in clock])
    assert np.all(np.diff(clocks) > 0) and clocks[-1] > t_c + watch
    assert latest <= clocks[-1]
    assert float(values()['real_time_factor']) > 0.01

    # a refused command: counted, and WARN while the steps go on with the held command
    voltage.publish(Float64MultiArray(data=[6000.0, 0.0, 0.0]))
    probe.wait_for(lambda: values()['commands_refused'] == '1', timeout=10)
    t_refused = float(values()['sim_time'])
    probe.wait_for(lambda: float(values()['sim_time']) > t_refused + 0.05, timeout=10)
    status = diag[-1].status[0]
    assert status.level == DiagnosticStatus.WARN and 'command refused' in status.message
    assert float(values()['command_time']) == t_c       # the held command is still the step's

    # ~/reset: at rest in (c), and the clock does not run back
    t_before = float(values()['sim_time'])
    reset = probe.node.create_client(Trigger, '/dea_twin/reset')
    assert _call(probe, reset, Trigger.Request()).success
    probe.wait_for(lambda: values()['resets'] == '1', timeout=10)
    # every step is published, so the steps made before the reset may still be on their
    # way (another writer than /diagnostics): wait for the state at rest, then for more
    probe.wait_for(lambda: max(abs(x) for x in joints[-1].position) < 1e-9, timeout=10,
                   what='a state at rest after the reset')
    n = len(joints)
    probe.wait_for(lambda: len(joints) > n + 2, timeout=5)
    assert all(max(abs(x) for x in m.position) < 1e-9 for m in joints[n:])
    assert stamp_s(joints[-1]) >= t_before
    # the states' stamps never run back: not across batches, the refusal or the reset
    assert np.all(np.diff([stamp_s(m) for m in joints]) >= 0)

    # never behind silently: a factor the machine cannot keep is a WARN naming it
    setp = probe.node.create_client(SetParameters, '/dea_twin/set_parameters')
    r = _set_parameters(probe, setp, 'real_time_factor', 1.0e5)
    assert r.successful, r.reason
    probe.wait_for(lambda: 'behind' in diag[-1].status[0].message, timeout=10,
                   what='the behind warning')
    assert diag[-1].status[0].level == DiagnosticStatus.WARN
    assert float(values()['real_time_factor']) < 0.9e5
    assert proc.poll() is None, procs.log(proc)


def test_a_static_twin_turned_dynamic_holds_its_command(ros_env, probe):
    """In process: a command solved statically, then `dynamics` set live to inertial;
    the steps hold that command, so the twin stays at its equilibrium (at rest there)."""
    import time

    import rclpy
    from rclpy.parameter import Parameter
    if not hasattr(dea_twin.Twin, 'advance'):
        pytest.skip('no time response in the model (Twin.advance)')
    from dea_twin.ros.twin_node import TwinNode
    node = TwinNode(namespace='/switch')
    try:
        pub = probe.pub(Float64MultiArray, '/switch/dea_twin/voltage', COMMAND_QOS)
        end = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            probe.spin_for(0.05)
            rclpy.spin_once(node, timeout_sec=0.01)
        probe.spin_for(0.3)
        pub.publish(Float64MultiArray(data=COMMAND))
        end = time.monotonic() + 10
        while node.counters.solved < 1 and time.monotonic() < end:
            probe.spin_for(0.02)
            rclpy.spin_once(node, timeout_sec=0.05)
        static = node._twin.state
        assert static.ok and np.max(np.abs(static.stroke)) > 1e-6
        result = node.set_parameters([Parameter('dynamics', value='inertial'),
                                      Parameter('mass_damping', value=40.0)])
        assert all(r.successful for r in result), [r.reason for r in result]
        end = time.monotonic() + 60            # (a first step may compile kernels)
        while node._twin.state.t < 0.1 and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)
        moved = node._twin.state
        assert moved.t >= 0.1                       # it stepped
        # the held command's equilibrium is a rest point: it stays there
        assert_allclose(moved.stroke, static.stroke, rtol=0, atol=1e-9)

        # a scene the steps cannot integrate (inertial with massless membrane nodes) is
        # refused before it is taken (params.check_node_scene), and the steps go on
        result = node.set_parameters([Parameter('de_mass', value=0.0),
                                      Parameter('silicone_mass', value=0.0)])
        assert not all(r.successful for r in result)
        assert any('lumped mass' in r.reason for r in result), [r.reason for r in result]
        t_before = node._twin.state.t
        for _ in range(50):
            rclpy.spin_once(node, timeout_sec=0.01)
        assert node._twin.state.t > t_before and node.counters.failed == 0
    finally:
        node.destroy_node()
