"""The step-size controller: one function for the accepted and the rejected step.

Elementary control (an I controller, exponent ``expo`` = 1 / (embedded order + 1); a PI
controller with 0.7/3 and 0.4/3 was measured and took more attempts): the next step is
h (SAFETY err^-expo), the factor clipped to [SHRINK_MIN, GROWTH_MAX]. A step whose error
is above 1 is rejected and taken again that much shorter. After an accepted step:

* no growth right after a rejection (the step that failed was just above this one);
* a proposed growth inside the hold band [1, STEP_HOLD] keeps the step, and with it the
  factor of the stage tangent (every implicit stage has c = gamma h);
* a step cut short by an output time or the end does not shrink the next.

A stage solve that fails (no convergence, a tangent not positive definite) quarters the
step (:data:`STAGE_FAILURE_SHRINK`). The smallest step (:func:`min_step`) is 1e-14 of the
current time (below ~50 roundings of t, t + h is t), floored at 1e-17 s near t = 0.
Relative to t, not to t_end: one output time far away (simulate([1e15])) made it 10 s
and failed the first stiff step.
"""

from __future__ import annotations

from ..jit import jit_inline

SAFETY = 0.9
SHRINK_MIN = 0.2             # the largest cut of one rejection
GROWTH_MAX = 5.0             # the largest growth of one accepted step
ERR_FLOOR = 1e-6             # an error below this grows the step as this one
STEP_HOLD = 1.5              # a proposed growth below this keeps the step (and its factor)
CUT_SHORT = 0.999            # a step below this share of the proposal was cut short
STAGE_FAILURE_SHRINK = 0.25  # the next try after a failed stage solve
MIN_STEP_RELATIVE = 1e-14    # the smallest step, relative to the time
MIN_STEP_TIME = 1e-3         # [s] the time below which the smallest step is 1e-17 s


@jit_inline
def propose(err, hh, h, expo, just_rejected):
    """The controller after a step of length hh [s] with the normalised error err (> 1:
    rejected), the proposal h [s] it was cut from (hh <= h), the exponent expo, and
    whether the step before was rejected. Returns (accepted, the next step [s])."""
    fac = min(GROWTH_MAX, max(SHRINK_MIN, SAFETY * max(err, ERR_FLOOR) ** -expo))
    if err > 1.0:
        return False, hh * fac
    if just_rejected:
        fac = min(fac, 1.0)
    elif 1.0 <= fac <= STEP_HOLD:
        fac = 1.0       # keep h: the factor of the tangent is kept as well
    return True, (hh * fac if hh >= CUT_SHORT * h else max(h, hh * fac))


@jit_inline
def min_step(t):
    """The smallest step [s] at time t [s] (a shorter one ends the integration)."""
    return MIN_STEP_RELATIVE * max(abs(t), MIN_STEP_TIME)


@jit_inline
def step_length(h, t, t_end, t_next, level, task):
    """The length of the next attempt from t [s]: the proposal h, at most task.h_max, not
    past t_end (task.overshoot: not past task.t_stop instead, inf when the caller sets no
    bound) nor, quasi-static (level 1), past the next output t_next. A sliver left before
    the end (or, quasi-static, an output) is taken with this step: a step of a rounding
    error's length would be ill-conditioned (M / c^2). With t_stop = inf an overshooting
    step is min(h, h_max), as before the bound existed (inf - t is inf)."""
    stop = task.t_stop if task.overshoot else t_end
    hh = min(h, task.h_max, stop - t)
    if level == 1:
        hh = min(hh, t_next - t)
    if t + hh > stop - 1e-3 * hh:
        hh = stop - t
    if level == 1 and t + hh > t_next - 1e-3 * hh:
        hh = t_next - t
    return hh
