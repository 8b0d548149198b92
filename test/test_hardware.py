"""The hardware around the array (MODEL.md 12): amplifier, sensors, faults (model layer).

Oracles: closed forms (a delayed step through a rate limiter is a shifted ramp; a
quantised set-point is the nearest multiple of the step), the laws of the noise
(sample mean and standard deviation within five standard errors over >= 1000 samples;
the Gauss-Markov drift's correlation at lag tau is 1/e, estimated over 4000 independent
channels), and the fault grammar of MODEL.md 12.
"""

import math

import numpy as np
import pytest

from dea_twin.model.amplifier import Amplifier, AmplifierSpec
from dea_twin.model.errors import CommandError, SceneError
from dea_twin.model.faults import Fault, masks, onsets, parse_faults
from dea_twin.model.sensors import Sensors, SensorSpec


def _sample(amp: Amplifier, t: np.ndarray) -> np.ndarray:
    """The output at times t (inside the pieces up to t[-1]) without moving the amplifier."""
    pieces = amp.pieces(float(t[-1]))
    out = np.empty((len(t), amp.n))
    for k, tk in enumerate(t):
        p = next((p for p in pieces if p.t0 <= tk <= p.t1), None)
        out[k] = amp.output if p is None else p.at(tk)
    return out


# -- amplifier ---------------------------------------------------------------------------
def test_a_delayed_step_through_the_slew_limit_is_a_shifted_ramp():
    spec = AmplifierSpec(delay=0.002, slew_rate=2.0e6, max_voltage=5000.0)
    amp = Amplifier(spec, 2)
    amp.advance(0.001)
    amp.command(np.array([3000.0, -1000.0]))          # at t = 1 ms, arrives at 3 ms
    t = np.linspace(0.001, 0.006, 501)
    u = _sample(amp, t)
    ramp = np.clip(2.0e6 * (t - 0.003), 0.0, None)
    assert np.allclose(u[:, 0], np.minimum(ramp, 3000.0), atol=1e-9, rtol=0)
    assert np.allclose(u[:, 1], -np.minimum(ramp, 1000.0), atol=1e-9, rtol=0)
    pieces = amp.advance(0.006)
    # split where the form changes: the arrival, taxel 2 reaching -1 kV, taxel 1 reaching 3 kV
    assert [p.t0 for p in pieces] == pytest.approx([0.001, 0.003, 0.0035, 0.0045])
    assert np.array_equal(amp.output, [3000.0, -1000.0])


def test_pieces_to_infinity_end_with_the_output_held_for_ever():
    """advance's walk asks for the output up to the next change with no end in sight
    (t1 = inf): the ramp and arrival pieces as before, then one held piece to inf, with
    no NaN from 0 * inf and the amplifier itself unchanged."""
    spec = AmplifierSpec(delay=0.002, slew_rate=2.0e6, max_voltage=5000.0)
    amp = Amplifier(spec, 2)
    amp.command(np.array([3000.0, -1000.0]))
    before = amp.output.copy()
    with np.errstate(all='raise'):
        pieces = amp.pieces(math.inf)
    assert [p.t0 for p in pieces] == pytest.approx([0.0, 0.002, 0.0025, 0.0035])
    last = pieces[-1]
    assert last.t1 == math.inf and np.array_equal(last.rate, [0.0, 0.0])
    assert np.array_equal(last.u0, [3000.0, -1000.0])
    assert amp.t == 0.0 and np.array_equal(amp.output, before)
    settled = Amplifier(spec, 2, output=np.array([5.0, 7.0]))
    (held,) = settled.pieces(math.inf)
    assert held.t0 == 0.0 and held.t1 == math.inf and np.array_equal(held.u0, [5.0, 7.0])


def test_the_set_point_is_quantised_and_every_output_at_rest_is_a_multiple():
    spec = AmplifierSpec(bits=4, max_voltage=5000.0)                 # 312.5 V steps
    amp = Amplifier(spec, 3)
    for k, u in enumerate(([1000.0, 1100.0, 4999.0], [10.0, 160.0, -170.0])):
        amp.command(np.array(u))
        amp.advance(0.001 * (k + 1))
        got = amp.output
        assert np.array_equal(got, 312.5 * np.round(np.array(u) / 312.5))
        assert np.all(np.abs(got / spec.step - np.round(got / spec.step)) == 0)


def test_a_stuck_output_keeps_its_value_mid_ramp():
    amp = Amplifier(AmplifierSpec(slew_rate=1e6), 2)
    amp.command(np.array([1000.0, 1000.0]))
    amp.advance(4e-4)
    amp.stick(np.array([True, False]))
    amp.command(np.array([0.0, 0.0]))
    amp.advance(0.01)
    assert amp.output[0] == pytest.approx(400.0, abs=1e-9) and amp.output[1] == 0.0


def test_commands_follow_each_other_inside_the_delay():
    amp = Amplifier(AmplifierSpec(delay=0.01), 1)
    for k, u in enumerate((100.0, 200.0, 300.0)):
        amp.advance(0.001 * k)
        amp.command(np.array([u]))
    t = np.array([0.0095, 0.0105, 0.0115, 0.0125])
    assert np.array_equal(_sample(amp, t)[:, 0], [0.0, 100.0, 200.0, 300.0])


def test_the_amplifier_refuses_time_running_back():
    amp = Amplifier(AmplifierSpec(), 1)
    amp.advance(1.0)
    with pytest.raises(CommandError, match='before now'):
        amp.command(np.array([1.0]), t=0.5)
    with pytest.raises(CommandError, match='not before'):
        amp.advance(0.5)


# -- faults ------------------------------------------------------------------------------
def test_faults_parse_in_time_order_and_act_from_their_time():
    faults = parse_faults(['short:1@0.5', 'open:2', ' stuck : 3 @ 0.1 ', 'sensor_dropout:1'], 3)
    assert [str(f) for f in faults] == ['sensor_dropout:1', 'open:2', 'stuck:3@0.1', 'short:1@0.5']
    assert faults[0] == Fault(None, 1, 'sensor_dropout')
    m = masks(faults, 3, None)                     # a static solve: those without @
    assert m.open.tolist() == [False, True, False] and not m.short.any() and not m.stuck.any()
    m = masks(faults, 3, 0.5)
    assert m.short.tolist() == [True, False, False] and m.stuck.tolist() == [False, False, True]
    assert m.unpowered.tolist() == [True, True, False]
    assert [str(f) for f in onsets(faults, 0.1, 1.0)] == ['short:1@0.5']
    assert parse_faults([], 3) == ()


@pytest.mark.parametrize('value, needle', [
    (['melt:1'], "unknown kind 'melt'"),
    (['open:0'], 'taxel 0 is not in 1..3'),
    (['open:4'], 'taxel 4 is not in 1..3'),
    (['short:1@-0.5'], 'must be a finite number >= 0'),
    (['short:1@nan'], 'must be a finite number >= 0'),
    (['short:1@inf'], 'must be a finite number >= 0'),
    (['short:1@soon'], 'is not a number'),
    (['open'], 'is not KIND:TAXEL'),
    ([3], 'must be text'),
    (['open:1', 'open:1@2'], 'named twice'),
    ({'open': 1}, 'must be a list'),
])
def test_hostile_faults_give_one_clear_error(value, needle):
    with pytest.raises(SceneError) as e:
        parse_faults(value, 3)
    assert needle in str(e.value) and '\n' not in str(e.value)


# -- sensors -----------------------------------------------------------------------------
def _exact(T, n):
    t = np.arange(T) * 1e-3
    C = 1e-10 * (1 + 0.1 * np.sin(t[:, None] * 50 + np.arange(n)))
    s = 1e-5 * np.cos(t[:, None] * 30 + np.arange(n))
    return t, C, s


def test_white_noise_and_bias_have_their_mean_and_spread():
    spec = SensorSpec(capacitance_noise=2e-14, capacitance_bias=5e-13, stroke_noise=3e-8, seed=11)
    t, C, s = _exact(2000, 3)
    m = Sensors(spec, 3).measure(t, C, s)
    for err, mean, sd in ((m.capacitance - C, 5e-13, 2e-14), (m.stroke - s, 0.0, 3e-8)):
        n = err.size
        assert abs(err.mean() - mean) < 5 * sd / math.sqrt(n)
        assert abs(err.std(ddof=1) - sd) < 5 * sd / math.sqrt(2 * n)


def test_the_drift_is_gauss_markov_with_correlation_one_over_e_at_its_time_constant():
    tau, sd, n = 0.2, 4e-14, 4000
    sensors = Sensors(SensorSpec(capacitance_drift=sd, capacitance_drift_time=tau, seed=3), n)
    t = np.array([0.0, tau / 2, tau])
    zero = np.zeros((3, n))
    x = sensors.measure(t, zero, zero).capacitance
    for k in range(3):                     # stationary: the same spread at every sample
        assert abs(x[k].std() - sd) < 5 * sd / math.sqrt(2 * n)
    rho = np.corrcoef(x[0], x[2])[0, 1]
    assert abs(rho - math.exp(-1)) < 5 * (1 - math.exp(-2)) / math.sqrt(n)
    rho_half = np.corrcoef(x[0], x[1])[0, 1]
    assert abs(rho_half - math.exp(-0.5)) < 5 * (1 - math.exp(-1)) / math.sqrt(n)


def test_one_seed_one_stream_and_chained_calls_equal_one_call():
    spec = SensorSpec(capacitance_noise=1e-14, capacitance_drift=1e-14, capacitance_drift_time=0.05,
                      stroke_noise=1e-8, seed=7)
    t, C, s = _exact(300, 3)
    one = Sensors(spec, 3).measure(t, C, s)
    chained = Sensors(spec, 3)
    parts = [chained.measure(t[a:a + 37], C[a:a + 37], s[a:a + 37]) for a in range(0, 300, 37)]
    assert np.array_equal(one.capacitance, np.vstack([p.capacitance for p in parts]))
    assert np.array_equal(one.stroke, np.vstack([p.stroke for p in parts]))
    other = Sensors(SensorSpec(**{**spec.__dict__, 'seed': 8}), 3).measure(t, C, s)
    assert not np.any(other.capacitance == one.capacitance)
    # the stroke noise off: the capacitance's numbers stay the same
    quiet = Sensors(SensorSpec(**{**spec.__dict__, 'stroke_noise': 0.0}), 3).measure(t, C, s)
    assert np.array_equal(quiet.capacitance, one.capacitance) and np.array_equal(quiet.stroke, s)


def test_faults_read_as_a_rig_reads_them():
    faults = parse_faults(['open:1', 'short:2', 'sensor_dropout:3'], 4)
    t, C, s = _exact(10, 4)
    m = Sensors(SensorSpec(stroke_noise=1e-9), 4).measure(t, C, s, masks(faults, 4, None))
    assert np.all(m.capacitance[:, 0] == 0) and np.all(np.isnan(m.capacitance[:, 1]))
    assert np.all(np.isnan(m.capacitance[:, 2])) and np.all(np.isnan(m.stroke[:, 2]))
    assert np.all(np.isfinite(m.stroke[:, [0, 1, 3]])) and np.array_equal(m.capacitance[:, 3], C[:, 3])


def test_samples_out_of_order_are_refused():
    sensors = Sensors(SensorSpec(), 1)
    sensors.measure(np.array([1.0]), np.zeros((1, 1)), np.zeros((1, 1)))
    with pytest.raises(CommandError, match='time order'):
        sensors.measure(np.array([0.5]), np.zeros((1, 1)), np.zeros((1, 1)))
