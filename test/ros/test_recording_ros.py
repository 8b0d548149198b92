"""The recorder over loopback DDS: round trip, clean stop on SIGINT/SIGTERM, kill -9, full disk.

Bags are read with rosbags' AnyReader and mcap_ros2 as well as with the project's reader.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
from conftest import diag_values
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message

from dea_twin.recording import parse_definition, parse_offered_qos_yaml, recover, summarize
from dea_twin.recording.reader import iter_messages
from dea_twin.recording.schema import find_msg_file
from dea_twin.ros.recorder import message_class
from dea_twin.ros.topics import COMMAND_QOS, STATE_QOS

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402


rosbags_highlevel = pytest.importorskip('rosbags.highlevel', reason='rosbags is not installed')
mcap_ros2_reader = pytest.importorskip('mcap_ros2.reader', reason='mcap-ros2-support missing')
from rosbags.typesys import Stores, get_typestore  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)


def _start(procs, tmp_path, *extra, name='rec', out=None):
    out = out or tmp_path / name            # a bag folder: out/metadata.yaml, out/<name>_0.mcap
    p = procs.start(name, ['-m', 'dea_twin.cli', 'record', '-o', str(out), *extra])
    return p, out


def _read_with_rosbags(folder) -> dict[str, list]:
    """{topic: [decoded message]} as rosbags' AnyReader (Jazzy type store) reads the folder."""
    out: dict[str, list] = {}
    with rosbags_highlevel.AnyReader([pathlib.Path(folder)], default_typestore=TS) as r:
        for c, _, raw in r.messages():
            out.setdefault(c.topic, []).append(r.deserialize(raw, c.msgtype))
        for c in r.connections:      # RIHS01 as the publishers report it = rosbags' own hash
            assert c.digest == TS.hash_rihs01(c.msgtype), c.topic
    return out


def _read_with_mcap_ros2(mcap_file) -> dict[str, list]:
    out: dict[str, list] = {}
    for m in mcap_ros2_reader.read_ros2_messages(str(mcap_file)):
        out.setdefault(m.channel.topic, []).append(m.ros_msg)
    return out


def _ready(probe, cmd_pub, n_subscribers: int, strokes_box):
    probe.wait_for(lambda: cmd_pub.get_subscription_count() >= n_subscribers and strokes_box,
                   timeout=40, what=f'{n_subscribers} subscribers and the twin')
    probe.spin_for(0.5)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_recording_round_trip(procs, probe, tmp_path, sig):
    procs.twin()
    rec, out = _start(procs, tmp_path)
    cmd = probe.pub(Float64MultiArray, '/dea_twin/activation', COMMAND_QOS)
    strokes_raw = probe.sub(Float64MultiArray, '/dea_twin/strokes', STATE_QOS, raw=True)
    diag = probe.sub(DiagnosticArray, '/diagnostics', STATE_QOS)
    _ready(probe, cmd, 2, strokes_raw)
    sent = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.25], [0.0, 0.0, 0.0]]
    for a in sent:
        cmd.publish(Float64MultiArray(data=a))
        probe.spin_for(0.15)
    probe.wait_for(lambda: diag and int(diag_values(diag[-1])['commands_solved']) >= len(sent),
                   what='the commands solved')
    probe.spin_for(0.4)
    assert procs.stop(rec, sig) == 0, procs.log(rec)

    # a bag folder as Jazzy's rosbag2 names it
    assert sorted(os.listdir(out)) == ['metadata.yaml', 'rec_0.mcap']
    # complete: summary and footer present, profile ros2
    with open(out / 'rec_0.mcap', 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        for ch in summary.channels.values():
            sc = summary.schemas[ch.schema_id]
            assert ch.message_encoding == 'cdr' and sc.encoding == 'ros2msg'
            blocks = parse_definition(sc.data.decode())
            pkg, _, name = sc.name.split('/')
            assert blocks[''] == find_msg_file(pkg, name).read_text()
            offered = parse_offered_qos_yaml(ch.metadata['offered_qos_profiles'])
            assert offered, f'{ch.topic}: no offered QoS'
            assert ch.metadata['topic_type_hash'] == TS.hash_rihs01(sc.name)
    s = summarize(out)
    assert s.complete and s.metadata_yaml
    # Jazzy's QoS names, with the twin's own policies (markers latched, states volatile)
    by_topic = {c.topic: c for c in s.channels}
    assert 'durability: transient_local' in by_topic['/dea_twin/markers'].offered_qos_profiles
    assert 'reliability: reliable' in by_topic['/dea_twin/strokes'].offered_qos_profiles
    assert 'durability: volatile' in by_topic['/dea_twin/strokes'].offered_qos_profiles

    msgs = list(iter_messages(out))
    decoded = {}
    for m in msgs:
        decoded.setdefault(m.topic, []).append(deserialize_message(m.data, message_class(m.type)))
        assert m.publish_time_ns <= m.log_time_ns + 10**6
    # every command in, decoded equal, in order
    assert [list(d.data) for d in decoded['/dea_twin/activation']] == sent
    # every recorded state is one the probe also received, byte for byte
    recorded = [m.data for m in msgs if m.topic == '/dea_twin/strokes']
    received = set(strokes_raw)
    assert recorded and all(r in received for r in recorded)
    assert len(recorded) >= 0.8 * len([1 for _ in strokes_raw]) - 10
    for topic in ('/dea_twin/spacer_poses', '/dea_twin/joint_states', '/dea_twin/capacitance',
                  '/dea_twin/markers', '/diagnostics'):
        assert decoded.get(topic), f'{topic} not recorded'
    # the other readers see the same bag
    for other in (_read_with_rosbags(out), _read_with_mcap_ros2(out / 'rec_0.mcap')):
        assert [d.data.tolist() if hasattr(d.data, 'tolist') else list(d.data)
                for d in other['/dea_twin/activation']] == sent
        assert {t: len(v) for t, v in other.items()} == {t: len(v) for t, v in decoded.items()}
        assert [list(m.data) for m in other['/dea_twin/strokes']] == \
            [list(m.data) for m in decoded['/dea_twin/strokes']]


def test_kill_9_loses_at_most_the_open_chunk(procs, probe, tmp_path):
    procs.twin('-p', 'publish_rate:=50.0')
    chunk_s = 0.4
    rec, out = _start(procs, tmp_path, '--chunk-seconds', str(chunk_s), name='rec9')
    cmd = probe.pub(Float64MultiArray, '/dea_twin/activation', COMMAND_QOS)
    strokes = probe.sub(Float64MultiArray, '/dea_twin/strokes', STATE_QOS)
    _ready(probe, cmd, 2, strokes)
    probe.spin_for(2.0)
    t_kill = time.time_ns()
    rec.kill()
    rec.wait()
    s = summarize(out)
    assert not s.complete and 'cut short' in s.note
    assert s.chunk_count >= 3
    # everything logged up to one chunk (plus scheduling slack) before the kill is there
    assert (t_kill - s.end_ns) / 1e9 <= chunk_s + 0.3, (t_kill - s.end_ns) / 1e9
    msgs = list(iter_messages(out))
    assert len(msgs) == s.message_count
    for m in msgs:
        deserialize_message(m.data, message_class(m.type))
    rate = sum(1 for m in msgs if m.topic == '/dea_twin/strokes') / s.duration_s
    assert rate > 25, f'{rate:.1f} Hz of strokes recovered, the twin published 50 Hz'
    r = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'inspect', str(out), '--json'],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d['complete'] is False and d['message_count'] == s.message_count
    assert d['metadata_yaml'] is False
    # others reject the killed bag; recovered, they read every message of the closed chunks
    with pytest.raises(Exception):
        _read_with_rosbags(out)
    fixed = tmp_path / 'fixed'
    r = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'recover', str(out), '-o',
                        str(fixed)], capture_output=True, text=True)
    assert r.returncode == 0 and 'cut short' in r.stderr, r.stderr
    for other in (_read_with_rosbags(fixed), _read_with_mcap_ros2(fixed / 'fixed_0.mcap')):
        assert sum(len(v) for v in other.values()) == len(msgs)
        assert [list(m.data) for m in other['/dea_twin/strokes']] == \
            [list(deserialize_message(m.data, Float64MultiArray).data)
             for m in msgs if m.topic == '/dea_twin/strokes']


def test_plot_from_a_recording(procs, probe, tmp_path):
    procs.twin()
    rec, out = _start(procs, tmp_path, name='recplot')
    cmd = probe.pub(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    strokes = probe.sub(Float64MultiArray, '/dea_twin/strokes', STATE_QOS)
    _ready(probe, cmd, 2, strokes)
    for v in (1000.0, 3000.0, 0.0):
        cmd.publish(Float64MultiArray(data=[v, v, v]))
        probe.spin_for(0.2)
    assert procs.stop(rec) == 0
    png = tmp_path / 'plot.png'
    r = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'plot', str(out), '-o', str(png)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 10_000
    from dea_twin.cli.plot import read_series
    series = read_series(str(out))
    assert series['voltage'][1].tolist() == [[1000.0] * 3, [3000.0] * 3, [0.0] * 3]
    assert {'strokes', 'capacitance'} <= set(series)


@pytest.fixture
def small_disk(tmp_path):
    """A 256 KiB tmpfs, mounted for the test (root only)."""
    disk = tmp_path / 'disk'
    disk.mkdir()
    r = subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=256k', 'tmpfs', str(disk)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f'cannot mount a small tmpfs here: {r.stderr.strip() or r.returncode}')
    yield disk
    subprocess.run(['umount', '-l', str(disk)], capture_output=True)


def test_full_disk_ends_the_recording_with_one_line_and_a_readable_bag(procs, probe, tmp_path,
                                                                       small_disk):
    procs.twin('-p', 'publish_rate:=200.0')
    rec, out = _start(procs, tmp_path, '--chunk-seconds', '0.1', '--compression', 'none',
                      name='recfull', out=small_disk / 'bag')
    try:
        rc = rec.wait(30)
    except subprocess.TimeoutExpired:
        raise AssertionError('the recorder did not stop on the full disk:\n' + procs.log(rec))
    log = procs.log(rec)
    assert rc == 2, log
    assert 'Traceback' not in log
    last = log.strip().splitlines()[-1]
    assert last.startswith('dea-twin record: error: disk full writing'), log
    assert 'dea-twin recover' in last
    s = summarize(out)                 # readable up to its last closed chunk
    assert not s.complete and s.message_count > 0 and s.chunk_count > 0
    msgs = list(iter_messages(out))
    assert len(msgs) == s.message_count
    for m in msgs:
        deserialize_message(m.data, message_class(m.type))
    r = recover(out, tmp_path / 'fixed')
    assert r.messages == len(msgs)
    assert sum(len(v) for v in _read_with_rosbags(tmp_path / 'fixed').values()) == len(msgs)


def test_default_topics_follow_the_twins_remaps(procs, probe, tmp_path):
    """Issue 11: without topics the recorder also records what the twin node has on the
    graph, so a remapped output is recorded under its remapped name."""
    procs.twin('-r', '/dea_twin/strokes:=/custom/strokes')
    rec, out = _start(procs, tmp_path, name='recremap')
    cmd = probe.pub(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    strokes = probe.sub(Float64MultiArray, '/custom/strokes', STATE_QOS)
    _ready(probe, cmd, 2, strokes)
    for v in (1000.0, 3000.0):
        cmd.publish(Float64MultiArray(data=[v, v, v]))
        probe.spin_for(0.2)
    assert procs.stop(rec) == 0, procs.log(rec)
    counts = {c.topic: c.count for c in summarize(out).channels}
    assert counts.get('/custom/strokes', 0) >= 2, counts
    assert '/dea_twin/strokes' not in counts
    assert '/rosout' not in counts     # (the parameter events are recorded: test_measured.py)
