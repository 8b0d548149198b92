"""Study throughput: scenes per second of ``dea-twin study`` against the serial loop.

    python -m dea_twin.bench.study [--quick] [--json]

The study is a fabrication-tolerance Monte Carlo on ``bench.core.scene_for(N)``: every
taxel's k_DE normal (5 % std) and l_DE0 normal (2 % std), one command (the middle
taxel fully activated). Rows, each in scenes/s (scene = reference + command):

* ``serial loop``: what one writes without the study runner, one process, a cold
  ``Twin(scene)`` and an ``update`` per scene;
* ``chunks, cold starts``: the runner's chunks as a study runs them by default (a cold
  start per scene, batched: dea_twin/model/batch.py) without Dask (``--workers 0``),
  Parquet included;
* ``chunks, one by one``: the same with the batch off (a ``Twin`` per scene: what the
  batch stands in for, the same rows);
* ``chunks, warm starts``: the same with ``warm_start: true`` (each scene followed from
  its neighbour, ``Twin.reconfigure``);
* ``1 worker``, ``2 workers``: the default chunks on a LocalCluster (processes, 1 thread
  each, on 127.0.0.1) that is already up and warm; its start-up is reported on its own.

and, from the command line's entry point (``run_study`` with workers=2: a fresh
LocalCluster, started while the client solves the first chunks, start-up and close
included), issue 17's targets:

* a 20 000-scene N = 3 Monte Carlo study against the plain loop over the same scenes
  (the loop's time extrapolated from its rate on LOOP_SCENES scenes: a loop has no
  start-up), target <= 0.6x; on 2 workers and as the command line runs it by default
  (in this process when the study is estimated to be short);
* a 1e5-scene one and a 1e6-scene one on 2 workers, target <= 120 s for 1e6;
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
                   'chunks, one by one': runner(cold, os.path.join(tmp, 'o'), workers=0,
                                                batched=False),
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


def _fresh_run(tmp: str, scenes: int, workers: int | None = 2) -> tuple[float, Any]:
    """Wall time [s] and report of a cold-start N = 3 study on a fresh cluster of
    ``workers`` (None: as the command line chooses by default)."""
    from ..study import load_study, run_study
    study = load_study(_study_file(tmp, 3, scenes, warm=False))   # the default
    out = os.path.join(tmp, f'fresh_{scenes}')
    t0 = time.perf_counter()
    r = run_study(study, out, workers=workers, progress=False)
    dt = time.perf_counter() - t0
    r = (r, sum(os.path.getsize(os.path.join(out, f)) for f in os.listdir(out)) / 1e6)
    shutil.rmtree(out, ignore_errors=True)
    return dt, r


def _targets(tmp: str, quick: bool) -> dict:
    """Issue 17's study targets: the 20 000-scene ratio, the 1e5 and 1e6 runs."""
    from ..study import load_study
    n_twenty, n_big, n_million = ((TWENTY // 5, BIG // 5, MILLION // 10) if quick
                                  else (TWENTY, BIG, MILLION))
    loop = serial_loop(load_study(_study_file(tmp, 3, LOOP_SCENES // (4 if quick else 1),
                                              warm=False)))
    loop_s = n_twenty / loop['scenes_per_s']
    out = {}
    for name, workers in (('twenty', 2), ('twenty_default', None)):
        t, (r, _) = _fresh_run(tmp, n_twenty, workers)
        out[name] = {'scenes': n_twenty, 'seconds': t, 'loop_seconds': loop_s,
                     'loop_scenes': loop['scenes'], 'ratio': t / loop_s, 'rows_ok': r.rows_ok,
                     'workers': r.workers,
                     'target': TARGET_TWENTY_RATIO if n_twenty == TWENTY else None}
        print(f'study of {n_twenty} scenes (N = 3, workers {r.workers}): {t:.2f} s, '
              f'{t / loop_s:.3f}x the loop', file=sys.stderr)
    for name, scenes, target in (('big', n_big, TARGET_BIG_S), ('million', n_million,
                                                                TARGET_MILLION_S)):
        t, (r, mb) = _fresh_run(tmp, scenes)
        out[name] = {'scenes': scenes, 'seconds': t, 'rows_ok': r.rows_ok, 'chunks': r.chunks,
                     'chunk_size': r.chunk_size, 'parquet_mb': mb, 'workers': r.workers,
                     'target_s': target if not quick else None}
        print(f'study of {scenes} scenes (N = 3, 2 workers): {t:.1f} s', file=sys.stderr)
    return out


def _verdict(value: float, target: float | None, unit: str = '') -> str:
    if not target:
        return ''
    return f" (target <= {target:g}{unit}: {'met' if value <= target else 'NOT met'})"


COLUMNS = ('serial loop', 'chunks, cold starts', 'chunks, one by one', 'chunks, warm starts',
           '1 worker', '2 workers')


def markdown(report: dict) -> str:
    """The 'Study throughput' section of docs/BENCHMARKS.md from :func:`measure`."""
    lines = ['## Study throughput', '',
             'Scenes per second (reference state + one command per scene) of a '
             'fabrication-tolerance Monte Carlo (per-taxel k_DE and l_DE0 normal, 5 % and 2 %) '
             'on `bench.core.scene_for(N)`; `dea_twin/bench/study.py` says what each column '
             'runs. "chunks, cold starts" is the default (the batched cold starts of '
             '`dea_twin/model/batch.py`), "one by one" the same chunks with a Twin per scene '
             '(the same rows to the bit). Worker columns: the default chunks on a LocalCluster '
             'already up and warm (its start-up in brackets).', '',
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
              'serial loop: ' + '; '.join(
                  f"N = {row['taxels']}: {_ratio(row):.3f}x"
                  + _verdict(_ratio(row), TARGET_PER_SCENE_RATIO, 'x')
                  + f" (one by one {_ratio(row, 'chunks, one by one'):.2f}x, and "
                    f"{_ratio(row, 'chunks, one by one', 'serial loop, same outputs'):.2f}x "
                    'a loop that also computes the outputs the rows hold: strokes, G, theta, '
                    'capacitance, physical)'
                  for row in report['rows']) + '.']
    for key in ('twenty', 'twenty_default'):
        tw = report.get(key)
        if tw:
            how = ('on 2 workers, cluster start-up and close included' if key == 'twenty'
                   else 'as `dea-twin study` runs it by default: ' + (
                       'in its own process, without a cluster (estimated below '
                       'runner.IN_PROCESS_SECONDS)' if tw['workers'] is None
                       else f"on {tw['workers']} workers"))
            lines += ['', f"A {tw['scenes']}-scene N = 3 Monte Carlo study {how}: "
                      f"{tw['seconds']:.2f} s, {tw['ratio']:.3f}x the serial loop's "
                      f"{tw['loop_seconds']:.1f} s (its rate on {tw['loop_scenes']} scenes)"
                      f"{_verdict(tw['ratio'], tw['target'], 'x')}."]
    for key in ('big', 'million'):
        big = report.get(key)
        if big:
            lines += ['', f"A {big['scenes']}-scene N = 3 Monte Carlo study, 2 workers, "
                      f"cluster start-up included: {big['seconds']:.1f} s"
                      f"{_verdict(big['seconds'], big['target_s'], ' s')}; {big['rows_ok']} "
                      f"rows ok, {big['chunks']} chunks of {big['chunk_size']}, "
                      f"{big['parquet_mb']:.1f} MB of Parquet."]
    return '\n'.join(lines) + '\n'


def _ratio(row: dict, chunks: str = 'chunks, cold starts', loop: str = 'serial loop') -> float:
    """Chunk cost per scene over the loop's (both cold starts, N = row's)."""
    return row[loop]['scenes_per_s'] / row[chunks]['scenes_per_s']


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
