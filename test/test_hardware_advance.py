"""advance() through the hardware (MODEL.md 12, issue 22): a chain of N calls of
advance(dt) is one simulate over the same times.

The oracle is ``simulate`` of a second twin of the same scene over the chain's own times
(and past them, so that simulate's last step, cut at its end, is not compared: the
chain's steps go on past each call's end, as tested for the plain chain in
test_dynamics.py), every output compared at rounding level: q to 1e-12 of its size, as
the plain chain's test (``atol=1e-14`` m on q ~ 1e-2 m). The old path (one simulate per
call, its steps cut at every call's end) agrees only to the error control (~rtol), so
these bounds fail on it. Every scene has non-default keys (a key dropped on the way
changes the answer): an amplifier with a delay, a slew limit, bits and a current limit
whose corners fall inside the calls, faults at a time inside a call and at a call's end,
a breakdown, noisy drifting sensors with their seed, both levels.
"""

import numpy as np
import pytest

from dea_twin import load_scene
from dea_twin.model import response
from dea_twin.model.errors import CommandError
from dea_twin.model.faults import Event
from dea_twin.model.integrator import controller
from dea_twin.model.integrator.records import Task
from dea_twin.model.laws import field
from dea_twin.model.simulate import simulate
from dea_twin.model.twin import Twin

DYN = load_scene('config/three_taxel_dynamic.yaml')
IDEAL = DYN.replace(electrode_resistance=0.0)
U = np.array([700.0, 3000.0, 1500.0])
NOISE = dict(capacitance_noise=3e-13, capacitance_bias=-2e-13, capacitance_drift=4e-13,
             capacitance_drift_time=2e-3, stroke_noise=2e-8, noise_seed=11)


def _chain(scene, dt: float, K: int, u=U, past: float = 2e-3):
    """(the K States of advance(dt), the Trajectory of one simulate over their times and
    on for ``past`` [s] (longer than its last step, which it cuts at its end), both
    twins)."""
    a, b = Twin(scene), Twin(scene)
    states = [a.advance(dt, voltage=u) for _ in range(K)]
    assert all(s.ok for s in states), [s.message for s in states if not s.ok]
    more = states[-1].t + dt * np.arange(1, int(np.ceil(past / dt)) + 1)
    t = np.concatenate([[s.t for s in states], more])
    traj = b.simulate(t, voltage=u)
    assert traj.ok, traj.message
    assert np.array_equal(traj.t[:K], t[:K])
    return states, traj, a, b


def _same(states, traj, rows=None, charge=True):
    """Every State against the trajectory's row at its time, to rounding."""
    K = len(states)
    rows = np.arange(K) if rows is None else np.asarray(rows, dtype=int)
    if not len(rows):
        return

    def close(got, want, rel):
        want = np.asarray(want)
        scale = np.nanmax(np.abs(want)) or 1.0
        np.testing.assert_allclose(got, want, rtol=0, atol=rel * scale, equal_nan=True)

    pick = [states[k] for k in rows]
    close([s.q for s in pick], traj.q[rows], 1e-12)
    close([s.stroke for s in pick], traj.stroke[rows], 1e-9)
    close([s.velocity for s in pick], traj.velocity[rows], 1e-9)
    close([s.internal for s in pick], traj.internal[rows], 1e-9)
    if charge:
        close([s.charge for s in pick], traj.charge[rows], 1e-9)
    close([s.amplifier_output for s in pick], traj.amplifier_output[rows], 1e-12)
    close([s.measured_capacitance for s in pick], traj.measured_capacitance[rows], 1e-9)
    close([s.measured_stroke for s in pick], traj.measured_stroke[rows], 1e-9)


# -- the amplifier ------------------------------------------------------------------------
@pytest.mark.parametrize('dt', [1e-3, 2.7e-4], ids=['1 ms', '0.27 ms'])
def test_the_chain_through_the_amplifier_is_one_simulate(dt):
    """Delay 1.3 ms, slew 1.7 MV/s, 10 bits and a current limit behind the electrodes, the
    sensors noisy: the corners (the delayed command arriving, each ramp reaching its
    set-point) fall inside the calls; the amplifier's delay line and slew and the sensors'
    streams go on from call to call."""
    sc = DYN.replace(amplifier_delay=1.3e-3, amplifier_slew_rate=1.7e6, amplifier_bits=10,
                     amplifier_current_limit=2.5e-4, **NOISE)
    K = 5 if dt == 1e-3 else 16
    states, traj, a, b = _chain(sc, dt, K)
    _same(states, traj)
    amp = np.array([s.amplifier_output for s in states])
    t = np.array([s.t for s in states])
    assert np.all(amp[t < 1.3e-3] == 0) and np.any((amp > 0) & (amp < U - 5))  # on a ramp
    assert a.events == b.events == ()
    assert a.clock.hold.rig is not None and a.clock.hold.state is a.state  # the chain went on


def test_an_ideal_source_behind_a_slewing_delayed_amplifier():
    sc = IDEAL.replace(amplifier_delay=4e-4, amplifier_slew_rate=2.2e6, **NOISE)
    states, traj, _, _ = _chain(sc, 5e-4, 5)
    _same(states, traj)
    assert np.allclose([s.voltage for s in states], traj.voltage[:5], rtol=0, atol=1e-9)


# -- faults -------------------------------------------------------------------------------
def _tick(scene, dt: float, k: int) -> float:
    """The time of the chain's k-th state (1-based), as the chain adds dt."""
    t = 0.0
    for _ in range(k):
        t += dt
    return t


@pytest.mark.parametrize('where', ['inside a call', 'at a call boundary'])
@pytest.mark.parametrize('scene', [IDEAL, DYN], ids=['ideal source', 'R > 0'])
def test_a_short_during_the_chain_is_one_simulate(scene, where):
    """short:1@T with T inside a call (and inside the integrator's step: the stretch's
    last step is cut there) or on a call's end (the State at T is the one after the fault,
    as simulate's last State at T; its row in one simulate is before it: its charge is not
    compared there), a stuck channel and a sensor dropout on the way."""
    dt = 1e-3
    T = 0.00237 if where == 'inside a call' else _tick(scene, dt, 2)
    faults = [f'short:1@{T!r}', 'stuck:3@0.0031', 'sensor_dropout:2@0.0004']
    sc = scene.replace(amplifier_slew_rate=1.9e6, faults=faults, **NOISE)
    states, traj, a, b = _chain(sc, dt, 5)
    on_tick = [k for k, s in enumerate(states) if s.t == T]
    assert len(on_tick) == (1 if where == 'at a call boundary' else 0)
    others = [k for k in range(5) if k not in on_tick]
    _same(states, traj, rows=others)
    _same(states, traj, rows=on_tick, charge=False)
    want = (Event(0.0004, 2, 'sensor_dropout'), Event(T, 1, 'short'), Event(0.0031, 3, 'stuck'))
    assert a.events == b.events == tuple(sorted(want, key=lambda e: e.time))
    after = [s for s in states if s.t >= T]
    assert all(s.charge[0] == 0 or scene is IDEAL for s in after)
    assert all(np.isnan(s.measured_capacitance[0]) for s in after)
    assert all(np.isnan(s.measured_stroke[1]) for s in states if s.t >= 0.0004)


def test_a_fault_inside_the_integrator_s_step_of_short_calls():
    """Calls of 10 us, shorter than the integrator's steps (several calls are interpolated
    in one step): a fault between two of them cuts the step there, as in one simulate."""
    sc = DYN.replace(dynamics_rtol=1e-3, faults=['open:2@0.000137'])
    states, traj, a, b = _chain(sc, 1e-5, 30)
    _same(states, traj)
    assert a.events == b.events == (Event(0.000137, 2, 'open'),)
    assert traj.steps < 30      # the integrator's steps are longer than a call


def _field(twin: Twin, q: np.ndarray, v: np.ndarray, i: int) -> float:
    s = twin.scene
    L = twin.geometry.de_lengths(q)
    return field(v, L[i, 0], L[i, 1], s.spacer_radius[i], s.de_length[i], s.de_thickness[i])


# -- breakdown ----------------------------------------------------------------------------
@pytest.mark.parametrize('dt', [1e-3, 1e-4, 1e-5], ids=['1 ms', '0.1 ms', '10 us'])
def test_a_breakdown_during_the_chain_is_one_simulate(dt):
    """The field of taxel 2 reaches E_b (0.93 of its settled value) on the slew ramp: the
    breakdown is found inside the integrator's step, the stretch integrated again from the
    last output before it (one simulate's rule, which the chain follows whatever call the
    step was found in), the taxel shorted from then on."""
    sc = IDEAL.replace(amplifier_slew_rate=1.1e6, **NOISE)
    probe = Twin(sc)
    settled = probe.update(voltage=U)
    Eb = 0.93 * _field(probe, settled.q, settled.voltage[1], 1)
    K = {1e-3: 6, 1e-4: 45, 1e-5: 300}[dt]
    states, traj, a, b = _chain(sc.replace(breakdown_field=Eb), dt, K)
    (ev,) = [e for e in b.events if e.kind == 'breakdown']
    assert a.events == b.events and ev.taxel == 2 and ev.time < states[-1].t
    _same(states, traj)
    after = [s for s in states if s.t > ev.time]
    assert after and all(s.voltage[1] == 0 and s.hardware.broken[1] for s in after)


# -- the quasi-static level -----------------------------------------------------------------
def test_the_chain_at_the_quasi_static_level():
    sc = DYN.replace(dynamics='quasi_static', amplifier_slew_rate=1.3e6,
                     amplifier_current_limit=1.5e-4, amplifier_delay=2e-4,
                     faults=['short:3@0.0026'], **NOISE)
    states, traj, a, b = _chain(sc, 1e-3, 5)
    _same(states, traj)
    assert a.events == b.events == (Event(0.0026, 3, 'short'),)


# -- what breaks a chain ------------------------------------------------------------------
def test_a_new_command_or_another_state_starts_a_new_walk():
    sc = DYN.replace(amplifier_slew_rate=1.5e6, amplifier_delay=3e-4)
    twin, ref = Twin(sc), Twin(sc)
    twin.advance(1e-3, voltage=U)
    first = twin.clock.hold.rig
    twin.advance(1e-3, voltage=U)
    assert twin.clock.hold.rig is first
    st = twin.advance(1e-3, voltage=[0.0, 1000.0, 0.0])     # a new command: a new walk
    assert st.ok and twin.clock.hold.rig is not first
    ref.advance(1e-3, voltage=U)
    ref.advance(1e-3, voltage=U)
    tr, _ = simulate(ref, [1e-3], voltage=[0.0, 1000.0, 0.0])
    assert np.allclose(st.amplifier_output, tr.amplifier_output[-1], rtol=0, atol=1e-6)
    kept = twin.clock.hold.rig
    twin.reset()                                            # another state: a new walk
    assert twin.advance(1e-3, voltage=[0.0, 1000.0, 0.0]).ok
    assert twin.clock.hold.rig is not kept


@pytest.mark.parametrize('bad', [
    dict(dt=-1e-3, voltage=U), dict(dt=float('nan'), voltage=U), dict(dt=[1e-3], voltage=U),
    dict(dt=1e-3, voltage=[0.0, float('nan'), 0.0]), dict(dt=1e-3, voltage=[0.0, -5.0, 0.0]),
    dict(dt=1e-3, voltage=[1.0, 2.0]), dict(dt=1e-3, voltage=U, rtol=2.0),
    dict(dt=1e-3, voltage=U, activation=[0.0, 0.1, 0.0])])
def test_hostile_input_to_the_hardware_chain_changes_nothing(bad):
    """One clear error each, before any work: the twin, its chain and its sensors' stream
    are as they were, and the next good call goes on with the same walk."""
    sc = DYN.replace(amplifier_slew_rate=1.5e6, faults=['open:1@0.01'], **NOISE)
    twin, ref = Twin(sc), Twin(sc)
    twin.advance(1e-3, voltage=U)
    ref.advance(1e-3, voltage=U)
    before, hold = twin.state, twin.clock.hold
    with pytest.raises(CommandError) as e:
        twin.advance(**bad)
    assert '\n' not in str(e.value)
    assert twin.state is before and twin.clock.hold is hold and hold.state is before
    st, want = twin.advance(1e-3, voltage=U), ref.advance(1e-3, voltage=U)
    assert st.ok and twin.clock.hold.rig is hold.rig
    assert np.array_equal(st.q, want.q)
    assert np.array_equal(st.measured_capacitance, want.measured_capacitance)


@pytest.mark.parametrize('dt', [1e-3, 2e-5], ids=['1 ms', '20 us'])
def test_a_pull_in_through_the_amplifier_ends_the_chain_as_the_plain_one_does(dt):
    """A pull-in ends the chain with the State before it flagged (PULL_IN, an Event); with
    calls shorter than the integrator's step it is first found past a call's end: that
    State is good, the walk is dropped and the next call, from it, meets the pull-in (the
    plain chain's rule). Either way the pull-in's time is simulate's to the error control."""
    sc = DYN.replace(activation_drop=0.9, de_relaxation_strength=0.0,
                     amplifier_slew_rate=4e6)                 # s a = 1 at 4216 V
    u = [0.0, 4990.0, 0.0]
    twin = Twin(sc)
    for _ in range(int(0.04 / dt)):
        before = twin.state
        st = twin.advance(dt, voltage=u)
        if not st.ok:
            break
    assert not st.ok and st.status.name == 'PULL_IN' and twin.state is before
    ev = twin.events[-1]
    assert ev.kind == 'pull_in' and ev.taxel == 2 and ev.time > before.t
    assert twin.clock.hold.rig is None
    tr = Twin(sc).simulate(np.linspace(0, 0.04, 41)[1:], voltage=u)
    assert tr.status.name == 'PULL_IN' and abs(tr.event_time - ev.time) < 1e-4


# -- every hardware key off: the plain chain, unchanged ---------------------------------------
def test_every_key_off_takes_the_plain_chain():
    twin = Twin(DYN)
    assert not twin.hardware.active and not twin.hardware.in_time
    twin.advance(1e-3, voltage=U)
    hold = twin.clock.hold
    assert hold.rig is None and hold.memory is not None and hold.state is twin.state
    st = twin.advance(1e-3, voltage=U)
    assert twin.clock.hold is hold and st.amplifier_output is not None


def _task(overshoot: bool, t_stop: float = np.inf, h_max: float = np.inf) -> Task:
    N = 3
    return Task(u=np.zeros(N), level=0, tol_s=1e-9, tol_Q=np.ones(N), newton_tol=1e-12,
                max_newton=8, max_steps=100, h_max=h_max, fixed=False, overshoot=overshoot,
                gde=np.zeros(N), taude=np.ones(N), werr=np.ones(25), t_stop=t_stop)


def test_an_overshooting_step_stops_at_t_stop_and_only_there():
    """The stepper's bound of an overshooting call (the end of the hardware's stretch):
    a step reaching it is cut there (with the sliver before it), as a call's end cuts a
    step without overshoot; without a bound (inf, every plain call) the step is the
    proposal, bitwise as before."""
    free = _task(True)
    assert controller.step_length(0.1, 0.95, 1.0, 1.0, 0, free) == 0.1   # past the end
    bound = _task(True, t_stop=1.02)
    assert controller.step_length(0.1, 0.95, 1.0, 1.0, 0, bound) == 1.02 - 0.95
    assert controller.step_length(0.06995, 0.95, 1.0, 1.0, 0, bound) == 1.02 - 0.95  # sliver
    assert controller.step_length(0.01, 0.95, 1.0, 1.0, 0, bound) == 0.01
    plain = _task(False, t_stop=0.5)             # without overshoot t_stop is not read
    assert controller.step_length(0.1, 0.95, 1.0, 1.0, 0, plain) == 1.0 - 0.95
    for h, t in ((3e-5, 0.0123), (0.25, 7.5), (1e-9, 1e3)):
        assert controller.step_length(h, t, 0.0, 0.0, 0, free) == h


def test_response_advance_is_the_plain_path(monkeypatch):
    """Twin.advance with every hardware key off calls response.advance and nothing of the
    hardware (rig) on the way."""
    from dea_twin.model import rig
    twin = Twin(DYN)
    calls = []
    for name in ('advance', 'measured', 'follow'):
        monkeypatch.setattr(rig, name, lambda *a, _n=name, **k: calls.append(_n))
    st = twin.advance(1e-3, voltage=U)
    st = twin.advance(1e-3, voltage=U)
    assert st.ok and calls == [] and response.held(twin, U, None, None) is twin.clock.hold
