"""A twin's state in time: what its time response carries from one call to the next.

    twin.clock.hold           # advance()'s memory of the command it steps (or None)
    twin.clock.targets        # the settled stroke of each command met [m]
    twin.clock.dynamic        # the twin's System in time (DynamicSystem)
    y = initial_state(twin, twin.clock.dynamic)       # twin.state as a DynState

The physical state in time (q, q', the Maxwell branches e, the charges Q, t) is the
twin's :class:`~dea_twin.model.state.State`. What a :class:`Clock` holds is derived
from the scene and the commands, kept so that a node stepping one command many times
does not derive it again. A twin owns one Clock per System: a new scene (a
reconfigure) starts a new one, so no old System is kept alive by it; ``reset`` and
new commands keep it (a hold is recognised by its command, its rtol and its System).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .command import Command
from .dynamics import DynamicSystem, DynState
from .system import System

# The settled strokes kept per Clock (one per command met); beyond it they are dropped.
MAX_TARGETS = 64


@dataclass
class Hold:
    """What advance() keeps between the steps of one command on one twin: the checked
    command, the level, the integrator's options and charge target, and the State and
    DynState it returned last (a twin that adopted it continues from the DynState: no
    re-derivation of q', e, Q and no work jump)."""

    system: object            # the System it was derived for
    scene: object
    command: Command          # the command as given and checked (values: to recognise it)
    rtol: float
    dsys: DynamicSystem
    level: str                # 'inertial' or 'quasi_static'
    code: int                 # the level as the integrator takes it
    options: object           # integrator.IntegratorOptions
    charge_tol: np.ndarray | None = None    # (N,) [C]
    state: object = None      # the State returned last
    final: DynState | None = None   # where the integrator is (at or past state.t)
    segment: object = None    # its last step (integrator.Segment), when final is past
    memory: object = None     # integrator.StepperMemory of the chain
    rig: object = None        # through the hardware: its walk (hardware_response.Walk)


@dataclass
class Clock:
    """The time state of one twin on one System.

    system: the twin's :class:`~dea_twin.model.system.System`; ``dynamic`` its
    :class:`~dea_twin.model.dynamics.DynamicSystem`, built on first use (SceneError
    for a scene the time response does not cover) and kept with the clock, so it goes
    when the twin's System goes (a weak-key table from System to DynamicSystem kept
    every old System alive, as each value holds its key: a node reconfigured live grew
    by ~28 kB per change, issue 18). hold: advance()'s :class:`Hold`, or None.
    targets: u.tobytes() -> the settled stroke [m] of the command u (N,) [V] (its
    static answer, from the first state it met): the stroke scale rtol is relative to
    (dea_twin/model/response.py).
    """

    system: System
    hold: Hold | None = None
    targets: dict[bytes, float] = field(default_factory=dict)

    @cached_property
    def dynamic(self) -> DynamicSystem:
        return DynamicSystem(self.system)

    def target(self, u: np.ndarray) -> float | None:
        """The settled stroke [m] of command u (N,) [V] when it was met, else None."""
        return self.targets.get(u.tobytes())

    def keep_target(self, u: np.ndarray, target: float) -> None:
        if len(self.targets) > MAX_TARGETS:
            self.targets.clear()
        self.targets[u.tobytes()] = target


def held_voltage(twin) -> np.ndarray:
    """(N,) [V] the electrode voltages of twin.state's command (where R = 0, the DE
    voltages at its start): its voltage, or V_full sqrt(a)."""
    st = twin.state
    if st.voltage is not None:
        return np.asarray(st.voltage, dtype=float)
    return twin.scene.full_activation_voltage * np.sqrt(st.activation)


def initial_state(twin, dsys: DynamicSystem) -> DynState:
    """The DynState of twin.state: a static state is at rest, relaxed and charged to its
    command."""
    st = twin.state
    q = np.array(st.q, dtype=float)
    v = np.zeros(dsys.n) if st.velocity is None else np.array(st.velocity, dtype=float)
    e = dsys.relaxed(q) if st.internal is None else np.array(st.internal, dtype=float)
    if st.charge is None:
        Q = dsys.capacitance(q) * held_voltage(twin)
    else:
        Q = np.array(st.charge, dtype=float)
    mem = st.stepper_memory          # (pull-in crossing times (N,), next step [s]) or None
    crossed, h = (mem[0].copy(), mem[1]) if mem is not None else (None, 0.0)
    return DynState(t=float(st.t), q=q, v=v, e=e, Q=Q, crossed=crossed, h=h)
