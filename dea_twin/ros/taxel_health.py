"""Per-taxel health for ``/diagnostics`` (MODEL.md 12), as plain rules without rclpy.

Beside the twin's own status (:mod:`dea_twin.ros.health`), ``/diagnostics`` carries one
DiagnosticStatus per taxel: OK, or the taxel's conditions named, at the level of the
worst:

    open            the electrode is cut (no actuation, capacitance reads 0)   ERROR
    short           the DE is shorted (no actuation, capacitance reads NaN)    ERROR
    breakdown       the field broke the DE down (MODEL.md 11); it stays short  ERROR
    stuck           the amplifier output holds its value                       WARN
    sensor_dropout  the measured outputs read NaN (the taxel still works)      WARN

A condition is a scene fault in force at the twin's time (``Fault.in_force``; a static
twin: the faults without ``@``) or a breakdown event at or before it (``Twin.events``: a
breakdown leaves the taxel shorted from then on). The other events (a fault appearing,
a pull-in) are counted per taxel, not conditions. :class:`TaxelBoard` keeps the
statuses and rebuilds them only when the conditions or the events change.

An array of more than MAX_TAXEL_STATUSES taxels gets one status for all of them first
(``NODE: taxels``: how many are OK, how many have a condition, at the worst level), then
one status for each taxel with a condition or an event, at most MAX_TAXEL_STATUSES of
them (:func:`board_statuses`): a DiagnosticArray of 10 000 statuses every second would
cost the executor more than the steps it holds up (rclpy converts every field in
Python), and a monitor wants the taxels that are not OK.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..model.faults import Event, Fault

# The level of each condition (a fault kind, or the breakdown event), and their order.
CONDITION_LEVELS = {'open': 'ERROR', 'short': 'ERROR', 'breakdown': 'ERROR',
                    'stuck': 'WARN', 'sensor_dropout': 'WARN'}
LEVEL_RANK = {'OK': 0, 'WARN': 1, 'ERROR': 2}
# Events that leave a lasting condition (the others are only counted).
LASTING_EVENTS = frozenset({'breakdown'})
# Up to this many taxels, one status each; beyond, a status for all and one for each
# taxel with a condition or an event, at most this many (board_statuses).
MAX_TAXEL_STATUSES = 100


@dataclass(frozen=True, order=True)
class Condition:
    """What holds a taxel at its level: ``kind`` (a key of CONDITION_LEVELS) since
    ``since`` [s] of simulated time (None: from the start)."""

    kind: str
    since: float | None = None

    def __str__(self) -> str:
        when = 'from the start' if self.since is None else f'since {self.since:.9g} s'
        return f'{self.kind} ({when})'


@dataclass(frozen=True)
class TaxelStatus:
    """One taxel's status: ``taxel`` (1-based), ``level`` ('OK', 'WARN', 'ERROR'),
    ``message``, and ``values`` (the DiagnosticStatus key-values, as text)."""

    taxel: int
    level: str
    message: str
    values: tuple[tuple[str, str], ...]
    what: str = ''      # the hardware_id when not 'taxel i' (the status for all: 'taxels')

    @property
    def hardware_id(self) -> str:
        """'taxel 2': what the status is about (the status name adds the node's)."""
        return self.what or f'taxel {self.taxel}'


def conditions(faults: Sequence[Fault], events: Sequence[Event], n: int,
               t: float | None) -> dict[int, tuple[Condition, ...]]:
    """{taxel (1-based): its conditions, in order} of the taxels that have any, at
    simulated time t [s] (None: a static twin, the faults without @ only)."""
    found: dict[int, set[Condition]] = {}
    for f in faults:
        if 1 <= f.taxel <= n and f.in_force(t):
            found.setdefault(f.taxel, set()).add(Condition(f.kind, f.time))
    for e in events:
        if (e.kind in LASTING_EVENTS and 1 <= e.taxel <= n
                and (t is None or e.time <= t)):
            found.setdefault(e.taxel, set()).add(Condition(e.kind, e.time))
    return {k: tuple(sorted(v, key=lambda c: (-1.0 if c.since is None else c.since, c.kind)))
            for k, v in found.items()}


def level_of(conds: Sequence[Condition]) -> str:
    """The worst level of ``conds`` ('OK' for none)."""
    return max((CONDITION_LEVELS[c.kind] for c in conds), key=LEVEL_RANK.__getitem__,
               default='OK')


def taxel_status(taxel: int, conds: Sequence[Condition],
                 events: Sequence[Event] = ()) -> TaxelStatus:
    """The status of one taxel from its conditions and its events (oldest first)."""
    level = level_of(conds)
    message = 'OK' if not conds else '; '.join(str(c) for c in conds)
    last = events[-1] if events else None
    values = (('taxel', str(taxel)),
              ('conditions', ', '.join(c.kind for c in conds)),
              ('events', str(len(events))),
              ('last_event', '' if last is None else f'{last.kind} at {last.time:.9g} s'))
    return TaxelStatus(taxel, level, message, values)


def taxel_statuses(faults: Sequence[Fault], events: Sequence[Event], n: int,
                   t: float | None) -> tuple[TaxelStatus, ...]:
    """The status of every taxel 1..n at simulated time t [s] (None: a static twin)."""
    conds = conditions(faults, events, n, t)
    by_taxel: dict[int, list[Event]] = {}
    for e in events:
        if t is None or e.time <= t:
            by_taxel.setdefault(e.taxel, []).append(e)
    return tuple(taxel_status(i, conds.get(i, ()), by_taxel.get(i, ())) for i in range(1, n + 1))


def board_statuses(faults: Sequence[Fault], events: Sequence[Event], n: int,
                   t: float | None, limit: int = MAX_TAXEL_STATUSES) -> tuple[TaxelStatus, ...]:
    """What /diagnostics says of the taxels: every taxel's status (n <= ``limit``), or
    the status for all ('taxels') followed by those of the taxels with a condition or
    an event, the first ``limit`` of them."""
    if n <= limit:
        return taxel_statuses(faults, events, n, t)
    conds = conditions(faults, events, n, t)
    by_taxel: dict[int, list[Event]] = {}
    for e in events:
        if 1 <= e.taxel <= n and (t is None or e.time <= t):
            by_taxel.setdefault(e.taxel, []).append(e)
    marked = sorted(set(conds) | set(by_taxel))
    level = max((level_of(c) for c in conds.values()), key=LEVEL_RANK.__getitem__,
                default='OK')
    named = (f', the first {limit} of {len(marked)} with a condition or an event named'
             if len(marked) > limit else '')
    every = TaxelStatus(0, level, f'{n - len(conds)} of {n} taxels OK, {len(conds)} with a '
                                  f'condition{named}',
                        (('taxels', str(n)), ('ok', str(n - len(conds))),
                         ('with_conditions', str(len(conds))),
                         ('events', str(sum(len(v) for v in by_taxel.values())))), 'taxels')
    return (every, *(taxel_status(i, conds.get(i, ()), by_taxel.get(i, ()))
                     for i in marked[:limit]))


class TaxelBoard:
    """The per-taxel statuses of one twin, rebuilt only when they can have changed: when
    the set of conditions in force or the number of events differs from the last build.
    ``built`` counts the builds (a large array builds its N statuses only on change)."""

    def __init__(self) -> None:
        self.statuses: tuple[TaxelStatus, ...] = ()
        self.built = 0
        self._key: tuple | None = None

    def update(self, faults: Sequence[Fault], events: Sequence[Event], n: int,
               t: float | None) -> bool:
        """Bring the statuses to time t [s]; True when they changed (news)."""
        in_force = tuple(f for f in faults if f.in_force(t))
        seen = sum(1 for e in events if t is None or e.time <= t)
        key = (n, in_force, seen)
        if key == self._key:
            return False
        old = self.statuses
        self._key = key
        self.statuses = board_statuses(faults, events, n, t)
        self.built += 1
        return self.statuses != old
