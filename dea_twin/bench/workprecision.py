"""Work-precision of the warm-start task: the reference state (c), then one taxel activated.

Error = the largest spacer-centre error |G_i - G_i,ref| [m] against a reference solved
to the float64 limit by the project's trust-region solver on the numpy backend (tol
1e-14) and cross-checked by scipy's hybr (xtol 1e-15, analytic Jacobian); time = the
median wall time of one solve from the reference state. Every method gets the same
energy (the compiled kernel, unless the label says numpy) and the same start.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize as so

from ..model import fidelity, kernels
from ..model.activation import effective_de_stiffness
from ..model.energy import Energy
from ..model.linalg import band_to_dense
from ..model.trust_region import minimize
from ..model.twin import Twin
from .core import scene_for
from ..model.scene import load_scene

TOLS = (1e-4, 1e-6, 1e-8, 1e-10, 1e-12)


@dataclass
class Line:
    method: str
    tol: list = field(default_factory=list)
    error: list = field(default_factory=list)     # [m]
    time: list = field(default_factory=list)      # [s]
    ok: list = field(default_factory=list)        # the method's own success flag


@dataclass
class Task:
    name: str
    twin: Twin
    energy: Energy
    q0: np.ndarray
    q_ref: np.ndarray
    cross_check: float     # |G_ref - G_hybr| [m]


def scenes(quick: bool) -> dict:
    return {'nominal (N = 3)': load_scene(None),
            'hard: k_B = 1e8 N/m (N = 3)': load_scene(None, bias_stiffness=1e8),
            'N = 100': scene_for(100)}


def make_task(name: str, scene) -> Task:
    twin = Twin(scene)
    a = np.zeros(scene.n)
    a[scene.n // 2] = 1.0
    energy = Energy(twin.geometry, effective_de_stiffness(a, scene))
    q0 = twin.reference.q.copy()
    old = kernels.set_backend('numpy')
    try:
        ref = minimize(energy, q0, tol=1e-14, max_iter=300)
        ref2 = so.root(lambda q: energy.gradient(q), ref.x,
                       jac=lambda q: band_to_dense(energy.hessian_band(q)), method='hybr',
                       options={'xtol': 1e-15})
    finally:
        kernels.set_backend(old)
    t = Task(name, twin, energy, q0, ref.x, 0.0)
    t.cross_check = spacer_error(t, ref2.x)
    return t


def spacer_error(task: Task, q: np.ndarray) -> float:
    G = task.twin.geometry.points(q).G
    G0 = task.twin.geometry.points(task.q_ref).G
    return float(np.max(np.hypot(*(G - G0).T)))


ROUNDS = 5     # the methods take turns this many times (see _time_interleaved)


@dataclass
class _Entry:
    """One point to time: fn() on ``backend`` (None: as set), its line and tolerance."""

    line: Line
    tol: float
    fn: object
    x_of: object
    ok_of: object
    backend: str | None = None


def _call(entry: _Entry):
    old = kernels.set_backend(entry.backend) if entry.backend else None
    try:
        return entry.fn()
    finally:
        if old:
            kernels.set_backend(old)


def _time_interleaved(entries: list[_Entry], repeats: int, budget: float = 2.0,
                      min_time: float = 0.05) -> list[tuple[float, object]]:
    """(median time, last result) of every entry, the same way for every method.

    The first call is a warm-up, not timed (caches, lazily built constants, a numba
    compile). A method whose second call alone takes more than a tenth of the budget
    has that call as its one sample. The others get at least ``repeats`` calls and at
    least ``min_time`` seconds of them (a 10 us solve is timed thousands of times, not
    9), split into ROUNDS batches, and the methods take turns batch by batch: a slow
    spell of the shared machine then lands in one batch of each method, which the
    median over all calls discards, instead of in all the calls of one method (seen:
    one hybr point at 4x its neighbours, the headline ratio with it).
    """
    times: list[list[float]] = []
    results, batch = [], []
    for e in entries:
        _call(e)
        t0 = time.perf_counter()
        results.append(_call(e))
        t1 = time.perf_counter() - t0
        times.append([t1])
        slow = t1 > 0.1 * budget
        batch.append(0 if slow else
                     max(1, int(np.ceil(max(repeats * t1, min_time) / (ROUNDS * t1)))))
    for _ in range(ROUNDS):
        for i, e in enumerate(entries):
            if not batch[i]:
                continue
            old = kernels.set_backend(e.backend) if e.backend else None
            try:
                for _ in range(batch[i]):
                    t0 = time.perf_counter()
                    results[i] = e.fn()
                    times[i].append(time.perf_counter() - t0)
            finally:
                if old:
                    kernels.set_backend(old)
    return [(statistics.median(t[1:] if len(t) > 1 else t), r)
            for t, r in zip(times, results)]


def run_task(task: Task, repeats: int, quick: bool) -> list[Line]:
    E, q0, twin = task.energy, task.q0, task.twin
    s = twin.scene
    lines: list[Line] = []
    entries: list[_Entry] = []

    def add(line, tol, fn, x_of, ok_of, backend=None):
        entries.append(_Entry(line, tol, fn, x_of, ok_of, backend))

    ms = twin.max_step
    L = Line('dea_twin full (compiled)')
    for tol in TOLS:
        add(L, tol, lambda tol=tol: fidelity.solve_full(E, q0, tol=tol, max_iter=100,
                                                         max_step=ms),
            lambda r: r.x, lambda r: r.ok)
    lines.append(L)
    L = Line('dea_twin full (numpy backend)')
    for tol in TOLS:
        add(L, tol, lambda tol=tol: minimize(E, q0, tol=tol, max_iter=100, max_step=ms),
            lambda r: r.x, lambda r: r.ok, 'numpy')
    lines.append(L)
    for level in ('reduced', 'auto'):
        L = Line(f'dea_twin {level}')
        for tol in TOLS:
            opts = twin.options.replace(tol=tol, fidelity=level)
            add(L, tol, lambda o=opts: twin.solver.solve(twin.system, E, q0, o,
                                                         twin.reference.q),
                lambda r: r.x, lambda r: r.ok)
        lines.append(L)
    L = Line('dea_twin linear (1 tangent step)')
    add(L, float('nan'), lambda: fidelity.solve_linear(E, q0, tol=s.solver_tolerance),
        lambda r: r.x, lambda r: r.ok)
    lines.append(L)

    tols = TOLS[::2] if quick else TOLS          # scipy methods: fewer points when quick
    grad = E.gradient
    jac = lambda q: band_to_dense(E.hessian_band(q))  # noqa: E731
    for label, j, backend in (('root hybr, analytic J', jac, None),
                              ('root hybr, analytic J (numpy backend)', jac, 'numpy'),
                              ('root hybr, finite-difference J', None, None)):
        if j is None and quick and E.n > 200:
            continue
        L = Line(label)
        for tol in tols:
            add(L, tol, lambda tol=tol, j=j: so.root(grad, q0, jac=j, method='hybr',
                                                     options={'xtol': tol}),
                lambda r: r.x, lambda r: r.success, backend)
        lines.append(L)
    f = lambda q: E.value(q)  # noqa: E731
    if E.n <= 300:
        L = Line('minimize trust-exact, analytic H')
        for tol in tols:
            add(L, tol, lambda tol=tol: so.minimize(f, q0, jac=grad, hess=jac,
                                                    method='trust-exact',
                                                    options={'gtol': tol * 1e3,
                                                             'maxiter': 200}),
                lambda r: r.x, lambda r: r.success)
        lines.append(L)
    L = Line('minimize L-BFGS-B')
    for tol in tols:
        add(L, tol, lambda tol=tol: so.minimize(f, q0, jac=grad, method='L-BFGS-B',
                                                options={'gtol': tol * 1e3,
                                                         'ftol': tol * 1e-3,
                                                         'maxiter': 300 if quick else 2000}),
            lambda r: r.x, lambda r: r.success)
    lines.append(L)
    for e, (t, out) in zip(entries, _time_interleaved(entries, repeats)):
        e.line.tol.append(e.tol)
        e.line.time.append(t)
        e.line.error.append(spacer_error(task, e.x_of(out)))
        e.line.ok.append(bool(e.ok_of(out)))
    return lines


def plot(task: Task, lines: list[Line], path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 5))
    floor = 1e-17
    for i, L in enumerate(lines):
        err = np.maximum(L.error, floor)
        style = '-o' if L.method.startswith('dea_twin') else '--s'
        ax.loglog(err, np.asarray(L.time) * 1e3, style, label=L.method, ms=4,
                  color=f'C{i % 10}')
    ax.set_xlabel('largest spacer position error [m] (floored at 1e-17)')
    ax.set_ylabel('time per warm solve [ms]')
    ax.set_title(f'Work-precision: {task.name}, one taxel activated')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
