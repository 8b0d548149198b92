"""Cold-start cost against N, with and without gravity, and the warm update's parts.

    python -m dea_twin.bench.coldstart N GRAVITY PRESTRETCH   -> one JSON line
    (PRESTRETCH: 'scaled' for 0.01 m x N / 3, the three-taxel scene's pre-strain per
    taxel, or a value in m)

A cold start is ``Twin(scene)``: the reference state (c) from the assembled predictor,
gravity ramped in (dea_twin/model/twin.py, ``Twin._cold_start``). Each size runs in a
fresh process after an untimed N = 3 twin (the compiled kernels loaded from numba's
cache), so every record is one cold start as a user meets it. Long arrays under gravity
have no upright stable state (docs/PHYSICS.md): there the reference is a verified
minimum that breaks physical-validity rules, reported as ``physical`` False with the
number of ``violations``.

:func:`update_parts` splits one warm ``Twin.update`` at N = 3 into its parts, each timed
alone as the update runs it (medians over many calls).
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time

import numpy as np

TARGETS = {   # issue 12 item 2: (taxels, gravity, prestretch) -> seconds
    (10000, 0.0, 'scaled'): 1.0,
    (10000, 9.81, 'scaled'): 5.0,
    (1000, 9.81, 'scaled'): 0.5,
    (10000, 0.0, '0.01'): 10.0,
}


def scene(n: int, gravity: float, prestretch: str):
    from ..scenefile import load_scene
    pre = 0.01 * n / 3 if prestretch == 'scaled' else float(prestretch)
    return load_scene(None, taxels=n, prestretch=pre, gravity=gravity)


def measure(n: int, gravity: float, prestretch: str = 'scaled') -> dict:
    """One cold start: its time [s] and what it reached."""
    from ..model.twin import Twin
    Twin(scene(3, gravity, 'scaled'))                 # loads the compiled kernels
    sc = scene(n, gravity, prestretch)
    t0 = time.perf_counter()
    twin = Twin(sc)
    elapsed = time.perf_counter() - t0
    r = twin.reference
    return {'taxels': n, 'gravity': gravity, 'prestretch': prestretch, 'cold_s': elapsed,
            'ok': bool(r.ok), 'physical': bool(r.physical), 'violations': len(r.violations),
            'iterations': r.iterations, 'indefinite_steps': r.result.indefinite_steps,
            'error_estimate_m': r.result.error_estimate}


def run_cases(cases, timeout: float = 600.0) -> list[dict]:
    """measure() for each (taxels, gravity, prestretch), each in a fresh process."""
    rows = []
    for n, g, pre in cases:
        try:
            out = subprocess.run([sys.executable, '-m', 'dea_twin.bench.coldstart', str(n),
                                  str(g), str(pre)], capture_output=True, text=True,
                                 timeout=timeout)
        except subprocess.TimeoutExpired:
            rows.append({'taxels': n, 'gravity': g, 'prestretch': pre, 'cold_s': float('nan'),
                         'error': f'no answer in {timeout:.0f} s'})
            continue
        if out.returncode != 0:
            rows.append({'taxels': n, 'gravity': g, 'prestretch': pre, 'cold_s': float('nan'),
                         'error': out.stderr.strip().splitlines()[-1][:200]})
        else:
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(f"cold start N={n} g={g} prestretch={pre}: {rows[-1]['cold_s']:.3g} s",
              file=sys.stderr)
    return rows


def default_cases(quick: bool) -> list[tuple]:
    sizes = [3, 10, 100, 1000] if quick else [3, 10, 100, 1000, 10000]
    cases = [(n, g, 'scaled') for g in (0.0, 9.81) for n in sizes]
    cases.append((1000 if quick else 10000, 0.0, '0.01'))
    return cases


def targets(rows: list[dict]) -> list[dict]:
    """The issue's cold-start targets met or missed, from ``rows``."""
    out = []
    for r in rows:
        limit = TARGETS.get((r['taxels'], float(r['gravity']), str(r['prestretch'])))
        if limit is None:
            continue
        what = 'verified' if r.get('ok') else 'NOT verified'
        if r.get('ok') and not r.get('physical'):
            what += f", flagged: {r['violations']} validity violations"
        pre = ('0.01 m x N/3' if r['prestretch'] == 'scaled' else f"{r['prestretch']} m")
        out.append({'target': f"cold start N = {r['taxels']}, gravity {r['gravity']:g}, "
                              f"prestretch {pre} <= {limit:g} s",
                    'measured': f"{r['cold_s']:.3g} s ({what})",
                    'met': bool(r['cold_s'] <= limit and r.get('ok'))})
    return out


def update_parts(repeats: int = 3000) -> dict:
    """Median cost [us] of one warm Twin.update at N = 3 (nominal scene), and of its parts.

    The update is Twin.command (the validation), then Twin.solve (StaticSolver.
    solve_command: the command's stiffness table and the Newton solve in one compiled
    call, kernels.newton_solve_command, then the SolveResult; then the State), then
    Twin._adopt. 'update': the whole call; 'command': the validation; 'compiled solve':
    kernels.newton_solve_command alone; 'solve seam': StaticSolver.solve_command (the
    compiled solve, the fidelity dispatch, the SolveResult); 'Twin.solve': the seam and
    the State; 'adopt': the bookkeeping after a verified solve. The commands cycle
    through nine activations of the middle taxel, so every call moves the state.
    'iterations' and 'evaluations' are the compiled solve's for one of the moves.
    """
    from ..model import fidelity, kernels
    from ..scenefile import load_scene
    from ..model.twin import Twin
    twin = Twin(load_scene(None))
    cmds = [np.array([0.0, a, 0.0]) for a in np.linspace(0.1, 0.9, 9)]

    def med(f) -> float:
        for i in range(200):
            f(i)
        ts = []
        for i in range(repeats):
            t0 = time.perf_counter()
            f(i)
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts) * 1e6

    out = {'update': med(lambda i: twin.update(activation=cmds[i % 9]))}
    # A cycle of states, each solved from the one before, adopted in turn; the parts
    # solve command i from state i - 1 (every part does the work of a real move).
    twin.update(activation=cmds[-1])
    states, last = [], twin.state
    for a in cmds:
        last = twin.solve(a, last.q)
        states.append(last)
    starts = [states[i - 1].q for i in range(9)]
    system, o, ref = twin.system, twin.options, twin.reference.q
    t = system.template
    m = fidelity._model(twin.geometry, t)
    c = kernels.command_constants(t, m.s, m.energy, m.norm_scale, twin.scene.activation_drop)
    out['command'] = med(lambda i: twin.command(cmds[i % 9], None))
    out['compiled solve'] = med(lambda i: kernels.newton_solve_command(
        c, cmds[i % 9], starts[i % 9], o.tol, o.max_iter, o.max_step))
    out['solve seam'] = med(lambda i: twin.solver.solve_command(
        system, cmds[i % 9], None, starts[i % 9], o, reference_q=ref))
    out['Twin.solve'] = med(lambda i: twin.solve(cmds[i % 9], starts[i % 9]))
    out['adopt'] = med(lambda i: twin._adopt(states[i % 9], str, None))
    out['iterations'] = states[4].iterations
    out['evaluations'] = states[4].result.evaluations
    return out


if __name__ == '__main__':
    n, g = int(sys.argv[1]), float(sys.argv[2])
    print(json.dumps(measure(n, g, sys.argv[3] if len(sys.argv) > 3 else 'scaled')))


def run(quick: bool) -> dict:
    """The section's measurements: cold starts (one process each) and the update's parts."""
    return {'cold': run_cases(default_cases(quick)),
            'update_parts_us': update_parts(1000 if quick else 5000)}


def update_on_task(tol: float | None = None, repeats: int = 3000) -> float:
    """Median cost [us] of a whole Twin.update on the work-precision task of the nominal
    scene (dea_twin/bench/workprecision.py: from the reference state (c), the middle taxel
    fully activated), with the scene's solver_tolerance ``tol`` (None: the scene's). The
    twin alternates between that command and zero, so every call is that move (one way or
    back)."""
    from ..scenefile import load_scene
    from ..model.twin import Twin
    twin = Twin(load_scene(None) if tol is None else load_scene(None, solver_tolerance=tol))
    cmds = [np.array([0.0, 1.0, 0.0]), np.zeros(3)]
    for i in range(200):
        twin.update(activation=cmds[i % 2])
    ts = []
    for i in range(repeats):
        t0 = time.perf_counter()
        twin.update(activation=cmds[i % 2])
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e6


def update_target(parts: dict, nominal_lines) -> dict | None:
    """Issue 12 item 3: the whole Twin.update at N = 3 <= 20 us (median, warm) and >= 50x
    faster than root(hybr) with the analytic Jacobian (numpy energy) at equal error.

    hybr: its xtol 1e-8 point of the nominal work-precision line (time and error). The
    update is timed on the same task (:func:`update_on_task`) at the tolerance of the
    fastest compiled 'full' point whose error is no larger than hybr's (the work-precision
    table's reading of 'at equal error'), and at the scene's own tolerance (1e-10)."""
    by = {L.method: L for L in nominal_lines}
    h, full = by.get('root hybr, analytic J (numpy backend)'), by.get('dea_twin full (compiled)')
    if h is None or full is None or 1e-8 not in h.tol:
        return None
    i = h.tol.index(1e-8)
    ok = [(t, tol) for tol, e, t in zip(full.tol, full.error, full.time) if e <= h.error[i]]
    tol = min(ok)[1] if ok else min(full.tol)
    t_eq = update_on_task(tol)
    t_own = update_on_task(None)
    parts['update, hybr task, tol %g' % tol] = t_eq
    parts['update, hybr task, scene tol'] = t_own
    ratio = h.time[i] / (t_eq * 1e-6)
    return {'target': 'N = 3 Twin.update (whole call, warm, median) <= 20 us and >= 50x faster '
                      'than root hybr, analytic J, at <= its error',
            'measured': f"{t_eq:.1f} us at tol {tol:g} ({t_own:.1f} us at the scene's tol; "
                        f"{parts['update']:.1f} us on small moves): {ratio:.0f}x (hybr "
                        f"{h.time[i] * 1e6:.0f} us at {h.error[i]:.1e} m, xtol 1e-8)",
            'met': bool(t_own <= 20.0 and ratio >= 50)}


def markdown(record: dict) -> str:
    rows, parts = record['cold'], record['update_parts_us']
    s = ['## Cold start (reference state (c) from `Twin(scene)`, one fresh process per row)\n',
         "Scenes: `load_scene(None, taxels=N, prestretch=P, gravity=g)`, P = 0.01 m x N/3 "
         "(the three-taxel scene's pre-strain per taxel) unless the row says otherwise. "
         "'physical' no: a verified minimum that breaks a physical-validity rule (long "
         'arrays under gravity have no upright stable state; the count of violations is '
         'the flag).\n',
         '| N | gravity [m/s^2] | prestretch | cold start [s] | verified | physical '
         '| violations | iterations (last load step) | indefinite steps |',
         '|---:|---:|---|---:|---|---|---:|---:|---:|']
    for r in rows:
        pre = '0.01 m x N/3' if r['prestretch'] == 'scaled' else f"{r['prestretch']} m"
        if 'error' in r:
            s.append(f"| {r['taxels']} | {r['gravity']:g} | {pre} | n/a | {r['error']} | | | | |")
            continue
        s.append(f"| {r['taxels']} | {r['gravity']:g} | {pre} | {r['cold_s']:.3g} | "
                 f"{'yes' if r['ok'] else '**no**'} | {'yes' if r['physical'] else 'no'} | "
                 f"{r['violations']} | {r['iterations']} | {r['indefinite_steps']} |")
    s.append('\n## Where a warm update goes (N = 3, nominal scene, median per call [us])\n')
    s.append('Each part timed alone, as the update runs it (`dea_twin.bench.coldstart.'
             'update_parts`: nine small moves of the middle taxel in turn). The update is '
             'command + Twin.solve + adopt; the parts overlap (the compiled solve makes the '
             "command's stiffness table and runs the Newton steps in one call; the solve seam "
             'contains it, Twin.solve contains the seam and the State). The '
             "'hybr task' rows are whole updates on the work-precision task (reference to "
             'the middle taxel fully activated, and back).\n')
    s.append('| part | us |')
    s.append('|---|---:|')
    for k, v in parts.items():
        if k not in ('iterations', 'evaluations'):
            s.append(f'| {k} | {v:.2f} |')
    s.append(f"\nIterations of the compiled solve per small move: {parts['iterations']} "
             f"(Newton steps), {parts.get('evaluations', 'n/a')} evaluations.\n")
    return '\n'.join(s) + '\n'
