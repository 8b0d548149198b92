"""Rewriting a killed recording (no summary, no footer) into a complete rosbag2 bag.

    r = recover('killed_bag', 'fixed_bag')    # or a bare 'killed.mcap'; '-o fixed.mcap' too
    r.status, r.message, r.messages           # 0, '...', every message of the closed chunks

A channel that cannot be written again (no schema, a schema that is not UTF-8, a
relative topic, offered_qos_profiles that do not parse) is skipped, and the message
names it; the other channels are recovered.

The input is read by the truncation-tolerant scan of :mod:`.reader` (every
complete chunk, CRC checked; the scan stops at the first record cut short), and
every message is written again, with its channel metadata, log and publish times
and sequence number, by the same writer as ``dea-twin record``: so the output
has what every reader expects (summary, chunk and message indexes, statistics,
the ``rosbag2`` metadata record, and metadata.yaml for a folder).
"""

from __future__ import annotations

import contextlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Schema

from .bag import BagWriter, prepare_output, resolve_recording
from .errors import RecordingError, RecordingWriteError
from .mcapio import open_recording
from ..model.text import printable
from .reader import salvage, schema_text
from .typehash import installed_type_hash
from .writer import RecordingWriter

MAX_SKIPS_SHOWN = 3     # skipped channels named in the one-line message


@dataclass(frozen=True)
class RecoverResult:
    """What :func:`recover` did. ``status`` 0: the input complete and every channel written
    again; 1: a truncated or damaged input recovered, or channels skipped (``message``
    names them)."""

    status: int
    message: str
    output: str
    messages: int
    topics: int
    input_note: str


def recover(broken: str | os.PathLike, output: str | os.PathLike, *, overwrite: bool = False,
            compression: str = 'zstd', chunk_bytes: int = 1 << 20) -> RecoverResult:
    """Rewrite ``broken`` (bag folder or .mcap) as ``output`` (a bag folder, or a bare file
    when it ends in .mcap). RecordingError for a bad input or an existing output, before
    anything is written."""
    src = resolve_recording(broken)
    out = Path(output)
    if out.exists() and (out.resolve() == Path(broken).resolve()
                         or out.resolve() == src.resolve()
                         or (out.is_dir() and src.resolve().is_relative_to(out.resolve()))):
        raise RecordingError(f"output '{out}' is the input; write the recovery elsewhere")
    open_recording(src)[0].close()          # a regular MCAP file, before anything is replaced
    prepare_output(out, overwrite)
    kw = {'chunk_seconds': 1e9, 'chunk_bytes': chunk_bytes, 'compression': compression}
    writer = (RecordingWriter(out, **kw) if out.suffix == '.mcap' and not out.is_dir()
              else BagWriter(out, **kw))
    records, notes = salvage(src)
    channels: dict[int, int | None] = {}    # input channel id -> output id; None: skipped
    skipped: dict[int, str] = {}            # input channel id -> why it was skipped
    dropped: dict[int, int] = {}            # input channel id -> its messages not written
    done = False
    try:
        for sc, ch, msg in records:
            if ch.id not in channels:
                channels[ch.id] = _add_channel(writer, sc, ch, skipped)
            cid = channels[ch.id]
            if cid is None:
                dropped[ch.id] = dropped.get(ch.id, 0) + 1
                continue
            writer.write(cid, msg.data, msg.log_time, msg.publish_time, msg.sequence)
        writer.close()
        done = True
    except RecordingWriteError as e:
        why = os.strerror(e.errno) if e.errno else str(e)
        raise RecordingWriteError(f"cannot write the recovery '{out}': {why} (nothing kept; "
                                  'the input is unchanged)', errno=e.errno) from None
    finally:
        if not done:            # disk full, interrupted: no half recovery left behind
            with contextlib.suppress(RecordingError):
                writer.close()
            with contextlib.suppress(OSError):
                shutil.rmtree(out) if out.is_dir() else out.unlink()
    note = notes[0] if notes else ''
    n = writer.messages
    kept = len({c for c in channels.values() if c is not None})
    what = f'{n} messages on {kept} topics -> {out}'
    if skipped:
        what += '; skipped ' + '; '.join(f'{why} ({dropped.get(i, 0)} messages)' for i, why in
                                         list(skipped.items())[:MAX_SKIPS_SHOWN])
        if len(skipped) > MAX_SKIPS_SHOWN:
            what += f'; {len(skipped) - MAX_SKIPS_SHOWN} more channels'
    if note:
        return RecoverResult(1, f'recovered {what}; input: {note}', str(out), n, kept, note)
    if skipped:
        return RecoverResult(1, f'input was complete; rewrote {what}', str(out), n, kept, '')
    return RecoverResult(0, f'input was complete; rewrote {what}', str(out), n, kept, '')


def _add_channel(writer: RecordingWriter, sc: Schema | None, ch: Channel,
                 skipped: dict[int, str]) -> int | None:
    """The output channel of input channel ``ch``; None (and the reason in ``skipped``) when
    it cannot be written: no schema, a schema that is not UTF-8, a relative topic, QoS text
    that does not parse, a topic already written with another type."""
    try:
        if sc is None:
            raise RecordingError('has no schema')
        meta = dict(ch.metadata)
        qos = meta.pop('offered_qos_profiles', '') or '[]'
        type_hash = meta.pop('topic_type_hash', '')
        if not type_hash:
            try:
                type_hash = installed_type_hash(sc.name)
            except RecordingError:
                type_hash = ''
        return writer.add_channel(ch.topic, sc.name, schema_text(sc.data, sc.name), qos, meta,
                                  type_hash=type_hash)
    except RecordingWriteError:
        raise
    except RecordingError as e:
        skipped[ch.id] = f'channel {ch.id} {printable(ch.topic, 80)}: {e}'
        return None
