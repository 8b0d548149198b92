"""Warm-update time against N, one fresh process per size (so each peak RSS is its own).

    python -m dea_twin.bench.scaling N [updates]   -> one JSON line

A warm update is ``Twin.update`` (command check, solve, State with points, strokes and
capacitance) for a command that activates one taxel, moving on from the last state.
``solve_ms`` is the solver alone (SolveResult.solve_time), ``update_ms`` the whole call.
"""

from __future__ import annotations

import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np


def measure(n: int, updates: int = 20) -> dict:
    from ..model.twin import Twin
    from .core import scene_for
    t0 = time.perf_counter()
    twin = Twin(scene_for(n))
    cold = time.perf_counter() - t0
    twin.update(activation=np.zeros(n))          # compiles / warms caches
    g = np.random.default_rng(0)
    upd, sol, its, worst, failed = [], [], [], 0.0, 0
    for k in range(updates):
        a = np.zeros(n)
        a[g.integers(n)] = g.uniform(0.2, 1.0)
        t0 = time.perf_counter()
        s = twin.update(activation=a)
        upd.append(time.perf_counter() - t0)
        if not s.ok:           # counted and reported, never hidden
            failed += 1
            print(f'N={n}: update {k} not verified: {s.message}', file=sys.stderr)
            continue
        sol.append(s.solve_time)
        its.append(s.iterations)
        worst = max(worst, s.result.error_estimate)
    return {'taxels': n, 'coordinates': 9 * n - 2, 'cold_s': cold, 'failed': failed,
            'update_ms': statistics.median(upd) * 1e3, 'solve_ms': statistics.median(sol) * 1e3,
            'iterations': statistics.median(its), 'error_estimate_max_m': worst,
            'peak_rss_mb': peak_rss_mb()}


def peak_rss_mb() -> float:
    """VmHWM of this process (ru_maxrss survives exec on Linux, VmHWM does not)."""
    try:
        with open('/proc/self/status') as f:
            for line in f:
                if line.startswith('VmHWM:'):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_sizes(sizes, updates: int) -> list[dict]:
    rows = []
    for n in sizes:
        out = subprocess.run([sys.executable, '-m', 'dea_twin.bench.scaling', str(n), str(updates)],
                             capture_output=True, text=True)
        if out.returncode != 0:
            raise RuntimeError(f'scaling run N={n} failed:\n{out.stderr[-3000:]}')
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(f"N={n}: update {rows[-1]['update_ms']:.3f} ms", file=sys.stderr)
    return rows


def slope(rows: list[dict], key: str = 'update_ms', n_min: int = 100) -> float:
    pts = [(r['taxels'], r[key]) for r in rows if r['taxels'] >= n_min]
    if len(pts) < 2:
        return float('nan')
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


if __name__ == '__main__':
    n = int(sys.argv[1])
    print(json.dumps(measure(n, int(sys.argv[2]) if len(sys.argv) > 2 else 20)))
