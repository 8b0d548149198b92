"""The node's health as plain rules, without rclpy: what a state (or a refused command, a
step that fell behind) makes of the level and summary that ``/diagnostics`` says, what
is news (published at once, not at the next 1 Hz tick), and the key-value pairs of the
twin's DiagnosticStatus. The node holds one :class:`Health` and calls it from its
callbacks; :func:`dea_twin.ros.convert.diagnostics` makes the message.

The kind of a state, from its solve and its physical-validity rules:

    verified      a verified equilibrium (level OK)
    snap-through  verified, on another stable branch than before (OK, news)
    approximate   an approximation the scene asked for (fidelity 'linear', ...): WARN
    non-physical  verified or approximate, but breaking a validity rule: WARN
    failed        no verified equilibrium and not an approximation: ERROR; the
                  previous state stands (never published as a state)

A refused command is WARN (ERROR stays ERROR) until a good one is taken; a twin in time
that achieves less than BEHIND of the real-time factor asked says so, as WARN.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..model.status import APPROXIMATE
from ..model.twin import State
from .timing import BEHIND

# At most this many violations are named in a diagnostics message (all are in 'violations').
NAMED_VIOLATIONS = 3


@dataclass
class Counters:
    """What the node did with its commands: received = solved + coalesced + refused."""

    received: int = 0
    solved: int = 0          # solves run (ok or not)
    coalesced: int = 0       # superseded by a newer command before being solved
    refused: int = 0
    failed: int = 0          # solves that did not end in a verified equilibrium
    reconfigured: int = 0
    resets: int = 0


def physical(state: State) -> tuple[bool, tuple[str, ...]]:
    """(State.physical, State.violations)."""
    return bool(state.physical), tuple(state.violations)


def judge(state: State, ok_summary: str, fidelity: str,
          validity: bool = True) -> tuple[str, str, str]:
    """(kind, level, summary) of a state (the table above). ``ok_summary`` says what gave
    a verified state; ``fidelity`` the scene's (named for an approximation).
    ``validity`` False leaves the physical-validity rules out (a twin in time checks
    them on the state it is about to view, not on every step)."""
    if state.ok:
        kind, level, summary = 'verified', 'OK', ok_summary
        if state.snap is not None:
            kind, summary = 'snap-through', (f'snap-through: the spacers jumped '
                                             f'{state.snap.jump * 1e3:.3g} mm to another '
                                             'stable branch')
    elif state.status in APPROXIMATE:
        kind, level = 'approximate', 'WARN'
        summary = f"not a verified equilibrium: {state.message} (fidelity '{fidelity}')"
    else:
        return ('failed', 'ERROR',
                f'solve failed ({state.status}): {state.message}; the previous state stands')
    ok_physical, violations = physical(state) if validity else (True, ())
    if not ok_physical:
        # Shown (it is the model's answer) but never as a plain good state.
        named = '; '.join(violations[:NAMED_VIOLATIONS])
        more = len(violations) - NAMED_VIOLATIONS
        summary = (f'non-physical state ({len(violations)} violations: {named}'
                   + (f'; and {more} more' if more > 0 else '') + f'); {summary}')
        kind, level = ('non-physical' if kind != 'approximate' else kind), 'WARN'
    return kind, level, summary


def behind(achieved: float | None, wanted: float, time_step: float,
           lockstep: bool) -> str | None:
    """What a twin in time says when it keeps less than BEHIND of the real-time factor
    asked (simulated time then runs slower; no step is skipped), else None. Never with
    factor 0 (as fast as it can) nor in lockstep (the commands pace it)."""
    if achieved is None or not wanted > 0 or lockstep or not achieved < BEHIND * wanted:
        return None
    return (f'behind: achieved real-time factor {achieved:.3g} of {wanted:g} asked '
            f'(time_step {time_step:g} s)')


@dataclass
class Health:
    """The level ('OK', 'WARN', 'ERROR') and summary /diagnostics says, the last error,
    the kind of the last state, and what /diagnostics last told (level, kind)."""

    level: str = 'OK'
    summary: str = 'reference state solved'
    last_error: str = ''
    kind: str = 'verified'
    told: tuple[str, str] = ('OK', 'verified')

    def set(self, level: str, summary: str, error: str | None = None) -> None:
        self.level, self.summary = level, summary
        if error is not None:
            self.last_error = error

    def assess(self, state: State, ok_summary: str, fidelity: str,
               validity: bool = True) -> str:
        """Set the health for a state (:func:`judge`); returns its kind. A failed state
        is also the last error (its summary says why)."""
        kind, level, summary = judge(state, ok_summary, fidelity, validity)
        self.set(level, summary, error=summary if kind == 'failed' else None)
        return kind

    def assess_step(self, state: State, fidelity: str, refused: bool) -> str:
        """:meth:`assess` for the last step of a batch (its validity rules left for the
        view). A refusal since the last command taken stays in the diagnostics until a
        good command is taken, as in a static twin; the steps go on with the held one."""
        before = (self.level, self.summary)
        kind = self.assess(state, state.message, fidelity, validity=False)
        if kind == 'verified' and refused and before[0] != 'OK':
            self.level, self.summary = before
        return kind

    def refuse(self, error: Any) -> str:
        """A command refused (``error`` says why): WARN, or ERROR if it was. Returns the text."""
        text = f'command refused: {error}'
        self.set('ERROR' if self.level == 'ERROR' else 'WARN', text, error=text)
        return text

    def news(self, kind: str | None = None) -> bool:
        """Whether (level, kind) differs from what /diagnostics last told (kind: this
        state's, else the last one's)."""
        return (self.level, self.kind if kind is None else kind) != self.told

    def report(self, late: str | None = None) -> tuple[str, str]:
        """(level, summary) to publish now, with ``late`` (:func:`behind`) in front; marks
        (level, kind) told. The health told, not the level shown: 'behind' raises the
        level shown to WARN without being news, else every batch after it would be news
        (a DiagnosticArray per step at 1 kHz, which made the node fall further behind)."""
        level, summary = self.level, self.summary
        if late is not None:
            summary = f'{late}; {summary}'
            level = 'WARN' if level == 'OK' else level
        self.told = (self.level, self.kind)
        return level, summary


def solve_values(state: State, counters: Counters, snap_throughs: int,
                 command_interface: str, last_error: str) -> dict[str, Any]:
    """The twin's diagnostic key-values of a state and the counters."""
    c = counters
    ok_physical, violations = physical(state)
    return {
        'converged': state.converged, 'stable': state.stable,
        'iterations': state.iterations, 'residual': f'{state.residual:.6g}',
        'solve_time': f'{state.solve_time:.6g}', 'status': state.status,
        'commands_received': c.received, 'commands_solved': c.solved,
        'commands_coalesced': c.coalesced, 'commands_refused': c.refused,
        'solves_failed': c.failed, 'reconfigured': c.reconfigured,
        'snap_throughs': snap_throughs,
        'resets': c.resets,
        'physical': ok_physical,
        'violations': '; '.join(violations),
        'command_interface': command_interface,
        'last_error': last_error,
    }


def time_values(dynamics: str, sim_time: float, command_time: float | None,
                achieved: float | None) -> dict[str, str]:
    """The key-values a twin in time adds: its level, simulated time [s], the simulated
    time its held command took effect [s] and the real-time factor it achieves."""
    return {
        'dynamics': dynamics, 'sim_time': f'{sim_time:.9f}',
        'command_time': '' if command_time is None else f'{command_time:.9f}',
        'real_time_factor': '' if achieved is None else f'{achieved:.4g}',
    }
