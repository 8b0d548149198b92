"""rosbag2 bags without ROS processes: written by dea_twin.recording, read by rosbags and mcap_ros2.

Messages are serialized with rosbags' own CDR serializer and Jazzy type store, and
read back with rosbags' AnyReader (the folder, metadata.yaml) and with mcap_ros2's
read_ros2_messages (the .mcap): two readers independent of the project. Type
hashes are checked against rosbags' own RIHS01 computation.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml

rosbags_highlevel = pytest.importorskip('rosbags.highlevel', reason='rosbags is not installed')
mcap_ros2_reader = pytest.importorskip('mcap_ros2.reader', reason='mcap-ros2-support missing')
from mcap.reader import make_reader  # noqa: E402
from rosbags.interfaces import QosDurability, QosHistory, QosReliability  # noqa: E402
from rosbags.rosbag2 import Reader as Rosbag2Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from dea_twin.recording import (BagWriter, QosRecord, RecordingError,  # noqa: E402
                                RecordingWriter, installed_type_hash, iter_messages,
                                message_definition, parse_offered_qos_yaml, recover, summarize)
from dea_twin.recording.metadata import read_metadata_yaml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TS = get_typestore(Stores.ROS2_JAZZY)
F64 = 'std_msgs/msg/Float64MultiArray'
JS = 'sensor_msgs/msg/JointState'
T0 = 1_700_000_000_123_456_789
# Non-default QoS, so a dropped or swapped field changes what the readers see.
QOS_A = QosRecord(history=1, depth=7, reliability=2, durability=1, deadline_ns=1_500_000_000,
                  lifespan_ns=None, liveliness=3, liveliness_lease_duration_ns=250_000_000)
QOS_B = QosRecord(history=3, depth=0, reliability=1, durability=2, deadline_ns=None,
                  lifespan_ns=None, liveliness=1, liveliness_lease_duration_ns=None)


def _f64(values):
    m = TS.types[F64]
    layout = TS.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=3)
    import numpy as np
    return bytes(TS.serialize_cdr(m(layout=layout, data=np.array(values, dtype=np.float64)), F64))


def _js(i):
    import numpy as np
    stamp = TS.types['builtin_interfaces/msg/Time'](sec=i, nanosec=7 * i)
    hdr = TS.types['std_msgs/msg/Header'](stamp=stamp, frame_id='dea_array')
    m = TS.types[JS](header=hdr, name=['taxel_1', 'taxel_2'],
                     position=np.array([i * 1e-6, -i * 1e-6]), velocity=np.array([], dtype=float),
                     effort=np.array([100.0 * i, 0.0]))
    return bytes(TS.serialize_cdr(m, JS))


def _write(writer, n=120):
    """n messages on /a (Float64MultiArray) and n // 3 on /b (JointState); returns what went in."""
    a = writer.add_channel('/twin/a', F64, message_definition(F64), [QOS_A, QOS_B],
                           type_hash=installed_type_hash(F64))
    b = writer.add_channel('/twin/b', JS, message_definition(JS), [QOS_B],
                           type_hash=installed_type_hash(JS))
    sent = []
    for i in range(n):
        t = T0 + i * 1_000_000
        writer.write(a, _f64([i, 0.5 * i, -i]), t, t - 1000)
        sent.append(('/twin/a', t, t - 1000, [i, 0.5 * i, -i]))
        if i % 3 == 0:
            writer.write(b, _js(i), t + 1, t - 7)
            sent.append(('/twin/b', t + 1, t - 7, i))
    return sent


def _check_with_rosbags(folder: Path, sent) -> None:
    with rosbags_highlevel.AnyReader([folder], default_typestore=TS) as r:
        conns = {c.topic: c for c in r.connections}
        assert set(conns) == {'/twin/a', '/twin/b'}
        assert conns['/twin/a'].msgtype == F64 and conns['/twin/b'].msgtype == JS
        # the RIHS01 hash we wrote equals the one rosbags computes from the definitions
        assert conns['/twin/a'].digest == TS.hash_rihs01(F64)
        assert conns['/twin/b'].digest == TS.hash_rihs01(JS)
        qa = conns['/twin/a'].ext.offered_qos_profiles
        assert [q.depth for q in qa] == [7, 0]
        assert qa[0].history == QosHistory.KEEP_LAST and qa[1].history == QosHistory.UNKNOWN
        assert qa[0].reliability == QosReliability.BEST_EFFORT
        assert qa[0].durability == QosDurability.TRANSIENT_LOCAL
        assert (qa[0].deadline.sec, qa[0].deadline.nsec) == (1, 500_000_000)
        assert (qa[1].deadline.sec, qa[1].deadline.nsec) == (9223372036, 854775807)
        assert (qa[0].liveliness_lease_duration.sec,
                qa[0].liveliness_lease_duration.nsec) == (0, 250_000_000)
        got = []
        for c, t, raw in r.messages():
            m = r.deserialize(raw, c.msgtype)
            got.append((c.topic, t, m.data.tolist() if c.topic == '/twin/a'
                        else int(m.header.stamp.sec)))
    assert got == [(s[0], s[1], s[3]) for s in sent]
    # metadata.yaml as rosbags' rosbag2 reader sees it
    with Rosbag2Reader(folder) as r:
        assert r.message_count == len(sent)
        assert r.duration == sent[-1][1] - sent[0][1] + 1
        assert r.start_time == sent[0][1]


def _check_with_mcap_ros2(mcap_file: Path, sent) -> None:
    got = []
    for m in mcap_ros2_reader.read_ros2_messages(str(mcap_file)):
        v = (list(m.ros_msg.data) if m.channel.topic == '/twin/a'
             else int(m.ros_msg.header.stamp.sec))
        got.append((m.channel.topic, m.log_time_ns, m.publish_time_ns, v))
        assert m.channel.metadata['topic_type_hash'] == TS.hash_rihs01(m.schema.name)
    assert got == sent


def test_bag_folder_is_read_by_rosbags_and_mcap_ros2(tmp_path):
    folder = tmp_path / 'session'
    with BagWriter(folder, chunk_bytes=2000) as w:
        sent = _write(w)
    assert sorted(os.listdir(folder)) == ['metadata.yaml', 'session_0.mcap']
    _check_with_rosbags(folder, sent)
    _check_with_mcap_ros2(folder / 'session_0.mcap', sent)
    # metadata.yaml: Jazzy's version 9 layout, policies by name
    doc = yaml.safe_load((folder / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert doc['version'] == 9 and doc['storage_identifier'] == 'mcap'
    assert doc['relative_file_paths'] == ['session_0.mcap']
    topic_a = next(t for t in doc['topics_with_message_count']
                   if t['topic_metadata']['name'] == '/twin/a')
    assert topic_a['message_count'] == 120
    q = topic_a['topic_metadata']['offered_qos_profiles'][0]
    assert (q['history'], q['reliability'], q['durability'], q['liveliness']) == \
        ('keep_last', 'best_effort', 'transient_local', 'manual_by_topic')
    assert q['deadline'] == {'sec': 1, 'nsec': 500_000_000}
    # the rosbag2 metadata record inside the MCAP holds the same mapping
    with open(folder / 'session_0.mcap', 'rb') as f:
        reader = make_reader(f)
        recs = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        chans = reader.get_summary().channels.values()
    assert len(recs) == 1 and yaml.safe_load(recs[0].metadata['serialized_metadata']) == doc
    for ch in chans:    # channel metadata: Jazzy's QoS YAML, read back equal
        assert 'history: ' in ch.metadata['offered_qos_profiles']
        assert parse_offered_qos_yaml(ch.metadata['offered_qos_profiles'])[0] == \
            (QOS_A if ch.topic == '/twin/a' else QOS_B)
    assert read_metadata_yaml(folder).message_count == len(sent)
    s = summarize(folder)
    assert s.complete and s.metadata_yaml and s.message_count == len(sent)


def test_qos_yaml_of_older_bags_is_read_too():
    v8 = ('- history: 1\n  depth: 7\n  reliability: 2\n  durability: 1\n'
          '  deadline: {sec: 1, nsec: 500000000}\n  lifespan: {sec: 2147483647, nsec: 4294967295}\n'
          '  liveliness: 3\n  liveliness_lease_duration: {sec: 0, nsec: 250000000}\n'
          '  avoid_ros_namespace_conventions: false\n')
    assert parse_offered_qos_yaml(v8) == [QOS_A]
    with pytest.raises(RecordingError, match='reliability'):
        parse_offered_qos_yaml(v8.replace('reliability: 2', 'reliability: sometimes'))
    with pytest.raises(RecordingError):
        QosRecord(history=9)


def _killed_copy(tmp_path: Path, n=300):
    """A bag whose writer died while writing a chunk: the .mcap cut inside it, no metadata.yaml."""
    full = tmp_path / 'full'
    w = BagWriter(full, chunk_bytes=1500)
    sent = _write(w, n)
    w.flush()
    closed_bytes, closed_msgs, chunks = os.path.getsize(w.path), w.messages, w.chunks_closed
    c = w.add_channel('/twin/a', F64, '', [])
    for i in range(20):                           # < chunk_bytes: one more chunk ...
        w.write(c, _f64([i]), T0 + 10**9 + i)
    assert w.chunks_closed == chunks
    w.flush()
    open_end = os.path.getsize(w.path)
    w.close()
    killed = tmp_path / 'killed'
    killed.mkdir()
    raw = (full / 'full_0.mcap').read_bytes()
    cut = closed_bytes + (open_end - closed_bytes) // 4   # ... cut inside its chunk record
    (killed / 'killed_0.mcap').write_bytes(raw[:cut])
    return killed, sent, closed_msgs


def test_killed_bag_is_rejected_by_others_and_recovered(tmp_path):
    killed, sent, closed = _killed_copy(tmp_path)
    with pytest.raises(Exception):
        with rosbags_highlevel.AnyReader([killed], default_typestore=TS) as r:
            list(r.messages())
    with pytest.raises(Exception):
        list(mcap_ros2_reader.read_ros2_messages(str(killed / 'killed_0.mcap')))
    salvaged = list(iter_messages(killed))
    assert len(salvaged) == closed == len(sent)
    fixed = tmp_path / 'fixed'
    r = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'recover', str(killed), '-o',
                        str(fixed)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert 'cut short' in r.stderr and len(r.stderr.strip().splitlines()) == 1
    # every message of the closed chunks, nothing else, times and sequence kept
    kept = sent[:len(salvaged)]
    _check_with_rosbags(fixed, kept)
    _check_with_mcap_ros2(fixed / 'fixed_0.mcap', kept)
    assert [(m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data)
            for m in iter_messages(fixed)] == \
        [(m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data) for m in salvaged]
    s = summarize(fixed)
    assert s.complete and s.metadata_yaml and s.message_count == len(salvaged)
    # a second recovery onto the same output is refused and changes nothing
    before = (fixed / 'fixed_0.mcap').read_bytes()
    r = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'recover', str(killed), '-o',
                        str(fixed)], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and r.stderr.count('\n') == 1 and 'exists' in r.stderr
    assert (fixed / 'fixed_0.mcap').read_bytes() == before


def _cli(capsys, *argv) -> tuple[int, str]:
    """dea-twin in this process (faster than a subprocess): (exit code, stderr)."""
    from dea_twin.cli import main
    capsys.readouterr()
    rc = main(list(argv))
    return rc, capsys.readouterr().err


def test_recover_refuses_bad_input_and_changes_nothing(tmp_path, capsys):
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(b'not an mcap file')
    (tmp_path / 'empty').mkdir()
    for src, out, why in ((bad, tmp_path / 'o1', 'not an MCAP'),
                          (tmp_path / 'nope', tmp_path / 'o2', 'No such file'),
                          (tmp_path / 'empty', tmp_path / 'o3', 'not a bag folder')):
        rc, err = _cli(capsys, 'recover', str(src), '-o', str(out))
        assert rc == 2 and why in err and err.count('\n') == 1, err
        assert err.startswith('dea-twin recover: error: ') and not out.exists()
    with BagWriter(tmp_path / 'ok') as w:
        _write(w, 3)
    with pytest.raises(RecordingError, match='is the input'):
        recover(tmp_path / 'ok', tmp_path / 'ok', overwrite=True)
    (tmp_path / 'other').mkdir()
    (tmp_path / 'other' / 'notes.txt').write_text('mine')
    with pytest.raises(RecordingError, match='holds more than a bag'):
        recover(tmp_path / 'ok', tmp_path / 'other', overwrite=True)
    assert (tmp_path / 'other' / 'notes.txt').read_text() == 'mine'


def test_bare_mcap_output_still_works(tmp_path):
    path = tmp_path / 'bare.mcap'
    with RecordingWriter(path, chunk_bytes=1000) as w:
        sent = _write(w, 30)
    _check_with_mcap_ros2(path, sent)
    s = summarize(path)
    assert s.complete and s.metadata_yaml is None and s.message_count == len(sent)


CHILD = textwrap.dedent('''
    import resource, signal, sys
    from dea_twin.recording import RecordingWriteError, RecordingWriter, message_definition
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (@LIMIT@, @LIMIT@))
    w = RecordingWriter(sys.argv[1], chunk_bytes=4000, compression='none')
    T = 'std_msgs/msg/Float64MultiArray'
    c = w.add_channel('/x', T, message_definition(T), '[]')
    i = 0
    try:
        while True:
            w.write(c, bytes([0, 1, 0, 0]) + bytes(12) + i.to_bytes(8, 'little') * 20, i, i)
            i += 1
    except RecordingWriteError as e:
        print(f'{e.messages_kept} {e.bytes_kept} {i}')
        print(f'error: {e}', file=sys.stderr)
        sys.exit(2)
''')


def test_file_size_limit_ends_the_recording_with_a_readable_file(tmp_path):
    """RLIMIT_FSIZE in the child stands for a full disk (both fail the write: EFBIG / ENOSPC)."""
    limit = 64 * 1024
    path = tmp_path / 'limited.mcap'
    r = subprocess.run([sys.executable, '-c', CHILD.replace('@LIMIT@', str(limit)), str(path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count('\n') == 1 and 'file size limit reached' in r.stderr
    kept, kept_bytes, written = map(int, r.stdout.split())
    assert os.path.getsize(path) == kept_bytes <= limit
    assert 0 < kept < written
    msgs = list(iter_messages(path))           # everything up to the last closed chunk
    assert [int.from_bytes(m.data[16:24], 'little') for m in msgs] == list(range(kept))
    fixed = tmp_path / 'fixed'
    rec = recover(path, fixed)
    assert rec.messages == kept and summarize(fixed).complete
    with rosbags_highlevel.AnyReader([fixed], default_typestore=TS) as rd:
        assert sum(1 for _ in rd.messages()) == kept


def test_record_refuses_an_existing_folder(tmp_path, capsys):
    out = tmp_path / 'bag'
    out.mkdir()
    (out / 'keep.txt').write_text('x')
    for extra in ([], ['--overwrite']):     # refused before ROS or DDS is touched
        rc, err = _cli(capsys, 'record', '-o', str(out), *extra)
        assert rc == 2 and err.count('\n') == 1 and str(out) in err, err
        assert ('exists' if not extra else 'holds more than a bag') in err
    assert (out / 'keep.txt').read_text() == 'x'


def test_inspect_accepts_the_folder(tmp_path, capsys):
    import json

    from dea_twin.cli import main
    with BagWriter(tmp_path / 'b') as w:
        sent = _write(w, 9)
    capsys.readouterr()
    assert main(['inspect', str(tmp_path / 'b'), '--json']) == 0
    d = json.loads(capsys.readouterr().out)
    assert d['complete'] and d['metadata_yaml'] and d['message_count'] == len(sent)
    assert {c['topic']: c['type_description_hash'] for c in d['channels']} == \
        {'/twin/a': TS.hash_rihs01(F64), '/twin/b': TS.hash_rihs01(JS)}


def test_recover_a_killed_bag_written_by_another_writer_with_old_qos(tmp_path):
    """A file as rosbag2 <= Iron writes it (integer QoS), killed before its summary:
    written here with the mcap library's own Writer, never finished."""
    from mcap.writer import CompressionType, Writer
    v8_qos = ('- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n'
              '  deadline:\n    sec: 9223372036\n    nsec: 854775807\n'
              '  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n'
              '  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n'
              '  avoid_ros_namespace_conventions: false')
    path = tmp_path / 'old.mcap'
    with open(path, 'wb') as f:
        w = Writer(f, chunk_size=200, compression=CompressionType.NONE)
        w.start(profile='ros2', library='another writer')
        sid = w.register_schema(F64, 'ros2msg', message_definition(F64).encode())
        cid = w.register_channel('/old', 'cdr', sid, {'offered_qos_profiles': v8_qos})
        for i in range(40):
            w.add_message(cid, log_time=T0 + i, publish_time=T0 + i - 3, data=_f64([i]),
                          sequence=i)
        f.flush()                 # no finish(): no summary, no footer, as after kill -9
    fixed = tmp_path / 'fixed'
    r = recover(path, fixed)
    assert r.status == 1 and 0 < r.messages <= 40
    with rosbags_highlevel.AnyReader([fixed], default_typestore=TS) as rd:
        (c,) = rd.connections
        q = c.ext.offered_qos_profiles[0]
        assert (q.history, q.reliability, q.durability) == \
            (QosHistory.UNKNOWN, QosReliability.RELIABLE, QosDurability.VOLATILE)
        assert c.digest == TS.hash_rihs01(F64)     # filled in from the installed hash
        got = [rd.deserialize(raw, c.msgtype).data.tolist() for _, _, raw in rd.messages()]
    assert got == [[float(i)] for i in range(r.messages)]
    doc = yaml.safe_load((fixed / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert doc['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles'][0][
        'history'] == 'unknown'


def _stamped(values, sec: int, nanosec: int) -> bytes:
    """A ~/strokes_stamped message (JointState, position = the values), by rosbags' CDR."""
    import numpy as np
    stamp = TS.types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec)
    hdr = TS.types['std_msgs/msg/Header'](stamp=stamp, frame_id='dea_array')
    m = TS.types[JS](header=hdr, name=[f'taxel_{i + 1}' for i in range(len(values))],
                     position=np.array(values, dtype=float), velocity=np.array([], dtype=float),
                     effort=np.array([], dtype=float))
    return bytes(TS.serialize_cdr(m, JS))


def test_plot_uses_header_stamps_and_finds_the_ringing(tmp_path, capsys):
    """Issue 19: a 1 kHz step response whose messages a loaded recorder received in bursts
    (every 20 ms, 20 steps at once) rings at 106.8 Hz by its header stamps. `plot` plots
    the stamped topic against the stamps (preferring it to ~/strokes, recorded alongside)
    and says so; the FFT of what it reads peaks within 2 % of 106.8 Hz, while the same
    trace against log time does not."""
    import numpy as np
    from dea_twin.cli.plot import HEADER_TIME, LOG_TIME, read_series
    f_ring, dt, n = 106.8, 1e-3, 1000
    sim0 = 40 * 10**9 + 123_000_000                     # simulated time of step 0 [ns]
    t = np.arange(n) * dt
    x = 3e-6 * (1 - np.exp(-t / 0.3) * np.cos(2 * np.pi * f_ring * t))
    with BagWriter(tmp_path / 'step') as w:
        js = w.add_channel('/twin/strokes_stamped', JS, message_definition(JS), [QOS_B])
        f64 = w.add_channel('/twin/strokes', F64, message_definition(F64), [QOS_B])
        for i in range(n):
            log = T0 + (i // 20 + 1) * 20_000_000 + (i % 20) * 1000     # bursts every 20 ms
            stamp = sim0 + i * 1_000_000
            w.write(js, _stamped([x[i], -x[i]], stamp // 10**9, stamp % 10**9), log)
            w.write(f64, _f64([x[i], -x[i]]), log)
    s = read_series(str(tmp_path / 'step'))['strokes']
    assert s.time == HEADER_TIME and s.values.shape == (n, 2)
    assert np.allclose(s.t, t, rtol=0, atol=1e-12)     # from the stamps, not the log times

    def peak(times, values):
        grid = np.arange(0.0, times[-1], dt)
        y = np.interp(grid, times, values) - values.mean()
        spec = np.abs(np.fft.rfft(y * np.hanning(len(y))))
        return np.fft.rfftfreq(len(y), dt)[np.argmax(spec[5:]) + 5]
    assert abs(peak(s.t, s.values[:, 0]) - f_ring) < 0.02 * f_ring
    logs = np.array([((i // 20 + 1) * 20_000_000 + (i % 20) * 1000) / 1e9 for i in range(n)])
    assert abs(peak(logs - logs[0], x) - f_ring) > 0.02 * f_ring   # what receive time showed
    from dea_twin.cli import main
    capsys.readouterr()
    assert main(['plot', str(tmp_path / 'step'), '-o', str(tmp_path / 'p.png')]) == 0
    assert 'strokes (header stamp) ->' in capsys.readouterr().out
    # without the stamped topic, the log time, said so
    with BagWriter(tmp_path / 'plain') as w:
        f64 = w.add_channel('/twin/strokes', F64, message_definition(F64), [QOS_B])
        for i in range(5):
            w.write(f64, _f64([i]), T0 + i * 7_000_000)
    s = read_series(str(tmp_path / 'plain'))['strokes']
    assert s.time == LOG_TIME and np.allclose(s.t, np.arange(5) * 7e-3)
