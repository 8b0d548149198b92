"""The hardware around the array through the twin (MODEL.md 12, issue 22).

Oracles: closed forms of the amplifier (a ramp of the slew rate; a step shifted by the
delay: the undelayed twin's response shifted; the nearest multiple of the quantisation
step), the current limit's linear charge Q = I_max t, the noise laws (sample mean and
standard deviation within five standard errors over >= 1000 samples), static solves of
another command (a fault against the scene with that taxel unactuated, never against
itself), and the field E = v / z computed here from the trajectory's geometry
(model/laws.py ``field``) for the breakdown's time. Every key is non-default, so a key
the twin dropped changes the answer.
"""

import json
import math

import numpy as np
import pytest

from dea_twin import load_scene
from dea_twin.cli import main
from dea_twin.model.errors import SceneError
from dea_twin.model.faults import Event
from dea_twin.model.laws import field
from dea_twin.model.twin import Twin

DYN = load_scene('config/three_taxel_dynamic.yaml')
IDEAL = DYN.replace(electrode_resistance=0.0)       # an ideal source: v = u_amp
STATIC = load_scene('config/three_taxel.yaml')
U = np.array([0.0, 3000.0, 1500.0])


def _field(twin: Twin, q: np.ndarray, v: np.ndarray, i: int) -> np.ndarray:
    """E_i (T,) [V/m] of taxel i (0-based) at the states q (T, n) with DE voltages v (T,)."""
    s = twin.scene
    out = np.empty(len(q))
    for k in range(len(q)):
        L = twin.geometry.de_lengths(q[k])
        out[k] = field(v[k], L[i, 0], L[i, 1], s.spacer_radius[i], s.de_length[i],
                       s.de_thickness[i])
    return out


# -- the amplifier ------------------------------------------------------------------------
def test_the_slew_limit_is_a_ramp_of_its_rate_and_v_follows_it():
    S = 1.0e6
    twin = Twin(IDEAL.replace(amplifier_slew_rate=S))
    t = np.linspace(0.0, 0.005, 501)
    tr = twin.simulate(t, voltage=U)
    want = np.minimum(S * t[:, None], U)
    assert tr.ok and tr.events == ()
    assert np.allclose(tr.amplifier_output, want, atol=1e-9, rtol=0)
    assert np.allclose(tr.voltage, want, atol=1e-9, rtol=0)        # R = 0: v = u_amp
    fast = Twin(IDEAL).simulate(t, voltage=U)
    assert np.all(fast.voltage[1:] == U)
    assert not np.allclose(tr.stroke, fast.stroke, rtol=0.1, atol=0)     # the ramp is felt


def test_the_delay_shifts_the_response_by_itself():
    d = 0.002
    t = np.arange(601) * 1e-5                 # d is sample 200
    tr = Twin(IDEAL.replace(amplifier_delay=d)).simulate(t, voltage=U)
    ref = Twin(IDEAL).simulate(t, voltage=U)
    assert tr.ok and ref.ok
    before, after = t < d - 1e-12, t > d + 1e-12
    assert np.all(tr.voltage[before] == 0) and np.all(tr.voltage[after] == U)
    scale = np.max(np.abs(ref.stroke))
    assert np.allclose(tr.stroke[200:], ref.stroke[:401], rtol=0, atol=20 * ref.rtol * scale)
    assert np.max(np.abs(tr.stroke[:200])) < 1e-3 * scale


def test_every_quantised_output_is_a_multiple_of_the_step():
    twin = Twin(IDEAL.replace(amplifier_bits=4))             # 5000 / 16 = 312.5 V
    t = np.linspace(0.0, 0.002, 201)
    tr = twin.simulate(t, voltage=[1000.0, 2100.0, 170.0])
    n = tr.amplifier_output / 312.5
    assert np.array_equal(n, np.round(n))
    assert np.array_equal(tr.voltage[-1], [937.5, 2187.5, 312.5])
    slewed = Twin(IDEAL.replace(amplifier_bits=4, amplifier_slew_rate=2e6))
    end = slewed.simulate(t, voltage=[1000.0, 2100.0, 170.0]).amplifier_output[-1]
    assert np.array_equal(end, [937.5, 2187.5, 312.5])       # at rest again: multiples


def test_the_current_limit_charges_linearly_at_i_max():
    R, imax = float(DYN.electrode_resistance[1]), 1.0e-4
    twin = Twin(DYN.replace(amplifier_current_limit=imax))
    t = np.linspace(0.0, 0.02, 401)
    tr = twin.simulate(t, voltage=U)
    v = tr.voltage[:, 1]
    limited = (U[1] - v) / R > 1.5 * imax       # inside the limited stretch (its end: a kink)
    assert tr.ok and limited[1:150].all() and not limited[-1]
    Q = tr.capacitance[:, 1] * v                                 # Q = C v
    assert np.allclose(Q[limited], imax * t[limited], rtol=1e-7, atol=0)
    assert np.allclose(tr.current[limited, 1], imax, rtol=1e-9)
    free = Twin(DYN).simulate(t[:5], voltage=U)                  # unlimited: RC ~ 0.34 ms
    assert free.voltage[-1, 1] > 3 * v[4]


def test_a_current_limit_on_an_ideal_source_is_refused():
    with pytest.raises(SceneError, match='electrode_resistance > 0'):
        Twin(IDEAL.replace(amplifier_current_limit=1e-3))
    twin = Twin(IDEAL)
    with pytest.raises(SceneError, match='electrode_resistance > 0'):
        twin.reconfigure(amplifier_current_limit=1e-3)
    assert twin.scene.amplifier_current_limit == 0.0


# -- the sensors --------------------------------------------------------------------------
def _noisy(seed: int):
    sc = IDEAL.replace(capacitance_noise=2e-13, capacitance_bias=5e-13, stroke_noise=1e-8,
                       noise_seed=seed)
    return Twin(sc).simulate(np.linspace(0.0, 0.01, 1001), voltage=U)


def test_noise_and_bias_through_the_twin_have_their_laws():
    tr = _noisy(7)
    dC = (tr.measured_capacitance - tr.capacitance).ravel()
    ds = (tr.measured_stroke - tr.stroke).ravel()
    n = dC.size
    for x, mean, sd in ((dC, 5e-13, 2e-13), (ds, 0.0, 1e-8)):
        assert abs(x.mean() - mean) < 5 * sd / math.sqrt(n)
        assert abs(x.std(ddof=1) / sd - 1) < 5 / math.sqrt(2 * (n - 1))
    again, other = _noisy(7), _noisy(8)
    assert np.array_equal(again.measured_capacitance, tr.measured_capacitance)
    assert np.array_equal(again.measured_stroke, tr.measured_stroke)
    assert not np.any(other.measured_capacitance == tr.measured_capacitance)


def test_every_key_off_measures_exactly():
    twin = Twin(IDEAL)
    tr = twin.simulate(np.linspace(0.0, 0.002, 21), voltage=U)
    assert tr.measured_capacitance is tr.capacitance and tr.measured_stroke is tr.stroke
    assert np.array_equal(tr.amplifier_output, np.broadcast_to(U, tr.stroke.shape))
    st = twin.state
    assert np.array_equal(st.measured_capacitance, st.capacitance)
    assert np.array_equal(st.amplifier_output, U) and twin.events == ()


def test_a_state_carries_its_own_measurement():
    twin = Twin(STATIC.replace(capacitance_noise=1e-13, noise_seed=3))
    s = twin.update(voltage=[0.0, 2000.0, 0.0])
    d = s.measured_capacitance - s.capacitance
    assert s.ok and np.all(np.isfinite(d)) and np.all(d != 0)
    assert np.array_equal(s.measured_stroke, s.stroke)


# -- faults -------------------------------------------------------------------------------
def test_open_gives_the_strokes_of_the_taxel_unactuated():
    twin = Twin(STATIC.replace(faults=['open:2']))
    s = twin.update(voltage=[3000.0, 3000.0, 3000.0])
    ref = Twin(STATIC).update(voltage=[3000.0, 0.0, 3000.0])
    full = Twin(STATIC).update(voltage=[3000.0, 3000.0, 3000.0])
    assert s.ok and np.allclose(s.stroke, ref.stroke, rtol=1e-6, atol=1e-10)
    assert not np.allclose(s.stroke, full.stroke, rtol=1e-3, atol=0)
    assert s.measured_capacitance[1] == 0 and np.all(s.measured_capacitance[[0, 2]] > 0)
    assert twin.events == (Event(0.0, 2, 'open'),)
    tr = Twin(IDEAL.replace(faults=['open:2'])).simulate(np.linspace(0, 0.002, 21), voltage=U)
    assert np.all(tr.voltage[:, 1] == 0) and np.all(tr.amplifier_output[1:, 1] == U[1])


@pytest.mark.parametrize('scene', [IDEAL, DYN], ids=['ideal source', 'R > 0'])
def test_a_short_at_T_drops_the_de_voltage_there(scene):
    T = 0.003
    twin = Twin(scene.replace(faults=[f'short:2@{T}']))
    t = np.linspace(0.0, 0.006, 61)
    tr = twin.simulate(t, voltage=U)
    assert tr.ok and tr.events == (Event(T, 2, 'short'),) and twin.events == tr.events
    before, after = t < T - 1e-12, t > T + 1e-12
    assert np.all(tr.voltage[before & (t > 0), 1] > (0.9 * U[1] if scene is IDEAL else 0))
    assert np.all(tr.voltage[after, 1] == 0) and np.all(tr.charge[after, 1] == 0)
    assert np.all(np.isnan(tr.measured_capacitance[after, 1]))
    assert np.all(np.isfinite(tr.measured_capacitance[:, [0, 2]]))
    assert np.all(tr.voltage[after, 2] > 0)


def test_stuck_holds_the_amplifier_output_from_its_time():
    S, T = 1.0e6, 0.001
    twin = Twin(IDEAL.replace(amplifier_slew_rate=S, faults=[f'stuck:2@{T}']))
    t = np.linspace(0.0, 0.005, 51)
    tr = twin.simulate(t, voltage=U)
    after = t >= T
    assert tr.events == (Event(T, 2, 'stuck'),)
    assert np.allclose(tr.amplifier_output[after, 1], S * T, rtol=1e-12)
    assert np.allclose(tr.amplifier_output[:, 2], np.minimum(S * t, U[2]), atol=1e-9)
    back = twin.simulate(t[1:], voltage=[0.0, 0.0, 0.0])     # a new command: still stuck
    assert np.allclose(back.amplifier_output[:, 1], S * T, rtol=1e-12)
    assert back.amplifier_output[-1, 2] == 0
    s = twin.update(voltage=[0.0, 2000.0, 0.0])              # a static solve too
    assert np.allclose(s.amplifier_output[1], S * T, rtol=1e-12)


def test_sensor_dropout_blanks_the_measured_outputs_only():
    twin = Twin(IDEAL.replace(faults=['sensor_dropout:3']))
    tr = twin.simulate(np.linspace(0.0, 0.002, 21), voltage=U)
    ref = Twin(IDEAL).simulate(np.linspace(0.0, 0.002, 21), voltage=U)
    assert np.all(np.isnan(tr.measured_capacitance[:, 2]))
    assert np.all(np.isnan(tr.measured_stroke[:, 2]))
    assert np.array_equal(tr.measured_capacitance[:, :2], tr.capacitance[:, :2])
    assert np.allclose(tr.stroke, ref.stroke, rtol=1e-9, atol=1e-15)
    assert np.isnan(twin.state.measured_capacitance[2])


def test_reconfigure_faults_live():
    twin = Twin(STATIC)
    twin.update(voltage=[3000.0, 3000.0, 3000.0])
    s = twin.reconfigure(faults=['open:2'])
    ref = Twin(STATIC).update(voltage=[3000.0, 0.0, 3000.0])
    assert s.ok and np.allclose(s.stroke, ref.stroke, rtol=1e-6, atol=1e-10)
    assert twin.events == (Event(0.0, 2, 'open'),)
    s = twin.reconfigure(faults=[])
    full = Twin(STATIC).update(voltage=[3000.0, 3000.0, 3000.0])
    assert np.allclose(s.stroke, full.stroke, rtol=1e-6, atol=1e-10)


def test_a_fault_set_live_in_time_leaves_the_motion_going_on():
    """A twin in time takes faults set live where it is: the same q, q' and time, and
    from then on the response of a twin whose scene had the faults from the start (to
    rounding: a stepper's other step sizes at rtol 1e-8)."""
    scene = DYN.replace(dynamics_rtol=1e-8)
    faults = ['short:2@0.03', 'stuck:3@0.025']
    whole = Twin(scene.replace(faults=faults))
    expected = whole.simulate(np.linspace(0, 0.05, 51)[1:], voltage=U)
    twin = Twin(scene)
    first = twin.simulate(np.linspace(0, 0.02, 21)[1:], voltage=U)
    moving = twin.state
    assert np.abs(moving.velocity).max() > 0          # set while it moves
    s = twin.reconfigure(faults=faults)
    assert s.t == moving.t and np.array_equal(s.q, moving.q)
    assert np.array_equal(s.velocity, moving.velocity)
    rest = twin.simulate(np.linspace(0, 0.03, 31)[1:], voltage=U)
    got = np.vstack([first.stroke, rest.stroke])
    assert np.abs(got - expected.stroke).max() < 1e-9 * np.abs(expected.stroke).max() + 1e-13
    assert twin.events == whole.events == (Event(0.025, 3, 'stuck'), Event(0.03, 2, 'short'))
    # A fault whose time has passed appears at once, at the twin's time.
    twin.reconfigure(faults=faults + ['open:1@0.01'])
    assert twin.events[-1] == Event(twin.state.t, 1, 'open')


# -- breakdown in time ------------------------------------------------------------------
def test_breakdown_is_an_event_where_the_field_reaches_e_b_then_v_is_zero():
    sc = IDEAL.replace(amplifier_slew_rate=1e6)
    probe = Twin(sc)
    settled = probe.update(voltage=U)
    E_end = _field(probe, settled.q[None], settled.voltage[1:2], 1)[0]
    Eb = 0.9 * E_end
    twin = Twin(sc.replace(breakdown_field=Eb))
    t = np.linspace(0.0, 0.006, 3001)
    tr = twin.simulate(t, voltage=U)
    assert tr.ok
    (ev,) = [e for e in tr.events if e.kind == 'breakdown']
    assert ev.taxel == 2 and twin.events[-1] == ev
    free = Twin(sc).simulate(t, voltage=U)             # the same response, no breakdown
    E = _field(probe, free.q, free.voltage[:, 1], 1)
    m = int(np.argmax(E >= Eb))                         # E[m - 1] < Eb <= E[m]
    assert m > 0 and E[m] >= Eb
    crossing = t[m - 1] + (Eb - E[m - 1]) / (E[m] - E[m - 1]) * (t[m] - t[m - 1])
    assert abs(crossing - ev.time) < 0.25 * (t[1] - t[0])
    before = t < ev.time
    assert np.allclose(tr.stroke[before], free.stroke[before], rtol=1e-9, atol=1e-15)
    assert np.all(tr.voltage[t > ev.time + 1e-12, 1] == 0)
    assert np.all(tr.voltage[-1, [0, 2]] == U[[0, 2]])
    later = twin.simulate(np.linspace(0.0, 0.002, 5), voltage=U)   # shorted from then on
    assert np.all(later.voltage[:, 1] == 0) and later.events == ()


def test_a_pull_in_is_an_event_too():
    sc = DYN.replace(activation_drop=0.9, de_relaxation_strength=0.0)   # s a = 1 at 4216 V
    twin = Twin(sc)
    tr = twin.simulate(np.linspace(0, 0.01, 11), voltage=[0.0, 4990.0, 0.0])
    assert not tr.ok and tr.status.name == 'PULL_IN'
    assert tr.events and tr.events[-1].kind == 'pull_in' and tr.events[-1].taxel == 2
    assert twin.events[-1] == tr.events[-1]


# -- hostile values -----------------------------------------------------------------------
@pytest.mark.parametrize('key, value, needle', [
    ('faults', ['melt:1'], 'unknown kind'),
    ('faults', ['open:0'], 'taxel 0 is not in 1..3'),
    ('faults', ['open:4'], 'taxel 4 is not in 1..3'),
    ('faults', ['short:1@-0.5'], 'must be a finite number >= 0'),
    ('amplifier_bits', 64, 'amplifier_bits'),
    ('capacitance_noise', float('nan'), 'capacitance_noise'),
    ('amplifier_current_limit', 1e-3, 'electrode_resistance > 0'),
])
def test_hostile_hardware_values_give_one_clear_error(key, value, needle, capsys, tmp_path):
    with pytest.raises(SceneError) as e:
        Twin(IDEAL.replace(**{key: value}))
    assert needle in str(e.value) and '\n' not in str(e.value)
    text = ('[' + ','.join(value) + ']' if isinstance(value, list) else
            '.nan' if value != value else str(value))
    code = main(['simulate', 'config/three_taxel.yaml', '--set', f'{key}={text}',
                 '--voltage', '0,1000,0', '--duration', '0.001', '-o', str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and needle in err and len(err.splitlines()) == 1


def test_the_cli_prints_the_events(capsys, tmp_path):
    code = main(['simulate', 'config/three_taxel.yaml', '--set',
                 'faults=[open:1,short:2@0.0005]', '--voltage', '1000,1000,1000',
                 '--duration', '0.001', '--samples', '11', '--json', '-o', str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out['ok']
    assert out['events'] == [{'time': 0.0, 'taxel': 1, 'kind': 'open'},
                             {'time': 0.0005, 'taxel': 2, 'kind': 'short'}]
    head = (tmp_path / 'simulate.csv').read_text().splitlines()[0]
    assert 'amplifier1' in head and 'measured_capacitance3' in head


# -- advance (the node's step) -------------------------------------------------------------
def test_advance_through_the_amplifier_follows_the_ramp_and_simulate():
    S = 1.0e6
    sc = IDEAL.replace(amplifier_slew_rate=S, faults=['short:3@0.0025'])
    twin, whole = Twin(sc), Twin(sc)
    ticks = np.arange(1, 6) * 1e-3
    states = [twin.advance(1e-3, voltage=U) for _ in ticks]
    tr = whole.simulate(ticks, voltage=U)
    assert all(s.ok for s in states) and twin.events == whole.events == (
        Event(0.0025, 3, 'short'),)
    got = np.array([s.amplifier_output for s in states])
    assert np.allclose(got, np.minimum(S * ticks[:, None], U), atol=1e-9, rtol=0)
    assert np.allclose(got, tr.amplifier_output, atol=1e-9, rtol=0)
    strokes = np.array([s.stroke for s in states])
    assert np.allclose(strokes, tr.stroke, rtol=0, atol=20 * tr.rtol * np.max(np.abs(tr.stroke)))
    assert [s.voltage[2] for s in states][2:] == [0.0, 0.0, 0.0]


def test_noise_leaves_the_exact_response_of_advance_as_it_was():
    noisy = Twin(DYN.replace(capacitance_noise=1e-13, stroke_noise=1e-8, noise_seed=5))
    clean = Twin(DYN)
    for _ in range(4):
        a = noisy.advance(1e-3, voltage=U)
        b = clean.advance(1e-3, voltage=U)
        assert np.array_equal(a.stroke, b.stroke) and np.array_equal(a.q, b.q)
        d = a.measured_stroke - a.stroke
        assert np.all(d != 0) and np.all(np.abs(d) < 6e-8)
        assert np.array_equal(b.measured_stroke, b.stroke)


def test_the_work_along_a_ramp_into_an_ideal_source_keeps_the_energy_balance():
    # the ramp starts at 0 V: no jump, all the source's work is along the ramp
    t = np.linspace(0.0, 0.01, 101)
    tr = Twin(IDEAL.replace(amplifier_slew_rate=1e6)).simulate(t, voltage=U, rtol=1e-6)
    step = Twin(IDEAL).simulate(t, voltage=U, rtol=1e-6)
    assert tr.ok and abs(tr.work[-1]) > 0.5 * abs(step.work[-1])
    assert np.max(np.abs(tr.energy_residual)) < 0.01 * np.max(np.abs(tr.work))


def test_the_amplifier_keys_change_live():
    twin = Twin(IDEAL.replace(amplifier_slew_rate=1e6))
    twin.simulate([0.004], voltage=U)
    twin.reconfigure(amplifier_slew_rate=2e6, amplifier_delay=1e-3)
    t = np.linspace(0.0, 0.004, 41)
    tr = twin.simulate(t, voltage=[0.0, 0.0, 0.0])           # down at the new rate, later
    want = np.clip(U - 2e6 * (t[:, None] - 1e-3).clip(0), 0, None)
    assert np.allclose(tr.amplifier_output, want, atol=1e-9, rtol=0)


@pytest.mark.parametrize('level', ['quasi_static', 'auto'])
def test_the_hardware_at_the_quasi_static_level(level):
    sc = DYN.replace(dynamics=level, amplifier_slew_rate=1e6, amplifier_current_limit=1e-4,
                     faults=['short:3@0.005'])
    t = np.linspace(0.0, 0.01, 21)
    tr = Twin(sc).simulate(t, voltage=U)
    assert tr.ok and tr.events == (Event(0.005, 3, 'short'),)
    limited = (U[1] - tr.voltage[:, 1]) / 1e6 > 1.5e-4
    assert limited[1:5].all()
    assert np.allclose(tr.charge[limited, 1], 1e-4 * t[limited], rtol=1e-7)
    assert np.all(tr.voltage[t > 0.005, 2] == 0)
