"""Issue 19: a stand-in a 1 kHz controller can close its loop on, over real DDS.

In time every simulated step reaches a subscriber once, in order, stamped with its
simulated time, and /diagnostics stays near 1 Hz; in lockstep each command message is
one step whose state equals Twin.simulate / Twin.advance of the same held commands."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import ROOT, diag_values

import dea_twin
from dea_twin.ros.timing import next_time
from dea_twin.ros.topics import COMMAND_QOS

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

DYNAMIC = ROOT / 'config' / 'three_taxel_dynamic.yaml'
# A subscriber that keeps every step: reliable, deeper than the 1 s watched.
EVERY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
STEP = [4000.0, 0.0, 0.0]
SECOND = [0.0, 3000.0, 1500.0]


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def scene_file(tmp_path, **overrides):
    if not DYNAMIC.exists() or not hasattr(dea_twin.Twin, 'advance'):
        pytest.skip('no time response in the model')
    params = yaml.safe_load(DYNAMIC.read_text())['dea_twin']['ros__parameters']
    assert params['time_step'] == 1e-3 and params.get('real_time_factor', 1.0) == 1.0
    params.update(overrides)
    path = tmp_path / 'scene.yaml'
    path.write_text(yaml.safe_dump({'dea_twin': {'ros__parameters': params}}))
    return path


def test_in_time_every_step_is_delivered_once_in_order(procs, probe, tmp_path):
    """1 s of a step response at time_step 1 ms, real time: >= 95 % of the steps, in order,
    no stamp twice, ringing at Twin.modes()'s frequency by the stamps; the diagnostics at
    most 2 Hz; the view outputs at the view rate. (The node before issue 19, at
    publish_rate 1000: 958 distinct stamps of 993 in the second, 93 repeated; at this
    scene's 5 Hz heartbeat, 5.)"""
    from geometry_msgs.msg import PoseArray
    path = scene_file(tmp_path, view_rate=20.0, publish_rate=5.0)
    proc = procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(path)])
    voltage = probe.pub(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    joints = probe.sub(JointState, '/dea_twin/joint_states', EVERY)
    strokes = probe.sub(JointState, '/dea_twin/strokes_stamped', EVERY)
    poses = probe.sub(PoseArray, '/dea_twin/spacer_poses', EVERY)
    diag = probe.sub(DiagnosticArray, '/diagnostics', EVERY)
    probe.wait_for(lambda: voltage.get_subscription_count() and len(joints) > 50 and diag,
                   timeout=180, what='the twin in time')   # (a fresh numba cache compiles)
    import time
    probe.spin_for(0.5)
    t0 = stamp_ns(joints[-1])
    n_diag, n_poses, w0 = len(diag), len(poses), time.monotonic()
    voltage.publish(Float64MultiArray(data=STEP))
    probe.wait_for(lambda: stamp_ns(joints[-1]) > t0 + 1_100_000_000, timeout=30,
                   what='1.1 s of simulated time')
    wall = time.monotonic() - w0
    probe.spin_for(0.2)
    for box in (joints, strokes):
        stamps = np.array([stamp_ns(m) for m in box])
        assert np.all(np.diff(stamps) > 0), 'a stamp repeated or ran back'
        window = stamps[(stamps > t0) & (stamps <= t0 + 1_000_000_000)]
        assert len(window) >= 950, len(window)
        # every one on the 1 ms grid of simulated time
        steps = (window - t0) / 1e6
        assert np.max(np.abs(steps - np.round(steps))) < 1e-3
    # it moved and rang inside the window (the command acted within it)
    pos = np.array([m.position[0] for m in joints if t0 < stamp_ns(m) <= t0 + 1_000_000_000])
    assert np.max(np.abs(pos)) > 1e-6
    assert np.any(np.diff(np.sign(np.diff(pos))) != 0)
    # the ringing by the header stamps (simulated time) is the lowest mode of
    # Twin.modes() at the command's equilibrium, within 2 % (FFT of the received trace;
    # on receive time a loaded machine made it read as a 15 Hz wobble, issue 19)
    sel = [m for m in joints if t0 < stamp_ns(m) <= t0 + 1_000_000_000]
    t_s = np.array([(stamp_ns(m) - t0) * 1e-9 for m in sel])
    grid = np.arange(1, 1001) * 1e-3
    x = np.interp(grid, t_s, [m.position[0] for m in sel])
    x = (x - x[-1]) - np.mean(x - x[-1])
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x)), n=8 * len(x)))
    freq = np.fft.rfftfreq(8 * len(x), 1e-3)
    band = freq > 30.0                 # above the relaxation's slow drift
    ringing = freq[band][np.argmax(spectrum[band])]
    at = dea_twin.Twin(dea_twin.load_scene(path))
    at.update(voltage=STEP)
    mode = float(at.modes().frequencies[0])
    assert abs(ringing - mode) <= 0.02 * mode, (ringing, mode)
    # the stamped strokes are the joint states' positions, step by step
    by_stamp = {stamp_ns(m): m.position for m in joints}
    common = [m for m in strokes if stamp_ns(m) in by_stamp][-200:]
    assert len(common) >= 100
    assert all(list(m.position) == list(by_stamp[stamp_ns(m)]) for m in common)
    # /diagnostics at 1 Hz plus news, never at the step rate
    rate = (len(diag) - n_diag) / wall
    assert rate <= 2.0 + 1.0 / wall, (len(diag) - n_diag, wall)
    values = diag_values(diag[-1])
    assert values['dynamics'] == 'inertial'
    # the view at its own rate, far below the step rate
    view = (len(poses) - n_poses) / wall
    assert 2.0 < view <= 25.0, view
    assert proc.poll() is None, procs.log(proc)


def _lockstep(procs, probe, tmp_path, commands: list[list[float]]):
    """Run a lockstep twin (publish_clock) and answer each state with the next command:
    (the states received after each command, /clock messages, the last diagnostics)."""
    from rosgraph_msgs.msg import Clock
    path = scene_file(tmp_path, lockstep=True, publish_clock=True)
    proc = procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(path)])
    voltage = probe.pub(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    joints = probe.sub(JointState, '/dea_twin/joint_states', EVERY)
    strokes = probe.sub(Float64MultiArray, '/dea_twin/strokes', EVERY)
    clock = probe.sub(Clock, '/clock', qos_profile_sensor_data)
    diag = probe.sub(DiagnosticArray, '/diagnostics', EVERY)
    probe.wait_for(lambda: voltage.get_subscription_count() and diag, timeout=180,
                   what='the lockstep twin')
    probe.spin_for(1.0)
    # nothing steps without a command: at most the start's state, at t = 0
    assert len(joints) == len(strokes) <= 1 and all(stamp_ns(m) == 0 for m in joints)
    first = len(joints)
    for k, command in enumerate(commands):
        voltage.publish(Float64MultiArray(data=command))
        probe.wait_for(lambda: len(joints) > first + k and len(strokes) > first + k,
                       timeout=10, what=f'the state of command {k + 1}')
    probe.spin_for(1.5)       # nothing more comes; the 1 Hz diagnostics have the counts
    assert proc.poll() is None, procs.log(proc)
    return joints[first:], strokes[first:], clock, diag_values(diag[-1])


def test_lockstep_is_one_step_per_command_as_simulate_says(procs, probe, tmp_path):
    commands = [STEP] * 200
    joints, strokes, clock, values = _lockstep(procs, probe, tmp_path, commands)
    assert len(joints) == len(strokes) == 200
    dt = 1e-3
    stamps = np.array([stamp_ns(m) for m in joints])
    # the twin is the clock source: step k at k time_steps, /clock at the last step
    assert np.array_equal(stamps, np.round(np.arange(1, 201) * dt * 1e9).astype(np.int64))
    assert clock and clock[-1].clock.sec * 10**9 + clock[-1].clock.nanosec == stamps[-1]
    assert values['commands_received'] == '200' and values['commands_solved'] == '200'
    assert values['commands_coalesced'] == '0'
    got = np.array([m.data for m in strokes])
    assert np.array_equal(got, np.array([m.position for m in joints]))
    scene = dea_twin.load_scene(DYNAMIC)
    # the same held command in one Twin.simulate over the steps and MARGIN more: simulate
    # shortens its final integrator step to land on its last output time, so the outputs
    # inside that step differ from a chain of steps that goes on (~1e-10 m, far inside
    # rtol; measured: the last 2 of 260); the integrator's steps here are < 2 ms
    traj = dea_twin.Twin(scene).simulate(dt * np.arange(1, 201 + MARGIN), voltage=STEP)
    assert traj.ok and float(np.max(np.abs(traj.stroke))) > 1e-6
    assert np.max(np.abs(got - traj.stroke[:200])) <= SIMULATE_AGREEMENT, \
        np.max(np.abs(got - traj.stroke[:200]))
    # deterministic: bitwise the chain of Twin.advance(time_step) of the same commands,
    # each to the next time of the stamps' nanosecond grid as the node steps
    chain = _chain(scene, commands, dt)
    assert np.array_equal(got, chain)


def _chain(scene, commands, dt: float) -> np.ndarray:
    """The strokes of a chain of Twin.advance, one per command, on the node's time grid."""
    twin = dea_twin.Twin(scene)
    out = []
    for c in commands:
        t = twin.state.t
        out.append(twin.advance(next_time(t, dt) - t, voltage=c).stroke)
    return np.array(out)


# [m] Twin.simulate over a grid against a chain of Twin.advance of one held command, at
# every output time but simulate's last: measured 2e-18 m over 200 steps (the same
# integrator steps, interpolated alike); the node is bitwise the chain. Issue 19's bound.
SIMULATE_AGREEMENT = 1e-12
MARGIN = 20             # output times past the last step compared (20 ms)


def test_lockstep_commands_act_on_their_own_step(procs, probe, tmp_path):
    """A changed command acts on the step of its message; a refused one steps with the
    held command (counted), so the controller's cycle goes on."""
    commands = [STEP] * 20 + [[6000.0, 0.0, 0.0]] + [SECOND] * 19
    joints, strokes, clock, values = _lockstep(procs, probe, tmp_path, commands)
    assert len(strokes) == 40
    assert values['commands_received'] == '40' and values['commands_refused'] == '1'
    scene = dea_twin.load_scene(DYNAMIC)
    held = [STEP] * 21 + [SECOND] * 19
    chain = _chain(scene, held, 1e-3)
    got = np.array([m.data for m in strokes])
    differ = np.flatnonzero(np.any(got != chain, axis=1))
    assert differ.size == 0, (differ, np.max(np.abs(got - chain)))
    # the effort (DE voltage) of step 22 already moves towards the second command
    assert joints[21].effort[1] > joints[20].effort[1]


def test_controller_step_prints_every_step_against_the_documented_command(procs, tmp_path):
    """`dea-twin run config/three_taxel_dynamic.yaml` as docs/ROS.md writes it (its 10 Hz
    heartbeat) and `python -m dea_twin.ros.controller --step`: rows at the 1 ms step rate
    (they were 100 ms apart: the heartbeat's)."""
    import subprocess
    import sys
    procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(DYNAMIC)])
    out = subprocess.run([sys.executable, '-m', 'dea_twin.ros.controller', '--step',
                          '4000,0,0', '--hold', '0.4', '--timeout', '120'], env=procs.env,
                         cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    rows = [line.split() for line in out.stdout.splitlines()[2:] if line.strip()]
    t_ms = np.array([float(r[0]) for r in rows])
    # (how many depends on how fast this shared machine lets the twin run; 0.4 s of
    # wall time is 400 steps at real time, and there were 4 rows, 100 ms apart, before)
    assert len(t_ms) >= 20, out.stdout[:500]
    assert np.all(np.diff(t_ms) > 0)
    assert abs(np.median(np.diff(t_ms)) - 1.0) < 1e-6      # time_step 1 ms of the scene
    assert max(abs(float(r[1])) for r in rows) > 1.0      # taxel 1 moved (um)
