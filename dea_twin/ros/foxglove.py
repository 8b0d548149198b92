"""The twin served live to Foxglove over its WebSocket protocol (``run SCENE --foxglove [PORT]``).

No ROS install is needed on the viewer's side: Foxglove connects to
``ws://127.0.0.1:PORT`` (subprotocol ``foxglove.sdk.v1``: foxglove-sdk's server accepts
no other name; its frames are those of ``foxglove.websocket.v1``) and sees

- every topic of the twin (``dea_twin.ros.topics.TOPICS``, as the node resolved them
  after remapping), relayed as received: CDR bytes with the ``ros2msg`` schema
  rosbag2 would write, so Foxglove decodes them as it does a bag;
- ``<twin>/scene``: the array as ``foxglove.SceneUpdate`` entities in frame
  ``dea_array`` (membranes A-B-C and D-E-F, spacers C-D, bias springs G to
  anchor, spacer centres), built from each ``~/markers`` message.

:class:`FoxgloveBridge` runs in the node's process with an rclpy context of its
own (initialised with the node's ROS arguments, so names resolve the same way)
and a subscription per topic that a Foxglove client watches (none while nobody
watches, so the twin keeps skipping the outputs nobody reads); it needs no hook
in the twin node. The server binds 127.0.0.1 only, like the DDS profile. A
second client that subscribes gets the topic's last message at once (the
markers are "latched" in ROS too).

The server advertises client publishing (``clientPublish``, encodings ``cdr`` and
``json``): a Foxglove client that advertises one of the twin's command topics
(``~/voltage``, ``~/activation``, ``~/taxel_commands``, resolved as the node resolves
them) publishes on it through a ROS publisher with the command QoS: CDR bytes as they
are, JSON as the message's fields (``{"data": [4000, 0, 0]}``). Any other topic, or a
message that does not decode, is refused with one warning line; nothing reaches ROS.
"""

from __future__ import annotations

import atexit
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

from ..model.errors import DeaTwinError
from ..model.text import shown, shown_text
from ..recording import message_definition
from .topics import FRAME_ID, TOPICS

# The WebSocket subprotocol foxglove-sdk's server accepts (0.30: only this name; a
# client offering only the older 'foxglove.websocket.v1' gets HTTP 400, with frames
# that are otherwise the same).
SUBPROTOCOL = 'foxglove.sdk.v1'
# What a Foxglove client may publish on the twin's command topics.
CLIENT_ENCODINGS = ('cdr', 'json')
DEFAULT_PORT = 8765
SCENE_TOPIC = '~/scene'


class FoxgloveError(DeaTwinError, ValueError):
    """The Foxglove server cannot start (bad port, port in use, foxglove-sdk missing)."""


@dataclass(frozen=True)
class RelayedTopic:
    """A twin topic as served: absolute name, ROS type, ros2msg schema text, the twin's QoS."""

    name: str
    type: str
    schema: str
    qos: Any = None


def check_port(port: object) -> int:
    """A TCP port in 0..65535 (0: any free port); FoxgloveError otherwise."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise FoxgloveError(f'--foxglove port {port!r} is not an integer in 0..65535')
    return port


def remap_args(ros_args: list[str]) -> list[str]:
    """The remapping rules of ``ros_args`` (all that decides the twin's names), in order."""
    out, in_ros, i = ['--ros-args'], False, 0
    while i < len(ros_args):
        a = ros_args[i]
        if a == '--ros-args':
            in_ros = True
        elif a == '--':
            in_ros = False
        elif in_ros and a in ('-r', '--remap') and i + 1 < len(ros_args):
            out += ['-r', ros_args[i + 1]]
            i += 1
        elif in_ros and a in ('-p', '--param', '--params-file', '--log-level', '-e', '--enclave',
                              '--log-config-file'):
            i += 1
        i += 1
    return out


def marker_scene(markers: Any, timestamp_ns: int | None = None) -> Any:
    """A visualization_msgs/MarkerArray as a ``foxglove.messages.SceneUpdate``.

    One SceneEntity per marker namespace, id ``<ns>/<id>``, in the marker's frame
    (``dea_array``): LINE_LIST / LINE_STRIP -> LinePrimitive (thickness = scale.x [m]),
    SPHERE_LIST / SPHERE -> SpherePrimitive per point (size = scale [m]),
    CUBE / CUBE_LIST -> CubePrimitive. Positions in m.
    """
    from foxglove import messages as fm

    def color(c) -> Any:
        return fm.Color(r=float(c.r), g=float(c.g), b=float(c.b), a=float(c.a) or 1.0)

    def pose(p) -> Any:
        return fm.Pose(position=fm.Vector3(x=p.position.x, y=p.position.y, z=p.position.z),
                       orientation=fm.Quaternion(x=p.orientation.x, y=p.orientation.y,
                                                 z=p.orientation.z, w=p.orientation.w))

    def at(p) -> Any:
        return fm.Pose(position=fm.Vector3(x=p.x, y=p.y, z=p.z),
                       orientation=fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))

    entities = []
    for m in markers.markers:
        sec, nsec = m.header.stamp.sec, m.header.stamp.nanosec
        if timestamp_ns is not None and sec == 0 and nsec == 0:
            sec, nsec = divmod(int(timestamp_ns), 10**9)
        kw: dict[str, list] = {}
        size = fm.Vector3(x=m.scale.x, y=m.scale.y or m.scale.x, z=m.scale.z or m.scale.x)
        if m.type in (m.LINE_LIST, m.LINE_STRIP):
            kind = (fm.LinePrimitiveLineType.LineList if m.type == m.LINE_LIST
                    else fm.LinePrimitiveLineType.LineStrip)
            kw['lines'] = [fm.LinePrimitive(
                type=kind, pose=pose(m.pose), thickness=float(m.scale.x), scale_invariant=False,
                points=[fm.Point3(x=p.x, y=p.y, z=p.z) for p in m.points], color=color(m.color))]
        elif m.type in (m.SPHERE_LIST, m.SPHERE):
            pts = m.points if m.type == m.SPHERE_LIST else [m.pose.position]
            kw['spheres'] = [fm.SpherePrimitive(pose=at(p), size=size, color=color(m.color))
                             for p in pts]
        elif m.type in (m.CUBE_LIST, m.CUBE):
            pts = m.points if m.type == m.CUBE_LIST else [m.pose.position]
            kw['cubes'] = [fm.CubePrimitive(pose=at(p), size=size, color=color(m.color))
                           for p in pts]
        else:
            continue
        entities.append(fm.SceneEntity(
            timestamp=fm.Timestamp(sec=int(sec), nsec=int(nsec)),
            frame_id=m.header.frame_id or FRAME_ID, id=f'{m.ns}/{m.id}', frame_locked=True,
            **kw))
    return fm.SceneUpdate(entities=entities)


class FoxgloveBridge:
    """A Foxglove WebSocket server fed by subscriptions to the twin's topics.

    ``ros_args`` are the twin node's ROS arguments (``['--ros-args', '-r', '__ns:=/left', ...]``):
    the topics are resolved as the node ``dea_twin`` resolves them under those arguments.
    ``start()`` binds the port and starts a spinning thread; ``stop()`` ends both.
    """

    def __init__(self, port: int = DEFAULT_PORT, ros_args: list[str] | None = None, *,
                 host: str = '127.0.0.1', node_name: str = 'dea_twin'):
        self.port = check_port(port)
        self.host = host
        self.ros_args = remap_args(ros_args or [])
        self.node_name = node_name
        self.topics: list[RelayedTopic] = []
        self.scene_topic = ''
        self.messages = 0
        self._last: dict[str, tuple[Any, bytes]] = {}
        self._replay: set[str] = set()
        self._watchers: dict[str, set[int]] = {}       # Foxglove topic -> client ids
        self._subs: dict[str, Any] = {}                # ROS topic -> its subscription
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._server = self._context = self._node = self._executor = None
        self.commands: dict[str, RelayedTopic] = {}      # the command topics clients may publish
        self._client_channels: dict[tuple[int, int], tuple[RelayedTopic, str]] = {}
        self._publishers: dict[str, Any] = {}            # ROS topic -> its publisher
        self.published = 0                               # client messages sent on to ROS

    # -- lifecycle -------------------------------------------------------------
    def start(self) -> 'FoxgloveBridge':
        try:
            import foxglove
            from foxglove.channels import SceneUpdateChannel
        except ImportError:
            raise FoxgloveError('--foxglove needs the foxglove-sdk package '
                                '(pip install foxglove-sdk)') from None
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._context = Context()
        rclpy.init(args=['dea_twin_foxglove', *self.ros_args], context=self._context)
        try:
            resolved = self._resolve_topics()
            self._fox = foxglove.Context()
            self._channels = {}
            for t in resolved:
                self._channels[t.name] = foxglove.Channel(
                    t.name, message_encoding='cdr', context=self._fox,
                    schema=foxglove.Schema(name=t.type, encoding='ros2msg',
                                           data=t.schema.encode('utf-8')))
            self._scene = SceneUpdateChannel(self.scene_topic, context=self._fox)
            from foxglove.websocket import Capability
            try:
                self._server = foxglove.start_server(
                    name=f'dea_twin {self._twin_name}', host=self.host, port=self.port,
                    context=self._fox, server_listener=_Listener(self),
                    capabilities=[Capability.ClientPublish],
                    supported_encodings=list(CLIENT_ENCODINGS))
            except Exception as e:  # noqa: BLE001 - the SDK raises its own error types
                raise FoxgloveError(f'cannot serve Foxglove on {self.host}:{self.port}: '
                                    f'{shown_text(str(e))}') from None
            self.port = int(self._server.port)
            self.topics = resolved
            self.commands = {t.name: t for t, spec in zip(resolved, TOPICS)
                             if spec.direction == 'in'}
            self._node = rclpy.create_node('dea_twin_foxglove', context=self._context,
                                           use_global_arguments=False,
                                           start_parameter_services=False)
            self._node.create_timer(0.1, self._sync)
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self._node)
        except BaseException:
            self.stop()
            raise
        self._thread = threading.Thread(target=self._spin, name='dea_twin_foxglove', daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop spinning, close the server and the ROS context; idempotent."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        if self._executor is not None:
            self._executor.shutdown(timeout_sec=1.0)
            self._executor = None
        if self._node is not None:
            try:
                self._node.destroy_node()
            except Exception:  # noqa: BLE001 - the context may already be shut down
                pass
            self._node = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        if self._context is not None:
            self._context.try_shutdown()
            self._context = None

    # -- internals -------------------------------------------------------------
    def _resolve_topics(self) -> list[RelayedTopic]:
        """The twin's topics as a node named like the twin resolves them under ros_args."""
        import rclpy
        probe = rclpy.create_node(self.node_name, context=self._context, enable_rosout=False,
                                  start_parameter_services=False)
        try:
            self._twin_name = probe.get_fully_qualified_name()
            self.scene_topic = probe.resolve_topic_name(SCENE_TOPIC)
            return [RelayedTopic(probe.resolve_topic_name(t.name), t.type,
                                 message_definition(t.type), t.qos) for t in TOPICS]
        finally:
            probe.destroy_node()

    def _spin(self) -> None:
        while not self._stop.is_set() and self._context is not None and self._context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.1)
            except Exception:  # noqa: BLE001 - shutting down under the executor
                if self._stop.is_set() or not self._context.ok():
                    return
                raise

    def _on_message(self, name: str, type_name: str, data: bytes) -> None:
        now = time.time_ns()
        ch = self._channels[name]
        ch.log(bytes(data), log_time=now)
        with self._lock:
            self._last[name] = (ch, bytes(data))
            self.messages += 1
        if type_name == 'visualization_msgs/msg/MarkerArray':
            from rclpy.serialization import deserialize_message
            from visualization_msgs.msg import MarkerArray
            scene = marker_scene(deserialize_message(data, MarkerArray), now)
            self._scene.log(scene, log_time=now)
            with self._lock:
                self._last[self.scene_topic] = (self._scene, scene)

    def _watch(self, topic: str, client: int, on: bool) -> None:
        """A Foxglove client (un)subscribed: the timer follows with the ROS subscriptions."""
        with self._lock:
            ids = self._watchers.setdefault(topic, set())
            (ids.add if on else ids.discard)(client)
            if on:
                self._replay.add(topic)

    def client_advertise(self, client: int, channel: int, topic: str, encoding: str) -> None:
        """A client advertised a channel: accepted when it is one of the twin's command
        topics in an encoding the server takes; else one warning line."""
        target = self.commands.get(topic)
        if target is None or encoding not in CLIENT_ENCODINGS:
            why = (f'not a command topic of the twin ({", ".join(sorted(self.commands))})'
                   if target is None else
                   f'encoding {encoding!r} is not one of {", ".join(CLIENT_ENCODINGS)}')
            _warn(f'foxglove: client {client} may not publish on {shown(topic, 100)}: {why}')
            return
        with self._lock:
            if topic not in self._publishers:
                from .recorder import message_class
                self._publishers[topic] = self._node.create_publisher(
                    message_class(target.type), topic, target.qos)
            self._client_channels[(client, channel)] = (target, encoding)

    def client_unadvertise(self, client: int, channel: int) -> None:
        with self._lock:
            self._client_channels.pop((client, channel), None)

    def client_message(self, client: int, channel: int, data: bytes) -> None:
        """A client's message on an accepted channel, sent on to the twin's topic."""
        with self._lock:
            found = self._client_channels.get((client, channel))
            pub = None if found is None else self._publishers.get(found[0].name)
        if found is None or pub is None:
            return                  # refused at advertise (said so then)
        target, encoding = found
        try:
            msg = bytes(data) if encoding == 'cdr' else json_message(pub.msg_type, data)
        except ValueError as e:
            _warn(f'foxglove: client {client} message on {target.name}: {e}')
            return
        pub.publish(msg)
        with self._lock:
            self.published += 1

    def wanted_ros_topics(self) -> set[str]:
        """The ROS topics some Foxglove client needs now (the scene needs the markers)."""
        with self._lock:
            watched = {t for t, ids in self._watchers.items() if ids}
        out = {t.name for t in self.topics if t.name in watched}
        if self.scene_topic in watched:
            out |= {t.name for t in self.topics if t.type == 'visualization_msgs/msg/MarkerArray'}
        return out

    def _sync(self) -> None:
        """Subscribe to what is watched (and only that: the twin skips the outputs nobody
        subscribes to), then give new watchers the last message of their topic."""
        from .recorder import message_class
        wanted = self.wanted_ros_topics()
        for t in self.topics:
            if t.name in wanted and t.name not in self._subs:
                # the twin's own QoS: the markers stay transient local ("latched")
                self._subs[t.name] = self._node.create_subscription(
                    message_class(t.type), t.name,
                    lambda data, name=t.name, ty=t.type: self._on_message(name, ty, data),
                    t.qos, raw=True)
            elif t.name not in wanted and t.name in self._subs:
                self._node.destroy_subscription(self._subs.pop(t.name))
                with self._lock:
                    self._last.pop(t.name, None)
                    if t.type == 'visualization_msgs/msg/MarkerArray':
                        self._last.pop(self.scene_topic, None)
        with self._lock:
            todo = [self._last[t] for t in self._replay if t in self._last]
            self._replay.clear()
        now = time.time_ns()
        for ch, msg in todo:
            ch.log(msg, log_time=now)


class _Listener:
    """foxglove ServerListener: subscriptions follow the Foxglove clients' subscriptions."""

    def __getattr__(self, name: str):
        if name.startswith('on_'):           # every other server event: nothing to do
            return lambda *args, **kwargs: None
        raise AttributeError(name)

    def __init__(self, bridge: FoxgloveBridge):
        self._bridge = bridge

    def on_subscribe(self, client, channel) -> None:
        self._bridge._watch(channel.topic, client.id, True)

    def on_unsubscribe(self, client, channel) -> None:
        self._bridge._watch(channel.topic, client.id, False)

    def on_client_advertise(self, client, channel) -> None:
        self._bridge.client_advertise(client.id, channel.id, channel.topic, channel.encoding)

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        self._bridge.client_unadvertise(client.id, client_channel_id)

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        self._bridge.client_message(client.id, client_channel_id, data)


# The largest JSON command a client may send [bytes]: a voltage list of 10 000 taxels
# is ~200 kB; beyond this the text is refused before it is parsed.
MAX_JSON_BYTES = 1 << 20


def json_message(msg_type: Any, data: bytes) -> Any:
    """A ROS message of ``msg_type`` from a client's JSON object: each top-level key a
    field of the type (the numbers and names of a Float64MultiArray or JointState;
    ``layout`` and ``header`` are left at their defaults). ValueError naming the problem."""
    import json
    if len(data) > MAX_JSON_BYTES:
        raise ValueError(f'JSON of {len(data)} bytes is over {MAX_JSON_BYTES}')
    try:
        obj = json.loads(bytes(data).decode('utf-8'))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f'not JSON ({shown_text(str(e), 80)})') from None
    if not isinstance(obj, dict):
        raise ValueError(f'expected a JSON object, got {type(obj).__name__}')
    msg = msg_type()
    fields = msg.get_fields_and_field_types()
    for key, value in obj.items():
        if key in ('layout', 'header'):
            continue
        if key not in fields:
            raise ValueError(f"field {str(key)[:40]!r} is not one of {', '.join(fields)}")
        if 'double' in fields[key] or 'float' in fields[key]:
            value = _floats(value)     # a JSON 4000 is an int; a float64 field wants 4000.0
        try:
            setattr(msg, key, value)
        except (TypeError, ValueError, AssertionError) as e:
            raise ValueError(f'field {key!r}: {str(e)[:120]}') from None
    return msg


def _floats(value: Any) -> Any:
    """JSON ints (not bools) as floats, in a list or alone; anything else as it is."""
    is_int = lambda v: isinstance(v, int) and not isinstance(v, bool)  # noqa: E731
    if isinstance(value, list):
        return [float(v) if is_int(v) else v for v in value]
    return float(value) if is_int(value) else value


# One warning line per WARN_PERIOD [s] at most: a client that streams bad commands at
# 1 kHz must not flood the node's stderr.
WARN_PERIOD = 1.0
_warned = [0.0]


def _warn(text: str) -> None:
    now = time.monotonic()
    if now - _warned[0] >= WARN_PERIOD:
        _warned[0] = now
        print(text, file=sys.stderr, flush=True)


def layout_json(twin: str = '/dea_twin') -> str:
    """The Foxglove layout of config/dea_twin.foxglove.json for the twin ``twin`` (full name).

    Built with foxglove-sdk's ``foxglove.layouts``: the 3D panel (the scene in frame
    dea_array, the ROS markers off so the array is drawn once), plots of the strokes [m]
    and the capacitances [F] per taxel, the diagnostics summary and detail, and the
    commands as raw messages.
    """
    import foxglove.layouts as fl
    twin = '/' + twin.strip('/')
    scene = fl.ThreeDeePanel(title='DEA array (dea_array)', config=fl.ThreeDeeConfig(
        follow_tf=FRAME_ID, fixed_frame=FRAME_ID,
        topics={f'{twin}/scene': fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                f'{twin}/markers': fl.BaseRendererRosMarkerTopicSettings(visible=False)},
        layers={'grid': fl.BaseRendererGridLayerSettings(frame_id=FRAME_ID, size=0.2,
                                                        divisions=20)}))

    def plot(title: str, path: str, label: str) -> Any:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=path, label=label, array_expansion='byIndex',
                                 timestamp_method='headerStamp')],
            show_legend=True, y_axis_label=label))

    content = fl.SplitContainer(direction='row', items=[
        fl.SplitItem(proportion=3, content=scene),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction='column', items=[
            # the stamped forms, by header stamp: simulated time, not when a message
            # arrived (a loaded machine delivers 1 kHz steps in bursts; by receive time a
            # 107 Hz ringing read as a 15 Hz wobble)
            fl.SplitItem(content=plot('Strokes (header stamp)', f'{twin}/strokes_stamped.position',
                                      'stroke [m]')),
            fl.SplitItem(content=plot('Capacitance (header stamp)',
                                      f'{twin}/capacitance_stamped.position', 'capacitance [F]')),
            fl.SplitItem(content=fl.DiagnosticsSummaryPanel(
                title='Diagnostics', config=fl.DiagnosticsSummaryConfig(
                    topic_to_render='/diagnostics', hardware_id_filter=twin))),
            fl.SplitItem(content=fl.DiagnosticsDetailPanel(
                title='Twin health', config=fl.DiagnosticsDetailConfig(
                    topic_to_render='/diagnostics', selected_hardware_id=twin,
                    selected_name=f'{twin}: twin'))),
        ])),
    ])
    return fl.Layout(content=content).to_json()


def main(argv: list[str] | None = None) -> int:
    """``python -m dea_twin.ros.foxglove --layout FILE [--twin /ns/dea_twin]``: write the layout."""
    import argparse
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument('--layout', required=True, metavar='FILE')
    ap.add_argument('--twin', default='/dea_twin')
    a = ap.parse_args(argv)
    import json
    text = json.dumps(json.loads(layout_json(a.twin)), indent=2) + '\n'
    with open(a.layout, 'w', encoding='utf-8') as f:
        f.write(text)
    print(f'{a.layout}: Foxglove layout for {a.twin}')
    return 0


_running: list[FoxgloveBridge] = []


def serve_in_background(port: int, ros_args: list[str] | None = None) -> FoxgloveBridge:
    """Start a :class:`FoxgloveBridge` for the twin that this process runs; stopped at exit.

    Prints one line ``dea-twin run: Foxglove on ws://HOST:PORT (topics ...)`` to stderr.
    """
    bridge = FoxgloveBridge(port, ros_args).start()
    _running.append(bridge)
    atexit.register(bridge.stop)
    print(f'dea-twin run: Foxglove on ws://{bridge.host}:{bridge.port} '
          f'({len(bridge.topics)} topics and {bridge.scene_topic})', file=sys.stderr, flush=True)
    return bridge


if __name__ == '__main__':
    sys.exit(main())
