"""The one decoder of the twin's recorded topics (dea_twin/recording/samples.py).

Oracles: recordings written here with the project's writer (recording/writer.py) whose
payloads are serialized by rclpy's own type support (``serialize_message``, C code
independent of the ``rosbags`` deserializer the module uses), with non-default values
(negative, tiny, huge, NaN for a sensor dropout, stamps with nanoseconds) and distractor
topics (the exact ``joint_states``, a topic of a known name but another type); the
values, stamps and log times must come back exactly, bitwise. Then: a truncated file
gives the messages of its complete chunks; a garbled message one line naming its topic,
its index on the topic and its log time, through plot and the fit as well.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dea_twin.recording import RecordingError
from dea_twin.recording.samples import (COMMANDS, FORMS, MEASURED, OUTPUTS, QUANTITIES, Sample,
                                        iter_samples, preferred, read_samples)
from helpers import Recording

serialization = pytest.importorskip('rclpy.serialization', reason='rclpy is not installed')
from builtin_interfaces.msg import Time  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, String  # noqa: E402

F64 = 'std_msgs/msg/Float64MultiArray'
JS = 'sensor_msgs/msg/JointState'
NS = '/left/dea_twin'
T0 = 1_700_000_000_987_654_321


def f64(values) -> bytes:
    msg = Float64MultiArray(data=[float(v) for v in values])
    msg.layout.dim = [MultiArrayDimension(label='taxels', size=len(values), stride=len(values))]
    msg.layout.data_offset = 3
    return serialization.serialize_message(msg)


def joint(values, stamp_ns: int, *, frame='dea_array') -> bytes:
    msg = JointState(header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                                   frame_id=frame),
                     name=[f'taxel_{i + 1}' for i in range(len(values))],
                     position=[float(v) for v in values])
    return serialization.serialize_message(msg)


# (topic under NS, stamped): every topic of the table, one name per form
TOPICS = {'activation': False, 'voltage': False, 'strokes': False, 'capacitance': False,
          'strokes_stamped': True, 'capacitance_stamped': True, 'measured/strokes': False,
          'measured/capacitance': False, 'measured/joint_states': True,
          'measured/capacitance_stamped': True}


def _values(rng, k: int, topic: str, n: int = 3) -> list[float]:
    v = list(rng.normal(size=n) * 10.0 ** rng.integers(-15, 4, size=n))
    if topic.startswith('measured/') and k == 2:
        v[1] = math.nan                     # a sensor dropout
    return v


def _full(tmp_path, messages: int = 6, **writer):
    """A recording of every topic (file order shuffled by log time) and what it holds:
    {(quantity, stamped): [(time_ns, log_ns, values)]} in file order."""
    rng = np.random.default_rng(7)
    rec = Recording(tmp_path / 'full.mcap', **writer)
    expected: dict[tuple[str, bool], list[tuple[int, int, list[float]]]] = {}
    rows = []
    for k in range(messages):
        for topic, stamped in TOPICS.items():
            log = T0 + k * 10_000_019 + int(rng.integers(0, 10**6))
            stamp = 40 * 10**9 + k * 1_000_003 + 17        # the twin's clock, not the log
            rows.append((log, topic, stamped, _values(rng, k, topic), stamp))
    for log, topic, stamped, values, stamp in rows:
        data = joint(values, stamp) if stamped else f64(values)
        rec.write(f'{NS}/{topic}', JS if stamped else F64, data, log)
        expected.setdefault((FORMS[topic].quantity, stamped), []).append(
            (stamp if stamped else log, log, values))
    # distractors: not the twin's recorded forms
    rec.write(f'{NS}/joint_states', JS, joint([1.0, 2.0, 3.0], 5), T0)          # exact, not read
    rec.write('/other/strokes', 'std_msgs/msg/String',
              serialization.serialize_message(String(data='x')), T0)           # another type
    rec.write('/other/strokes_stamped', F64, f64([9.0]), T0)                   # another type
    rec.write(f'{NS}/measured/strokes_stamped', JS, joint([4.0], 5), T0)       # not a node topic
    return rec.close(), expected


def _same(got: Sample, want: tuple[int, int, list[float]]) -> bool:
    time_ns, log_ns, values = want
    return (got.time_ns == time_ns and got.log_ns == log_ns and got.taxels == len(values)
            and got.values.dtype == np.float64
            and got.values.tobytes() == np.array(values, dtype=np.float64).tobytes())


def test_a_round_trip_gives_every_value_and_time_back_exactly(tmp_path):
    path, expected = _full(tmp_path)
    got = read_samples(path)
    assert set(got) == set(expected) and len(got) == len(TOPICS)
    for key, rows in expected.items():
        assert len(got[key]) == len(rows), key
        assert all(_same(g, w) for g, w in zip(got[key], rows)), key
    # the exact and the measured strokes stay apart: other values under one last name
    assert got['strokes', False][0].values.tobytes() != got['measured/strokes', False][0]\
        .values.tobytes()
    # a stamped sample's time is its header stamp, not its log time
    s = got['measured/strokes', True][1]
    assert s.time_ns == 40 * 10**9 + 1_000_003 + 17 and s.log_ns != s.time_ns


def test_iter_samples_gives_the_forms_in_file_order_and_only_the_quantities_asked(tmp_path):
    path, expected = _full(tmp_path, messages=2)
    pairs = list(iter_samples(path, MEASURED))
    assert {f.quantity for f, _ in pairs} == set(MEASURED)
    assert [f for f, _ in pairs] == [FORMS[t] for _ in range(2) for t in TOPICS
                                     if t.startswith('measured/')]        # file order
    assert set(read_samples(path, COMMANDS)) == {('activation', False), ('voltage', False)}


def test_max_values_keeps_the_first_values_and_counts_them_all(tmp_path):
    path, expected = _full(tmp_path, messages=2)
    got = read_samples(path, OUTPUTS, max_values=2)
    for key, samples in got.items():
        for s, (_, _, values) in zip(samples, expected[key]):
            assert s.taxels == 3 and s.values.tolist() == values[:2]
    assert all(s.values.size == 0 for v in read_samples(path, max_values=0).values() for s in v)


def test_a_truncated_recording_gives_the_messages_of_its_complete_chunks(tmp_path):
    """A writer killed mid-recording: the file holds its closed chunks only (the open one
    never reached it); exactly their messages come back, in order."""
    rec = Recording(tmp_path / 'killed.mcap', chunk_seconds=3600, chunk_bytes=1 << 20)
    rows = [(T0 + 1000 * k, [k * 1e-7, -k * 1e-7], 7 * 10**9 + k) for k in range(30)]
    for log, values, stamp in rows[:20]:
        rec.write('/dea_twin/strokes_stamped', JS, joint(values, stamp), log)
        rec.write('/dea_twin/voltage', F64, f64(values), log + 1)
    rec.w.flush()                       # a chunk closed and on disk
    for log, values, stamp in rows[20:]:
        rec.write('/dea_twin/strokes_stamped', JS, joint(values, stamp), log)
    got = read_samples(rec.path)        # the writer still open: as if killed now
    assert [(s.time_ns, s.log_ns, s.values.tolist()) for s in got['strokes', True]] == [
        (stamp, log, values) for log, values, stamp in rows[:20]]
    assert [s.time_ns for s in got['voltage', False]] == [log + 1 for log, _, _ in rows[:20]]
    rec.close()
    assert len(read_samples(rec.path)['strokes', True]) == 30


def test_preferred_takes_the_stamped_form_in_time_order():
    def s(t, v):
        return Sample(t, 1000 - t, np.array([v]), 1)
    recorded = {('strokes', False): [s(5, 1.0)],
                ('strokes', True): [s(30, 2.0), s(10, 3.0), s(10, 4.0)],
                ('voltage', False): [s(20, 5.0), s(3, 6.0)]}
    got = preferred(recorded)
    assert got['strokes'][0] is True
    assert [x.values[0] for x in got['strokes'][1]] == [3.0, 4.0, 2.0]     # stable by time
    assert got['voltage'][0] is False and [x.time_ns for x in got['voltage'][1]] == [3, 20]
    assert set(preferred(recorded, stamped_only=True)) == {'strokes'}
    assert preferred({}) == {}


def _count(data: bytes, count: int) -> bytes:
    """A JointState's CDR with its position count replaced (the uint32 before 1e-6)."""
    at = data.index(np.array([1e-6], '<f8').tobytes()) - 4
    return data[:at] + np.array([count], '<u4').tobytes() + data[at + 4:]


def test_bytes_after_a_message_are_ignored_as_ros_ignores_them(tmp_path):
    """rclpy's serialize_message leaves 8 bytes of its size estimate after a JointState
    (every stamped payload of these tests has them); 64 more change nothing either."""
    good = joint([1e-6, -2e-6], 10**9 + 5)
    rec = Recording(tmp_path / 'tail.mcap')
    rec.write(f'{NS}/strokes_stamped', JS, good + bytes(range(64)), T0)
    (s,) = read_samples(rec.close())['strokes', True]
    assert s.values.tolist() == [1e-6, -2e-6] and s.time_ns == 10**9 + 5


@pytest.mark.parametrize('case', ['empty', 'cut', 'header', 'sequence', 'utf8'])
def test_a_garbled_message_gives_one_line_naming_the_topic_and_message(tmp_path, case):
    topic = f'{NS}/measured/joint_states'
    good = joint([1e-6, 2e-6], 10**9 + 5, frame='ab')
    bad = {'empty': b'',
           'cut': good[:good.index(np.array([2e-6], '<f8').tobytes()) + 3],   # inside position
           'header': b'\x07\x07\x00\x00' + good[4:],
           'sequence': _count(good, 2**31 - 1),     # 2**31 - 1 positions, 16 bytes behind
           'utf8': good.replace(b'ab\x00', b'\xff\xfe\x00')}[case]
    rec = Recording(tmp_path / 'bad.mcap')
    rec.write(f'{NS}/strokes_stamped', JS, joint([0.0, 0.0], 1), T0)   # another topic
    rec.write(topic, JS, good, T0 + 1)
    rec.write(topic, JS, bad, T0 + 2)
    rec.write(topic, JS, good, T0 + 3)
    path = rec.close()
    with pytest.raises(RecordingError) as e:
        read_samples(path)
    text = str(e.value)
    assert text.startswith(f'message 2 on {topic} (log time {T0 + 2} ns) is not a valid {JS} ('), \
        text
    assert '\n' not in text and len(text) < 400, text
    # the fit's DataError: the recording named, then the same text
    from dea_twin.calibration import DataError
    from dea_twin.calibration.bag import _samples
    rec = Recording(tmp_path / 'bad_fit.mcap')
    rec.write(f'{NS}/capacitance_stamped', JS, bad, T0 + 2)
    path = rec.close()
    with pytest.raises(DataError) as e:
        _samples(path)
    assert str(e.value) == (f'{path}: message 1 on {NS}/capacitance_stamped (log time {T0 + 2} '
                            f'ns) is not a valid {JS} ({text.split(" (", 2)[2]}'), str(e.value)


def test_hostile_arguments_get_one_clear_error_each(tmp_path):
    (tmp_path / 'many').mkdir()
    many, _ = _full(tmp_path / 'many', messages=5)          # 10 commands
    path, _ = _full(tmp_path, messages=1)
    with pytest.raises(RecordingError, match=r"no recorded quantity \['stroke'\] \(one of "):
        read_samples(path, ['stroke'])
    with pytest.raises(RecordingError, match=r"no recorded quantity \[None, '5'\]"):
        read_samples(path, [None, 'voltage', '5'])
    for bad in ('voltage', 5, None):
        with pytest.raises(RecordingError, match=rf"^quantities {bad!r} must be a list of names$"):
            list(iter_samples(path, bad))
        with pytest.raises(RecordingError, match=rf"^quantities {bad!r} must be a list of names$"):
            read_samples(path, bad)
    for bad in (-1, 2.0, True, 'x', math.nan):
        for key in ('max_values', 'limit'):
            with pytest.raises(RecordingError, match=rf'^{key} .* must be an integer >= 0 or '
                                                     r'None$'):
                read_samples(path, **{key: bad})
    with pytest.raises(RecordingError, match=r'^more than 9 messages of activation, voltage '
                                             r'\(at most 9 are read\)$'):
        read_samples(many, COMMANDS, limit=9)
    assert len(read_samples(path, COMMANDS, limit=2)) == 2          # 2 messages: in the limit


def test_the_fit_reads_the_exact_outputs_never_the_measured(tmp_path):
    """calibration/bag.py through the module: only the exact outputs are fit data; a
    recording with the measured ones alone has no output."""
    from dea_twin.calibration.bag import _output_series, _samples
    path, expected = _full(tmp_path, messages=3)
    commands, outputs, source = _samples(path)
    assert set(commands) == set(COMMANDS) and set(outputs) == {
        ('strokes', False), ('strokes', True), ('capacitance', False), ('capacitance', True)}
    series = _output_series(outputs, source, stamped_only=True)
    assert list(series) == ['stroke', 'capacitance']
    assert all(_same(g, w) for g, w in zip(series['stroke'], expected['strokes', True]))
    rec = Recording(tmp_path / 'measured_only.mcap')
    rec.write('/dea_twin/voltage', F64, f64([1.0]), T0)
    rec.write('/dea_twin/measured/joint_states', JS, joint([1.0], 5), T0 + 1)
    rec.write('/dea_twin/measured/strokes', F64, f64([1.0]), T0 + 1)
    from dea_twin.calibration import DataError
    commands, outputs, source = _samples(rec.close())
    with pytest.raises(DataError, match='no output recorded'):
        _output_series(outputs, source, stamped_only=False)


def test_plot_draws_the_measured_outputs_dashed_beside_the_exact_ones(tmp_path, capsys):
    from dea_twin.cli import main
    from dea_twin.cli.plot import HEADER_TIME, read_series
    path, expected = _full(tmp_path, messages=4)
    series = read_series(path)
    assert list(series) == list(QUANTITIES)
    m = series['measured/strokes']
    assert m.time == HEADER_TIME and m.values.shape == (4, 3)
    want = np.array([v for _, _, v in expected['measured/strokes', True]])
    assert m.values.tobytes() == want.tobytes()         # the NaN of the dropout kept
    assert np.allclose(m.t, (np.arange(4) * 1_000_003) / 1e9, rtol=0, atol=1e-15)

    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from dea_twin.cli.plot import _panel
    fig, ax = plt.subplots()
    _panel(ax, series['strokes'], m, 1.0, 'stroke', 'µm', 1e6)
    solid = [ln for ln in ax.lines if ln.get_linestyle() == '-']
    dashed = [ln for ln in ax.lines if ln.get_linestyle() == '--']
    assert len(solid) == len(dashed) == 3
    assert [ln.get_color() for ln in solid] == [ln.get_color() for ln in dashed]
    assert [ln.get_label() for ln in solid] == ['taxel 1', 'taxel 2', 'taxel 3']
    assert 'dashed: measured' in ax.get_title(loc='right')
    plt.close(fig)
    capsys.readouterr()
    assert main(['plot', path, '-o', str(tmp_path / 'p.png')]) == 0
    out = capsys.readouterr().out
    assert 'strokes (header stamp), capacitance (header stamp), measured/strokes (header ' \
           'stamp), measured/capacitance (header stamp) ->' in out, out
    assert (tmp_path / 'p.png').read_bytes()[:4] == b'\x89PNG'


def test_plot_draws_a_recording_of_the_measured_outputs_alone(tmp_path, capsys):
    from dea_twin.cli import main
    rec = Recording(tmp_path / 'measured.mcap')
    for k in range(4):
        rec.write('/dea_twin/measured/strokes', F64, f64([k * 1e-7, math.nan]), T0 + k * 10**6)
    path = rec.close()
    capsys.readouterr()
    assert main(['plot', path, '-o', str(tmp_path / 'p.png')]) == 0
    assert 'dea-twin plot: measured/strokes (log time) ->' in capsys.readouterr().out
