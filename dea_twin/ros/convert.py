"""Twin states to ROS messages, and ROS command messages to command arrays.

Axes (REP-103): frame ``dea_array`` has x along the array, z up; the model plane
(x, y) maps to (x, z), and the spacer angle theta (counter-clockwise in the model
plane, from x towards up) is a rotation about -y: q = (w=cos(theta/2), y=-sin(theta/2)).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from ..model.errors import CommandError
from ..model.geometry import BLOCK, Q_GY
from ..model.text import shown
from ..model.twin import State
from .taxel_health import TaxelStatus
from .topics import FRAME_ID, taxel_names


def array_msg(values: Sequence[float] | np.ndarray, label: str = 'taxel') -> Float64MultiArray:
    """A 1-D Float64MultiArray with one labelled dimension."""
    data = [float(x) for x in np.asarray(values, dtype=float).ravel()]
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(data), stride=len(data))]
    msg.data = data
    return msg


def _point(xy: np.ndarray) -> Point:
    return Point(x=float(xy[0]), y=0.0, z=float(xy[1]))


def theta_quaternion(theta: float) -> Quaternion:
    """The rotation by ``theta`` [rad] about -y (counter-clockwise in the model plane)."""
    return Quaternion(x=0.0, y=-math.sin(theta / 2.0), z=0.0, w=math.cos(theta / 2.0))


def pose_array(state: State, stamp: Time) -> PoseArray:
    msg = PoseArray()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME_ID
    msg.poses = [Pose(position=_point(g), orientation=theta_quaternion(float(t)))
                 for g, t in zip(state.G, state.theta)]
    return msg


def stroke_rate(state: State) -> np.ndarray:
    """(N,) dG_iy/dt [m/s]: from the time response's q' when the state has one, else 0."""
    velocity = getattr(state, 'velocity', None)
    if velocity is None:
        return np.zeros(len(state.stroke))
    return np.asarray(velocity, dtype=float)[Q_GY::BLOCK][:len(state.stroke)]


def de_voltage(state: State) -> np.ndarray:
    """(N,) the voltage across each DE [V] (MODEL.md sections 4 and 10).

    Q_i / C_i(q) when the state carries the electrodes' charge (a resistance in the
    scene), else the commanded voltage; an activation command a is V_full sqrt(a).
    """
    charge = getattr(state, 'charge', None)
    if charge is not None:
        return np.asarray(charge, dtype=float) / state.capacitance
    if state.voltage is not None:
        return np.asarray(state.voltage, dtype=float)
    scene = state.geometry.scene
    return scene.full_activation_voltage * np.sqrt(np.asarray(state.activation, dtype=float))


def joint_states(state: State, stamp: Time) -> JointState:
    """Each taxel as the prismatic joint ``taxel_i`` (axis z of ``dea_array``):
    position = stroke [m], velocity = stroke rate [m/s], effort = DE voltage [V]."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME_ID
    msg.name = taxel_names(len(state.stroke))
    msg.position = state.stroke.tolist()
    msg.velocity = stroke_rate(state).tolist()
    msg.effort = de_voltage(state).tolist()
    return msg


def stamped_values(values: np.ndarray, stamp: Time) -> JointState:
    """(N,) per-taxel values as a stamped array: a JointState with names taxel_i and the
    values as position (velocity and effort empty), frame dea_array. The stamped form of
    ~/strokes [m] and ~/capacitance [F]: std_msgs has no stamped float array, and a
    JointState is what plotting tools and ros2_control already read by header stamp."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME_ID
    msg.name = taxel_names(len(values))
    msg.position = np.asarray(values, dtype=float).tolist()
    return msg


def _color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


def markers(state: State, stamp: Time) -> MarkerArray:
    """Membrane (A-B-C, D-E-F), spacers (C-D) and bias springs (G to anchor) as line lists."""
    p = state.points
    bias_anchor = state.geometry.bias_anchor
    def line_list(ns: str, mid: int, pairs, width: float, color: ColorRGBA) -> Marker:
        m = Marker()
        m.header.stamp = stamp
        m.header.frame_id = FRAME_ID
        m.ns, m.id, m.type, m.action = ns, mid, Marker.LINE_LIST, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = width
        m.color = color
        m.points = [_point(xy) for a, b in pairs for xy in (a, b)]
        return m

    n = len(p.G)
    membrane = [(seg[0][i], seg[1][i]) for i in range(n)
                for seg in ((p.A, p.B), (p.B, p.C), (p.D, p.E), (p.E, p.F))]
    spacers = [(p.C[i], p.D[i]) for i in range(n)]
    springs = [(p.G[i], bias_anchor[i]) for i in range(n)]
    centres = Marker()
    centres.header.stamp = stamp
    centres.header.frame_id = FRAME_ID
    centres.ns, centres.id, centres.type, centres.action = 'spacer_centres', 0, Marker.SPHERE_LIST, Marker.ADD
    centres.pose.orientation.w = 1.0
    centres.scale.x = centres.scale.y = centres.scale.z = 0.0015
    centres.color = _color(0.9, 0.3, 0.1)
    centres.points = [_point(g) for g in p.G]
    return MarkerArray(markers=[
        line_list('membrane', 0, membrane, 0.0005, _color(0.2, 0.4, 1.0)),
        line_list('spacers', 0, spacers, 0.0015, _color(0.3, 0.3, 0.3)),
        line_list('bias_springs', 0, springs, 0.0003, _color(0.1, 0.7, 0.2)),
        centres,
    ])


LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR}


def diagnostics(name: str, level: str, message: str, values: dict[str, object],
                stamp: Time, hardware_id: str,
                more: Sequence[DiagnosticStatus] = ()) -> DiagnosticArray:
    """The twin's DiagnosticStatus first, then ``more`` (the taxels'); ``name`` and
    ``hardware_id`` carry the node's full name, so twins in several namespaces can be
    told apart."""
    status = DiagnosticStatus(level=LEVELS[level], name=name, message=message,
                              hardware_id=hardware_id)
    status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    msg = DiagnosticArray(status=[status, *more])
    msg.header.stamp = stamp
    return msg


def taxel_diagnostics(node: str, statuses: Sequence[TaxelStatus]) -> list[DiagnosticStatus]:
    """One DiagnosticStatus per taxel (:mod:`dea_twin.ros.taxel_health`): name
    'NODE: taxel i', hardware_id 'taxel i', the level and message of its conditions."""
    return [DiagnosticStatus(level=LEVELS[s.level], name=f'{node}: {s.hardware_id}',
                             message=s.message, hardware_id=s.hardware_id,
                             values=[KeyValue(key=k, value=v) for k, v in s.values])
            for s in statuses]


def multiarray_values(msg: Float64MultiArray) -> np.ndarray:
    return np.asarray(msg.data, dtype=float)


# The JointState field that carries a per-taxel command, per command_interface.
COMMAND_FIELDS = {'voltage': 'effort', 'activation': 'position'}


def taxel_command(msg: JointState, n: int, interface: str = 'voltage') -> dict[int, float]:
    """Parse a per-taxel JointState command: {taxel index: value} of the named taxels.

    Names must be ``taxel_1``..``taxel_N`` without repeats. ``interface`` says which
    field carries the command: 'voltage' reads effort [V], 'activation' reads position
    [0, 1], one value per name; the other fields are ignored (ros2_control's topic
    bridge fills position, velocity and effort for every joint). Values are checked
    by the caller. Raises CommandError naming the problem.
    """
    field_name = COMMAND_FIELDS[interface]
    names = list(msg.name)
    values = list(getattr(msg, field_name))
    if not names:
        raise CommandError('taxel command has no names (expected taxel_1..taxel_N)')
    known = {name: i for i, name in enumerate(taxel_names(n))}
    out: dict[int, float] = {}
    for name in names:
        if name not in known:
            raise CommandError(f"taxel command: unknown joint {shown(name, 80)} (this twin has "
                               f'taxel_1..taxel_{n})')
        if known[name] in out:
            raise CommandError(f"taxel command: joint '{name}' given twice")
        out[known[name]] = 0.0
    if len(values) != len(names):
        other = 'position' if field_name == 'effort' else 'effort'
        raise CommandError(f'taxel command has {len(names)} names but {len(values)} '
                           f"{field_name} values (command_interface '{interface}' reads "
                           f'{field_name}; {other} and velocity are ignored)')
    return dict(zip(out, (float(v) for v in values)))
