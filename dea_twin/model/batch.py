"""Cold starts of many scenes of one size at once: a study's chunk without an object per scene.

    found = cold_starts(base, {'de_stiffness': k (m, N), 'de_length': l (m, N)},
                        [Command.of(base, activation=[0, 1, 0], static=True)])
    found.solved          # (m,) the scenes answered here; found.outputs[c] their rows

What it computes is what ``Twin(scene)`` and then ``Twin.update`` of each command give
(dea_twin/model/coldstart.py, dea_twin/model/branch.py) for every scene that takes the
fast path all the way:

1. the cold start's first load path (:func:`~dea_twin.model.coldstart.cold_start`):
   the compiled Newton from the assembled predictor without gravity, then with it
   (with no gravity, the one solve), each converged and certified (an unshifted
   Cholesky factor of the Hessian), the reference (c) physical
   (:mod:`dea_twin.model.validity`) with every angle in (-pi, pi];
2. each command, warm from the last state as the twin solves it (the compiled Newton
   of the command's energy, :func:`~dea_twin.model.kernels.newton_solve_command`):
   converged and certified, with no re-walk asked for (``branch.adopt_state``: a move
   within WALK_RATIO times the first Newton correction), its membrane a graph over x
   (the crossing rule decided without the sweep).

The constants of all m scenes are built at once, as numpy arrays with a leading axis
of scenes, by the same functions a Geometry, an Energy, a Packed and a Scaling use on
one scene (``geometry.flat_prestretch`` ...), so they are the per-scene values to the
bit; each scene is then one to three compiled calls. Where any step above does not
hold (a solve that would go on to the trust region, a second load path, a snap-through
walk, a crossing to sweep) ``solved`` is False and the caller solves that scene the
per-scene way, from the start; so every answer equals the per-scene path's
(test/test_batch.py checks the rows to the bit).

The scenes differ only in BATCH_KEYS: the keys that enter nothing but the arrays built
here. :func:`unsupported` says why a base scene or a key cannot take this path (the
paper's coupling, linear bias springs, compiled laws, fidelity 'full', no breakdown
rule, no hardware around the array); the study runner then solves scene by scene.
Measured (docs/BENCHMARKS.md, "Study throughput"): the N = 3 rows of a chunk cost a
fraction of the per-scene loop's, which spends most of its time building objects.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from . import kernels
from .branch import WALK_RATIO
from .coldstart import ASSEMBLED_STEP, COLD_START_ITERATIONS
from .command import Command
from .energy import SceneTerms, element_table
from .geometry import (BLOCK, Q_GY, Q_TH, Geometry, anchors, assembled, clamp_right,
                       de_lengths, flat_prestretch, n_coordinates, points)
from .hardware import HardwareSpec
from .scene import KEY_BY_NAME, TAXEL, Scene
from .sensing import capacitance_of
from .static import SolveOptions
from .status import Status
from .trust_region import coordinate_scale, energy_unit
from .validity import graph_over_x, rules

# The keys the scenes of a batch may differ in: they enter the geometry, the stiffness
# and rest-length tables, the scales of the solve, the capacitance and the validity
# rules, all built here for every scene; any other key is the base scene's.
BATCH_KEYS = frozenset({
    'de_stiffness', 'silicone_stiffness', 'bias_stiffness', 'de_length', 'silicone_length',
    'bias_free_length', 'spacer_radius', 'prestretch', 'bias_anchor_depth', 'de_thickness',
    'relative_permittivity', 'max_stretch'})
CONVERGED = int(Status.CONVERGED)


@dataclass(frozen=True)
class Outputs:
    """One command's state of every scene (rows where ``solved``): stroke, theta,
    capacitance (m, N) [m, rad, F], G (m, N, 2) [m], physical (m,), iterations (m,) of
    its solve and its residual (m,) [N]."""

    stroke: np.ndarray
    G: np.ndarray
    theta: np.ndarray
    capacitance: np.ndarray
    physical: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray


@dataclass(frozen=True)
class BatchResult:
    """``solved`` (m,): the scenes answered here (the others: solve them scene by scene);
    ``outputs``: one :class:`Outputs` per command, in order (each command's state is
    verified, ``ok``, where solved)."""

    solved: np.ndarray
    outputs: tuple[Outputs, ...]


def unsupported(base: Scene, keys: Sequence[str]) -> str:
    """Why scenes of ``base`` differing in ``keys`` cannot be cold-started here ('' when
    they can)."""
    if kernels.backend() != 'numba':
        return 'the compiled backend is off'
    other = sorted(set(keys) - BATCH_KEYS)
    if other:
        return f"the scenes differ in {', '.join(other)} (not in BATCH_KEYS)"
    if base.membrane_model not in kernels.COMPILED_LAWS or base.bias_model != 'linear':
        return f'membrane_model {base.membrane_model}, bias_model {base.bias_model}'
    if base.electromechanics != 'stiffness_drop':
        return f'electromechanics {base.electromechanics}'
    if base.fidelity != 'full':
        return f'fidelity {base.fidelity}'
    if base.breakdown_field > 0:
        return 'a breakdown rule (breakdown_field > 0)'
    if HardwareSpec.of(base).active:
        return 'the hardware around the array is on'
    return ''


def scene_arrays(base: Scene, values: Mapping[str, np.ndarray], m: int) -> dict[str, np.ndarray]:
    """Every key of BATCH_KEYS for m scenes: (m, N) per taxel, (m,) for a global key;
    ``values`` gives the ones that differ ((m, N), or (m,): one value for all taxels)."""
    out = {}
    for name in BATCH_KEYS:
        v = values.get(name)
        per_taxel = KEY_BY_NAME[name].shape == TAXEL
        if v is None:
            v = np.broadcast_to(getattr(base, name), (m, base.n) if per_taxel else (m,))
        else:
            v = np.asarray(v, dtype=float)
            if per_taxel and v.ndim == 1:
                v = np.broadcast_to(v[:, None], (m, base.n))
        out[name] = np.ascontiguousarray(v, dtype=float)
    return out


def cold_starts(base: Scene, values: Mapping[str, np.ndarray], commands: Sequence[Command],
                max_step: float = 0.25) -> BatchResult:
    """The reference state and then each command (in order, each from the last) of m
    scenes: ``base`` with ``values`` (key -> (m, N) or (m,), keys in BATCH_KEYS; see
    :func:`scene_arrays`); commands validated on ``base`` (``Command.of(..., static=True)``);
    max_step: the twins' (Twin's max_step). See the module docstring."""
    refused = unsupported(base, list(values))
    if refused:
        raise ValueError(f'cold_starts: {refused}')
    m = len(next(iter(values.values()))) if values else 1
    P = scene_arrays(base, values, m)
    N, n = base.n, n_coordinates(base.n)
    geometry = Geometry(base)
    terms = SceneTerms.of(geometry)       # what the batch keys leave alone: gravity, frame

    # -- the constants of every scene (the Geometry's, Energy's, Packed's, Scaling's) --
    q_flat = flat_prestretch(P['silicone_length'], P['de_length'], P['silicone_stiffness'],
                             P['de_stiffness'], P['spacer_radius'], P['prestretch'])
    clamp = clamp_right(P['silicone_length'], P['de_length'], P['spacer_radius'],
                        P['prestretch'])
    H, HF = anchors(q_flat, P['bias_anchor_depth'])
    start = assembled(q_flat, P['bias_free_length'], P['bias_anchor_depth'])
    k = element_table(P['silicone_stiffness'], P['de_stiffness'], P['bias_stiffness'])
    l0 = element_table(P['silicone_length'], P['de_length'], P['bias_free_length'])
    has_frame = terms.k_frame is not None
    kF = terms.k_frame if has_frame else np.zeros(N)
    HF = np.concatenate([HF, np.zeros((m, 1, 2))], axis=1)
    lock = np.array([base.silicone_locking, base.de_locking, base.de_locking,
                     base.silicone_locking])
    T = kernels.pack_taxels(l0, P['spacer_radius'], H, kF, HF, lock,
                            kernels.LAW_CODES[base.membrane_model])
    L = np.mean(P['de_length'], axis=-1)              # Scaling: L_ref, k_ref, E_ref, s
    K = np.mean(P['de_stiffness'], axis=-1)
    e_ref = np.array([energy_unit(k_ref, l_ref) for k_ref, l_ref in zip(K.tolist(), L.tolist())])
    s = coordinate_scale(L, P['spacer_radius'])
    norm_scale = 1.0 / np.sqrt(N)
    has_gravity = terms.gravity_gradient is not None
    gg = terms.gravity_gradient if has_gravity else np.zeros(n)
    no_gravity = np.zeros(n)
    C = kernels.pack_command(T, k, s, gg, clamp, base.activation_drop, e_ref, norm_scale,
                             has_frame, has_gravity)
    # The twin's options and the cold start's (coldstart.load_path) and move floor
    # (branch.move_scale).
    o = SolveOptions.of(base, max_step)
    cold_iter = max(o.max_iter, COLD_START_ITERATIONS)
    floor = 1e3 * o.tol * L

    # -- each scene: one to three compiled calls -------------------------------------
    solved = np.zeros(m, dtype=bool)
    ref = np.zeros((m, n))          # (the rows of scenes not solved stay 0: masked out)
    Q = np.zeros((len(commands), m, n))
    its = np.zeros((len(commands), m), dtype=np.int64)
    gmax = np.zeros((len(commands), m))
    for j in range(m):
        q = _reference(T[j], k[j], s[j], gg, no_gravity, clamp[j], has_frame, has_gravity,
                       start[j], e_ref[j], norm_scale, o.tol, cold_iter,
                       max(o.max_step, ASSEMBLED_STEP), o.max_step)
        if q is None:
            continue
        ref[j] = q
        for c, cmd in enumerate(commands):
            r = kernels.newton_solve_command(C[j], cmd.activation, q, o.tol, o.max_iter,
                                             o.max_step)
            status, q, it, _, _, g, _, _, first, move = r
            # branch.adopt_state: moved > WALK_RATIO first + floor asks for a re-walk
            if status != CONVERGED or move * L[j] > WALK_RATIO * (first * L[j]) + floor[j]:
                break
            Q[c, j], its[c, j], gmax[c, j] = q, it, g
        else:
            solved[j] = True

    # -- the rules and outputs of every state, at once -------------------------------
    solved = _physical_reference(geometry, ref, P, clamp, H, solved)
    outputs = []
    for c in range(len(commands)):
        pts = points(geometry.layout, Q[c], P['spacer_radius'], clamp)
        rl = rules(pts, H, P['silicone_length'], P['de_length'], P['max_stretch'])
        solved &= graph_over_x(pts) | ~solved        # a crossing to sweep: per scene
        cap = capacitance_of(de_lengths(pts), P['spacer_radius'], P['de_length'],
                             P['de_thickness'], P['relative_permittivity'])
        outputs.append(Outputs(
            stroke=Q[c][:, Q_GY::BLOCK] - ref[:, Q_GY::BLOCK], G=pts.G, theta=rl.theta,
            capacitance=cap, physical=~rl.any(), iterations=its[c],
            residual=gmax[c] * K * L))
    return BatchResult(solved, tuple(outputs))


def _reference(T, k, s, gg, no_gravity, clamp, has_frame, has_gravity, start, e_ref,
               norm_scale, tol, max_iter, first_step, step):
    """State (c)'s q of one scene along the cold start's first load path, or None where
    that path would leave the compiled Newton (coldstart.load_path: with gravity, the
    solve without it at the first trust radius, then the one load step to full gravity;
    without gravity, the one solve)."""
    r = kernels.newton_solve_packed(T, k, kernels.NO_VOLTAGE, s, no_gravity, clamp, has_frame,
                                    False, start, e_ref, norm_scale, tol, max_iter, first_step)
    if r[0] != CONVERGED:
        return None
    if has_gravity:
        r = kernels.newton_solve_packed(T, k, kernels.NO_VOLTAGE, s, gg, clamp, has_frame,
                                        True, r[1], e_ref, norm_scale, tol, max_iter, step)
        if r[0] != CONVERGED:
            return None
    return r[1]


def _physical_reference(geometry: Geometry, ref: np.ndarray, P: dict, clamp: np.ndarray,
                        H: np.ndarray, solved: np.ndarray) -> np.ndarray:
    """(m,) the solved references (c) the cold start keeps as found: physical, a graph over
    x, every angle in (-pi, pi] (else it would try its other load path, or wrap them)."""
    q = ref
    pts = points(geometry.layout, q, P['spacer_radius'], clamp)
    rl = rules(pts, H, P['silicone_length'], P['de_length'], P['max_stretch'])
    wrapped = np.all(np.abs(q[:, Q_TH::BLOCK]) <= np.pi, axis=-1)
    return solved & ~rl.any() & graph_over_x(pts) & wrapped
