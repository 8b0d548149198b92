"""What compiling costs (issue 17): every compiled path, cold and from the cache.

``dea-twin warmup --json`` in a fresh process with an empty numba cache directory (a
first use after install without the set-up step), then again on that cache (every later
process), then the first ``dea-twin solve`` and ``dea-twin simulate`` of a user on the
warm cache, each timed from the process's start to its exit.

    python -m dea_twin.bench.compile     # one JSON line
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TARGETS_S = {'solve': 5.0, 'simulate': 8.0}     # first use after the set-up step (issue 17)


def _run(argv: list[str], cache: str) -> tuple[float, str]:
    env = {**os.environ, 'NUMBA_CACHE_DIR': cache, 'MPLBACKEND': 'Agg'}
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, '-m', 'dea_twin.cli', *argv], capture_output=True,
                         text=True, env=env, cwd=ROOT, timeout=1800)
    seconds = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f'dea-twin {argv[0]} failed: {out.stderr[-500:]}')
    return seconds, out.stdout


def measure() -> dict:
    with tempfile.TemporaryDirectory(prefix='dea_twin_numba_') as cache, \
            tempfile.TemporaryDirectory(prefix='dea_twin_sim_') as out:
        cold_s, cold = _run(['warmup', '--json', '--keep'], cache)
        warm_s, warm = _run(['warmup', '--json', '--keep'], cache)
        solve_s, _ = _run(['solve', 'config/three_taxel.yaml'], cache)
        sim_s, _ = _run(['simulate', 'config/three_taxel_dynamic.yaml', '--voltage', '0,4000,0',
                         '--duration', '0.05', '-o', out], cache)
    return {'cold_process_s': cold_s, 'cold_paths_s': json.loads(cold)['seconds'],
            'cached_process_s': warm_s, 'cached_paths_s': json.loads(warm)['seconds'],
            'first_solve_s': solve_s, 'first_simulate_s': sim_s}


def targets(rec: dict) -> list[dict]:
    return [{'target': f'first dea-twin {name} after the set-up step <= {limit:g} s (process '
                       'start to exit)',
             'measured': f"{rec[f'first_{name}_s']:.2f} s (compiling every path once: "
                         f"{rec['cold_process_s']:.0f} s; loading them: {rec['cached_process_s']:.1f} s)",
             'met': bool(rec[f'first_{name}_s'] <= limit)} for name, limit in TARGETS_S.items()]


def markdown(rec: dict) -> str:
    rows = '\n'.join(f"| {name} | {rec['cold_paths_s'][name]:.1f} | {rec['cached_paths_s'][name]:.2f} |"
                     for name in rec['cold_paths_s'])
    return ('## Compiling (issue 17; dea_twin/bench/compile.py)\n\n'
            '`dea-twin warmup` with an empty numba cache (what `make`\'s set-up step does once), '
            'then on that cache (what every later process does), per path and for the whole '
            'process; then the first `dea-twin solve` and `simulate` of a user, process start '
            'to exit.\n\n'
            '| path | compile [s] | load from the cache [s] |\n|---|---:|---:|\n' + rows + '\n'
            f"| whole process | {rec['cold_process_s']:.1f} | {rec['cached_process_s']:.2f} |\n\n"
            f"First `dea-twin solve`: {rec['first_solve_s']:.2f} s; first `dea-twin simulate` "
            f"(50 ms, 501 samples): {rec['first_simulate_s']:.2f} s.\n")


if __name__ == '__main__':
    print(json.dumps(measure()))
