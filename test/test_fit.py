"""Calibration (dea_twin/calibration, ``dea-twin fit``).

Oracles: data made by the twin at *other* parameter values than the fit starts from,
with seeded Gaussian noise, written to CSV and read back; central differences of the
full residuals (re-solving every row) for the implicit-function Jacobian; the scatter
of the estimates over repeated noise draws for the standard errors; exact scale
invariance (no gravity: only stiffness ratios shape the equilibrium) for the verdict.
"""

import json
import os

import numpy as np
import pytest

import dea_twin
from dea_twin.calibration import CalibrationError, DataError, FitData, fit, read_csv
from dea_twin.calibration.data import MAX_ROWS, write_csv
from dea_twin.calibration.fit import Problem
from dea_twin.calibration.parameters import parse_free, start

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(ROOT, 'config', 'three_taxel.yaml')
SIGMA = {'stroke': 1e-7, 'capacitance': 1e-14}
TRUTH = dict(de_stiffness=[15000.0, 21000.0, 18000.0], bias_stiffness=2e4)


def sweep(scene, rng=None, levels=12) -> FitData:
    """Each taxel alone at ``levels`` voltages up to 4 kV: strokes and capacitances of the
    twin at ``scene``, plus noise of SIGMA when rng is given."""
    twin = dea_twin.Twin(scene)
    V = np.array([np.eye(3)[i] * v for v in np.linspace(0, 4000, levels) for i in range(3)])
    states = [twin.update(voltage=c) for c in V]
    out = {'stroke': np.array([s.stroke for s in states]),
           'capacitance': np.array([s.capacitance for s in states])}
    if rng is not None:
        out = {k: y + SIGMA[k] * rng.standard_normal(y.shape) for k, y in out.items()}
    return FitData('voltage', V, out)


@pytest.fixture(scope='module')
def base():
    return dea_twin.load_scene(SCENE, bias_stiffness=2e4)


def test_the_implicit_jacobian_matches_differences_of_re_solved_rows(base):
    data = sweep(dea_twin.load_scene(SCENE, **TRUTH))
    free = parse_free('de_stiffness:per_taxel,silicone_stiffness,full_activation_voltage', base)
    problem = Problem(base, data, free, SIGMA)
    x0 = start(free, base) + np.array([0.05, -0.03, 0.02, 0.04, 0.03])   # off the truth (log space)
    J = problem.jacobian(x0)
    Jd = np.empty_like(J)
    for j in range(len(x0)):
        h = 1e-5 * max(1.0, abs(x0[j]))
        xp, xm = x0.copy(), x0.copy()
        xp[j] += h
        xm[j] -= h
        Jd[:, j] = (problem.residuals(problem.predict(xp)[0])
                    - problem.residuals(problem.predict(xm)[0])) / (2 * h)
    assert np.max(np.abs(J - Jd)) <= 1e-4 * np.max(np.abs(Jd))


def test_a_fit_recovers_the_device_within_three_standard_errors(base, tmp_path):
    truth = dea_twin.load_scene(SCENE, **TRUTH)
    path = tmp_path / 'sweep.csv'
    write_csv(path, sweep(truth, np.random.default_rng(7)))
    data = read_csv(path)
    r = fit(base, data, 'de_stiffness:per_taxel,silicone_stiffness', SIGMA)
    assert r.identifiable, r.warnings
    want = {'de_stiffness_1': 15000.0, 'de_stiffness_2': 21000.0, 'de_stiffness_3': 18000.0,
            'silicone_stiffness': 19600.0}
    for name, value in want.items():
        assert abs(r.estimates[name] - value) <= 3 * r.std_errors[name], (name, r.estimates)
        assert r.std_errors[name] < 0.01 * value
    assert 0.6 < r.chi2_reduced < 1.5
    assert r.scene.de_stiffness[1] == pytest.approx(r.estimates['de_stiffness_2'])


def test_standard_errors_match_the_scatter_over_noise_draws(base):
    truth = dea_twin.load_scene(SCENE, de_stiffness=17000.0, bias_stiffness=2e4)
    clean = sweep(truth, levels=6)
    rng = np.random.default_rng(11)
    estimates, errors = [], []
    for _ in range(12):
        noisy = FitData('voltage', clean.commands,
                        {k: y + SIGMA[k] * rng.standard_normal(y.shape)
                         for k, y in clean.outputs.items()})
        r = fit(base, noisy, 'de_stiffness,silicone_stiffness', SIGMA)
        estimates.append([r.estimates['de_stiffness'], r.estimates['silicone_stiffness']])
        errors.append([r.std_errors['de_stiffness'], r.std_errors['silicone_stiffness']])
    scatter = np.std(estimates, axis=0, ddof=1)
    ratio = scatter / np.mean(errors, axis=0)
    assert np.all((0.5 < ratio) & (ratio < 1.8)), ratio     # 12 draws: ~21 % on a std


def test_scale_invariance_is_flagged_not_printed_as_a_result():
    flat = dea_twin.load_scene(SCENE, bias_stiffness=2e4, gravity=0.0)
    data = sweep(flat, np.random.default_rng(3), levels=6)
    start_scene = flat.replace(de_stiffness=25000.0, bias_stiffness=3e4)
    r = fit(start_scene, data, 'de_stiffness,silicone_stiffness,bias_stiffness', SIGMA)
    assert not r.identifiable
    assert any('only the ratio of de_stiffness, silicone_stiffness and bias_stiffness'
               in w for w in r.warnings), r.warnings
    # with the bias stiffness known, the other two are fixed by the same data
    r = fit(flat.replace(de_stiffness=25000.0), data, 'de_stiffness,silicone_stiffness', SIGMA)
    assert r.identifiable and abs(r.estimates['de_stiffness'] / 19600 - 1) < 0.01


def test_a_step_response_fit_recovers_the_damping():
    scene = dea_twin.load_scene(os.path.join(ROOT, 'config', 'three_taxel_dynamic.yaml'))
    truth = scene.replace(mass_damping=60.0, de_damping=0.25)
    t = np.linspace(0.0, 0.03, 300)
    cmd = np.where(t[:, None] >= 0.002, [4000.0, 0.0, 0.0], 0.0)
    # the data's own simulation: a row's command acts after its time (the row at the step
    # is measured before it), outputs at the row times
    ts = t[t >= 0.002][0]
    twin = dea_twin.Twin(truth)
    first = twin.simulate(t[t <= ts], voltage=[0.0, 0.0, 0.0], rtol=1e-7)
    rest = twin.simulate(t[t > ts] - ts, voltage=[4000.0, 0.0, 0.0], rtol=1e-7)
    stroke = np.vstack([first.stroke, rest.stroke])
    rng = np.random.default_rng(5)
    data = FitData('voltage', cmd, {'stroke': stroke + 2e-8 * rng.standard_normal(stroke.shape)},
                   t=t)
    r = fit(scene, data, 'mass_damping,de_damping', {'stroke': 2e-8})
    assert r.identifiable, r.warnings
    for name, value in (('mass_damping', 60.0), ('de_damping', 0.25)):
        assert abs(r.estimates[name] - value) <= 3 * r.std_errors[name] + 1e-3 * value, r.estimates


class Ran:
    """What a `dea-twin fit` call gave: exit status, stdout, stderr."""

    def __init__(self, returncode: int, stdout: str, stderr: str):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def _cli(tmp_path, *args, data=None, capsys=None) -> Ran:
    """`dea-twin fit SCENE DATA ARGS` in this process (the CLI's own main: its exit status
    and its one-line errors, without a second interpreter's start-up per case)."""
    from dea_twin.cli import main
    capsys.readouterr()
    code = main(['fit', SCENE, str(data or tmp_path / 'data.csv'), *args])
    out = capsys.readouterr()
    return Ran(code, out.out, out.err)


def test_the_cli_writes_a_scene_that_loads_and_a_report(tmp_path, capsys):
    write_csv(tmp_path / 'data.csv',
              sweep(dea_twin.load_scene(SCENE, **TRUTH), np.random.default_rng(2), levels=6))
    out = _cli(tmp_path, '--set', 'bias_stiffness=2e4', '--free', 'de_stiffness:per_taxel',
               '--sigma', 'stroke=1e-7,capacitance=1e-14', '-o', str(tmp_path / 'fitted.yaml'),
               '--report', str(tmp_path / 'report.json'), '--plot', str(tmp_path / 'fit.png'),
               capsys=capsys)
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / 'report.json').read_text())
    assert report['names'] == ['de_stiffness_1', 'de_stiffness_2', 'de_stiffness_3']
    assert set(report) >= {'estimates', 'std_errors', 'correlation', 'chi2_reduced',
                           'identifiable', 'warnings'}
    fitted = dea_twin.load_scene(tmp_path / 'fitted.yaml')
    assert fitted.bias_stiffness[0] == 2e4
    np.testing.assert_allclose(fitted.de_stiffness,
                               [report['estimates'][f'de_stiffness_{i}'] for i in (1, 2, 3)],
                               rtol=1e-15)
    assert abs(fitted.de_stiffness[1] - 21000) < 3 * report['std_errors']['de_stiffness_2']
    assert (tmp_path / 'fit.png').read_bytes()[:4] == b'\x89PNG'


HOSTILE = {
    'missing command': ('stroke_1,stroke_2,stroke_3\n1,2,3\n', 'voltage_i or activation_i'),
    'NaN row': ('voltage_1,voltage_2,voltage_3,stroke_1,stroke_2,stroke_3\n0,0,0,nan,0,0\n',
                'not a finite number'),
    'wrong taxels': ('voltage_1,voltage_2,stroke_1,stroke_2\n0,0,0,0\n', 'has 2 taxels'),
    'text cell': ('voltage_1,voltage_2,voltage_3,stroke_1,stroke_2,stroke_3\n0,0,x,0,0,0\n',
                  "'x' is not a number"),
    'ragged row': ('voltage_1,voltage_2,voltage_3,stroke_1,stroke_2,stroke_3\n0,0,0\n',
                   'has 3 cells'),
    'unknown column': ('voltage_1,voltage_2,voltage_3,strokes_1\n0,0,0,0\n', 'unknown column'),
    'no rows': ('voltage_1,voltage_2,voltage_3,stroke_1,stroke_2,stroke_3\n', 'no rows'),
    'empty': ('', 'is empty'),
    'not utf-8': (b'voltage_1\xff\n', 'not UTF-8'),
    'gap in taxels': ('voltage_1,voltage_2,voltage_3,stroke_1,stroke_3\n0,0,0,0,0\n',
                      'taxels [1, 3]'),
}


@pytest.mark.parametrize('case', sorted(HOSTILE))
def test_hostile_data_gives_one_line_and_exit_2(tmp_path, case, capsys):
    text, needle = HOSTILE[case]
    path = tmp_path / 'data.csv'
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    out = _cli(tmp_path, '--free', 'de_stiffness', '--sigma', 'stroke=1e-7', '-o',
               str(tmp_path / 'f.yaml'), '--report', str(tmp_path / 'r.json'), capsys=capsys)
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and needle in out.stderr, out.stderr
    assert not (tmp_path / 'f.yaml').exists() and not (tmp_path / 'r.json').exists()


@pytest.mark.parametrize('free, sigma, needle', [
    ('no_such_key', 'stroke=1e-7', 'unknown scene key'),
    ('taxels', 'stroke=1e-7', 'not a number a fit can move'),
    ('dynamics', 'stroke=1e-7', 'not a number a fit can move'),
    ('gravity:per_taxel', 'stroke=1e-7', 'not one per taxel'),
    ('de_stiffness', 'stroke=-1', 'finite number > 0'),
    ('de_stiffness', 'stroke=nan', 'finite number > 0'),
    ('de_stiffness', 'strokes=1e-7', 'not an output'),
    ('de_stiffness', 'stroke', 'expected OUT=S'),
    ('de_stiffness', 'stroke=1e-7,capacitance=1e-14', 'has no capacitance columns'),
])
def test_hostile_options_give_one_line_and_exit_2(tmp_path, free, sigma, needle, capsys):
    write_csv(tmp_path / 'data.csv', FitData('voltage', np.zeros((4, 3)),
                                             {'stroke': np.zeros((4, 3))}))
    out = _cli(tmp_path, '--free', free, '--sigma', sigma, '-o', str(tmp_path / 'f.yaml'),
               '--report', str(tmp_path / 'r.json'), capsys=capsys)
    assert out.returncode == 2 and needle in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_too_many_rows_and_a_fifo_are_refused_at_once(tmp_path):
    big = tmp_path / 'big.csv'
    with open(big, 'w') as f:
        f.write('voltage_1,voltage_2,voltage_3,stroke_1,stroke_2,stroke_3\n')
        f.write('0,0,0,0,0,0\n' * (MAX_ROWS + 1))
    with pytest.raises(DataError, match=f'more than {MAX_ROWS} rows'):
        read_csv(big)
    fifo = tmp_path / 'fifo.csv'
    os.mkfifo(fifo)
    with pytest.raises(DataError, match='not a regular file'):
        read_csv(fifo)
    with pytest.raises(CalibrationError, match='more measurements than parameters'):
        fit(dea_twin.load_scene(SCENE), FitData('voltage', np.zeros((1, 3)),
                                                {'stroke': np.zeros((1, 3))}),
            'de_stiffness:per_taxel,silicone_stiffness', {'stroke': 1e-7})
