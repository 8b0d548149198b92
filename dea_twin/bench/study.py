"""Study throughput: scenes per second of ``dea-twin study`` against the serial loop.

    python -m dea_twin.bench.study [--quick] [--json]

The study is a fabrication-tolerance Monte Carlo on ``bench.core.scene_for(N)``: every
taxel's k_DE normal (5 % std) and l_DE0 normal (2 % std), one command (the middle
taxel fully activated). Rows, each in scenes/s (scene = reference + command):

* ``serial loop``: what one writes without the study runner, one process, a cold
  ``Twin(scene)`` and an ``update`` per scene;
* ``chunks, cold starts``: the runner's chunks as a study runs them by default (a cold
  start per scene) without Dask (``--workers 0``), Parquet included;
* ``chunks, warm starts``: the same with ``warm_start: true`` (each scene followed from
  its neighbour, ``Twin.reconfigure``);
* ``1 worker``, ``2 workers``: the default chunks on a LocalCluster (processes, 1 thread
  each, on 127.0.0.1) that is already up and warm; its start-up is reported on its own.

and, from the command line's entry point (``run_study`` with workers=2: a fresh
LocalCluster, started while the client solves the first chunks, start-up and close
included), issue 17's targets:

* a 20 000-scene N = 3 Monte Carlo study against the plain loop over the same scenes
  (the loop's time extrapolated from its rate on LOOP_SCENES scenes: a loop has no
  start-up), target <= 0.6x;
* a 1e5-scene one, and from the two runs the time of 1e6 scenes (the 1e5 run plus
  9e5 scenes at the marginal cost between the two runs), target <= 120 s;
* the per-scene cost of the runner's chunks against the loop's, target <= 1.3x.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from typing import Any

STUDY = """\
scene: {scene}
set: {{taxels: {n}, prestretch: {prestretch!r}, gravity: {gravity!r}}}
samples: {samples}
seed: 1
variables:
  de_stiffness: {{distribution: normal, mean: 19600.0, std: 980.0, per_taxel: true}}
  de_length: {{distribution: normal, mean: 0.01, std: 0.0002, per_taxel: true}}
commands:
  - activation: {command}
warm_start: {warm}
outputs: [stroke, G, theta, capacitance, ok, physical, iterations, residual]
"""
SCENE = os.path.join(os.path.dirname(__file__), '..', '..', 'config', 'three_taxel.yaml')
BIG = 100_000
TARGET_BIG_S = 60.0
TWENTY = 20_000
LOOP_SCENES = 4_000
TARGET_TWENTY_RATIO = 0.6       # study time / loop time, 20 000 scenes on 2 workers
MILLION = 1_000_000
TARGET_MILLION_S = 120.0
TARGET_PER_SCENE_RATIO = 1.3    # chunk cost / loop cost per scene


def _study_file(directory: str, n: int, samples: int, warm: bool = True) -> str:
    from .core import scene_for
    scene = scene_for(n)
    command = [0.0] * n
    command[n // 2] = 1.0
    path = os.path.join(directory, f'study_n{n}_{samples}_{warm}.yaml')
    with open(path, 'w') as f:
        f.write(STUDY.format(scene=os.path.abspath(SCENE), n=n, prestretch=scene.prestretch,
                             gravity=scene.gravity, samples=samples, command=command,
                             warm='true' if warm else 'false'))
    return path


def serial_loop(study, same_outputs: bool = False) -> dict:
    """Cold Twin + update per scene, in this process; scenes/s. same_outputs: also
    compute what the study's rows hold (strokes, G, theta, capacitance, and the
    physical-validity check, a second one per scene after the cold start's own)."""
    from ..model.twin import Twin
    from ..study.sampling import draw
    s = draw(study)
    cmd = study.commands[0].kwargs()
    ok = 0
    t0 = time.perf_counter()
    for j in range(s.scenes):
        twin = Twin(study.scene.replace(**s.overrides(j)))
        state = twin.update(**cmd)
        ok += state.ok
        if same_outputs and state.ok:
            _ = (state.stroke, state.G, state.theta, state.capacitance, state.physical)
    dt = time.perf_counter() - t0
    return {'scenes': s.scenes, 'seconds': dt, 'scenes_per_s': s.scenes / dt, 'ok': ok}


def runner(study, out: str, **kw) -> dict:
    from ..study import run_study
    shutil.rmtree(out, ignore_errors=True)
    r = run_study(study, out, progress=False, **kw)
    shutil.rmtree(out, ignore_errors=True)
    return {'scenes': r.scenes, 'seconds': r.elapsed, 'scenes_per_s': r.scenes / r.elapsed,
            'ok': r.rows_ok, 'chunks': r.chunks, 'chunk_size': r.chunk_size}


def measure(quick: bool = False) -> dict:
    from distributed import Client

    from ..study import load_study
    from ..study.runner import local_cluster
    tmp = tempfile.mkdtemp(prefix='dea_twin_bench_study_')
    sizes = {3: (300, 2000) if quick else (500, 4000), 100: (30, 80) if quick else (100, 200)}
    report: dict = {'rows': [], 'quick': quick}
    try:
        warm = load_study(_study_file(tmp, 3, 32))
        for n, (n_serial, n_runner) in sizes.items():
            small = load_study(_study_file(tmp, n, n_serial))
            big = load_study(_study_file(tmp, n, n_runner))
            serial_loop(load_study(_study_file(tmp, n, 4)))          # compile / warm caches
            cold = load_study(_study_file(tmp, n, n_runner, warm=False))
            row = {'taxels': n, 'serial loop': serial_loop(small),
                   'serial loop, same outputs': serial_loop(small, same_outputs=True),
                   'chunks, cold starts': runner(cold, os.path.join(tmp, 'o'), workers=0),
                   'chunks, warm starts': runner(big, os.path.join(tmp, 'o'), workers=0)}
            for workers in (1, 2):
                t0 = time.perf_counter()
                cluster = local_cluster(workers)
                client = Client(cluster)
                startup = time.perf_counter() - t0
                try:
                    runner(warm, os.path.join(tmp, 'w'), client=client)   # workers load kernels
                    row[f'{workers} worker' + ('s' if workers > 1 else '')] = {
                        **runner(cold, os.path.join(tmp, 'o'), client=client),
                        'cluster_start_s': startup}
                finally:
                    client.close()
                    cluster.close()
            report['rows'].append(row)
            print(f'study throughput N={n}: ' + ', '.join(
                f"{k} {v['scenes_per_s']:.0f}/s" for k, v in row.items() if isinstance(v, dict)),
                file=sys.stderr)
        report.update(_targets(tmp, quick))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return report


def _fresh_run(tmp: str, scenes: int) -> tuple[float, Any]:
    """Wall time [s] and report of a cold-start N = 3 study on a fresh 2-worker cluster."""
    from ..study import load_study, run_study
    study = load_study(_study_file(tmp, 3, scenes, warm=False))   # the default
    out = os.path.join(tmp, f'fresh_{scenes}')
    t0 = time.perf_counter()
    r = run_study(study, out, workers=2, progress=False)
    dt = time.perf_counter() - t0
    r = (r, sum(os.path.getsize(os.path.join(out, f)) for f in os.listdir(out)) / 1e6)
    shutil.rmtree(out, ignore_errors=True)
    return dt, r


def _targets(tmp: str, quick: bool) -> dict:
    """Issue 17's study targets: the 20 000-scene ratio, the 1e5 run, the 1e6 estimate."""
    from ..study import load_study
    n_twenty, n_big = (TWENTY // 5, BIG // 5) if quick else (TWENTY, BIG)
    loop = serial_loop(load_study(_study_file(tmp, 3, LOOP_SCENES // (4 if quick else 1),
                                              warm=False)))
    t_twenty, (r_twenty, _) = _fresh_run(tmp, n_twenty)
    loop_s = n_twenty / loop['scenes_per_s']
    out = {'twenty': {'scenes': n_twenty, 'seconds': t_twenty, 'loop_seconds': loop_s,
                      'loop_scenes': loop['scenes'], 'ratio': t_twenty / loop_s,
                      'rows_ok': r_twenty.rows_ok,
                      'target': TARGET_TWENTY_RATIO if n_twenty == TWENTY else None}}
    print(f'study of {n_twenty} scenes (N = 3, 2 workers): {t_twenty:.1f} s, '
          f'{t_twenty / loop_s:.2f}x the loop', file=sys.stderr)
    t_big, (r, mb) = _fresh_run(tmp, n_big)
    marginal = max(t_big - t_twenty, 0.0) / (n_big - n_twenty)     # s per scene
    million = t_big + (MILLION - n_big) * marginal
    out['big'] = {'scenes': n_big, 'seconds': t_big, 'rows_ok': r.rows_ok, 'chunks': r.chunks,
                  'chunk_size': r.chunk_size, 'parquet_mb': mb,
                  'target_s': TARGET_BIG_S if n_big == BIG else None,
                  'marginal_s_per_scene': marginal, 'million_s': million,
                  'million_target_s': TARGET_MILLION_S if n_big == BIG else None}
    print(f'study of {n_big} scenes (N = 3, 2 workers): {t_big:.1f} s; 1e6 scenes: '
          f'~{million:.0f} s', file=sys.stderr)
    return out


def _verdict(value: float, target: float | None, unit: str = '') -> str:
    if not target:
        return ''
    return f" (target <= {target:g}{unit}: {'met' if value <= target else 'NOT met'})"


COLUMNS = ('serial loop', 'chunks, cold starts', 'chunks, warm starts', '1 worker', '2 workers')


def markdown(report: dict) -> str:
    """The 'Study throughput' section of docs/BENCHMARKS.md from :func:`measure`."""
    lines = ['## Study throughput', '',
             'Scenes per second (reference state + one command per scene) of a '
             'fabrication-tolerance Monte Carlo (per-taxel k_DE and l_DE0 normal, 5 % and 2 %) '
             'on `bench.core.scene_for(N)`; `dea_twin/bench/study.py` says what each column '
             'runs. Worker columns: a LocalCluster already up and warm (its start-up in '
             'brackets).', '',
             '| N | ' + ' | '.join(COLUMNS) + ' |', '|---|' + '---|' * len(COLUMNS)]
    for row in report['rows']:
        cells = []
        for c in COLUMNS:
            r = row[c]
            cell = f"{r['scenes_per_s']:.3g} ({r['scenes']} scenes"
            if 'chunk_size' in r:
                cell += f", chunks of {r['chunk_size']}"
            if 'cluster_start_s' in r:
                cell += f", start {r['cluster_start_s']:.1f} s"
            cells.append(cell + ')')
        lines.append(f"| {row['taxels']} | " + ' | '.join(cells) + ' |')
    lines += ['', 'Per-scene cost of the chunks (cold starts, Parquet included) against the '
              'serial loop (and against a loop that also computes the outputs the rows hold: '
              'strokes, G, theta, capacitance, physical): ' + '; '.join(
                  f"N = {row['taxels']}: {_ratio(row):.2f}x"
                  + _verdict(_ratio(row), TARGET_PER_SCENE_RATIO, 'x')
                  + (f" ({_ratio(row, 'serial loop, same outputs'):.2f}x)"
                     if 'serial loop, same outputs' in row else '')
                  for row in report['rows']) + '.']
    tw = report.get('twenty')
    if tw:
        lines += ['', f"A {tw['scenes']}-scene N = 3 Monte Carlo study on 2 workers, cluster "
                  f"start-up and close included: {tw['seconds']:.1f} s, "
                  f"{tw['ratio']:.2f}x the serial loop's {tw['loop_seconds']:.1f} s (its rate "
                  f"on {tw['loop_scenes']} scenes){_verdict(tw['ratio'], tw['target'], 'x')}."]
    big = report.get('big')
    if big:
        lines += ['', f"A {big['scenes']}-scene N = 3 Monte Carlo study, 2 workers, cluster "
                  f"start-up included: {big['seconds']:.1f} s"
                  f"{_verdict(big['seconds'], big['target_s'], ' s')}; {big['rows_ok']} rows "
                  f"ok, {big['chunks']} chunks of {big['chunk_size']}, "
                  f"{big['parquet_mb']:.1f} MB of Parquet."]
        if 'million_s' in big:
            lines += ['', f"1e6 N = 3 scenes on 2 workers, estimated from the two runs above "
                      f"(the {big['scenes']}-scene run plus {MILLION - big['scenes']} scenes "
                      f"at their marginal {1e3 * big['marginal_s_per_scene']:.3f} ms each): "
                      f"{big['million_s']:.0f} s"
                      f"{_verdict(big['million_s'], big['million_target_s'], ' s')}."]
    return '\n'.join(lines) + '\n'


def _ratio(row: dict, loop: str = 'serial loop') -> float:
    """Chunk cost per scene over the loop's (both cold starts, N = row's)."""
    return row[loop]['scenes_per_s'] / row['chunks, cold starts']['scenes_per_s']


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--quick', action='store_true', help='fewer scenes (about a minute)')
    p.add_argument('--json', action='store_true', help='print the measurements as JSON')
    args = p.parse_args(argv)
    report = measure(args.quick)
    print(json.dumps(report) if args.json else markdown(report))
    return 0


if __name__ == '__main__':
    sys.exit(main())
