"""The twin: a DEA array that holds its last verified equilibrium and re-solves on command.

    twin = Twin(load_scene('config/three_taxel.yaml'))   # solves the reference state (c)
    s = twin.update(activation=[0, 1, 0])                # warm-started from the last state
    s.ok, s.G, s.stroke, s.capacitance

The reference (c) is found by a cold start (the membrane laid over the spacers on
their springs, or the assembly path from the flat pre-stretched state (b)); every
later state is followed from the one before by warm starts, as the hardware would
move. ``twin.state`` only ever holds a verified minimum or, after ``simulate`` /
``advance``, a state in time integrated to tolerance (status INTEGRATED): an update
whose solve fails or ends unstable comes back flagged (``ok`` False) and leaves
``twin.state`` as it was. Every state also says whether it is physical
(``State.physical``, ``State.violations``: dea_twin/model/validity.py).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import dataclasses
import math
import numbers
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from .activation import (activation_command, as_command, effective_de_stiffness,
                         voltage_command)
from .errors import CommandError, EquilibriumError, SceneError
from .geometry import BLOCK, Q_GY, Q_TH, Geometry, Points
from .kernels import largest_move
from .scene import DISCRETE_RULES, KEY_BY_NAME, Scene, shown
from .sensing import capacitance
from .trust_region import SolveResult
from .static import SolveOptions, StaticSolver
from .status import FAILURES as SOLVER_FAILURES, Status
from .system import System
from .validity import Validity, check as check_validity, wrap_angle

# Iteration budget of one load step of the cold start: a step that passes a fold
# (a long array tipping over) travels far, unlike a warm update.
COLD_START_ITERATIONS = 1000
# A cold start whose assembled load path ends in a state that breaks a physical-validity
# rule also tries the path from state (b) on scenes up to this size (that path costs
# tens of trust-region steps: a second at N = 100).
ASSEMBLY_RETRY_TAXELS = 20
# The trust radius (units of L_ref, RMS per taxel) of the first solve from the assembled
# predictor.
ASSEMBLED_STEP = 1.0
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


@dataclass(frozen=True)
class SnapThrough:
    """A jump to another stable branch: the branch the twin was on ended at a fold.

    cause: what changed ('activation [...]', 'voltage [...]' or 'bias_free_length=...').
    before, after: (N, 2) spacer centres [m]; jump: largest spacer move [m].
    """

    cause: str
    before: np.ndarray = field(repr=False)
    after: np.ndarray = field(repr=False)
    jump: float = 0.0


@dataclass(frozen=True)
class State:
    """One solved configuration of the array. Arrays are per taxel; SI units.

    G: (N, 2) spacer centres [m], model plane (x along the array, y up).
    theta: (N,) spacer angles [rad]. stroke: (N,) G_iy - G_iy of the reference [m].
    capacitance: (N,) [F]. activation: (N,) the a_i solved for; voltage: (N,) [V]
    when the command was a voltage, else None. ``points``, ``stroke`` and
    ``capacitance`` are computed from q on first use (a node that publishes only
    strokes never pays for the rest), then kept.
    """

    q: np.ndarray
    activation: np.ndarray
    voltage: np.ndarray | None
    result: SolveResult = field(repr=False)
    geometry: Geometry = field(repr=False)
    reference_y: np.ndarray = field(repr=False)   # (N,) G_iy of the reference [m]
    snap: SnapThrough | None = None   # set when reaching this state was a snap-through
    # The time response (MODEL.md section 10; dea_twin/model/dynamics.py). A static
    # state is at rest (velocity 0), relaxed (internal None: every Maxwell branch
    # carries nothing) and charged to its command (charge None: v_i = u_i).
    t: float = 0.0                    # simulated time [s] since the twin was built
    velocity: np.ndarray | None = field(default=None, repr=False)   # (n,) q' [m/s, rad/s]
    internal: np.ndarray | None = field(default=None, repr=False)   # (N, 4) e_j [m]
    charge: np.ndarray | None = field(default=None, repr=False)     # (N,) Q_i [C]
    # What the time stepper carries from one call to the next (pull-in crossing times
    # (N,) [s], the next step [s]); None for a static state.
    stepper_memory: tuple | None = field(default=None, repr=False, compare=False)

    @cached_property
    def points(self) -> Points:
        return self.geometry.points(self.q)

    @cached_property
    def stroke(self) -> np.ndarray:
        # G_iy straight from q (taxel-major: slot Q_GY of every block), no points needed.
        return self.q[Q_GY::BLOCK] - self.reference_y

    @cached_property
    def capacitance(self) -> np.ndarray:
        return capacitance(self.geometry.scene, self.geometry.de_lengths(self.q, self.points))

    @property
    def G(self) -> np.ndarray:
        return self.points.G

    @property
    def theta(self) -> np.ndarray:
        """(N,) spacer angles wrapped to (-pi, pi] [rad] (q keeps the turn as solved)."""
        return wrap_angle(self.points.theta)

    @cached_property
    def validity(self) -> Validity:
        """The physical-validity rules of dea_twin/model/validity.py at this state."""
        return check_validity(self.geometry.scene, self.points, self.geometry.bias_anchor)

    @property
    def physical(self) -> bool:
        """No physical-validity rule is broken (separate from ``ok``: a verified minimum
        may still be one the hardware cannot reach)."""
        return self.validity.physical

    @property
    def violations(self) -> tuple[str, ...]:
        """One line per broken rule and taxel (empty when ``physical``)."""
        return self.validity.violations

    @property
    def ok(self) -> bool:
        """A verified equilibrium: converged and stable (positive-definite Hessian)."""
        return self.result.ok

    converged = property(lambda self: self.result.converged)
    stable = property(lambda self: self.result.stable)
    iterations = property(lambda self: self.result.iterations)
    residual = property(lambda self: self.result.residual)
    status = property(lambda self: self.result.status)
    message = property(lambda self: self.result.message)
    solve_time = property(lambda self: self.result.solve_time)


def _state_maker() -> Callable[[dict], State]:
    """new_state(values) = State(**values) for the warm update's path, at less than half
    the cost: the frozen dataclass's __init__ sets each field through
    object.__setattr__; here the instance dictionary is filled at once, defaults first.
    values: field name -> value. State(**values) is called instead when the filled
    dictionary does not have exactly one entry per field (a field missing or a name
    unknown: State(...) raises), and always when a field has a default factory or State
    a __post_init__; so a field added to State is never left unset."""
    fields = dataclasses.fields(State)
    defaults = {f.name: f.default for f in fields if f.default is not dataclasses.MISSING}
    size = len(fields)
    plain = not hasattr(State, '__post_init__') and all(
        f.default_factory is dataclasses.MISSING for f in fields)

    def new_state(values: dict) -> State:
        if plain:
            st = object.__new__(State)
            d = st.__dict__
            d.update(defaults)
            d.update(values)
            if len(d) == size:
                return st
        return State(**values)

    return new_state


_new_state = _state_maker()


class Twin:
    """A DEA array with a current verified equilibrium.

    scene: a validated :class:`Scene`. max_step: the solver's initial trust radius (RMS
    over taxels), in units of the mean l_DE0. Raises :class:`EquilibriumError` when the
    reference state (c) cannot be solved.

    The twin owns the one seam every path goes through: ``system`` (the physics of the
    scene, :class:`~dea_twin.model.system.System`), ``options`` (one
    :class:`~dea_twin.model.static.SolveOptions`) and ``solver`` (the
    :class:`~dea_twin.model.static.StaticSolver`); :meth:`solve` is the one call.
    """

    def __init__(self, scene: Scene, *, max_step: float = 0.25):
        if not isinstance(scene, Scene):
            raise TypeError(f'scene must be a dea_twin.Scene, got {type(scene).__name__}')
        if isinstance(max_step, (bool, np.bool_)) or not isinstance(max_step, numbers.Real) or (
                not (math.isfinite(max_step) and max_step > 0)):
            raise SceneError(f'Twin max_step={shown(max_step)} must be a finite number > 0 '
                             '(the initial trust radius, in units of l_DE0)')
        self.solver = StaticSolver()
        self._set_scene(scene, max_step)
        self.reference = self._solve_reference(None)
        self.state = self.reference
        self.events: list[SnapThrough] = []   # every snap-through, oldest first

    def _set_scene(self, scene: Scene, max_step: float) -> None:
        self.system = System(scene)
        self.options = SolveOptions.of(scene, max_step)
        # _adopt's yardsticks: (n,) 1 for positions, r_i for angles (a move as the arc
        # r theta), and the move [m] below which nothing is judged (1e3 tol L_ref).
        arc = np.ones(self.system.n)
        arc[Q_TH::BLOCK] = scene.spacer_radius
        self._move_scale = (arc, 1e3 * scene.solver_tolerance * float(scene.de_length.mean()))

    @property
    def scene(self) -> Scene:
        return self.system.scene

    @property
    def geometry(self) -> Geometry:
        return self.system.geometry

    @property
    def max_step(self) -> float:
        return self.options.max_step

    # -- commands ---------------------------------------------------------------
    def update(self, activation: Sequence[float] | None = None,
               voltage: Sequence[float] | None = None) -> State:
        """Solve the state for one command, warm-started from the current state.

        Give exactly one of ``activation`` (N values in [0, 1]) or ``voltage``
        (N values in [0, max_voltage] V). Raises CommandError (PullInError) on a bad
        command, before any solve. Returns the new State; when it is not ``ok``,
        ``self.state`` is left unchanged.
        """
        return self.follow(*self.command(activation, voltage))

    def follow(self, activation: np.ndarray, voltage: np.ndarray | None = None) -> State:
        """:meth:`update` for a command that :meth:`command` has validated already.

        activation: (N,) as returned by :meth:`command`; voltage: (N,) [V] or None.
        The ROS node validates each command as it arrives and solves only the newest,
        so it calls this and not ``update`` (no second validation).
        """
        a, v = activation, voltage
        old = self.state
        new = self.solve(a, old.q, v)
        ok = new.result.ok
        if not ok and new.status in SOLVER_FAILURES and old is not self.reference:
            # Second try from the reference, which is also on the physical branch.
            # (Not for a state that is unverified by design, e.g. fidelity 'linear'.)
            retry = self.solve(a, self.reference.q, v)
            if retry.ok:
                new, ok = retry, True
        a_old = old.activation

        def path(t: float, q: np.ndarray) -> State:
            return self.solve(a_old + t * (a - a_old), q, voltage=v if t >= 1 else None)

        if ok:
            def cause() -> str:
                return (f'activation {np.round(a, 6).tolist()}' if v is None
                        else f'voltage {np.round(v, 3).tolist()}')

            return self._adopt(new, cause, path)
        if new.status in SOLVER_FAILURES:
            return self._name_fold(new, path, a_old, a, v)
        return new

    def _name_fold(self, failed: State, path, a_old: np.ndarray, a: np.ndarray,
                   v: np.ndarray | None) -> State:
        """A failed solve: when the branch followed ends between the current command and
        the new one, say where (status FOLD), by bisection on the command path.

        The path is linear in activation (as the re-walk of a snap-through); each step
        of the bisection is a warm solve from the last verified state of the path, until
        the fold is bracketed to FOLD_VOLTS (a voltage command) or 2^-FOLD_BISECTIONS of
        the change. The fold named is the last verified command of the path.
        """
        lo, hi, q = 0.0, 1.0, self.state.q
        last = self.state
        v_full = self.scene.full_activation_voltage
        i = int(np.argmax(np.abs(a - a_old)))           # the taxel whose command moves most
        for _ in range(FOLD_BISECTIONS):
            mid = 0.5 * (lo + hi)
            st = path(mid, q) if mid < 1 else failed
            if st.ok and not st.result.indefinite_steps:
                lo, q, last = mid, st.q, st
            else:
                hi = mid
            a_lo, a_hi = (a_old[i] + t * (a[i] - a_old[i]) for t in (lo, hi))
            if v is not None and v_full * abs(np.sqrt(a_hi) - np.sqrt(a_lo)) < FOLD_VOLTS:
                break
        # A fold: the branch's lowest stiffness falls towards zero as it is approached
        # (as the square root of the distance to it). An iteration budget too small
        # for the change, or a solve lost for another reason, leaves it standing.
        if last is self.state or not (
                last.result.smallest_eigenvalue()
                < FOLD_SOFTENING * self.state.result.smallest_eigenvalue()):
            return failed
        a_at = a_old[i] + lo * (a[i] - a_old[i])
        where = (f'taxel {i + 1} at {v_full * np.sqrt(a_at):.6g} V' if v is not None
                 else f'taxel {i + 1} at activation {a_at:.6g}')
        msg = (f'stability lost at the fold, {where} (the branch followed ends; no '
               f'equilibrium near the last state: {failed.message})')
        r = dataclasses.replace(failed.result, status=Status.FOLD, message=msg)
        return replace(failed, result=r)

    def _adopt(self, new: State, cause: Callable[[], str], path) -> State:
        """Make ``new`` the current state, recording a snap-through if one happened.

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
        names what changed (built only then).
        """
        old = self.state
        r = new.result
        arc, floor = self._move_scale
        # The largest move, rotations as the arc r theta: the solve's own measure when it
        # started from old.q (the compiled path has it), else measured here.
        moved = r.moved if r.start is old.q else largest_move(new.q, old.q, arc)
        suspicious = r.indefinite_steps or moved > WALK_RATIO * r.first_correction + floor
        walk = self._walk(old, path) if suspicious else None
        snapped = False
        if walk is not None:
            moves = [float(np.max(np.abs(b.G - a.G))) for a, b in zip([old] + walk[:-1], walk)]
            k = int(np.argmax(moves))
            others = max((m for i, m in enumerate(moves) if i != k), default=0.0)
            new = walk[-1]
            snapped = moves[k] > floor and (walk[k].result.indefinite_steps
                                            or moves[k] > SNAP_RATIO * others)
        elif suspicious:
            # Not walkable: the change crossed a fold on the way. A start that was no
            # longer a minimum (first correction inf: negative curvature at once)
            # predicts no move at all, so any move beyond the floor is the jump.
            predicted = r.first_correction if np.isfinite(r.first_correction) else 0.0
            snapped = moved > SNAP_RATIO * predicted + floor
        if snapped:
            snap = SnapThrough(cause(), old.G.copy(), new.G.copy(),
                               float(np.max(np.abs(new.G - old.G))))
            self.events.append(snap)
            new = replace(new, snap=snap)
        self.state = new
        return new

    @staticmethod
    def _walk(old: State, path) -> list[State] | None:
        """The verified states of the re-walked change, or None if one step failed."""
        states, q = [], old.q
        for k in range(1, SNAP_SUBSTEPS + 1):
            state = path(k / SNAP_SUBSTEPS, q)
            if not state.ok:
                return None
            states.append(state)
            q = state.q
        return states

    def command(self, activation=None, voltage=None) -> tuple[np.ndarray, np.ndarray | None]:
        """Validate a command; returns (activation (N,), voltage (N,) or None)."""
        if (activation is None) == (voltage is None):
            raise CommandError('give exactly one of activation= or voltage=')
        s = self.system.scene
        if voltage is not None:
            v, a, a_max = voltage_command(voltage, s)
        else:
            (a, a_max), v = activation_command(activation, s), None
        if s.activation_drop * a_max >= 1.0:
            effective_de_stiffness(a, s, voltage=v)          # raises PullInError, named
        return a, v

    def solve(self, activation: np.ndarray, q0: np.ndarray, voltage=None, *,
              options: SolveOptions | None = None, system: System | None = None) -> State:
        """Solve for activations (N,) from q0 (n,) without changing the twin: the one seam.

        options: instead of the twin's (e.g. another fidelity or tolerance); system:
        instead of the twin's (a scene on the way of a reconfigure). The options'
        ``fidelity`` picks the model (dea_twin/model/fidelity.py); only 'full',
        'reduced' and 'auto' can return a verified (``ok``) state.
        """
        system = system or self.system
        a = as_command(activation, system.scene.n, 'activation')
        q0 = self._check_q(q0, system)
        reference = getattr(self, 'reference', None)
        result = self.solver.solve_command(system, a, voltage, q0, options or self.options,
                                           reference_q=None if reference is None or system
                                           is not self.system else reference.q)
        return self._state(result, a, voltage, system, reference)

    @staticmethod
    def _check_q(q0, system: System) -> np.ndarray:
        """q0 as a finite float array of the system's n coordinates; CommandError otherwise
        (a short q0 was solved as given, and a NaN one searched for seconds)."""
        try:
            q = np.asarray(q0, dtype=float)
        except (TypeError, ValueError):
            raise CommandError(f'q0 {shown(q0)} is not a list of numbers') from None
        if q.shape != (system.n,):
            raise CommandError(f'q0 has shape {q.shape}, the scene has {system.n} coordinates')
        if not np.all(np.isfinite(q)):
            raise CommandError('q0 is not finite')
        return q

    def reset(self) -> State:
        """Back to the reference state (c): at rest, relaxed, uncharged, at the current
        simulated time (a clock never runs back). Returns the new state."""
        self.state = replace(self.reference, t=self.state.t)
        return self.state

    # -- configuration ------------------------------------------------------------
    def reconfigure(self, **overrides: Any) -> State:
        """Change scene keys, re-solve the reference and then the current command.

        With the same number of taxels the new reference is warm-started from the
        old one (a parameter change is followed continuously, as on hardware);
        otherwise it is a cold start. The new state is an equilibrium at rest at the
        current simulated time. On any error the twin is left as it was.
        """
        scene = self.scene.replace(**overrides)
        old = (self.system, self.options, self.reference, self.state, self._move_scale)
        old_scene = self.scene
        same = scene.n == old_scene.n
        try:
            self._set_scene(scene, self.max_step)
            if same:
                try:
                    self.reference = self._solve_reference(old[2].q)
                except EquilibriumError:
                    self.reference = self._solve_reference(None)
                a, v = (self.command(voltage=old[3].voltage) if old[3].voltage is not None
                        else self.command(activation=old[3].activation))
            else:
                self.reference = self._solve_reference(None)
                a, v = np.zeros(scene.n), None
            new = self.reference
            if np.any(a):
                # Followed from the current state, so the path matters (hysteresis).
                new = self.solve(a, old[3].q if same else self.reference.q, voltage=v)
                if not new.ok and same:
                    new = self.solve(a, self.reference.q, voltage=v)
                if not new.ok:
                    raise EquilibriumError(f'commanded state not solved after reconfigure: '
                                           f'{new.message}', new.result)
            if same:
                cause = lambda: ', '.join(f'{k}={val!r}' for k, val in overrides.items())  # noqa: E731
                self._adopt(new, cause, self._scene_path(old_scene, overrides, a, v))
                if not np.any(a):
                    self.reference = self.state    # the reference itself may have snapped
            else:
                self.state = new
        except Exception:
            self.system, self.options, self.reference, self.state, self._move_scale = old
            raise
        if self.state.t != old[3].t:
            # The re-solved equilibrium, at rest, at the current simulated time.
            self.state = replace(self.state, t=old[3].t)
        return self.state

    def _scene_path(self, old: Scene, overrides: dict, a: np.ndarray, v):
        """path(t, q) for _adopt: the command solved on the scene a fraction t of the
        way from ``old`` to the current one (continuous keys interpolated linearly; a
        whole-number, true/false or word key such as max_iterations takes its new value
        at once, as a value between two counts is not one)."""
        def value_at(key, t):
            start, end = np.asarray(getattr(old, key)), np.asarray(getattr(self.scene, key))
            if (KEY_BY_NAME[key].rule in DISCRETE_RULES or start.dtype.kind not in 'fi'
                    or start.shape != end.shape):
                return overrides[key]
            mid = start + t * (end - start)
            return mid.tolist() if mid.ndim else float(mid)

        full = self.options.replace(fidelity='full')

        def path(t: float, q: np.ndarray) -> State:
            if t >= 1:
                return self.solve(a, q, voltage=v)
            system = System(old.replace(**{k: value_at(k, t) for k in overrides}))
            st = self.solve(a, q, options=full, system=system)
            return replace(st, reference_y=self.reference.G[:, 1])

        return path

    # -- internals ------------------------------------------------------------------
    def _solve_reference(self, q0: np.ndarray | None) -> State:
        """State (c): warm-started from q0, or with q0 None the cold start from (b)."""
        zero = np.zeros(self.scene.n)
        if q0 is None:
            result = self._cold_start()
        else:
            result = self.solver.solve(self.system, self.system.energy(zero), q0,
                                       self.options.replace(fidelity='full'))
        if result.ok:
            # A spacer turned by whole turns on the way is the same configuration (V
            # sees theta only through C_i and D_i): keep q's angles in (-pi, pi].
            th = result.x[Q_TH::BLOCK]
            if np.any(np.abs(th) > np.pi):
                x = result.x.copy()
                x[Q_TH::BLOCK] = wrap_angle(th)
                result = dataclasses.replace(result, x=x, start=None)   # its move is void
        if not result.ok:
            raise EquilibriumError(f'reference state (c) not solved: {result.message} '
                                   f'(after {result.iterations} iterations, residual '
                                   f'{result.residual:.3g} N)', result)
        return State(q=result.x, activation=zero, voltage=None, result=result,
                     geometry=self.geometry, reference_y=result.x[Q_GY::BLOCK].copy())

    def _cold_start(self) -> SolveResult:
        """State (c) by a cold start (MODEL.md Fig. 2 b -> c), along one of two load paths.

        1. **Assembled** (:meth:`Geometry.assembled`): the spacers level on their springs
           at the free length, the membrane laid over them; solved without gravity (a
           few Newton steps, O(N) each), then gravity ramped in from 0 in load steps.
        2. **From state (b)**, when 1 ends in no verified minimum, or in one that breaks a
           physical-validity rule (dea_twin/model/validity.py) on a scene small enough
           (N <= ASSEMBLY_RETRY_TAXELS) to try the other path: each bias spring spans
           |G_i - H_i| = w in (b); its free length is raised from w to d_i0 in load
           steps, gravity ramped in with it, so the spacers are pushed up as the springs
           are put in. A direct Newton solve from (b) sees compressed springs (an
           indefinite Hessian); on long arrays, with gravity at full strength from the
           start, it slides down a soft collective mode to spacers hanging below their
           anchors (70 taxels: 42 of them).

        The verified, physical answer of the two is kept (the first path's when both
        are, or neither is). Every load step is warm-started from the last; a step that
        fails is halved; each step's answer is a stationary point without negative
        curvature, the last one a verified minimum. (The intermediate ones may be
        neutral: a compressed membrane without gravity passes through states where a
        junction's segments carry no tension, a zero mode; the strict pivot floor of
        the certificate is kept for state (c) itself.)
        """
        zero = np.zeros(self.scene.n)
        d_b = np.full(self.scene.n, self.scene.bias_anchor_depth)
        d_c = self.scene.bias_free_length
        has_gravity = self.system.energy(zero).gravity_gradient is not None
        first = self._load_path(
            self.geometry.assembled(),
            lambda lam: self.system.energy(zero, gravity_scale=lam),
            start=0.0 if has_gravity else 1.0, first_step=1.0)
        if first is not None and first.ok and (
                self.scene.n > ASSEMBLY_RETRY_TAXELS or self._physical(first)):
            return first
        second = self._load_path(
            self.geometry.q_flat,
            lambda lam: self.system.energy(zero, bias_free_length=d_b + lam * (d_c - d_b),
                                           gravity_scale=lam),
            start=None)
        if first is None or not first.ok:
            return second
        return second if second.ok and self._physical(second) else first

    def _physical(self, result: SolveResult) -> bool:
        return check_validity(self.scene, self.geometry.points(result.x),
                              self.geometry.bias_anchor).physical

    def _load_path(self, q: np.ndarray, energy_at: Callable[[float], Any],
                   start: float | None, first_step: float = 0.25) -> SolveResult | None:
        """Solve energy_at(lam) for lam from ``start`` (None: from the first load step)
        to 1 in load steps (the first one ``first_step``), each warm-started from the
        last; the last step's result."""
        step = self.options.replace(fidelity='full', pivot_floor=0.0,
                                    max_iter=max(self.options.max_iter, COLD_START_ITERATIONS))
        last = step.replace(pivot_floor=self.options.pivot_floor)
        lam, dlam, result = 0.0, first_step, None
        if start is not None:
            # The strict certificate and a trust radius of ASSEMBLED_STEP first: the
            # compiled Newton path then takes it (the first Newton step from the
            # assembled predictor, the outer spacers tilting, is ~0.5 L_ref: a few us at
            # N = 3 where the trust region takes a few hundred); else as a load step.
            energy = energy_at(start)
            result = self.solver.solve(self.system, energy, q,
                                       last.replace(max_step=max(self.max_step, ASSEMBLED_STEP)))
            if not result.ok and start < 1.0:
                result = self.solver.solve(self.system, energy, q, step)
            if not result.ok or start >= 1.0:
                return result
            q, lam = result.x, start
        while lam < 1.0:
            trial = min(1.0, lam + dlam)
            result = self.solver.solve(self.system, energy_at(trial), q,
                                       step if trial < 1.0 else last)
            if result.ok:
                q, lam, dlam = result.x, trial, min(2.0 * dlam, 0.5)
            elif dlam > 1.0 / 64:
                dlam *= 0.5
            else:
                break
        return result

    def _state(self, result: SolveResult, activation, voltage, system: System,
               reference: State | None) -> State:
        """A State from a solve, at the current simulated time; strokes are measured from
        ``reference`` (the reference state (c); None while it is being solved)."""
        now = getattr(self, 'state', None)
        return _new_state({'q': result.x, 'activation': activation, 'voltage': voltage,
                           'result': result, 'geometry': system.geometry,
                           't': 0.0 if now is None else now.t,
                           'reference_y': (reference.reference_y if reference is not None
                                           else result.x[Q_GY::BLOCK].copy())})

    # -- the time response (MODEL.md 10; dea_twin/model/response.py) -------------------
    def simulate(self, t, voltage=None, activation=None, rtol: float | None = None):
        """The time response to a command held from the current state: a
        :class:`~dea_twin.model.response.Trajectory` at the output times t (T,) [s] after
        now. The twin ends in the last good state (``state.t`` advances)."""
        from .response import simulate
        traj, last = simulate(self, t, voltage=voltage, activation=activation, rtol=rtol)
        if last is not None:
            self.state = last
        return traj

    def advance(self, dt: float, voltage=None, activation=None, rtol: float | None = None):
        """Advance by dt [s] with the command held (zero-order hold); returns the new State."""
        from .response import advance
        state, adopt = advance(self, dt, voltage=voltage, activation=activation, rtol=rtol)
        if adopt:
            self.state = state
        return state

    def modes(self, count: int | None = None):
        """The undamped modes at the current state (frequencies [Hz] ascending, shapes)."""
        from .response import modes
        return modes(self, count)

    def linearize(self):
        """scipy.signal.StateSpace from the commanded voltages to the strokes, about now."""
        from .response import linearize
        return linearize(self)
