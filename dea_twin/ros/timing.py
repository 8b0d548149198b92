"""The node in time (MODEL.md section 10): the zero-order hold of commands, the step
timer's period, the batch of steps per timer callback, and the achieved real-time
factor. No rclpy here; the node wires it.

When the scene's ``dynamics`` is not 'static', the node advances the twin on a timer in
ROS time, in steps of ``time_step`` of simulated time: ``time_step`` is the grid the
command is held on (zero-order hold) and the twin integrated to. A command that arrives
is held from the next step the node integrates, as hardware holds it; a newer one that
arrives before that step supersedes it (counted as coalesced).

rclpy's executor costs more per timer callback than a step of the nominal array at a
small time_step (docs/BENCHMARKS.md), so one step per callback cannot keep real time
there. As Gazebo runs several physics steps per update, a callback integrates a batch
of steps (:class:`Pace`): the steps the ROS clock (times ``real_time_factor``) says
are due, or with ``real_time_factor`` 0 (as fast as it can) a batch sized so the
callback takes about CALLBACK_BUDGET (the steps and their publication: the node
publishes every step, issue 19). The command is held throughout a batch; the node calls
``Twin.advance(time_step)`` once per step (to the next time of the stamps' nanosecond
grid, :func:`next_time`): a chain of advance calls takes the
integrator steps one call over the same time takes (the integrator's steps are its
own), so a batch gives the trajectory one call would, and every state of the grid to
publish. A command that arrives during a callback acts from the first step of the next
one: at most one callback period after it arrived (the timer's period,
``max(time_step / real_time_factor, STEP_PERIOD_FLOOR)``, with a factor asked; a
callback's length, about CALLBACK_BUDGET, with factor 0).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from ..model.errors import SceneError

# The step timer's period [s] in ROS time: at most one step an hour (past that the
# period is not a twin in time). With a factor asked the timer runs every
# time_step / real_time_factor, but never faster than STEP_PERIOD_FLOOR: a faster timer
# is ready again before the executor has turned (it costs more per callback than a
# small step), so it would only eat the core the batch needs. 1 ms is the fastest
# heartbeat (publish_rate <= 1 kHz) and the command rate the node is built for, so a
# command waits at most that long for its first step.
MAX_STEP_PERIOD = 3600.0
STEP_PERIOD_FLOOR = 1e-3
# A callback integrates at most about this much wall time [s] (the batch is sized from
# the measured cost per step): as long as STEP_PERIOD_FLOOR, so the heartbeat, the
# commands and the services are served between two batches about once a millisecond,
# and several times rclpy's cost per callback, so the executor's share is small.
CALLBACK_BUDGET = 1e-3
# A batch spans at most MAX_BATCH_SPAN of simulated time [s], whatever the budget
# allows: the integrator's cost goes with the simulated time a call spans, not with the
# time_steps in it, and 20 ms is about what one advance costs in CALLBACK_BUDGET while
# the nominal array rings (in-process, with batches: ~20x real time on the 2-core
# machine of docs/BENCHMARKS.md). So a batch sized at rest (where a step costs next to
# nothing) cannot overrun the budget by much when a step command sets the array
# ringing, and the sizing needs no reset at a new command (which, with commands
# streamed at 1 kHz, would keep every batch at one step). It is also the simulated time
# a command waits at most at real_time_factor 0. A time_step past it: one step a callback.
MAX_BATCH_SPAN = 0.02
# The sizing grows a batch at most BATCH_GROWTH-fold per callback (one batch that came
# cheap, e.g. inside the integrator's last step, does not size the next by itself), and
# starts again from one step after a failed batch, so the steps after it leave the twin
# at its last good step, as stepping one by one would.
BATCH_GROWTH = 4.0
# Steps due past this much simulated time [s] (a late callback catches the rest up over
# the next ones) are dropped: after a long stall the node goes on from where it is, and
# the drop shows as a lower achieved factor.
MAX_DEBT = 0.1
# The achieved real-time factor is measured over this much ROS time of steps, and is
# "behind" below this fraction of the factor asked for.
RATE_WINDOW = 1.0            # [s]
BEHIND = 0.9


def step_period(time_step: float, real_time_factor: float) -> float:
    """The step timer's period [s] in ROS time (0 with factor 0: ready at every turn of the
    executor); SceneError when it is past MAX_STEP_PERIOD."""
    if real_time_factor == 0:
        return 0.0
    period = time_step / real_time_factor
    if not period <= MAX_STEP_PERIOD:
        raise SceneError(f'time_step / real_time_factor = {period:.6g} s: the node would step '
                         f'less often than every {MAX_STEP_PERIOD:g} s')
    return max(period, STEP_PERIOD_FLOOR)


def next_time(t: float, time_step: float) -> float:
    """The simulated time [s] one ``time_step`` after ``t``, on the grid of whole
    nanoseconds the node's stamps use when time_step is a whole number of them.

    A sum of time_steps drifts off that grid (1000 steps of 1e-3 s end at
    1.0000000000000007 s; two grid times in three fall an ulp or more below their
    decimal): the state stamped 12.345 s would then be at 12.344999999999999 s, before a
    fault set ``@12.345``, and its /diagnostics would say the taxel is OK. The node asks
    ``Twin.advance(next_time(t, h) - t)``: that difference is exact (Sterbenz: the two
    are within a factor 2 of each other, or t is 0), so t + dt is the grid time itself,
    the float nearest to k ns / 1e9, which is also the float of its stamp in seconds.
    A time_step of fractional nanoseconds keeps the plain sum."""
    step_ns = round(time_step * 1e9)
    if step_ns < 1 or abs(time_step * 1e9 - step_ns) > 1e-6:
        return t + time_step
    return (round(t * 1e9) + step_ns) / 1e9


@dataclass
class Hold:
    """The command the steps hold. ``command`` None: every taxel at 0 (after a start or a
    reset). ``pending``: accepted since the last step (it acts from the next one).
    ``since``: the simulated time [s] the held command took effect; ``failed``: a step
    with it failed already (counted once per command); ``refused``: a command was
    refused since the last one taken (the diagnostics keep saying so)."""

    command: Any = None
    pending: bool = False
    since: float | None = None
    failed: bool = False
    refused: bool = False


class Pace:
    """How many time_steps a step callback integrates (the batch), to keep
    ``real_time_factor`` in ROS time while a callback stays within CALLBACK_BUDGET."""

    def __init__(self) -> None:
        self._anchor: tuple[int, float] | None = None
        self._capacity = 1.0      # the steps a callback can do in CALLBACK_BUDGET

    def start(self, ros_ns: int, sim_t: float) -> None:
        """Keep pace from simulated time ``sim_t`` [s] at ROS time ``ros_ns`` [ns] on."""
        self._anchor = (ros_ns, sim_t)
        self.restart()

    def restart(self) -> None:
        """Size the next batch from one step again (after a failed batch)."""
        self._capacity = 1.0

    def steps(self, ros_ns: int, sim_t: float, time_step: float, real_time_factor: float) -> int:
        """The batch now: the steps due by the ROS clock (0 when the callback came early),
        at most what the budget allows and MAX_BATCH_SPAN (the rest are due at the next
        callback); with factor 0 what the budget allows."""
        cap = max(1, int(MAX_BATCH_SPAN / time_step * (1 + 1e-9)))
        can = max(1, min(int(self._capacity), cap))
        if real_time_factor == 0 or self._anchor is None:
            return can
        n0, t0 = self._anchor
        due = t0 + (ros_ns - n0) * 1e-9 * real_time_factor
        k = int((due - sim_t) / time_step + 0.5)
        most = max(1, int(MAX_DEBT / time_step + 0.5))
        if k > most:        # too far behind: drop the rest of the debt
            self._anchor = (ros_ns, sim_t + most * time_step)
            k = most
        return min(max(k, 0), can)

    def spent(self, steps: int, wall: float) -> None:
        """A batch of ``steps`` took ``wall`` [s]: size the next one to CALLBACK_BUDGET."""
        if steps <= 0:
            return
        per_step = max(wall, 1e-9) / steps      # (a clock that did not tick: 1 ns)
        self._capacity = min(CALLBACK_BUDGET / per_step, BATCH_GROWTH * steps)


class RateMeter:
    """Simulated time against ROS time over the last RATE_WINDOW seconds of steps."""

    def __init__(self) -> None:
        self._marks: deque[tuple[int, float]] = deque()

    def add(self, ros_ns: int, sim_t: float) -> None:
        self._marks.append((ros_ns, sim_t))
        while len(self._marks) > 2 and ros_ns - self._marks[1][0] >= RATE_WINDOW * 1e9:
            self._marks.popleft()

    def factor(self) -> float | None:
        """Simulated seconds per ROS second, or None before two steps at distinct times."""
        if len(self._marks) < 2:
            return None
        (n0, t0), (n1, t1) = self._marks[0], self._marks[-1]
        if n1 <= n0:
            return None
        return (t1 - t0) / ((n1 - n0) * 1e-9)

    def clear(self) -> None:
        self._marks.clear()


# A sample time within this fraction of a sensor period counts as reached (the states'
# times are sums of time_steps, a few ulps off the multiple of 1 / sensor_rate).
SAMPLE_TOLERANCE = 1e-9


class SensorSchedule:
    """Which states of a twin in time the measured topics carry (MODEL.md 12):
    ``sensor_rate`` [Hz] of simulated time, the first state at or past each sample time
    k / sensor_rate (k = 0, 1, ...); rate 0: every state. A state grid coarser than the
    rate gives every state (a sensor cannot sample between two states).

    Pure: :meth:`due` is asked once per state, in time order; :meth:`restart` at a new
    rate (the next state is then due)."""

    def __init__(self, rate: float = 0.0):
        self.restart(rate)

    def restart(self, rate: float) -> None:
        self.rate = float(rate)
        self._last: int | None = None    # the index k of the last sample taken

    def due(self, t: float) -> bool:
        """True when the state at simulated time t [s] is the next sample."""
        if not self.rate > 0:
            return True
        k = math.floor(t * self.rate + SAMPLE_TOLERANCE)
        if self._last is not None and k <= self._last:
            return False
        self._last = k
        return True
