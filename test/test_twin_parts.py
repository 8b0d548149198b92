"""The parts the Twin is a facade over (issue 20): the Command record, the twin's clock,
branch tracking and the cold start, each checked on its own.

Oracles: the square law and V_full sqrt(a) written out here; stub paths whose calls
are counted; and, for the clock, the identity of the objects a twin owns before and
after each event (a reconfigure that succeeds, one that fails, a reset, an update).
"""

from types import SimpleNamespace

import numpy as np
import pytest

import dea_twin
from dea_twin.model import branch, clock, coldstart
from dea_twin.model.command import Command, as_coordinates, as_values
from dea_twin.model.errors import CommandError, EquilibriumError, PullInError
from dea_twin.model.geometry import BLOCK, Q_GX, Q_GY, Q_TH
from dea_twin.model.state import State, new_state

DYNAMIC = dict(dynamics='inertial', mass_damping=80.0)


@pytest.fixture(scope='module')
def scene():
    return dea_twin.load_scene()


@pytest.fixture(scope='module')
def twin(scene):
    return dea_twin.Twin(scene)


# -- the Command ---------------------------------------------------------------------------
def test_a_voltage_command_holds_its_voltage_and_the_square_law(scene):
    v = [0.0, 3000.0, 1200.0]
    cmd = Command.of(scene, voltage=v)
    full = scene.full_activation_voltage
    assert cmd.kind == 'voltage' and cmd.is_voltage
    assert np.array_equal(cmd.voltage, v) and np.array_equal(cmd.u, v)
    assert np.array_equal(cmd.activation, (np.array(v) / full) ** 2)
    assert cmd.peak == (3000.0 / full) ** 2
    a, volts = cmd                                   # unpacks as Twin.follow takes it
    assert a is cmd.activation and volts is cmd.voltage
    assert set(cmd.kwargs()) == {'voltage'}


def test_an_activation_command_is_held_as_v_full_sqrt_a(scene):
    a = np.array([0.0, 0.25, 1.0])
    cmd = Command.of(scene, activation=a)
    assert cmd.kind == 'activation' and not cmd.is_voltage and cmd.voltage is None
    assert np.array_equal(cmd.u, scene.full_activation_voltage * np.sqrt(a))
    assert cmd.peak == 1.0 and list(cmd)[1] is None
    a[1] = 0.5                                       # the caller's array, changed after
    assert cmd.activation[1] == 0.25 and cmd.values is not a


@pytest.mark.parametrize('kw, words', [
    (dict(), 'exactly one'),
    (dict(activation=[0, 0, 0], voltage=[0, 0, 0]), 'exactly one'),
    (dict(activation=[0, 1]), 'activation command has 2 values, the scene has 3 taxels'),
    (dict(voltage=[[0, 1, 0]]), 'voltage command of shape (1, 3) is not a flat list of 3'),
    (dict(activation=[0, 1.5, 0]), 'activation command: taxel 2 value 1.5 is outside [0, 1]'),
    (dict(voltage=[0, 0, 6000]), 'taxel 3 value 6000.0 V is outside [0, max_voltage=5000.0] V'),
    (dict(voltage=[0, np.nan, 0]), 'voltage command: taxel 2 value nan is not finite'),
    (dict(voltage=['0', 1, 2]), 'is not a list of numbers'),
])
def test_one_message_per_fault(scene, kw, words):
    with pytest.raises(CommandError) as info:
        Command.of(scene, **kw)
    assert words in str(info.value)


def test_static_adds_the_pull_in_of_the_equilibrium_only():
    scene = dea_twin.load_scene(None, max_voltage=1e4)       # pull-in at 8944 V
    assert Command.of(scene, voltage=[0, 9000, 0]).peak * scene.activation_drop >= 1
    with pytest.raises(PullInError, match='taxel 2'):
        Command.of(scene, voltage=[0, 9000, 0], static=True)


def test_the_seams_own_checks(scene):
    assert np.array_equal(as_values([0, 2, -1], 3, 'activation'), [0.0, 2.0, -1.0])  # no range
    with pytest.raises(CommandError, match='q0 has shape'):
        as_coordinates(np.zeros(4), 5)
    with pytest.raises(CommandError, match='q0 is not finite'):
        as_coordinates([0.0, np.inf], 2)


# -- the State record --------------------------------------------------------------------
def test_new_state_is_state_of_the_same_values(twin):
    ref = twin.reference
    values = {'q': ref.q, 'activation': ref.activation, 'voltage': None, 'result': ref.result,
              'geometry': ref.geometry, 'reference_y': ref.reference_y, 't': 0.5}
    fast, slow = new_state(values), State(**values)
    assert type(fast) is State and fast == slow and fast.t == 0.5 and fast.snap is None


# -- the clock -------------------------------------------------------------------------------
def test_the_clock_goes_with_the_system_and_stays_through_reset_and_updates(scene,
                                                                          monkeypatch):
    twin = dea_twin.Twin(scene.replace(**DYNAMIC))
    first = twin.clock
    assert first.system is twin.system and first.hold is None
    twin.advance(1e-3, voltage=[0.0, 1000.0, 0.0])
    hold = first.hold
    assert hold is not None and hold.state is twin.state and len(first.targets) == 1
    assert hold.dsys is first.dynamic is twin.clock.dynamic            # built once
    twin.update(activation=[0, 0.2, 0])
    twin.reset()
    assert twin.clock is first and first.hold is hold               # recognised by its command
    def lost(q0):
        raise EquilibriumError('no reference', None)

    with monkeypatch.context() as m:
        m.setattr(twin, '_reference', lost)
        with pytest.raises(EquilibriumError):
            twin.reconfigure(bias_stiffness=2e4)                    # fails: the twin as it was
    assert twin.clock is first and twin.system is first.system and first.hold is hold
    twin.reconfigure(bias_stiffness=2e4)
    assert twin.clock is not first and twin.clock.system is twin.system
    assert twin.clock.hold is None and twin.clock.targets == {}


def test_a_clock_keeps_at_most_its_targets():
    c = clock.Clock(system=None)
    for k in range(clock.MAX_TARGETS + 1):
        c.keep_target(np.array([float(k)]), float(k))
    assert len(c.targets) == clock.MAX_TARGETS + 1
    c.keep_target(np.array([-1.0]), 7.0)              # over the cap: dropped, then kept
    assert c.targets == {np.array([-1.0]).tobytes(): 7.0}
    assert c.target(np.array([-1.0])) == 7.0 and c.target(np.array([3.0])) is None


def test_advance_from_a_dropped_hold_starts_the_chain_again(scene):
    """The hold is the chain's memory: without it a repeated command re-derives
    everything (a new Hold), and still answers the same command."""
    twin = dea_twin.Twin(scene.replace(**DYNAMIC))
    u = [0.0, 1000.0, 0.0]
    twin.advance(1e-3, voltage=u)
    kept = twin.clock.hold
    twin.advance(1e-3, voltage=u)
    assert twin.clock.hold is kept
    twin.clock.hold = None
    st = twin.advance(1e-3, voltage=u)
    assert st.ok and twin.clock.hold is not kept and np.array_equal(twin.clock.hold.command.u, u)


# -- branch tracking -------------------------------------------------------------------------
def test_walk_solves_each_fraction_warm_from_the_last_and_stops_at_a_failure():
    calls = []

    def path(t, q):
        calls.append((t, q))
        return SimpleNamespace(ok=t < 0.5, q=t)

    assert branch.walk(SimpleNamespace(q=-1.0), path) is None
    assert [c[0] for c in calls] == [k / branch.SNAP_SUBSTEPS for k in (1, 2, 3, 4)]
    assert [c[1] for c in calls] == [-1.0, 0.125, 0.25, 0.375]   # warm from the last
    calls.clear()
    states = branch.walk(SimpleNamespace(q=0.0), lambda t, q: SimpleNamespace(ok=True, q=t))
    assert [s.q for s in states] == [k / branch.SNAP_SUBSTEPS for k in range(1, 9)]


def test_move_scale_measures_rotations_as_arcs(twin):
    arc, floor = branch.move_scale(twin.system)
    s = twin.scene
    assert arc.shape == (twin.system.n,)
    assert np.all(arc[Q_TH::BLOCK] == s.spacer_radius) and np.all(arc[Q_GX::BLOCK] == 1)
    assert floor == 1e3 * s.solver_tolerance * float(s.de_length.mean())


def test_a_small_verified_move_is_adopted_without_a_walk(twin):
    old = twin.reference
    new = twin.solve(np.array([0.0, 0.05, 0.0]), old.q)

    def path(t, q):
        raise AssertionError('a move its first Newton correction predicts is not re-walked')

    state, snap = branch.adopt_state(old, new, lambda: 'never built', path,
                                     branch.move_scale(twin.system))
    assert state is new and snap is None


def test_follow_reports_without_adopting_an_unverified_solve(twin):
    bad = SimpleNamespace(result=SimpleNamespace(ok=False), ok=False,
                          status=dea_twin.Status.LINEARISED)      # not a failure: no fold search
    new, snap, adopt = branch.follow(lambda *a, **k: bad, twin.state, twin.reference,
                                     np.zeros(3), None, branch.move_scale(twin.system), 4000.0)
    assert new is bad and snap is None and not adopt


# -- the reference (c) -------------------------------------------------------------------------
def test_the_warm_reference_from_the_cold_one_is_the_same_state(twin):
    ref = twin.reference
    warm = coldstart.solve_reference(twin.system, twin.solver, twin.options, ref.q)
    assert warm.ok and np.max(np.abs(warm.G - ref.G)) < 1e-9
    assert np.array_equal(warm.reference_y, warm.q[Q_GY::BLOCK])
    cold = coldstart.cold_start(twin.system, twin.solver, twin.options)
    assert cold.ok and np.array_equal(cold.x, ref.q)          # the cold start is deterministic
