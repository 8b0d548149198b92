"""Calibration speed and accuracy (issue 23): the README's worked example, timed.

Two fits of ``dea-twin fit``'s engine (dea_twin/calibration) on data the twin makes at
a "device" scene unlike the start scene, with seeded Gaussian noise:

- static: 4 free parameters (k_DE per taxel, one k_S; bias stiffness known) over a
  48-row voltage sweep of strokes and capacitances (each taxel alone, 16 levels to 4 kV);
- in time: 2 free parameters (mass_damping, de_damping) of a 300-sample 4 kV step
  response of config/three_taxel_dynamic.yaml, strokes only.

Each fit runs REPEATS times (medians; the compiled kernels loaded before the first), and
the record keeps the estimates, standard errors and truths of the first.

    python -m dea_twin.bench.fit                  # one JSON line
    python -m dea_twin.bench.fit --csv sweep.csv  # the static example's data, as a CSV
"""

from __future__ import annotations

import json
import os
import statistics
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
STATIC_SCENE = os.path.join(ROOT, 'config', 'three_taxel.yaml')
DYNAMIC_SCENE = os.path.join(ROOT, 'config', 'three_taxel_dynamic.yaml')
SIGMA = {'stroke': 1e-7, 'capacitance': 1e-14}      # 0.1 um laser, 10 fF
STEP_SIGMA = {'stroke': 2e-8}
DEVICE = dict(de_stiffness=[15000.0, 21000.0, 18000.0], silicone_stiffness=17500.0,
              bias_stiffness=2e4)
STEP_DEVICE = dict(mass_damping=60.0, de_damping=0.25)
TARGETS_S = {'static': 2.0, 'step': 10.0}           # issue 23
REPEATS = 3


def static_data(seed: int = 7):
    """(start scene, FitData, truth {name: value}) of the static example."""
    import dea_twin
    from ..calibration import FitData
    device = dea_twin.load_scene(STATIC_SCENE, **DEVICE)
    twin = dea_twin.Twin(device)
    V = np.array([np.eye(3)[i] * v for v in np.linspace(0, 4000, 16) for i in range(3)])
    states = [twin.update(voltage=c) for c in V]
    rng = np.random.default_rng(seed)
    out = {'stroke': np.array([s.stroke for s in states]),
           'capacitance': np.array([s.capacitance for s in states])}
    out = {k: y + SIGMA[k] * rng.standard_normal(y.shape) for k, y in out.items()}
    truth = {f'de_stiffness_{i + 1}': v for i, v in enumerate(DEVICE['de_stiffness'])}
    truth['silicone_stiffness'] = DEVICE['silicone_stiffness']
    return dea_twin.load_scene(STATIC_SCENE, bias_stiffness=2e4), FitData('voltage', V, out), truth


def step_data(seed: int = 1):
    """(start scene, FitData, truth) of the step-response example: the command of a row
    acts after the row's time, as in a data file."""
    import dea_twin
    from ..calibration import FitData
    scene = dea_twin.load_scene(DYNAMIC_SCENE)
    t = np.linspace(0.0, 0.03, 300)
    ts = t[t >= 0.002][0]
    twin = dea_twin.Twin(scene.replace(**STEP_DEVICE))
    first = twin.simulate(t[t <= ts], voltage=[0.0, 0.0, 0.0], rtol=1e-7)
    rest = twin.simulate(t[t > ts] - ts, voltage=[4000.0, 0.0, 0.0], rtol=1e-7)
    stroke = np.vstack([first.stroke, rest.stroke])
    rng = np.random.default_rng(seed)
    cmd = np.where(t[:, None] >= ts, [4000.0, 0.0, 0.0], 0.0)
    data = FitData('voltage', cmd, {'stroke': stroke + STEP_SIGMA['stroke']
                                    * rng.standard_normal(stroke.shape)}, t=t)
    return scene, data, dict(STEP_DEVICE)


def _timed(scene, data, free: str, sigma: dict, truth: dict, repeats: int = REPEATS) -> dict:
    from ..calibration import fit
    times, first = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = fit(scene, data, free, sigma)
        times.append(time.perf_counter() - t0)
        first = first or r
    return {'free': free, 'rows': data.rows, 'median_s': statistics.median(times),
            'times_s': times, 'nfev': first.nfev, 'njev': first.njev,
            'chi2_reduced': first.chi2_reduced, 'identifiable': first.identifiable,
            'estimates': first.estimates, 'std_errors': first.std_errors, 'truth': truth,
            'within_3_se': all(abs(first.estimates[k] - v) <= 3 * first.std_errors[k]
                               for k, v in truth.items())}


def measure(quick: bool = False) -> dict:
    from ..model import warmup
    warmup.warm()
    repeats = 1 if quick else REPEATS
    scene, data, truth = static_data()
    static = _timed(scene, data, 'de_stiffness:per_taxel,silicone_stiffness', SIGMA, truth,
                    repeats)
    scene, data, truth = step_data()
    step = _timed(scene, data, 'mass_damping,de_damping', STEP_SIGMA, truth, repeats)
    return {'static': static, 'step': step, 'repeats': repeats}


def targets(rec: dict) -> list[dict]:
    out = []
    for key, what in (('static', '4-parameter static fit over 48 rows'),
                      ('step', '2-parameter fit of a 300-sample step response')):
        r = rec[key]
        out.append({'target': f'{what} <= {TARGETS_S[key]:g} s (estimates within 3 standard '
                              'errors of the truth)',
                    'measured': f"{r['median_s']:.2f} s ({r['nfev']} evaluations, "
                                f"{r['njev']} Jacobians; within 3 se: {r['within_3_se']})",
                    'met': bool(r['median_s'] <= TARGETS_S[key] and r['within_3_se'])})
    return out


def markdown(rec: dict) -> str:
    s = ['## Calibration (issue 23; dea_twin/bench/fit.py)\n',
         'The worked example of README.md, "Calibrate the twin to your array": data made by '
         'the twin at a device scene, seeded noise (strokes 0.1 um, capacitance 10 fF; the '
         'step response 20 nm), fitted from the nominal values. Median of '
         f"{rec['repeats']} fits.\n",
         '| fit | rows | free | wall [s] | evaluations / Jacobians | chi2_reduced | '
         'identifiable |', '|---|---:|---|---:|---:|---:|---|']
    for key in ('static', 'step'):
        r = rec[key]
        s.append(f"| {key} | {r['rows']} | {r['free']} | {r['median_s']:.2f} | "
                 f"{r['nfev']} / {r['njev']} | {r['chi2_reduced']:.3f} | {r['identifiable']} |")
    s.append('\n| fit | parameter | truth | estimate | standard error | (estimate - truth) / se |')
    s.append('|---|---|---:|---:|---:|---:|')
    for key in ('static', 'step'):
        r = rec[key]
        for name, v in r['truth'].items():
            e, se = r['estimates'][name], r['std_errors'][name]
            s.append(f'| {key} | {name} | {v:.6g} | {e:.6g} | {se:.3g} | {(e - v) / se:+.2f} |')
    return '\n'.join(s) + '\n'


def main(argv: list[str] | None = None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog='python -m dea_twin.bench.fit', description=__doc__.splitlines()[0])
    p.add_argument('--csv', metavar='PATH', help="write the static example's data and stop")
    args = p.parse_args(argv)
    if args.csv:
        from ..calibration.data import write_csv
        write_csv(args.csv, static_data()[1])
        return 0
    print(json.dumps(measure(), default=float))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
