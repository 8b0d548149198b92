"""The twin's hardware wiring (MODEL.md 12): what a Twin does through its amplifier,
sensors and faults.

    spec, sensors = parts(scene, twin.sensors)           # Twin._set_scene
    new, snap, adopt = follow(twin, a, v, move_scale)    # Twin.follow, the hardware on
    state, adopt, events = advance(twin, dt, voltage=u)  # Twin.advance, spec.in_time

The Twin (dea_twin/model/twin.py) holds its life cycle (build, follow, reset,
reconfigure, the time response) and calls this module where the hardware acts, only when
``twin.hardware.active`` (some key of MODEL.md 12 or ``breakdown_field`` is on): with
every key off no function here runs. The parts are :mod:`.amplifier`, :mod:`.sensors` and
:mod:`.faults`, put together in :mod:`.hardware` (the spec, a State's Memory, the static
drive, the dressing of a State) and, in time, :mod:`.hardware_response` (the walk through
the stretches of the drive). What this module adds is the twin's side of it:

* statics: the command as the amplifier settles on it (:func:`static_drive`), the State
  dressed with its amplifier and measured outputs (:func:`follow`, :func:`at_rest`,
  :func:`settled`, :func:`first_state`);
* a live change of hardware keys alone on a twin in time (:func:`rewired`): the motion
  goes on, the amplifier is caught up to now, the faults the change adds appear;
* :func:`advance` through the hardware: a chain of calls that goes on with the
  integrator's own steps inside each stretch of the drive, as the plain ``advance`` does
  (dea_twin/model/response.py): N calls of advance(dt) give the states of one
  ``simulate`` over the same times, measured outputs included (the same seed);
* :func:`measured`: a plain ``advance`` State with the sensors alone on, measured.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import branch
from .clock import Hold
from .command import Command
from .faults import Event
from .hardware import (HardwareSpec, Memory, caught_up, dress, drive_of, fault_events,
                       initial_memory, measure_rows, new_sensors)
from .hardware import static_drive as settled_drive
from .hardware_response import Walk, state_memory
from .response import check_dt, check_rtol, failed, held, state_of
from .sensors import Sensors
from .state import SnapThrough, State

__all__ = ['advance', 'at_rest', 'faults_in_force', 'first_state', 'follow', 'given',
           'measured', 'parts', 'rewired', 'settled', 'static_drive']


def parts(scene, sensors: Sensors | None) -> tuple[HardwareSpec, Sensors | None]:
    """The hardware of ``scene`` and the twin's sensors for it (the old ones, their stream
    going on, when the seed is the same; unchanged when every key is off)."""
    spec = HardwareSpec.of(scene)
    return spec, (new_sensors(spec, sensors) if spec.active else sensors)


def first_state(twin) -> tuple[State, list[Event]]:
    """A new twin's state: the reference (c) with the amplifier at 0 V (stuck where a fault
    holds from the start), measured; and the Events of the faults in force at t = 0."""
    spec = twin.hardware
    state = dress(twin.reference, spec, twin.sensors, initial_memory(spec),
                  np.zeros(twin.scene.n))
    return state, fault_events(spec, set(), 0.0)


def static_drive(twin, a: np.ndarray, v: np.ndarray | None, state: State | None = None):
    """(activations (N,), voltages (N,) or None, Memory, drive (N,) [V]) a static solve
    of the command (a, v) sees at the time of ``state`` (default the twin's): the settled
    amplifier output on the command, 0 V on an open or shorted taxel, a stuck channel's
    own output."""
    state = state or twin.state
    Vf = twin.scene.full_activation_voltage
    u = np.asarray(v, dtype=float) if v is not None else Vf * np.sqrt(a)
    drive, memory = settled_drive(twin.hardware, state_memory(twin), u, state.t)
    return (drive / Vf) ** 2, (drive if v is not None else None), memory, drive


def follow(twin, a: np.ndarray, v: np.ndarray | None, move_scale
           ) -> tuple[State, SnapThrough | None, bool]:
    """``Twin.follow`` through the hardware: (the State, a snap-through or None, adopt) of
    :func:`branch.follow` on the drive of :func:`static_drive`; an adopted State carries
    its amplifier and measured outputs."""
    a_eff, v_eff, memory, drive = static_drive(twin, a, v)
    new, snap, adopt = branch.follow(twin.solve, twin.state, twin.reference, a_eff, v_eff,
                                     move_scale, twin.scene.full_activation_voltage)
    if adopt:
        new = dress(new, twin.hardware, twin.sensors, memory, drive)
    return new, snap, adopt


def at_rest(twin, state: State) -> State:
    """``Twin.reset``'s State (the reference at the twin's time) with the amplifier settled
    on 0 V (a stuck channel keeping its output), measured."""
    _, memory = settled_drive(twin.hardware, state_memory(twin), np.zeros(twin.scene.n),
                              state.t)
    return dress(state, twin.hardware, twin.sensors, memory, np.zeros(twin.scene.n))


def faults_in_force(twin) -> set:
    """The faults in force at the twin's time (none when every key is off)."""
    return twin.hardware.in_force(twin.state.t) if twin.hardware.active else set()


def given(state: State, scene) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(voltage, activation) of the command that gave ``state`` (one is None): through
    the hardware the command given (``State.hardware.command``), not the drive solved
    for; else the State's own."""
    u = getattr(state.hardware, 'command', None)
    if state.voltage is not None:
        return (state.voltage if u is None else u), None
    return None, (state.activation if u is None else (u / scene.full_activation_voltage) ** 2)


def settled(twin, state: State, memory: Memory, drive: np.ndarray, before: set
            ) -> tuple[State, list[Event]]:
    """A reconfigured equilibrium ``state`` with its hardware (static: charged to its
    drive (N,) [V]; the amplifier of ``memory``), and the Events of the faults in force
    now that were not ``before``."""
    state = dress(replace(state, charge=None), twin.hardware, twin.sensors, memory, drive)
    return state, fault_events(twin.hardware, before, state.t)


def rewired(twin, before: set) -> tuple[State, list[Event]]:
    """The twin's state after a change of hardware keys alone (``Twin.reconfigure`` of a
    twin in time): the same q, q', e, Q and stepper memory at the same time, the
    amplifier caught up to now under the new keys, measured; the Events of the faults the
    change adds in force now (``before``: those in force before it); those set for a
    later time appear at their time."""
    spec, state = twin.hardware, twin.state
    memory = state_memory(twin)
    memory = Memory(caught_up(spec, memory, state.t), memory.broken, memory.command)
    unpowered = spec.masks(state.t, memory.broken).unpowered
    state = dress(state, spec, twin.sensors, memory,
                  drive_of(memory.amplifier.output, unpowered))
    return state, fault_events(spec, before, state.t)


def measured(twin, state: State) -> State:
    """A State of the plain ``advance`` (the sensors alone on: the amplifier is the
    command itself) measured, its Memory the amplifier settled on the held command."""
    u = twin.clock.hold.command.u
    memory = Memory(state_memory(twin).amplifier.settled(u, state.t),
                    np.zeros(twin.scene.n, dtype=bool), u.copy())
    return dress(state, twin.hardware, twin.sensors, memory, u)


def advance(twin, dt: float, voltage=None, activation=None, rtol: float | None = None
            ) -> tuple[State, bool, list[Event]]:
    """``Twin.advance`` through the hardware (``twin.hardware.in_time``): (the State at
    the old t + dt, adopt, the Events of the step). The twin is not changed, but for its
    clock and its sensors' stream (one sample at the new State's time).

    The chain: a call that repeats the last command (the same values, rtol and scene) on
    the State the last call returned goes on with its :class:`~.hardware_response.Walk`
    (``twin.clock.hold.rig``): the amplifier's delay line and slew, the stretch of the
    drive it is in, the integrator's position, step, rates and factor inside it, a
    breakdown found past the last output; so a chain of calls takes the steps one
    ``simulate`` over the same times takes (its last step cut at a stretch's end, a fault,
    a piece of the amplifier, never at a call's). Any other call starts a new Walk from
    the twin's state (what ``simulate`` does). A failed step returns the current State
    flagged (``ok`` False) and drops the chain."""
    t_rel = check_dt(dt)
    hold = held(twin, voltage, activation, rtol)
    if hold is None or hold.rig is None or twin.state is not hold.state:
        if hold is None:
            rtol = check_rtol(rtol, twin.scene)
            cmd = Command.of(twin.scene, activation, voltage)
        else:
            cmd, rtol = hold.command, hold.rtol
        walk = Walk(twin, cmd.u, cmd.is_voltage, rtol)
        hold = Hold(system=twin.system, scene=twin.scene, command=cmd, rtol=rtol,
                    dsys=walk.dsys, level=walk.level, code=walk.code, options=walk.options,
                    rig=walk)
        twin.clock.hold = hold
    walk = hold.rig
    seen = len(walk.events)
    step = walk.step_to(twin.state.t + t_rel)
    events = walk.events[seen:]
    if not step.ok:
        hold.state = hold.rig = None
        return failed(twin, step.status, step.message), False, events
    spec, y = twin.hardware, step.y
    state = state_of(twin, walk.dsys, y, step.drive, hold.command.is_voltage, step.steps,
                     step.newton, step.wall, step.message)
    Cm, sm = measure_rows(spec, twin.sensors, np.array([y.t]), state.capacitance[None],
                          state.stroke[None], step.broken[None])
    state = dress(state, spec, twin.sensors, Memory(step.amplifier, step.broken, walk.command),
                  step.drive, measured=(Cm[0], sm[0]))
    hold.state = state
    if not step.goes_on:
        hold.rig = None
    return state, True, events
