"""The node's rules without ROS: its commands (dea_twin/ros/commands.py) and its health
(dea_twin/ros/health.py), tested as plain functions, no DDS, no rclpy.

Oracles: a merged command is checked against the arithmetic of the rule written out
here (the taxels not named keep their last command; a mixed merge is a voltage command,
an activation a standing for V_full sqrt(a)); a refusal against the twin's own message
for the same values; the health against the table in health.py's docstring, on states
built here with the fields it reads.
"""

from types import SimpleNamespace

import numpy as np
import pytest

import dea_twin
from dea_twin.model.errors import CommandError
from dea_twin.model.status import APPROXIMATE, Status
from dea_twin.model.command import Command
from dea_twin.ros import commands, health
from dea_twin.ros.timing import BEHIND


@pytest.fixture(scope='module')
def twin():
    return dea_twin.Twin(dea_twin.load_scene())


# -- commands ------------------------------------------------------------------------
def test_whole_commands_are_the_twins_checks(twin):
    c = commands.whole(twin, 'activation', np.array([0.0, 0.5, 1.0]))
    assert c.voltage is None and np.array_equal(c.activation, [0.0, 0.5, 1.0])
    v_full = twin.scene.full_activation_voltage
    c = commands.whole(twin, 'voltage', np.array([0.0, 3000.0, 0.0]))
    assert np.array_equal(c.voltage, [0.0, 3000.0, 0.0])
    assert np.allclose(c.activation, [0.0, (3000.0 / v_full) ** 2, 0.0], rtol=1e-15)
    for kind, values in (('activation', [0, 1.5, 0]), ('voltage', [0, 0, 6000]),
                         ('activation', [0, 1])):
        with pytest.raises(CommandError) as mine:
            commands.whole(twin, kind, np.array(values, dtype=float))
        with pytest.raises(CommandError) as theirs:
            twin.command(**{kind: np.array(values, dtype=float)})
        assert str(mine.value) == str(theirs.value)


def test_topics_name_what_they_carry():
    assert commands.WHOLE == {'~/activation': 'activation', '~/voltage': 'voltage'}
    assert commands.BY_TAXEL == '~/taxel_commands'


def test_a_merge_keeps_the_taxels_not_named(twin):
    v_full = twin.scene.full_activation_voltage
    last_a = Command.of(twin.scene, activation=[0.2, 0.4, 0.6])
    # activation over an activation: the others keep theirs
    c = commands.merged(twin, 'activation', {1: 0.9}, last_a)
    assert c.voltage is None and np.array_equal(c.activation, [0.2, 0.9, 0.6])
    # voltage over an activation: the others at their voltage equivalent V_full sqrt(a)
    c = commands.merged(twin, 'voltage', {0: 1000.0}, last_a)
    assert np.allclose(c.voltage, [1000.0, v_full * np.sqrt(0.4), v_full * np.sqrt(0.6)],
                       rtol=1e-15)
    # activation over a voltage: the one sent becomes V_full sqrt(a)
    last_v = commands.whole(twin, 'voltage', np.array([100.0, 200.0, 300.0]))
    c = commands.merged(twin, 'activation', {2: 0.25}, last_v)
    assert np.allclose(c.voltage, [100.0, 200.0, v_full * 0.5], rtol=1e-15)
    # every taxel named, or no last command: what was sent alone (the others at 0)
    c = commands.merged(twin, 'activation', {0: 0.1, 1: 0.2, 2: 0.3}, last_a)
    assert np.array_equal(c.activation, [0.1, 0.2, 0.3])
    c = commands.merged(twin, 'voltage', {1: 500.0}, None)
    assert np.array_equal(c.voltage, [0.0, 500.0, 0.0])


def test_a_merge_refuses_what_was_sent_by_its_own_value(twin):
    last = Command.of(twin.scene, activation=[0.2, 0.4, 0.6])
    with pytest.raises(CommandError, match='taxel 2 value 1.5'):
        commands.merged(twin, 'activation', {1: 1.5}, last)
    # a last command a parameter change made invalid (here: past this scene's max_voltage)
    stale = Command.of(dea_twin.load_scene(None, max_voltage=10000.0), voltage=[9000.0, 0, 0])
    with pytest.raises(CommandError, match='taxels not named is no longer valid'):
        commands.merged(twin, 'voltage', {1: 100.0}, stale)


def test_held_and_described(twin):
    zeros = commands.held(None, 4)
    assert list(zeros) == ['activation'] and np.array_equal(zeros['activation'], np.zeros(4))
    a = Command.of(twin.scene, activation=[0.0, 1.0, 0.0])
    v = Command.of(twin.scene, voltage=[0.0, 3000.0, 0.0])
    assert commands.held(a, 3)['activation'] is a.activation
    assert list(commands.held(v, 3)) == ['voltage'] and commands.held(v, 3)['voltage'] is v.voltage
    assert commands.describe(v) == 'voltage [0.0, 3000.0, 0.0] V'
    assert commands.describe(a) == 'activation [0.0, 1.0, 0.0]'
    many = Command.of(dea_twin.load_scene(None, taxels=20), activation=np.linspace(0, 1, 20))
    assert commands.describe(many) == 'activation in [0, 1] over 20 taxels'


# -- health ----------------------------------------------------------------------------
def state(ok=True, status=Status.CONVERGED, snap=None, violations=(), message='m'):
    return SimpleNamespace(ok=ok, status=status, snap=snap, message=message,
                           physical=not violations, violations=list(violations))


def test_the_kind_of_a_state():
    assert health.judge(state(), 'solved', 'full') == ('verified', 'OK', 'solved')
    kind, level, summary = health.judge(state(snap=SimpleNamespace(jump=2.5e-4)), 's', 'full')
    assert (kind, level) == ('snap-through', 'OK') and '0.25 mm' in summary
    approx = next(iter(APPROXIMATE))
    kind, level, summary = health.judge(state(ok=False, status=approx), 's', 'linear')
    assert (kind, level) == ('approximate', 'WARN') and "fidelity 'linear'" in summary
    kind, level, summary = health.judge(state(ok=False, status=Status.MAX_ITERATIONS,
                                              message='no'), 's', 'full')
    assert (kind, level) == ('failed', 'ERROR')
    assert summary.startswith('solve failed (') and 'the previous state stands' in summary


def test_a_non_physical_state_names_its_first_violations():
    bad = state(violations=[f'v{i}' for i in range(5)])
    kind, level, summary = health.judge(bad, 'solved', 'full')
    assert (kind, level) == ('non-physical', 'WARN')
    assert summary == 'non-physical state (5 violations: v0; v1; v2; and 2 more); solved'
    assert health.judge(bad, 'solved', 'full', validity=False)[0] == 'verified'
    approx = state(ok=False, status=next(iter(APPROXIMATE)), violations=['v'])
    assert health.judge(approx, 's', 'linear')[:2] == ('approximate', 'WARN')
    assert health.physical(bad) == (False, tuple(f'v{i}' for i in range(5)))


def test_a_refusal_warns_until_a_good_command_is_taken():
    h = health.Health()
    assert h.refuse('bad value') == 'command refused: bad value'
    assert (h.level, h.last_error) == ('WARN', 'command refused: bad value')
    # the steps go on with the held command: a verified step keeps the refusal shown
    assert h.assess_step(state(), 'full', refused=True) == 'verified'
    assert (h.level, h.summary) == ('WARN', 'command refused: bad value')
    assert h.assess_step(state(message='stepped'), 'full', refused=False) == 'verified'
    assert (h.level, h.summary) == ('OK', 'stepped')
    # a failure is the last error; a refusal after it keeps ERROR
    assert h.assess(state(ok=False, status=Status.STEP_FAILED), 's', 'full') == 'failed'
    assert h.level == 'ERROR' and h.last_error == h.summary
    h.refuse('x')
    assert h.level == 'ERROR' and h.summary == 'command refused: x'


def test_news_and_what_is_told():
    h = health.Health()
    assert not h.news() and h.news('snap-through')
    h.set('WARN', 'w')
    assert h.news()
    h.kind = 'approximate'
    late = health.behind(0.5, 1.0, 1e-3, lockstep=False)
    assert h.report(late) == ('WARN', f'{late}; w') and not h.news()
    h.set('OK', 'fine')
    h.kind = 'verified'
    # 'behind' raises the level shown, not the level told: not news by itself
    assert h.report(late) == ('WARN', f'{late}; fine')
    assert h.told == ('OK', 'verified') and not h.news()


def test_behind_only_below_the_fraction_of_a_factor_asked():
    assert health.behind(0.5, 1.0, 1e-3, False) == (
        'behind: achieved real-time factor 0.5 of 1 asked (time_step 0.001 s)')
    assert health.behind(BEHIND * 1.0, 1.0, 1e-3, False) is None
    assert health.behind(0.1, 0.0, 1e-3, False) is None        # as fast as it can
    assert health.behind(0.1, 1.0, 1e-3, True) is None         # the commands pace it
    assert health.behind(None, 1.0, 1e-3, False) is None       # not measured yet


def test_diagnostic_values():
    st = SimpleNamespace(converged=True, stable=True, iterations=4, residual=1.23456789e-9,
                         solve_time=0.000123456789, status=Status.CONVERGED,
                         physical=False, violations=['a', 'b'])
    c = health.Counters(received=5, solved=3, coalesced=1, refused=1)
    v = health.solve_values(st, c, 2, 'voltage', 'e')
    assert v['residual'] == '1.23457e-09' and v['solve_time'] == '0.000123457'
    assert v['commands_received'] == 5 and v['commands_solved'] == 3
    assert v['physical'] is False and v['violations'] == 'a; b'
    assert (v['snap_throughs'], v['command_interface'], v['last_error']) == (2, 'voltage', 'e')
    t = health.time_values('inertial', 0.25, None, 1.23456)
    assert t == {'dynamics': 'inertial', 'sim_time': '0.250000000', 'command_time': '',
                 'real_time_factor': '1.235'}
    assert health.time_values('inertial', 0.0, 0.125, None)['command_time'] == '0.125000000'
