"""The ``offered_qos_profiles`` of a topic, in the YAML Jazzy's rosbag2 writes (metadata version 9).

One list entry per publisher seen on the topic. Since version 9 (Jazzy),
rosbag2_storage writes the policies by their rmw names
(``rmw_qos_*_policy_to_str``: ``history: keep_last``, ``reliability: reliable``,
``durability: volatile``, ``liveliness: automatic``) and durations as
``{sec, nsec}``; older bags (version <= 8) carry the rmw enum values as integers,
and :func:`parse_offered_qos_yaml` reads both, as rosbag2 does. rmw's infinite
duration is ``{sec: 9223372036, nsec: 854775807}`` (``RMW_DURATION_INFINITE``);
``{0, 0}`` is "unspecified" (the rmw default).
"""

from __future__ import annotations

from dataclasses import dataclass

import yaml

from ..model.errors import SceneError
from ..model.text import shown
from ..yamlio import parse_value
from .errors import RecordingError

# RMW_DURATION_INFINITE = INT64_MAX ns, as rmw_time_t {sec, nsec}.
INFINITE_NS = 2**63 - 1
INFINITE_SEC, INFINITE_NSEC = divmod(INFINITE_NS, 10**9)
# The "infinite" of Foxy-era Fast DDS bags, which rosbag2 reads as infinite too.
_FOXY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF),
                  divmod(0x7FFFFFFFFFFFFFFF, 10**9)}

# rmw enum value -> the name rmw_qos_*_policy_to_str gives (rmw/qos_string_conversions.c).
HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
               4: 'best_available'}
DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
              4: 'best_available'}
LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
              4: 'unknown', 5: 'best_available'}      # 2: deprecated in rmw, kept readable
_POLICIES = (('history', HISTORY), ('reliability', RELIABILITY), ('durability', DURABILITY),
             ('liveliness', LIVELINESS))
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')


@dataclass(frozen=True)
class QosRecord:
    """One offered QoS profile: rmw enum values as ints, durations in ns (0 = unspecified).

    ``None`` for a duration means infinite (``RMW_DURATION_INFINITE``).
    """

    history: int = 1
    depth: int = 10
    reliability: int = 1
    durability: int = 2
    deadline_ns: int | None = 0
    lifespan_ns: int | None = 0
    liveliness: int = 1
    liveliness_lease_duration_ns: int | None = 0
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, table in _POLICIES:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v not in table:
                raise RecordingError(f'QoS {name} {v!r} is not one of {sorted(table)}')
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 0:
            raise RecordingError(f'QoS depth {self.depth!r} is not an integer >= 0')
        for name in _DURATIONS:
            v = getattr(self, name + '_ns')
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                raise RecordingError(f'QoS {name} {v!r} ns is not an integer >= 0')


def _duration(ns: int | None) -> dict[str, int]:
    if ns is None or ns >= INFINITE_NS:
        return {'sec': INFINITE_SEC, 'nsec': INFINITE_NSEC}
    return {'sec': int(ns // 10**9), 'nsec': int(ns % 10**9)}


def qos_dicts(profiles: list[QosRecord]) -> list[dict]:
    """The profiles as the version 9 mapping (names, {sec, nsec}), for metadata.yaml."""
    out = []
    for p in profiles:
        if not isinstance(p, QosRecord):
            raise RecordingError(f'QoS profile {p!r} is not a QosRecord')
        out.append({
            'history': HISTORY[p.history], 'depth': int(p.depth),
            'reliability': RELIABILITY[p.reliability], 'durability': DURABILITY[p.durability],
            'deadline': _duration(p.deadline_ns), 'lifespan': _duration(p.lifespan_ns),
            'liveliness': LIVELINESS[p.liveliness],
            'liveliness_lease_duration': _duration(p.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': bool(p.avoid_ros_namespace_conventions),
        })
    return out


def offered_qos_yaml(profiles: list[QosRecord]) -> str:
    """The YAML text of a list of offered profiles (MCAP channel metadata); '[]' when empty."""
    out = qos_dicts(profiles)
    return yaml.safe_dump(out, sort_keys=False, default_flow_style=False) if out else '[]\n'


def _policy(d: dict, name: str, table: dict[int, str]) -> int:
    v = d[name]
    if isinstance(v, int) and not isinstance(v, bool):
        if v not in table:
            raise RecordingError(f'offered_qos_profiles {name} {v!r} is not an rmw value')
        return v
    by_name = {n: k for k, n in table.items()}
    if v not in by_name:
        raise RecordingError(f'offered_qos_profiles {name} {v!r} is not one of '
                             f'{", ".join(sorted(by_name))}')
    return by_name[v]


def _parse_duration(d: dict) -> int | None:
    sec, nsec = int(d['sec']), int(d['nsec'])
    if (sec, nsec) in _FOXY_INFINITE or sec * 10**9 + nsec >= INFINITE_NS:
        return None
    return sec * 10**9 + nsec


def parse_qos_dicts(doc: object) -> list[QosRecord]:
    """Read a list of profile mappings (version 9 names or version <= 8 integers)."""
    if not isinstance(doc, list):
        raise RecordingError(f'offered_qos_profiles {shown(doc)} is not a list')
    out = []
    for d in doc:
        try:
            out.append(QosRecord(
                _policy(d, 'history', HISTORY), int(d['depth']),
                _policy(d, 'reliability', RELIABILITY), _policy(d, 'durability', DURABILITY),
                _parse_duration(d['deadline']), _parse_duration(d['lifespan']),
                _policy(d, 'liveliness', LIVELINESS),
                _parse_duration(d['liveliness_lease_duration']),
                bool(d['avoid_ros_namespace_conventions'])))
        except RecordingError:
            raise
        except (KeyError, TypeError, ValueError) as e:
            raise RecordingError(f'offered_qos_profiles entry {shown(d, 200)} lacks or has a '
                                 f'bad {e}') from None
    return out


def parse_offered_qos_yaml(text: str) -> list[QosRecord]:
    """Read back offered_qos_profiles YAML (ours or rosbag2's); RecordingError when malformed."""
    try:            # the scene files' reading: no aliases, bounded size and depth
        doc = parse_value(text)
    except SceneError as e:
        raise RecordingError(f'offered_qos_profiles: {e}') from None
    return parse_qos_dicts([] if doc is None else doc)
