"""The events that end an integration inside an accepted step (cf. scipy's ``find_active_events``).

**Pull-in** (MODEL.md 4 and 10): taxel i has pulled in at the first time its DE's
stiffness on the time scale of its relaxation is gone,
(1 - s a_i(t)) + g_i exp(-(t - t_i) / tau_i) <= 0, with t_i the time s a_i last rose
to 1 (g_i, tau_i the DE branch; without a branch this is s a_i >= 1). It is the
relaxation modulus of the standard linear solid: the instantaneous stiffness
(1 - s a + g) k_DE carries a voltage above the static pull-in, and the branch's
share decays with tau. The event function is evaluated at the step's stages in time
order, and its zero located by linear interpolation between the last two.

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

from ..jit import jit_inline
from .records import BREAKDOWN, OK, PULL_IN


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
        # no stiffness drop: the rule does not apply (the Maxwell pull-in is the loss
        # of the stage tangent's positive definiteness, a failed step)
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


@jit_inline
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
