"""The events that end an integration inside an accepted step (cf. scipy's ``find_active_events``).

**Pull-in** (MODEL.md 4 and 10): taxel i has pulled in at the first time its DE's
stiffness on the time scale of its relaxation is gone,
(1 - s a_i(t)) + g_i exp(-(t - t_i) / tau_i) <= 0, with t_i the time s a_i last rose
to 1 (g_i, tau_i the DE branch; without a branch this is s a_i >= 1). It is the
relaxation modulus of the standard linear solid: the instantaneous stiffness
(1 - s a + g) k_DE carries a voltage above the static pull-in, and the branch's
share decays with tau. The event function is evaluated at the step's stages in time
order, and its zero located by linear interpolation between the last two.

**The Maxwell pull-in** (MODEL.md 11 in time, electromechanics 'maxwell', the inertial
level): taxel i has pulled in at the first time its static stability under its present
voltage is lost: the Hessian in q of the enthalpy Pi + W at the state (q, the branch
elongations e held, the DE voltages v = Q / C (R > 0) or the input u (R = 0) held) is
no longer positive definite, by the statics' certificate (the scaled banded Cholesky of
:func:`~dea_twin.model.linalg.cholesky_scaled`, every pivot >= PIVOT_FLOOR times the
largest diagonal entry). That Hessian is the quasi-static level's stage tangent without
its step terms (:func:`~dea_twin.model.dynamics_kernels.stiffness_at`, the stiffness of
``modes``), so this is the instant a quasi-static twin would lose its branch (there a
FOLD, ``BRANCH_LOST``), and at rest the fold of the static voltage branch that ``trace``
reports. The time is that of the first stage, in time order, at which the Hessian is
not positive definite (tested at the step's end, then, when it fails there, at the
stages before it): an upper bound within the step's stage spacing, not interpolated.
The taxel is the one that carries most of the softest mode of the Hessian at the step's
start, the last stable state (inverse iteration on its factor); the first pivot that
fails is no guide, since near a fold of one taxel its neighbours' own blocks soften
too (seen: the fold of taxel 2 failed first in taxel 1's block). The
trajectory ends there, as at the stiffness drop's pull-in (Trajectory.events kind
'pull_in'). At the quasi-static level the same loss is the stage tangent's, a FOLD.

**Breakdown** (MODEL.md 11 in time, task.breakdown): taxel i breaks down at the first
time its DE's field E_i = v_i / z_i reaches E_b, in the form eps E_i >= eps E_b
(w.Yf, :func:`~.inputs.stage_field`, against task.eb) at the stages in time order, its
crossing located by linear interpolation as the pull-in's. It is not a failure: the
caller shorts the taxel from that time and goes on (dea_twin/model/hardware_response.py).

**Adding an event** (MODEL.md 12: a fault, a dielectric breakdown): write its event
function beside :func:`pull_in` (its memory from step to step as arrays of the
:class:`~.records.Work` record, set at the start by a function like
:func:`start_pull_in`), give it a return code in :mod:`.records`, and take the
earliest of the events in :func:`first_event`. The loop then stops at that time: the
outputs up to it are written and the state is the last accepted step's.
"""

from __future__ import annotations

import numpy as np

from ..dynamics_kernels import electrodes, segments, stiffness_at
from ..jit import jit_borrowed, jit_inline
from ..kernels import SCRATCH_L
from ..linalg import cho_solve, cholesky_scaled
from .inputs import stage_input
from .records import BREAKDOWN, OK, PULL_IN

# The Maxwell pull-in's taxel: inverse iterations for the lowest mode (near a fold the
# lowest eigenvalue is far below the next, so a few are plenty).
INVERSE_ITERATIONS = 8


@jit_inline
def stiffness_left(sa, g, tau, crossed, t):
    """1 - s a + g exp(-(t - t_cross) / tau) (the pull-in rule; 1 - s a + g when not
    crossed yet at this value)."""
    if np.isnan(crossed):
        return 1.0 - sa + g
    return 1.0 - sa + g * np.exp(-(t - crossed) / tau)


@jit_inline
def start_pull_in(t, crossed, task, P, w):
    """The pull-in rule's memory at the start of the call: s a_i and the stiffness left
    at stage 0 (its activations w.Ya[0] current)."""
    for i in range(crossed.shape[0]):
        w.sa_prev[i] = P.drop * w.Ya[0, i]
        w.left_prev[i] = stiffness_left(w.sa_prev[i], task.gde[i], task.taude[i], crossed[i],
                                        t)


@jit_inline
def pull_in(t, hh, crossed, task, P, tab, w):
    """The first pull-in in the accepted step [t, t + hh]: (taxel, time) ((-1, t + hh):
    none). Updates the crossing times (crossed, (N,)) and the rule's memory for the
    next step."""
    S = tab.c.shape[0]
    sl = S - 1
    drop = P.drop
    t_new = t + hh
    event = -1
    t_event = t_new
    if P.maxwell:
        # no stiffness drop: the rule does not apply. At the inertial level the Maxwell
        # pull-in (the Hessian of Pi + W at the present voltage); quasi-static, the loss
        # of the stage tangent's positive definiteness is the march's BRANCH_LOST
        if task.level == 0:
            return maxwell_pull_in(t, hh, task, P, tab, w)
        return event, t_event
    for i in range(crossed.shape[0]):
        tp = t
        sp = w.sa_prev[i]
        lp = w.left_prev[i]
        for m in range(1, S):
            sj = tab.time_order[m]
            ts = t + tab.c[sj] * hh
            sa = drop * w.Ya[sj, i]
            if np.isnan(crossed[i]) and sa >= 1.0:
                crossed[i] = tp + (1.0 - sp) / (sa - sp) * (ts - tp) if sa != sp else ts
            elif not np.isnan(crossed[i]) and sa < 1.0:
                crossed[i] = np.nan
            lf = stiffness_left(sa, task.gde[i], task.taude[i], crossed[i], ts)
            if lf <= 0.0:
                te = tp + lp / (lp - lf) * (ts - tp) if lp > lf else ts
                if te < t_event:
                    t_event = te
                    event = i
                break
            tp, sp, lp = ts, sa, lf
        w.sa_prev[i] = drop * w.Ya[sl, i]
        w.left_prev[i] = stiffness_left(w.sa_prev[i], task.gde[i], task.taude[i], crossed[i],
                                        t_new)
    return event, t_event


@jit_borrowed
def stable_at(si, P, w):
    """Whether the Hessian in q of Pi + W at stage si (q = w.Yq[si], e = w.Ye[si] held, the DE
    voltages held: w.YQ[si] / C where R > 0, the input w.us where R = 0) is positive
    definite (:func:`~dea_twin.model.linalg.cholesky_scaled`'s certificate): its scaled
    factor in w.Kb, w.Kd (those pivots reached; w.Kd 0 from the one that failed on).
    Writes stage si's segment geometry and electrodes into w (L, UX, UY, UT, C, vde); the
    scratch kw, l0w, et, rhs, Hz, Kx are overwritten."""
    q = w.Yq[si]
    n = q.shape[0]
    segments(q, P, w.L, w.UX, w.UY, w.UT, w.sc)
    electrodes(w.L, w.us, w.YQ[si], 0.0, P, w.C, w.Kx[0], w.vde)
    stiffness_at(q, w.Ye[si], w.vde, w.C, P, w.L, w.UX, w.UY, w.UT, w.kw, w.l0w, w.et,
                 w.Kx[1], w.rhs, w.Kb, w.sc)
    for j in range(n):
        w.Kd[j] = 0.0
    return cholesky_scaled(w.Kb, w.Kb, w.Hz, w.Kd, P.s, P.e_ref, w.z[:0], w.sc[SCRATCH_L])


@jit_inline
def softest_taxel(w):
    """The taxel (0-based) that carries most of the lowest mode of the positive definite
    Hessian factorised in w.Kb, w.Kd (:func:`stable_at`): INVERSE_ITERATIONS of inverse
    iteration from a uniform start (scaled coordinates, in w.z), then the taxel whose
    coordinates 9 i .. 9 i + 8 hold the largest share of its square."""
    x = w.z
    n = x.shape[0]
    for j in range(n):
        x[j] = 1.0
    for _ in range(INVERSE_ITERATIONS):
        cho_solve(w.Kb, w.Kd, x)
        big = 0.0
        for j in range(n):
            big = max(big, abs(x[j]))
        for j in range(n):
            x[j] /= big
    best, taxel = -1.0, 0
    for i in range((n + 2) // 9):
        share = 0.0
        for j in range(9 * i, min(9 * i + 9, n)):
            share += x[j] * x[j]
        if share > best:
            best, taxel = share, i
    return taxel


@jit_borrowed
def maxwell_pull_in(t, hh, task, P, tab, w):
    """The Maxwell pull-in in the accepted step [t, t + hh] (module docstring): (taxel,
    time) ((-1, t + hh): none). When it happens, w's segment geometry, electrodes and
    input are set back to the step's end (the march reads them after the events)."""
    S = tab.c.shape[0]
    sl = S - 1
    t_new = t + hh
    if stable_at(int(sl), P, w):
        return -1, t_new
    t_event = t_new
    for m in range(1, S):
        sj = tab.time_order[m]
        ts = t + tab.c[sj] * hh
        if sj == sl or not ts < t_new:
            break
        stage_input(task, ts, w.us)
        if not stable_at(int(sj), P, w):
            t_event = ts
            break
    # the taxel: the one the softest mode of the step's start (still stable) lives on;
    # a call that starts unstable: the one whose coordinates hold the first pivot that fails
    stage_input(task, t, w.us)
    if stable_at(int(0), P, w):
        taxel = softest_taxel(w)
    else:
        taxel = (w.Yq.shape[1] - 1) // 9
        for j in range(w.Yq.shape[1]):
            if w.Kd[j] == 0.0:
                taxel = j // 9
                break
    stage_input(task, t + tab.c[sl] * hh, w.us)
    stable_at(int(sl), P, w)             # the step's end again (a call: not inlined here)
    return taxel, t_event


@jit_borrowed
def breakdown(t, hh, task, tab, w):
    """The first breakdown in the accepted step [t, t + hh]: (taxel, time) ((-1, t + hh):
    none); at the step's start already (a field at E_b when the call starts): time t."""
    S = tab.c.shape[0]
    eb = task.eb
    event = -1
    t_event = t + hh
    for i in range(eb.shape[0]):
        fp = w.Yf[0, i]
        if fp >= eb[i]:
            if t < t_event:
                t_event = t
                event = i
            continue
        tp = t
        for m in range(1, S):
            sj = tab.time_order[m]
            ts = t + tab.c[sj] * hh
            f = w.Yf[sj, i]
            if f >= eb[i]:
                te = tp + (eb[i] - fp) / (f - fp) * (ts - tp)
                if te < t_event:
                    t_event = te
                    event = i
                break
            tp, fp = ts, f
    return event, t_event


@jit_inline
def first_event(t, hh, crossed, task, P, tab, w):
    """The earliest event in the accepted step [t, t + hh]: (code, index, time); code OK
    (index -1, time t + hh) when none: a pull-in, or (task.breakdown) a breakdown."""
    taxel, t_event = pull_in(t, hh, crossed, task, P, tab, w)
    if task.breakdown:
        broken, t_broken = breakdown(t, hh, task, tab, w)
        if broken >= 0 and (taxel < 0 or t_broken < t_event):
            return BREAKDOWN, broken, t_broken
    if taxel >= 0:
        return PULL_IN, taxel, t_event
    return OK, taxel, t_event
