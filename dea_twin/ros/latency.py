"""Command-to-state latency of the twin, next to a bare rclpy echo node, in the same run.

    python -m dea_twin.ros.latency [--rounds 300] [--json] [--domain 61]

Starts two processes on loopback: the twin (``dea-twin run config/three_taxel.yaml``,
heartbeat slowed to 0.2 Hz so it cannot be mistaken for an answer) and a bare
echo node (one subscription that republishes what it gets). A client in this
process then plays ping-pong, alternating the two: it publishes a command on
``/dea_twin/activation`` and times the first ``/dea_twin/strokes`` message that
differs from the previous state (consecutive commands differ); it publishes a
number on ``/dea_twin_latency/ping`` and times the ``/dea_twin_latency/pong``
carrying it back. Both paths use the same QoS (the twin's command and state
profiles). Prints p50 / p99 / max in ms.

``--all-outputs`` also subscribes to every output topic of the twin (as a recorder,
Foxglove and RViz together would: the view topics and /diagnostics too), so the two
set-ups of issue 19 can be compared: only the strokes subscribed, and every output.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

PING, PONG = '/dea_twin_latency/ping', '/dea_twin_latency/pong'
SCENE = Path(__file__).resolve().parents[2] / 'config' / 'three_taxel.yaml'
COMMANDS = ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.5, 0.5, 0.5])
# [s] for the twin and the echo node to appear: a fresh numba cache (any edit of
# dea_twin/model/) compiles the twin's kernels for 1-2 minutes on the 2-core machine.
STARTUP_LIMIT = 180.0


@dataclass
class Stats:
    name: str
    rounds: int
    lost: int
    p50_ms: float
    p99_ms: float
    mean_ms: float
    max_ms: float

    @classmethod
    def of(cls, name: str, samples: list[float], lost: int) -> 'Stats':
        a = np.asarray(samples) * 1e3 if samples else np.array([np.nan])
        return cls(name, len(samples), lost, float(np.percentile(a, 50)),
                   float(np.percentile(a, 99)), float(np.mean(a)), float(np.max(a)))


def echo_main() -> int:
    """The bare rclpy echo node: every ping is republished as a pong."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from std_msgs.msg import Float64MultiArray

    from .env import ensure_loopback
    from .topics import COMMAND_QOS, STATE_QOS
    ensure_loopback()
    try:
        rclpy.init()
        node = rclpy.create_node('dea_twin_latency_echo')
        pub = node.create_publisher(Float64MultiArray, PONG, STATE_QOS)
        node.create_subscription(Float64MultiArray, PING, pub.publish, COMMAND_QOS)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        rclpy.try_shutdown()
    return 0


def measure(rounds: int = 300, timeout: float = 1.0, warmup: int = 10,
            all_outputs: bool = False) -> tuple[Stats, Stats]:
    """Ping-pong against the twin and the echo node (both already running, this env);
    with ``all_outputs`` every output topic of the twin is subscribed too (raw bytes,
    each topic's own QoS), not only ~/strokes."""
    import rclpy
    from std_msgs.msg import Float64MultiArray

    from .convert import array_msg
    from .topics import COMMAND_QOS, STATE_QOS

    node = rclpy.create_node('dea_twin_latency_client')
    last: dict[str, list[float] | None] = {'strokes': None, 'pong': None}
    t_arrival: dict[str, float] = {}

    def on(key):
        def cb(msg):
            last[key] = list(msg.data)
            t_arrival[key] = time.perf_counter()
        return cb

    cmd_pub = node.create_publisher(Float64MultiArray, '/dea_twin/activation', COMMAND_QOS)
    ping_pub = node.create_publisher(Float64MultiArray, PING, COMMAND_QOS)
    node.create_subscription(Float64MultiArray, '/dea_twin/strokes', on('strokes'), STATE_QOS)
    node.create_subscription(Float64MultiArray, PONG, on('pong'), STATE_QOS)
    if all_outputs:
        from .recorder import message_class
        from .topics import TOPICS
        for t in TOPICS:
            if t.direction == 'out' and t.name != '~/strokes':
                node.create_subscription(message_class(t.type), t.resolve(), lambda _: None,
                                         t.qos, raw=True)

    def spin_until(pred, limit: float) -> bool:
        end = time.perf_counter() + limit
        while time.perf_counter() < end:
            rclpy.spin_once(node, timeout_sec=0.001)
            if pred():
                return True
        return False

    ok = spin_until(lambda: (cmd_pub.get_subscription_count() > 0
                             and ping_pub.get_subscription_count() > 0
                             and last['strokes'] is not None), STARTUP_LIMIT)
    if not ok:
        node.destroy_node()
        raise RuntimeError(f'the twin or the echo node did not appear within {STARTUP_LIMIT:g} s')
    spin_until(lambda: False, 0.5)
    twin, echo = [], []
    lost = {'twin': 0, 'echo': 0}
    for k in range(rounds + warmup):
        # twin: a command, then the first strokes that differ from the state before it
        before = last['strokes']
        t0 = time.perf_counter()
        cmd_pub.publish(array_msg(COMMANDS[k % len(COMMANDS)]))
        if spin_until(lambda: last['strokes'] != before, timeout):
            if k >= warmup:
                twin.append(t_arrival['strokes'] - t0)
        elif k >= warmup:
            lost['twin'] += 1
        # echo: a number, then the pong carrying it
        t0 = time.perf_counter()
        ping_pub.publish(array_msg([float(k)]))
        if spin_until(lambda: last['pong'] == [float(k)], timeout):
            if k >= warmup:
                echo.append(t_arrival['pong'] - t0)
        elif k >= warmup:
            lost['echo'] += 1
    node.destroy_node()
    return Stats.of('dea_twin', twin, lost['twin']), Stats.of('echo', echo, lost['echo'])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rounds', type=int, default=300)
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 60 + pid % 40)')
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--all-outputs', action='store_true',
                    help='also subscribe to every other output topic of the twin')
    ap.add_argument('--echo', action='store_true', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.echo:
        return echo_main()
    from .env import loopback_env, own_domain, stop_process
    domain = args.domain if args.domain is not None else own_domain('ROS_DOMAIN_ID')
    env = loopback_env(domain)
    os.environ.update(env)
    procs = [
        subprocess.Popen([sys.executable, '-m', 'dea_twin.cli', 'run', str(SCENE), '--ros-args',
                          '-p', 'publish_rate:=0.2'], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL),
        subprocess.Popen([sys.executable, '-m', 'dea_twin.ros.latency', '--echo'], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    ]
    import rclpy
    rclpy.init()
    try:
        twin, echo = measure(args.rounds, all_outputs=args.all_outputs)
    finally:
        rclpy.try_shutdown()
        for p in procs:
            stop_process(p)
    if args.json:
        print(json.dumps({'domain': domain, 'all_outputs': args.all_outputs,
                          'results': [asdict(twin), asdict(echo)]}, indent=2))
    else:
        print(f'{"node":<10} {"rounds":>6} {"lost":>5} {"p50 [ms]":>9} {"p99 [ms]":>9} '
              f'{"mean [ms]":>9} {"max [ms]":>9}')
        for s in (twin, echo):
            print(f'{s.name:<10} {s.rounds:>6} {s.lost:>5} {s.p50_ms:>9.3f} {s.p99_ms:>9.3f} '
                  f'{s.mean_ms:>9.3f} {s.max_ms:>9.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
