"""A scripted controller for the demo: each taxel on and off in turn, then a voltage ramp.

    python -m dea_twin.ros.controller [--node /dea_twin] [--subscribers 2] [--hold 0.4]

It waits until the twin (and, with ``--subscribers 2``, a recorder) has matched
its command publishers, runs the script and prints one table row per step: the
command and the strokes the twin reported at the end of the step.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np
import rclpy
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from .convert import array_msg
from .topics import TOPIC_BY_NAME


@dataclass
class Step:
    label: str
    kind: str                 # 'activation' or 'voltage'
    command: list[float]
    strokes: list[float] | None = None


def script(n: int, max_voltage: float = 5000.0, ramp_steps: int = 5) -> list[Step]:
    """Each taxel on (activation 1) then off, then every taxel on a voltage ramp and back to 0."""
    steps: list[Step] = []
    for i in range(n):
        on = [0.0] * n
        on[i] = 1.0
        steps.append(Step(f'taxel {i + 1} on', 'activation', on))
        steps.append(Step(f'taxel {i + 1} off', 'activation', [0.0] * n))
    for v in np.linspace(0.0, max_voltage, ramp_steps + 1)[1:]:
        steps.append(Step(f'ramp {v:.0f} V', 'voltage', [float(v)] * n))
    steps.append(Step('ramp 0 V', 'voltage', [0.0] * n))
    return steps


class ScriptedController(Node):
    def __init__(self, node: str = '/dea_twin'):
        super().__init__('dea_twin_demo_controller')
        qos = TOPIC_BY_NAME['~/activation'].qos
        self.pub_activation = self.create_publisher(Float64MultiArray, f'{node}/activation', qos)
        self.pub_voltage = self.create_publisher(Float64MultiArray, f'{node}/voltage', qos)
        self.strokes: list[float] | None = None
        self.create_subscription(Float64MultiArray, f'{node}/strokes', self._on_strokes,
                                 TOPIC_BY_NAME['~/strokes'].qos)

    def _on_strokes(self, msg: Float64MultiArray) -> None:
        self.strokes = list(msg.data)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(self, timeout_sec=max(0.0, min(0.02, end - time.monotonic())))

    def wait_for_twin(self, subscribers: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if (self.pub_activation.get_subscription_count() >= subscribers
                    and self.pub_voltage.get_subscription_count() >= subscribers
                    and self.strokes is not None):
                self.spin_for(0.3)      # let the other side finish matching too
                return True
            self.spin_for(0.05)
        return False

    def run(self, steps: list[Step], hold: float) -> list[Step]:
        for step in steps:
            pub = self.pub_activation if step.kind == 'activation' else self.pub_voltage
            pub.publish(array_msg(step.command))
            self.spin_for(hold)
            step.strokes = None if self.strokes is None else list(self.strokes)
        return steps


def format_table(steps: list[Step]) -> str:
    n = len(steps[0].command) if steps else 0
    head = f"{'step':<16} {'command':<28} " + ' '.join(f'{"stroke " + str(i + 1) + " [µm]":>16}'
                                                       for i in range(n))
    lines = [head, '-' * len(head)]
    for s in steps:
        unit = '' if s.kind == 'activation' else ' V'
        cmd = '[' + ', '.join(f'{c:g}' for c in s.command) + ']' + unit
        vals = ' '.join(f'{x * 1e6:>16.4f}' for x in (s.strokes or [float('nan')] * n))
        lines.append(f'{s.label:<16} {cmd:<28} {vals}')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--node', default='/dea_twin')
    p.add_argument('--taxels', type=int, default=3)
    p.add_argument('--max-voltage', type=float, default=5000.0)
    p.add_argument('--subscribers', type=int, default=1,
                   help='wait for this many subscribers on the command topics')
    p.add_argument('--hold', type=float, default=0.4, help='seconds per step')
    p.add_argument('--timeout', type=float, default=20.0)
    args = p.parse_args(argv)
    from .env import ensure_loopback
    ensure_loopback()
    rclpy.init()
    node = ScriptedController(args.node)
    try:
        if not node.wait_for_twin(args.subscribers, args.timeout):
            print(f'controller: the twin {args.node} did not appear within {args.timeout} s',
                  file=sys.stderr)
            return 1
        steps = node.run(script(args.taxels, args.max_voltage), args.hold)
        print(format_table(steps), flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
