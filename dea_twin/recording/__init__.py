"""MCAP recordings in the rosbag2 ``ros2`` profile, without rclpy.

- :mod:`.schema`: ``ros2msg`` schema text (a .msg with its dependencies, as rosbag2 writes it);
- :mod:`.qos`: the ``offered_qos_profiles`` channel metadata (rosbag2's YAML);
- :mod:`.writer`: :class:`RecordingWriter`, chunks bounded by time and size;
- :mod:`.reader`: :func:`summarize` and :func:`iter_messages`, also for a truncated file.
"""

from .errors import RecordingError
from .qos import QosRecord, offered_qos_yaml, parse_offered_qos_yaml
from .reader import ChannelSummary, RecordingSummary, iter_messages, summarize
from .schema import MSG_SEPARATOR, message_definition, parse_definition
from .writer import RecordingWriter

__all__ = ['ChannelSummary', 'MSG_SEPARATOR', 'QosRecord', 'RecordingError', 'RecordingSummary',
           'RecordingWriter', 'iter_messages', 'message_definition', 'offered_qos_yaml',
           'parse_definition', 'parse_offered_qos_yaml', 'summarize']
