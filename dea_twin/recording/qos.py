"""The ``offered_qos_profiles`` channel metadata, in the YAML rosbag2 writes.

One list entry per publisher seen on the topic, with the rmw enum values as
integers (rosbag2_transport ``YAML::convert<Rosbag2QoS>``; history 1 = keep_last,
reliability 1 = reliable / 2 = best_effort, durability 1 = transient_local /
2 = volatile, durations as sec/nsec).
"""

from __future__ import annotations

from dataclasses import dataclass

import yaml

from .errors import RecordingError

# rmw's "infinite" duration as rosbag2 writes it.
INFINITE_SEC, INFINITE_NSEC = 2147483647, 4294967295


@dataclass(frozen=True)
class QosRecord:
    """One offered QoS profile (rmw enum values as ints, durations in ns; None = infinite)."""

    history: int = 1
    depth: int = 10
    reliability: int = 1
    durability: int = 2
    deadline_ns: int | None = None
    lifespan_ns: int | None = None
    liveliness: int = 1
    liveliness_lease_duration_ns: int | None = None
    avoid_ros_namespace_conventions: bool = False


def _duration(ns: int | None) -> dict[str, int]:
    if ns is None or ns >= INFINITE_SEC * 10**9:
        return {'sec': INFINITE_SEC, 'nsec': INFINITE_NSEC}
    if ns < 0:
        raise RecordingError(f'QoS duration {ns!r} ns is negative')
    return {'sec': int(ns // 10**9), 'nsec': int(ns % 10**9)}


def offered_qos_yaml(profiles: list[QosRecord]) -> str:
    """The YAML text of a list of offered profiles (an empty list gives '[]')."""
    out = []
    for p in profiles:
        if not isinstance(p, QosRecord):
            raise RecordingError(f'QoS profile {p!r} is not a QosRecord')
        out.append({
            'history': int(p.history), 'depth': int(p.depth),
            'reliability': int(p.reliability), 'durability': int(p.durability),
            'deadline': _duration(p.deadline_ns), 'lifespan': _duration(p.lifespan_ns),
            'liveliness': int(p.liveliness),
            'liveliness_lease_duration': _duration(p.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': bool(p.avoid_ros_namespace_conventions),
        })
    return yaml.safe_dump(out, sort_keys=False, default_flow_style=False) if out else '[]\n'


def parse_offered_qos_yaml(text: str) -> list[QosRecord]:
    """Read back the YAML of :func:`offered_qos_yaml`; RecordingError when malformed."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise RecordingError(f'offered_qos_profiles is not YAML: {e}') from None
    if not isinstance(doc, list):
        raise RecordingError(f'offered_qos_profiles {doc!r} is not a list')
    out = []
    for d in doc:
        try:
            dur = lambda k: (None if d[k]['sec'] == INFINITE_SEC  # noqa: E731
                             else d[k]['sec'] * 10**9 + d[k]['nsec'])
            out.append(QosRecord(d['history'], d['depth'], d['reliability'], d['durability'],
                                 dur('deadline'), dur('lifespan'), d['liveliness'],
                                 dur('liveliness_lease_duration'),
                                 d['avoid_ros_namespace_conventions']))
        except (KeyError, TypeError) as e:
            raise RecordingError(f'offered_qos_profiles entry {d!r} lacks {e}') from None
    return out
