"""Reading recordings (bag folder or bare MCAP): a summary like ``ros2 bag info``, every message.

Every reader goes through one linear scan of the data section (:func:`_scan`), which
decodes records with the bounded decoder of :mod:`.mcapio`: every complete chunk is
read (its declared size capped, its CRC checked), an unreadable record or chunk whose
framing is intact is skipped with a note, and the scan stops at the first record cut
short, so a killed recording yields all but the chunk that was open when the writer
died. A complete file's summary section is then checked against what the scan found:
a summary that disagrees with the data (other topics, other counts) is reported and
the data's own counts are used.
"""

from __future__ import annotations

import datetime as dt
import os
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterator

from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Schema

from .bag import resolve_recording
from ..model.text import printable
from .errors import RecordingError
from .mcapio import (MAGIC, BadRecord, CutShort, Framed, SummarySection, chunk_records,
                     open_recording, read_summary, records)
from .metadata import METADATA_FILE

MAX_NOTES = 8           # notes kept per scan; the rest are counted


@dataclass
class ChannelSummary:
    topic: str
    type: str
    message_encoding: str
    schema_encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    offered_qos_profiles: str = ''
    type_description_hash: str = ''


@dataclass
class RecordingSummary:
    path: str
    size: int
    complete: bool                 # True: read whole, and its summary section agrees
    file: str = ''                 # the MCAP file read (path itself, or the bag folder's file)
    metadata_yaml: bool | None = None  # a bag folder: it has metadata.yaml; None: a bare file
    profile: str = ''
    library: str = ''
    message_count: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    chunk_count: int = 0
    channels: list[ChannelSummary] = field(default_factory=list)
    note: str = ''                 # why the file is not complete, what the scan skipped

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def to_dict(self) -> dict:
        d = asdict(self)
        d['duration_s'] = self.duration_s
        return d


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    type: str
    schema_data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes

    @property
    def schema(self) -> str:
        """The schema text; RecordingError when it is not UTF-8."""
        return schema_text(self.schema_data, self.type)

    @property
    def output_name(self) -> str:
        """The topic's name as the twin's tools match it, whatever the namespace: its last
        component ('strokes' for /left/dea_twin/strokes), or 'measured/NAME' for the
        measured outputs (/dea_twin/measured/strokes, MODEL.md 12), so a plot or a fit
        of the exact outputs never mixes the measured ones in."""
        parent, _, name = self.topic.rpartition('/')
        return f'measured/{name}' if parent.rpartition('/')[2] == 'measured' else name


def schema_text(data: bytes, type_name: str) -> str:
    """A schema record's data as text; RecordingError naming the type when it is not UTF-8."""
    try:
        return bytes(data).decode('utf-8')
    except UnicodeDecodeError as e:
        raise RecordingError(f'the schema of {printable(type_name)} is not UTF-8 text '
                             f'({e.reason} at byte {e.start})') from None


@dataclass
class _Scan:
    """What a scan found besides its records: notes, where the data section ended."""

    size: int = 0
    header: Header | None = None
    chunks: int = 0
    truncated: bool = False
    data_end: int | None = None         # byte just past the DataEnd record, if one was read
    summary: SummarySection | str | None = None
    notes: list[str] = field(default_factory=list)
    more_notes: int = 0
    orphans: int = 0                    # messages on a channel id never defined

    def note(self, text: str) -> None:
        if len(self.notes) < MAX_NOTES:
            self.notes.append(text)
        else:
            self.more_notes += 1

    def text(self) -> str:
        notes = list(self.notes)
        if self.orphans:
            notes.append(f'{self.orphans} messages on undefined channel ids skipped')
        if self.more_notes:
            notes.append(f'{self.more_notes} more')
        return '; '.join(notes)


def _scan(path: str, scan: _Scan, *, want_summary: bool = False
          ) -> Iterator[tuple[Schema | None, Channel, Message | None]]:
    """Linear scan of the data section: yields (schema, channel, None) once per channel id
    as it is defined, and (schema, channel, message) per message, in file order."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    f, scan.size = open_recording(path)
    crc = [zlib.crc32(MAGIC)]
    with f:
        try:
            for item in records(f, len(MAGIC), scan.size, crc=crc):
                if isinstance(item, BadRecord):
                    scan.note(f'{item}; skipped')
                    continue
                r = item.record
                if isinstance(r, Chunk):
                    yield from _chunk(r, item, scan, schemas, channels)
                elif isinstance(r, (DataEnd, Footer)):
                    scan.data_end = item.end
                    if isinstance(r, DataEnd) and r.data_section_crc not in (0, crc[0]):
                        scan.note(f'data section CRC {crc[0]:08x} is not the declared '
                                  f'{r.data_section_crc:08x}')
                    break
                else:
                    yield from _record(r, scan, schemas, channels)
        except CutShort as e:
            scan.truncated = True
            scan.note(f'file cut short after {scan.chunks} complete chunks ({e}); the rest is '
                      'lost')
        else:
            if scan.data_end is None:
                scan.truncated = True
                scan.note(f'file cut short after {scan.chunks} complete chunks (no data end '
                          'and summary: the recorder did not finish)')
        if want_summary and not scan.truncated:
            scan.summary = read_summary(f, scan.size, scan.data_end)


def _chunk(chunk: Chunk, where: Framed, scan: _Scan, schemas: dict[int, Schema],
           channels: dict[int, Channel]) -> Iterator[tuple[Schema | None, Channel, Message | None]]:
    """The records of one chunk; an unreadable chunk is skipped with a note."""
    n = scan.chunks + 1
    try:
        inner = list(chunk_records(chunk))
    except RecordingError as e:
        scan.note(f'chunk {n} at byte {where.offset} unreadable ({e}); skipped')
        return
    scan.chunks = n
    for item in inner:
        if isinstance(item, BadRecord):
            scan.note(f'chunk {n}: {item}; the rest of the chunk skipped')
        else:
            yield from _record(item.record, scan, schemas, channels)


def _record(r: object, scan: _Scan, schemas: dict[int, Schema], channels: dict[int, Channel]
            ) -> Iterator[tuple[Schema | None, Channel, Message | None]]:
    """One data record: schemas and channels are kept (a redefinition that differs is
    ignored with a note), a channel is yielded once, a message with its channel."""
    if isinstance(r, Header):
        scan.header = scan.header or r
    elif isinstance(r, Schema):
        if r.id == 0:               # 0 is "no schema" in a channel
            scan.note('a schema record with the reserved id 0 skipped')
            return
        old = schemas.setdefault(r.id, r)
        if old is not r and old != r:
            scan.note(f'schema id {r.id} redefined as {printable(r.name, 80)}; the first '
                      f'({printable(old.name, 80)}) kept')
    elif isinstance(r, Channel):
        old = channels.setdefault(r.id, r)
        if old is r:
            yield schemas.get(r.schema_id), r, None
        elif old != r:
            scan.note(f'channel id {r.id} redefined as {printable(r.topic, 80)}; the first '
                      f'({printable(old.topic, 80)}) kept')
    elif isinstance(r, Message):
        ch = channels.get(r.channel_id)
        if ch is None:
            scan.orphans += 1
            return
        yield schemas.get(ch.schema_id), ch, r


def summarize(path: str | os.PathLike) -> RecordingSummary:
    """The summary of a bag folder or MCAP file, complete or cut short.

    RecordingError if it is not MCAP.
    """
    given = os.fspath(path)
    src = os.fspath(resolve_recording(given))
    scan = _Scan()
    out = RecordingSummary(given, 0, False, src)
    chans: dict[int, ChannelSummary] = {}
    for sc, ch, msg in _scan(src, scan, want_summary=True):
        if msg is None:
            chans[ch.id] = ChannelSummary(
                ch.topic, sc.name if sc else '', ch.message_encoding, sc.encoding if sc else '',
                offered_qos_profiles=ch.metadata.get('offered_qos_profiles', ''),
                type_description_hash=ch.metadata.get('topic_type_hash', ''))
            continue
        c, t = chans[ch.id], msg.log_time
        c.count += 1
        out.message_count += 1
        c.first_ns = t if c.first_ns is None else min(c.first_ns, t)
        c.last_ns = t if c.last_ns is None else max(c.last_ns, t)
        out.start_ns = t if out.start_ns is None else min(out.start_ns, t)
        out.end_ns = t if out.end_ns is None else max(out.end_ns, t)
    out.size, out.chunk_count = scan.size, scan.chunks
    if scan.header is not None:
        out.profile, out.library = scan.header.profile, scan.header.library
    out.channels = [chans[k] for k in sorted(chans)]
    disagreement = '' if scan.truncated else _summary_disagrees(scan.summary, out, chans)
    if disagreement:
        scan.note(disagreement)
    out.note = scan.text()
    out.complete = not out.note         # every note is something missing, skipped or wrong
    if Path(given).is_dir():
        out.metadata_yaml = (Path(given) / METADATA_FILE).is_file()
    return out


def _summary_disagrees(summary: SummarySection | str | None, out: RecordingSummary,
                       chans: dict[int, ChannelSummary]) -> str:
    """Why the summary section cannot be trusted ('' when it matches the data scanned)."""
    if summary is None or isinstance(summary, str):
        return f'{summary or "no summary section"}: scanned linearly'
    st = summary.statistics
    if st is None:
        return 'the summary section has no statistics: scanned linearly'
    listed = {i: c.topic for i, c in summary.channels.items()}
    found = {i: c.topic for i, c in chans.items()}
    counts = {i: c.count for i, c in chans.items() if c.count}
    listed_counts = {i: n for i, n in st.channel_message_counts.items() if n}
    if listed != found or listed_counts != counts or st.message_count != out.message_count:
        what = (f'lists topics {printable(str(sorted(listed.values())), 120)}'
                if listed != found else
                f'counts {st.message_count} messages' if st.message_count != out.message_count
                else 'counts other messages per topic')
        return (f'the summary section disagrees with the data (it {what}; the data has '
                f'{out.message_count} messages on {len(found)} channels): the data is shown')
    return ''


def iter_messages(path: str | os.PathLike, topics: list[str] | None = None
                  ) -> Iterator[RecordedMessage]:
    """Every readable message in file order (all complete chunks of a truncated file).

    ``path`` is a bag folder or an MCAP file.
    """
    wanted = None if topics is None else set(topics)
    for sc, ch, m in _scan(os.fspath(resolve_recording(path)), _Scan()):
        if m is not None and (wanted is None or ch.topic in wanted):
            yield RecordedMessage(ch.topic, sc.name if sc else '', sc.data if sc else b'',
                                  m.log_time, m.publish_time, m.sequence, bytes(m.data))


def salvage(path: str | os.PathLike) -> tuple[Iterator[tuple[Schema | None, Channel, Message]],
                                               list[str]]:
    """Every readable message as mcap records, in file order, and the scan's notes.

    The notes list fills when the iterator ends (why the scan stopped, what it skipped).
    """
    notes: list[str] = []
    src = os.fspath(resolve_recording(path))

    def gen():
        scan = _Scan()
        for sc, ch, m in _scan(src, scan):
            if m is not None:
                yield sc, ch, m
        text = scan.text()
        if text:
            notes.append(text)
    return gen(), notes


def _time(ns: int | None) -> str:
    if ns is None:
        return '-'
    t = dt.datetime.fromtimestamp(ns / 1e9, tz=dt.timezone.utc)
    return f'{t:%Y-%m-%d %H:%M:%S}.{(ns % 10**9) // 1000:06d} UTC ({ns / 1e9:.6f})'


def format_summary(s: RecordingSummary) -> str:
    """The summary as text, laid out like `ros2 bag info`; every name read from the file
    printed with its control characters escaped (:func:`printable`)."""
    topics = [printable(c.topic, 120) for c in s.channels]
    width = max([len(t) for t in topics] + [5])
    path = printable(s.path, 300)
    bag = ('-' if s.metadata_yaml is None else
           f'{path}, with metadata.yaml' if s.metadata_yaml
           else f'{path}, no metadata.yaml: the recorder did not finish')
    note = printable(s.note, 600)
    complete = 'yes' if s.complete else f'no - {note} (dea-twin recover)'
    lines = [
        f'Files:             {printable(s.file or s.path, 300)}',
        f'Bag folder:        {bag}',
        f'Bag size:          {s.size / 1024:.1f} KiB',
        f'Storage id:        mcap (profile {printable(s.profile, 80) or "-"}, '
        f'library {printable(s.library, 80) or "-"})',
        f'Complete:          {complete}',
        f'Duration:          {s.duration_s:.6f} s',
        f'Start:             {_time(s.start_ns)}',
        f'End:               {_time(s.end_ns)}',
        f'Messages:          {s.message_count}',
        f'Chunks:            {s.chunk_count}',
        'Topic information:',
    ]
    for c, topic in zip(s.channels, topics):
        lines.append(f'  Topic: {topic:<{width}} | Type: {printable(c.type, 120)} | '
                     f'Count: {c.count} | '
                     f'Serialization Format: {printable(c.message_encoding, 40)}')
    return '\n'.join(lines)
