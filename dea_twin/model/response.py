"""The time response of a twin: one integration from its state, ``advance``, the level.

    dsys, level, y0, raw, final, opts = run(twin, t_rel, u, is_voltage, rtol)
    state, adopt = advance(twin, dt, voltage=[0, 3000, 0])    # one time_step, held

The layer between :class:`~dea_twin.model.twin.Twin` and the physics
(:mod:`dea_twin.model.dynamics`) and stepper (:mod:`dea_twin.model.integrator`):
the checks of a call (times, dt, rtol, the instantaneous pull-in), the level a call
runs at, the stroke scale its rtol is relative to, one integration from the twin's
state (:func:`run`, which :func:`dea_twin.model.simulate.simulate` builds a
Trajectory of) and the zero-order-hold step of a node (:func:`advance`, whose memory
is the twin's :class:`~dea_twin.model.clock.Clock`). The modes and the linearisation
are dea_twin/model/modes.py and linearize.py.

Levels (scene key ``dynamics``): 'inertial' integrates the full equations;
'quasi_static' neglects M and D; 'static' (the default, where a command is answered
by its equilibrium at once) is simulated as 'inertial' with the scene's terms (a
time response was asked for; with every term off that is the undamped array);
'auto' picks 'quasi_static' when every electrode has a resistance and inertia's
share of the response to the slowest charging, 1 / (omega_1 min R_i C_i) (omega_1 the
lowest mode), is below rtol, else 'inertial'.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import replace

import numpy as np

from .clock import Hold, held_voltage, initial_state
from .command import Command, as_floats, as_values
from .dynamics import INERTIAL, QUASI_STATIC, DynamicSystem, DynState, lumped_mass, state_terms
from .errors import CommandError, PullInError, SceneError
from .faults import Event
from .modes import modes
from .scene import KEY_BY_NAME, shown
from .integrator import (BRANCH_LOST, MAX_STEPS, OK, PULL_IN, IntegratorOptions,
                         StepperMemory, charge_target, integrate, segment_state)
from .state import State
from .trust_region import SolveResult
from .status import Status

# Smallest stroke scale of a call, relative to L_ref (a command that moves nothing).
STROKE_FLOOR = 1e-4
# Output times x coordinates n of one simulate() call, at most. A Trajectory and the
# integrator's output arrays hold ~45 floats per output time and coordinate-sized row
# (measured: ~1.1 kB per output time at N = 3, n = 25), so 2^22 is ~190 MB: 167 772
# times at N = 3, 4 670 at N = 100. Beyond it a call is refused before any work
# (10^7 times at N = 3 needed > 8 GB); split it into several calls.
MAX_OUTPUT_VALUES = 1 << 22
# The smallest rtol of a call: the floor of the scene key dynamics_rtol (one floor).
RTOL_FLOOR = KEY_BY_NAME['dynamics_rtol'].bounds[0]


def dynamic_system(system) -> DynamicSystem:
    """A new DynamicSystem of a static System (for a System without a twin; a twin's
    own, built once and owned by its clock, is ``twin.clock.dynamic``)."""
    return DynamicSystem(system)


# -- commands and levels ------------------------------------------------------------------
def check_pull_in(twin, u: np.ndarray) -> None:
    """PullInError for a command that pulls a DE in at once: an ideal source (R = 0) whose
    activation leaves no instantaneous stiffness, 1 - s a + g <= 0 (g the DE branch)."""
    s = twin.scene
    if s.electromechanics == 'maxwell':
        return                  # no stiffness drop (the Maxwell pull-in is a fold: MODEL.md 11)
    sa = s.activation_drop * (u / s.full_activation_voltage) ** 2
    bad = (s.electrode_resistance == 0) & (1.0 - sa + s.de_relaxation_strength <= 0)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise PullInError(f'taxel {i + 1}: voltage {float(u[i]):.6g} V gives s*a = {sa[i]:.3g}, '
                          f'the DE would lose all its instantaneous stiffness '
                          f'(1 - s a + g = {1 - sa[i] + s.de_relaxation_strength[i]:.3g} <= 0)')


def level_of(twin, rtol: float) -> str:
    """The level a simulation runs at (see the module docstring)."""
    lv = twin.scene.dynamics
    if lv == 'static':
        return 'inertial'
    if lv != 'auto':
        return lv
    dsys = twin.clock.dynamic
    if not np.all(dsys.R > 0):
        return 'inertial'
    if not np.all(dsys.mass > 0):
        return 'quasi_static'           # a massless coordinate: inertial cannot step it
    f1 = float(modes(twin, count=1).frequencies[0])
    rc = float(np.min(dsys.R * dsys.capacitance(twin.state.q)))
    return 'quasi_static' if f1 > 0 and 1.0 / (2 * np.pi * f1 * rc) <= rtol else 'inertial'


def max_output_times(n: int) -> int:
    """The most output times one simulate() call takes for n coordinates (MAX_OUTPUT_VALUES)."""
    return max(1, MAX_OUTPUT_VALUES // max(n, 1))


def check_output_count(count: int, n: int, what: str = 'simulate') -> None:
    """CommandError when ``count`` output times exceed :func:`max_output_times` of n."""
    cap = max_output_times(n)
    if count > cap:
        raise CommandError(f'{what}: {count} output times is more than {cap}, the most one call '
                           f'takes for n = {n} coordinates (output times x n <= '
                           f'{MAX_OUTPUT_VALUES}, ~45 B each); split it into several calls')


def check_times(t, n: int = 1) -> np.ndarray:
    """The output times (T,) [s] after now as floats; CommandError naming the problem.
    n: the coordinates of the system (the cap on T, :func:`check_output_count`)."""
    size = getattr(t, 'size', None) if isinstance(t, np.ndarray) else (
        len(t) if isinstance(t, (list, tuple, range)) else None)
    if size is not None:
        check_output_count(size, n)         # before a copy of a huge list is made
    t = as_floats(t, 'times')
    if t.ndim == 0:
        t = t.reshape(1)
    if t.ndim != 1 or t.size == 0:
        raise CommandError(f'times must be a non-empty 1-D array, got shape {t.shape}')
    if not np.all(np.isfinite(t)):
        raise CommandError('times must be finite')
    if t[0] < 0:
        raise CommandError(f'times must be >= 0 (after now), got {float(t[0])!r} s')
    if t.size > 1 and not np.all(np.diff(t) > 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise CommandError(f'times must be increasing: t[{k + 1}] = {float(t[k + 1])!r} s '
                           f'follows t[{k}] = {float(t[k])!r} s')
    if t[-1] <= 0:
        raise CommandError('the last time must be > 0')
    return t


def check_dt(dt) -> float:
    """advance()'s dt [s] as a float: one finite number > 0 (a list, text or a bool is a
    CommandError naming dt, not the times of simulate())."""
    if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, numbers.Real) or not (
            math.isfinite(dt) and dt > 0):
        raise CommandError(f'dt={shown(dt)} must be one finite number > 0 [s]')
    return float(dt)


def check_rtol(rtol, scene) -> float:
    """rtol as a float in [RTOL_FLOOR, 1) (None: the scene's dynamics_rtol)."""
    rtol = scene.dynamics_rtol if rtol is None else rtol
    if isinstance(rtol, (bool, np.bool_)) or not isinstance(rtol, numbers.Real) or not (
            math.isfinite(rtol) and RTOL_FLOOR <= rtol < 1):
        raise CommandError(f'rtol={shown(rtol)} must be a number in [{RTOL_FLOOR:g}, 1) (the '
                           'floor of the scene key dynamics_rtol)')
    return float(rtol)


def stroke_scale(twin, u: np.ndarray, is_voltage: bool, dsys: DynamicSystem) -> float:
    """The stroke size rtol is relative to: the largest of the current stroke and the
    static stroke of the command (its settled answer), floored at STROKE_FLOOR L_ref."""
    st = twin.state
    scale = float(np.max(np.abs(st.stroke)))
    clock = twin.clock      # the command's settled answer (from the first state it met)
    target = clock.target(u)
    if target is None:
        s = twin.scene
        a = (u / s.full_activation_voltage) ** 2
        target = 0.0
        if np.all(s.activation_drop * a < 1):
            ans = twin.solve(a, st.q, voltage=u if is_voltage else None)
            if ans.ok:
                target = float(np.max(np.abs(ans.stroke)))
        elif s.electromechanics != 'maxwell' and (dsys.law == 'linear'
                                                   or not dsys.has_branches):
            # Beyond the static pull-in: the instantaneous answer (branches held), which
            # the instantaneous stiffness (1 - s a + g) k_DE carries.
            e = st.internal if st.internal is not None else dsys.relaxed(st.q)
            r = twin.solver.solve(twin.system, dsys.energy(a, e), st.q,
                                  twin.options.replace(fidelity='full'))
            if r.ok:
                target = float(np.max(np.abs(r.x[dsys.stroke_index] - st.reference_y)))
        clock.keep_target(u, target)
    return max(scale, target, STROKE_FLOOR * dsys.scaling.length)


def _check_masses(mass: np.ndarray) -> None:
    """SceneError unless every lumped mass (n,) is > 0: the inertial level needs M^-1."""
    if np.any(mass <= 0):
        raise SceneError("dynamics 'inertial' needs every lumped mass > 0 (de_mass, "
                         "silicone_mass, spacer_mass, spacer_inertia); use 'quasi_static'")


def check_dynamics(scene) -> None:
    """SceneError when the scene's ``dynamics`` cannot be stepped: 'inertial', or 'auto'
    with an electrode of R = 0 (it then runs inertial, :func:`level_of`), with a lumped
    mass of 0. Pure (no system is built): the ROS node's start-up and live parameter
    checks use it, so a change is refused rather than every step failing after it."""
    if scene.dynamics == 'inertial' or (
            scene.dynamics == 'auto' and not np.all(scene.electrode_resistance > 0)):
        _check_masses(lumped_mass(scene))


def level_code(level: str, dsys: DynamicSystem) -> int:
    if level == 'inertial':
        _check_masses(dsys.mass)
        return INERTIAL
    return QUASI_STATIC


def state_of(twin, dsys: DynamicSystem, y: DynState, u: np.ndarray, is_voltage: bool,
             steps: int, newton: int, wall: float, message: str) -> State:
    """A twin State from a DynState (the time response's state; ok: integrated to time)."""
    C, v_de, a, V = state_terms(dsys, y.q, y.Q, y.e, u)
    sc = dsys.scaling
    message = f'a state in time, t = {y.t:.9g} s, not a static equilibrium ({message})'
    result = SolveResult(x=y.q, converged=True, stable=True, status=Status.INTEGRATED,
                         message=message, iterations=steps, residual=float('nan'),
                         error_estimate=float('nan'), energy=V,
                         evaluations=newton, solve_time=wall, stiffness_scale=sc.stiffness)
    ref = twin.reference
    crossed = np.full(len(y.Q), np.nan) if y.crossed is None else np.array(y.crossed)
    return State(q=y.q, activation=a, voltage=u.copy() if is_voltage else None, result=result,
                 geometry=twin.geometry, reference_y=ref.reference_y, t=y.t,
                 velocity=y.v, internal=y.e, charge=np.where(dsys.R > 0, y.Q, C * u),
                 stepper_memory=(crossed, float(y.h)), amplifier=u)


def run(twin, t_rel: np.ndarray, u: np.ndarray, is_voltage: bool, rtol: float, options=None,
        overshoot: bool = False, memory=None):
    """One integration from twin.state with the electrode voltages u (N,) [V] held, to
    the output times t_rel (T,) [s] after now: (dsys, level, y0 the DynState it started
    from, the integrator's raw output, its final DynState, the IntegratorOptions).
    options: instead of the ones of rtol and the stroke scale; overshoot, memory: the
    integrator's (advance's chain). The twin is not changed."""
    dsys = twin.clock.dynamic
    level = level_of(twin, rtol)
    code = level_code(level, dsys)
    check_pull_in(twin, u)
    y0 = initial_state(twin, dsys)
    old = held_voltage(twin)
    changed = old != u
    if np.any(changed & ~(dsys.R > 0)):
        # a new command on an ideal source is a step of the DE voltage, a jump in the
        # mechanics' input: the steps start small again. Behind an electrode resistance
        # the charge is continuous (only Q' jumps), so the kept step size stands and the
        # error control cuts it where needed: a controller that changes its command every
        # step pays for its steps, not for a restart each time (docs/BENCHMARKS.md, the
        # 'changing' phase of the node's step path, with its error against rtol 1e-9)
        y0 = replace(y0, h=0.0)
    # An ideal source sets the DE voltage at once: its work is the jump of V at q0.
    a_old = dsys.activation(dsys.de_voltage(y0.q, y0.Q, old))
    a_new = np.where(dsys.R > 0, a_old, dsys.activation(u))
    jump = (0.0 if np.array_equal(a_new, a_old)
            else dsys.potential(y0.q, a_new, y0.e) - dsys.potential(y0.q, a_old, y0.e))
    y0 = replace(y0, dissipated=0.0, work=jump)
    if options is None:
        options = IntegratorOptions(rtol=rtol,
                                    stroke_scale=stroke_scale(twin, u, is_voltage, dsys))
    raw, final = integrate(dsys, y0, y0.t + t_rel, u, code, options, overshoot=overshoot,
                           memory=memory)
    return dsys, level, y0, raw, final, options


def status_of(raw, level: str, dsys: DynamicSystem) -> tuple[bool, Status, str]:
    if raw.code == OK:
        return True, Status.INTEGRATED, (f'{level} response integrated to the last output time '
                                        f'({raw.steps} steps)')
    if raw.code == PULL_IN:
        why = ('the Hessian of its enthalpy Pi + W at its present voltage is no longer '
               'positive definite (the Maxwell pull-in, MODEL.md 11)' if dsys.maxwell else
               'its DE lost all its stiffness (1 - s a + g exp(-(t - t_1)/tau) <= 0)')
        return False, Status.PULL_IN, (f'pull-in of taxel {raw.event_taxel + 1} at '
                                       f't = {raw.event_time:.9g} s: {why}; '
                                       f'no state after it is returned')
    if raw.code == BRANCH_LOST:
        return False, Status.FOLD, (f'the quasi-static branch ends at t = {raw.event_time:.9g} s '
                                    f'(the tangent of V + W is no longer positive definite)')
    if raw.code == MAX_STEPS:
        return False, Status.STEP_FAILED, 'step limit reached before the last output time'
    return False, Status.STEP_FAILED, (f'time step failed at t = {raw.event_time:.9g} s: no '
                                       f'step meets the error target')


def held(twin, voltage, activation, rtol) -> Hold | None:
    """advance()'s memory when this call repeats its last command on the same scene
    (the plain chain's and the hardware's, dea_twin/model/rig.py)."""
    hold = twin.clock.hold
    if hold is None or hold.system is not twin.system or hold.scene is not twin.scene:
        return None
    if (activation is None) == (voltage is None):
        return None                         # Command.of names the problem
    kind, given = ('voltage', voltage) if voltage is not None else ('activation', activation)
    if kind != hold.command.kind or (rtol is not None and rtol != hold.rtol) or (
            rtol is None and hold.rtol != twin.scene.dynamics_rtol):
        return None
    # the one check of a command's values (a fresh command meets it in Command.of):
    # text, None, a wrong length or NaN are a CommandError here too, never float()'s error
    values = as_values(given, twin.scene.n, kind)
    return hold if np.array_equal(values, hold.command.values) else None


def advance(twin, dt: float, voltage=None, activation=None, rtol: float | None = None):
    """One step of dt [s] with the command held (zero-order hold): (the new State (t = the
    old t + dt), adopt, the Events of the step (a pull-in)). A twin whose hardware acts in
    time steps through :func:`dea_twin.model.rig.advance` instead (the same chain through
    the hardware's stretches). For a node's timer: one call per time_step. After a pull-in or a
    failed step ``adopt`` is False and the State is the current one with ok False
    (status and message say what happened). The twin is not changed, but for its clock.

    A call that repeats the last command (same values, rtol and scene) reuses what the
    last one checked and derived (twin.clock.hold, a :class:`~dea_twin.model.clock.Hold`):
    the command, the level, the stroke scale and the options, and, when the twin
    adopted the last State, where the integrator is. The integrator's steps are its own
    (inertial level): the last one of a call ends at or past the call's end, the State
    is interpolated in it as ``simulate`` interpolates its outputs, and the next call
    goes on from that step's end (or, when its end is still inside the step, is
    interpolated in it at once). So a chain of calls takes the steps one ``simulate``
    over the same time would take."""
    t_rel = np.array([check_dt(dt)])
    hold = held(twin, voltage, activation, rtol)
    if hold is None:
        rtol = check_rtol(rtol, twin.scene)
        cmd = Command.of(twin.scene, activation, voltage)
        u = cmd.u
        memory = StepperMemory.new(twin.system.n, twin.scene.n)
        dsys, level, y0, raw, final, opts = run(twin, t_rel, u, cmd.is_voltage, rtol,
                                                overshoot=True, memory=memory)
        hold = Hold(system=twin.system, scene=twin.scene, command=cmd, rtol=rtol,
                    dsys=dsys, level=level, code=level_code(level, dsys), options=opts,
                    memory=memory,    # the charge target integrate() used:
                    charge_tol=charge_target(dsys, opts.rtol, y0.q, y0.Q, u))
        twin.clock.hold = hold
    else:
        dsys, level, u = hold.dsys, hold.level, hold.command.u
        tick = twin.state.t + t_rel[0]
        ours = hold.final is not None and twin.state is hold.state
        seg = hold.segment
        if ours and seg is not None and tick <= seg.t1:
            # inside the integrator's last step: interpolated, no integration
            q, v, e, Q = segment_state(seg, tick, dsys.n, dsys.N)
            y = DynState(t=float(tick), q=q, v=v, e=e, Q=Q, crossed=hold.final.crossed,
                         h=hold.final.h)
            state = state_of(twin, dsys, y, u, hold.command.is_voltage, 0, 0, 0.0,
                             f'{level} response, inside the last integrator step')
            hold.state = state
            return state, True, ()
        if ours:
            y0 = replace(hold.final, dissipated=0.0, work=0.0)
            if seg is not None:
                hold.memory.follow(seg)       # go on with the last step's end and rates
        else:
            hold.memory = StepperMemory.new(dsys.n, dsys.N)
            y0 = initial_state(twin, dsys)
            a_old = dsys.activation(dsys.de_voltage(y0.q, y0.Q, held_voltage(twin)))
            a_new = np.where(dsys.R > 0, a_old, dsys.activation(u))
            jump = (0.0 if np.array_equal(a_new, a_old)
                    else dsys.potential(y0.q, a_new, y0.e) - dsys.potential(y0.q, a_old, y0.e))
            y0 = replace(y0, dissipated=0.0, work=jump)
        if hold.charge_tol is None:
            hold.charge_tol = charge_target(dsys, hold.options.rtol, y0.q, y0.Q, u)
        raw, final = integrate(dsys, y0, np.array([tick]), u, hold.code, hold.options,
                               charge_tol=hold.charge_tol, overshoot=True, memory=hold.memory)
    tick_reached = len(raw.t) == 1 and (raw.code == OK or raw.segment is not None)
    if raw.code == PULL_IN and tick_reached:
        # the pull-in is past this call's end, inside the integrator's last step: this
        # state is good; the next call starts from it and meets the pull-in there
        raw.code, final, raw.segment = OK, None, None
    ok, status, message = status_of(raw, level, dsys)
    if ok:
        mem = final if final is not None else DynState(
            t=0.0, q=raw.q[0], v=raw.v[0], e=raw.e[0], Q=raw.Q[0],
            crossed=twin.state.stepper_memory[0] if twin.state.stepper_memory else None,
            h=hold.options.first_step or 0.0)
        y = DynState(t=float(raw.t[0]), q=raw.q[0].copy(), v=raw.v[0].copy(),
                     e=raw.e[0].copy(), Q=raw.Q[0].copy(), crossed=mem.crossed, h=mem.h)
        state = state_of(twin, dsys, y, u, hold.command.is_voltage, raw.steps,
                         raw.newton_iterations, raw.wall_time, message)
        hold.state = state
        # where the integrator is: past the call's end (overshoot) or at it
        hold.final = final if raw.segment is not None else (y if final is not None else None)
        hold.segment = raw.segment
        return state, True, ()
    hold.state = hold.final = hold.segment = None
    return failed(twin, status, message), False, _pull_in_events(raw)


def failed(twin, status: Status, message: str) -> State:
    """twin.state flagged with a failed step's status and message (not adopted)."""
    st = twin.state
    return replace(st, result=replace(st.result, converged=False, status=status,
                                      message=message))


def _pull_in_events(raw) -> tuple:
    if raw.code != PULL_IN:
        return ()
    return (Event(float(raw.event_time), int(raw.event_taxel) + 1, 'pull_in'),)
