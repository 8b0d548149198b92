"""The time response to a command held from a twin's state: ``simulate`` and its Trajectory.

    traj = twin.simulate(np.linspace(0, 0.05, 501), voltage=[0, 3000, 0])
    traj.ok, traj.t, traj.stroke, traj.voltage, traj.current
    twin.state.t                        # 0.05: the twin ends in the last state

One integration (dea_twin/model/response.py, :func:`~dea_twin.model.response.run`)
to every requested output time, and the quantities derived at each (strokes,
charges, currents, the energy terms and their residual).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .clock import held_voltage
from .command import Command
from .dynamics import DynamicSystem, DynState, outputs
from .faults import Event
from .hardware import Memory, dress, drive_of, measure_rows
from .hardware_response import integrate_hardware, state_memory
from .integrator import PULL_IN
from .geometry import BLOCK, Q_GX, Q_GY, Q_TH
from .response import check_rtol, check_times, run, state_of, status_of
from .state import State
from .status import Status
from .validity import wrap_angle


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

    The hardware around the array (MODEL.md 12, dea_twin/model/hardware.py):
    amplifier_output (T, N) [V] u_amp (the command itself without an amplifier term);
    measured_capacitance (T, N) [F] and measured_stroke (T, N) [m], what the sensors read
    (the exact outputs when every sensor key is off; 0 / NaN under the faults);
    events: the :class:`~dea_twin.model.faults.Event` s of the call in time order (every
    fault as it appears, a breakdown, a pull-in). A fault or a breakdown is not a
    failure: the response goes on (``ok`` stays True) with the taxel as it leaves it.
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
    amplifier_output: np.ndarray | None = field(default=None, repr=False)
    measured_capacitance: np.ndarray | None = field(default=None, repr=False)
    measured_stroke: np.ndarray | None = field(default=None, repr=False)
    events: tuple[Event, ...] = ()

    @property
    def energy(self) -> dict[str, np.ndarray]:
        """The energy terms by name (T,) [J]."""
        return {'kinetic': self.kinetic, 'potential': self.potential,
                'dissipated': self.dissipated, 'work': self.work,
                'residual': self.energy_residual}


def simulate(twin, t, voltage=None, activation=None, rtol: float | None = None
             ) -> tuple[Trajectory, State | None]:
    """The time response to a command held from the twin's current state:
    (Trajectory, the State at its last output time or None). The twin is not changed
    (:meth:`Twin.simulate` adopts the State), but for its sensors' stream (the measured
    outputs are drawn from it).

    t: (T,) output times [s] after now, increasing, >= 0. Exactly one of voltage (N,)
    [V] or activation (N,) in [0, 1]. rtol: relative error target of the strokes per
    step (default the scene's dynamics_rtol), relative to the larger of the current
    stroke and the static stroke of the command. Raises CommandError before anything
    is computed.
    """
    t_rel = check_times(t, twin.system.n)
    rtol = check_rtol(rtol, twin.scene)
    cmd = Command.of(twin.scene, activation, voltage)
    if twin.hardware.in_time:
        return hardware_simulate(twin, t_rel, cmd, rtol)
    u, is_voltage = cmd.u, cmd.is_voltage
    dsys, level, y0, raw, final, opts = run(twin, t_rel, u, is_voltage, rtol)
    ok, status, message = status_of(raw, level, dsys)
    traj = trajectory(twin, dsys, raw, u, level, ok, status, message, opts,
                      start_energy=_start_energy(twin, dsys, y0, level))
    new = None
    if len(raw.t):
        new = state_of(twin, dsys, final, u, is_voltage, raw.steps, raw.newton_iterations,
                       raw.wall_time, message)
    if twin.hardware.active:          # the sensors alone: the exact response, measured
        traj, new = _measured(twin, traj, new, u)
    return traj, new


def _measured(twin, traj: Trajectory, new: State | None, drive: np.ndarray):
    """The Trajectory with its measured outputs, and the State with its hardware (the
    trajectory's last sample; the amplifier settled on the drive (N,) [V])."""
    spec = twin.hardware
    Cm, sm = measure_rows(spec, twin.sensors, traj.t, traj.capacitance, traj.stroke)
    traj = replace(traj, measured_capacitance=Cm, measured_stroke=sm)
    if new is not None:
        mem = state_memory(twin)
        mem = Memory(mem.amplifier.settled(drive, new.t), mem.broken, drive.copy())
        new = dress(new, spec, twin.sensors, mem, drive, measured=(Cm[-1], sm[-1]))
    return traj, new


def hardware_simulate(twin, t_rel: np.ndarray, cmd: Command, rtol: float
                      ) -> tuple[Trajectory, State | None]:
    """:func:`simulate` of a scene whose hardware acts in time
    (dea_twin/model/hardware_response.py): the amplifier's output drives the electrodes,
    the faults and breakdowns are Events, the sensors measure every output."""
    spec = twin.hardware
    u, is_voltage = cmd.u, cmd.is_voltage
    hw = integrate_hardware(twin, t_rel, u, is_voltage, rtol)
    raw, dsys, level = hw.raw, hw.dsys, hw.level
    ok, status, message = status_of(raw, level, dsys)
    traj = trajectory(twin, dsys, raw, u, level, ok, status, message, hw.options,
                      start_energy=hw.start_energy, hardware=hw)
    Cm, sm = measure_rows(spec, twin.sensors, traj.t, traj.capacitance, traj.stroke, hw.broken)
    traj = replace(traj, measured_capacitance=Cm, measured_stroke=sm)
    new = None
    if len(raw.t):
        y = hw.final
        drive = drive_of(hw.memory.amplifier.output,
                         spec.masks(y.t, hw.memory.broken).unpowered)
        new = state_of(twin, dsys, y, drive, is_voltage, raw.steps, raw.newton_iterations,
                       raw.wall_time, message)
        last = (Cm[-1], sm[-1]) if traj.t[-1] == y.t else None
        new = dress(new, spec, twin.sensors, hw.memory, drive, measured=last)
    return traj, new


def _start_energy(twin, dsys: DynamicSystem, y0: DynState, level: str) -> float:
    """kinetic + V + W [J] at the start of a call, before the command's step (the
    activations of the last command): what :attr:`Trajectory.energy_residual` is
    measured from (kinetic counted at the inertial level only, as the Trajectory does)."""
    a_old = dsys.activation(dsys.de_voltage(y0.q, y0.Q, held_voltage(twin)))
    kin = dsys.kinetic(y0.v) if level == 'inertial' else 0.0
    return kin + dsys.potential(y0.q, a_old, y0.e)


def trajectory(twin, dsys: DynamicSystem, raw, u: np.ndarray, level: str, ok: bool,
               status: Status, message: str, opts, start_energy: float = 0.0,
               hardware=None) -> Trajectory:
    """The Trajectory of raw integrator output (derived quantities per output time);
    start_energy [J]: :func:`_start_energy` of the call (for the energy residual);
    hardware: the :class:`~dea_twin.model.hardware_response.HardwareRun` of the call
    (the drive per output time instead of the held u), or None."""
    K, N = len(raw.t), dsys.N
    q = raw.q
    base = np.arange(N) * BLOCK
    G = np.stack([q[:, base + Q_GX], q[:, base + Q_GY]], axis=-1)       # (K, N, 2)
    theta = q[:, base + Q_TH]
    R = dsys.R
    if hardware is None:
        d, events = u, ((Event(float(raw.event_time), raw.event_taxel + 1, 'pull_in'),)
                        if raw.code == PULL_IN else ())
    else:
        d, events = hardware.drive, tuple(hardware.events)
    C, dC, v_de, a, pot = outputs(dsys, q, raw.v, raw.Q, raw.e, d)     # d (N,) or (K, N)
    charge = np.where(R > 0, raw.Q, C * d)
    with np.errstate(divide='ignore', invalid='ignore'):
        current = np.where(R > 0, (d - v_de) / np.where(R > 0, R, 1.0), d * dC)
    if hardware is not None:
        imax = twin.hardware.amplifier.current_limit
        if imax > 0:
            current = np.where(R > 0, np.clip(current, -imax, imax), current)
        current = np.where(R > 0, current, current + C * hardware.rate)
    kin = 0.5 * np.sum(dsys.mass * raw.v * raw.v, axis=1) if level == 'inertial' else np.zeros(K)
    stroke = q[:, Q_GY::BLOCK][:, :N] - twin.reference.reference_y
    return Trajectory(
        t=raw.t, q=q, G=G, theta=wrap_angle(theta), stroke=stroke, velocity=raw.v,
        voltage=v_de, command=u.copy(), charge=charge, capacitance=C, current=current,
        activation=a, internal=raw.e, kinetic=kin, potential=pot, dissipated=raw.dissipated,
        work=raw.work, energy_residual=kin + pot + raw.dissipated - raw.work - start_energy,
        ok=ok, status=status, message=message, level=level,
        event_time=None if ok else raw.event_time,
        event_taxel=raw.event_taxel + 1 if raw.event_taxel >= 0 else None, rtol=opts.rtol,
        stroke_scale=opts.stroke_scale, steps=raw.steps, rejected=raw.rejected,
        newton_iterations=raw.newton_iterations, wall_time=raw.wall_time,
        amplifier_output=(np.broadcast_to(u, C.shape) if hardware is None
                          else hardware.amplifier),
        measured_capacitance=C, measured_stroke=stroke, events=events)
