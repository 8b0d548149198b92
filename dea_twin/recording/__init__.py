"""Recordings as rosbag2 writes them (a bag folder with metadata.yaml and MCAP), without rclpy.

- :mod:`.schema`: ``ros2msg`` schema text (a .msg with its dependencies, as rosbag2 writes it);
- :mod:`.typehash`: RIHS01 type description hashes;
- :mod:`.qos`: ``offered_qos_profiles`` (Jazzy's YAML, version 9);
- :mod:`.metadata`: the bag metadata (metadata.yaml and the MCAP ``rosbag2`` record);
- :mod:`.writer`: :class:`RecordingWriter`, one MCAP file, chunks bounded by time and size;
- :mod:`.bag`: :class:`BagWriter`, a bag folder; :func:`resolve_recording`;
- :mod:`.mcapio`: the one bounded decoder of MCAP records (every declared size checked
  against the file, a chunk's decompressed size capped) that every reader uses;
- :mod:`.reader`: :func:`summarize`, :func:`iter_messages`, :func:`salvage`, also for a
  truncated or damaged file;
- :mod:`.recover`: :func:`recover`, a killed recording rewritten as a complete bag.
"""

from .bag import BagWriter, bag_file_name, check_output, prepare_output, resolve_recording
from .errors import RecordingError, RecordingWriteError
from .metadata import BagInfo, TopicInfo, read_metadata_yaml, write_metadata_yaml
from .qos import QosRecord, offered_qos_yaml, parse_offered_qos_yaml
from .reader import ChannelSummary, RecordingSummary, iter_messages, salvage, summarize
from .recover import RecoverResult, recover
from .schema import MSG_SEPARATOR, message_definition, parse_definition
from .typehash import installed_type_hash
from .writer import RecordingWriter

__all__ = ['BagInfo', 'BagWriter', 'ChannelSummary', 'MSG_SEPARATOR', 'QosRecord',
           'RecordingError', 'RecordingSummary', 'RecordingWriteError', 'RecordingWriter',
           'RecoverResult', 'TopicInfo', 'bag_file_name', 'check_output', 'installed_type_hash',
           'iter_messages', 'message_definition', 'offered_qos_yaml', 'parse_definition',
           'parse_offered_qos_yaml', 'prepare_output', 'read_metadata_yaml', 'recover',
           'resolve_recording', 'salvage', 'summarize', 'write_metadata_yaml']
