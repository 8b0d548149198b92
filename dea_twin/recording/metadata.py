"""rosbag2's bag metadata (``metadata.yaml``, version 9 as Jazzy writes it).

The same mapping goes to two places, as rosbag2_storage_mcap does: the bag
folder's ``metadata.yaml`` (under ``rosbag2_bagfile_information``) and, inside
the MCAP file, a Metadata record named ``rosbag2`` whose key
``serialized_metadata`` holds the YAML of the mapping itself.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ..model.errors import SceneError
from ..model.text import shown
from ..yamlio import parse_value, read_yaml
from .errors import RecordingError
from .qos import QosRecord, parse_qos_dicts, qos_dicts

VERSION = 9                     # rosbag2_storage BagMetadata::version in Jazzy
ROS_DISTRO = 'jazzy'
METADATA_FILE = 'metadata.yaml'
MCAP_METADATA_NAME = 'rosbag2'
MCAP_METADATA_KEY = 'serialized_metadata'


@dataclass
class TopicInfo:
    """One topic of a bag: what ``topics_with_message_count`` lists."""

    name: str
    type: str
    offered_qos_profiles: list[QosRecord] = field(default_factory=list)
    type_description_hash: str = ''
    serialization_format: str = 'cdr'
    message_count: int = 0


@dataclass
class BagInfo:
    """The content of metadata.yaml (times in ns since the epoch)."""

    relative_file_paths: list[str]
    topics: list[TopicInfo]
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0
    storage_identifier: str = 'mcap'
    ros_distro: str = ROS_DISTRO
    custom_data: dict[str, str] | None = None

    def to_dict(self) -> dict:
        """The ``rosbag2_bagfile_information`` mapping, key for key as rosbag2 writes it."""
        files = [{'path': p, 'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
                  'duration': {'nanoseconds': self.duration_ns},
                  'message_count': self.message_count} for p in self.relative_file_paths]
        return {
            'version': VERSION,
            'storage_identifier': self.storage_identifier,
            'duration': {'nanoseconds': self.duration_ns},
            'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
            'message_count': self.message_count,
            'topics_with_message_count': [{
                'topic_metadata': {
                    'name': t.name, 'type': t.type,
                    'serialization_format': t.serialization_format,
                    'offered_qos_profiles': qos_dicts(t.offered_qos_profiles),
                    'type_description_hash': t.type_description_hash,
                },
                'message_count': t.message_count} for t in self.topics],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': list(self.relative_file_paths),
            'files': files,
            'custom_data': self.custom_data,
            'ros_distro': self.ros_distro,
        }

    def serialized(self) -> str:
        """The YAML of :meth:`to_dict`, the ``serialized_metadata`` of the MCAP record."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    @classmethod
    def from_dict(cls, d: object) -> 'BagInfo':
        """Read a ``rosbag2_bagfile_information`` mapping (version >= 4); RecordingError if bad."""
        try:
            if not isinstance(d, dict) or int(d['version']) < 4:
                raise RecordingError('is not rosbag2 bag metadata of version >= 4')
            topics = []
            entries = d['topics_with_message_count']
            if not isinstance(entries, list):
                raise RecordingError(f'topics_with_message_count {shown(entries)} is not a list')
            for t in entries:
                t = _mapping(t, 'topics_with_message_count entry')
                m = _mapping(t['topic_metadata'], 'topic_metadata')
                qos = m.get('offered_qos_profiles', [])
                if isinstance(qos, str):        # versions 4..8: a YAML string
                    qos = _bounded_yaml(qos, 'offered_qos_profiles') or []
                topics.append(TopicInfo(_text(m, 'name'), _text(m, 'type'), parse_qos_dicts(qos),
                                        m.get('type_description_hash', '') or '',
                                        _text(m, 'serialization_format'),
                                        int(t['message_count'])))
            files = d['relative_file_paths']
            if not isinstance(files, list) or not all(isinstance(f, str) and f for f in files):
                raise RecordingError(f'relative_file_paths {shown(files)} is not a list of '
                                     'file names')
            return cls(list(files), topics,
                       int(d['starting_time']['nanoseconds_since_epoch']),
                       int(d['duration']['nanoseconds']), int(d['message_count']),
                       _text(d, 'storage_identifier'), d.get('ros_distro', ''),
                       d.get('custom_data'))
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            if isinstance(e, RecordingError):
                raise
            raise RecordingError(f'bag metadata lacks or has a bad {shown(str(e))}') from None


def _mapping(value: object, what: str) -> dict:
    """``value``, which must be a mapping; RecordingError naming ``what`` otherwise."""
    if not isinstance(value, dict):
        raise RecordingError(f'{what} {shown(value)} is not a mapping')
    return value


def _text(d: dict, key: str) -> str:
    """``d[key]``, which must be text (KeyError when missing, as for the other fields)."""
    value = d[key]
    if not isinstance(value, str):
        raise RecordingError(f'{key} {shown(value)} is not text')
    return value


def _bounded_yaml(text: str, what: str) -> object:
    """YAML from a bag, read as scene files are (no aliases, bounded size and depth)."""
    try:
        return parse_value(text)
    except SceneError as e:
        raise RecordingError(f'{what}: {e}') from None


def write_metadata_yaml(folder: str | os.PathLike, info: BagInfo) -> Path:
    """Write ``folder/metadata.yaml`` atomically (a temporary file, then rename)."""
    path = Path(folder) / METADATA_FILE
    tmp = path.with_name(METADATA_FILE + '.tmp')
    text = yaml.safe_dump({'rosbag2_bagfile_information': info.to_dict()}, sort_keys=False,
                          default_flow_style=False)
    try:
        tmp.write_text(text, encoding='utf-8')
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"cannot write '{path}': {e.strerror}") from None
    return path


def read_metadata_yaml(folder: str | os.PathLike) -> BagInfo:
    """Read ``folder/metadata.yaml``; RecordingError when it is missing or malformed."""
    path = Path(folder) / METADATA_FILE
    try:      # the scene files' reading: regular UTF-8 file, 1 MiB, no aliases, 32 levels
        doc = read_yaml(path, 'bag metadata')
    except SceneError as e:
        raise RecordingError(str(e)) from None
    if not isinstance(doc, dict) or 'rosbag2_bagfile_information' not in doc:
        raise RecordingError(f"'{path}' has no rosbag2_bagfile_information")
    try:
        return BagInfo.from_dict(doc['rosbag2_bagfile_information'])
    except RecordingError as e:
        raise RecordingError(f"'{path}' {e}") from None
