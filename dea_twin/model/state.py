"""The records of a twin's configuration: :class:`State` (one solved or integrated state of
the array) and :class:`SnapThrough` (a jump to another stable branch).

A State holds q and what it was solved for; the derived quantities (points, strokes,
capacitances, the physical-validity rules) are computed from q on first use and kept,
so a node that publishes only strokes never pays for the rest.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .faults import masks as fault_masks
from .geometry import BLOCK, Q_GY, Geometry, Points
from .sensors import read_faults
from .sensing import capacitance
from .trust_region import SolveResult
from .validity import Validity, check as check_validity, wrap_angle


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
    # The hardware around the array (MODEL.md 12; dea_twin/model/hardware.py): the
    # amplifier output u_amp (N,) [V] at t (None: the command itself, an ideal source),
    # and the measured (capacitance (N,) [F], stroke (N,) [m]) at t (None: the exact
    # outputs, with the faults of the scene in force at t).
    amplifier: np.ndarray | None = field(default=None, repr=False, compare=False)
    measured: tuple | None = field(default=None, repr=False, compare=False)
    hardware: object = field(default=None, repr=False, compare=False)   # hardware.Memory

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
    def amplifier_output(self) -> np.ndarray:
        """(N,) [V] the amplifier output u_amp at t (MODEL.md 12): without an amplifier
        term, the commanded voltage (its voltage, or V_full sqrt(a) of a static state)."""
        if self.amplifier is not None:
            return self.amplifier
        if self.voltage is not None:
            return np.asarray(self.voltage, dtype=float)
        return self.geometry.scene.full_activation_voltage * np.sqrt(self.activation)

    @property
    def measured_capacitance(self) -> np.ndarray:
        """(N,) [F] the capacitance the sensors read at t (MODEL.md 12): the exact one
        when every sensor key is off; 0 for an ``open`` taxel, NaN for a ``short`` or
        ``sensor_dropout`` one."""
        if self.measured is not None:
            return self.measured[0]
        return self._exact_measured()[0]

    @property
    def measured_stroke(self) -> np.ndarray:
        """(N,) [m] the stroke the sensors read at t: the exact one when every sensor key
        is off; NaN under ``sensor_dropout``."""
        if self.measured is not None:
            return self.measured[1]
        return self._exact_measured()[1]

    def _exact_measured(self) -> tuple[np.ndarray, np.ndarray]:
        scene = self.geometry.scene
        if not scene.faults:
            return self.capacitance, self.stroke
        m = fault_masks(scene.faults, scene.n, self.t)
        C, s = read_faults(self.capacitance[None], self.stroke[None], m)
        return C[0], s[0]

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


new_state = _state_maker()
