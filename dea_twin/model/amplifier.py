"""The high-voltage amplifier between the command and the electrodes (MODEL.md 12).

Per taxel, the commanded voltage u_i (a zero-order hold: a command holds until the
next) reaches the amplifier ``amplifier_delay`` [s] later (a pure delay); it sets the
amplifier's set-point, quantised to ``max_voltage`` / 2^``amplifier_bits`` volts (0 bits:
exact); the output u_amp,i moves to the set-point with |du_amp/dt| <= ``amplifier_slew_rate``
[V/s] (0: at once). The output then drives the electrode of MODEL.md 10 with its current
limited to ``amplifier_current_limit`` (that part lives in the electrode law of the
stepper, not here).

The order of quantising and slewing is this module's reading of MODEL.md 12 ("follows
with |du_amp/dt| <= S, is quantised"): a DAC quantises the set-point and the HV stage
slews, so the output is piecewise linear: constant, or a ramp at +-S. Its values at rest
are multiples of the step; on a ramp they pass between them. (Quantising the ramp
itself would make a staircase of 2^bits levels: ~50 000 input discontinuities for one
4 kV step at 16 bits, each one restarting the stepper.)

:meth:`Amplifier.pieces` gives the output over an interval as :class:`Piece` records
(u(t) = u0 + rate (t - t0) on [t0, t1]), split where its form changes: a delayed command
arriving, a ramp reaching its set-point. A stepper integrates each piece with its input
exact; :meth:`Amplifier.advance` moves the amplifier's own state to the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import CommandError


@dataclass(frozen=True)
class AmplifierSpec:
    """The scene's amplifier keys: delay [s], slew_rate [V/s] (0: unlimited), bits (0:
    exact), current_limit [A] (0: unlimited), max_voltage [V] (the full scale)."""

    delay: float = 0.0
    slew_rate: float = 0.0
    bits: int = 0
    current_limit: float = 0.0
    max_voltage: float = 5000.0

    @classmethod
    def of(cls, scene) -> 'AmplifierSpec':
        return cls(float(scene.amplifier_delay), float(scene.amplifier_slew_rate),
                   int(scene.amplifier_bits), float(scene.amplifier_current_limit),
                   float(scene.max_voltage))

    @property
    def ideal(self) -> bool:
        """True when the output is the command itself (every term off)."""
        return (self.delay == 0 and self.slew_rate == 0 and self.bits == 0
                and self.current_limit == 0)

    @property
    def step(self) -> float:
        """The quantisation step [V] (0: exact)."""
        return self.max_voltage / 2.0**self.bits if self.bits else 0.0

    def quantise(self, u: np.ndarray) -> np.ndarray:
        """The set-point of a command u (N,) [V]: the nearest multiple of :attr:`step`."""
        q = self.step
        return np.asarray(u, dtype=float).copy() if q == 0 else q * np.round(np.asarray(u) / q)


@dataclass(frozen=True)
class Piece:
    """The amplifier output on [t0, t1] [s]: u(t) = u0 + rate (t - t0), (N,) [V], [V/s]."""

    t0: float
    t1: float
    u0: np.ndarray
    rate: np.ndarray

    def at(self, t: float | np.ndarray) -> np.ndarray:
        """u at time(s) t in the piece: (N,), or (T, N) for (T,) times."""
        t = np.asarray(t, dtype=float)
        return self.u0 + np.multiply.outer(t - self.t0, self.rate)

    @property
    def end(self) -> np.ndarray:
        return self.u0 + self.rate * (self.t1 - self.t0)


@dataclass
class _State:
    t: float
    output: np.ndarray                       # u_amp (N,) at t [V]
    setpoint: np.ndarray                     # where the output goes (N,) [V]
    queue: list = field(default_factory=list)   # [(arrival time, set-point (N,))], in order
    stuck: np.ndarray | None = None          # (N,) bool: output frozen

    def copy(self) -> '_State':
        return _State(self.t, self.output.copy(), self.setpoint.copy(), list(self.queue),
                      None if self.stuck is None else self.stuck.copy())


class Amplifier:
    """The amplifier of one twin, N channels, at simulated time ``t`` [s]."""

    def __init__(self, spec: AmplifierSpec, n: int, t: float = 0.0,
                 output: np.ndarray | None = None):
        u = np.zeros(n) if output is None else np.asarray(output, dtype=float).copy()
        self.spec, self.n = spec, n
        self._s = _State(float(t), u, u.copy(), [], np.zeros(n, dtype=bool))

    @property
    def t(self) -> float:
        return self._s.t

    def copy(self) -> 'Amplifier':
        """An independent amplifier in the same state (a State keeps its own)."""
        new = Amplifier(self.spec, self.n)
        new._s = self._s.copy()
        return new

    @property
    def stuck(self) -> np.ndarray:
        """(N,) bool: the channels whose output is frozen (``stuck`` faults)."""
        return self._s.stuck.copy()

    def settled(self, u: np.ndarray, t: float) -> 'Amplifier':
        """A copy at rest at time t [s] on the set-point of command u (N,) [V] (quantised;
        its stuck channels keep their output): the amplifier of a static solve, whose
        delay and slew have played out."""
        new = self.copy()
        s = new._s
        target = np.where(s.stuck, s.output, self.spec.quantise(np.asarray(u, float)))
        s.t, s.output, s.setpoint, s.queue = float(t), target, target.copy(), []
        return new

    @property
    def output(self) -> np.ndarray:
        """u_amp (N,) [V] at :attr:`t`."""
        return self._s.output.copy()

    def command(self, u: np.ndarray, t: float | None = None) -> None:
        """A command u (N,) [V] given at time t (default now), held until the next; it
        reaches the set-point ``delay`` later."""
        t = self._s.t if t is None else float(t)
        if t < self._s.t:
            raise CommandError(f'an amplifier command at t = {t!r} s is before now '
                               f'({self._s.t!r} s)')
        target = self.spec.quantise(np.asarray(u, dtype=float).reshape(self.n))
        arrival = t + self.spec.delay
        # a later command given earlier than a queued one's arrival replaces nothing: both
        # arrive in order of giving (the delay is the same for every command)
        self._s.queue.append((arrival, target))

    def stick(self, taxels: np.ndarray) -> None:
        """Freeze the output of the taxels (N,) bool at its value now (a ``stuck`` fault)."""
        self._s.stuck |= np.asarray(taxels, dtype=bool)

    def pieces(self, t1: float) -> list[Piece]:
        """The output from :attr:`t` to t1 [s] as pieces (module docstring); no change.
        t1 may be inf: the last piece is then the output held for ever (t1 inf)."""
        return self._walk(float(t1), self._s.copy())[0]

    def advance(self, t1: float) -> list[Piece]:
        """Move to t1 [s]: the pieces passed (as :meth:`pieces`) and the state at t1."""
        pieces, self._s = self._walk(float(t1), self._s)
        return pieces

    def _walk(self, t1: float, s: _State) -> tuple[list[Piece], _State]:
        if t1 < s.t:
            raise CommandError(f'the amplifier is at t = {s.t!r} s, not before t1 = {t1!r} s')
        S = self.spec.slew_rate
        out: list[Piece] = []
        while True:
            while s.queue and s.queue[0][0] <= s.t:          # arrived set-points
                s.setpoint = np.where(s.stuck, s.setpoint, s.queue.pop(0)[1])
            if S == 0:
                s.output = np.where(s.stuck, s.output, s.setpoint)
            if s.t >= t1:
                break
            gap = np.where(s.stuck, 0.0, s.setpoint - s.output)
            rate = np.sign(gap) * S if S else np.zeros(self.n)
            t_next = t1
            if s.queue:
                t_next = min(t_next, s.queue[0][0])
            moving = rate != 0
            if moving.any():
                t_next = min(t_next, s.t + float(np.min(np.abs(gap[moving]) / S)))
            t_next = max(t_next, math.nextafter(s.t, math.inf))
            out.append(Piece(s.t, t_next, s.output.copy(), rate))
            if t_next == math.inf:
                # t1 = inf and nothing ahead (no queue, no ramp: every rate is 0): the
                # output holds forever; the state at inf keeps it
                s.t = t_next
                break
            step = rate * (t_next - s.t)
            reached = moving & (np.abs(step) >= np.abs(gap) * (1 - 1e-12))
            s.output = np.where(reached, s.setpoint, s.output + step)
            s.t = t_next
        return out, s
