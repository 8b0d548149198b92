"""The time response of a twin: ``simulate``, ``advance``, ``modes`` and ``linearize``.

    traj = twin.simulate(np.linspace(0, 0.05, 501), voltage=[0, 3000, 0])
    traj.ok, traj.t, traj.stroke, traj.voltage, traj.current
    twin.state.t                        # 0.05: the twin ends in the last state
    m = twin.modes()                    # m.frequencies [Hz], m.shapes (n, m)
    sys = twin.linearize()              # scipy.signal.StateSpace, voltages -> strokes

These are the thin layer between :class:`~dea_twin.model.twin.Twin` and the physics
(:mod:`dea_twin.model.dynamics`) and stepper (:mod:`dea_twin.model.integrator`).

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
import weakref
from dataclasses import dataclass, field, replace

import numpy as np

from .activation import as_command, as_floats, check_activation, voltage_command
from .dynamics import (INERTIAL, QUASI_STATIC, DynamicSystem, DynState, lumped_mass, outputs,
                       state_terms)
from .errors import CommandError, PullInError, SceneError
from .geometry import BLOCK, Q_GX, Q_GY, Q_TH
from .scene import KEY_BY_NAME, shown
from .integrator import (BRANCH_LOST, MAX_STEPS, OK, PULL_IN, IntegratorOptions,
                         StepperMemory, integrate, segment_state)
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

# Each system's settled strokes per command (the stroke scale rtol is relative to).
_TARGETS: 'weakref.WeakKeyDictionary' = weakref.WeakKeyDictionary()
# advance()'s memory per twin (:class:`_Hold`): a node steps one command many times.
_HOLDS: 'weakref.WeakKeyDictionary' = weakref.WeakKeyDictionary()


def dynamic_system(system) -> DynamicSystem:
    """The DynamicSystem of a static System (built once per System, and owned by it:
    :attr:`System.dynamic`). A weak-key table from System to DynamicSystem kept every old
    System alive, as each value holds its key: a node reconfigured live grew by ~28 kB
    per change (216 -> 292 MB in 120 s of parameter changes, issue 18)."""
    return system.dynamic


@dataclass(frozen=True)
class Trajectory:
    """A time response at the output times (cf. scipy's OdeResult). SI units.

    t (T,) [s] absolute time (twin.state.t is the time of the last one); G (T, N, 2),
    theta (T, N), stroke (T, N) [m] (relative to the reference (c)); q, velocity (T, n);
    voltage (T, N) the DE voltages v_i [V]; command (N,) the held u [V]; charge (T, N)
    [C]; capacitance (T, N) [F]; current (T, N) [A] into each taxel; activation (T, N);
    internal (T, N, 4) e_j [m]. Energies (T,) [J]: kinetic, potential (V + W),
    dissipated and work (by the sources through the activation, MODEL.md 10; both since
    the start of this call); energy_residual = kinetic + potential + dissipated - work
    - (kinetic + potential at the start, before the command): 0 for the exact response,
    so it is the integration's energy error, negative where the scheme's numerical
    damping takes energy that ``dissipated`` does not count (docs/DYNAMICS.md). ok:
    every requested time was reached without a pull-in or failure; otherwise the arrays stop at the last good output time and status /
    message / event_time say why and when.
    """

    t: np.ndarray
    q: np.ndarray = field(repr=False)
    G: np.ndarray = field(repr=False)
    theta: np.ndarray = field(repr=False)
    stroke: np.ndarray = field(repr=False)
    velocity: np.ndarray = field(repr=False)
    voltage: np.ndarray = field(repr=False)
    command: np.ndarray = field(repr=False)
    charge: np.ndarray = field(repr=False)
    capacitance: np.ndarray = field(repr=False)
    current: np.ndarray = field(repr=False)
    activation: np.ndarray = field(repr=False)
    internal: np.ndarray = field(repr=False)
    kinetic: np.ndarray = field(repr=False)
    potential: np.ndarray = field(repr=False)
    dissipated: np.ndarray = field(repr=False)
    work: np.ndarray = field(repr=False)
    energy_residual: np.ndarray = field(repr=False)
    ok: bool
    status: Status
    message: str
    level: str
    event_time: float | None = None     # time of a pull-in or failure [s]
    event_taxel: int | None = None      # the taxel (1-based) of a pull-in
    rtol: float = 1e-4
    stroke_scale: float = 0.0           # [m] the size rtol is relative to
    steps: int = 0
    rejected: int = 0
    newton_iterations: int = 0
    wall_time: float = 0.0

    @property
    def energy(self) -> dict[str, np.ndarray]:
        """The energy terms by name (T,) [J]."""
        return {'kinetic': self.kinetic, 'potential': self.potential,
                'dissipated': self.dissipated, 'work': self.work,
                'residual': self.energy_residual}


@dataclass(frozen=True)
class Modes:
    """The undamped linearisation K phi = omega^2 M phi at a state (K: Hessian of V + W
    in q with e held). frequencies (m,) [Hz] ascending; shapes (n, m) M-orthonormal
    columns; ok False when K is not positive definite there (a negative eigenvalue
    gives a negative 'frequency', -sqrt(-lambda) / 2 pi)."""

    frequencies: np.ndarray
    shapes: np.ndarray = field(repr=False)
    ok: bool = True
    message: str = ''


# -- commands and levels ------------------------------------------------------------------
def electrode_command(twin, voltage=None, activation=None) -> tuple[np.ndarray, bool]:
    """The held electrode voltages u (N,) [V] of a command, and whether it was a voltage.
    An activation a is the voltage V_full sqrt(a) (MODEL.md 10)."""
    s = twin.scene
    if (activation is None) == (voltage is None):
        raise CommandError('give exactly one of activation= or voltage=')
    if voltage is not None:
        return voltage_command(voltage, s)[0], True
    a = check_activation(activation, s)
    return s.full_activation_voltage * np.sqrt(a), False


def check_pull_in(twin, u: np.ndarray) -> None:
    """PullInError for a command that pulls a DE in at once: an ideal source (R = 0) whose
    activation leaves no instantaneous stiffness, 1 - s a + g <= 0 (g the DE branch)."""
    s = twin.scene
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
    dsys = dynamic_system(twin.system)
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


def _check_times(t, n: int = 1) -> np.ndarray:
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


def _check_dt(dt) -> float:
    """advance()'s dt [s] as a float: one finite number > 0 (a list, text or a bool is a
    CommandError naming dt, not the times of simulate())."""
    if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, numbers.Real) or not (
            math.isfinite(dt) and dt > 0):
        raise CommandError(f'dt={shown(dt)} must be one finite number > 0 [s]')
    return float(dt)


def _check_rtol(rtol, scene) -> float:
    """rtol as a float in [RTOL_FLOOR, 1) (None: the scene's dynamics_rtol)."""
    rtol = scene.dynamics_rtol if rtol is None else rtol
    if isinstance(rtol, (bool, np.bool_)) or not isinstance(rtol, numbers.Real) or not (
            math.isfinite(rtol) and RTOL_FLOOR <= rtol < 1):
        raise CommandError(f'rtol={shown(rtol)} must be a number in [{RTOL_FLOOR:g}, 1) (the '
                           'floor of the scene key dynamics_rtol)')
    return float(rtol)


# -- the twin's state in time ---------------------------------------------------------------
def initial_state(twin, dsys: DynamicSystem) -> DynState:
    """The DynState of twin.state: a static state is at rest, relaxed and charged to its
    command."""
    st = twin.state
    q = np.array(st.q, dtype=float)
    v = np.zeros(dsys.n) if st.velocity is None else np.array(st.velocity, dtype=float)
    e = dsys.relaxed(q) if st.internal is None else np.array(st.internal, dtype=float)
    if st.charge is None:
        v_de = (st.voltage if st.voltage is not None
                else twin.scene.full_activation_voltage * np.sqrt(st.activation))
        Q = dsys.capacitance(q) * np.asarray(v_de, dtype=float)
    else:
        Q = np.array(st.charge, dtype=float)
    mem = st.stepper_memory          # (pull-in crossing times (N,), next step [s]) or None
    crossed, h = (mem[0].copy(), mem[1]) if mem is not None else (None, 0.0)
    return DynState(t=float(st.t), q=q, v=v, e=e, Q=Q, crossed=crossed, h=h)


def _stroke_scale(twin, u: np.ndarray, is_voltage: bool, dsys: DynamicSystem) -> float:
    """The stroke size rtol is relative to: the largest of the current stroke and the
    static stroke of the command (its settled answer), floored at STROKE_FLOOR L_ref."""
    st = twin.state
    scale = float(np.max(np.abs(st.stroke)))
    key = u.tobytes()       # the command's settled answer (from the first state it met)
    cache = _TARGETS.setdefault(dsys, {})
    target = cache.get(key)
    if target is None:
        s = twin.scene
        a = (u / s.full_activation_voltage) ** 2
        target = 0.0
        if np.all(s.activation_drop * a < 1):
            ans = twin.solve(a, st.q, voltage=u if is_voltage else None)
            if ans.ok:
                target = float(np.max(np.abs(ans.stroke)))
        else:
            # Beyond the static pull-in: the instantaneous answer (branches held), which
            # the instantaneous stiffness (1 - s a + g) k_DE carries.
            e = st.internal if st.internal is not None else dsys.relaxed(st.q)
            r = twin.solver.solve(twin.system, dsys.energy(a, e), st.q,
                                  twin.options.replace(fidelity='full'))
            if r.ok:
                target = float(np.max(np.abs(r.x[dsys.stroke_index] - st.reference_y)))
        if len(cache) > 64:
            cache.clear()
        cache[key] = target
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


def _level_code(level: str, dsys: DynamicSystem) -> int:
    if level == 'inertial':
        _check_masses(dsys.mass)
        return INERTIAL
    return QUASI_STATIC


def _state_of(twin, dsys: DynamicSystem, y: DynState, u: np.ndarray, is_voltage: bool,
              steps: int, newton: int, wall: float, message: str):
    """A twin State from a DynState (the time response's state; ok: integrated to time)."""
    from .twin import State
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
                 stepper_memory=(crossed, float(y.h)))


def _run(twin, t_rel: np.ndarray, u: np.ndarray, is_voltage: bool, rtol: float, options=None,
         overshoot: bool = False, memory=None):
    dsys = dynamic_system(twin.system)
    level = level_of(twin, rtol)
    code = _level_code(level, dsys)
    check_pull_in(twin, u)
    y0 = initial_state(twin, dsys)
    old = _old_command(twin, dsys, y0)
    if not np.array_equal(old, u):
        # a new command is a step in the input: the steps start small again (the kept
        # step size is for a held command's next call)
        y0 = replace(y0, h=0.0)
    # An ideal source sets the DE voltage at once: its work is the jump of V at q0.
    a_old = dsys.activation(dsys.de_voltage(y0.q, y0.Q, old))
    a_new = np.where(dsys.R > 0, a_old, dsys.activation(u))
    jump = (0.0 if np.array_equal(a_new, a_old)
            else dsys.potential(y0.q, a_new, y0.e) - dsys.potential(y0.q, a_old, y0.e))
    y0 = replace(y0, dissipated=0.0, work=jump)
    if options is None:
        options = IntegratorOptions(rtol=rtol,
                                    stroke_scale=_stroke_scale(twin, u, is_voltage, dsys))
    raw, final = integrate(dsys, y0, y0.t + t_rel, u, code, options, overshoot=overshoot,
                           memory=memory)
    return dsys, level, y0, raw, final, options


def _old_command(twin, dsys, y0: DynState) -> np.ndarray:
    """The DE voltages at the start where R = 0 (the last command)."""
    st = twin.state
    if st.voltage is not None:
        return np.asarray(st.voltage, dtype=float)
    return twin.scene.full_activation_voltage * np.sqrt(st.activation)


def _status(raw, level: str, dsys: DynamicSystem) -> tuple[bool, Status, str]:
    if raw.code == OK:
        return True, Status.INTEGRATED, (f'{level} response integrated to the last output time '
                                        f'({raw.steps} steps)')
    if raw.code == PULL_IN:
        return False, Status.PULL_IN, (f'pull-in of taxel {raw.event_taxel + 1} at '
                                       f't = {raw.event_time:.9g} s: its DE lost all its '
                                       f'stiffness (1 - s a + g exp(-(t - t_1)/tau) <= 0); '
                                       f'no state after it is returned')
    if raw.code == BRANCH_LOST:
        return False, Status.FOLD, (f'the quasi-static branch ends at t = {raw.event_time:.9g} s '
                                    f'(the tangent of V + W is no longer positive definite)')
    if raw.code == MAX_STEPS:
        return False, Status.STEP_FAILED, 'step limit reached before the last output time'
    return False, Status.STEP_FAILED, (f'time step failed at t = {raw.event_time:.9g} s: no '
                                       f'step meets the error target')


def simulate(twin, t, voltage=None, activation=None, rtol: float | None = None):
    """The time response to a command held from the twin's current state:
    (Trajectory, the State at its last output time or None). The twin is not changed
    (:meth:`Twin.simulate` adopts the State).

    t: (T,) output times [s] after now, increasing, >= 0. Exactly one of voltage (N,)
    [V] or activation (N,) in [0, 1]. rtol: relative error target of the strokes per
    step (default the scene's dynamics_rtol), relative to the larger of the current
    stroke and the static stroke of the command. Raises CommandError before anything
    is computed.
    """
    t_rel = _check_times(t, twin.system.n)
    rtol = _check_rtol(rtol, twin.scene)
    u, is_voltage = electrode_command(twin, voltage, activation)
    dsys, level, y0, raw, final, opts = _run(twin, t_rel, u, is_voltage, rtol)
    ok, status, message = _status(raw, level, dsys)
    traj = trajectory(twin, dsys, raw, u, level, ok, status, message, opts,
                      start_energy=_start_energy(twin, dsys, y0, level))
    new = None
    if len(raw.t):
        new = _state_of(twin, dsys, final, u, is_voltage, raw.steps, raw.newton_iterations,
                        raw.wall_time, message)
    return traj, new


@dataclass
class _Hold:
    """What advance() keeps between the steps of one command on one twin: the checked
    command, the level, the integrator's options and charge target, and the State and
    DynState it returned last (a twin that adopted it continues from the DynState: no
    re-derivation of q', e, Q and no work jump)."""

    system: object
    scene: object
    kind: str                 # 'voltage' or 'activation'
    given: np.ndarray         # the command as given (float copy), to recognise it
    rtol: float
    u: np.ndarray
    is_voltage: bool
    dsys: DynamicSystem
    level: str
    code: int
    options: IntegratorOptions
    charge_tol: np.ndarray | None = None
    state: object = None      # the State returned last
    final: DynState | None = None   # where the integrator is (at or past state.t)
    segment: object = None    # its last step (integrator.Segment), when final is past
    memory: object = None     # integrator.StepperMemory of the chain


def _held(twin, voltage, activation, rtol) -> '_Hold | None':
    """advance()'s memory when this call repeats its last command on the same scene."""
    hold = _HOLDS.get(twin)
    if hold is None or hold.system is not twin.system or hold.scene is not twin.scene:
        return None
    if (activation is None) == (voltage is None):
        return None                         # electrode_command names the problem
    kind, given = ('voltage', voltage) if voltage is not None else ('activation', activation)
    if kind != hold.kind or (rtol is not None and rtol != hold.rtol) or (
            rtol is None and hold.rtol != twin.scene.dynamics_rtol):
        return None
    # the one check of a command's values (a fresh command meets it in electrode_command):
    # text, None, a wrong length or NaN are a CommandError here too, never float()'s error
    values = as_command(given, twin.scene.n, kind)
    return hold if np.array_equal(values, hold.given) else None


def advance(twin, dt: float, voltage=None, activation=None, rtol: float | None = None):
    """One step of dt [s] with the command held (zero-order hold): (the new State (t = the
    old t + dt), adopt). For a node's timer: one call per time_step. After a pull-in or a
    failed step ``adopt`` is False and the State is the current one with ok False
    (status and message say what happened). The twin is not changed.

    A call that repeats the last command (same values, rtol and scene) reuses what the
    last one checked and derived (:class:`_Hold`): the command, the level, the stroke
    scale and the options, and, when the twin adopted the last State, where the
    integrator is. The integrator's steps are its own (inertial level): the last one of
    a call ends at or past the call's end, the State is interpolated in it as
    ``simulate`` interpolates its outputs, and the next call goes on from that step's
    end (or, when its end is still inside the step, is interpolated in it at once). So
    a chain of calls takes the steps one ``simulate`` over the same time would take."""
    t_rel = np.array([_check_dt(dt)])
    hold = _held(twin, voltage, activation, rtol)
    if hold is None:
        rtol = _check_rtol(rtol, twin.scene)
        u, is_voltage = electrode_command(twin, voltage, activation)
        memory = StepperMemory.new(twin.system.n, twin.scene.n)
        dsys, level, y0, raw, final, opts = _run(twin, t_rel, u, is_voltage, rtol,
                                                 overshoot=True, memory=memory)
        given = voltage if voltage is not None else activation
        C0 = dsys.capacitance(y0.q)           # the charge target integrate() used
        hold = _Hold(system=twin.system, scene=twin.scene,
                     kind='voltage' if is_voltage else 'activation',
                     given=as_command(given, twin.scene.n, 'voltage' if is_voltage
                                      else 'activation'), rtol=rtol, u=u,
                     is_voltage=is_voltage, dsys=dsys, level=level,
                     code=_level_code(level, dsys), options=opts, memory=memory,
                     charge_tol=opts.rtol * C0 * max(
                         float(np.max(np.abs(u), initial=0.0)),
                         float(np.max(np.abs(y0.Q / C0), initial=0.0)), 1.0))
        _HOLDS[twin] = hold
    else:
        dsys, level, u = hold.dsys, hold.level, hold.u
        tick = twin.state.t + t_rel[0]
        ours = hold.final is not None and twin.state is hold.state
        seg = hold.segment
        if ours and seg is not None and tick <= seg.t1:
            # inside the integrator's last step: interpolated, no integration
            q, v, e, Q = segment_state(seg, tick, dsys.n, dsys.N)
            y = DynState(t=float(tick), q=q, v=v, e=e, Q=Q, crossed=hold.final.crossed,
                         h=hold.final.h)
            state = _state_of(twin, dsys, y, u, hold.is_voltage, 0, 0, 0.0,
                              f'{level} response, inside the last integrator step')
            hold.state = state
            return state, True
        if ours:
            y0 = replace(hold.final, dissipated=0.0, work=0.0)
            if seg is not None:
                hold.memory.follow(seg)       # go on with the last step's end and rates
        else:
            hold.memory = StepperMemory.new(dsys.n, dsys.N)
            y0 = initial_state(twin, dsys)
            a_old = dsys.activation(dsys.de_voltage(y0.q, y0.Q, _old_command(twin, dsys, y0)))
            a_new = np.where(dsys.R > 0, a_old, dsys.activation(u))
            jump = (0.0 if np.array_equal(a_new, a_old)
                    else dsys.potential(y0.q, a_new, y0.e) - dsys.potential(y0.q, a_old, y0.e))
            y0 = replace(y0, dissipated=0.0, work=jump)
        if hold.charge_tol is None:
            C0 = dsys.capacitance(y0.q)
            hold.charge_tol = hold.options.rtol * C0 * max(
                float(np.max(np.abs(u), initial=0.0)),
                float(np.max(np.abs(y0.Q / C0), initial=0.0)), 1.0)
        raw, final = integrate(dsys, y0, np.array([tick]), u, hold.code, hold.options,
                               charge_tol=hold.charge_tol, overshoot=True, memory=hold.memory)
    tick_reached = len(raw.t) == 1 and (raw.code == OK or raw.segment is not None)
    if raw.code == PULL_IN and tick_reached:
        # the pull-in is past this call's end, inside the integrator's last step: this
        # state is good; the next call starts from it and meets the pull-in there
        raw.code, final, raw.segment = OK, None, None
    ok, status, message = _status(raw, level, dsys)
    if ok:
        mem = final if final is not None else DynState(
            t=0.0, q=raw.q[0], v=raw.v[0], e=raw.e[0], Q=raw.Q[0],
            crossed=twin.state.stepper_memory[0] if twin.state.stepper_memory else None,
            h=hold.options.first_step or 0.0)
        y = DynState(t=float(raw.t[0]), q=raw.q[0].copy(), v=raw.v[0].copy(),
                     e=raw.e[0].copy(), Q=raw.Q[0].copy(), crossed=mem.crossed, h=mem.h)
        state = _state_of(twin, dsys, y, u, hold.is_voltage, raw.steps,
                          raw.newton_iterations, raw.wall_time, message)
        hold.state = state
        # where the integrator is: past the call's end (overshoot) or at it
        hold.final = final if raw.segment is not None else (y if final is not None else None)
        hold.segment = raw.segment
        return state, True
    hold.state = hold.final = hold.segment = None
    st = twin.state
    return replace(st, result=replace(st.result, converged=False, status=status,
                                      message=message)), False


def _start_energy(twin, dsys: DynamicSystem, y0: DynState, level: str) -> float:
    """kinetic + V + W [J] at the start of a call, before the command's step (the
    activations of the last command): what :attr:`Trajectory.energy_residual` is
    measured from (kinetic counted at the inertial level only, as the Trajectory does)."""
    a_old = dsys.activation(dsys.de_voltage(y0.q, y0.Q, _old_command(twin, dsys, y0)))
    kin = dsys.kinetic(y0.v) if level == 'inertial' else 0.0
    return kin + dsys.potential(y0.q, a_old, y0.e)


def trajectory(twin, dsys: DynamicSystem, raw, u: np.ndarray, level: str, ok: bool,
               status: Status, message: str, opts, start_energy: float = 0.0) -> Trajectory:
    """The Trajectory of raw integrator output (derived quantities per output time);
    start_energy [J]: :func:`_start_energy` of the call (for the energy residual)."""
    K, N = len(raw.t), dsys.N
    q = raw.q
    base = np.arange(N) * BLOCK
    G = np.stack([q[:, base + Q_GX], q[:, base + Q_GY]], axis=-1)       # (K, N, 2)
    theta = q[:, base + Q_TH]
    C, dC, v_de, a, pot = outputs(dsys, q, raw.v, raw.Q, raw.e, u)
    R = dsys.R
    charge = np.where(R > 0, raw.Q, C * u)
    with np.errstate(divide='ignore', invalid='ignore'):
        current = np.where(R > 0, (u - v_de) / np.where(R > 0, R, 1.0), u * dC)
    kin = 0.5 * np.sum(dsys.mass * raw.v * raw.v, axis=1) if level == 'inertial' else np.zeros(K)
    stroke = q[:, Q_GY::BLOCK][:, :N] - twin.reference.reference_y
    from .validity import wrap_angle
    return Trajectory(
        t=raw.t, q=q, G=G, theta=wrap_angle(theta), stroke=stroke, velocity=raw.v,
        voltage=v_de, command=u.copy(), charge=charge, capacitance=C, current=current,
        activation=a, internal=raw.e, kinetic=kin, potential=pot, dissipated=raw.dissipated,
        work=raw.work, energy_residual=kin + pot + raw.dissipated - raw.work - start_energy,
        ok=ok, status=status, message=message, level=level,
        event_time=None if ok else raw.event_time,
        event_taxel=raw.event_taxel + 1 if raw.event_taxel >= 0 else None, rtol=opts.rtol,
        stroke_scale=opts.stroke_scale, steps=raw.steps, rejected=raw.rejected,
        newton_iterations=raw.newton_iterations, wall_time=raw.wall_time)


# -- modes and the linearisation ---------------------------------------------------------------
def _state_terms(twin, dsys: DynamicSystem):
    y = initial_state(twin, dsys)
    u = _old_command(twin, dsys, y)
    a = dsys.activation(dsys.de_voltage(y.q, y.Q, u))
    return y, a, u


# A coordinate whose own frequency^2 K_ii / M_ii is more than 1 / MASSLESS_RATIO times
# the lowest coordinate's is condensed out of modes() as massless. eigh(K, M) loses the
# low eigenvalues to the rounding of the highest (absolute error ~eps lambda_max):
# spacer_inertia 1e-30 kg m^2 (K_ii / M_ii ~ 1e29 s^-2) returned twelve equal negative
# 'frequencies' (-2.6e5 Hz, "unstable") at a verified minimum (measured). At a ratio of
# 1 / 1.5e-8 the rounding costs the lowest mode ~1e-8 relative, and the condensation
# (Guyan) about as much (its error goes as the ratio of the squared frequencies).
# A ratio of masses would not do: a rotation's M_ii [kg m^2] is small by its units.
MASSLESS_RATIO = 1.5e-8


def _resolved(k: np.ndarray, M: np.ndarray) -> np.ndarray:
    """(n,) bool: the coordinates modes() keeps, M_ii > 0 and K_ii / M_ii [s^-2] at most
    1 / MASSLESS_RATIO times the lowest positive one; k (n,) the diagonal of K."""
    w2 = np.full(M.shape, np.inf)
    np.divide(k, M, out=w2, where=M > 0)
    positive = w2[(M > 0) & (w2 > 0)]
    cut = positive.min() / MASSLESS_RATIO if positive.size else np.inf
    return (M > 0) & (w2 <= cut)


def _check_count(count) -> int | None:
    """modes()' count as an int >= 1 (None: all); CommandError otherwise."""
    if count is None:
        return None
    if isinstance(count, (bool, np.bool_)) or not isinstance(count, numbers.Integral) or (
            count < 1):
        raise CommandError(f'modes count={shown(count)} must be a whole number >= 1 '
                           '(or None for all)')
    return int(count)


def modes(twin, count: int | None = None) -> Modes:
    """K phi = omega^2 M phi at the twin's state (K of V + W, e held). count: the lowest
    ``count`` modes (default all). Massless coordinates are condensed out (Guyan: exact
    for the remaining modes), and so are those far too light for their stiffness to be
    resolved next to the others (their modes are lost; see MASSLESS_RATIO)."""
    from scipy.linalg import eigh
    count = _check_count(count)
    dsys = dynamic_system(twin.system)
    M = dsys.mass
    if not np.any(M > 0):
        raise SceneError('modes need a lumped mass > 0: every one is 0 (de_mass, '
                         'silicone_mass, spacer_mass, spacer_inertia), so there is no mode')
    y, a, _ = _state_terms(twin, dsys)
    K = dsys.stiffness(y.q, a, y.e)
    heavy = _resolved(np.diag(K), M)
    if not np.all(heavy):
        Kmm = K[np.ix_(heavy, heavy)]
        Km0 = K[np.ix_(heavy, ~heavy)]
        K00 = K[np.ix_(~heavy, ~heavy)]
        K = Kmm - Km0 @ np.linalg.solve(K00, Km0.T)
        M = M[heavy]
    n = len(M)
    sel = None if count is None or count >= n else (0, count - 1)
    w, phi = eigh(K, np.diag(M), subset_by_index=sel)
    f = np.sign(w) * np.sqrt(np.abs(w)) / (2 * np.pi)
    if not np.all(heavy):
        full = np.zeros((dsys.n, phi.shape[1]))
        full[heavy] = phi
        full[~heavy] = -np.linalg.solve(K00, Km0.T @ phi)
        phi = full
    ok = bool(w[0] > 0)
    return Modes(frequencies=f, shapes=phi, ok=ok,
                 message='' if ok else 'K is not positive definite: the state is unstable')


def linearize(twin):
    """scipy.signal.StateSpace from the electrode voltages u (N,) [V] to the strokes (N,) [m]
    about the twin's state. States: q (n), q' (n), e_j of every branch with g > 0, Q_i of
    every electrode with R > 0 (in that order; ``quasi_static`` leaves q, q' out: q
    follows e and Q through K). D = 0."""
    from scipy.signal import StateSpace
    dsys = dynamic_system(twin.system)
    s = twin.scene
    y, a, u = _state_terms(twin, dsys)
    n, N = dsys.n, dsys.N
    K = dsys.stiffness(y.q, a, y.e)
    Gl = dsys.length_gradients(y.q)                           # (N, 5, n)
    L = dsys.lengths(y.q)
    x = L - dsys.l0
    C = dsys.capacitance(y.q)
    v_de = dsys.de_voltage(y.q, y.Q, u)
    Vf, drop = s.full_activation_voltage, s.activation_drop
    r = s.spacer_radius
    lbar = 0.5 * (L[:, 1] + L[:, 2])
    A_ = np.pi * (2 * r * lbar + lbar**2)
    dC_dl = dsys.capk * 2 * A_ * np.pi * (2 * r + 2 * lbar)
    gradC = (dC_dl[:, None] * 0.5 * (Gl[:, 1] + Gl[:, 2]))    # (N, n)
    dF_da = -drop * np.einsum('it,it,itj->ij', dsys.k0[:, 1:3], x[:, 1:3], Gl[:, 1:3])  # (N, n)
    br = [(i, t) for i in range(N) for t in range(4) if dsys.gk[i, t] > 0]
    ch = [i for i in range(N) if dsys.R[i] > 0]
    nb, nc = len(br), len(ch)
    Fe = np.zeros((n, nb))
    for k, (i, t) in enumerate(br):
        Fe[:, k] = -dsys.gk[i, t] * Gl[i, t]
    FQ = np.zeros((n, nc))
    Bu_q = np.zeros((n, N))                                    # dF/du where R = 0
    Kt = K.copy()
    for k, i in enumerate(ch):
        FQ[:, k] = dF_da[i] * 2 * v_de[i] / (Vf**2 * C[i])
        # a = (Q / (C Vf))^2 at fixed Q: da/dq = -2 a / C grad C
        Kt += np.outer(dF_da[i], -2 * a[i] / C[i] * gradC[i])
    for i in range(N):
        if dsys.R[i] == 0:
            Bu_q[:, i] = dF_da[i] * 2 * u[i] / Vf**2
    # internal rows: e' = (grad l . q - e) / tau; Q' = (u - Q / C + Q / C^2 grad C . q) / R
    Eq = np.array([Gl[i, t] / dsys.tau[i, t] for i, t in br]).reshape(nb, n)
    Ee = -np.diag([1 / dsys.tau[i, t] for i, t in br]).reshape(nb, nb)
    Cq = np.array([y.Q[i] / C[i]**2 * gradC[i] / dsys.R[i] for i in ch]).reshape(nc, n)
    Cc = -np.diag([1 / (dsys.R[i] * C[i]) for i in ch]).reshape(nc, nc)
    Bc = np.zeros((nc, N))
    for k, i in enumerate(ch):
        Bc[k, i] = 1 / dsys.R[i]
    out = np.zeros((N, n))
    out[np.arange(N), dsys.stroke_index] = 1.0
    level = level_of(twin, _check_rtol(None, s))
    _level_code(level, dsys)        # inertial needs every mass > 0 (1 / M), as simulate does
    if level == 'quasi_static':
        # q = -Kt^-1 (Fe e + FQ Q + Bu_q u): eliminate q.
        Ki = np.linalg.inv(Kt)
        Se, SQ, Su = -Ki @ Fe, -Ki @ FQ, -Ki @ Bu_q
        A = np.block([[Eq @ Se + Ee, Eq @ SQ], [Cq @ Se, Cq @ SQ + Cc]])
        B = np.vstack([Eq @ Su, Cq @ Su + Bc])
        Cm = np.hstack([out @ Se, out @ SQ])
        Dm = out @ Su
        return StateSpace(A, B, Cm, Dm)
    Minv = 1.0 / dsys.mass
    D = dsys.damping_matrix(y.q)
    Z = np.zeros
    A = np.block([
        [Z((n, n)), np.eye(n), Z((n, nb)), Z((n, nc))],
        [-Minv[:, None] * Kt, -Minv[:, None] * D, -Minv[:, None] * Fe, -Minv[:, None] * FQ],
        [Eq, Z((nb, n)), Ee, Z((nb, nc))],
        [Cq, Z((nc, n)), Z((nc, nb)), Cc]])
    B = np.vstack([Z((n, N)), -Minv[:, None] * Bu_q, Z((nb, N)), Bc])
    Cm = np.hstack([out, Z((N, n + nb + nc))])
    return StateSpace(A, B, Cm, np.zeros((N, N)))
