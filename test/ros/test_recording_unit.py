"""The pure MCAP code (no ROS processes): schemas, QoS metadata, chunk bounds, truncated files."""

from __future__ import annotations

import io
import json
import os
import subprocess
import struct
import sys

import pytest
from mcap.reader import make_reader

from dea_twin.recording import (MSG_SEPARATOR, QosRecord, RecordingError, RecordingWriter,
                                iter_messages, message_definition, offered_qos_yaml,
                                parse_definition, parse_offered_qos_yaml, summarize)
from dea_twin.recording.schema import default_search_path, find_msg_file

TYPES = ['std_msgs/msg/Float64MultiArray', 'sensor_msgs/msg/JointState',
         'geometry_msgs/msg/PoseArray', 'visualization_msgs/msg/MarkerArray',
         'diagnostic_msgs/msg/DiagnosticArray']


@pytest.mark.parametrize('type_name', TYPES)
def test_schema_is_each_msg_file_with_its_dependencies(type_name):
    text = message_definition(type_name)
    blocks = parse_definition(text)
    pkg, _, name = type_name.split('/')
    assert blocks[''] == find_msg_file(pkg, name).read_text()
    for dep, body in list(blocks.items())[1:]:
        dpkg, dname = dep.split('/')
        assert body == find_msg_file(dpkg, dname).read_text(), dep
    # every non-primitive field type of every block is defined in the schema
    from dea_twin.recording.schema import dependencies
    for dep, body in blocks.items():
        ctx = pkg if dep == '' else dep.split('/')[0]
        for d in dependencies(body, ctx):
            assert d in blocks, f'{d} (used by {dep or type_name}) missing'
    assert text.count(MSG_SEPARATOR) == len(blocks) - 1


def test_schema_layout_matches_rosbag2():
    text = message_definition('std_msgs/msg/Float64MultiArray')
    root = find_msg_file('std_msgs', 'Float64MultiArray').read_text()
    layout = find_msg_file('std_msgs', 'MultiArrayLayout').read_text()
    dim = find_msg_file('std_msgs', 'MultiArrayDimension').read_text()
    assert text == (root + '\n' + '=' * 80 + '\nMSG: std_msgs/MultiArrayLayout\n' + layout
                    + '\n' + '=' * 80 + '\nMSG: std_msgs/MultiArrayDimension\n' + dim)


def test_schema_errors_name_the_type():
    with pytest.raises(RecordingError, match='no_such_pkg/msg/Nope'):
        message_definition('no_such_pkg/msg/Nope')
    with pytest.raises(RecordingError, match="'Float64'"):
        message_definition('Float64')


def test_offered_qos_round_trip():
    profiles = [QosRecord(), QosRecord(depth=1, durability=1, deadline_ns=1_500_000_000,
                                       lifespan_ns=None)]
    text = offered_qos_yaml(profiles)
    assert parse_offered_qos_yaml(text) == profiles
    # Jazzy's rosbag2 (metadata version 9): policies by name, infinite = RMW_DURATION_INFINITE
    assert 'history: keep_last' in text and 'durability: transient_local' in text
    assert 'sec: 9223372036' in text and 'nsec: 854775807' in text
    with pytest.raises(RecordingError):
        parse_offered_qos_yaml('- history: 1\n')


def _write(out, n_msgs: int, chunk_bytes: int = 10**9, chunk_seconds: float = 1e9, clock=None):
    kwargs = {'clock': clock} if clock else {}
    w = RecordingWriter(out, chunk_seconds=chunk_seconds, chunk_bytes=chunk_bytes, **kwargs)
    cid = w.add_channel('/x', 'std_msgs/msg/Float64MultiArray',
                        message_definition('std_msgs/msg/Float64MultiArray'),
                        offered_qos_yaml([QosRecord()]))
    payloads = [bytes([0, 1, 0, 0]) + i.to_bytes(4, 'little') * 8 for i in range(n_msgs)]
    for i, p in enumerate(payloads):
        w.write(cid, p, 1000 + i, 500 + i)
    return w, payloads


def test_round_trip_in_memory_stream():
    buf = io.BytesIO()
    w, payloads = _write(buf, 50, chunk_bytes=300)
    w.close()
    buf.seek(0)
    reader = make_reader(buf)
    assert reader.get_header().profile == 'ros2'
    summary = reader.get_summary()
    ch = next(iter(summary.channels.values()))
    sc = summary.schemas[ch.schema_id]
    assert (ch.message_encoding, sc.encoding, sc.name) == ('cdr', 'ros2msg',
                                                          'std_msgs/msg/Float64MultiArray')
    assert 'offered_qos_profiles' in ch.metadata
    got = [(m.log_time, m.publish_time, m.data) for _, _, m in reader.iter_messages()]
    assert got == [(1000 + i, 500 + i, p) for i, p in enumerate(payloads)]
    assert summary.statistics.chunk_count > 5          # the size bound closed chunks


def test_chunks_close_by_time(tmp_path):
    now = [0.0]
    w, _ = _write(tmp_path / 'a.mcap', 0, chunk_seconds=0.5, clock=lambda: now[0])
    for i in range(10):
        w.write(0 + 1, b'\x00\x01\x00\x00' + bytes(8), i, i)  # channel ids start at 1
        now[0] += 0.2
        w.tick()
    assert w.chunks_closed == 3      # at t = 0.6, 1.2, 1.8 (chunks opened at 0, 0.6, 1.2)
    w.close()


def test_truncated_file_recovers_every_complete_chunk(tmp_path):
    path = tmp_path / 'full.mcap'
    w, payloads = _write(path, 200, chunk_bytes=500)
    w.flush()
    data_end = os.path.getsize(path)     # everything up to here is in closed chunks
    w.close()
    full = summarize(path)
    assert full.complete and full.message_count == 200
    raw = path.read_bytes()
    for cut in (data_end, data_end - 1, data_end // 2, 100):
        part = tmp_path / f'cut{cut}.mcap'
        part.write_bytes(raw[:cut])
        s = summarize(part)
        assert not s.complete and s.note
        msgs = list(iter_messages(part))
        assert [m.data for m in msgs] == payloads[:len(msgs)]     # a prefix, nothing garbled
        assert s.message_count == len(msgs)
        if cut == data_end:
            assert len(msgs) == 200
    # a cut inside a chunk loses only that chunk
    s = summarize(tmp_path / f'cut{data_end - 1}.mcap')
    assert 200 - s.message_count <= 500 // 8 + 1


def test_inspect_cli_json_and_errors(tmp_path):
    path = tmp_path / 'a.mcap'
    w, _ = _write(path, 7)
    w.close()
    out = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'inspect', str(path), '--json'],
                         capture_output=True, text=True, check=True).stdout
    d = json.loads(out)
    assert d['complete'] and d['message_count'] == 7
    assert d['channels'][0]['topic'] == '/x' and d['channels'][0]['count'] == 7
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(b'not mcap at all')
    r = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'inspect', str(bad)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and 'not an MCAP file' in r.stderr


def test_writer_rejects_bad_input(tmp_path):
    with pytest.raises(RecordingError, match='chunk_seconds'):
        RecordingWriter(tmp_path / 'a.mcap', chunk_seconds=0)
    w = RecordingWriter(tmp_path / 'b.mcap')
    with pytest.raises(RecordingError, match="'x'"):
        w.add_channel('x', 'std_msgs/msg/String', '', '[]')
    w.close()
    with pytest.raises(RecordingError, match='closed'):
        w.write(1, b'', 0)


def test_search_path_includes_the_venv():
    assert any((p / 'share' / 'std_msgs').is_dir() for p in default_search_path())


def test_chunk_bomb_is_refused_unread_in_bounded_memory(tmp_path):
    """Issue 18: one zstd chunk of 1 GiB of zeros in ~32 KB. The declared size is checked
    against the cap (CHUNK_RATIO x the compressed bytes) before anything is decompressed:
    summarize and iter_messages note the chunk as unreadable, allocating (Python's own
    tracemalloc count) less than 16 MiB; before, 1.17 GB and ~170 s."""
    import tracemalloc

    import zstandard
    from mcap.writer import CompressionType, Writer

    from dea_twin.recording.mcapio import CHUNK_RATIO, chunk_size_cap
    size = 1 << 30
    out = io.BytesIO()
    with zstandard.ZstdCompressor(level=1).stream_writer(out, size=size, closefd=False) as z:
        for _ in range(size >> 20):
            z.write(bytes(1 << 20))
    packed = out.getvalue()
    assert size > chunk_size_cap(len(packed)) == CHUNK_RATIO * len(packed)
    path = tmp_path / 'bomb.mcap'
    with open(path, 'wb') as f:            # the mcap library's writer, one chunk record by hand
        w = Writer(f, compression=CompressionType.NONE, use_chunking=False)
        w.start('ros2', 'bomb')
        f.write(struct.pack('<BQ', 0x06, 8 + 8 + 8 + 4 + 4 + 4 + 8 + len(packed))
                + struct.pack('<QQQI', 0, 0, size, 0) + struct.pack('<I', 4) + b'zstd'
                + struct.pack('<Q', len(packed)) + packed)
        w.finish()
    tracemalloc.start()
    try:
        s = summarize(path)
        assert list(iter_messages(path)) == []
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20, peak
    assert not s.complete and f'declares {size} bytes uncompressed from {len(packed)}' in s.note
