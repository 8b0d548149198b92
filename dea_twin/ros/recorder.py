"""The recorder node: ROS 2 topics, taken serialized, into a rosbag2 bag (or a bare MCAP file).

Each topic is subscribed with ``raw=True`` (the CDR bytes as they came off the
wire) once its type is known: from the twin's topic table for the default
topics, else from the ROS graph when a publisher appears. The subscription QoS
adapts to the publishers, as rosbag2 does (reliable if every publisher is,
transient_local if every publisher is). A topic's channel is registered at its
first message, with the publishers' QoS as ``offered_qos_profiles`` and their
type description hash (``TopicEndpointInfo.topic_type_hash``, as rosbag2 takes it;
the installed rosidl hash when no publisher reports one).
"""

from __future__ import annotations

import importlib
import time
from typing import Any

from rclpy.node import Node
from rclpy.node import NodeNameNonExistentError
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..recording import QosRecord, RecordingWriter, installed_type_hash, message_definition
from ..recording.errors import RecordingError
from ..recording.qos import INFINITE_NS
from .topics import TOPICS


# What every rclpy node has on the graph, not the twin's data.
INFRASTRUCTURE = frozenset({'/rosout', '/parameter_events'})
# ... except the parameter changes: a scene key set live (a fault injected at a simulated
# time, MODEL.md 12) is part of the session, so it is in the bag as rosbag2 records it
# (every node's events on the one global topic; ParameterEvent.node says whose).
PARAMETER_EVENTS = {'/parameter_events': 'rcl_interfaces/msg/ParameterEvent'}


def default_topics(node: str = '/dea_twin') -> dict[str, str]:
    """{absolute topic: type} of everything the twin node ``node`` publishes and
    subscribes, and the parameter events."""
    return {**{t.resolve(node): t.type for t in TOPICS}, **PARAMETER_EVENTS}


def message_class(type_name: str) -> Any:
    """The Python class of 'pkg/msg/Name'; RecordingError when it cannot be imported."""
    parts = type_name.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise RecordingError(f"message type '{type_name}' is not of the form pkg/msg/Name")
    try:
        return getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError):
        raise RecordingError(f"message type '{type_name}' is not installed") from None


def _ns(d: Any) -> int | None:
    """An rclpy Duration in ns; None for rmw's infinite, 0 for unspecified."""
    ns = int(d.nanoseconds)
    return None if ns >= INFINITE_NS else max(ns, 0)


def type_hash_for(type_name: str, infos: list[Any]) -> str:
    """The publishers' common RIHS01 hash, as rosbag2's recorder takes it ('' if they differ);
    the installed rosidl hash when no publisher reports one."""
    hashes = {str(i.topic_type_hash) for i in infos
              if getattr(i, 'topic_type_hash', None) is not None
              and int(getattr(i.topic_type_hash, 'version', 0)) != 0}
    if len(hashes) == 1:
        return hashes.pop()
    if len(hashes) > 1:
        return ''
    try:
        return installed_type_hash(type_name)
    except RecordingError:
        return ''


def qos_record(p: QoSProfile) -> QosRecord:
    return QosRecord(history=int(p.history), depth=int(p.depth),
                     reliability=int(p.reliability), durability=int(p.durability),
                     deadline_ns=_ns(p.deadline), lifespan_ns=_ns(p.lifespan),
                     liveliness=int(p.liveliness),
                     liveliness_lease_duration_ns=_ns(p.liveliness_lease_duration),
                     avoid_ros_namespace_conventions=bool(p.avoid_ros_namespace_conventions))


class RecorderNode(Node):
    """Records ``topics`` ({absolute name: type or None}) into ``writer`` until shut down."""

    def __init__(self, writer: RecordingWriter, topics: dict[str, str | None], *,
                 node_name: str = 'dea_twin_recorder', poll_period: float = 0.1,
                 follow: str | None = None):
        super().__init__(node_name)
        # follow: the full name of a node whose topics are recorded too, as the ROS graph
        # names them (so a remapped topic is recorded under its remapped name).
        self._follow = None if follow is None else follow.rpartition('/')[::-2]
        for t in topics:
            if not t.startswith('/'):
                raise RecordingError(f"topic '{t}' is not an absolute name (start it with /)")
        self._writer = writer
        self._wanted = dict(topics)
        self._subs: dict[str, Any] = {}
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, str] = {}
        self.counts: dict[str, int] = {t: 0 for t in topics}
        self._poll()
        self.create_timer(poll_period, self._poll)
        self.create_timer(min(0.1, writer.chunk_seconds / 4), writer.tick)

    @property
    def subscribed(self) -> list[str]:
        return sorted(self._subs)

    def _followed(self) -> dict[str, str]:
        """{topic: type} the followed node publishes and subscribes, as the graph has them
        (its own infrastructure topics left out); {} until the node is up."""
        if self._follow is None:
            return {}
        name, ns = self._follow
        ns = ns or '/'
        out: dict[str, str] = {}
        for query in (self.get_publisher_names_and_types_by_node,
                      self.get_subscriber_names_and_types_by_node):
            try:
                found = query(name, ns)
            except NodeNameNonExistentError:
                return {}
            out.update({t: types[0] for t, types in found if types and t not in INFRASTRUCTURE})
        return out

    def _poll(self) -> None:
        """Subscribe to every wanted topic whose type is known."""
        for topic, type_name in self._followed().items():
            if topic not in self._wanted:
                self._wanted[topic] = type_name
                self.counts.setdefault(topic, 0)
        graph = dict(self.get_topic_names_and_types())
        for topic, type_name in self._wanted.items():
            if topic in self._subs:
                continue
            type_name = type_name or (graph.get(topic) or [None])[0]
            if type_name is None:
                continue
            if type_name not in self._schemas:
                self._schemas[type_name] = message_definition(type_name)
            self._subs[topic] = self.create_subscription(
                message_class(type_name), topic,
                lambda data, info, t=topic, ty=type_name: self._on_message(t, ty, data, info),
                self._qos_for(topic), raw=True)
            self.get_logger().info(f'recording {topic} [{type_name}]')

    def _qos_for(self, topic: str) -> QoSProfile:
        pubs = [p.qos_profile for p in self.get_publishers_info_by_topic(topic)]
        reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
        latched = bool(pubs) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                          reliability=(ReliabilityPolicy.RELIABLE if reliable
                                       else ReliabilityPolicy.BEST_EFFORT),
                          durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                      else DurabilityPolicy.VOLATILE))

    def _on_message(self, topic: str, type_name: str, data: bytes, info: dict) -> None:
        log_time = time.time_ns()
        cid = self._channels.get(topic)
        if cid is None:
            infos = self.get_publishers_info_by_topic(topic)
            offered = [qos_record(p.qos_profile) for p in infos]
            cid = self._writer.add_channel(topic, type_name, self._schemas[type_name], offered,
                                           type_hash=type_hash_for(type_name, infos))
            self._channels[topic] = cid
        publish_time = int(info.get('source_timestamp') or log_time) if isinstance(info, dict) \
            else log_time
        self._writer.write(cid, data, log_time, publish_time)
        self.counts[topic] = self.counts.get(topic, 0) + 1
