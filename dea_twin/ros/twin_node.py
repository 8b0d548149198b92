"""The ``dea_twin`` node: a thin ROS 2 adapter over :class:`dea_twin.Twin`.

    dea-twin run config/three_taxel.yaml [--ros-args -r __ns:=/left ...]
    ros2 run dea_twin twin_node --ros-args --params-file config/three_taxel.yaml

Commands arrive on ``~/activation``, ``~/voltage`` (Float64MultiArray, N values)
and ``~/taxel_commands`` (JointState, names ``taxel_i``; position = activation or
effort = voltage, the other taxels keep their last command). A subscription
callback only validates a command and stores it as *the* pending one; one solver
thread takes the newest pending command, solves and publishes. A command that
was still pending when a newer one arrived is counted as coalesced, so
received = solved + coalesced + refused (+ 1 while one is pending).

Topics, types and QoS: :mod:`dea_twin.ros.topics` and docs/ROS.md.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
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
    received: float          # time.monotonic() when it arrived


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
        self._lock = threading.Lock()           # guards the twin
        self._cond = threading.Condition()      # guards _pending, _counters, _running
        self._pending: Command | None = None
        self._counters = Counters()
        self._running = True
        self._level, self._summary, self._last_error = 'OK', 'reference state solved', ''
        self._last_command: Command | None = None

        scene = self._declare_scene()
        self._twin = Twin(scene)
        # One warm solve before any subscription: it compiles (or loads from the
        # cache) the fast path's kernels, so the first command is not the one to
        # pay for it. Twin.solve leaves the twin as it is.
        self._twin.solve(self._twin.state.activation, self._twin.state.q)
        self._names = [f'taxel_{i + 1}' for i in range(scene.n)]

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

        qos = TOPIC_BY_NAME['~/activation'].qos
        self.create_subscription(Float64MultiArray, '~/activation', self._on_activation, qos)
        self.create_subscription(Float64MultiArray, '~/voltage', self._on_voltage, qos)
        self.create_subscription(JointState, '~/taxel_commands', self._on_taxel_command, qos)

        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._heartbeat = self.create_timer(1.0 / scene.publish_rate, self._on_heartbeat)
        self._solver = threading.Thread(target=self._solve_loop, name='dea_twin_solver',
                                        daemon=True)
        self._solver.start()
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
        try:
            with self._lock:
                old_rate = self._twin.scene.publish_rate
                state = self._twin.reconfigure(**changes)
                rate = self._twin.scene.publish_rate
        except DeaTwinError as e:
            self.get_logger().warning(f'parameter change {changes} rejected: {e}')
            return SetParametersResult(successful=False, reason=str(e))
        with self._cond:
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
        self._accept(lambda: self._twin.command(activation=convert.multiarray_values(msg)))

    def _on_voltage(self, msg: Float64MultiArray) -> None:
        self._accept(lambda: self._twin.command(voltage=convert.multiarray_values(msg)))

    def _on_taxel_command(self, msg: JointState) -> None:
        def parse():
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
        self._accept(parse)

    def _accept(self, parse) -> None:
        """Validate a command (parse() -> (activation, voltage)) and make it the pending one."""
        now = time.monotonic()
        try:
            a, v = parse()
        except CommandError as e:
            with self._cond:
                self._counters.received += 1
                self._counters.refused += 1
                self._set_health('ERROR' if self._level == 'ERROR' else 'WARN',
                                 f'command refused: {e}', error=f'command refused: {e}')
            self.get_logger().warning(f'command refused: {e}', throttle_duration_sec=1.0)
            return
        cmd = Command(a, v, now)
        with self._cond:
            self._counters.received += 1
            if self._pending is not None:
                self._counters.coalesced += 1
            self._pending = cmd
            self._last_command = cmd
            self._cond.notify()

    def _solve_loop(self) -> None:
        """The one solver: take the newest pending command, solve, publish."""
        while True:
            with self._cond:
                while self._pending is None and self._running:
                    self._cond.wait()
                if not self._running:
                    return
                cmd, self._pending = self._pending, None
            try:
                with self._lock:
                    if cmd.voltage is not None:
                        state = self._twin.update(voltage=cmd.voltage)
                    else:
                        state = self._twin.update(activation=cmd.activation)
            except CommandError as e:   # the scene changed after validation (e.g. max_voltage)
                with self._cond:
                    self._counters.refused += 1
                    self._set_health('WARN', f'command refused: {e}', error=f'command refused: {e}')
                self.get_logger().warning(f'command refused: {e}', throttle_duration_sec=1.0)
                continue
            with self._cond:
                self._counters.solved += 1
                if state.ok and state.snap is not None:
                    self._set_health('OK', f'snap-through: the spacers jumped '
                                           f'{state.snap.jump * 1e3:.3g} mm to another stable branch')
                elif state.ok:
                    self._set_health('OK', f'solved in {state.iterations} iterations')
                elif state.status in APPROXIMATE:
                    self._set_health('WARN', f'not a verified equilibrium: {state.message} '
                                             f"(fidelity '{self._twin.scene.fidelity}')")
                else:
                    self._counters.failed += 1
                    why = (f'solve failed ({state.status}): {state.message}; '
                           'the previous state stands')
                    self._set_health('ERROR', why, error=why)
            self._last_solve = state
            try:
                if state.ok or state.status in APPROXIMATE:
                    # An approximation the scene asked for is shown, flagged WARN in
                    # /diagnostics; a failed solve never is.
                    self._shown = state
                    self._publish_state(state)
                else:
                    self.get_logger().error(self._summary, throttle_duration_sec=1.0)
                    self._publish_diagnostics(state)
            except Exception:   # the context is shutting down
                if self._running:
                    raise
                return

    # -- output ---------------------------------------------------------------------
    def _set_health(self, level: str, summary: str, error: str | None = None) -> None:
        self._level, self._summary = level, summary
        if error is not None:
            self._last_error = error

    def _on_heartbeat(self) -> None:
        self._publish_state(self._shown)

    def _publish_state(self, state: State) -> None:
        """Publish a state (verified, or an approximation flagged in the diagnostics) on
        every output topic, then diagnostics."""
        stamp = self.get_clock().now().to_msg()
        # A topic nobody subscribes to is skipped: building and serialising its
        # message (the markers above all) is most of the node's time per state.
        # A subscriber that joins later has the state at the next heartbeat.
        outputs = (
            (self._pub_poses, lambda: convert.pose_array(state, stamp)),
            (self._pub_strokes, lambda: convert.array_msg(state.stroke)),
            (self._pub_joints, lambda: convert.joint_states(state, stamp)),
            (self._pub_capacitance, lambda: convert.array_msg(state.capacitance)),
            (self._pub_markers,
             lambda: convert.markers(state, self._twin.geometry.bias_anchor, stamp)),
        )
        for pub, build in outputs:
            if pub.get_subscription_count():
                pub.publish(build())
        self._publish_diagnostics(getattr(self, '_last_solve', state))

    def _publish_diagnostics(self, state: State) -> None:
        with self._cond:
            c = self._counters
            values = {
                'converged': state.converged, 'stable': state.stable,
                'iterations': state.iterations, 'residual': f'{state.residual:.6g}',
                'solve_time': f'{state.solve_time:.6g}', 'status': state.status,
                'commands_received': c.received, 'commands_solved': c.solved,
                'commands_coalesced': c.coalesced, 'commands_refused': c.refused,
                'commands_pending': int(self._pending is not None),
                'solves_failed': c.failed, 'reconfigured': c.reconfigured,
                'snap_throughs': len(self._twin.events),
                'last_error': self._last_error,
            }
            level, summary = self._level, self._summary
        stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(convert.diagnostics(f'{self.get_name()}: twin', level, summary,
                                                   values, stamp))

    @property
    def counters(self) -> Counters:
        with self._cond:
            return Counters(**vars(self._counters))

    def stop(self) -> None:
        """Stop the solver thread (before destroying the node)."""
        with self._cond:
            self._running = False
            self._cond.notify_all()
        self._solver.join(timeout=5.0)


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
            node.stop()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
