"""The ``dea_twin`` node: a thin ROS 2 adapter over :class:`dea_twin.Twin`.

    dea-twin run config/three_taxel.yaml [--ros-args -r __ns:=/left ...]
    ros2 run dea_twin twin_node --ros-args --params-file config/three_taxel.yaml

Commands arrive on ``~/activation``, ``~/voltage`` (Float64MultiArray, N values)
and ``~/taxel_commands`` (JointState, names ``taxel_i``; position = activation or
effort = voltage, the other taxels keep their last command). The callback solves
in the executor's thread, newest wins: it first takes every command that queued up
on the same topic while the last one was solved (each is validated and counted),
solves only the newest valid one and publishes. So received = solved + coalesced +
refused, and a slow solve never builds a backlog.

Topics, types and QoS: :mod:`dea_twin.ros.topics` and docs/ROS.md.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.subscription import Subscription
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ..model.errors import CommandError, DeaTwinError
from ..model.fidelity import APPROXIMATE
from ..model.scene import KEY_BY_NAME, KEYS, NODE_NAME, Scene
from ..model.twin import State, Twin
from . import convert
from .params import descriptor, to_scene_value
from .topics import TOPIC_BY_NAME


@dataclass
class Command:
    """One validated command: activations (N,) and, for a voltage command, voltages (N,)."""

    activation: np.ndarray
    voltage: np.ndarray | None


@dataclass
class Counters:
    received: int = 0
    solved: int = 0          # solves run (ok or not)
    coalesced: int = 0       # superseded by a newer command before being solved
    refused: int = 0
    failed: int = 0          # solves that did not end in a verified equilibrium
    reconfigured: int = 0


class TwinNode(Node):
    """The digital twin of a DEA array as a ROS 2 node."""

    def __init__(self, *, node_name: str = NODE_NAME, **kwargs: Any):
        super().__init__(node_name, **kwargs)
        # Guards the twin, the counters and the health under a multi-threaded executor
        # (re-entrant: a callback that holds it publishes, and publishing takes it).
        self._lock = threading.RLock()
        self._counters = Counters()
        self._level, self._summary, self._last_error = 'OK', 'reference state solved', ''
        self._last_command: Command | None = None
        self._kind = 'verified'             # of the last state solved
        self._told = ('OK', 'verified')     # (level, kind) last published in /diagnostics

        scene = self._declare_scene()
        self._twin = Twin(scene)
        # One warm solve before any subscription: it compiles (or loads from the
        # cache) the fast path's kernels, so the first command is not the one to
        # pay for it. Twin.solve leaves the twin as it is.
        self._twin.solve(self._twin.state.activation, self._twin.state.q)

        pub = lambda name, t: self.create_publisher(t, name, TOPIC_BY_NAME[name].qos)  # noqa: E731
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from visualization_msgs.msg import MarkerArray
        self._pub_poses = pub('~/spacer_poses', PoseArray)
        self._pub_strokes = pub('~/strokes', Float64MultiArray)
        self._pub_joints = pub('~/joint_states', JointState)
        self._pub_capacitance = pub('~/capacitance', Float64MultiArray)
        self._pub_markers = pub('~/markers', MarkerArray)
        self._pub_diag = pub('/diagnostics', DiagnosticArray)
        self._outputs = (    # (publisher, needs a stamp, build(state, stamp) -> message)
            (self._pub_poses, True, convert.pose_array),
            (self._pub_strokes, False, lambda st, _: convert.array_msg(st.stroke)),
            (self._pub_joints, True, convert.joint_states),
            (self._pub_capacitance, False, lambda st, _: convert.array_msg(st.capacitance)),
            (self._pub_markers, True, convert.markers),
        )

        qos = TOPIC_BY_NAME['~/activation'].qos
        self._command_subs = {
            '~/activation': self.create_subscription(
                Float64MultiArray, '~/activation', self._on_activation, qos),
            '~/voltage': self.create_subscription(
                Float64MultiArray, '~/voltage', self._on_voltage, qos),
            '~/taxel_commands': self.create_subscription(
                JointState, '~/taxel_commands', self._on_taxel_command, qos),
        }

        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._heartbeat = self.create_timer(1.0 / scene.publish_rate, self._on_heartbeat)
        self._shown = self._twin.state      # what the heartbeat repeats
        self._publish_state(self._shown)
        self.get_logger().info(
            f'{scene.n} taxels, reference solved in {self._twin.reference.iterations} iterations; '
            f'commands on {self.resolve_topic_name("~/activation")}')

    # -- parameters -------------------------------------------------------------
    def _declare_scene(self) -> Scene:
        """Declare every scene key (overridden by --params-file) and build the Scene."""
        self.declare_parameters('', [(k.name, k.default, descriptor(k)) for k in KEYS])
        declared = set(self._parameters)
        unknown = sorted(set(getattr(self, '_parameter_overrides', {})) - declared)
        if unknown:
            Scene.from_params({u: 0 for u in unknown[:1]})   # raises SceneError with a hint
        values = {k.name: to_scene_value(self.get_parameter(k.name).value) for k in KEYS}
        return Scene.from_params(values)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: to_scene_value(p.value) for p in params if p.name in KEY_BY_NAME}
        if not changes:
            return SetParametersResult(successful=True)
        with self._lock:
            try:
                old_rate = self._twin.scene.publish_rate
                state = self._twin.reconfigure(**changes)
                rate = self._twin.scene.publish_rate
            except DeaTwinError as e:
                self.get_logger().warning(f'parameter change {changes} rejected: {e}')
                return SetParametersResult(successful=False, reason=str(e))
            self._counters.reconfigured += 1
            self._set_health('OK', f'reconfigured: {", ".join(sorted(changes))}')
            if rate != old_rate:
                self._heartbeat.cancel()
                self.destroy_timer(self._heartbeat)
                self._heartbeat = self.create_timer(1.0 / rate, self._on_heartbeat)
            self._shown = state
            self._publish_state(state)
        return SetParametersResult(successful=True)

    # -- commands -----------------------------------------------------------------
    def _on_activation(self, msg: Float64MultiArray) -> None:
        self._serve('~/activation', msg)

    def _on_voltage(self, msg: Float64MultiArray) -> None:
        self._serve('~/voltage', msg)

    def _on_taxel_command(self, msg: JointState) -> None:
        self._serve('~/taxel_commands', msg)

    def _serve(self, topic: str, msg: Any) -> None:
        """Validate ``msg`` and every newer command queued on ``topic``; solve the newest."""
        with self._lock:
            cmd = self._accept(topic, msg)
            for newer in _queued(self._command_subs[topic]):
                c = self._accept(topic, newer)
                if c is not None:
                    if cmd is not None:
                        self._counters.coalesced += 1
                    cmd = c
            if cmd is not None:
                self._solve(cmd)
            elif (self._level, self._kind) != self._told:   # only refusals, and they are news
                self._publish_diagnostics(getattr(self, '_last_solve', self._shown))

    def _parse(self, topic: str, msg: Any) -> tuple[np.ndarray, np.ndarray | None]:
        """(activation (N,), voltage (N,) or None) of a command message; CommandError if bad."""
        if topic == '~/activation':
            return self._twin.command(activation=convert.multiarray_values(msg))
        if topic == '~/voltage':
            return self._twin.command(voltage=convert.multiarray_values(msg))
        kind, values = convert.taxel_command(msg, self._twin.scene.n)
        base = self._last_command
        scene = self._twin.scene
        if kind == 'activation':
            a = np.zeros(scene.n) if base is None else base.activation.copy()
            a[list(values)] = list(values.values())
            return self._twin.command(activation=a)
        if base is None:
            v = np.zeros(scene.n)
        elif base.voltage is not None:
            v = base.voltage.copy()
        else:  # the voltage equivalent of the last activation command
            v = scene.full_activation_voltage * np.sqrt(base.activation)
        v[list(values)] = list(values.values())
        return self._twin.command(voltage=v)

    def _accept(self, topic: str, msg: Any) -> Command | None:
        """Count and validate one command message; None (counted refused) when it is bad."""
        self._counters.received += 1
        try:
            a, v = self._parse(topic, msg)
        except CommandError as e:
            self._refuse(e)
            return None
        self._last_command = Command(a, v)
        return self._last_command

    def _refuse(self, e: CommandError) -> None:
        self._counters.refused += 1
        self._set_health('ERROR' if self._level == 'ERROR' else 'WARN',
                         f'command refused: {e}', error=f'command refused: {e}')
        self.get_logger().warning(f'command refused: {e}', throttle_duration_sec=1.0)

    def _solve(self, cmd: Command) -> None:
        """Solve one validated command, warm-started, and publish what it gives."""
        state = self._twin.follow(cmd.activation, cmd.voltage)
        self._counters.solved += 1
        if state.ok and state.snap is not None:
            kind = 'snap-through'
            self._set_health('OK', f'snap-through: the spacers jumped '
                                   f'{state.snap.jump * 1e3:.3g} mm to another stable branch')
        elif state.ok:
            kind = 'verified'
            self._set_health('OK', f'solved in {state.iterations} iterations')
        elif state.status in APPROXIMATE:
            kind = 'approximate'
            self._set_health('WARN', f'not a verified equilibrium: {state.message} '
                                     f"(fidelity '{self._twin.scene.fidelity}')")
        else:
            kind = 'failed'
            self._counters.failed += 1
            why = f'solve failed ({state.status}): {state.message}; the previous state stands'
            self._set_health('ERROR', why, error=why)
            self.get_logger().error(why, throttle_duration_sec=1.0)
        self._last_solve, self._kind = state, kind
        # Diagnostics go out with a state when they say something new (another level or
        # kind of state; every snap-through and failure), else at the heartbeat: at a
        # 1 kHz command rate a DiagnosticArray per state would cost more than the solve.
        news = (self._level, kind) != self._told or kind in ('snap-through', 'failed')
        if kind == 'failed':
            self._publish_diagnostics(state)
        else:
            # An approximation the scene asked for is shown, flagged WARN in
            # /diagnostics; a failed solve never is.
            self._shown = state
            self._publish_state(state, diagnostics=news)

    # -- output ---------------------------------------------------------------------
    def _set_health(self, level: str, summary: str, error: str | None = None) -> None:
        self._level, self._summary = level, summary
        if error is not None:
            self._last_error = error

    def _on_heartbeat(self) -> None:
        with self._lock:
            self._publish_state(self._shown)

    def _publish_state(self, state: State, diagnostics: bool = True) -> None:
        """Publish a state (verified, or an approximation flagged in the diagnostics) on
        every output topic, then (unless ``diagnostics`` is False) the diagnostics."""
        # A topic nobody subscribes to is skipped: building and serialising its
        # message (the markers above all) is most of the node's time per state, and
        # the State computes points and capacitance only when asked. A subscriber
        # that joins later has the state at the next heartbeat.
        stamp = None
        for pub, stamped, build in self._outputs:
            if pub.get_subscription_count():
                if stamped and stamp is None:
                    stamp = self.get_clock().now().to_msg()
                pub.publish(build(state, stamp))
        if diagnostics:
            self._publish_diagnostics(getattr(self, '_last_solve', state))

    def _publish_diagnostics(self, state: State) -> None:
        with self._lock:
            c = self._counters
            values = {
                'converged': state.converged, 'stable': state.stable,
                'iterations': state.iterations, 'residual': f'{state.residual:.6g}',
                'solve_time': f'{state.solve_time:.6g}', 'status': state.status,
                'commands_received': c.received, 'commands_solved': c.solved,
                'commands_coalesced': c.coalesced, 'commands_refused': c.refused,
                'solves_failed': c.failed, 'reconfigured': c.reconfigured,
                'snap_throughs': len(self._twin.events),
                'last_error': self._last_error,
            }
            level, summary = self._level, self._summary
            self._told = (level, self._kind)
        stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(convert.diagnostics(f'{self.get_name()}: twin', level, summary,
                                                   values, stamp))

    @property
    def counters(self) -> Counters:
        with self._lock:
            return Counters(**vars(self._counters))


def _queued(sub: Subscription) -> Iterator[Any]:
    """The messages waiting on ``sub``, oldest first, taken as rclpy's executor takes them.

    At most the QoS depth of them: the queue cannot hold more, so a publisher faster
    than the take loop cannot keep this callback from returning.
    """
    for _ in range(sub.qos_profile.depth):
        try:
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
        except InvalidHandle:       # destroyed meanwhile (shutdown), as rclpy handles it
            return
        if taken is None:
            return
        yield taken[0]


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; returns the exit code."""
    from .env import ensure_loopback
    try:
        ensure_loopback()
    except DeaTwinError as e:
        print(f'twin_node: error: {e}', file=sys.stderr)
        return 2
    node = None
    try:
        rclpy.init(args=args)
        node = TwinNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except DeaTwinError as e:
        print(f'twin_node: error: {e}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
