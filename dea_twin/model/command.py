"""A command to the array: one validated record, built in one place (MODEL.md 4 and 10).

    cmd = Command.of(scene, voltage=[0, 3000, 0])     # CommandError naming the fault
    cmd.u, cmd.activation, cmd.voltage, cmd.kind
    a, v = cmd                                         # (activation, voltage or None)

A command is exactly one of an activation a (N,) in [0, 1] or a voltage V (N,) in
[0, max_voltage] V. A voltage maps to a_i = (V_i / V_full)^2 (the Maxwell-stress
softening is proportional to V^2); an activation is held in time as the electrode
voltage u_i = V_full sqrt(a_i). Every path that takes a command (the twin's static
update, its time response, a study, a fit, the ROS node) builds it here, so a fault
is refused with one message wherever it comes from. ``static=True`` also refuses a
command whose static equilibrium would pull a DE in (s a_i >= 1: PullInError); the
time response has its own rule for that (an ideal source only, with the DE's
relaxation: dea_twin/model/response.py). Under ``electromechanics: maxwell`` (MODEL.md
11) there is no s a_i >= 1 rule: the DE carries the voltage ``u`` (an activation as
V_full sqrt(a)), and pull-in is the fold where the static branch ends, named by the
solve (dea_twin/model/branch.py).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .activation import effective_de_stiffness
from .errors import CommandError
from .kernels import bounds
from .scene import Scene, shown

KINDS = ('activation', 'voltage')


def as_floats(values, what: str) -> np.ndarray:
    """``values`` as a float array, or CommandError "{what} ... is not a list of numbers":
    text, booleans, None and objects are not numbers (np.asarray would take '4000')."""
    try:
        raw = np.asarray(values)
        if raw.dtype.kind not in 'iuf':
            raise TypeError
        return raw.astype(float)
    except (TypeError, ValueError, OverflowError):
        raise CommandError(f'{what} {shown(values)} is not a list of numbers') from None


def checked_values(values, n: int, name: str) -> tuple[np.ndarray, float, float]:
    """(x (n,) float, min, max): ``values`` as a finite float array of n numbers, or
    CommandError naming the problem. One compiled pass finds both bounds and any NaN;
    inf shows in them."""
    a = as_floats(values, f'{name} command')
    if a.ndim != 1:     # [[0, 3000, 0]] was 'has 3 values, the scene has 3 taxels'
        raise CommandError(f'{name} command of shape {a.shape} is not a flat list of {n} '
                           'numbers')
    if a.shape[0] != n:
        raise CommandError(f'{name} command has {a.size} values, the scene has {n} taxels')
    lo, hi = bounds(a)
    if not (-np.inf < lo and hi < np.inf):
        i = int(np.flatnonzero(~np.isfinite(a))[0])
        raise CommandError(f'{name} command: taxel {i + 1} value {float(a[i])!r} is not finite')
    return a, lo, hi


def as_values(values: Sequence[float] | np.ndarray, n: int, name: str) -> np.ndarray:
    """``values`` as a finite float array of shape (n,), or CommandError naming the problem
    (no range: the solve's seam takes any activation, and a held command is recognised
    by its values before it is checked again)."""
    return checked_values(values, n, name)[0]


def as_coordinates(q0, n: int) -> np.ndarray:
    """q0 as a finite float array of n coordinates (n,), or CommandError naming the
    problem (a short q0 was solved as given, and a NaN one searched for seconds)."""
    try:
        q = np.asarray(q0, dtype=float)
    except (TypeError, ValueError):
        raise CommandError(f'q0 {shown(q0)} is not a list of numbers') from None
    if q.shape != (n,):
        raise CommandError(f'q0 has shape {q.shape}, the scene has {n} coordinates')
    if not np.all(np.isfinite(q)):
        raise CommandError('q0 is not finite')
    return q


@dataclass(frozen=True)
class Command:
    """One validated command for a scene of N taxels. SI units.

    kind: 'voltage' or 'activation' (what was given). values: (N,) what was given, as
    floats (a copy) [V or -]. activation: (N,) a_i, = values for an activation, else
    (V_i / V_full)^2. peak: the largest a_i. ``voltage`` (N,) [V] or None; ``u`` (N,)
    [V] the electrode voltages the command holds in time. Iterates as
    (activation, voltage), the pair :meth:`Twin.follow` takes.
    """

    kind: str
    values: np.ndarray = field(repr=False)
    activation: np.ndarray = field(repr=False)
    peak: float = 0.0
    full_voltage: float = field(default=0.0, repr=False)   # V_full [V] of the scene

    @classmethod
    def of(cls, scene: Scene, activation=None, voltage=None, *, static: bool = False
           ) -> Command:
        """The command of exactly one of ``activation`` (N values in [0, 1]) or
        ``voltage`` (N values in [0, max_voltage] V) on ``scene``; CommandError naming
        the fault. static: also PullInError for a command whose equilibrium pulls a DE
        in (s a_i >= 1), named by taxel and the pull-in voltage (not under
        ``electromechanics: maxwell``, where the solve finds the fold)."""
        if (activation is None) == (voltage is None):
            raise CommandError('give exactly one of activation= or voltage=')
        full = scene.full_activation_voltage
        if voltage is not None:
            v, lo, hi = checked_values(voltage, scene.n, 'voltage')
            if not (lo >= 0 and hi <= scene.max_voltage):
                i = int(np.flatnonzero((v < 0) | (v > scene.max_voltage))[0])
                raise CommandError(f'voltage command: taxel {i + 1} value {float(v[i])!r} V is '
                                   f'outside [0, max_voltage={scene.max_voltage!r}] V')
            cmd = cls('voltage', v, (v / full) ** 2, (hi / full) ** 2, full)
        else:
            a, lo, hi = checked_values(activation, scene.n, 'activation')
            if not (lo >= 0 and hi <= 1):
                i = int(np.flatnonzero((a < 0) | (a > 1))[0])
                raise CommandError(f'activation command: taxel {i + 1} value {float(a[i])!r} '
                                   'is outside [0, 1]')
            cmd = cls('activation', a, a, hi, full)
        if (static and scene.activation_drop * cmd.peak >= 1.0
                and scene.electromechanics != 'maxwell'):      # maxwell: the fold decides
            effective_de_stiffness(cmd.activation, scene, voltage=cmd.voltage)   # PullInError
        return cmd

    @property
    def is_voltage(self) -> bool:
        return self.kind == 'voltage'

    @property
    def voltage(self) -> np.ndarray | None:
        """(N,) [V] for a voltage command, else None."""
        return self.values if self.kind == 'voltage' else None

    @cached_property
    def u(self) -> np.ndarray:
        """(N,) the electrode voltages held [V]: the voltage, or V_full sqrt(a)."""
        return self.values if self.kind == 'voltage' else self.full_voltage * np.sqrt(
            self.activation)

    def kwargs(self) -> dict[str, np.ndarray]:
        """{kind: values}: the keyword argument Twin.update / simulate / advance take."""
        return {self.kind: self.values}

    def __iter__(self) -> Iterator[np.ndarray | None]:
        yield self.activation
        yield self.voltage
