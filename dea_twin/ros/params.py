"""Scene keys as ROS 2 parameters: one descriptor per key of ``dea_twin.model.scene.KEYS``,
and the arguments ``dea-twin run`` hands rcl.

Every parameter is dynamically typed (a taxel key may be a scalar or a list of N,
an integer where a double is meant is fine) and validated by the core's Scene, so
a rejection carries the core's SceneError message. Keys that are not ``live``
(geometry, the taxel count) are read_only.

``dea-twin run SCENE`` reads SCENE with the project's own YAML reading (the one
``load_scene`` and ``dea-twin solve`` use), validates it, and gives the node a
parameters file it writes itself (:func:`canonical_params_text`): one ``/**`` block,
every value typed as its key wants (doubles as doubles, lists homogeneous), so
rcl's own YAML parser, which differs from PyYAML (a mixed int/float list is an error
there, an integer is not a double), reads exactly the scene that was validated.
``-p KEY:=VALUE`` of a scene key and every other ``--params-file`` are read the
same way and folded in (:func:`node_arguments`, used by ``dea-twin run`` and by the
node's own ``main``); rcl then checks the remaining arguments
(:func:`check_with_rcl`) before anything starts.
"""

from __future__ import annotations

import array
import json
import os
import re
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from ..model.errors import ArgumentError, SceneError
from ..model.response import check_dynamics
from ..model.scene import (GLOBAL, JUNCTION, KEY_BY_NAME, NODE_NAME, TAXEL, Key, Scene,
                           check_key_name, rule_text)
from ..model.text import one_line, shown, shown_text
from ..scenefile import block_pattern, full_node_name, read_params_file
from ..yamlio import parse_value
from .timing import step_period


def descriptor(key: Key) -> ParameterDescriptor:
    """The ParameterDescriptor of one scene key: its rule and bounds from the Key table.

    Every key is dynamically typed except ``faults``, a STRING_ARRAY (:func:`fault_texts`:
    rclpy types an empty list as BYTE_ARRAY, ``ros2 param set`` as BOOL_ARRAY; the node
    turns either into an empty STRING_ARRAY before rclpy checks the type)."""
    shape = {GLOBAL: ('one word' if key.choices else 'a boolean' if key.rule == 'flag'
                      else 'a list of texts' if key.rule == 'faults' else 'one number'),
             TAXEL: 'a number for every taxel or a list of N',
             JUNCTION: 'a number for every junction or a list of N - 1'}[key.shape]
    unit = f' [{key.unit}]' if key.unit else ''
    texts = key.rule == 'faults'
    d = ParameterDescriptor(
        name=key.name,
        type=ParameterType.PARAMETER_STRING_ARRAY if texts else ParameterType.PARAMETER_NOT_SET,
        description=f'{key.description}{unit}',
        additional_constraints=(f'{shape}, each {rule_text(key)}'
                                + ('' if key.live else '; read-only while the node runs')),
        read_only=not key.live,
        dynamic_typing=not texts,
    )
    # Ranges of the scalar keys, from the same bounds the Scene checks (rclpy checks
    # them before the on-set callback; a 'nonnegative' key's range includes 0).
    if key.shape == GLOBAL and key.bounds is not None:
        lo, hi = key.bounds
        if key.rule == 'count':
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            lo = 0.0 if key.rule == 'nonnegative' else lo
            hi = 1.0 if key.rule == 'fraction' else hi
            d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                         to_value=float(hi), step=0.0)]
    return d


# The heartbeat's rate [Hz] must give a timer period rclpy can make and the machine can
# keep: the bounds of the scene key (at least every 100 s, at most every 1 ms, the
# command rate the node is built for). Outside them create_timer raises (1e-10 Hz: a
# period past int64 nanoseconds) or spins (1e12 Hz: a 0 ns period), so the node checks
# them again itself, before any timer is made.
PUBLISH_RATE_RANGE = getattr(KEY_BY_NAME['publish_rate'], 'bounds', None) or (1e-2, 1e3)


def heartbeat_period(rate: float) -> float:
    """The heartbeat period [s] of ``publish_rate`` [Hz]; SceneError outside PUBLISH_RATE_RANGE."""
    lo, hi = PUBLISH_RATE_RANGE
    if not lo <= rate <= hi:
        raise SceneError(f"scene key 'publish_rate': value {rate!r} Hz is outside the "
                         f"node's heartbeat range [{lo:g}, {hi:g}] Hz")
    return 1.0 / rate


def check_node_scene(scene: Scene, use_sim_time: bool) -> None:
    """The twin node's own rules on a validated scene (SceneError, one line), beyond the
    scene keys' bounds; one function for the node's start-up and for every live
    parameter change, so the node never accepts at run time what it refuses at start:

    - the heartbeat timer can be made (:func:`heartbeat_period`);
    - the step timer can be made (time_step / real_time_factor, :func:`timing.step_period`);
    - publish_clock excludes use_sim_time (the twin would wait for its own clock);
    - a static twin's sensor timer can be made and kept (sensor_rate within the
      heartbeat's range; a twin in time samples its states at any rate);
    - the dynamics level can step the scene (:func:`dea_twin.model.response.check_dynamics`:
      'inertial' with a lumped mass of 0 made every step fail).
    Pure: builds nothing, changes nothing.
    """
    heartbeat_period(scene.publish_rate)
    step_period(scene.time_step, scene.real_time_factor)
    if scene.dynamics == 'static' and scene.sensor_rate > 0:
        lo, hi = PUBLISH_RATE_RANGE
        if not lo <= scene.sensor_rate <= hi:
            raise SceneError(f"scene key 'sensor_rate': value {scene.sensor_rate!r} Hz is "
                             f"outside a static twin's timer range [{lo:g}, {hi:g}] Hz (a "
                             'twin in time samples its states at any rate)')
    if scene.publish_clock and use_sim_time:
        raise SceneError('publish_clock and use_sim_time exclude each other: the twin '
                         'would wait for the clock it publishes')
    check_dynamics(scene)


def fault_texts(value: Any) -> list[str] | None:
    """A ``faults`` parameter value as the list of texts its STRING_ARRAY holds, or None
    when it is no list of texts (rclpy then refuses its type, naming both).

    An empty array of any type is the empty list (rclpy types ``[]`` as BYTE_ARRAY,
    ``ros2 param set NODE faults "[]"`` sends BOOL_ARRAY); one text is a list of one
    (``ros2 param set /dea_twin faults open:2``); a list (or tuple) of texts stays. The
    texts themselves are checked by the Scene (``scene key 'faults': entry ...``)."""
    if isinstance(value, str):
        return [value]
    if isinstance(value, (list, tuple, array.array)) or hasattr(value, 'tolist'):
        items = list(value.tolist() if hasattr(value, 'tolist') else value)
        if all(isinstance(v, str) for v in items):
            return items
    return None


def to_scene_value(value: Any) -> Any:
    """A parameter value as the Scene takes it: numbers stay, arrays become lists."""
    if isinstance(value, (array.array, tuple)):
        return list(value)
    if hasattr(value, 'tolist'):
        return value.tolist()
    return value


def ros_value(key: Key, value: Any) -> Any:
    """A validated scene value typed as rcl should read it: a 'count' an int, a 'flag'
    a bool, a word a str, the faults a list of texts, every other number a float and
    every other list all floats."""
    if key.rule in ('flag', 'choice'):
        return value
    if key.rule == 'faults':    # a STRING_ARRAY: each fault as its text
        return [str(f) for f in ([value] if isinstance(value, str) else value)]
    if key.rule == 'count':
        return int(value)
    if isinstance(value, (list, tuple)):
        return [float(v) for v in value]
    return float(value)


def canonical_params_text(params: dict[str, Any]) -> str:
    """A ROS 2 parameters file (YAML, written as JSON) of validated scene ``params``:
    one ``/**`` block, so it applies to the twin whatever its name or namespace.

    Keys whose value is None (a derived default) and empty lists (the junctions of
    N = 1) are left out: rcl reads neither, and leaving them out means the same.
    """
    out = {}
    for name, value in params.items():
        if value is None or (isinstance(value, (list, tuple)) and not value):
            continue
        out[name] = ros_value(KEY_BY_NAME[name], value)
    return json.dumps({'/**': {'ros__parameters': out}}, indent=1, allow_nan=False) + '\n'


# -- ROS arguments -------------------------------------------------------------------
# The rcl flags that take a value (rcl/arguments.h); the others stand alone.
_VALUE_FLAGS = {'-r', '--remap', '-p', '--param', '--params-file', '-e', '--enclave',
                '--log-level', '--log-config-file', '--log-file-name'}
# Parameters every rclpy node declares itself (not scene keys, not unknown).
_NODE_PARAMETERS = {'use_sim_time', 'start_type_description_service'}
_NAME_REMAP = re.compile(r'(?:(?P<node>[A-Za-z0-9_]+):)?(?P<what>__ns|__node|__name):=(?P<to>.*)',
                         re.S)
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


@dataclass(frozen=True)
class RosArgs:
    """What ``dea-twin run`` needs from the arguments after ``--ros-args``."""

    namespace: str                    # '/' or '/left' (after remapping)
    node_name: str                    # 'dea_twin' or its remapped name
    overrides: dict[str, Any] = field(default_factory=dict)   # -p of scene keys, parsed
    rest: list[str] = field(default_factory=list)             # everything else, for rcl

    @property
    def full_name(self) -> str:
        """'/left/dea_twin': the node's fully qualified name."""
        return f"{self.namespace.rstrip('/')}/{self.node_name}"


def _value_of(argv: list[str], i: int) -> str:
    if i + 1 >= len(argv):
        raise ArgumentError(f'--ros-args: {argv[i]!r} needs a value')
    return argv[i + 1]


def split_ros_args(argv: list[str], node_name: str = NODE_NAME) -> RosArgs:
    """Read ``argv`` (what follows ``dea-twin run SCENE``, from '--ros-args' on) as rcl
    does for a node created as ``node_name`` in namespace '/'.

    The node's final name and namespace follow the ``__node`` (or ``__name``) and
    ``__ns`` remaps, the first one that applies winning, a ``node:`` prefix limiting a
    rule to that node (rcl/src/rcl/remap.c). ``-p KEY:=VALUE`` of a scene key that
    applies to this node is parsed as a scene file reads YAML and returned in
    ``overrides`` (taken out of ``rest``); ``-p`` of an unknown name is a SceneError.
    Raises ArgumentError for a rule rcl would refuse.
    """
    name, namespace = None, None
    params: list[tuple[int, str | None, str, str]] = []    # (index, node prefix, key, value)
    in_ros = False
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == '--ros-args':
            in_ros = True
        elif a == '--' and in_ros:
            in_ros = False
        elif in_ros and a in _VALUE_FLAGS:
            rule = _value_of(argv, i)
            if a in ('-r', '--remap'):
                m = _NAME_REMAP.fullmatch(rule)
                if m and m['node'] in (None, node_name):
                    to = m['to']
                    if m['what'] == '__ns':
                        if not (to.startswith('/') and all(
                                _TOKEN.fullmatch(t) for t in to.strip('/').split('/') if t)
                                and '//' not in to):
                            raise ArgumentError(f'--ros-args -r {shown(rule)}: the namespace '
                                                "must be absolute, e.g. __ns:=/left")
                        namespace = namespace or '/' + to.strip('/')
                    else:
                        if not _TOKEN.fullmatch(to):
                            raise ArgumentError(f'--ros-args -r {shown(rule)}: a node name is '
                                                "letters, digits and '_', e.g. __node:=twin2")
                        name = name or to
            elif a in ('-p', '--param'):
                key, sep, value = rule.partition(':=')
                if not sep:
                    raise ArgumentError(f'--ros-args -p {shown(rule)}: expected NAME:=VALUE')
                prefix, _, key = key.rpartition(':')
                params.append((i, prefix or None, key, value))
            i += 1
        i += 1
    ros = RosArgs(namespace or '/', name or node_name)
    fqn = full_node_name(ros.full_name)
    overrides: dict[str, Any] = {}
    folded: set[int] = set()
    for i, prefix, key, value in params:
        if prefix is not None and not block_pattern(prefix).fullmatch(fqn):
            continue                    # a parameter of another node: rcl's business
        if key in KEY_BY_NAME:
            overrides[key] = parse_value(value)
            folded.update((i, i + 1))
        elif key not in _NODE_PARAMETERS and not key.startswith('qos_overrides.'):
            try:
                check_key_name(key)
            except SceneError as e:
                raise SceneError(f'--ros-args -p: {e}') from None
    rest = [a for j, a in enumerate(argv) if j not in folded]
    return RosArgs(ros.namespace, ros.node_name, overrides, rest)


def check_with_rcl(argv: list[str]) -> None:
    """Have rcl parse ``argv`` as ``rclpy.init`` will (remap rules, extra parameters
    files, unknown flags), without logging or starting anything; ArgumentError with
    rcl's reason, on one line, when it refuses them."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    try:
        _rclpy.rclpy_remove_ros_args(argv)
    except _rclpy.UnknownROSArgsError as e:
        raise ArgumentError(f'--ros-args: unknown ROS arguments {shown_text(str(e))}') from None
    except _rclpy.RCLError as e:
        raise ArgumentError('--ros-args refused by rcl: '
                            + one_line(e, 300)) from None


@contextmanager
def node_arguments(argv: list[str], scene: str | os.PathLike | None = None,
                   node_name: str = NODE_NAME) -> Iterator[tuple[list[str], Scene]]:
    """The arguments for ``rclpy.init`` of the twin, and the Scene they give it.

    ``argv`` is a command line (program name first; ROS arguments after
    ``--ros-args``). ``scene`` is the file of ``dea-twin run SCENE``: its node block
    must apply to the node's final full name. Every ``--params-file`` in ``argv`` is
    read with the scene reading too (a block applying to the twin, if any, in command
    line order, later files over earlier ones as rcl does), and every ``-p`` of a
    scene key folded in; the whole is validated (SceneError, ArgumentError) and
    replaced by one parameters file written from the validated values
    (:func:`canonical_params_text`), which rcl reads as this reading did. The
    file lives until the ``with`` block ends.
    """
    ros = split_ros_args(list(argv[1:]), node_name)
    fqn = ros.full_name
    params: dict[str, Any] = {}
    if scene is not None:
        params.update(read_params_file(scene, node=fqn))
    rest: list[str] = []
    i, in_ros = 0, False
    while i < len(ros.rest):
        a = ros.rest[i]
        in_ros = True if a == '--ros-args' else False if a == '--' else in_ros
        if in_ros and a == '--params-file' and i + 1 < len(ros.rest):
            params.update(read_params_file(ros.rest[i + 1], node=fqn, required=False))
            i += 2
            continue
        rest.append(a)
        i += 1
    validated = Scene.from_params(params, source=None if scene is None else os.fspath(scene),
                                  **ros.overrides)
    with tempfile.TemporaryDirectory(prefix='dea_twin_params_') as tmp:
        path = os.path.join(tmp, 'scene.yaml')
        with open(path, 'w', encoding='utf-8') as f:
            f.write(canonical_params_text({**params, **ros.overrides}))
        if '--ros-args' in rest:
            k = rest.index('--ros-args') + 1
            rest[k:k] = ['--params-file', path]
        else:
            rest += ['--ros-args', '--params-file', path]
        out = [argv[0] if argv else 'dea_twin', *rest]
        check_with_rcl(out)
        yield out, validated
