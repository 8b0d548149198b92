"""Writing MCAP in the rosbag2 ``ros2`` profile, with chunks bounded by time and size.

    w = RecordingWriter('run.mcap', chunk_seconds=0.5, chunk_bytes=256 * 1024)
    ch = w.add_channel('/dea_twin/strokes', 'std_msgs/msg/Float64MultiArray',
                       message_definition('std_msgs/msg/Float64MultiArray'), qos_yaml)
    w.write(ch, cdr_bytes, log_time_ns, publish_time_ns)
    w.tick()        # call now and then: closes a chunk older than chunk_seconds
    w.close()       # the summary section and footer: a complete file

Each closed chunk is flushed to the file at once, so a process killed with -9
loses only the chunk still open: at most ``chunk_seconds`` of messages (or
``chunk_bytes``), whichever bound is hit first.
"""

from __future__ import annotations

import io
import os
import threading
import time
from typing import IO, Callable

from mcap.writer import CompressionType, Writer

from .errors import RecordingError

PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'


class RecordingWriter:
    """An MCAP file being written; thread-safe; ``close()`` (or a with-block) finishes it."""

    def __init__(self, output: str | os.PathLike | IO[bytes], *, chunk_seconds: float = 0.5,
                 chunk_bytes: int = 256 * 1024, compression: str = 'zstd',
                 clock: Callable[[], float] = time.monotonic):
        if not (isinstance(chunk_seconds, (int, float)) and chunk_seconds > 0):
            raise RecordingError(f'chunk_seconds {chunk_seconds!r} must be a number > 0')
        if not (isinstance(chunk_bytes, int) and chunk_bytes > 0):
            raise RecordingError(f'chunk_bytes {chunk_bytes!r} must be an integer > 0')
        comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE}.get(compression)
        if comp is None:
            raise RecordingError(f"compression '{compression}' is not one of zstd, lz4, none")
        if isinstance(output, (str, os.PathLike)):
            try:
                self._stream: IO[bytes] = open(output, 'wb')
            except OSError as e:
                raise RecordingError(f"cannot write '{os.fspath(output)}': {e.strerror}") from None
            self._owns = True
        elif isinstance(output, io.IOBase) or hasattr(output, 'write'):
            self._stream, self._owns = output, False
        else:
            raise RecordingError(f'output {output!r} is neither a path nor a binary stream')
        self.chunk_seconds, self.chunk_bytes = float(chunk_seconds), chunk_bytes
        self._clock = clock
        self._lock = threading.Lock()
        # The writer's own size trigger is set far above ours: we close chunks ourselves,
        # so that every closed chunk is also flushed to the file.
        self._writer = Writer(self._stream, chunk_size=4 * chunk_bytes + (1 << 20),
                              compression=comp)
        self._writer.start(profile=PROFILE, library='dea_twin')
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._open_bytes = 0
        self._open_since: float | None = None
        self._sequence: dict[int, int] = {}
        self.chunks_closed = 0
        self.messages = 0
        self.closed = False

    def __enter__(self) -> 'RecordingWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add_channel(self, topic: str, type_name: str, schema_text: str, qos_yaml: str,
                    metadata: dict[str, str] | None = None) -> int:
        """Register a topic (once) and return its channel id."""
        if not topic.startswith('/'):
            raise RecordingError(f"topic '{topic}' is not an absolute name")
        with self._lock:
            self._check_open()
            if topic in self._channels:
                return self._channels[topic]
            if type_name not in self._schemas:
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding=SCHEMA_ENCODING, data=schema_text.encode('utf-8'))
            meta = {'offered_qos_profiles': qos_yaml, **(metadata or {})}
            cid = self._writer.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING,
                                                schema_id=self._schemas[type_name],
                                                metadata=meta)
            self._channels[topic] = cid
            return cid

    def write(self, channel_id: int, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Add one serialized (CDR) message."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise RecordingError(f'message data of type {type(data).__name__} is not bytes')
        with self._lock:
            self._check_open()
            seq = self._sequence.get(channel_id, 0)
            self._sequence[channel_id] = seq + 1
            self._writer.add_message(channel_id=channel_id, log_time=int(log_time_ns),
                                     publish_time=int(log_time_ns if publish_time_ns is None
                                                      else publish_time_ns),
                                     data=bytes(data), sequence=seq & 0xFFFFFFFF)
            self.messages += 1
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

    def close(self) -> None:
        """Write the last chunk, the summary and the footer; idempotent."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._writer.finish()
            self._stream.flush()
            if self._owns:
                self._stream.close()

    # -- internals -------------------------------------------------------------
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
        self._writer.flush()      # finalizes the chunk, writes and flushes the stream
        self.chunks_closed += 1
        self._open_bytes, self._open_since = 0, None
