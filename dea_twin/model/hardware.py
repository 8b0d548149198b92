"""The hardware around the array in a twin (MODEL.md 12): what a twin and its States carry.

    spec = HardwareSpec.of(scene)          # the scene's amplifier, sensor and fault keys
    spec.active, spec.in_time              # computed once per scene: the default path skips all
    drive, memory = static_drive(spec, memory, u, t)     # what a static solve sees

The amplifier (:mod:`.amplifier`), the sensors (:mod:`.sensors`) and the faults
(:mod:`.faults`) are the parts; this module puts them together for a twin:

* :class:`HardwareSpec`: the scene's keys, and two flags computed once: ``active`` (some
  term is on: the States carry their amplifier output and measured outputs) and
  ``in_time`` (the amplifier, a fault or the breakdown field act on a time response:
  it runs through :mod:`.hardware_response`). With every key off neither is set and no
  twin path does any of this.
* :class:`Memory`: what a State carries of the hardware (``State.hardware``): the
  amplifier at the State's time (its queue of delayed commands, its stuck channels),
  the taxels broken down (shorted from then on, MODEL.md 11) and the last command given.
  A time response starts from its State's memory, so a failed call changes nothing.
* The drive: the voltage the electrode of taxel i is driven with, the amplifier output
  u_amp,i, or 0 where the taxel is ``open`` or ``short`` (or broken down). With R_i = 0
  the DE voltage is the drive.
* Statics (:func:`static_drive`): a static solve is the settled answer: the amplifier at
  rest on the quantised command (a stuck channel keeps its output: 0 when stuck from the
  start), the faults in force at the State's time.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .amplifier import Amplifier, AmplifierSpec
from .errors import SceneError
from .faults import Event, Fault, FaultMasks, masks
from .sensors import Sensors, SensorSpec, read_faults


HARDWARE_KEYS = frozenset({
    'amplifier_delay', 'amplifier_slew_rate', 'amplifier_bits', 'amplifier_current_limit',
    'capacitance_noise', 'capacitance_bias', 'capacitance_drift', 'capacitance_drift_time',
    'stroke_noise', 'sensor_rate', 'noise_seed', 'faults', 'breakdown_field'})
"""The scene keys that change the hardware around the array and never the array's own
physics (its System): a twin in time takes them live where it is, its motion going on
(``Twin.reconfigure``), as a fault appears on a running rig."""


@dataclass(frozen=True)
class HardwareSpec:
    """The scene's hardware keys (MODEL.md 12) and ``breakdown_field`` [V/m] (MODEL.md 11)."""

    n: int
    amplifier: AmplifierSpec
    sensors: SensorSpec
    faults: tuple[Fault, ...]
    breakdown_field: float
    active: bool
    in_time: bool

    @classmethod
    def of(cls, scene) -> 'HardwareSpec':
        """The spec of a scene; SceneError for a current limit on an ideal source (R = 0:
        the DE voltage is the amplifier's output, there is no current to limit)."""
        amp, sens = AmplifierSpec.of(scene), SensorSpec.of(scene)
        if amp.current_limit > 0 and np.any(scene.electrode_resistance == 0):
            raise SceneError('scene key amplifier_current_limit needs electrode_resistance > 0 '
                             'on every taxel (with R = 0 the DE voltage is the amplifier output '
                             'and no current is limited)')
        faults = tuple(scene.faults)
        eb = float(scene.breakdown_field)
        in_time = not amp.ideal or bool(faults) or eb > 0
        return cls(scene.n, amp, sens, faults, eb, in_time or not sens.exact, in_time)

    def masks(self, t: float | None, broken: np.ndarray | None = None) -> FaultMasks:
        """The faults in force at t [s] (None: a static solve's), a breakdown counted as a
        ``short``."""
        m = masks(self.faults, self.n, t)
        if broken is not None and broken.any():
            m = replace(m, short=m.short | broken)
        return m

    def in_force(self, t: float) -> set[Fault]:
        return {f for f in self.faults if f.in_force(t)}


@dataclass(frozen=True)
class Memory:
    """What a State carries of the hardware: ``amplifier`` at the State's time (never
    changed: a user copies it), ``broken`` (N,) bool the taxels broken down, and
    ``command`` (N,) [V] the last command given to the amplifier (None: none yet)."""

    amplifier: Amplifier
    broken: np.ndarray
    command: np.ndarray | None = None


def initial_memory(spec: HardwareSpec, t: float = 0.0) -> Memory:
    """The hardware of a new twin at t [s]: the amplifier at 0 V, stuck where a fault
    holds from the start, nothing broken."""
    amp = Amplifier(spec.amplifier, spec.n, t)
    amp.stick(spec.masks(t).stuck)
    return Memory(amp, np.zeros(spec.n, dtype=bool))


def caught_up(spec: HardwareSpec, memory: Memory, t: float) -> Amplifier:
    """A copy of the memory's amplifier moved on to t [s], each ``stuck`` fault applied at
    its time (one in force but not yet applied, e.g. set live: at once)."""
    amp = memory.amplifier.copy()
    for f in spec.faults:
        if f.kind == 'stuck' and f.time is not None and amp.t < f.time <= t:
            amp.advance(f.time)
            amp.stick(spec.masks(f.time).stuck)
    if t > amp.t:
        amp.advance(t)
    amp.stick(spec.masks(t).stuck)
    return amp


def drive_of(output: np.ndarray, unpowered: np.ndarray) -> np.ndarray:
    """The electrode's drive (N,) [V]: the amplifier output, 0 where the taxel is open or
    shorted."""
    return np.where(unpowered, 0.0, output)


def static_drive(spec: HardwareSpec, memory: Memory, u: np.ndarray, t: float
                 ) -> tuple[np.ndarray, Memory]:
    """What a static solve at time t [s] of the command u (N,) [V] sees: (the drive (N,)
    [V], the Memory of the solved State: the amplifier settled on u)."""
    amp = caught_up(spec, memory, t).settled(u, t)
    m = spec.masks(t, memory.broken)
    return drive_of(amp.output, m.unpowered), Memory(amp, memory.broken,
                                                     np.asarray(u, float).copy())


def fault_events(spec: HardwareSpec, before: set[Fault], t: float) -> list[Event]:
    """The Events of the faults in force at t [s] that were not in ``before`` (a new twin:
    those from the start; a reconfigure: those it adds), at time t, in spec order."""
    return [Event(float(t), f.taxel, f.kind) for f in spec.faults
            if f.in_force(t) and f not in before]


def dress(state, spec: HardwareSpec, sensors: Sensors, memory: Memory, drive: np.ndarray,
          measured: tuple | None = None):
    """The State with its hardware: ``amplifier`` (u_amp at its time), ``measured`` (given:
    a trajectory's last sample at the State's time; else one sample of the sensors at its
    time, the faults in force), ``hardware`` (memory); a static State (charge None) is
    charged to its drive."""
    if measured is None:
        m = spec.masks(state.t, memory.broken)
        got = sensors.measure(np.array([state.t]), state.capacitance[None],
                              state.stroke[None], m)
        measured = (got.capacitance[0], got.stroke[0])
    extra = {}
    if state.charge is None:
        extra['charge'] = state.capacitance * drive
    return replace(state, amplifier=memory.amplifier.output, hardware=memory,
                   measured=measured, **extra)


def measure_rows(spec: HardwareSpec, sensors: Sensors, t: np.ndarray, capacitance: np.ndarray,
                 stroke: np.ndarray, broken: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The measured (capacitance, stroke) (T, N) at the output times t (T,) [s] of the exact
    ones, each row under the faults in force at its time (broken (T, N) bool: the taxels
    broken down by then; None: none), in one pass of the sensors' streams."""
    got = sensors.measure(t, capacitance, stroke)
    if not spec.faults and (broken is None or not broken.any()):
        return got.capacitance, got.stroke
    Cm, sm = got.capacitance.copy(), got.stroke.copy()
    for k, tk in enumerate(t):
        m = spec.masks(float(tk), None if broken is None else broken[k])
        if m.any:
            c, s = read_faults(Cm[k:k + 1], sm[k:k + 1], m)
            Cm[k], sm[k] = c[0], s[0]
    return Cm, sm


def new_sensors(spec: HardwareSpec, old: Sensors | None = None) -> Sensors:
    """The twin's sensors for spec: the old ones (their stream and drift go on) with the
    new keys when the seed is the same, else a new stream of the seed."""
    if old is not None and old.spec.seed == spec.sensors.seed and old.n == spec.n:
        old.spec = spec.sensors
        return old
    return Sensors(spec.sensors, spec.n)
