"""``dea-twin urdf SCENE [-o FILE]``: a robot_description of the array for ros2_control.

Each taxel is a prismatic joint ``taxel_i`` (axis z of frame ``dea_array``, origin at
the spacer centre of the reference state (c)) from link ``dea_array`` to link
``spacer_i``, as the node's ``~/joint_states`` reports it: position = stroke [m],
velocity = stroke rate [m/s], effort = DE voltage [V]. The ``<ros2_control>`` block
loads ``topic_based_ros2_control/TopicBasedSystem``, the topic bridge, pointed at the
twin's ``~/taxel_commands`` and ``~/joint_states``; its command interface follows the
scene's ``command_interface`` (``effort`` [V] for 'voltage', ``position`` for
'activation', which is the activation in [0, 1], not a stroke).

Limits come from the scene: effort = ``max_voltage``; position = the strokes of a
static sweep (the reference, each taxel alone and all taxels at full activation and
at ``max_voltage``) and, for a scene with a time response (``dynamics`` not static),
the dynamic envelope of the sweep's full steps: every stroke the time response passes
through for each of those commands stepped on from rest at the reference and stepped
off from rest at its equilibrium, over ENVELOPE_PERIODS periods of the lowest mode (a
step overshoots: issue 19 measured -18.3 um on taxel 2 for a 5000 V step on taxel 1,
against a static limit of -9.17 um). Widened by POSITION_MARGIN of their span, or, when
a state of the sweep does not solve or a step does not integrate, +-``bias_free_length``
(a spacer that moved by its spring's free length would sit at the anchor); velocity =
VELOCITY_LIMIT, a stated bound.
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from ..model.errors import DeaTwinError
from ..model.simulate import simulate
from ..model.scene import NODE_NAME
from ..model.text import shown
from ..model.twin import Twin
from .common import add_scene_arguments, scene_from_args

PLUGIN = 'topic_based_ros2_control/TopicBasedSystem'
# The node's topics the bridge talks to (relative names of dea_twin/ros/topics.py).
COMMANDS_TOPIC, STATES_TOPIC = 'taxel_commands', 'joint_states'
# With --measured the bridge reads the sensors (MODEL.md 12): position = measured stroke.
MEASURED_STATES_TOPIC = 'measured/joint_states'
FRAME_ID = 'dea_array'
# The bridge publishes a command only when its position commands differ from the
# position states by more than this threshold (default 1e-5). Here a state's position
# is a stroke [m] and a command's an activation (or unused, for effort): comparing them
# means nothing, so -1 makes it send every cycle (its documented "always").
BRIDGE_THRESHOLD = -1
# The URDF needs a velocity limit; a static twin reports 0, and the nominal array's
# fastest modes (~400 Hz at ~0.1 mm) move spacers at ~0.3 m/s. A stated bound:
VELOCITY_LIMIT = 1.0          # [m/s]
POSITION_MARGIN = 0.25        # of the swept stroke span, on each side
SINGLE_TAXEL_SWEEP = 16       # each taxel alone is swept up to this many taxels
COMMAND_INTERFACES = {'voltage': 'effort', 'activation': 'position'}
# A step's envelope: this many periods of the lowest mode at the reference (the
# overshoot peaks within the first two; the coupled taxels' beat within ~6 on the nominal
# array), at SAMPLES_PER_PERIOD output times each (a peak sampled 1/40 period off is
# 0.3 % low, inside the margin).
ENVELOPE_PERIODS = 10
SAMPLES_PER_PERIOD = 40


@dataclass(frozen=True)
class JointLimits:
    """Limits of the joints: lower, upper (N,) [m]; effort [V]; velocity [m/s]; source."""

    lower: np.ndarray
    upper: np.ndarray
    effort: float
    velocity: float
    source: str


def sweep_commands(twin: Twin) -> list[dict[str, np.ndarray]]:
    """The commands of the static sweep: each taxel alone (small arrays) and all taxels,
    at full activation and, when it is higher and valid, at max_voltage."""
    scene = twin.scene
    n = scene.n
    levels = [('activation', 1.0)]
    if scene.max_voltage > scene.full_activation_voltage:
        levels.append(('voltage', scene.max_voltage))
    commands = []
    for kind, value in levels:
        patterns = [np.ones(n)] + ([np.eye(n)[i] for i in range(n)]
                                   if 1 < n <= SINGLE_TAXEL_SWEEP else [])
        commands += [{kind: value * p} for p in patterns]
    return commands


def step_envelope(twin: Twin, command: dict[str, np.ndarray]) -> np.ndarray | None:
    """(K, N) strokes [m] of ``command`` stepped on from rest at the reference and
    stepped off (every taxel to 0) from rest at its static equilibrium, over
    ENVELOPE_PERIODS periods of the lowest mode; None when a step does not integrate."""
    scene = twin.scene
    f1 = float(np.min(np.abs(twin.modes().frequencies)))
    count = ENVELOPE_PERIODS * SAMPLES_PER_PERIOD
    t = np.linspace(0.0, ENVELOPE_PERIODS / max(f1, 1e-3), count + 1)[1:]
    on = simulate(Twin(scene), t, **command)[0]
    held = Twin(scene)
    held.follow(*held.command(**command))
    off = simulate(held, t, activation=np.zeros(scene.n))[0]
    if not (on.ok and off.ok):
        return None
    return np.vstack([on.stroke, off.stroke])


def joint_limits(twin: Twin) -> JointLimits:
    """The joints' limits from the scene (see the module docstring)."""
    scene = twin.scene
    dynamic = scene.dynamics != 'static'
    strokes = [np.zeros((1, scene.n))]
    swept = True
    for cmd in sweep_commands(twin):
        try:
            a, v = twin.command(**cmd)
        except DeaTwinError:        # e.g. pull-in at max_voltage: not a state, skipped
            continue
        state = twin.solve(a, twin.reference.q, voltage=v)
        envelope = step_envelope(twin, cmd) if dynamic and state.ok else None
        if not state.ok or (dynamic and envelope is None):
            swept = False
            break
        strokes += [state.stroke[None, :]] + ([] if envelope is None else [envelope])
    if swept:
        s = np.vstack(strokes)
        lo, hi = s.min(axis=0), s.max(axis=0)
        pad = POSITION_MARGIN * np.maximum(hi - lo, 1e-9)
        what = (f'the dynamic envelope of the full steps on and off of a static sweep of '
                f'{len(sweep_commands(twin))} commands (the reference, full activation and '
                f'max_voltage; {ENVELOPE_PERIODS} periods of the lowest mode each)'
                if dynamic else
                f'strokes of a static sweep of {len(strokes)} states (the reference, '
                f'full activation and max_voltage)')
        return JointLimits(lo - pad, hi + pad, scene.max_voltage, VELOCITY_LIMIT,
                           f'{what}, widened by {POSITION_MARGIN:g} of their span')
    d = np.asarray(scene.bias_free_length, dtype=float)
    return JointLimits(-d, d.copy(), scene.max_voltage, VELOCITY_LIMIT,
                       'a state of the sweep did not solve (or a step did not integrate): '
                       '+-bias_free_length')


def _g(x: float) -> str:
    return repr(float(x))


def build_urdf(twin: Twin, node: str = '/' + NODE_NAME, measured: bool = False) -> ET.Element:
    """The <robot> element for a twin; ``node`` is the twin's fully qualified name."""
    scene = twin.scene
    limits = joint_limits(twin)
    interface = COMMAND_INTERFACES[scene.command_interface]
    prefix = node.rstrip('/')
    robot = ET.Element('robot', name=prefix.strip('/').replace('/', '_') or NODE_NAME)
    robot.append(ET.Comment(
        f' dea-twin urdf: {scene.n} taxels as prismatic joints (position = stroke [m], '
        f'velocity = stroke rate [m/s], effort = DE voltage [V]); scene '
        f'{scene.source or "(nominal)"}. Position limits: {limits.source}; effort: '
        f'max_voltage; velocity: a stated bound. '))
    ET.SubElement(robot, 'link', name=FRAME_ID)
    G = twin.reference.G
    for i in range(scene.n):
        r = float(scene.spacer_radius[i])
        link = ET.SubElement(robot, 'link', name=f'spacer_{i + 1}')
        visual = ET.SubElement(link, 'visual')
        geometry = ET.SubElement(visual, 'geometry')
        ET.SubElement(geometry, 'box', size=f'{_g(2 * r)} {_g(2 * r)} {_g(2 * r)}')
        joint = ET.SubElement(robot, 'joint', name=f'taxel_{i + 1}', type='prismatic')
        ET.SubElement(joint, 'parent', link=FRAME_ID)
        ET.SubElement(joint, 'child', link=f'spacer_{i + 1}')
        ET.SubElement(joint, 'origin', xyz=f'{_g(G[i, 0])} 0.0 {_g(G[i, 1])}', rpy='0 0 0')
        ET.SubElement(joint, 'axis', xyz='0 0 1')
        ET.SubElement(joint, 'limit', lower=_g(limits.lower[i]), upper=_g(limits.upper[i]),
                      effort=_g(limits.effort), velocity=_g(limits.velocity))

    control = ET.SubElement(robot, 'ros2_control', name=robot.get('name'), type='system')
    hardware = ET.SubElement(control, 'hardware')
    ET.SubElement(hardware, 'plugin').text = PLUGIN
    for name, value in (('joint_commands_topic', f'{prefix}/{COMMANDS_TOPIC}'),
                        ('joint_states_topic',
                         f'{prefix}/{MEASURED_STATES_TOPIC if measured else STATES_TOPIC}'),
                        ('trigger_joint_command_threshold', str(BRIDGE_THRESHOLD))):
        ET.SubElement(hardware, 'param', name=name).text = value
    low, high = ((0.0, scene.max_voltage) if interface == 'effort' else (0.0, 1.0))
    for i in range(scene.n):
        joint = ET.SubElement(control, 'joint', name=f'taxel_{i + 1}')
        command = ET.SubElement(joint, 'command_interface', name=interface)
        ET.SubElement(command, 'param', name='min').text = _g(low)
        ET.SubElement(command, 'param', name='max').text = _g(high)
        position = ET.SubElement(joint, 'state_interface', name='position')
        ET.SubElement(position, 'param', name='initial_value').text = '0.0'
        ET.SubElement(joint, 'state_interface', name='velocity')
        ET.SubElement(joint, 'state_interface', name='effort')
    return robot


def to_text(robot: ET.Element) -> str:
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding='unicode') + '\n'


def add_parser(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    p.add_argument('-o', '--output', metavar='FILE', help='write the URDF here (default: stdout)')
    p.add_argument('--measured', action='store_true',
                   help='the bridge reads the measured strokes (NODE/measured/joint_states, '
                        "the twin's sensors) instead of the exact ones")
    # --node (from add_scene_arguments) also names the bridge's topics:
    # NODE/taxel_commands and NODE/joint_states.


def _check_node(name: str) -> str:
    parts = name.split('/')
    if (not name.startswith('/') or name.endswith('/')
            or not all(p and (p[0].isalpha() or p[0] == '_')
                       and all(c.isalnum() or c == '_' for c in p) for p in parts[1:])):
        raise DeaTwinError(f'--node {shown(name, 80)}: expected a fully qualified node name '
                           'such as /dea_twin or /left/dea_twin')
    return name


def run(args: argparse.Namespace) -> int:
    node = _check_node(getattr(args, 'node', '/' + NODE_NAME))
    twin = Twin(scene_from_args(args))
    text = to_text(build_urdf(twin, node, measured=bool(getattr(args, 'measured', False))))
    if args.output is None:
        sys.stdout.write(text)
        return 0
    try:
        with open(args.output, 'w', encoding='utf-8') as f:
            f.write(text)
    except OSError as e:
        raise DeaTwinError(f"cannot write '{args.output}': {e.strerror}") from None
    return 0
