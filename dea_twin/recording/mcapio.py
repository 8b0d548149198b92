"""The one decoder of MCAP records for every reader of recordings (inspect, plot, recover).

Every size a file declares is checked before anything is allocated for it:

- a record's length against the bytes left in its file (or its chunk), so a record
  never costs more memory than the file's own size;
- a chunk's ``uncompressed_size`` against :func:`chunk_size_cap` (a ratio to its
  compressed size, a floor and a ceiling), before it is decompressed; it is then
  decompressed by a bounded stream (never more than the cap) and must come out at
  exactly the declared size, with the declared CRC;
- every string, map and byte field inside a record against the record's own length
  (:class:`_Strict`: a short read is an error, not a silently short value).

A record whose framing is intact but whose content is bad (a topic that is not
UTF-8, a field running past its record) is reported as :class:`BadRecord` and
skipped by the readers; a record cut short or declaring more bytes than are left
ends the reading (:class:`CutShort`), as a recorder killed mid-write leaves.

The record layouts themselves are the ``mcap`` library's (``mcap.records``); only
the framing and the size checks are here.
"""

from __future__ import annotations

import io
import os
import stat
import struct
import zlib
from dataclasses import dataclass
from typing import IO, Iterator

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd,
                          Footer, Header, McapRecord, Message, MessageIndex, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)

from .errors import RecordingError

MAGIC = b'\x89MCAP0\r\n'
_RECORD_HEAD = struct.Struct('<BQ')          # opcode, length
FOOTER_BYTES = _RECORD_HEAD.size + 20 + len(MAGIC)   # footer record and the closing magic

# Decompressed chunk bounds. Measured on this package's writer (zstd): the twin's
# Float64MultiArray topics compress 10x, 4 kB all-zero payloads 400x, 1 MiB all-zero
# payloads 5700x; the hostile file of issue 18 (1 GiB of zeros in 32 KB) is 32768x.
# A chunk may decompress to CHUNK_FLOOR_BYTES whatever its ratio (so small chunks of
# zero-filled payloads read), beyond that to CHUNK_RATIO times its compressed size,
# and never beyond CHUNK_CEILING_BYTES (twice the largest `dea-twin record
# --chunk-bytes`). Memory and time of a chunk are then bounded by 1000x its file bytes.
CHUNK_RATIO = 1000
CHUNK_FLOOR_BYTES = 8 << 20
CHUNK_CEILING_BYTES = 2 << 30

_READERS = {Opcode.ATTACHMENT: Attachment.read, Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
            Opcode.CHANNEL: Channel.read, Opcode.CHUNK: Chunk.read,
            Opcode.CHUNK_INDEX: ChunkIndex.read, Opcode.DATA_END: DataEnd.read,
            Opcode.FOOTER: Footer.read, Opcode.HEADER: Header.read,
            Opcode.MESSAGE_INDEX: MessageIndex.read, Opcode.METADATA: Metadata.read,
            Opcode.METADATA_INDEX: MetadataIndex.read, Opcode.SCHEMA: Schema.read,
            Opcode.STATISTICS: Statistics.read, Opcode.SUMMARY_OFFSET: SummaryOffset.read}
_IN_CHUNK = frozenset({Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE})


class CutShort(RecordingError):
    """The records end here: one is cut short or declares more bytes than are left."""


class BadRecord(RecordingError):
    """One record is unreadable but its framing is intact: readers skip it and say so."""


@dataclass(frozen=True)
class Framed:
    """One record: its offset in the file (or chunk), its opcode, the parsed record
    (None for an opcode MCAP does not define, which readers skip as the spec says) and
    the offset just past it."""

    offset: int
    opcode: int
    record: McapRecord | None
    end: int


class _Strict(ReadDataStream):
    """A record body whose fields must all lie inside it: a short read raises."""

    def read(self, length: int) -> bytes:
        if length < 0:
            raise BadRecord(f'a field declares {length} bytes')
        data = super().read(length) if length else b''
        if len(data) != length:
            raise BadRecord(f'a field declares {length} bytes, {len(data)} are left in the record')
        return data


def open_recording(path: str | os.PathLike) -> tuple[IO[bytes], int]:
    """``path`` opened for reading and its size in bytes; RecordingError unless it is a
    regular file (a FIFO or a device would block or never end) that starts with the
    MCAP magic."""
    name = os.fspath(path)
    try:
        f = open(name, 'rb', opener=lambda p, flags: os.open(p, flags | os.O_NONBLOCK))
    except OSError as e:
        raise RecordingError(f"cannot read '{name}': {e.strerror}") from None
    st = os.fstat(f.fileno())
    if not stat.S_ISREG(st.st_mode):
        f.close()
        raise RecordingError(f"'{name}' is not a regular file")
    try:
        magic = f.read(len(MAGIC))
    except OSError as e:
        f.close()
        raise RecordingError(f"cannot read '{name}': {e.strerror}") from None
    if magic != MAGIC:
        f.close()
        why = ': the file is empty' if not magic else ''
        raise RecordingError(f"'{name}' is not an MCAP file (bad magic{why})")
    return f, st.st_size


def parse_body(opcode: int, body: bytes) -> McapRecord | None:
    """The record of ``opcode`` from its body bytes; BadRecord if a field runs past it or
    a string is not UTF-8; None for an opcode MCAP does not define."""
    try:
        if opcode == Opcode.MESSAGE:
            if len(body) < 22:
                raise BadRecord(f'a message record of {len(body)} bytes is shorter than its '
                                '22-byte head')
            return Message.read(_Strict(io.BytesIO(body)), len(body))
        reader = _READERS.get(opcode)
        if reader is None:
            if opcode == 0:
                raise BadRecord('opcode 0 is reserved (not an MCAP record)')
            return None
        return reader(_Strict(io.BytesIO(body)))
    except UnicodeDecodeError as e:
        raise BadRecord(f'a text field is not UTF-8 ({e.reason} at byte {e.start})') from None
    except struct.error as e:
        raise BadRecord(str(e)) from None


def records(f: IO[bytes], start: int, end: int, *,
            crc: list[int] | None = None) -> Iterator[Framed | BadRecord]:
    """The records between byte offsets ``start`` and ``end`` of ``f``, each read only
    after its length was checked against ``end``. Yields BadRecord for one that cannot
    be parsed (and goes on); raises CutShort where the framing ends early. With ``crc``
    (a one-item list holding the CRC32 of the bytes before ``start``), ``crc[0]`` is, when
    a record is yielded, the CRC32 of every byte before it (a DataEnd's check)."""
    f.seek(start)
    pos = start
    while pos < end:
        head = f.read(_RECORD_HEAD.size)
        if len(head) < _RECORD_HEAD.size:
            raise CutShort(f'record head at byte {pos} cut short')
        opcode, length = _RECORD_HEAD.unpack(head)
        left = end - pos - _RECORD_HEAD.size
        if length > left:
            raise CutShort(f'record at byte {pos} (opcode 0x{opcode:02x}) declares {length} '
                           f'bytes, {left} are left')
        body = f.read(length)
        if len(body) < length:
            raise CutShort(f'record at byte {pos} cut short')
        nxt = pos + _RECORD_HEAD.size + length
        try:
            item: Framed | BadRecord = Framed(pos, opcode, parse_body(opcode, body), nxt)
        except BadRecord as e:
            item = BadRecord(f'record at byte {pos} (opcode 0x{opcode:02x}): {e}')
        yield item
        if crc is not None:        # after the yield: at a record, crc[0] covers what precedes it
            crc[0] = zlib.crc32(body, zlib.crc32(head, crc[0]))
        pos = nxt


def chunk_size_cap(compressed_bytes: int) -> int:
    """The largest uncompressed size a chunk of ``compressed_bytes`` may declare [bytes]."""
    return min(CHUNK_CEILING_BYTES, max(CHUNK_FLOOR_BYTES, CHUNK_RATIO * compressed_bytes))


def chunk_data(chunk: Chunk) -> bytes:
    """The decompressed records of a chunk, checked against its declared size and CRC;
    RecordingError (before decompressing) when the declared size is above the cap."""
    size, packed = chunk.uncompressed_size, len(chunk.data)
    cap = chunk_size_cap(packed)
    if size > cap:
        raise RecordingError(f'declares {size} bytes uncompressed from {packed} bytes, more '
                             f'than the {cap} allowed ({CHUNK_RATIO}x its compressed size, '
                             f'at least {CHUNK_FLOOR_BYTES}, at most {CHUNK_CEILING_BYTES})')
    try:
        if chunk.compression == '':
            data = chunk.data
        elif chunk.compression == 'zstd':
            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data)) as r:
                data = r.read(size + 1)
        elif chunk.compression == 'lz4':
            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=size + 1)
        else:
            raise RecordingError(f"compression '{chunk.compression[:40]}' is not zstd, lz4 "
                                 'or none')
    except (zstandard.ZstdError, RuntimeError, ValueError) as e:
        if isinstance(e, RecordingError):
            raise
        raise RecordingError(f'does not decompress ({chunk.compression}: {e})') from None
    if len(data) != size:
        raise RecordingError(f'declares {size} bytes uncompressed, holds '
                             f'{"more" if len(data) > size else len(data)}')
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise RecordingError(f'CRC {zlib.crc32(data):08x} is not the declared '
                             f'{chunk.uncompressed_crc:08x}')
    return data


def chunk_records(chunk: Chunk) -> Iterator[Framed | BadRecord]:
    """The records of a chunk (:func:`chunk_data`, then :func:`records` over it). The first
    record that is unreadable or that a chunk may not hold (only schemas, channels and
    messages) ends the chunk, as a BadRecord: a chunk of zeros, or of millions of unknown
    records, costs one record's time, not one per 9 bytes."""
    data = chunk_data(chunk)
    try:
        for item in records(io.BytesIO(data), 0, len(data)):
            if isinstance(item, Framed) and item.opcode not in _IN_CHUNK:
                item = BadRecord(f'record at byte {item.offset}: opcode 0x{item.opcode:02x} '
                                 'is not a chunk record (schema, channel, message)')
            yield item
            if isinstance(item, BadRecord):
                return
    except CutShort as e:
        yield BadRecord(str(e))


def read_footer(f: IO[bytes], size: int) -> Footer | str:
    """The footer of a complete file, or why there is none (a killed recorder's file)."""
    if size < len(MAGIC) + FOOTER_BYTES:
        return 'no footer (the file is too short)'
    f.seek(size - FOOTER_BYTES)
    tail = f.read(FOOTER_BYTES)
    if tail[-len(MAGIC):] != MAGIC:
        return 'no footer (no closing magic)'
    opcode, length = _RECORD_HEAD.unpack(tail[:_RECORD_HEAD.size])
    if opcode != Opcode.FOOTER or length != 20:
        return 'no footer record before the closing magic'
    return Footer.read(_Strict(io.BytesIO(tail[_RECORD_HEAD.size:-len(MAGIC)])))


@dataclass
class SummarySection:
    """What a complete file's summary section says (ids -> records)."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    statistics: Statistics | None


def read_summary(f: IO[bytes], size: int, data_end: int) -> SummarySection | str:
    """The summary section of a file whose data section ends at byte ``data_end``, or why
    it cannot be used (no footer, an offset outside the file, a bad CRC, a bad record)."""
    footer = read_footer(f, size)
    if isinstance(footer, str):
        return footer
    footer_at = size - FOOTER_BYTES
    start = footer.summary_start
    if start == 0:
        return 'the footer lists no summary section'
    if not data_end <= start <= footer_at:
        return (f'the footer puts the summary section at byte {start}, outside '
                f'[{data_end}, {footer_at}]')
    if footer.summary_crc:
        f.seek(start)
        got = zlib.crc32(f.read(footer_at - start + _RECORD_HEAD.size + 16))
        if got != footer.summary_crc:
            return f'summary section CRC {got:08x} is not the declared {footer.summary_crc:08x}'
    out = SummarySection({}, {}, None)
    try:
        for item in records(f, start, footer_at):
            if isinstance(item, BadRecord):
                return f'summary section: {item}'
            r = item.record
            if isinstance(r, Schema):
                out.schemas[r.id] = r
            elif isinstance(r, Channel):
                out.channels[r.id] = r
            elif isinstance(r, Statistics):
                out.statistics = r
    except CutShort as e:
        return f'summary section: {e}'
    return out
