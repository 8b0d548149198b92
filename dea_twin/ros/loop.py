"""A 1 kHz controller loop on the twin, as a control developer runs one (issue 19).

    python -m dea_twin.ros.loop [--steps 1000] [--seconds 2] [--json] [--domain D]

Two runs of ``dea-twin run config/three_taxel_dynamic.yaml`` (time_step 1 ms), each over
loopback DDS against a client in this process:

- **lockstep** (``-p lockstep:=true -p publish_clock:=true``): the client answers every
  ``~/joint_states`` with the next command (a 4 kV step on taxel 1), ``--steps`` times;
  reported: states received, the wall time per step and the factor of real time the
  closed loop runs at (1 ms of simulated time per step);
- **real time** (real_time_factor 1): the client sends the step once and listens for
  ``--seconds``; reported: the share of the simulated 1 ms steps that arrived, stamps
  repeated, the largest gap between stamps;
- **closed loop in real time** (real_time_factor 1): the client answers every state with
  a new command (CLOSED_LOOP_VOLTAGE, a 5 Hz sine on taxel 2 read at the state's stamp:
  a command that changes every step, as a controller's does), for ``--seconds``;
  reported as real time, plus the commands sent and the simulated seconds the node made
  per wall second (1.0: it kept real time with a new command every step).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

SCENE = Path(__file__).resolve().parents[2] / 'config' / 'three_taxel_dynamic.yaml'
STEP = [4000.0, 0.0, 0.0]
STARTUP_LIMIT = 180.0     # [s] a fresh numba cache compiles for 1-2 minutes


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def _start(env: dict, *params: str) -> subprocess.Popen:
    args = [sys.executable, '-m', 'dea_twin.cli', 'run', str(SCENE), '--ros-args']
    for p in params:
        args += ['-p', p]
    return subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _client(name: str):
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from .topics import COMMAND_QOS
    node = rclpy.create_node(name)
    got: list = []
    every = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                       reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, '/dea_twin/joint_states', got.append, every)
    pub = node.create_publisher(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    return node, pub, got, Float64MultiArray


def _wait(node, until, limit: float) -> bool:
    import rclpy
    end = time.monotonic() + limit
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.005)
        if until():
            return True
    return False


def lockstep(env: dict, steps: int) -> dict:
    """The closed loop in lockstep: one command per state, ``steps`` times."""
    proc = _start(env, 'lockstep:=true', 'publish_clock:=true')
    node, pub, got, Msg = _client('dea_twin_loop_lockstep')
    try:
        if not _wait(node, lambda: pub.get_subscription_count() > 0, STARTUP_LIMIT):
            raise RuntimeError('the lockstep twin did not come up')
        _wait(node, lambda: False, 1.0)
        first = len(got)
        t0 = time.perf_counter()
        for k in range(steps):
            pub.publish(Msg(data=STEP))
            if not _wait(node, lambda: len(got) > first + k, 10.0):
                break
        wall = time.perf_counter() - t0
        states = got[first:]
    finally:
        _stop(proc)             # first: a client that fails to close must not leak a twin
        node.destroy_node()
    stamps = [_stamp_ns(m) for m in states]
    return {'steps': steps, 'states': len(states), 'wall_s': wall,
            'ms_per_step': 1e3 * wall / max(len(states), 1),
            'real_time_factor': len(states) * 1e-3 / wall if wall > 0 else float('nan'),
            'stamps_in_order': all(b > a for a, b in zip(stamps, stamps[1:]))}


def real_time(env: dict, seconds: float) -> dict:
    """The step sent once at real_time_factor 1: which simulated steps arrive."""
    proc = _start(env, 'real_time_factor:=1.0')
    node, pub, got, Msg = _client('dea_twin_loop_real_time')
    try:
        if not _wait(node, lambda: pub.get_subscription_count() > 0 and got, STARTUP_LIMIT):
            raise RuntimeError('the twin did not come up')
        first = len(got)
        pub.publish(Msg(data=STEP))
        _wait(node, lambda: False, seconds)
        states = got[first:]
    finally:
        _stop(proc)             # first: a client that fails to close must not leak a twin
        node.destroy_node()
    return {'seconds': seconds, **_delivery([_stamp_ns(m) for m in states])}


def closed_loop_voltage(t: float) -> list[float]:
    """The closed loop's command at simulated time t [s]: 3 kV +- 0.5 kV at 5 Hz on taxel 2."""
    import math
    return [0.0, 3000.0 + 500.0 * math.sin(2 * math.pi * 5.0 * t), 0.0]


def closed_loop(env: dict, seconds: float) -> dict:
    """Real time with a new command answering every state (module docstring)."""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from .topics import COMMAND_QOS
    proc = _start(env, 'real_time_factor:=1.0')
    node = rclpy.create_node('dea_twin_loop_closed')
    got: list = []
    answering = [False]
    pub = node.create_publisher(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)

    def on_state(msg) -> None:
        got.append(msg)
        if answering[0]:
            pub.publish(Float64MultiArray(data=closed_loop_voltage(_stamp_ns(msg) * 1e-9)))

    every = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                       reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, '/dea_twin/joint_states', on_state, every)
    try:
        if not _wait(node, lambda: pub.get_subscription_count() > 0 and got, STARTUP_LIMIT):
            raise RuntimeError('the twin did not come up')
        first = len(got)
        answering[0] = True
        w0 = time.perf_counter()
        _wait(node, lambda: False, seconds)
        wall = time.perf_counter() - w0
        answering[0] = False
        states = got[first:]
    finally:
        _stop(proc)             # first: a client that fails to close must not leak a twin
        node.destroy_node()
    rec = _delivery([_stamp_ns(m) for m in states])
    rec.update(seconds=seconds, commands=len(states),
               simulated_per_wall=(rec['steps_spanned'] * 1e-3 / wall) if wall > 0 else float('nan'))
    return rec


def _delivery(stamps: list[int]) -> dict:
    """Which 1 ms steps a list of received stamps [ns] holds."""
    span_steps = (stamps[-1] - stamps[0]) / 1e6 + 1 if stamps else 0
    distinct = len(set(stamps))
    gaps = [(b - a) / 1e6 for a, b in zip(stamps, stamps[1:])]
    return {'states': len(stamps), 'distinct_stamps': distinct, 'steps_spanned': span_steps,
            'delivered': distinct / span_steps if span_steps else float('nan'),
            'repeated': len(stamps) - distinct, 'max_gap_ms': max(gaps) if gaps else float('nan')}


def _stop(proc: subprocess.Popen) -> None:
    from .env import stop_process
    stop_process(proc, 10.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=1000)
    ap.add_argument('--seconds', type=float, default=2.0)
    ap.add_argument('--domain', type=int, default=None)
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args(argv)
    from .env import loopback_env, own_domain
    env = loopback_env(args.domain if args.domain is not None else own_domain('ROS_DOMAIN_ID'))
    os.environ.update(env)
    import rclpy
    rclpy.init()
    try:
        rec = {'lockstep': lockstep(env, args.steps), 'real_time': real_time(env, args.seconds),
               'closed_loop': closed_loop(env, args.seconds)}
    finally:
        rclpy.try_shutdown()
    if args.json:
        print(json.dumps(rec))
    else:
        ls, rt, cl = rec['lockstep'], rec['real_time'], rec['closed_loop']
        print(f"lockstep: {ls['states']} states for {ls['steps']} commands, "
              f"{ls['ms_per_step']:.3f} ms per step ({ls['real_time_factor']:.2f}x real time)")
        print(f"real time: {100 * rt['delivered']:.1f} % of {rt['steps_spanned']:.0f} steps "
              f"delivered, {rt['repeated']} repeated, largest gap {rt['max_gap_ms']:.1f} ms")
        print(f"closed loop in real time: {100 * cl['delivered']:.1f} % of "
              f"{cl['steps_spanned']:.0f} steps delivered, {cl['commands']} commands, "
              f"{cl['simulated_per_wall']:.2f} simulated s per wall s, largest gap "
              f"{cl['max_gap_ms']:.1f} ms")
    return 0


if __name__ == '__main__':
    sys.exit(main())
