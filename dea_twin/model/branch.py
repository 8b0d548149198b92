"""Branch tracking: following the stable branch a twin is on, as the hardware would move.

    new, adopt = follow(twin.solve, twin.state, twin.reference, a, v, scale, v_full)
    state, snap = adopt_state(old, new, cause, path, scale)

Every change (a new command, a changed scene key) is solved warm from the current
verified minimum. When that solve is suspicious (it met negative curvature, or moved
much further than its first Newton correction predicted), the change is re-walked in
small steps along its path, and a jump of the walk is a snap-through (the branch
ended at a fold; :class:`~dea_twin.model.state.SnapThrough`). A change whose solve
fails is bisected along its path to name the fold where the branch ends (status
FOLD). ``solve(activation, q0, voltage=None, *, options=None, system=None)`` is the
twin's one seam (:meth:`dea_twin.model.twin.Twin.solve`); a path is
``path(t, q) -> State``, the change solved a fraction t in [0, 1] of the way, warm
from q.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from .geometry import BLOCK, Q_TH
from .kernels import largest_move
from .scene import DISCRETE_RULES, KEY_BY_NAME, Scene
from .state import SnapThrough, State
from .static import SolveOptions
from .status import FAILURES as SOLVER_FAILURES, Status
from .system import System

# Snap-through confirmation: warm steps of the re-walked command, and how much
# larger than every other step the jump must be.
SNAP_SUBSTEPS = 8
SNAP_RATIO = 5.0
# A warm solve that moved more than this many times its first Newton correction
# is re-walked too (it may have left its basin).
WALK_RATIO = 3.0
# Locating a fold after a failed solve: bisections of the command path, and the
# voltage bracket that is close enough.
FOLD_BISECTIONS = 24
FOLD_VOLTS = 0.01
# ... and how much softer than the state it started from the last verified state of
# the path must be (its lowest Hessian eigenvalue) for the failure to be a fold.
FOLD_SOFTENING = 0.05

Path = Callable[[float, np.ndarray], State]


def move_scale(system: System) -> tuple[np.ndarray, float]:
    """The yardsticks of a move: (n,) 1 for positions, r_i for angles (a move as the arc
    r theta), and the move [m] below which nothing is judged (1e3 tol L_ref)."""
    scene = system.scene
    arc = np.ones(system.n)
    arc[Q_TH::BLOCK] = scene.spacer_radius
    return arc, 1e3 * scene.solver_tolerance * float(scene.de_length.mean())


def follow(solve, old: State, reference: State, a: np.ndarray, v: np.ndarray | None,
           scale: tuple[np.ndarray, float], v_full: float
           ) -> tuple[State, SnapThrough | None, bool]:
    """The command a (N,) (voltage v (N,) [V] or None) solved warm from ``old``:
    (the new State, the snap-through that reached it or None, adopt). adopt False:
    the solve failed or did not verify (a fold named when one was found), the State
    says why and the twin stays where it was."""
    new = solve(a, old.q, v)
    ok = new.result.ok
    if not ok and new.status in SOLVER_FAILURES and old is not reference:
        # Second try from the reference, which is also on the physical branch.
        # (Not for a state that is unverified by design, e.g. fidelity 'linear'.)
        retry = solve(a, reference.q, v)
        if retry.ok:
            new, ok = retry, True
    a_old = old.activation

    def path(t: float, q: np.ndarray) -> State:
        return solve(a_old + t * (a - a_old), q, voltage=v if t >= 1 else None)

    if ok:
        def cause() -> str:
            return (f'activation {np.round(a, 6).tolist()}' if v is None
                    else f'voltage {np.round(v, 3).tolist()}')

        state, snap = adopt_state(old, new, cause, path, scale)
        return state, snap, True
    if new.status in SOLVER_FAILURES:
        return name_fold(old, new, path, a_old, a, v, v_full), None, False
    return new, None, False


def name_fold(old: State, failed: State, path: Path, a_old: np.ndarray, a: np.ndarray,
              v: np.ndarray | None, v_full: float) -> State:
    """A failed solve: when the branch followed ends between the current command and
    the new one, say where (status FOLD), by bisection on the command path.

    The path is linear in activation (as the re-walk of a snap-through); each step
    of the bisection is a warm solve from the last verified state of the path, until
    the fold is bracketed to FOLD_VOLTS (a voltage command; v_full the scene's
    full-activation voltage [V]; under ``electromechanics: maxwell`` an activation
    command too, as v = V_full sqrt(a)) or 2^-FOLD_BISECTIONS of the change. The fold
    named is the last verified command of the path; under ``maxwell`` it is the
    pull-in of MODEL.md 11, named so (and a bisection step that met negative curvature
    on its way to a verified minimum is walked again in short steps, :func:`_walked`).
    """
    lo, hi, q = 0.0, 1.0, old.q
    last = old
    i = int(np.argmax(np.abs(a - a_old)))           # the taxel whose command moves most
    maxwell = old.geometry.scene.electromechanics == 'maxwell'
    for _ in range(FOLD_BISECTIONS):
        mid = 0.5 * (lo + hi)
        st = path(mid, q) if mid < 1 else failed
        if maxwell and mid < 1 and st.ok and st.result.indefinite_steps:
            st = _walked(path, lo, mid, q)
        if st.ok and not st.result.indefinite_steps:
            lo, q, last = mid, st.q, st
        else:
            hi = mid
        a_lo, a_hi = (a_old[i] + t * (a[i] - a_old[i]) for t in (lo, hi))
        if (v is not None or maxwell) and v_full * abs(np.sqrt(a_hi) - np.sqrt(a_lo)) < FOLD_VOLTS:
            break
    # A fold: the branch's lowest stiffness falls towards zero as it is approached
    # (as the square root of the distance to it). An iteration budget too small
    # for the change, or a solve lost for another reason, leaves it standing.
    if last is old or not (
            last.result.smallest_eigenvalue()
            < FOLD_SOFTENING * old.result.smallest_eigenvalue()):
        return failed
    a_at = a_old[i] + lo * (a[i] - a_old[i])
    if maxwell:
        # MODEL.md 11: pull-in is this fold, where the voltage branch ends.
        act = '' if v is not None else f' (activation {a_at:.6g})'
        msg = (f'pull-in: stability lost at the fold of the voltage branch, taxel {i + 1} '
               f'at {v_full * np.sqrt(a_at):.6g} V{act} (electromechanics maxwell: no '
               f'equilibrium past it near the last state: {failed.message})')
    else:
        where = (f'taxel {i + 1} at {v_full * np.sqrt(a_at):.6g} V' if v is not None
                 else f'taxel {i + 1} at activation {a_at:.6g}')
        msg = (f'stability lost at the fold, {where} (the branch followed ends; no '
               f'equilibrium near the last state: {failed.message})')
    r = dataclasses.replace(failed.result, status=Status.FOLD, message=msg)
    return replace(failed, result=r)


def _walked(path: Path, lo: float, hi: float, q: np.ndarray) -> State:
    """The command path from lo to hi walked in SNAP_SUBSTEPS warm steps from q: the last
    state, or the first one that failed or met negative curvature. Under ``maxwell`` a
    long bisection step towards the fold may cross negative curvature on its way to a
    verified minimum of the same branch; walked in short steps it is taken as reached
    only when none of them does."""
    for k in range(1, SNAP_SUBSTEPS + 1):
        st = path(lo + (hi - lo) * k / SNAP_SUBSTEPS, q)
        if not st.ok or st.result.indefinite_steps:
            return st
        q = st.q
    return st


def adopt_state(old: State, new: State, cause: Callable[[], str], path: Path | None,
                scale: tuple[np.ndarray, float]) -> tuple[State, SnapThrough | None]:
    """The state a verified ``new`` reached from ``old`` leads to, and the snap-through
    on the way (None when there was none): (state, snap).

    The warm start begins at a verified minimum. When the solve met negative
    curvature, or went much further than its first Newton correction
    predicted (more than WALK_RATIO times), the minimum it started from may
    have ceased to exist (its branch ended at a fold), or the solve may have
    left its basin. The change is then re-walked: ``path(t, q)`` solves it a
    fraction t of the way, warm-started at q, in SNAP_SUBSTEPS steps, and the
    state the walk reaches is adopted, as the hardware would get there. A
    snap-through is a step of the walk that meets negative curvature, or
    moves the spacers more than SNAP_RATIO times any other step; a change
    that could not be walked (a step of the walk failed) but jumped more than
    SNAP_RATIO times its first Newton correction is one too. ``cause()``
    names what changed (built only then). scale: :func:`move_scale`.
    """
    r = new.result
    arc, floor = scale
    # The largest move, rotations as the arc r theta: the solve's own measure when it
    # started from old.q (the compiled path has it), else measured here.
    moved = r.moved if r.start is old.q else largest_move(new.q, old.q, arc)
    suspicious = r.indefinite_steps or moved > WALK_RATIO * r.first_correction + floor
    steps = walk(old, path) if suspicious else None
    snapped = False
    if steps is not None:
        moves = [float(np.max(np.abs(b.G - a.G))) for a, b in zip([old] + steps[:-1], steps)]
        k = int(np.argmax(moves))
        others = max((m for i, m in enumerate(moves) if i != k), default=0.0)
        new = steps[-1]
        snapped = moves[k] > floor and (steps[k].result.indefinite_steps
                                        or moves[k] > SNAP_RATIO * others)
    elif suspicious:
        # Not walkable: the change crossed a fold on the way. A start that was no
        # longer a minimum (first correction inf: negative curvature at once)
        # predicts no move at all, so any move beyond the floor is the jump.
        predicted = r.first_correction if np.isfinite(r.first_correction) else 0.0
        snapped = moved > SNAP_RATIO * predicted + floor
    if not snapped:
        return new, None
    snap = SnapThrough(cause(), old.G.copy(), new.G.copy(), float(np.max(np.abs(new.G - old.G))))
    return replace(new, snap=snap), snap


def walk(old: State, path: Path) -> list[State] | None:
    """The verified states of the re-walked change, or None if one step failed."""
    states, q = [], old.q
    for k in range(1, SNAP_SUBSTEPS + 1):
        state = path(k / SNAP_SUBSTEPS, q)
        if not state.ok:
            return None
        states.append(state)
        q = state.q
    return states


def scene_path(solve, old: Scene, new: Scene, overrides: dict, a: np.ndarray,
               v: np.ndarray | None, options: SolveOptions, reference: State) -> Path:
    """path(t, q) for :func:`adopt_state` of a reconfigure: the command (a, v) solved on
    the scene a fraction t of the way from ``old`` to ``new`` (continuous keys
    interpolated linearly; a whole-number, true/false or word key such as
    max_iterations takes its new value at once, as a value between two counts is not
    one), strokes measured from ``reference`` (the new scene's state (c))."""
    def value_at(key, t):
        start, end = np.asarray(getattr(old, key)), np.asarray(getattr(new, key))
        if (KEY_BY_NAME[key].rule in DISCRETE_RULES or start.dtype.kind not in 'fi'
                or start.shape != end.shape):
            return overrides[key]
        mid = start + t * (end - start)
        return mid.tolist() if mid.ndim else float(mid)

    full = options.replace(fidelity='full')

    def path(t: float, q: np.ndarray) -> State:
        if t >= 1:
            return solve(a, q, voltage=v)
        system = System(old.replace(**{k: value_at(k, t) for k in overrides}))
        st = solve(a, q, options=full, system=system)
        return replace(st, reference_y=reference.G[:, 1])

    return path
