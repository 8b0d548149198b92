"""The stepper's units (dea_twin/model/integrator/): controller, events, dense output, records.

Like diffrax's controller tests, each unit is called on its own with inputs chosen so
that the answer is known in closed form: the controller's factor 0.9 err^(-1/(p+1))
clipped to [0.2, 5] written out here, a pull-in whose activation is linear in time (its
linear interpolation exact), a Hermite interpolant of a polynomial it reproduces.
"""

from __future__ import annotations

import numpy as np
import pytest

import dea_twin
from dea_twin.model import response
from dea_twin.model.integrator import INERTIAL, OK, PULL_IN, Segment
from dea_twin.model.integrator import controller, dense, events, records
from dea_twin.model.integrator.tableaus import TABLEAUS

EXPO = 1.0 / 5.0     # esdirk5: embedded order 4


def factor(err: float, expo: float = EXPO) -> float:
    """The elementary controller's growth, written again: 0.9 err^-expo in [0.2, 5]."""
    return min(5.0, max(0.2, 0.9 * max(err, 1e-6) ** -expo))


@pytest.mark.parametrize('err', [1.0001, 1.7, 12.0, 3e3, 1e10])
def test_a_rejection_shrinks_the_step(err):
    accepted, h = controller.propose(err, 1e-4, 1e-4, EXPO, False)
    assert not accepted
    assert 0.2 * 1e-4 <= h < 0.9 * 1e-4
    assert h == pytest.approx(1e-4 * max(0.2, 0.9 * err ** -EXPO), rel=1e-15)


def test_a_rejection_shrinks_even_after_a_rejection_and_at_most_fivefold():
    _, h1 = controller.propose(5.0, 1e-4, 1e-4, EXPO, True)
    _, h2 = controller.propose(1e10, 1e-4, 1e-4, EXPO, True)
    assert h1 == pytest.approx(1e-4 * 0.9 * 5.0 ** -EXPO, rel=1e-15)
    assert h2 == pytest.approx(0.2e-4, rel=1e-15)          # SHRINK_MIN


@pytest.mark.parametrize('err', [0.0, 1e-12, 1e-6, 1e-5])
def test_growth_is_clipped(err):
    accepted, h = controller.propose(err, 1e-4, 1e-4, EXPO, False)
    assert accepted
    assert h == pytest.approx(1e-4 * min(5.0, factor(err)), rel=1e-15)
    assert h <= controller.GROWTH_MAX * 1e-4


@pytest.mark.parametrize('grow', [1.02, 1.2, 1.45])
def test_a_growth_inside_the_hold_band_keeps_the_step(grow):
    err = (0.9 / grow) ** (1.0 / EXPO)          # the error that proposes this growth
    accepted, h = controller.propose(err, 1e-4, 1e-4, EXPO, False)
    assert accepted and h == 1e-4               # bitwise: the tangent's factor is kept
    # just above the band the step grows
    err = (0.9 / (controller.STEP_HOLD * 1.01)) ** (1.0 / EXPO)
    assert controller.propose(err, 1e-4, 1e-4, EXPO, False)[1] > 1e-4


def test_no_growth_right_after_a_rejection_but_a_shrink_is_kept():
    assert controller.propose(1e-3, 1e-4, 1e-4, EXPO, True) == (True, 1e-4)
    accepted, h = controller.propose(0.9, 1e-4, 1e-4, EXPO, True)
    assert accepted and h == pytest.approx(1e-4 * factor(0.9), rel=1e-15) and h < 1e-4


def test_a_step_cut_short_does_not_shrink_the_next():
    # hh was cut to 10 % of the proposal h by an output time: the next is at least h
    accepted, h = controller.propose(0.5, 1e-5, 1e-4, EXPO, False)
    assert accepted and h == 1e-4
    # ... but grows from the step taken when its own growth takes it past h
    accepted, h = controller.propose(1e-6, 3e-5, 1e-4, EXPO, False)
    assert h == pytest.approx(max(1e-4, 3e-5 * factor(1e-6)), rel=1e-15)


def test_the_smallest_step_is_relative_to_the_time():
    assert controller.min_step(0.0) == pytest.approx(1e-17, rel=1e-15)
    assert controller.min_step(-2.0) == pytest.approx(2e-14, rel=1e-15)
    assert controller.min_step(1e15) == pytest.approx(10.0, rel=1e-15)


def test_step_length_takes_the_sliver_before_the_end():
    task = _task(h_max=np.inf, overshoot=False)
    t_end = 1.0
    # 1e-3 h or less would be left: the step goes to the end
    assert controller.step_length(0.1, t_end - 0.10005, t_end, t_end, INERTIAL, task) \
        == pytest.approx(0.10005, rel=1e-15)
    assert controller.step_length(0.1, 0.5, t_end, t_end, INERTIAL, task) == 0.1
    assert controller.step_length(0.1, 0.5, t_end, 0.55, 1, task) == pytest.approx(0.05)
    over = _task(h_max=0.02, overshoot=True)
    assert controller.step_length(0.1, 0.99, t_end, t_end, INERTIAL, over) == 0.02


def _task(h_max=np.inf, overshoot=False, N=3, g=0.0, tau=1.0):
    return records.Task(u=np.zeros(N), level=0, tol_s=1e-9, tol_Q=np.ones(N), newton_tol=1e-9,
                        max_newton=12, max_steps=100, h_max=float(h_max), fixed=False,
                        overshoot=overshoot, gde=np.full(N, g), taude=np.full(N, tau),
                        werr=np.ones(9 * N - 2))


def test_stiffness_left_is_the_relaxation_modulus():
    assert events.stiffness_left(0.5, 0.2, 0.1, np.nan, 3.0) == pytest.approx(0.7)
    assert events.stiffness_left(1.2, 0.3, 0.1, 1.0, 1.1) == pytest.approx(
        1.0 - 1.2 + 0.3 * np.exp(-1.0), rel=1e-15)


def test_pull_in_is_found_where_a_linear_activation_reaches_one():
    """s a_i rising linearly through 1 inside the step, no branch: the rule is
    1 - s a <= 0, linear in t, so its interpolation between stages is exact."""
    d = response.dynamic_system(dea_twin.Twin(dea_twin.load_scene(None, taxels=3)).system)
    P = d.packed()
    tab = TABLEAUS['esdirk5'].compiled
    S = tab.c.shape[0]
    w = records.new_work(d.n, d.N, S)
    t, hh = 2.0e-3, 1.0e-4
    sa0, sa1 = 0.8, 1.2                          # taxel 1: through 1 at t + hh / 2
    for s in range(S):
        w.Ya[s, :] = 0.3 / P.drop
        w.Ya[s, 1] = (sa0 + (sa1 - sa0) * tab.c[s]) / P.drop
    crossed = np.full(d.N, np.nan)
    task = _task(N=d.N)
    events.start_pull_in(t, crossed, task, P, w)
    code, taxel, t_event = events.first_event(t, hh, crossed, task, P, tab, w)
    assert (code, taxel) == (PULL_IN, 1)
    assert t_event == pytest.approx(t + 0.5 * hh, rel=0, abs=1e-15)
    assert crossed[1] == pytest.approx(t + 0.5 * hh, rel=0, abs=1e-15)
    # below 1 everywhere: no event, the step's end
    w.Ya[:, 1] = 0.9 / P.drop
    crossed[:] = np.nan
    events.start_pull_in(t, crossed, task, P, w)
    assert events.first_event(t, hh, crossed, task, P, tab, w) == (OK, -1, t + hh)


def test_a_segment_reproduces_a_quintic_and_refuses_times_outside_it():
    """The quintic Hermite interpolant of a polynomial of degree 5 is that polynomial
    (values, first and second derivatives at both ends given exactly)."""
    n, N = 2, 1
    t0, t1 = 0.3, 0.5
    coef = np.array([[0.2, -1.0, 3.0, 0.5, -2.0, 1.5], [1.0, 0.0, -0.5, 2.0, 0.25, -3.0]])

    def poly(t, k=0):
        p = np.polynomial.polynomial.Polynomial
        return np.array([p(c).deriv(k)(t) if k else p(c)(t) for c in coef])

    data = np.zeros((2, 3 * n + 15 * N))
    for end, t in ((0, t0), (1, t1)):
        e, Q = np.full((N, 4), 1e-3), np.full(N, 2e-9)
        dense.pack_end(data[end], poly(t), poly(t, 1), poly(t, 2), e, np.zeros((N, 4)),
                       np.zeros((N, 4)), Q, np.zeros(N), np.zeros(N))
    seg = Segment(data, t0, t1, n, N)
    for t in (t0, 0.37, 0.4444, t1):
        q, v, e, Q = seg(t)
        np.testing.assert_allclose(q, poly(t), rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(v, poly(t, 1), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(e, 1e-3, rtol=1e-14)
        np.testing.assert_allclose(Q, 2e-9, rtol=1e-14)
    with pytest.raises(ValueError, match='outside the step'):
        seg(t1 + 1e-6)
    with pytest.raises(ValueError, match='does not match'):
        dense.segment_state(seg, t0, n + 1, N)


def test_a_dynamic_system_is_built_from_a_system_only():
    from dea_twin.model.dynamics import DynamicSystem
    scene = dea_twin.load_scene(None, taxels=3)
    with pytest.raises(TypeError, match='must be a dea_twin System'):
        DynamicSystem(scene)
    assert isinstance(dea_twin.Twin(scene).clock.dynamic, DynamicSystem)
