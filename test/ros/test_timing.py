"""The batch of steps per timer callback (dea_twin.ros.timing.Pace) and the step timer's
period, against what they are built to do: a batch's cost converges to the callback's
budget (the closed form of a linear cost model), grows at most BATCH_GROWTH-fold, and
with a factor asked the steps done are the ROS clock's, none lost and none twice."""

from __future__ import annotations

import math

import pytest

from dea_twin.model.errors import SceneError
from dea_twin.ros.timing import (BATCH_GROWTH, CALLBACK_BUDGET, MAX_BATCH_SPAN, MAX_DEBT,
                                 MAX_STEP_PERIOD, STEP_PERIOD_FLOOR, Pace, next_time,
                                 step_period)

DT = 1e-4                         # [s], not the scene's default
OVERHEAD, PER_STEP = 37e-6, 23e-6   # [s] a call's cost: OVERHEAD + PER_STEP * steps


def cost(steps: int) -> float:
    return OVERHEAD + PER_STEP * steps


def test_as_fast_as_it_can_the_batch_fills_the_budget():
    pace = Pace()
    pace.start(0, 0.0)
    sizes = []
    for _ in range(30):
        n = pace.steps(0, 0.0, DT, 0.0)
        sizes.append(n)
        pace.spent(n, cost(n))
    assert sizes[0] == 1
    assert all(b <= BATCH_GROWTH * a for a, b in zip(sizes, sizes[1:]))
    # the fixed point of n -> budget n / cost(n): cost(n) = budget
    assert abs(sizes[-1] - (CALLBACK_BUDGET - OVERHEAD) / PER_STEP) <= 1
    assert abs(cost(sizes[-1]) - CALLBACK_BUDGET) <= PER_STEP
    # a new command (or a failed batch) starts again from one step
    pace.restart()
    assert pace.steps(0, 0.0, DT, 0.0) == 1


@pytest.mark.parametrize('time_step', [DT, 7e-3, 0.05])
def test_a_cheap_step_is_capped_in_simulated_time(time_step):
    pace = Pace()
    pace.start(0, 0.0)
    for _ in range(20):
        n = pace.steps(0, 0.0, time_step, 0.0)
        pace.spent(n, 1e-9 * n)
    # the most whole time_steps in MAX_BATCH_SPAN; a longer time_step: one a callback
    assert n == max(1, math.floor(MAX_BATCH_SPAN / time_step + 1e-9))


@pytest.mark.parametrize('factor', [0.5, 1.0, 2.0])
def test_with_a_factor_the_steps_are_the_clocks(factor):
    """Callbacks every 1.3 ms of ROS time at 10 us a step (a budget of 100 steps): once
    the batch has grown from one step, simulated time is the ROS clock's times the
    factor at every callback; after a stall of 40 ms the debt is caught up over a few
    callbacks (none does more than its budget), nothing lost and nothing twice."""
    per_step = 1e-5
    pace = Pace()
    pace.start(5_000_000_000, 2.0)           # ROS time 5 s is simulated time 2 s
    t, ns, batches, off = 2.0, 5_000_000_000, [], []
    for k in range(200):
        ns += 40_000_000 if k == 100 else 1_300_000
        n = pace.steps(ns, t, DT, factor)
        pace.spent(n, per_step * n)
        t += n * DT
        batches.append(n)
        off.append(t - (2.0 + (ns - 5_000_000_000) * 1e-9 * factor))
    budget = CALLBACK_BUDGET / per_step
    assert max(batches) <= budget + 1e-9
    assert max(abs(x) for x in off[10:100]) <= DT / 2 + 1e-12
    assert off[100] < -0.03 * factor                # the stall is not one long callback
    assert max(abs(x) for x in off[150:]) <= DT / 2 + 1e-12   # caught up


def test_a_debt_past_max_debt_is_dropped():
    pace = Pace()
    pace.start(0, 0.0)
    for _ in range(10):                      # a budget for the whole cap
        pace.spent(pace.steps(0, 0.0, DT, 0.0), 1e-9)
    # 3 s behind at factor 1: the callbacks catch up MAX_DEBT of it, the rest is dropped
    t, batches = 0.0, []
    while (n := pace.steps(3_000_000_000, t, DT, 1.0)) > 0:
        batches.append(n)
        t += n * DT
    assert max(batches) == round(MAX_BATCH_SPAN / DT)
    assert sum(batches) == round(MAX_DEBT / DT)


def test_step_period():
    assert step_period(DT, 0.0) == 0.0                         # ready at every turn
    assert step_period(1e-2, 2.0) == pytest.approx(5e-3)       # time_step / factor
    assert step_period(DT, 1.0) == STEP_PERIOD_FLOOR           # never faster than the floor
    assert step_period(1e-3, 1e5) == STEP_PERIOD_FLOOR
    assert math.isclose(step_period(MAX_STEP_PERIOD, 1.0), MAX_STEP_PERIOD)
    with pytest.raises(SceneError, match='less often'):
        step_period(1.0, 1e-4)


@pytest.mark.parametrize('h', [1e-3, 2.5e-4, 7e-6, 0.1])
def test_next_time_keeps_a_chain_of_steps_on_the_nanosecond_grid(h):
    # the plain sum drifts off the grid (what made a state stamped at a fault's onset
    # read as before it); every time here is the float of its own 9-decimal text
    t, plain, off = 0.0, 0.0, 0
    step_ns = round(h * 1e9)
    for k in range(1, 5001):
        dt = next_time(t, h) - t
        assert dt > 0 and t + dt == next_time(t, h)         # the difference is exact
        t += dt
        plain += h
        assert t == k * step_ns / 1e9 == float(f'{t:.9f}')
        off += plain != float(f'{plain:.9f}')
    assert off > 100                    # the plain sum is off the grid (the bug shown)


def test_next_time_snaps_an_off_grid_start_and_keeps_fractional_steps():
    assert next_time(0.0123456789004, 1e-3) == 0.013345679
    assert next_time(0.0, 1.5e-9) == 1.5e-9 and next_time(3e-9, 1.5e-9) == 3e-9 + 1.5e-9
