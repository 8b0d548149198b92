"""The twin node's topics: names, message types and the QoS each uses, with the reason.

Names are relative to the node (``~/activation`` is ``/dea_twin/activation`` for
the default node name and namespace), except ``/diagnostics``, which is global by
ROS convention. The recorder and the tests read this table, so there is one truth.
"""

from __future__ import annotations

from dataclasses import dataclass

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Commands: RELIABLE so no command is lost on the wire unaccounted (the node does
# its own newest-wins coalescing, and counts it); VOLATILE so a command published
# before the node started never actuates it; a deep KEEP_LAST queue (1 s of 1 kHz
# commands) absorbs the stalls of a loaded machine, so DDS never drops a command
# before the node has counted it. A BEST_EFFORT publisher does not match (rclpy
# logs "incompatible QoS").
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

# State outputs: RELIABLE (matches both reliable and best-effort subscribers),
# VOLATILE (a new state comes with every step, or a static twin's heartbeat re-sends
# it), KEEP_LAST 10 so a slow subscriber gets the newest states, not a backlog (the view
# outputs; the control outputs keep more, CONTROL_QOS).
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

# The control outputs of a twin in time (every simulated step, in order): as STATE_QOS
# but KEEP_LAST 100, the longest burst the node publishes at once (timing.MAX_DEBT of
# 0.1 s of debt caught up at time_step 1 ms), so a reliable writer never overwrites a
# step a matched reader has not acknowledged yet. A subscriber picks its own depth.
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)

# Markers: TRANSIENT_LOCAL depth 1 ("latched"), so RViz or Foxglove opened later
# draws the array at once. Still matches VOLATILE subscribers.
MARKER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)

# /diagnostics: the diagnostic_aggregator convention (reliable, volatile, depth 10).
DIAGNOSTICS_QOS = STATE_QOS


@dataclass(frozen=True)
class Topic:
    """One topic of the twin node."""

    name: str           # relative to the node ('~/x') or absolute ('/diagnostics')
    type: str           # 'pkg/msg/Name'
    qos: QoSProfile
    direction: str      # 'in' (the node subscribes) or 'out' (the node publishes)
    description: str
    # An output's role: 'control' (a twin in time publishes every simulated step),
    # 'sensor' (the measured outputs, at sensor_rate of simulated time), 'view' (at the
    # scene's view_rate) or 'health' (/diagnostics, 1 Hz and on news).
    role: str = 'control'

    def resolve(self, node: str = '/dea_twin') -> str:
        """The absolute name for a node's fully qualified name, e.g. '/ns/dea_twin'."""
        if self.name.startswith('~/'):
            return node.rstrip('/') + '/' + self.name[2:]
        return self.name


TOPICS: tuple[Topic, ...] = (
    Topic('~/activation', 'std_msgs/msg/Float64MultiArray', COMMAND_QOS, 'in',
          'N activations in [0, 1] (ros2_control forward-command convention)'),
    Topic('~/voltage', 'std_msgs/msg/Float64MultiArray', COMMAND_QOS, 'in',
          'N voltages [V] in [0, max_voltage]'),
    Topic('~/taxel_commands', 'sensor_msgs/msg/JointState', COMMAND_QOS, 'in',
          'per-taxel command, names taxel_i: effort = voltage [V] (command_interface '
          "'voltage', the default) or position = activation [0, 1] ('activation'); the other "
          'fields are ignored'),
    Topic('~/spacer_poses', 'geometry_msgs/msg/PoseArray', STATE_QOS, 'out',
          'spacer poses in frame dea_array (x along the array, z up; theta about -y)',
          role='view'),
    Topic('~/strokes', 'std_msgs/msg/Float64MultiArray', CONTROL_QOS, 'out',
          'N strokes G_iy - G_iy(reference) [m] (unstamped; ~/strokes_stamped carries the time)'),
    Topic('~/strokes_stamped', 'sensor_msgs/msg/JointState', CONTROL_QOS, 'out',
          'the strokes stamped with their (simulated) time: names taxel_i, position = stroke '
          '[m], velocity and effort empty'),
    Topic('~/joint_states', 'sensor_msgs/msg/JointState', CONTROL_QOS, 'out',
          'taxel_i (prismatic, axis z): position = stroke [m], velocity = stroke rate [m/s], '
          'effort = DE voltage [V]'),
    Topic('~/capacitance', 'std_msgs/msg/Float64MultiArray', CONTROL_QOS, 'out',
          'N self-sensing capacitances [F] (unstamped; ~/capacitance_stamped carries the time)'),
    Topic('~/capacitance_stamped', 'sensor_msgs/msg/JointState', CONTROL_QOS, 'out',
          'the capacitances stamped with their (simulated) time: names taxel_i, position = '
          'capacitance [F], velocity and effort empty'),
    # The measured outputs (MODEL.md 12: the sensors' bias, drift and noise, the faults'
    # readings), beside the exact ones, at sensor_rate of simulated time (0: with every
    # state); a controller reads these, as it would a rig's sensors.
    Topic('~/measured/capacitance', 'std_msgs/msg/Float64MultiArray', CONTROL_QOS, 'out',
          'N measured capacitances [F] (bias, drift, noise; 0 for an open taxel, NaN for a '
          'short or a sensor dropout), unstamped', role='sensor'),
    Topic('~/measured/strokes', 'std_msgs/msg/Float64MultiArray', CONTROL_QOS, 'out',
          'N measured strokes [m] (noise; NaN for a sensor dropout), unstamped', role='sensor'),
    Topic('~/measured/joint_states', 'sensor_msgs/msg/JointState', CONTROL_QOS, 'out',
          'the measured strokes stamped, as ros2_control reads a position sensor: names '
          'taxel_i, position = measured stroke [m], velocity and effort empty', role='sensor'),
    Topic('~/measured/capacitance_stamped', 'sensor_msgs/msg/JointState', CONTROL_QOS, 'out',
          'the measured capacitances stamped: names taxel_i, position = measured capacitance '
          '[F], velocity and effort empty', role='sensor'),
    Topic('~/markers', 'visualization_msgs/msg/MarkerArray', MARKER_QOS, 'out',
          'membrane cross-section, spacers and bias springs for RViz / Foxglove', role='view'),
    Topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', DIAGNOSTICS_QOS, 'out',
          'solver and command health, and one status per taxel (OK or its fault named)',
          role='health'),
)
TOPIC_BY_NAME = {t.name: t for t in TOPICS}
FRAME_ID = 'dea_array'
# std_srvs/srv/Trigger: back to the reference state (c); the counters are kept.
RESET_SERVICE = '~/reset'

# rosgraph_msgs/Clock, published by a twin in time with publish_clock (the clock
# source, as Gazebo is), with the QoS of rclcpp::ClockQoS: best effort, keep last 1
# (rclpy's TimeSource subscribes so). Not in TOPICS: only such a twin has it.
CLOCK_TOPIC = '/clock'
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)


def taxel_names(n: int) -> list[str]:
    """['taxel_1', ..., 'taxel_N']."""
    return [f'taxel_{i + 1}' for i in range(n)]
