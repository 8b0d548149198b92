"""A scripted controller for the demo: each taxel on and off in turn, then a voltage ramp.

    python -m dea_twin.ros.controller [--node /dea_twin] [--subscribers 2] [--hold 0.4]
    python -m dea_twin.ros.controller --step 4000,0,0 [--hold 0.3]   # a twin in time
    python -m dea_twin.ros.controller --step 4000,0,0 --measured     # ... as its sensors read it

It waits until the twin (and, with ``--subscribers 2``, a recorder) has matched
its command publishers, runs the script and prints one table row per step: the
command and the strokes the twin reported at the end of the step. With ``--step``
it sends one voltage step to a twin in time (``dynamics`` not static) and prints the
strokes of its ``~/joint_states`` against their simulated time stamps, one row per
step the twin published (it publishes every step: ``--every S`` thins the rows to one
per S seconds of simulated time), so the ringing shows. With ``--measured`` it reads
what a controller on the rig would: the measured strokes and capacitances
(``~/measured/joint_states``, ``~/measured/capacitance_stamped``: the sensors' noise,
bias and drift, and the faults' readings, at ``sensor_rate``; MODEL.md 12), printed beside
the exact strokes of the same stamps.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..model.text import shown
from .convert import array_msg
from .topics import TOPIC_BY_NAME

# The step response's subscription keeps every step: reliable, 5 s of 1 kHz steps deep,
# so a burst the twin publishes at once (a batch of steps) is never cut to the newest.
EVERY_STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)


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
        self.joints: list[tuple[float, list[float]]] = []   # (stamp [s], strokes [m])
        self.create_subscription(JointState, f'{node}/joint_states', self._on_joints,
                                 EVERY_STEP_QOS)
        self.step_time = 0.0        # [s], the stamp of the state before the last step
        # The measured outputs, by stamp [s]: strokes [m] and capacitances [F].
        self.measured: dict[str, dict[float, list[float]]] = {'strokes': {}, 'capacitance': {}}
        for key, topic in (('strokes', 'measured/joint_states'),
                           ('capacitance', 'measured/capacitance_stamped')):
            self.create_subscription(
                JointState, f'{node}/{topic}',
                lambda msg, box=self.measured[key]: box.__setitem__(_stamp(msg), list(msg.position)),
                EVERY_STEP_QOS)

    def _on_joints(self, msg: JointState) -> None:
        stamp = _stamp(msg)
        if not self.joints or stamp > self.joints[-1][0]:     # a static twin's heartbeat repeats one
            self.joints.append((stamp, list(msg.position)))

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


    def step_response(self, voltage: list[float], hold: float) -> list[tuple[float, list[float]]]:
        """Send one voltage step; the (time after the step [s], strokes [m]) the twin
        published during ``hold`` seconds, by their simulated time stamps."""
        self.spin_for(0.2)
        t0 = self.joints[-1][0] if self.joints else 0.0
        self.step_time = t0         # [s], the stamp the step is measured from
        self.pub_voltage.publish(array_msg(voltage))
        self.spin_for(hold)
        return [(t - t0, s) for t, s in self.joints if t > t0]


def measured_response(node: ScriptedController, samples: list[tuple[float, list[float]]]
                      ) -> list[tuple[float, list[float], list[float], list[float]]]:
    """(time after the step [s], measured strokes [m], exact strokes [m], measured
    capacitances [F]) of every measured sample of the step response ``samples`` (from
    :meth:`ScriptedController.step_response`), matched by stamp."""
    t0 = node.step_time
    exact = {round(t, 9): s for t, s in samples}
    strokes, caps = node.measured['strokes'], node.measured['capacitance']
    return [(t - t0, strokes[t], exact[round(t - t0, 9)], caps[t])
            for t in sorted(strokes) if t > t0 and t in caps and round(t - t0, 9) in exact]


def format_measured(rows: list[tuple[float, list[float], list[float], list[float]]],
                    every: float = 0.0) -> str:
    """One row per measured sample (or with ``every`` > 0 at most one per ``every``
    seconds of simulated time): the measured and exact strokes [µm] and the measured
    capacitances [pF] of each taxel."""
    if not rows:
        return 'no measured samples after the step (is the twin in time, its sensor_rate set?)'
    n = len(rows[0][1])
    cols = [f'{w} {i + 1}' for i in range(n) for w in ('meas', 'exact')]
    head = (f"{'t [ms]':>8} " + ' '.join(f'{c + " [µm]":>14}' for c in cols) + ' '
            + ' '.join(f'{"C " + str(i + 1) + " [pF]":>12}' for i in range(n)))
    lines, next_t = [head, '-' * len(head)], 0.0
    for t, meas, exact, cap in rows:
        if t < next_t - 1e-9:      # (stamps differ from the multiple by rounding)
            continue
        next_t = t + every
        pairs = [x for i in range(n) for x in (meas[i], exact[i])]
        lines.append(f'{t * 1e3:>8.1f} ' + ' '.join(f'{x * 1e6:>14.4f}' for x in pairs) + ' '
                     + ' '.join(f'{c * 1e12:>12.4f}' for c in cap))
    return '\n'.join(lines)


def _stamp(msg: JointState) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def format_response(samples: list[tuple[float, list[float]]], every: float = 0.0) -> str:
    """One row per state of the step response (strokes in µm), or with ``every`` > 0 at
    most one per ``every`` seconds of simulated time."""
    if not samples:
        return 'no states after the step'
    n = len(samples[0][1])
    head = f"{'t [ms]':>8} " + ' '.join(f'{"stroke " + str(i + 1) + " [µm]":>16}'
                                          for i in range(n))
    lines, next_t = [head, '-' * len(head)], 0.0
    for t, s in samples:
        if t >= next_t:
            lines.append(f'{t * 1e3:>8.1f} ' + ' '.join(f'{x * 1e6:>16.4f}' for x in s))
            next_t = t + every
    return '\n'.join(lines)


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
    p.add_argument('--step', metavar='V1,V2,...',
                   help='send this voltage step [V] to a twin in time and print its response')
    p.add_argument('--measured', action='store_true',
                   help='with --step: print the measured strokes and capacitances (the '
                        "twin's sensors, at its sensor_rate) beside the exact strokes")
    p.add_argument('--every', type=float, default=0.0, metavar='S',
                   help='with --step: a row every S seconds of simulated time (default: '
                        'every step the twin published)')
    args = p.parse_args(argv)
    step = None
    if args.step is not None:
        try:
            step = [float(x) for x in args.step.split(',')]
        except ValueError:
            print(f'controller: --step {shown(args.step, 80)}: expected comma-separated volts',
                  file=sys.stderr)
            return 2
    if args.measured and step is None:
        print('controller: --measured reads a step response: give --step V1,V2,...',
              file=sys.stderr)
        return 2
    if not args.every >= 0:
        print(f'controller: --every {args.every!r}: must be >= 0 seconds', file=sys.stderr)
        return 2
    from .env import ensure_loopback
    ensure_loopback()
    rclpy.init()
    node = ScriptedController(args.node)
    try:
        if not node.wait_for_twin(args.subscribers, args.timeout):
            print(f'controller: the twin {args.node} did not appear within {args.timeout} s',
                  file=sys.stderr)
            return 1
        if step is not None:
            samples = node.step_response(step, args.hold)
            text = (format_measured(measured_response(node, samples), args.every)
                    if args.measured else format_response(samples, args.every))
            print(text, flush=True)
        else:
            steps = node.run(script(args.taxels, args.max_voltage), args.hold)
            print(format_table(steps), flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
