"""The node's rules of MODEL.md 12 without ROS: the per-taxel diagnostics
(dea_twin/ros/taxel_health.py), the measured outputs' schedule (timing.SensorSchedule)
and the ``faults`` parameter's conversions (params.fault_texts, ros_value), as plain
functions, no DDS, no rclpy.

Oracles: the level table of the brief written out here (open, short, breakdown ERROR;
stuck, sensor_dropout WARN), fault times on both sides of their onset, the sample
indices of a sensor rate computed with exact fractions, and the Scene reading back the
parameters file written for it.
"""

from __future__ import annotations

import array
import json
import math
from fractions import Fraction

import numpy as np
import pytest

from dea_twin.model.faults import Event, parse_faults
from dea_twin.model.scene import KEY_BY_NAME, Scene
from dea_twin.ros import taxel_health as th
from dea_twin.ros.timing import SensorSchedule

EXPECTED_LEVEL = {'open': 'ERROR', 'short': 'ERROR', 'stuck': 'WARN',
                  'sensor_dropout': 'WARN'}


def _by_taxel(statuses):
    return {s.taxel: s for s in statuses}


@pytest.mark.parametrize('kind', sorted(EXPECTED_LEVEL))
def test_each_fault_kind_names_its_taxel_at_its_level(kind):
    faults = parse_faults([f'{kind}:2'], 3)
    got = _by_taxel(th.taxel_statuses(faults, (), 3, t=0.25))
    assert set(got) == {1, 2, 3}
    assert got[2].level == EXPECTED_LEVEL[kind]
    assert got[2].message == f'{kind} (from the start)'
    assert got[2].hardware_id == 'taxel 2'
    values = dict(got[2].values)
    assert values['taxel'] == '2' and values['conditions'] == kind
    for i in (1, 3):
        assert got[i].level == 'OK' and got[i].message == 'OK'
        assert dict(got[i].values)['conditions'] == ''
    # a static twin takes the faults without @ too
    assert _by_taxel(th.taxel_statuses(faults, (), 3, t=None))[2].level == EXPECTED_LEVEL[kind]


@pytest.mark.parametrize('kind', sorted(EXPECTED_LEVEL))
def test_a_timed_fault_shows_from_its_time_on_and_never_in_a_static_twin(kind):
    faults = parse_faults([f'{kind}:1@0.5'], 2)
    before = _by_taxel(th.taxel_statuses(faults, (), 2, t=math.nextafter(0.5, 0.0)))
    at = _by_taxel(th.taxel_statuses(faults, (), 2, t=0.5))
    after = _by_taxel(th.taxel_statuses(faults, (), 2, t=3.0))
    static = _by_taxel(th.taxel_statuses(faults, (), 2, t=None))
    assert before[1].level == 'OK' and static[1].level == 'OK'
    assert at[1].level == after[1].level == EXPECTED_LEVEL[kind]
    assert at[1].message == f'{kind} (since 0.5 s)'
    assert after[2].level == 'OK'


def test_a_breakdown_event_leaves_the_taxel_shorted_other_events_are_counted():
    events = (Event(0.1, 1, 'pull_in'), Event(0.2, 3, 'breakdown'), Event(0.3, 1, 'pull_in'))
    at = lambda t: _by_taxel(th.taxel_statuses((), events, 3, t))     # noqa: E731
    assert at(0.15)[3].level == 'OK'
    for t in (0.2, 0.25, 100.0):
        s = at(t)[3]
        assert s.level == 'ERROR' and s.message == 'breakdown (since 0.2 s)'
        assert dict(s.values)['events'] == '1'
        assert dict(s.values)['last_event'] == 'breakdown at 0.2 s'
    # a pull-in is an event, not a lasting condition: counted, the taxel stays OK
    s = at(1.0)[1]
    assert s.level == 'OK' and dict(s.values)['events'] == '2'
    assert dict(s.values)['last_event'] == 'pull_in at 0.3 s'
    assert dict(at(0.2)[1].values)['events'] == '1'      # the later one not yet
    assert at(1.0)[2].level == 'OK' and dict(at(1.0)[2].values)['events'] == '0'


def test_several_conditions_take_the_worst_level_and_are_all_named_in_time_order():
    faults = parse_faults(['stuck:1@0.1', 'sensor_dropout:1', 'short:1@0.4'], 2)
    s = _by_taxel(th.taxel_statuses(faults, (), 2, t=0.2))[1]
    assert s.level == 'WARN'
    assert s.message == 'sensor_dropout (from the start); stuck (since 0.1 s)'
    s = _by_taxel(th.taxel_statuses(faults, (), 2, t=0.4))[1]
    assert s.level == 'ERROR'
    assert dict(s.values)['conditions'] == 'sensor_dropout, stuck, short'
    assert th.level_of(()) == 'OK'


def test_the_board_rebuilds_only_on_change_and_says_when():
    n = th.MAX_TAXEL_STATUSES
    board = th.TaxelBoard()
    assert board.update((), (), n, 0.0) is True           # the first build
    assert board.built == 1 and len(board.statuses) == n
    assert all(s.level == 'OK' for s in board.statuses)
    for t in np.linspace(0.0, 1.0, 50):
        assert board.update((), (), n, float(t)) is False
    assert board.built == 1
    faults = parse_faults(['open:7@0.5'], n)
    assert board.update(faults, (), n, 0.49) is False      # not in force yet
    assert board.update(faults, (), n, 0.5) is True
    assert board.statuses[6].level == 'ERROR' and board.statuses[5].level == 'OK'
    built = board.built
    assert board.update(faults, (), n, 0.7) is False and board.built == built
    events = (Event(0.6, 9, 'pull_in'),)
    assert board.update(faults, events, n, 0.7) is True     # an event came
    assert dict(board.statuses[8].values)['events'] == '1'
    assert board.update((), events, n, 0.7) is True         # the fault was cleared
    assert board.statuses[6].level == 'OK'


def test_a_large_array_gets_one_status_for_all_and_one_per_taxel_not_ok():
    n, limit = 10_000, th.MAX_TAXEL_STATUSES
    faults = parse_faults(['stuck:3', 'short:9000@0.2'], n)
    events = (Event(0.1, 42, 'pull_in'),)
    got = th.board_statuses(faults, events, n, t=0.5)
    every, rest = got[0], got[1:]
    assert every.hardware_id == 'taxels' and every.level == 'ERROR'
    assert every.message == f'{n - 2} of {n} taxels OK, 2 with a condition'
    assert dict(every.values) == {'taxels': str(n), 'ok': str(n - 2), 'with_conditions': '2',
                                  'events': '1'}
    assert [(s.taxel, s.level) for s in rest] == [(3, 'WARN'), (42, 'OK'), (9000, 'ERROR')]
    assert rest[2].hardware_id == 'taxel 9000' and rest[2].message == 'short (since 0.2 s)'
    assert th.board_statuses(faults, events, n, t=0.1)[0].level == 'WARN'   # short not yet
    assert [s.taxel for s in th.board_statuses((), (), n, 0.0)] == [0]       # all OK: one
    many = parse_faults([f'open:{i}' for i in range(1, 2 * limit + 1)], n)
    got = th.board_statuses(many, (), n, t=None)
    assert len(got) == 1 + limit and got[-1].taxel == limit
    assert got[0].message.endswith(f'the first {limit} of {2 * limit} with a condition or '
                                   'an event named')
    # up to the limit, one status per taxel
    assert len(th.board_statuses((), (), limit, 0.0)) == limit


# -- the measured outputs' schedule ------------------------------------------------
def _grid(dt: float, steps: int) -> list[float]:
    """The times a twin in time reaches, summed step by step as the node's are."""
    t, out = 0.0, []
    for _ in range(steps + 1):
        out.append(t)
        t += dt
    return out


@pytest.mark.parametrize('rate', [100.0, 300.0, 37.0])
def test_sensor_schedule_takes_the_first_state_at_or_past_each_sample_time(rate):
    dt, steps = 0.001, 2000
    times = _grid(dt, steps)
    sched = SensorSchedule(rate)
    got = [k for k, t in enumerate(times) if sched.due(t)]
    # exact: sample j at j / rate; the state taken is the first k with k dt >= j / rate
    r, d = Fraction(rate).limit_denominator(1000), Fraction(1, 1000)
    want = sorted({math.ceil(Fraction(j) / r / d) for j in range(int(steps * d * r) + 1)})
    assert got == want
    assert len(got) == pytest.approx(steps * dt * rate, abs=1.0)


def test_sensor_schedule_rate_zero_or_faster_than_the_grid_gives_every_state():
    times = _grid(0.001, 100)
    for rate in (0.0, 5000.0):
        sched = SensorSchedule(rate)
        assert all(sched.due(t) for t in times)
    sched = SensorSchedule(10.0)
    assert sched.due(0.0) and not sched.due(0.05) and sched.due(0.1)
    sched.restart(10.0)          # a new rate: the next state is due
    assert sched.due(0.1)


# -- the faults parameter ------------------------------------------------------------
params = pytest.importorskip('dea_twin.ros.params', reason='rcl_interfaces missing')


def test_fault_texts_takes_every_empty_array_one_text_or_a_list_of_texts():
    for empty in ([], (), array.array('d'), np.array([], dtype=float), [b''][:0]):
        assert params.fault_texts(empty) == []
    assert params.fault_texts('open:2') == ['open:2']
    assert params.fault_texts(('open:2', 'short:1@0.5')) == ['open:2', 'short:1@0.5']
    assert params.fault_texts(np.array(['stuck:3'])) == ['stuck:3']
    for bad in (5, 2.0, True, [1, 2], [b'\x01'], ['open:2', 3], None, {'open': 2}):
        assert params.fault_texts(bad) is None


def test_faults_is_a_string_array_parameter_written_as_texts_and_read_back():
    from rcl_interfaces.msg import ParameterType
    key = KEY_BY_NAME['faults']
    d = params.descriptor(key)
    assert d.type == ParameterType.PARAMETER_STRING_ARRAY and not d.dynamic_typing
    assert not d.read_only and 'KIND:TAXEL' in d.additional_constraints
    # every other key stays dynamically typed
    assert params.descriptor(KEY_BY_NAME['bias_stiffness']).dynamic_typing
    scene_faults = Scene.from_params({'faults': ['short:1@0.5', 'open:2']}).faults
    assert params.ros_value(key, scene_faults) == ['open:2', 'short:1@0.5']
    assert params.ros_value(key, 'stuck:3@0.25') == ['stuck:3@0.25']
    text = params.canonical_params_text({'faults': ['short:1@0.5', 'open:2'],
                                         'capacitance_noise': 1e-14, 'noise_seed': 7})
    block = json.loads(text)['/**']['ros__parameters']
    assert block['faults'] == ['short:1@0.5', 'open:2']
    assert block['noise_seed'] == 7 and isinstance(block['noise_seed'], int)
    assert 'faults' not in json.loads(params.canonical_params_text({'faults': []}))['/**'][
        'ros__parameters']
    assert Scene.from_params(block) == Scene.from_params(
        {'faults': ['open:2', 'short:1@0.5'], 'capacitance_noise': 1e-14, 'noise_seed': 7})


def test_a_static_twin_refuses_a_sensor_rate_its_timer_cannot_keep():
    from dea_twin.model.errors import SceneError
    params.check_node_scene(Scene.from_params({'sensor_rate': 1000.0}), False)
    with pytest.raises(SceneError, match=r"'sensor_rate': value 5000.0 Hz is outside a static"):
        params.check_node_scene(Scene.from_params({'sensor_rate': 5000.0}), False)
    # a twin in time samples its states: any rate of the key's bounds
    params.check_node_scene(Scene.from_params({'sensor_rate': 5000.0, 'dynamics': 'inertial',
                                               'electrode_resistance': 1e6}), False)


def test_plot_and_fit_keep_the_measured_topics_apart_from_the_exact_ones():
    from dea_twin.recording.reader import RecordedMessage
    name = lambda topic: RecordedMessage(topic, 'std_msgs/msg/Float64MultiArray', b'', 0, 0, 0,  # noqa: E731
                                         b'').output_name
    assert name('/dea_twin/strokes') == 'strokes'
    assert name('/left/dea_twin/strokes_stamped') == 'strokes_stamped'
    assert name('/dea_twin/measured/strokes') == 'measured/strokes'
    assert name('/left/dea_twin/measured/capacitance_stamped') == 'measured/capacitance_stamped'
    assert name('/a/measured_x/strokes') == 'strokes'
    assert name('/measured') == 'measured'
