"""Faults of the hardware around the array, and the events a trajectory reports (MODEL.md 12).

A fault is written ``KIND:TAXEL`` (in force from the start) or ``KIND:TAXEL@TIME`` (from
simulated time TIME [s] on), taxels 1-based, e.g. ``"open:2"``, ``"short:1@0.5"``:

- ``open``: the electrode is cut: the DE voltage v_i is 0, the measured capacitance 0;
- ``short``: the DE is shorted (a breakdown): v_i = 0, the measured capacitance NaN;
- ``stuck``: the amplifier output keeps the value it has when the fault appears;
- ``sensor_dropout``: the measured outputs of the taxel are NaN.

A fault is not a failure: the response goes on with the taxel as the fault leaves it. A
static solve takes the faults in force at its time (those without ``@``). An
:class:`Event` is what a trajectory reports: every fault as it appears, and the
breakdown and pull-in of a taxel (``Trajectory.events``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from .errors import SceneError
from .text import shown as _shown

KINDS = ('open', 'short', 'stuck', 'sensor_dropout')
"""The fault kinds of a scene's ``faults`` key."""
EVENT_KINDS = KINDS + ('breakdown', 'pull_in')
"""The kinds of :class:`Event`: the faults, and what the physics itself does."""
MAX_FAULTS = 10_000
_KEY = "scene key 'faults'"   # how an error names what it is about
_FORM = re.compile(r'^\s*([a-z_]+)\s*:\s*([0-9]+)\s*(?:@\s*(\S+)\s*)?$')


@dataclass(frozen=True, order=True)
class Fault:
    """One fault: ``kind`` (:data:`KINDS`) of ``taxel`` (1-based) from ``time`` [s] of
    simulated time on (None: from the start, and in a static solve)."""

    time: float | None
    taxel: int
    kind: str

    def in_force(self, t: float | None) -> bool:
        """True when the fault acts at simulated time t (None: a static solve)."""
        if self.time is None:
            return True
        return t is not None and t >= self.time

    def __str__(self) -> str:
        return f'{self.kind}:{self.taxel}' + ('' if self.time is None else f'@{self.time!r}')


@dataclass(frozen=True)
class Event:
    """Something that happened in a response: ``time`` [s], ``taxel`` (1-based), ``kind``
    (:data:`EVENT_KINDS`)."""

    time: float
    taxel: int
    kind: str


def parse_fault(value: object, n: int) -> Fault:
    """A :class:`Fault` from its text (or a Fault, checked against ``n`` taxels);
    SceneError naming the entry and the rule otherwise."""
    if isinstance(value, Fault):
        text = str(value)
    elif isinstance(value, str):
        text = value
    else:
        raise SceneError(f'{_KEY}: entry {_shown(value)} must be text such as "open:2" or '
                         '"short:1@0.5"')
    m = _FORM.match(text)
    if m is None:
        raise SceneError(f'{_KEY}: entry {_shown(text)} is not KIND:TAXEL or KIND:TAXEL@TIME '
                         '(e.g. "open:2", "short:1@0.5")')
    kind, taxel, when = m.group(1), int(m.group(2)), m.group(3)
    if kind not in KINDS:
        raise SceneError(f'{_KEY}: entry {_shown(text)}: unknown kind {kind!r} '
                         f'(known: {", ".join(KINDS)})')
    if not 1 <= taxel <= n:
        raise SceneError(f'{_KEY}: entry {_shown(text)}: taxel {taxel} is not in 1..{n}')
    time = None
    if when is not None:
        try:
            time = float(when)
        except ValueError:
            raise SceneError(f'{_KEY}: entry {_shown(text)}: time {_shown(when)} is not a '
                             'number [s]') from None
        if not math.isfinite(time) or time < 0:
            raise SceneError(f'{_KEY}: entry {_shown(text)}: time {_shown(when)} must be a '
                             'finite number >= 0 [s]')
    return Fault(time, taxel, kind)


def parse_faults(values: object, n: int) -> tuple[Fault, ...]:
    """The faults of a scene, in time order (those from the start first). ``values``: a
    list of texts or Faults (or one text); SceneError naming the first bad entry, or a
    kind named twice for one taxel."""
    if isinstance(values, (str, Fault)):
        values = [values]
    if not isinstance(values, (list, tuple)):
        raise SceneError(f'{_KEY}: value {_shown(values)} must be a list such as ["open:2", '
                         '"short:1@0.5"]')
    if len(values) > MAX_FAULTS:
        raise SceneError(f'{_KEY}: {len(values)} entries, at most {MAX_FAULTS}')
    out = [parse_fault(v, n) for v in values]
    seen: dict[tuple[str, int], Fault] = {}
    for f in out:
        if (f.kind, f.taxel) in seen:
            raise SceneError(f'{_KEY}: {f.kind} of taxel {f.taxel} is named twice '
                             f'({seen[f.kind, f.taxel]} and {f})')
        seen[f.kind, f.taxel] = f
    return tuple(sorted(out, key=lambda f: (-1.0 if f.time is None else f.time, f.taxel, f.kind)))


@dataclass(frozen=True)
class FaultMasks:
    """Which taxels a fault acts on at one time, (N,) bool each."""

    open: np.ndarray
    short: np.ndarray
    stuck: np.ndarray
    sensor_dropout: np.ndarray

    @property
    def unpowered(self) -> np.ndarray:
        """(N,) the taxels whose DE voltage is 0 (open or shorted)."""
        return self.open | self.short

    @property
    def any(self) -> bool:
        return bool(self.open.any() or self.short.any() or self.stuck.any()
                    or self.sensor_dropout.any())


def masks(faults: tuple[Fault, ...], n: int, t: float | None) -> FaultMasks:
    """The :class:`FaultMasks` of ``faults`` at simulated time t (None: a static solve)."""
    m = {k: np.zeros(n, dtype=bool) for k in KINDS}
    for f in faults:
        if f.in_force(t):
            m[f.kind][f.taxel - 1] = True
    return FaultMasks(**m)


def onsets(faults: tuple[Fault, ...], t0: float, t1: float) -> list[Fault]:
    """The faults that appear in (t0, t1] [s], in time order (where a response splits)."""
    return [f for f in faults if f.time is not None and t0 < f.time <= t1]
