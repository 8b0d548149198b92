"""Every compiled path, run once: so that no solve, step or live change compiles later.

numba compiles a kernel at its first call, for the argument types of that call, and
caches the machine code on disk (:mod:`dea_twin.model.jitcache`). Measured on a fresh
clone (2-core host): a first ``dea-twin solve`` compiled for 14-33 s, a first
``simulate`` for 65-77 s; loading the same code from the cache takes ~1 s. So the
compiling belongs to the install (``make``'s set-up step, or ``dea-twin warmup`` after a
pip/colcon install), and a running node loads every path at start-up (:func:`warm`),
before it says it is ready, instead of compiling one inside a callback when a live
parameter switches to it (a fresh-clone test once timed out that way: the first
command in ``fidelity: linear`` compiled for >10 s inside the node).

The kernels are specialised on argument *types* only (float64 C arrays, ints, bools),
never on sizes or values, so one small scene per path covers every scene; which paths
exist is the list :data:`PATHS`. ``test_warmup.py`` checks that after :func:`warm`
nothing compiles on a set of scenes and calls unlike these.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from .scene import Scene
from .twin import Twin

DYNAMIC = dict(dynamics='inertial', mass_damping=40.0, de_damping=0.16, silicone_damping=0.16,
               bias_damping=20.0, de_relaxation_strength=0.1, de_relaxation_time=0.1,
               silicone_relaxation_strength=0.1, silicone_relaxation_time=0.1,
               electrode_resistance=1.0e6, time_step=1e-3)
"""The time-response keys of config/three_taxel_dynamic.yaml: every branch of the
equations of motion present (inertia, dashpots, relaxation, electrode RC)."""


def _static(scene: Scene) -> None:
    """The cold start, the compiled fast path and the trust region, under every fidelity
    level, for activation and voltage commands."""
    on = np.zeros(scene.n)
    on[scene.n // 2] = 1.0
    for level in ('full', 'linear', 'reduced', 'auto'):
        twin = Twin(scene.replace(fidelity=level))
        twin.update(activation=on)
        twin.update(voltage=on * scene.full_activation_voltage * 0.5)
        twin.update(activation=np.zeros(scene.n))


def _trace(scene: Scene) -> None:
    """Continuation along a voltage branch (pseudo-arclength; dea_twin.model.continuation)."""
    from .continuation import trace
    trace(scene, 'voltage:1', 0.0, 0.5 * scene.full_activation_voltage, max_points=4)


def _dynamic(scene: Scene) -> None:
    """The stepper under each dynamics level: simulate, and advance as the node calls it (a
    first step, a held one, one that ends inside the integrator's last step: the dense
    output, and a voltage command: the charges' path); modes and linearize."""
    on = np.zeros(scene.n)
    on[0] = 1.0
    for level in ('inertial', 'quasi_static'):
        twin = Twin(scene.replace(**{**DYNAMIC, 'dynamics': level}))
        twin.simulate(np.linspace(0.0, 2e-3, 5), activation=on)
        dt = twin.scene.time_step
        for step, kind in ((dt, 'activation'), (dt, 'activation'), (1e-3 * dt, 'activation'),
                           (dt, 'voltage')):
            twin.advance(step, **{kind: on if kind == 'activation' else 1000.0 * on})
        if level == 'inertial':
            twin.modes()
            twin.linearize()


def _materials(scene: Scene) -> None:
    """MODEL.md 11's compiled paths: the statics with a segment law (the law's energy
    kernel, from Python and inside the Newton kernels) and, in time, a law with
    'maxwell' (one run of the stepper's law and Maxwell branches; their modes and
    linearize take the compiled stage tangent)."""
    on = np.zeros(scene.n)
    on[0] = 1.0
    twin = Twin(scene.replace(membrane_model='gent'))
    twin.update(activation=on)
    twin.system.energy(on).evaluate(twin.state.q)
    twin = Twin(scene.replace(**{**DYNAMIC, 'membrane_model': 'neo_hookean',
                                 'electromechanics': 'maxwell'}))
    twin.simulate(np.linspace(0.0, 2e-3, 3), voltage=1000.0 * on)
    twin.modes()
    twin.linearize()


PATHS: tuple[tuple[str, Callable[[Scene], None]], ...] = (
    ('static', _static), ('trace', _trace), ('dynamic', _dynamic), ('materials', _materials))
"""Every compiled path: (name, run(scene))."""


@dataclass(frozen=True)
class Warmed:
    """What :func:`warm` did: seconds per path [s], in order, and the cache directory."""

    seconds: tuple[tuple[str, float], ...]
    cache: str | None

    @property
    def total(self) -> float:
        return sum(s for _, s in self.seconds)


def warm(names: Iterable[str] | None = None) -> Warmed:
    """Run every path of :data:`PATHS` (or those named) on the nominal scene, so its
    compiled code is in memory (compiled now, or loaded from numba's cache)."""
    chosen = set(names) if names is not None else {n for n, _ in PATHS}
    unknown = chosen - {n for n, _ in PATHS}
    if unknown:
        raise ValueError(f'no warm-up path {sorted(unknown)}; known: {[n for n, _ in PATHS]}')
    scene = Scene.from_params()
    spent = []
    for name, run in PATHS:
        if name in chosen:
            t0 = time.perf_counter()
            run(scene)
            spent.append((name, time.perf_counter() - t0))
    return Warmed(tuple(spent), cache_directory())


def cache_directory() -> str | None:
    """numba's cache directory in this process (dea_twin.model.jitcache), or None."""
    try:
        from numba.core import config
    except ImportError:  # pragma: no cover - numpy backend only
        return None
    return config.CACHE_DIR
