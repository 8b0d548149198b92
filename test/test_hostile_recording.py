"""Hostile recordings: `dea-twin inspect`, `plot`, `recover` and `record --overwrite` on files
made to break them (issue 18's recording cases, then a sweep of surfaces the issue does not
name).

Each case runs the CLI (``dea_twin.cli.main``) in a child process forked from this one
(so the imports are paid once), with a wall-clock timeout and an address-space limit of
what the child already maps plus ``AS_HEADROOM``; the child's exit status, stdout and
stderr are checked: exit 2 with exactly one stderr line naming the problem, or success
with what the case says must hold. The MCAP files are built here record by record with
the ``mcap`` library's record classes, and outputs are read back with the ``mcap``
library's own reader, not this package's.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math
import os
import re
import resource
import signal
import stat
import struct
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pytest
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import (Channel, Chunk, DataEnd, Footer, Header, McapRecord, Message,
                          Schema, Statistics)
from mcap.writer import CompressionType, Writer

from dea_twin.recording import QosRecord, RecordingWriter, message_definition, offered_qos_yaml

MAGIC = b'\x89MCAP0\r\n'
F64 = 'std_msgs/msg/Float64MultiArray'
T0 = 1_700_000_000_000_000_000
AS_HEADROOM = 384 << 20          # bytes a case may map beyond the forked interpreter
TIMEOUT_S = 30.0                # a child still running then is killed (a hang)
BOMB_HEADROOM = 2 << 30         # the zip-bomb cases: room to show what they would take
BOMB_RSS = 128 << 20            # ... and what they may take (each chunk is refused unread)
PARALLEL = 3                    # children at a time (a loaded 2-core host: ~2x faster than 1)
CASE_SECONDS = 15.0             # what any case may take (each takes < 3 s on a loaded 2-core host)
QOS = offered_qos_yaml([QosRecord(depth=3, reliability=2)])


# -- building files ---------------------------------------------------------------------------
def f64(values) -> bytes:
    """CDR of a Float64MultiArray (empty layout), as rosidl lays it out."""
    values = list(values)
    return (b'\x00\x01\x00\x00' + struct.pack('<III', 0, 0, len(values)) + bytes(4)
            + struct.pack(f'<{len(values)}d', *values))


def raw(rec: McapRecord) -> bytes:
    b = RecordBuilder()
    rec.write(b)
    return b.end()


def record_bytes(opcode: int, body: bytes, length: int | None = None) -> bytes:
    """A record with any opcode and any declared length (a lie when ``length`` is given)."""
    return struct.pack('<BQ', opcode, len(body) if length is None else length) + body


def schema(sid: int = 1, name: str = F64, data: bytes | None = None) -> Schema:
    return Schema(id=sid, name=name, encoding='ros2msg',
                  data=message_definition(F64).encode() if data is None else data)


def channel(cid: int = 1, topic: str = '/dea_twin/strokes', sid: int = 1,
            qos: str = QOS) -> Channel:
    return Channel(id=cid, topic=topic, message_encoding='cdr',
                   metadata={'offered_qos_profiles': qos}, schema_id=sid)


def message(cid: int = 1, i: int = 0, data: bytes | None = None) -> Message:
    t = T0 + i * 10_000_000
    return Message(channel_id=cid, log_time=t, publish_time=t, sequence=i,
                   data=f64([i * 1e-6, -i * 1e-6]) if data is None else data)


def mcap_file(data: list[bytes | McapRecord], summary: list[bytes | McapRecord] | None = None,
              *, library: str = 'test builder', data_end: bool = True) -> bytes:
    """MAGIC, Header, ``data``, DataEnd, ``summary`` (None: no summary, no footer), Footer."""
    out = MAGIC + raw(Header('ros2', library))
    for r in data:
        out += r if isinstance(r, bytes) else raw(r)
    if data_end:
        out += raw(DataEnd(0))
    if summary is None:
        return out
    start = len(out) if summary else 0
    for r in summary:
        out += r if isinstance(r, bytes) else raw(r)
    return out + raw(Footer(start, 0, 0)) + MAGIC


def chunk(records: list[McapRecord], compression: str = 'zstd',
          declare: int | None = None) -> Chunk:
    body = b''.join(raw(r) for r in records)
    packed = {'zstd': lambda d: zstandard.ZstdCompressor().compress(d), '': lambda d: d}[
        compression](body)
    return Chunk(compression=compression, data=packed, message_start_time=T0,
                 message_end_time=T0, uncompressed_crc=zlib.crc32(body),
                 uncompressed_size=len(body) if declare is None else declare)


@functools.lru_cache(maxsize=2)
def zero_bomb(size: int) -> Chunk:
    """A zstd chunk of ``size`` zero bytes (issue 18: 1 GiB in 32 KB), built streaming
    (once: ~1 s; copy it with dataclasses.replace before changing a field)."""
    cctx = zstandard.ZstdCompressor(level=1)
    out = io.BytesIO()
    with cctx.stream_writer(out, size=size, closefd=False) as w:
        block = bytes(1 << 20)
        for _ in range(size >> 20):
            w.write(block)
    return Chunk(compression='zstd', data=out.getvalue(), message_start_time=T0,
                 message_end_time=T0, uncompressed_crc=0, uncompressed_size=size)


def good_messages(n: int = 20) -> list[McapRecord]:
    return [schema(), channel(), *[message(1, i) for i in range(n)]]


def stats(count: int, counts: dict[int, int], chunks: int = 0) -> Statistics:
    return Statistics(attachment_count=0, channel_count=len(counts),
                      channel_message_counts=counts, chunk_count=chunks, message_count=count,
                      message_start_time=T0, message_end_time=T0 + 10**9, metadata_count=0,
                      schema_count=1)


def ours(path: Path, n: int = 5, topic: str = '/dea_twin/strokes') -> Path:
    """A recording this package writes (header library 'dea_twin')."""
    with RecordingWriter(path) as w:
        c = w.add_channel(topic, F64, message_definition(F64), QOS)
        for i in range(n):
            w.write(c, f64([i * 1e-6]), T0 + i * 10**7)
    return path


def foreign(path: Path, n: int = 5) -> Path:
    """A complete recording another program wrote (the mcap library's own writer)."""
    with open(path, 'wb') as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile='ros2', library='another writer')
        sid = w.register_schema(F64, 'ros2msg', message_definition(F64).encode())
        cid = w.register_channel('/other', 'cdr', sid, {'offered_qos_profiles': QOS})
        for i in range(n):
            w.add_message(cid, log_time=T0 + i, publish_time=T0 + i, data=f64([i]), sequence=i)
        w.finish()
    return path


def bag_folder(folder: Path, meta: str, mcap: bytes | None = None) -> Path:
    """A bag folder with the given metadata.yaml text and (optionally) folder_0.mcap."""
    folder.mkdir()
    (folder / 'metadata.yaml').write_text(meta)
    if mcap is not None:
        (folder / f'{folder.name}_0.mcap').write_bytes(mcap)
    return folder


def metadata_text(file: str = 'b_0.mcap', topic_metadata: str | None = None,
                  depth: str = '3', version: str = '9') -> str:
    tm = topic_metadata or (
        f"\n        name: /dea_twin/strokes\n        type: {F64}\n"
        "        serialization_format: cdr\n        offered_qos_profiles:\n"
        f"        - {{history: keep_last, depth: {depth}, reliability: best_effort, "
        "durability: volatile, deadline: {sec: 0, nsec: 0}, lifespan: {sec: 0, nsec: 0}, "
        "liveliness: automatic, liveliness_lease_duration: {sec: 0, nsec: 0}, "
        "avoid_ros_namespace_conventions: false}\n        type_description_hash: ''")
    return (f"rosbag2_bagfile_information:\n  version: {version}\n  storage_identifier: mcap\n"
            "  duration: {nanoseconds: 0}\n  starting_time: {nanoseconds_since_epoch: 0}\n"
            "  message_count: 1\n  topics_with_message_count:\n"
            f"  - topic_metadata: {tm}\n    message_count: 1\n"
            f"  relative_file_paths: [{file}]\n  files: []\n  custom_data: null\n"
            "  ros_distro: jazzy\n")


# -- running a case ---------------------------------------------------------------------------
@dataclass
class Run:
    code: int
    out: str
    err: str
    seconds: float
    rss_growth: int = 0           # peak resident set above the parent's at the fork [bytes]

    @property
    def lines(self) -> list[str]:
        return self.err.splitlines()


@dataclass
class _Child:
    pid: int
    started: float
    out: Path
    err: Path
    timeout: float
    rss: int                      # the parent's resident set at the fork [bytes]


def _spawn(argv: list[str], cwd: Path, timeout: float = TIMEOUT_S,
           headroom: int = AS_HEADROOM) -> _Child:
    """Fork a child that runs ``dea-twin argv`` in ``cwd``, its address space capped at what
    it maps at the fork plus ``headroom`` (RLIMIT_AS), stdout and stderr to files."""
    out, err = cwd / '.stdout', cwd / '.stderr'
    rss = int(Path('/proc/self/statm').read_text().split()[1]) * os.sysconf('SC_PAGE_SIZE')
    started = time.monotonic()
    pid = os.fork()
    if pid == 0:                                    # the child: never returns
        code = 70
        try:
            os.dup2(os.open(out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 1)
            os.dup2(os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 2)
            # pytest's capture replaced sys.stdout/stderr: write where the CLI would
            sys.stdout = open(1, 'w', encoding='utf-8', closefd=False)
            sys.stderr = open(2, 'w', encoding='utf-8', closefd=False)
            pages = int(Path('/proc/self/statm').read_text().split()[0])
            cap = pages * os.sysconf('SC_PAGE_SIZE') + headroom
            resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
            os.chdir(cwd)
            from dea_twin.cli import main
            code = main(argv)
            sys.stdout.flush()
            sys.stderr.flush()
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        except BaseException:                       # noqa: BLE001 - a traceback is the finding
            import traceback
            traceback.print_exc()
            code = 99
        finally:
            os._exit(code)
    return _Child(pid, started, out, err, timeout, rss)


def _reap(child: _Child) -> Run | None:
    """The child's Run once it ended (killed, code -9, past its timeout); None while it runs."""
    done, status, usage = os.wait4(child.pid, os.WNOHANG)
    elapsed = time.monotonic() - child.started
    if not done:
        if elapsed < child.timeout:
            return None
        os.kill(child.pid, signal.SIGKILL)
        os.waitpid(child.pid, 0)
        return Run(-9, '', f'(no answer in {child.timeout} s: killed)\n', elapsed)
    return Run(os.waitstatus_to_exitcode(status), child.out.read_text(errors='replace'),
               child.err.read_text(errors='replace'), elapsed,
               usage.ru_maxrss * 1024 - child.rss)


def run_cli(argv: list[str], cwd: Path, timeout: float = TIMEOUT_S,
            headroom: int = AS_HEADROOM) -> Run:
    """``dea-twin argv`` in a forked child (:func:`_spawn`): its exit status and output."""
    child = _spawn(argv, cwd, timeout, headroom)
    while (run := _reap(child)) is None:
        time.sleep(0.01)
    return run


def run_all(jobs: dict[str, tuple[list[str], Path, dict]], parallel: int) -> dict[str, Run]:
    """Every job {key: (argv, cwd, limits)} as :func:`run_cli` would, ``parallel`` at a time
    (the cases are independent, each in its own folder)."""
    todo, running, out = list(jobs.items()), {}, {}
    while todo or running:
        while todo and len(running) < parallel:
            key, (argv, cwd, limits) = todo.pop(0)
            running[key] = _spawn(argv, cwd, **limits)
        for key, child in list(running.items()):
            if (run := _reap(child)) is not None:
                out[key] = run
                del running[key]
        time.sleep(0.005)
    return out


def refused(run: Run, pattern: str) -> None:
    """Exit 2 and one stderr line matching ``pattern``, within CASE_SECONDS."""
    assert run.seconds < CASE_SECONDS, f'{run.seconds:.1f} s'
    assert run.code == 2 and len(run.lines) == 1, (run.code, run.err[-2000:])
    assert re.search(pattern, run.lines[0], re.S), run.lines[0]


def worked(run: Run, pattern: str = '') -> None:
    """Exit 0, at most one stderr line (recover's and plot's report; no warnings), and
    ``pattern`` found in stdout + stderr, within CASE_SECONDS."""
    assert run.seconds < CASE_SECONDS, f'{run.seconds:.1f} s'
    assert run.code == 0 and len(run.lines) <= 1, (run.code, run.err[-2000:])
    assert re.search(pattern, run.out + run.err, re.S), (run.out[-1000:], run.err[-1000:])


@pytest.fixture(scope='module', autouse=True)
def preloaded():
    """What the children would import, imported once before they are forked."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot  # noqa: F401

    import dea_twin.cli.inspect  # noqa: F401
    import dea_twin.cli.plot  # noqa: F401
    import dea_twin.cli.recover  # noqa: F401
    import dea_twin.recording.recover  # noqa: F401
    from dea_twin.recording.samples import typestore
    typestore()                     # plot's decoder, made once (rosbags' Jazzy types)


# -- the cases --------------------------------------------------------------------------------
@dataclass
class Case:
    """One hostile input: ``build(tmp)`` makes the files and returns the CLI arguments;
    ``check(run, tmp)`` asserts what must hold (a refusal, or a success and its result)."""

    name: str
    build: Callable[[Path], list[str]]
    check: Callable[[Run, Path], None]
    issue: bool = False            # named in issue 18 (else: found by the sweep)
    limits: dict = field(default_factory=dict)


CASES: list[Case] = []


def case(name: str, *, issue: bool = False, **limits):
    def wrap(fn):
        build, check = fn()
        CASES.append(Case(name, build, check, issue, limits=limits))
        return fn
    return wrap


def _file(tmp: Path, data: bytes, name: str = 'in.mcap') -> Path:
    (tmp / name).write_bytes(data)
    return tmp / name


def _each(cmd: str, tmp: Path, src: Path) -> list[str]:
    return {'inspect': ['inspect', str(src)], 'plot': ['plot', str(src), '-o', str(tmp / 'p.png')],
            'recover': ['recover', str(src), '-o', str(tmp / 'fixed')]}[cmd]


def _read_back(folder: Path) -> list[tuple[str, int]]:
    """(topic, log time) of every message of a recovery, by the mcap library's reader."""
    mcap = next(folder.glob('*.mcap')) if folder.is_dir() else folder
    with open(mcap, 'rb') as f:
        return [(c.topic, m.log_time) for _, c, m in make_reader(f).iter_messages()]


# Issue 18: a 32 KB chunk that decompresses to 1 GiB of zeros (1.17 GB, ~170 s before).
for _cmd in ('inspect', 'plot', 'recover'):
    def _bomb(cmd=_cmd):
        def build(tmp):
            data = mcap_file([raw(schema()), raw(channel()), zero_bomb(1 << 30)], [])
            assert len(data) < 64 * 1024
            return _each(cmd, tmp, _file(tmp, data))

        def check(run, tmp):
            assert run.rss_growth < BOMB_RSS, f'{run.rss_growth / 2**20:.0f} MiB'
            if cmd == 'plot':
                refused(run, 'holds no activation, voltage, strokes')
            else:
                worked(run, r'declares 1073741824 bytes uncompressed')
        return build, check
    # the headroom lets the old code show its 1.17 GB (instead of failing on the cap)
    case(f'{_cmd}: zstd chunk of 1 GiB zeros in 32 KB', issue=True,
         headroom=BOMB_HEADROOM)(_bomb)


@case('inspect: chunk declaring 4 kB that holds 1 GiB of zeros')
def _():
    def build(tmp):
        c = dataclasses.replace(zero_bomb(1 << 30), uncompressed_size=4096)
        return ['inspect', str(_file(tmp, mcap_file([c], [])))]
    return build, lambda run, tmp: (worked(run, r'declares 4096 bytes uncompressed, holds more'),
                                   run.seconds < 15 or pytest.fail(str(run.seconds)))


# Issue 18: payloads that are not CDR of their type (rclpy's RMWError in `plot`).
@case('plot: strokes payloads that are not CDR', issue=True)
def _():
    def build(tmp):
        bad = [message(1, i, data=bytes([0, 1, 0, 0]) + b'\xff' * (8 + i)) for i in range(3)]
        return _each('plot', tmp, _file(tmp, mcap_file([schema(), channel(), *bad], [])))
    return build, lambda run, tmp: refused(run, r'message 1 on /dea_twin/strokes .* is not a valid '
                                              + F64)


# Issue 18: topic_metadata of the wrong type in metadata.yaml (AttributeError).
for _tm in ('5', '[a, b]', 'text', 'null'):
    def _meta(tm=_tm):
        def build(tmp):
            return ['inspect', str(bag_folder(tmp / 'b', metadata_text(topic_metadata=tm),
                                              mcap_file(good_messages(), [])))]
        return build, lambda run, tmp: refused(run, r'topic_metadata')
    case(f'inspect: topic_metadata: {_tm}', issue=True)(_meta)


# Issue 18: a schema that is not UTF-8 (UnicodeDecodeError in inspect, plot and recover).
def _bad_schema_file(tmp: Path) -> Path:
    return _file(tmp, mcap_file([schema(data=b'float64[] data\n\xff\xfe'), channel(),
                                 *[message(1, i) for i in range(4)],
                                 schema(2), channel(2, '/dea_twin/capacitance', 2),
                                 *[message(2, i) for i in range(3)]], []))


@case('inspect: a schema that is not UTF-8', issue=True)
def _():
    return (lambda tmp: ['inspect', str(_bad_schema_file(tmp))],
            lambda run, tmp: worked(run, r'Topic: /dea_twin/strokes .* Count: 4'))


@case('plot: a schema that is not UTF-8', issue=True)
def _():
    return (lambda tmp: _each('plot', tmp, _bad_schema_file(tmp)),
            lambda run, tmp: (worked(run, r'strokes \(log time\), capacitance \(log time\) ->'),
                              (tmp / 'p.png').read_bytes()[:4] == b'\x89PNG' or pytest.fail()))


@case('recover: a schema that is not UTF-8 (the other channel recovered)', issue=True)
def _():
    def check(run, tmp):
        worked(run, r'3 messages on 1 topics .*skipped channel 1 /dea_twin/strokes: the schema '
                    r'of std_msgs/msg/Float64MultiArray is not UTF-8 .*\(4 messages\)')
        assert _read_back(tmp / 'fixed') == [('/dea_twin/capacitance', T0 + i * 10**7)
                                             for i in range(3)]
    return (lambda tmp: _each('recover', tmp, _bad_schema_file(tmp)), check)


# Issue 18: a summary that lists other topics than the data (KeyError in inspect).
@case('inspect: summary lists another topic than the data', issue=True)
def _():
    def build(tmp):
        data = mcap_file(good_messages(6), [schema(), channel(1, '/elsewhere'), stats(6, {1: 6})])
        return ['inspect', str(_file(tmp, data))]
    return build, lambda run, tmp: worked(
        run, r"Complete: +no - the summary section disagrees with the data \(it lists topics "
             r"\['/elsewhere'\].*Topic: /dea_twin/strokes \| .*Count: 6")


@case('inspect: summary statistics count 2**64-1 messages')
def _():
    def build(tmp):
        data = mcap_file(good_messages(6), [schema(), channel(), stats(2**64 - 1, {1: 6})])
        return ['inspect', str(_file(tmp, data))]
    return build, lambda run, tmp: worked(run, r'it counts 18446744073709551615 messages.*'
                                                r'\nMessages: +6\n')


# Issue 18: one channel with a relative topic or bad QoS text: `recover` recovered nothing.
for _what, _ch in (('a relative topic', channel(2, 'relative/topic', 1)),
                   ('QoS text that is not YAML', channel(2, '/dea_twin/voltage', 1, qos='[{a: ')),
                   ('QoS text of the wrong shape', channel(2, '/dea_twin/voltage', 1,
                                                           qos='- history: sometimes'))):
    def _one_bad(ch=_ch):
        def build(tmp):
            data = mcap_file([*good_messages(5), ch, *[message(2, i) for i in range(7)]], [])
            return _each('recover', tmp, _file(tmp, data))

        def check(run, tmp):
            worked(run, rf'5 messages on 1 topics .*skipped channel 2 '
                        rf'{re.escape(ch.topic)}: .*\(7 messages\)')
            assert _read_back(tmp / 'fixed') == [('/dea_twin/strokes', T0 + i * 10**7)
                                                 for i in range(5)]
        return build, check
    case(f'recover: one channel with {_what}', issue=True)(_one_bad)


# Issue 18: `inspect` printed terminal escape codes from topic names raw.
@case('inspect: escape codes and a bidi override in names', issue=True)
def _():
    def build(tmp):
        recs = [schema(name='std_msgs/msg/\x1b[2J'), channel(1, '/a\x1b]0;owned\x07\u202e\r', 1),
                message(1, 0)]
        return ['inspect', str(_file(tmp, mcap_file(recs, [])))]

    def check(run, tmp):
        worked(run, r'/a\\x1b\]0;owned\\x07\\u202e\\r .*std_msgs/msg/\\x1b\[2J')
        assert not re.search(r'[\x00-\x08\x0b-\x1f\x7f\u202e]', run.out + run.err)
    return build, check


# Issue 18: a symlinked subfolder let metadata.yaml point outside the bag.
@case('inspect: metadata.yaml lists a file through a symlinked subfolder', issue=True)
def _():
    def build(tmp):
        outside = tmp / 'outside'
        outside.mkdir()
        ours(outside / 'secret.mcap')
        b = bag_folder(tmp / 'b', metadata_text(file='sub/secret.mcap'))
        (b / 'sub').symlink_to(outside)
        return ['inspect', str(b)]
    return build, lambda run, tmp: refused(run, r"'sub/secret.mcap' resolves outside the bag")


@case('inspect: the bag file itself a symlink to a file outside')
def _():
    def build(tmp):
        ours(tmp / 'elsewhere.mcap')
        b = tmp / 'b'
        b.mkdir()
        (b / 'b_0.mcap').symlink_to(tmp / 'elsewhere.mcap')
        return ['inspect', str(b)]
    return build, lambda run, tmp: refused(run, r"'b_0.mcap' resolves outside the bag folder")


# Issue 18: integers of > 4300 digits in metadata.yaml and in MCAP channel metadata.
_BIG = '9' * 5000


@case('inspect: metadata.yaml with a 5000-digit depth', issue=True)
def _():
    return (lambda tmp: ['inspect', str(bag_folder(tmp / 'b', metadata_text(depth=_BIG),
                                                   mcap_file(good_messages(), [])))],
            lambda run, tmp: refused(run, r'metadata'))


@case('inspect: metadata.yaml with a 5000-digit version', issue=True)
def _():
    return (lambda tmp: ['inspect', str(bag_folder(tmp / 'b', metadata_text(version=_BIG),
                                                   mcap_file(good_messages(), [])))],
            lambda run, tmp: refused(run, r'metadata'))


@case('recover: MCAP channel QoS metadata with a 5000-digit depth', issue=True)
def _():
    def build(tmp):
        qos = QOS.replace('depth: 3', f'depth: {_BIG}')
        assert qos != QOS
        data = mcap_file([*good_messages(4), channel(2, '/dea_twin/voltage', 1, qos=qos),
                          message(2, 0)], [])
        return _each('recover', tmp, _file(tmp, data))
    return build, lambda run, tmp: worked(run, r'4 messages on 1 topics .*skipped '
                                                r'channel 2 /dea_twin/voltage: .*\(1 messages\)')


# Issue 18: `recover -o FILE --overwrite` deleted a file not named .mcap (a device, as root).
def _fingerprint(p: Path) -> tuple:
    """What a path is and holds (following nothing): type, mode, content or listing, and
    for a symlink its text and its target's fingerprint."""
    st = os.lstat(p)
    if stat.S_ISLNK(st.st_mode):
        return ('link', os.readlink(p), _fingerprint(p.resolve()) if p.resolve().exists() else None)
    if stat.S_ISREG(st.st_mode):
        return ('file', st.st_mode, p.read_bytes())
    if stat.S_ISDIR(st.st_mode):
        return ('dir', sorted((c.name, _fingerprint(c)) for c in p.iterdir()))
    return ('special', st.st_mode, st.st_rdev)


def _overwrite(target: Callable[[Path], Path], cmd: str):
    """``cmd -o TARGET --overwrite`` onto something dea-twin did not write: refused with one
    line, and the target (and what a symlink points to) unchanged."""
    def build(tmp):
        out = target(tmp)
        (tmp / '.target').write_text(str(out))
        (tmp / '.before').write_text(repr(_fingerprint(out)))
        if cmd == 'record':
            return ['record', '-o', str(out), '--overwrite', '/dea_twin/strokes']
        return ['recover', str(ours(tmp / 'src.mcap', 3)), '-o', str(out), '--overwrite']

    def check(run, tmp):
        refused(run, r'--overwrite replaces only a recording dea-twin wrote')
        out = Path((tmp / '.target').read_text())
        assert (tmp / '.before').read_text() == repr(_fingerprint(out))
    return build, check


def _in(name: str, make: Callable[[Path], None]) -> Callable[[Path], Path]:
    def target(tmp: Path) -> Path:
        make(tmp / name)
        return tmp / name
    return target


def _device(p: Path) -> None:
    os.mknod(p, 0o600 | stat.S_IFCHR, os.makedev(1, 3))      # as /dev/null


def _folder_with(*names: str) -> Callable[[Path], None]:
    def make(p: Path) -> None:
        p.mkdir()
        for n in names:
            (p / n).write_text('kept')
    return make


def _foreign_bag(p: Path) -> None:
    p.mkdir()
    foreign(p / f'{p.name}_0.mcap')
    (p / 'metadata.yaml').write_text(metadata_text(file=f'{p.name}_0.mcap'))


def _link_to_ours(p: Path) -> None:
    ours(p.parent / 'real.mcap')
    p.symlink_to(p.parent / 'real.mcap')


_TARGETS = {
    'a file not named .mcap': _in('target', lambda p: p.write_text('precious')),
    'a file named .mcap that is not MCAP': _in('target.mcap', lambda p: p.write_text('notes')),
    'an MCAP file another program wrote': _in('target.mcap', foreign),
    'a symlink to a recording dea-twin wrote': _in('target.mcap', _link_to_ours),
    'a FIFO': _in('target.mcap', os.mkfifo),
    'a character device (as root)': _in('target.mcap', _device),
    'an empty folder': _in('target', lambda p: p.mkdir()),
    'a folder of other files and a metadata.yaml': _in('target', _folder_with('notes.txt',
                                                                              'metadata.yaml')),
    'a bag folder another program wrote': _in('target', _foreign_bag),
}
for _name, _target in _TARGETS.items():
    for _cmd in ('recover', 'record'):
        if _cmd == 'record' and _name not in ('a file not named .mcap', 'a FIFO',
                                                'a bag folder another program wrote'):
            continue
        case(f'{_cmd} --overwrite onto {_name}', issue=True)(
            lambda t=_target, c=_cmd: _overwrite(t, c))


@case('recover --overwrite onto a recording dea-twin wrote: replaced')
def _():
    def build(tmp):
        ours(tmp / 'old.mcap', 9, topic='/old')
        return ['recover', str(ours(tmp / 'src.mcap', 3)), '-o', str(tmp / 'old.mcap'),
                '--overwrite']

    def check(run, tmp):
        worked(run, r'rewrote 3 messages on 1 topics')
        assert [t for t, _ in _read_back(tmp / 'old.mcap')] == ['/dea_twin/strokes'] * 3
    return build, check


@case('recover --overwrite onto a bag folder dea-twin wrote: replaced')
def _():
    def build(tmp):
        from dea_twin.recording.bag import BagWriter
        with BagWriter(tmp / 'old') as w:
            c = w.add_channel('/old', F64, message_definition(F64), QOS)
            w.write(c, f64([1.0]), T0)
        return ['recover', str(ours(tmp / 'src.mcap', 4)), '-o', str(tmp / 'old'), '--overwrite']

    def check(run, tmp):
        worked(run, r'rewrote 4 messages on 1 topics')
        assert sorted(p.name for p in (tmp / 'old').iterdir()) == ['metadata.yaml', 'old_0.mcap']
        assert [t for t, _ in _read_back(tmp / 'old')] == ['/dea_twin/strokes'] * 4
    return build, check


# -- the sweep: recording surfaces issue 18 does not name ------------------------------------
def _all_three(name: str, data: Callable[[Path], Path], inspect: Callable[[Run, Path], None],
               plot: Callable[[Run, Path], None] | None = None,
               recover: Callable[[Run, Path], None] | None = None) -> None:
    """The same hostile input given to inspect, plot and recover."""
    for cmd, check in (('inspect', inspect), ('plot', plot or inspect),
                       ('recover', recover or inspect)):
        CASES.append(Case(f'{cmd}: {name}', lambda tmp, c=cmd: _each(c, tmp, data(tmp)), check))


def _bytes(data: bytes | Callable[[], bytes]) -> Callable[[Path], Path]:
    return lambda tmp: _file(tmp, data() if callable(data) else data)


def _refused(pattern: str) -> Callable[[Run, Path], None]:
    return lambda run, tmp: refused(run, pattern)


def _worked(pattern: str = '') -> Callable[[Run, Path], None]:
    return lambda run, tmp: worked(run, pattern)


_PLOTTED = _worked(r'strokes \(log time\) ->')
_NO_PLOT = _refused('holds no activation, voltage, strokes or capacitance messages')
_GOOD = good_messages(6)

_all_three('a zero-length file', _bytes(b''), _refused(r'in.mcap. is not an MCAP file \(bad '
                                                      r'magic: the file is empty\)'))
_all_three('the magic alone', _bytes(MAGIC), _worked(r'Messages: +0'), _NO_PLOT,
           _worked(r'0 messages on 0 topics'))
_all_three('the magic of another MCAP version', _bytes(b'\x89MCAP1\r\n' + bytes(64)),
           _refused(r'not an MCAP file \(bad magic\)'))
_all_three('a file cut inside its header record', _bytes(mcap_file(_GOOD, [])[:14]),
           _worked(r'cut short after 0 complete chunks'), _NO_PLOT, _worked(r'0 messages'))
_all_three('a record declaring 2**64-1 bytes',
           _bytes(lambda: mcap_file([record_bytes(0x05, bytes(30), 2**64 - 1)], [])),
           _worked(r'declares 18446744073709551615 bytes, \d+ are left'), _NO_PLOT,
           _worked(r'0 messages'))
_all_three('a message record shorter than its 22-byte head',
           _bytes(lambda: mcap_file([*_GOOD, record_bytes(0x05, b'\x01\x00' + bytes(8))], [])),
           _worked(r'shorter than its 22-byte head; skipped.*Count: 6'),
           _PLOTTED, _worked(r'6 messages on 1 topics'))
_all_three('a channel whose topic length runs past the record',
           _bytes(lambda: mcap_file([schema(), record_bytes(0x04, b'\x01\x00\x01\x00'
                                                            + b'\xff\xff\xff\xff/x'),
                                     *_GOOD[1:]], [])),
           _worked(r'a field declares 4294967295 bytes, 2 are left in the record; skipped'),
           _PLOTTED, _worked(r'6 messages on 1 topics'))
_all_three('a channel whose topic is not UTF-8',
           _bytes(lambda: mcap_file([schema(), raw(channel(3, '/t'))[:-0 or None].replace(
               b'/t', b'/\xff'), message(3, 1), *_GOOD[1:]], [])),
           _worked(r'not UTF-8.*skipped.*1 messages on undefined channel ids skipped'),
           _PLOTTED, _worked(r'6 messages on 1 topics'))
_all_three('two channel records with one id and different topics',
           _bytes(lambda: mcap_file([*_GOOD, channel(1, '/dea_twin/voltage'), message(1, 99)],
                                    [])),
           _worked(r"channel id 1 redefined as /dea_twin/voltage; the first \(/dea_twin/strokes\) "
                   r'kept.*Count: 7'), _PLOTTED,
           _worked(r'7 messages on 1 topics.*channel id 1 redefined as /dea_twin/voltage'))
_all_three('messages on a channel id never defined',
           _bytes(lambda: mcap_file([*_GOOD, *[message(9, i) for i in range(4)]], [])),
           _worked(r'4 messages on undefined channel ids skipped'), _PLOTTED,
           _worked(r'6 messages on 1 topics.*4 messages on undefined channel ids skipped'))
_all_three('a channel on schema id 0 (no schema)',
           _bytes(lambda: mcap_file([*_GOOD, channel(2, '/dea_twin/voltage', 0), message(2, 0)],
                                    [])),
           _worked(r'/dea_twin/voltage +\| Type:  \| Count: 1'), _PLOTTED,
           _worked(r'6 messages on 1 topics.*channel 2 /dea_twin/voltage: has no schema'))
_all_three('a chunk with an unknown compression',
           _bytes(lambda: mcap_file([Chunk(compression='brotli', data=b'xx', message_start_time=0,
                                           message_end_time=0, uncompressed_crc=0,
                                           uncompressed_size=2)], [])),
           _worked(r"compression 'brotli' is not zstd, lz4 or none"), _NO_PLOT,
           _worked(r'0 messages'))
_all_three('a chunk whose CRC is wrong',
           _bytes(lambda: mcap_file([(lambda c: (setattr(c, 'uncompressed_crc', 1234), c)[1])(
               chunk(_GOOD))], [])),
           _worked(r'chunk 1 .* unreadable \(CRC [0-9a-f]{8} is not the declared 000004d2\)'),
           _NO_PLOT, _worked(r'0 messages'))
_all_three('an uncompressed chunk declaring another size',
           _bytes(lambda: mcap_file([chunk(_GOOD, '', declare=7)], [])),
           _worked(r'declares 7 bytes uncompressed, holds'), _NO_PLOT, _worked(r'0 messages'))
_all_three('a chunk holding a footer record after its messages',
           _bytes(lambda: mcap_file([chunk([*_GOOD, Footer(0, 0, 0), message(1, 50)], '')], [])),
           _worked(r'opcode 0x02 is not a chunk record.*Count: 6'), _PLOTTED,
           _worked(r'6 messages on 1 topics'))
_all_three('an lz4 chunk of 64 MiB of zeros',
           _bytes(lambda: mcap_file([Chunk(compression='lz4', data=__import__('lz4.frame').frame
                                           .compress(bytes(64 << 20)), message_start_time=0,
                                           message_end_time=0, uncompressed_crc=0,
                                           uncompressed_size=64 << 20)], [])),
           _worked(r'opcode 0 is reserved'), _NO_PLOT, _worked(r'0 messages'))
_all_three('100 000 records of an unknown opcode',
           _bytes(lambda: mcap_file([*_GOOD, record_bytes(0x70, b'') * 100_000], [])),
           _worked(r'Count: 6'), _PLOTTED, _worked(r'6 messages on 1 topics'))
_all_three('a footer putting the summary past the end of the file',
           _bytes(lambda: mcap_file(_GOOD, [])[:-len(MAGIC) - 29] + raw(Footer(10**12, 0, 0))
                  + MAGIC),
           _worked(r'summary section at byte 1000000000000, outside'), _PLOTTED,
           _worked(r'6 messages on 1 topics'))
_all_three('a summary section whose CRC is wrong',
           _bytes(lambda: (lambda d: d[:-len(MAGIC) - 4] + b'\x01\x02\x03\x04' + MAGIC)(
               mcap_file(_GOOD, [stats(6, {1: 6}), channel()]))),
           _worked(r'summary section CRC [0-9a-f]{8} is not the declared 04030201'),
           _PLOTTED, _worked(r'6 messages on 1 topics'))
_all_three('data end without a summary or footer (killed during close)',
           _bytes(lambda: mcap_file(_GOOD, None)),
           _worked(r'no footer.*Count: 6'), _PLOTTED, _worked(r'6 messages on 1'))

_all_three('an unreadable chunk before a good one',
           _bytes(lambda: mcap_file([dataclasses.replace(chunk(_GOOD), uncompressed_crc=1),
                                     chunk([_GOOD[0], _GOOD[1], message(1, 40), message(1, 41)])],
                                    [])),
           _worked(r'chunk 1 .* unreadable .*skipped.*Messages: +2\n'), _worked(r'strokes \(log'),
           _worked(r'recovered 2 messages on 1 topics'))
_all_three('one topic on two channels of different types',
           _bytes(lambda: mcap_file([*_GOOD, schema(2, 'sensor_msgs/msg/JointState', b'x'),
                                     channel(2, '/dea_twin/strokes', 2), message(2, 70)], [])),
           _worked(r'Topic: /dea_twin/strokes \| Type: sensor_msgs/msg/JointState \| Count: 1'),
           _worked(r'strokes \(log'),
           _worked(r'6 messages on 1 topics.*skipped channel 2 /dea_twin/strokes: topic '
                   r"'/dea_twin/strokes' was added with type"))


def _bag(tmp: Path, meta: str | None = None, mcap: bytes | None = None, name: str = 'b') -> Path:
    return bag_folder(tmp / name, metadata_text() if meta is None else meta,
                      mcap_file(_GOOD, []) if mcap is None else mcap)


def _bag_then(fn: Callable[[Path], None], **kw) -> Callable[[Path], Path]:
    def build(tmp: Path) -> Path:
        b = _bag(tmp, **kw)
        fn(b)
        return b
    return build


def _replace_with(make: Callable[[Path], None], name: str = 'b_0.mcap') -> Callable[[Path], None]:
    def fn(b: Path) -> None:
        p = b / name
        if p.is_dir():
            p.rmdir()
        else:
            p.unlink()
        make(p)
    return fn


_all_three('a bag whose .mcap is a folder', _bag_then(_replace_with(Path.mkdir)),
           _refused(r"'b_0.mcap' listed in metadata.yaml is missing or not a file"))
_all_three('a bag whose .mcap is a FIFO', _bag_then(_replace_with(os.mkfifo)),
           _refused(r"'b_0.mcap' listed in metadata.yaml is missing or not a file"))
_all_three('a bag whose metadata.yaml is a folder',
           _bag_then(_replace_with(Path.mkdir, 'metadata.yaml')),
           _refused(r'metadata.yaml is not a regular file'))
_all_three('a bag whose metadata.yaml is a FIFO',
           _bag_then(_replace_with(os.mkfifo, 'metadata.yaml')),
           _refused(r'metadata.yaml is not a regular file'))
_all_three('a bare path that is a FIFO',
           lambda tmp: (os.mkfifo(tmp / 'in.mcap'), tmp / 'in.mcap')[1],
           _refused(r'in.mcap. is not a regular file'))
_all_three('a folder that is not a bag', lambda tmp: (tmp / 'empty').mkdir() or tmp / 'empty',
           _refused(r"is not a bag folder \(no metadata.yaml and 0 .mcap files\)"))
_all_three('metadata.yaml listing an absolute path',
           lambda tmp: _bag(tmp, metadata_text(file=str(ours(tmp / 'abs.mcap')))),
           _refused(r'not a file inside the bag folder'))
_all_three('metadata.yaml that is not UTF-8',
           _bag_then(lambda b: (b / 'metadata.yaml').write_bytes(b'rosbag2_bagfile_information:'
                                                                 b' \xff\xfe\n')),
           _refused(r'not UTF-8'))
_all_three('metadata.yaml of 2 MB',
           _bag_then(lambda b: (b / 'metadata.yaml').write_text('#' * (2 << 20))),
           _refused(r'metadata.yaml.*(longer|larger|more) than'))
_all_three('metadata.yaml with a YAML alias bomb',
           _bag_then(lambda b: (b / 'metadata.yaml').write_text(
               'a: &a [x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a]\n'
               'c: &c [*b, *b, *b, *b, *b, *b, *b, *b]\nd: [*c, *c, *c, *c, *c, *c, *c, *c]\n')),
           _refused(r'alias'))
_all_three('metadata.yaml with storage sqlite3',
           lambda tmp: _bag(tmp, metadata_text().replace('storage_identifier: mcap',
                                                         'storage_identifier: sqlite3')),
           _refused(r"uses storage 'sqlite3', not mcap"))
if os.geteuid() != 0:       # root reads a file of mode 000
    _all_three('an .mcap of mode 000',
               lambda tmp: (lambda p: (p.chmod(0), p)[1])(ours(tmp / 'in.mcap')),
               _refused(r'cannot read .*Permission denied'))


# plot: values and shapes a recording may hold.
def _strokes_file(values_of: Callable[[int], list[float]], n: int = 5) -> Callable[[Path], Path]:
    return _bytes(lambda: mcap_file([schema(), channel(),
                                     *[message(1, i, f64(values_of(i))) for i in range(n)]], []))


CASES.append(Case('plot: strokes of inf, -inf and nan', lambda tmp: _each(
    'plot', tmp, _strokes_file(lambda i: [math.inf, -math.inf, math.nan, 1e-6 * i])(tmp)),
    _PLOTTED))
CASES.append(Case('plot: strokes of 1e308', lambda tmp: _each('plot', tmp, _strokes_file(
    lambda i: [1e308 * (-1) ** i, 0.0])(tmp)), _PLOTTED))
CASES.append(Case('plot: strokes of no values', lambda tmp: _each('plot', tmp, _strokes_file(
    lambda i: [])(tmp)), _PLOTTED))
CASES.append(Case('plot: strokes of 200 000 taxels', lambda tmp: _each('plot', tmp, _strokes_file(
    lambda i: [1e-6 * i] * 200_000, 3)(tmp)), _PLOTTED))
CASES.append(Case('plot: log times of 0 and 2**64-1', lambda tmp: _each('plot', tmp, _bytes(
    mcap_file([schema(), channel(), Message(channel_id=1, log_time=0, publish_time=0, sequence=0,
                                            data=f64([1.0])),
               Message(channel_id=1, log_time=2**64 - 1, publish_time=0, sequence=1,
                       data=f64([2.0]))], []))(tmp)), _PLOTTED))
for _kind, _make in (('a FIFO', os.mkfifo), ('a symlink', lambda p: p.symlink_to('/dev/null'))):
    CASES.append(Case(f'plot -o onto {_kind}', lambda tmp, m=_make: (
        m(tmp / 'p.png'), _each('plot', tmp, ours(tmp / 'in.mcap')))[1],
        lambda run, tmp: (refused(run, r'is not a regular file .*not replacing it'),
                          stat.S_ISREG(os.lstat(tmp / 'p.png').st_mode) and pytest.fail())))


# What went wrong before this change (git 2a5a6c8): this harness run against that code,
# each failure read (a traceback, a hang, a loss, a silently wrong result, more than one
# line; a failure only of this file's wording is not counted). The `record --overwrite`
# cases went through the same check_output as `recover`'s.
FAILED_BEFORE = {
    # issue 18, the recording cases
    **{f'{c}: zstd chunk of 1 GiB zeros in 32 KB': 'bomb' for c in ('inspect', 'plot', 'recover')},
    'plot: strokes payloads that are not CDR': 'RMWError',
    **{f'inspect: topic_metadata: {t}': 'AttributeError' for t in ('5', '[a, b]', 'text', 'null')},
    'inspect: a schema that is not UTF-8': 'UnicodeDecodeError',
    'plot: a schema that is not UTF-8': 'UnicodeDecodeError',
    'recover: a schema that is not UTF-8 (the other channel recovered)': 'UnicodeDecodeError',
    'inspect: summary lists another topic than the data': 'KeyError',
    **{f'recover: one channel with {w}': 'nothing recovered' for w in (
        'a relative topic', 'QoS text that is not YAML', 'QoS text of the wrong shape')},
    'inspect: escape codes and a bidi override in names': 'raw escapes',
    'inspect: metadata.yaml lists a file through a symlinked subfolder': 'outside the bag',
    'inspect: metadata.yaml with a 5000-digit depth': 'int limit',
    'inspect: metadata.yaml with a 5000-digit version': 'int limit',
    'recover: MCAP channel QoS metadata with a 5000-digit depth': 'int limit',
    **{f'recover --overwrite onto {t}': 'deleted' for t in (
        'a file not named .mcap', 'a file named .mcap that is not MCAP',
        'an MCAP file another program wrote', 'a symlink to a recording dea-twin wrote', 'a FIFO',
        'a character device (as root)', 'an empty folder', 'a bag folder another program wrote')},
    **{f'record --overwrite onto {t}': 'deleted' for t in (
        'a file not named .mcap', 'a FIFO', 'a bag folder another program wrote')},
    # the sweep
    'inspect: chunk declaring 4 kB that holds 1 GiB of zeros': 'unbounded decompression',
    'inspect: summary statistics count 2**64-1 messages': 'summary trusted',
    'inspect: a summary section whose CRC is wrong': 'summary trusted',
    'inspect: the bag file itself a symlink to a file outside': 'outside the bag',
    'plot: a zero-length file': 'not MCAP reported as no messages',
    'plot: the magic of another MCAP version': 'not MCAP reported as no messages',
    **{f'{c}: a channel whose topic length runs past the record': '4 GiB read, rest lost'
       for c in ('inspect', 'plot', 'recover')},
    **{f'{c}: a channel whose topic is not UTF-8': 'rest lost'
       for c in ('inspect', 'plot', 'recover')},
    **{f'{c}: an unreadable chunk before a good one': 'rest lost'
       for c in ('inspect', 'plot', 'recover')},
    'inspect: two channel records with one id and different topics': 'silent',
    'recover: two channel records with one id and different topics': 'silent',
    'inspect: messages on a channel id never defined': 'silent loss',
    'recover: messages on a channel id never defined': 'silent loss',
    'recover: one topic on two channels of different types': 'merged into one type',
    **{f'{c}: an lz4 chunk of 64 MiB of zeros': '18 s' for c in ('inspect', 'plot', 'recover')},
    'plot: strokes of 1e308': 'warning on stderr',
    'plot: strokes of no values': 'warning on stderr',
    'plot: strokes of 200 000 taxels': 'no answer in 30 s',
    'plot -o onto a FIFO': 'replaced',
    'plot -o onto a symlink': 'replaced',
}
DEFECTS = {'issue': 10, 'sweep': 14}   # distinct causes behind FAILED_BEFORE (see the report)


# -- the tests --------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def results(preloaded, tmp_path_factory) -> dict[str, tuple[Path, Run | Exception]]:
    """Every case built, then run PARALLEL at a time: {name: (its folder, its Run, or the
    exception its build raised)}; the root-only cases left out when not root."""
    out: dict[str, tuple[Path, Run | Exception]] = {}
    jobs = {}
    for c in CASES:
        if c.name.endswith('(as root)') and os.geteuid() != 0:
            continue
        tmp = tmp_path_factory.mktemp('case')
        try:
            jobs[c.name] = (c.build(tmp), tmp, c.limits)
        except Exception as e:         # noqa: BLE001 - reported by the case's test
            out[c.name] = (tmp, e)
    for name, run in run_all(jobs, PARALLEL).items():
        out[name] = (jobs[name][1], run)
    return out


@pytest.mark.parametrize('c', CASES, ids=[c.name for c in CASES])
def test_hostile_recording(c: Case, results):
    if c.name not in results:
        pytest.skip('mknod needs root')
    tmp, run = results[c.name]
    if isinstance(run, BaseException):
        raise run
    c.check(run, tmp)


def test_failed_before_names_cases():
    """Every name in FAILED_BEFORE is a case (a renamed case would drop out of the count)."""
    names = {c.name for c in CASES}
    assert set(FAILED_BEFORE) <= names, set(FAILED_BEFORE) - names
    named = sum(c.issue for c in CASES)
    print(f'{len(CASES)} cases ({named} from issue 18, {len(CASES) - named} from the sweep); '
          f'{len(FAILED_BEFORE)} failed before the fix, from {sum(DEFECTS.values())} defects')
