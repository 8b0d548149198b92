"""Writing MCAP in the rosbag2 ``ros2`` profile, with chunks bounded by time and size.

    w = RecordingWriter('run.mcap', chunk_seconds=0.5, chunk_bytes=256 * 1024)
    ch = w.add_channel('/dea_twin/strokes', 'std_msgs/msg/Float64MultiArray',
                       message_definition('std_msgs/msg/Float64MultiArray'), [QosRecord()],
                       type_hash='RIHS01_...')
    w.write(ch, cdr_bytes, log_time_ns, publish_time_ns)
    w.tick()        # call now and then: closes a chunk older than chunk_seconds
    w.close()       # the rosbag2 metadata record, the summary and the footer

The records are those rosbag2_storage_mcap writes: channels with message
encoding ``cdr`` and metadata ``offered_qos_profiles`` (Jazzy's YAML) and
``topic_type_hash`` (RIHS01), schemas ``ros2msg``, and at the end a Metadata
record ``rosbag2`` holding the bag metadata. The summary, indexes and statistics
come from the ``mcap`` library's writer.

Each closed chunk is flushed to the file at once, so a process killed with -9
loses only the chunk still open: at most ``chunk_seconds`` of messages (or
``chunk_bytes``), whichever bound is hit first. When the file cannot be written
(disk full, RLIMIT_FSIZE, an I/O error) the recording ends: the file is cut back
to the end of the last closed chunk and :class:`RecordingWriteError` says what
was kept.
"""

from __future__ import annotations

import errno as errno_mod
import io
import os
import threading
import time
from typing import IO, Callable

from mcap.writer import CompressionType, Writer

from ..model.text import shown
from .errors import RecordingError, RecordingWriteError
from .metadata import MCAP_METADATA_KEY, MCAP_METADATA_NAME, BagInfo, TopicInfo
from .qos import QosRecord, offered_qos_yaml, parse_offered_qos_yaml

PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
LIBRARY = 'dea_twin'

def _write_error_text(e: OSError) -> str:
    if e.errno in (errno_mod.ENOSPC, errno_mod.EDQUOT):
        return 'disk full'
    if e.errno == errno_mod.EFBIG:
        return 'file size limit reached'
    return e.strerror or type(e).__name__


class RecordingWriter:
    """An MCAP file being written; thread-safe; ``close()`` (or a with-block) finishes it."""

    def __init__(self, output: str | os.PathLike | IO[bytes], *, chunk_seconds: float = 0.5,
                 chunk_bytes: int = 256 * 1024, compression: str = 'zstd',
                 clock: Callable[[], float] = time.monotonic,
                 relative_file_path: str | None = None):
        if not (isinstance(chunk_seconds, (int, float)) and chunk_seconds > 0):
            raise RecordingError(f'chunk_seconds {chunk_seconds!r} must be a number > 0')
        if not (isinstance(chunk_bytes, int) and chunk_bytes > 0):
            raise RecordingError(f'chunk_bytes {chunk_bytes!r} must be an integer > 0')
        comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}.get(compression)
        if comp is None:
            raise RecordingError(f"compression '{compression}' is not one of zstd, lz4, none")
        self.path: str | None = None
        if isinstance(output, (str, os.PathLike)):
            self.path = os.fspath(output)
            try:
                self._stream: IO[bytes] = open(output, 'wb')
            except OSError as e:
                raise RecordingError(f"cannot write '{self.path}': {e.strerror}") from None
            self._owns = True
        elif isinstance(output, io.IOBase) or hasattr(output, 'write'):
            self._stream, self._owns = output, False
        else:
            raise RecordingError(f'output {output!r} is neither a path nor a binary stream')
        self.relative_file_path = (relative_file_path if relative_file_path is not None
                                   else os.path.basename(self.path or ''))
        self.chunk_seconds, self.chunk_bytes = float(chunk_seconds), chunk_bytes
        self._clock = clock
        self._lock = threading.Lock()
        # The writer's own size trigger is set far above ours: we close chunks ourselves,
        # so that every closed chunk is also flushed to the file.
        self._writer = Writer(self._stream, chunk_size=4 * chunk_bytes + (1 << 20),
                              compression=comp)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[int, TopicInfo] = {}
        self._open_bytes = 0
        self._open_since: float | None = None
        self._sequence: dict[int, int] = {}
        self.chunks_closed = 0
        self.messages = 0
        self.messages_kept = 0          # messages in closed (flushed) chunks
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.closed = False
        self._good_offset = 0
        self._do(lambda: self._writer.start(profile=PROFILE, library=LIBRARY))
        self._do(self._stream.flush)
        self._good_offset = self._tell()

    def __enter__(self) -> 'RecordingWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add_channel(self, topic: str, type_name: str, schema_text: str,
                    offered_qos: str | list[QosRecord],
                    metadata: dict[str, str] | None = None, *, type_hash: str = '') -> int:
        """Register a topic (once) and return its channel id.

        ``offered_qos`` is a list of :class:`QosRecord` or offered_qos_profiles YAML in either
        rosbag2 format; it is written in Jazzy's (version 9) format.
        """
        if not isinstance(topic, str) or not topic.startswith('/'):
            raise RecordingError(f'topic {shown(topic, 80)} is not an absolute name')
        profiles = (parse_offered_qos_yaml(offered_qos) if isinstance(offered_qos, str)
                    else list(offered_qos))
        qos_text = offered_qos_yaml(profiles)
        with self._lock:
            self._check_open()
            if topic in self._channels:
                cid = self._channels[topic]
                if self._topics[cid].type != type_name:
                    raise RecordingError(f'topic {shown(topic, 80)} was added with type '
                                         f'{shown(self._topics[cid].type, 80)}, not '
                                         f'{shown(type_name, 80)}')
                return cid
            if type_name not in self._schemas:
                self._schemas[type_name] = self._do(lambda: self._writer.register_schema(
                    name=type_name, encoding=SCHEMA_ENCODING, data=schema_text.encode('utf-8')))
            meta = {**(metadata or {}), 'offered_qos_profiles': qos_text,
                    'topic_type_hash': type_hash}
            cid = self._do(lambda: self._writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING,
                schema_id=self._schemas[type_name], metadata=meta))
            self._channels[topic] = cid
            self._topics[cid] = TopicInfo(topic, type_name, profiles, type_hash)
            return cid

    def write(self, channel_id: int, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int | None = None) -> None:
        """Add one serialized (CDR) message (times in ns since the epoch)."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise RecordingError(f'message data of type {type(data).__name__} is not bytes')
        with self._lock:
            self._check_open()
            if channel_id not in self._topics:
                raise RecordingError(f'channel {channel_id!r} was not added')
            seq = self._sequence.get(channel_id, 0) if sequence is None else int(sequence)
            self._sequence[channel_id] = seq + 1
            log_time = int(log_time_ns)
            self._do(lambda: self._writer.add_message(
                channel_id=channel_id, log_time=log_time,
                publish_time=int(log_time if publish_time_ns is None else publish_time_ns),
                data=bytes(data), sequence=seq & 0xFFFFFFFF))
            self.messages += 1
            self._topics[channel_id].message_count += 1
            self.start_ns = log_time if self.start_ns is None else min(self.start_ns, log_time)
            self.end_ns = log_time if self.end_ns is None else max(self.end_ns, log_time)
            self._open_bytes += len(data) + 30
            if self._open_since is None:
                self._open_since = self._clock()
            self._maybe_close_chunk()

    def tick(self) -> None:
        """Close the open chunk if it is older than chunk_seconds."""
        with self._lock:
            if not self.closed:
                self._maybe_close_chunk()

    def flush(self) -> None:
        """Close the open chunk now and flush it to the file."""
        with self._lock:
            if not self.closed:
                self._close_chunk()

    def bag_info(self) -> BagInfo:
        """The rosbag2 bag metadata of what was written so far."""
        start = self.start_ns or 0
        return BagInfo([self.relative_file_path] if self.relative_file_path else [],
                       [self._topics[c] for c in sorted(self._topics)], start,
                       (self.end_ns - start) if self.end_ns is not None else 0, self.messages)

    def close(self) -> None:
        """Write the last chunk, the rosbag2 metadata record, the summary and the footer.

        Idempotent. RecordingWriteError when the file cannot be written (it is then cut
        back to the last closed chunk).
        """
        with self._lock:
            if self.closed:
                return
            self._close_chunk()
            info = self.bag_info()
            self._do(lambda: self._writer.add_metadata(
                MCAP_METADATA_NAME, {MCAP_METADATA_KEY: info.serialized()}))
            self._do(self._writer.finish)
            self._do(self._stream.flush)
            self.closed = True
            if self._owns:
                self._do(self._stream.close)

    # -- internals -------------------------------------------------------------
    def _tell(self) -> int:
        try:
            return self._stream.tell()
        except (OSError, AttributeError, ValueError):
            return 0

    def _do(self, fn: Callable[[], object]) -> object:
        """Run one write; on an OSError end the recording at the last closed chunk."""
        try:
            return fn()
        except OSError as e:
            self._fail(e)

    def _fail(self, e: OSError) -> None:
        self.closed = True
        if self._owns:
            try:
                self._stream.close()
            except OSError:
                pass        # the buffered rest cannot be written either
            try:
                os.truncate(self.path, self._good_offset)
            except OSError:
                pass
        what = _write_error_text(e)
        where = f"'{self.path}'" if self.path else 'the recording'
        raise RecordingWriteError(
            f'{what} writing {where}: the recording ends at its last closed chunk '
            f'({self.messages_kept} messages in {self.chunks_closed} chunks, '
            f'{self._good_offset} bytes kept); `dea-twin recover` makes it a complete bag',
            errno=e.errno, messages_kept=self.messages_kept, chunks_kept=self.chunks_closed,
            bytes_kept=self._good_offset) from None

    def _check_open(self) -> None:
        if self.closed:
            raise RecordingError('the recording is already closed')

    def _maybe_close_chunk(self) -> None:
        if self._open_since is None:
            return
        if (self._open_bytes >= self.chunk_bytes
                or self._clock() - self._open_since >= self.chunk_seconds):
            self._close_chunk()

    def _close_chunk(self) -> None:
        if self._open_since is None:
            return
        self._do(self._writer.flush)   # finalizes the chunk, writes and flushes the stream
        self.chunks_closed += 1
        self.messages_kept = self.messages
        self._good_offset = self._tell()
        self._open_bytes, self._open_since = 0, None
