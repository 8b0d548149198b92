"""The Maxwell pull-in as an event in time (MODEL.md 11, the inertial level; issue 21):
integrator/events.py ``maxwell_pull_in``.

A soft-bias scene whose voltage branch of taxel 2 folds: ``trace`` finds the fold voltage
(test_maxwell.py checks it against a bisection on the dense Hessian's smallest
eigenvalue). From the static equilibrium just below it, the electrode is charged through
a resistance to a voltage past the fold: the event is reported on taxel 2, after the DE
voltage (the trajectory's own output, Q / C) has crossed the fold voltage, and the
trajectory ends there; charged to a voltage below the fold, it settles with no event.
The DE voltage crossing is read from the outputs on a grid 10x finer than the RC time.
"""

import numpy as np
import pytest

from dea_twin import load_scene
from dea_twin.model.continuation import PULL_IN, trace
from dea_twin.model.status import Status
from dea_twin.model.twin import Twin

SOFT = dict(electromechanics='maxwell', bias_stiffness=300.0, de_stiffness=2000.0,
            max_voltage=30000.0)
# In time: inertial, the electrode charged through R (RC ~ 1 ms, the spacers' lowest
# mode ~30 Hz), Rayleigh drag and DE dashpots so that a small step settles without
# ringing far.
TIME = dict(SOFT, dynamics='inertial', electrode_resistance=2.5e6, mass_damping=200.0,
            de_damping=0.05)
START = 0.95          # the static equilibrium the runs start from, x the fold voltage


@pytest.fixture(scope='module')
def v_fold():
    branch = trace(load_scene(None, **SOFT), 'voltage:2', 0.0, 30000.0, max_points=120)
    pulls = [e for e in branch.events if e.kind == PULL_IN]
    assert len(pulls) == 1 and 'taxel 2' in pulls[0].note
    return pulls[0].lam


def _charged_twin(v_fold):
    twin = Twin(load_scene(None, **TIME))
    start = twin.update(voltage=[0.0, START * v_fold, 0.0])
    assert start.ok
    return twin


def test_charging_past_the_fold_is_a_pull_in_event_on_taxel_2_after_the_crossing(v_fold):
    twin = _charged_twin(v_fold)
    t = np.linspace(0.0, 0.3, 3001)
    traj = twin.simulate(t, voltage=[0.0, 1.05 * v_fold, 0.0])
    assert not traj.ok and traj.status == Status.PULL_IN
    assert len(traj.events) == 1
    ev = traj.events[0]
    assert ev.kind == 'pull_in' and ev.taxel == 2 and traj.event_taxel == 2
    assert 'pull-in of taxel 2' in traj.message and 'enthalpy' in traj.message
    # The DE voltage of taxel 2 crosses the fold voltage before the event, and the
    # others never carry a voltage.
    v = traj.voltage[:, 1]
    crossed = np.flatnonzero(v >= v_fold)
    assert len(crossed), 'the DE voltage never reached the fold voltage'
    t_cross = traj.t[crossed[0]]
    assert t_cross <= ev.time <= t[-1]
    assert ev.time == pytest.approx(traj.event_time, abs=0)
    assert np.all(v[:crossed[0]] < v_fold) and np.all(traj.voltage[:, [0, 2]] == 0.0)
    # The arrays stop before the event: nothing past it is returned.
    assert traj.t[-1] <= ev.time
    # Not at once: the taxel takes its time to leave (its stroke grows on the way).
    assert ev.time > t_cross + 1e-4
    assert abs(traj.stroke[-1, 1]) > abs(traj.stroke[0, 1])


def test_charging_below_the_fold_settles_with_no_event(v_fold):
    twin = _charged_twin(v_fold)
    t = np.linspace(0.0, 1.0, 1001)          # the soft mode near the fold is slow
    u = 0.99 * v_fold
    traj = twin.simulate(t, voltage=[0.0, u, 0.0])
    assert traj.ok and traj.status == Status.INTEGRATED and traj.events == ()
    assert traj.voltage[-1, 1] == pytest.approx(u, rel=1e-6)
    # It settles on the static minimum of Pi at that voltage.
    static = Twin(load_scene(None, **SOFT)).update(voltage=[0.0, u, 0.0])
    assert static.ok
    np.testing.assert_allclose(traj.G[-1], static.G, rtol=0, atol=1e-7)


def test_advance_past_the_fold_reports_the_pull_in_to_the_twin(v_fold):
    twin = _charged_twin(v_fold)
    before = len(twin.events)
    for _ in range(300):
        st = twin.advance(1e-3, voltage=[0.0, 1.05 * v_fold, 0.0])
        if not st.ok:
            break
    assert not st.ok and st.status == Status.PULL_IN
    pulls = [e for e in twin.events[before:] if e.kind == 'pull_in']
    assert len(pulls) == 1 and pulls[0].taxel == 2
