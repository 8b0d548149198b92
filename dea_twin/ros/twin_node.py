"""The ``dea_twin`` node: a thin ROS 2 adapter over :class:`dea_twin.Twin`.

    dea-twin run config/three_taxel.yaml [--ros-args -r __ns:=/left ...]
    ros2 run dea_twin twin_node --ros-args --params-file config/three_taxel.yaml

Commands arrive on ``~/activation``, ``~/voltage`` (Float64MultiArray, N values)
and ``~/taxel_commands`` (JointState, joints ``taxel_i``; the field the parameter
``command_interface`` names carries the command: effort = voltage [V] by default,
position = activation; the other taxels keep their last command). ``~/joint_states``
gives each taxel as a prismatic joint: position = stroke [m], velocity = stroke rate
[m/s], effort = DE voltage [V], so ros2_control's topic bridge
(``topic_based_ros2_control``, URDF from ``dea-twin urdf``) drives it. ``~/reset``
(std_srvs/Trigger) returns to the reference state (c). With ``dynamics`` not
'static' the node is a twin in time (:mod:`dea_twin.ros.timing`): a timer advances it
in batches of ``time_step`` steps (one ``Twin.advance`` per step), commands are held
from the next batch's first step, and every step is published as it is made on the
control outputs (``~/joint_states``, ``~/strokes``, ``~/capacitance`` and their stamped
forms), stamped with its simulated time; with ``lockstep`` there is no timer and each
command message is one step. The view outputs (``~/spacer_poses``, ``~/markers``) go
at ``view_rate``, ``/diagnostics`` at 1 Hz and at once on news. In a static twin the
callback solves
in the executor's thread, newest wins: it first takes every command that queued up
on the same topic while the last one was solved (each is validated and counted),
solves only the newest valid one and publishes. So received = solved + coalesced +
refused, and a slow solve never builds a backlog.

Topics, types and QoS: :mod:`dea_twin.ros.topics` and docs/ROS.md.
"""

from __future__ import annotations

import gc
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidHandle, ParameterException
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from ..model.command import Command
from ..model.errors import CommandError, DeaTwinError, SceneError
from ..model.scene import KEY_BY_NAME, KEYS, NODE_NAME, Scene
from ..model.text import one_line, shown_text
from ..model import warmup
from ..model.twin import State, Twin
from . import commands, convert
from .health import Counters, Health, behind, physical, solve_values, time_values
from .params import (check_node_scene, descriptor, fault_texts, heartbeat_period,
                     node_arguments, to_scene_value)
from .taxel_health import TaxelBoard
from .timing import Hold, Pace, RateMeter, SensorSchedule, next_time, step_period
from .topics import CLOCK_QOS, CLOCK_TOPIC, RESET_SERVICE, TOPIC_BY_NAME

# /diagnostics period [s] (and at once on news): the diagnostic_aggregator's 1 Hz. At
# publish_rate it went out ~450 times a second at 1 kHz (issue 19), each costing more
# than a step.
DIAGNOSTICS_PERIOD = 1.0
# The scene keys that are lists of texts: STRING_ARRAY parameters (params.descriptor).
TEXT_LISTS = frozenset(k.name for k in KEYS if k.rule == 'faults')
# The outputs' publishers take no default event handlers. rclpy gives every publisher
# two (incompatible QoS, incompatible type), waitables the executor walks at every spin
# (the wait set, is_ready, enter and exit): 26 of the node's 32 waitables, and the four
# measured outputs' eight made a lockstep step slower with every key off (docs/ROS.md,
# "The executor's walk"). A subscriber that does not match an output is told by its own
# default handler, in its own log; the command subscriptions keep theirs.
OUTPUT_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)


class TwinNode(Node):
    """The digital twin of a DEA array as a ROS 2 node."""

    def __init__(self, *, node_name: str = NODE_NAME, **kwargs: Any):
        super().__init__(node_name, **kwargs)
        # Guards the twin, the counters and the health under a multi-threaded executor
        # (re-entrant: a callback that holds it publishes, and publishing takes it).
        self._lock = threading.RLock()
        self._counters, self._health = Counters(), Health()
        self._last_command: Command | None = None
        self._fqn = self.get_fully_qualified_name()   # e.g. '/left/dea_twin'
        scene = self._declare_scene()
        check_node_scene(scene, bool(self.get_parameter('use_sim_time').value))
        self._twin = _ready_twin(scene, self.get_logger())
        self._make_outputs(scene)
        self._make_inputs()
        self._make_timers(scene)
        self._last_solve = self._shown
        self._health.kind = self._assess(self._shown, 'reference state solved')
        self._publish_state(self._shown)
        self.get_logger().info(
            f'{scene.n} taxels, reference solved in {self._twin.reference.iterations} iterations; '
            f'commands on {self.resolve_topic_name("~/activation")}')

    def _make_outputs(self, scene: Scene) -> None:
        """The publishers: /diagnostics, the control and view outputs, /clock."""
        pub = lambda name, t: self._output(t, name, TOPIC_BY_NAME[name].qos)  # noqa: E731
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from visualization_msgs.msg import MarkerArray
        self._pub_diag = pub('/diagnostics', DiagnosticArray)
        self._board = TaxelBoard()         # the taxels' statuses (taxel_health)
        self._taxel_msgs: list = []        # ... as DiagnosticStatus, built on change
        # (publisher, build(state, stamp) -> message). The control outputs go out with
        # every state (a twin in time: every step); the view outputs at view_rate.
        self._control = (
            (pub('~/strokes', Float64MultiArray), lambda st, _: convert.array_msg(st.stroke)),
            (pub('~/strokes_stamped', JointState),
             lambda st, stamp: convert.stamped_values(st.stroke, stamp)),
            (pub('~/joint_states', JointState), convert.joint_states),
            (pub('~/capacitance', Float64MultiArray),
             lambda st, _: convert.array_msg(st.capacitance)),
            (pub('~/capacitance_stamped', JointState),
             lambda st, stamp: convert.stamped_values(st.capacitance, stamp)),
        )
        # The measured outputs (MODEL.md 12) at sensor_rate (SensorSchedule).
        self._measured = (
            (pub('~/measured/capacitance', Float64MultiArray),
             lambda st, _: convert.array_msg(st.measured_capacitance)),
            (pub('~/measured/strokes', Float64MultiArray),
             lambda st, _: convert.array_msg(st.measured_stroke)),
            (pub('~/measured/joint_states', JointState),
             lambda st, stamp: convert.stamped_values(st.measured_stroke, stamp)),
            (pub('~/measured/capacitance_stamped', JointState),
             lambda st, stamp: convert.stamped_values(st.measured_capacitance, stamp)),
        )
        self._sensor_listeners: list = []    # the measured outputs listened to (_listen)
        self._view = ((pub('~/spacer_poses', PoseArray), convert.pose_array),
                      (pub('~/markers', MarkerArray), convert.markers))
        self._pub_clock = None      # the twin as the clock source
        if scene.publish_clock:
            from rosgraph_msgs.msg import Clock
            self._clock_msg = Clock
            self._pub_clock = self._output(Clock, CLOCK_TOPIC, CLOCK_QOS)

    def _output(self, msg_type: type, name: str, qos: QoSProfile) -> Publisher:
        """A publisher of the node's outputs, without rclpy's default event handlers
        (OUTPUT_EVENTS: two waitables per publisher that every spin of the executor walks;
        the subscriber's own handler still logs an incompatible QoS)."""
        return self.create_publisher(msg_type, name, qos, event_callbacks=OUTPUT_EVENTS)

    def _make_inputs(self) -> None:
        """The command subscriptions, ~/reset and the live parameter changes."""
        qos = TOPIC_BY_NAME['~/activation'].qos
        self._command_subs = {
            '~/activation': self.create_subscription(
                Float64MultiArray, '~/activation', self._on_activation, qos),
            '~/voltage': self.create_subscription(
                Float64MultiArray, '~/voltage', self._on_voltage, qos),
            '~/taxel_commands': self.create_subscription(
                JointState, '~/taxel_commands', self._on_taxel_command, qos),
        }
        self._reset_service = self.create_service(Trigger, RESET_SERVICE, self._on_reset)
        self.add_pre_set_parameters_callback(self._typed_parameters)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _make_timers(self, scene: Scene) -> None:
        """The heartbeat, view and diagnostics timers, and the twin in time: the held
        command, the pace of its steps and their timer (:meth:`_configure_stepping`)."""
        self._hold, self._meter, self._pace = Hold(), RateMeter(), Pace()
        self._stepper = None
        self._epoch_ns: int | None = None   # ROS time [ns] of simulated t = 0
        self._heartbeat = self.create_timer(heartbeat_period(scene.publish_rate),
                                            self._on_heartbeat)
        self._shown = self._twin.state      # what the heartbeat and the view timer show
        self._viewed: tuple[State | None, float] = (None, 0.0)  # (state, monotonic [s]) last viewed
        self._view_timer = self.create_timer(1.0 / scene.view_rate, self._on_view)
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD, self._on_diagnostics)
        self._sensor = SensorSchedule(scene.sensor_rate)
        self._sensor_timer = None           # a static twin's measured outputs at sensor_rate
        self._configure_stepping()

    # -- parameters -------------------------------------------------------------
    def _declare_scene(self) -> Scene:
        """Declare every scene key (overridden by --params-file) and build the Scene."""
        try:
            # A list of texts is declared by its type (STRING_ARRAY): rclpy would type
            # its empty default as BYTE_ARRAY. Without an override it is then unset, and
            # set to its default here.
            self.declare_parameters('', [
                (k.name, Parameter.Type.STRING_ARRAY if k.name in TEXT_LISTS else k.default,
                 descriptor(k)) for k in KEYS])
            for name in TEXT_LISTS:
                if self._parameters[name].type_ == Parameter.Type.NOT_SET:
                    self.set_parameters([Parameter(name, Parameter.Type.STRING_ARRAY,
                                                   fault_texts(KEY_BY_NAME[name].default))])
        except ParameterException as e:     # an override outside a descriptor's range
            raise SceneError(one_line(e, 300)) from None
        declared = set(self._parameters)
        unknown = sorted(set(getattr(self, '_parameter_overrides', {})) - declared)
        if unknown:
            Scene.from_params({u: 0 for u in unknown[:1]})   # raises SceneError with a hint
        values = {k.name: to_scene_value(self.get_parameter(k.name).value) for k in KEYS}
        return Scene.from_params(values)

    @staticmethod
    def _typed_parameters(params: list[Parameter]) -> list[Parameter]:
        """Before rclpy checks the types: a list-of-texts key given as an empty array of
        any type (rclpy types [] as BYTE_ARRAY, ``ros2 param set`` as BOOL_ARRAY) or as
        one text becomes its STRING_ARRAY (:func:`params.fault_texts`); anything else
        is left for rclpy to refuse by type."""
        out = []
        for p in params:
            if p.name in TEXT_LISTS and p.type_ != Parameter.Type.STRING_ARRAY:
                texts = fault_texts(p.value)
                if texts is not None:
                    p = Parameter(p.name, Parameter.Type.STRING_ARRAY, texts)
            out.append(p)
        return out

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: to_scene_value(p.value) for p in params if p.name in KEY_BY_NAME}
        sim_time = [bool(p.value) for p in params if p.name == 'use_sim_time']
        if not changes and not sim_time:
            return SetParametersResult(successful=True)
        with self._lock:
            try:
                old_rate = self._twin.scene.publish_rate
                # Checked before anything changes, by the start-up's own checks.
                new_scene = self._twin.scene.replace(**changes)
                period = heartbeat_period(new_scene.publish_rate)
                check_node_scene(new_scene, sim_time[-1] if sim_time
                                 else bool(self.get_parameter('use_sim_time').value))
                if not changes:
                    return SetParametersResult(successful=True)
                state = self._twin.reconfigure(**changes)   # at the same time (Twin.reconfigure)
                rate = self._twin.scene.publish_rate
            except DeaTwinError as e:
                text = ' '.join(str(e).split())
                self.get_logger().warning(f'parameter change rejected: {shown_text(text, 300)}')
                return SetParametersResult(successful=False, reason=text)
            self._counters.reconfigured += 1
            if rate != old_rate:
                self._heartbeat.cancel()
                self.destroy_timer(self._heartbeat)
                self._heartbeat = self.create_timer(period, self._on_heartbeat)
            if changes.keys() & {'dynamics', 'time_step', 'real_time_factor', 'sensor_rate'}:
                self._configure_stepping()
            self._shown = self._last_solve = state
            self._health.kind = self._assess(state, f'reconfigured: {", ".join(sorted(changes))}')
            self._publish_state(state)
        return SetParametersResult(successful=True)

    # -- time ---------------------------------------------------------------------------
    @property
    def _dynamic(self) -> bool:
        return self._twin.scene.dynamics != 'static'

    @property
    def _lockstep(self) -> bool:
        """A twin in time driven by its commands: one time_step per command message."""
        return self._dynamic and bool(self._twin.scene.lockstep)

    def _configure_stepping(self) -> None:
        """(Re)make the step timer for the scene: every time_step / real_time_factor in ROS
        time, at most every STEP_PERIOD_FLOOR (timing.step_period), each call a batch."""
        if self._stepper is not None:
            self._stepper.cancel()
            self.destroy_timer(self._stepper)
            self._stepper = None
        self._meter.clear()
        self._configure_sensors()
        if not self._dynamic:
            self._heartbeat.reset()     # (a twin in time cancels it: _on_heartbeat)
            return
        scene = self._twin.scene
        if self._hold.command is None:
            # A static twin turned dynamic goes on holding its last command.
            self._hold.command = self._last_command
        if self._epoch_ns is None:
            # The twin as clock source starts its clock at 0, as Gazebo does; otherwise
            # simulated time runs from now on the node's clock.
            self._epoch_ns = (0 if self._pub_clock is not None
                              else self.get_clock().now().nanoseconds
                              - int(round(self._twin.state.t * 1e9)))
        self._pace.start(self.get_clock().now().nanoseconds, self._twin.state.t)
        if self._lockstep:
            return      # the commands step the twin (_serve), no timer
        self._stepper = self.create_timer(step_period(scene.time_step, scene.real_time_factor),
                                          self._on_step)

    def _configure_sensors(self) -> None:
        """The measured outputs' schedule for the scene's sensor_rate: a twin in time
        samples its states at that rate of simulated time (SensorSchedule); a static
        twin publishes them with its control outputs (rate 0) or on a timer at the rate."""
        rate = self._twin.scene.sensor_rate
        self._sensor.restart(rate)
        if self._sensor_timer is not None:
            self._sensor_timer.cancel()
            self.destroy_timer(self._sensor_timer)
            self._sensor_timer = None
        if not self._dynamic and rate > 0:
            self._sensor_timer = self.create_timer(1.0 / rate, self._on_sensor)

    def _on_sensor(self) -> None:
        """A static twin's measured outputs at sensor_rate: the state shown."""
        with self._lock:
            if not self._dynamic:
                self._publish_measured(self._shown, self._state_stamp(self._shown))

    def _on_step(self) -> None:
        """Advance the twin by a batch of time_steps (:class:`~dea_twin.ros.timing.Pace`:
        the steps due, at most what a callback's budget allows) with the held command
        (zero-order hold: a command taken since the last batch acts from its first step)."""
        with self._lock:
            twin = self._twin
            scene = twin.scene
            steps = self._pace.steps(self.get_clock().now().nanoseconds, twin.state.t,
                                     scene.time_step, scene.real_time_factor)
            if steps > 0:
                self._advance(steps)

    def _advance(self, steps: int) -> None:
        """Advance ``steps`` time_steps with the held command, every step published once
        the batch is integrated (:meth:`_integrate`), then set the health from the last."""
        with self._lock:
            twin, hold = self._twin, self._hold
            t_before = twin.state.t
            if hold.pending:
                self._counters.solved += 1
                hold.pending, hold.since, hold.failed = False, t_before, False
            state = self._integrate(steps)
            self._meter.add(self.get_clock().now().nanoseconds, twin.state.t)
            if twin.state.t > t_before:
                self._shown = twin.state      # the last good step (published already)
            kind = 'failed'
            if state is not None:
                kind = self._logged(self._health.assess_step(state, twin.scene.fidelity,
                                                             hold.refused))
            first_failure = kind == 'failed' and not hold.failed
            if kind == 'failed':
                if first_failure:
                    self._counters.failed += 1
                hold.failed = True
                if state is not None:       # its flags in the diagnostics, never shown
                    self._last_solve = state
            else:
                self._last_solve = state
            news = self._health.news(kind) or first_failure or self._taxels_changed()
            self._health.kind = kind
            if news:
                self._publish_diagnostics(self._last_solve)

    def _integrate(self, steps: int) -> State | None:
        """``steps`` calls of Twin.advance(time_step) (each to the next time of the stamps'
        nanosecond grid: :func:`~dea_twin.ros.timing.next_time`), then every good step published
        (:meth:`_publish_steps`), the whole timed to size the next batch: the last state
        (a failed one ends the batch: ok False; the good steps before it are published),
        or None (the health set to ERROR) when a step raised.

        One call per step, not one over the batch: a chain of advance calls takes the
        integrator steps one call over the same time takes (the step's state is
        interpolated in the integrator's step), so the trajectory is the same, and every
        state of the time_step grid exists to be published."""
        twin = self._twin
        held = commands.held(self._hold.command, twin.scene.n)
        h = twin.scene.time_step
        start = time.perf_counter()
        made: list[State] = []
        state = None
        try:
            for _ in range(steps):
                t = twin.state.t        # each step ends on the stamps' grid (next_time)
                state = twin.advance(next_time(t, h) - t, **held)
                if not state.ok:
                    self._pace.restart()
                    return state
                made.append(state)
        except DeaTwinError as e:     # e.g. an instantaneous pull-in, a massless scene
            self._pace.restart()      # one step at a time up to the failing one
            why = f'step failed: {e}; the previous state stands'
            self._health.set('ERROR', why, error=why)
            self.get_logger().error(why, throttle_duration_sec=1.0)
            return None
        finally:
            self._publish_steps(made)
        self._pace.spent(steps, time.perf_counter() - start)
        return state

    def _publish_steps(self, states: list[State]) -> None:
        """The steps of a batch, in order: /clock once (when the twin is the clock
        source) at the last step's time, then each step's control outputs stamped with
        its own time, so no state is ever published stamped past the clock. One /clock
        per batch, not per step: each publication costs about what a step does (~0.05
        ms, with multi-ms stalls on the loaded 2-core machine; measured), and a clock
        subscriber needs only the newest."""
        if not states:
            return
        if self._pub_clock is not None:
            self._pub_clock.publish(self._clock_msg(clock=self._stamp(states[-1].t)))
        # Who listens, asked once a batch (each ask is an rcl call); the measured
        # outputs' listeners are asked at the view rate (_on_view), so they add no call
        # to a step.
        control = [(p, b) for p, b in self._control if p.get_subscription_count()]
        measured = self._sensor_listeners
        for state in states:
            stamp = self._stamp(state.t)
            for pub, build in control:
                pub.publish(build(state, stamp))
            # (the schedule sees every state, listened to or not: the samples stay on
            # the k / sensor_rate grid when a subscriber joins)
            if self._sensor.due(state.t) and measured:
                for pub, build in measured:
                    pub.publish(build(state, stamp))

    def _stamp(self, t: float):
        """The ROS time of simulated time t [s] (a builtin_interfaces/Time)."""
        from builtin_interfaces.msg import Time
        ns = self._epoch_ns + int(round(t * 1e9))
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def _take(self, cmd: Command) -> None:
        """Hold a validated command from the next step on (a twin in time)."""
        if self._hold.pending:
            self._counters.coalesced += 1
        self._hold.command, self._hold.pending, self._hold.refused = cmd, True, False

    # -- reset ------------------------------------------------------------------------
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """~/reset: back to the reference state (c), every command 0; counters kept."""
        with self._lock:
            last = self._last_command
            state = self._twin.reset()     # at rest in (c), at the current simulated time
            if self._dynamic:
                # A command not yet stepped is dropped with the rest (counted coalesced).
                if self._hold.pending:
                    self._counters.coalesced += 1
                self._hold = Hold()
            self._last_command = None
            self._counters.resets += 1
            self._shown = self._last_solve = state
            dropped = ('no command had been given' if last is None
                       else f'the last command, {commands.describe(last)}, is dropped')
            what = (f'reset to the reference state (c): every taxel commanded 0, strokes 0; '
                    f'{dropped}; counters kept (reset {self._counters.resets})')
            self._health.kind = self._assess(state, what)
            self._publish_state(state)
        self.get_logger().info(what)
        response.success, response.message = True, what
        return response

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
            if self._lockstep:
                self._serve_lockstep(topic, msg)
                return
            cmd = self._accept(topic, msg)
            for newer in _queued(self._command_subs[topic]):
                c = self._accept(topic, newer)
                if c is not None:
                    if cmd is not None:
                        self._counters.coalesced += 1
                    cmd = c
            if cmd is not None:
                if self._dynamic:
                    self._take(cmd)
                else:
                    self._solve(cmd)
            elif self._health.news():   # only refusals, and they are news
                self._publish_diagnostics(getattr(self, '_last_solve', self._shown))

    def _serve_lockstep(self, topic: str, msg: Any) -> None:
        """Lockstep: one time_step per command message, in the order they arrive, none
        coalesced. A valid command is held from this step on (it acts on it); a refused
        one is counted and WARNed and the step holds the last good command, so a
        controller that waits for each step's state is never left waiting."""
        cmd = self._accept(topic, msg)
        if cmd is not None:
            self._take(cmd)
        self._advance(1)

    def _parse(self, topic: str, msg: Any) -> Command:
        """The validated command of a command message (:mod:`dea_twin.ros.commands`);
        CommandError if it is bad."""
        twin = self._twin
        if topic == commands.BY_TAXEL:
            kind = twin.scene.command_interface   # 'voltage' (effort) or 'activation' (position)
            sent = convert.taxel_command(msg, twin.scene.n, kind)
            return commands.merged(twin, kind, sent, self._last_command)
        return commands.whole(twin, commands.WHOLE[topic], convert.multiarray_values(msg))

    def _accept(self, topic: str, msg: Any) -> Command | None:
        """Count and validate one command message; None (counted refused) when it is bad."""
        self._counters.received += 1
        try:
            self._last_command = self._parse(topic, msg)
        except CommandError as e:
            self._refuse(e)
            return None
        return self._last_command

    def _refuse(self, e: CommandError) -> None:
        self._counters.refused += 1
        self._hold.refused = True
        self.get_logger().warning(self._health.refuse(e), throttle_duration_sec=1.0)

    def _solve(self, cmd: Command) -> None:
        """Solve one validated command, warm-started, and publish what it gives."""
        state = self._twin.follow(cmd)
        self._counters.solved += 1
        kind = self._assess(state, f'solved in {state.iterations} iterations')
        if kind == 'failed':
            self._counters.failed += 1
        self._last_solve, self._health.kind = state, kind
        # Diagnostics go out with a state when they say something new (another level or
        # kind of state; every snap-through and failure), else at the heartbeat: at a
        # 1 kHz command rate a DiagnosticArray per state would cost more than the solve.
        news = self._health.news(kind) or kind in ('snap-through', 'failed')
        if kind == 'failed':
            self._publish_diagnostics(state)
        else:
            # An approximation the scene asked for is shown, flagged WARN in
            # /diagnostics; a failed solve never is.
            self._shown = state
            self._publish_state(state, diagnostics=news)

    def _assess(self, state: State, ok_summary: str) -> str:
        """Set the health for a state (:meth:`Health.assess`, ``ok_summary`` saying what
        gave a verified state); returns its kind."""
        return self._logged(self._health.assess(state, ok_summary, self._twin.scene.fidelity))

    def _logged(self, kind: str) -> str:
        """``kind``, a failure's health logged as an error."""
        if kind == 'failed':
            self.get_logger().error(self._health.summary, throttle_duration_sec=1.0)
        return kind

    # -- output ---------------------------------------------------------------------
    def _on_heartbeat(self) -> None:
        """A static twin re-sends its control outputs at publish_rate; a twin in time
        publishes each step once, as it makes it (a re-sent state would repeat a stamp)."""
        with self._lock:
            if self._dynamic:
                # Idle in a twin in time: off until the twin is static again
                # (_configure_stepping), so it costs no executor turns (each turn of
                # rclpy's executor costs about what a step does).
                self._heartbeat.cancel()
                return
            self._publish_control(self._shown, self._state_stamp(self._shown))

    def _on_view(self) -> None:
        """The view outputs at view_rate: the newest state when it changed, else at most
        once per heartbeat period (a viewer that joins later gets it; the markers are
        latched anyway). Off the command-to-state path: at 1 kHz the markers alone cost
        more to build and serialise than a solve. A twin in time checks the validity
        rules here, on the state about to be viewed (_advance leaves them out: a step
        costs less than the check), so a non-physical state is flagged, never plain."""
        with self._lock:
            self._listen()
            state = self._shown
            health = self._health
            if self._dynamic and health.kind == 'verified' and not physical(state)[0]:
                health.kind = self._assess(state, health.summary)
            now = time.monotonic()
            last, when = self._viewed
            if state is last and now - when < 1.0 / self._twin.scene.publish_rate:
                return
            self._viewed = (state, now)
            stamp = None
            for pub, build in self._view:
                if pub.get_subscription_count():
                    stamp = stamp or self._state_stamp(state)
                    pub.publish(build(state, stamp))

    def _on_diagnostics(self) -> None:
        """/diagnostics every DIAGNOSTICS_PERIOD (and at once on news, elsewhere)."""
        self._publish_diagnostics(self._last_solve)

    def _state_stamp(self, state: State):
        """A state's stamp: its simulated time for a twin in time, else now."""
        if self._dynamic and self._epoch_ns is not None:
            return self._stamp(state.t)
        return self.get_clock().now().to_msg()

    def _publish_control(self, state: State, stamp) -> None:
        """The control outputs of one state, and its measured outputs when they are due
        (sensor_rate 0, or a twin in time at a sample time). A topic nobody subscribes
        to is skipped: building and serialising its message is most of the node's time
        per state (the State computes capacitance only when asked)."""
        for pub, build in self._control:
            if pub.get_subscription_count():
                pub.publish(build(state, stamp))
        if ((self._dynamic or self._sensor_timer is None) and self._sensor.due(state.t)
                and self._sensor_listeners):
            self._publish_measured(state, stamp)

    def _publish_measured(self, state: State, stamp) -> None:
        """The measured outputs of one state (MODEL.md 12), to the topics listened to."""
        for pub, build in self._sensor_listeners:
            pub.publish(build(state, stamp))

    def _listen(self) -> None:
        """Which measured outputs have subscribers, asked at the view rate (a subscriber
        that joins gets them from the next view tick on, at most 1 / view_rate later),
        so the measured outputs add no rcl call to a step or a solve nobody reads."""
        self._sensor_listeners = [(p, b) for p, b in self._measured if p.get_subscription_count()]

    def _publish_state(self, state: State, diagnostics: bool = True) -> None:
        """Publish a state (verified, or an approximation flagged in the diagnostics) on
        the control outputs at once (the view outputs follow at the next view tick),
        then (unless ``diagnostics`` is False) the diagnostics."""
        self._publish_control(state, self._state_stamp(state))
        if diagnostics:
            self._publish_diagnostics(getattr(self, '_last_solve', state))

    def _publish_diagnostics(self, state: State) -> None:
        """The twin's DiagnosticStatus of a state (:mod:`dea_twin.ros.health`); a twin in
        time that falls behind the factor asked says so (and logs it)."""
        with self._lock:
            twin, health = self._twin, self._health
            values = solve_values(state, self._counters, len(twin.snap_throughs),
                                  twin.scene.command_interface, health.last_error)
            self._taxels_changed()
            values.update(events=len(twin.events),
                          faults=', '.join(str(f) for f in twin.scene.faults))
            late = None
            if self._dynamic:
                scene = twin.scene
                achieved = self._meter.factor()
                values.update(time_values(scene.dynamics, twin.state.t, self._hold.since,
                                          achieved))
                # Never behind silently: simulated time runs slower (every step is
                # still published), and the log says so too.
                late = behind(achieved, scene.real_time_factor, scene.time_step,
                              bool(scene.lockstep))
                if late is not None:
                    self.get_logger().warning(f'{late}: simulated time runs slower, no '
                                              'step is skipped', throttle_duration_sec=5.0)
            level, summary = health.report(late)
        stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(convert.diagnostics(f'{self._fqn}: twin', level, summary,
                                                   values, stamp, hardware_id=self._fqn,
                                                   more=self._taxel_msgs))

    def _taxels_changed(self) -> bool:
        """Bring the taxels' statuses to the twin's time (a static twin: the faults
        without @); True when they changed (news: a fault appeared, an event came).
        Costs nothing without faults or new events."""
        twin = self._twin
        t = twin.state.t if self._dynamic else None
        if not self._board.update(twin.scene.faults, twin.events, twin.scene.n, t):
            return False
        self._taxel_msgs = convert.taxel_diagnostics(self._fqn, self._board.statuses)
        return True

    @property
    def counters(self) -> Counters:
        with self._lock:
            return Counters(**vars(self._counters))


def _ready_twin(scene: Scene, logger: Any) -> Twin:
    """The twin of ``scene`` (its reference state solved) with every compiled path loaded.

    Every compiled path a parameter can switch to (fidelity and dynamics levels,
    commands by activation and by voltage, the stepper's dense output) is loaded before
    any subscription: no command or live change waits for a compile
    (dea_twin/model/warmup.py; ~2 s from the cache, minutes without one). What exists
    then (the compiled kernels' objects: ~0.8 million after a fresh compile) stays out of
    the garbage collector's full passes: one over them paused the node for 0.2-0.35 s
    (measured; 0.03 s with numba's cache warm), long enough to miss a fifth of a second
    of heartbeats; after gc.freeze a full pass takes microseconds.
    """
    twin = Twin(scene)
    warmed = warmup.warm()
    logger.debug(f'compiled paths ready in {warmed.total:.1f} s')
    gc.collect()
    gc.freeze()
    return twin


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
    """Run the node until SIGINT/SIGTERM (exit 0, no traceback); returns the exit code.

    rclpy's signal handlers (installed by ``rclpy.init``) turn either signal into a
    shutdown of the context: ``spin`` returns with ExternalShutdownException and the
    node is destroyed. A bad scene or parameter is one line on stderr and exit 2.
    """
    from .env import ensure_loopback
    try:
        ensure_loopback()
    except DeaTwinError as e:
        print(f'twin_node: error: {e}', file=sys.stderr)
        return 2
    node = None
    context = None
    # SIGTERM as SIGINT: a KeyboardInterrupt in the main thread. rclpy.init installs its
    # own handlers (they shut the context down, which ends spin) and chains to this one,
    # so a signal also stops a long start-up solve at once rather than after it.
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        # Every --params-file and -p of a scene key read with the scene reading and
        # handed to rcl as one validated file (dea_twin.ros.params.node_arguments);
        # rcl has parsed it once init returns.
        with node_arguments(list(sys.argv if args is None else args)) as (ros_argv, _):
            rclpy.init(args=ros_argv)
        context = rclpy.get_default_context()
        node = TwinNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except DeaTwinError as e:
        print(f'twin_node: error: {e}', file=sys.stderr)
        return 2
    except Exception:
        # A signal during start-up (the reference solve of a long array) shuts the
        # context down under the constructor: that is a requested stop, not a crash.
        if context is not None and not context.ok():
            return 0
        raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        signal.signal(signal.SIGTERM, previous)
    return 0


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f'signal {signum}')


if __name__ == '__main__':
    sys.exit(main())
