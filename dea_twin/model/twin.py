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

The hardware around the array (MODEL.md 12: amplifier, sensors, faults; docs/DYNAMICS.md)
is ``twin.hardware`` (the scene's keys; with every key off no path does any of it),
``twin.sensors`` (the one random stream) and ``twin.events`` (every fault as it appears,
breakdown and pull-in); a State carries ``amplifier_output``, ``measured_capacitance``
and ``measured_stroke``. What the twin does through it is dea_twin/model/rig.py.

The Twin is a facade over modules of their own: the command (command.py), the
reference and its cold start (coldstart.py), the branch followed, its snap-throughs
and folds (branch.py), the state record (state.py), the twin's time state
(clock.py) and the time response (response.py, simulate.py, modes.py, linearize.py).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from . import branch, rig
from .coldstart import solve_reference
from .clock import Clock
from .command import Command, as_coordinates, as_values
from .errors import EquilibriumError, SceneError
from .geometry import BLOCK, Q_GY, Geometry
from .linearize import linearize
from .modes import Modes, modes
from .faults import Event
from .hardware import HARDWARE_KEYS
from .response import advance
from .sensors import Sensors
from .scene import Scene, shown
from .simulate import Trajectory, simulate
from .state import SnapThrough, State, new_state
from .trust_region import SolveResult
from .static import SolveOptions, StaticSolver
from .system import System

__all__ = ['SnapThrough', 'State', 'Twin']


class Twin:
    """A DEA array with a current verified equilibrium.

    scene: a validated :class:`Scene`. max_step: the solver's initial trust radius (RMS
    over taxels), in units of the mean l_DE0. Raises :class:`EquilibriumError` when the
    reference state (c) cannot be solved.

    The twin owns the one seam every path goes through: ``system`` (the physics of the
    scene, :class:`~dea_twin.model.system.System`), ``options`` (one
    :class:`~dea_twin.model.static.SolveOptions`) and ``solver`` (the
    :class:`~dea_twin.model.static.StaticSolver`); :meth:`solve` is the one call. Its
    time state is ``clock`` (:class:`~dea_twin.model.clock.Clock`, one per System).
    """

    def __init__(self, scene: Scene, *, max_step: float = 0.25):
        if not isinstance(scene, Scene):
            raise TypeError(f'scene must be a dea_twin.Scene, got {type(scene).__name__}')
        if isinstance(max_step, (bool, np.bool_)) or not isinstance(max_step, numbers.Real) or (
                not (math.isfinite(max_step) and max_step > 0)):
            raise SceneError(f'Twin max_step={shown(max_step)} must be a finite number > 0 '
                             '(the initial trust radius, in units of l_DE0)')
        self.solver = StaticSolver()
        self.sensors: Sensors | None = None   # the sensors' stream (a scene with hardware)
        self._events: list[Event] = []
        self.snap_throughs: list[SnapThrough] = []   # every snap-through, oldest first
        self._set_scene(scene, max_step)
        self.reference = self._reference(None)
        self.state = self.reference
        if self.hardware.active:
            self.state, events = rig.first_state(self)
            self._events.extend(events)

    def _set_scene(self, scene: Scene, max_step: float) -> None:
        """The physics, options, move yardsticks (:func:`branch.move_scale`) and clock
        (:class:`~dea_twin.model.clock.Clock`: one per System) of ``scene``."""
        self.system = System(scene)
        self.options = SolveOptions.of(scene, max_step)
        self._move_scale = branch.move_scale(self.system)
        self.clock = Clock(self.system)
        self.hardware, self.sensors = rig.parts(scene, self.sensors)

    @property
    def events(self) -> tuple[Event, ...]:
        """Every :class:`~dea_twin.model.faults.Event` since the twin was built, in time
        order (MODEL.md 12): the faults in force when it was built (at t = 0), each fault as
        it appears (in a time response, or added live by :meth:`reconfigure`, at its
        time), every breakdown and pull-in. The snap-throughs are ``snap_throughs``."""
        return tuple(self._events)

    @property
    def scene(self) -> Scene:
        return self.system.scene

    @property
    def geometry(self) -> Geometry:
        return self.system.geometry

    @property
    def max_step(self) -> float:
        return self.options.max_step

    # -- commands (the branch followed: dea_twin/model/branch.py) ---------------------
    def update(self, activation: Sequence[float] | None = None,
               voltage: Sequence[float] | None = None) -> State:
        """Solve the state for one command, warm-started from the current state.

        Give exactly one of ``activation`` (N values in [0, 1]) or ``voltage``
        (N values in [0, max_voltage] V). Raises CommandError (PullInError) on a bad
        command, before any solve. Returns the new State; when it is not ``ok``,
        ``self.state`` is left unchanged.
        """
        return self.follow(self.command(activation, voltage))

    def follow(self, activation: np.ndarray | Command, voltage: np.ndarray | None = None
               ) -> State:
        """:meth:`update` for a command that :meth:`command` has validated already.

        activation: the :class:`~dea_twin.model.command.Command`, or its (N,)
        activations with voltage (N,) [V] or None. The ROS node validates each command
        as it arrives and solves only the newest, so it calls this and not ``update``
        (no second validation). A snap-through on the way is recorded in ``events``;
        a failed solve names the fold where the branch ends (status FOLD).
        """
        a, v = activation if isinstance(activation, Command) else (activation, voltage)
        if self.hardware.active:    # through the hardware (dea_twin/model/rig.py)
            new, snap, adopt = rig.follow(self, a, v, self._move_scale)
        else:
            new, snap, adopt = branch.follow(self.solve, self.state, self.reference, a, v,
                                             self._move_scale,
                                             self.scene.full_activation_voltage)
        if adopt:
            self._take(new, snap)
        return new

    def _adopt(self, new: State, cause: Callable[[], str], path) -> State:
        """Make the verified ``new`` (reached along ``path``) the current state, recording a
        snap-through if one happened (:func:`branch.adopt_state`)."""
        state, snap = branch.adopt_state(self.state, new, cause, path, self._move_scale)
        return self._take(state, snap)

    def _take(self, state: State, snap: SnapThrough | None) -> State:
        if snap is not None:
            self.snap_throughs.append(snap)
        self.state = state
        return state

    def command(self, activation=None, voltage=None) -> Command:
        """Validate a command for a static solve: the
        :class:`~dea_twin.model.command.Command` (it unpacks as (activation (N,),
        voltage (N,) or None)); CommandError, or PullInError when s a_i >= 1."""
        return Command.of(self.system.scene, activation, voltage, static=True)

    def solve(self, activation: np.ndarray, q0: np.ndarray, voltage=None, *,
              options: SolveOptions | None = None, system: System | None = None) -> State:
        """Solve for activations (N,) from q0 (n,) without changing the twin: the one seam.

        options: instead of the twin's (e.g. another fidelity or tolerance); system:
        instead of the twin's (a scene on the way of a reconfigure). The options'
        ``fidelity`` picks the model (dea_twin/model/fidelity.py); only 'full',
        'reduced' and 'auto' can return a verified (``ok``) state.
        """
        system = system or self.system
        a = as_values(activation, system.scene.n, 'activation')
        q0 = as_coordinates(q0, system.n)
        reference = getattr(self, 'reference', None)
        result = self.solver.solve_command(system, a, voltage, q0, options or self.options,
                                           reference_q=None if reference is None or system
                                           is not self.system else reference.q)
        return self._state(result, a, voltage, system, reference)

    def _state(self, result: SolveResult, activation, voltage, system: System,
               reference: State | None) -> State:
        """A State from a solve, at the current simulated time; strokes are measured from
        ``reference`` (the reference state (c); None while it is being solved)."""
        now = getattr(self, 'state', None)
        return new_state({'q': result.x, 'activation': activation, 'voltage': voltage,
                          'result': result, 'geometry': system.geometry,
                          't': 0.0 if now is None else now.t,
                          'reference_y': (reference.reference_y if reference is not None
                                          else result.x[Q_GY::BLOCK].copy())})

    def reset(self) -> State:
        """Back to the reference state (c): at rest, relaxed, uncharged, at the current
        simulated time (a clock never runs back). Returns the new state."""
        self.state = replace(self.reference, t=self.state.t)
        if self.hardware.active:
            self.state = rig.at_rest(self, self.state)
        return self.state

    # -- configuration (the reference: dea_twin/model/coldstart.py) -------------------
    def _reference(self, q0: np.ndarray | None) -> State:
        """State (c) of the twin's system: warm from q0 (n,), or the cold start (None)."""
        return solve_reference(self.system, self.solver, self.options, q0)

    def reconfigure(self, **overrides: Any) -> State:
        """Change scene keys, re-solve the reference and then the current command.

        With the same number of taxels the new reference is warm-started from the
        old one (a parameter change is followed continuously, as on hardware, the
        change walked along :func:`branch.scene_path`); otherwise it is a cold start.
        The new state is an equilibrium at rest at the current simulated time, and the
        twin's clock starts anew on the new System. On any error the twin is left as
        it was. A twin in time takes a change of hardware keys alone
        (:data:`~dea_twin.model.hardware.HARDWARE_KEYS`: amplifier, sensors, faults,
        breakdown field) where it is instead: its motion goes on (:meth:`_rewire`).
        """
        scene = self.scene.replace(**overrides)
        if overrides and set(overrides) <= HARDWARE_KEYS and scene.dynamics != 'static':
            return self._rewire(scene)
        old = (self.system, self.options, self.reference, self.state, self._move_scale,
               self.clock, self.hardware, self.sensors)
        old_faults = rig.faults_in_force(self)
        old_scene, old_state = self.scene, self.state
        same = scene.n == old_scene.n
        try:
            self._set_scene(scene, self.max_step)
            if same:
                try:
                    self.reference = self._reference(old[2].q)
                except EquilibriumError:
                    self.reference = self._reference(None)
                voltage, activation = rig.given(old_state, old_scene)   # not the drive
                a, v = (self.command(voltage=voltage) if voltage is not None
                        else self.command(activation=activation))
            else:
                self.reference = self._reference(None)
                a, v = np.zeros(scene.n), None
            if self.hardware.active:
                a, v, memory, drive = rig.static_drive(self, a, v, old_state if same else None)
            new = self.reference
            if np.any(a):
                # Followed from the current state, so the path matters (hysteresis).
                new = self.solve(a, old_state.q if same else self.reference.q, voltage=v)
                if not new.ok and same:
                    new = self.solve(a, self.reference.q, voltage=v)
                if not new.ok:
                    raise EquilibriumError(f'commanded state not solved after reconfigure: '
                                           f'{new.message}', new.result)
            if same:
                cause = lambda: ', '.join(f'{k}={val!r}' for k, val in overrides.items())  # noqa: E731
                self._adopt(new, cause, branch.scene_path(
                    self.solve, old_scene, self.scene, overrides, a, v, self.options,
                    self.reference))
                if not np.any(a):
                    self.reference = self.state    # the reference itself may have snapped
            else:
                self.state = new
        except Exception:
            (self.system, self.options, self.reference, self.state, self._move_scale,
             self.clock, self.hardware, self.sensors) = old
            raise
        if self.state.t != old_state.t:
            # The re-solved equilibrium, at rest, at the current simulated time.
            self.state = replace(self.state, t=old_state.t)
        if self.hardware.active:
            self.state, events = rig.settled(self, self.state, memory, drive, old_faults)
            self._events.extend(events)
        return self.state

    def _rewire(self, scene: Scene) -> State:
        """Take ``scene``, which differs from the twin's in hardware keys only, without
        leaving the motion: the same q, q', e, Q and stepper memory at the same time, the
        amplifier caught up to now under the new keys,
        the faults the change adds in force now appearing as Events now, those set for a
        later time at their time (a fault injected live, as on a running rig)."""
        old = (self.system, self.options, self._move_scale, self.clock, self.hardware,
               self.sensors)
        old_faults = rig.faults_in_force(self)
        try:
            self._set_scene(scene, self.max_step)
        except Exception:
            (self.system, self.options, self._move_scale, self.clock, self.hardware,
             self.sensors) = old
            raise
        geometry = self.system.geometry
        self.reference = replace(self.reference, geometry=geometry)
        self.state = replace(self.state, geometry=geometry)
        if not self.hardware.active:
            self.state = replace(self.state, amplifier=None, measured=None, hardware=None)
            return self.state
        self.state, events = rig.rewired(self, old_faults)
        self._events.extend(events)
        return self.state

    # -- the time response (MODEL.md 10; dea_twin/model/response.py) -------------------
    def simulate(self, t, voltage=None, activation=None, rtol: float | None = None
                 ) -> Trajectory:
        """The time response to a command held from the current state: a
        :class:`~dea_twin.model.simulate.Trajectory` at the output times t (T,) [s] after
        now. The twin ends in the last good state (``state.t`` advances)."""
        traj, last = simulate(self, t, voltage=voltage, activation=activation, rtol=rtol)
        if last is not None:
            self.state = last
        self._events.extend(traj.events)
        return traj

    def advance(self, dt: float, voltage=None, activation=None, rtol: float | None = None
                ) -> State:
        """Advance by dt [s] with the command held (zero-order hold); returns the new State.
        What a chain of calls carries (the held command, where the integrator is) is
        the twin's ``clock``; through the hardware (its amplifier, a fault or a breakdown
        field on) the chain goes on the same way, stretch by stretch of the drive
        (:func:`dea_twin.model.rig.advance`)."""
        if self.hardware.in_time:
            state, adopt, events = rig.advance(self, dt, voltage=voltage,
                                               activation=activation, rtol=rtol)
        else:
            state, adopt, events = advance(self, dt, voltage=voltage, activation=activation,
                                           rtol=rtol)
            if adopt and self.hardware.active:     # the sensors alone: the State measured
                state = rig.measured(self, state)
                self.clock.hold.state = state    # the hold still recognises its own State
        if adopt:
            self.state = state
        if events:
            self._events.extend(events)
        return state

    def modes(self, count: int | None = None) -> Modes:
        """The undamped modes at the current state (frequencies [Hz] ascending, shapes)."""
        return modes(self, count)

    def linearize(self):
        """scipy.signal.StateSpace from the commanded voltages to the strokes, about now."""
        return linearize(self)
