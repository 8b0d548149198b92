"""The compiled loop: stages, error norm, controller, energies, events, outputs, advance.

:func:`march` reads as the loop it is; each job is a unit of its own module
(:mod:`.stage`, :mod:`.error`, :mod:`.controller`, :mod:`.events`, :mod:`.dense`), inlined
into it (numba IR inlining), so the loop is compiled as one function without numba's
reference counts and allocates nothing (:func:`~dea_twin.model.jit.jit_borrowed`).
:func:`compiled_integrate` allocates its :class:`~.records.Work` (once per call) and runs
it. The records are described in :mod:`.records`.
"""

from __future__ import annotations

import numpy as np

from ..dynamics_kernels import powers, rates, second_rates, work_power
from ..jit import jit, jit_borrowed, jit_inline
from .controller import STAGE_FAILURE_SHRINK, min_step, propose, step_length
from .dense import keep_segment, write_outputs
from .error import local_error
from .events import first_event, start_pull_in
from .inputs import (input_second_rates, limit_rates, ramp_work_power, stage_field,
                     stage_input)
from .records import (BRANCH_LOST, M_C, M_ETA, M_FACTOR, M_RATES, M_REJECTED, MAX_STEPS, OK,
                      S_FACTORISATIONS, S_FAILED_STAGES, S_H, S_NEWTON, S_OUTPUTS, S_REJECTED,
                      S_STEPS, S_T_EVENT, S_TAXEL, STEP_FAILED, new_work)
from .stage import CONVERGED, NOT_POSITIVE_DEFINITE, stages, step_energy


@jit_inline
def start(y, t, task, P, mem, w):
    """Stage 0 of the first step: the state y at t, its rates, powers and second rates
    (or, continuing a chain, the rates the last step of the previous call left in
    mem.rates: first same as last, so a chain of calls takes the steps one call would),
    and the events' memory."""
    n = y.q.shape[0]
    N = y.Q.shape[0]
    level = task.level
    for j in range(n):
        w.Yq[0, j] = y.q[j]
        w.Yv[0, j] = y.v[j]
    for i in range(N):
        for k in range(4):
            w.Ye[0, i, k] = y.e[i, k]
        w.YQ[0, i] = y.Q[i]
    stage_input(task, t, w.us)
    rates(y.q, y.v, y.e, y.Q, w.us, level, P, w.Fv[0], w.Fe[0], w.FQ[0], w.L, w.UX, w.UY,
          w.UT, w.C, w.vde, w.Ya[0], w.kw, w.l0w, w.et, w.g, mem.bT, w.Ws, w.sc)
    hardware = task.ramp or task.imax < np.inf
    if task.imax < np.inf:
        limit_rates(task, P, w.FQ[0])
    if task.breakdown:
        stage_field(w.vde, w.C, P, w.Yf[0])
    w.Pw[0] = powers(y.v, y.e, w.L, w.UX, w.UY, w.UT, w.Ya[0], level, P, w.DV[0], w.Ws)
    if mem.flags[M_RATES] > 0.0:
        o = 3 * n
        r0 = mem.rates
        for j in range(n):
            w.Fv[0, j] = r0[2 * n + j]
        for i in range(N):
            for k in range(4):
                w.Fe[0, i, k] = r0[o + 4 * N + 4 * i + k]
                w.Se[0, i, k] = r0[o + 8 * N + 4 * i + k]
            w.FQ[0, i] = r0[o + 13 * N + i]
            w.SQ[0, i] = r0[o + 14 * N + i]
    elif level == 0:
        second_rates(y.v, w.Fe[0], y.Q, w.FQ[0], w.L, w.UX, w.UY, w.UT, w.C, P, w.Wq, w.Se[0],
                     w.SQ[0])
        if hardware:
            input_second_rates(task, P, w.FQ[0], w.SQ[0])
    w.Wp[0] = work_power(y.v, y.Q, w.FQ[0], w.L, w.UX, w.UY, w.UT, w.C, level, P, w.DV[0],
                         w.Ws, w.Ya[0])
    if task.ramp and level == 0:
        w.Wp[0] += ramp_work_power(task, P, w.us, w.DV[0])
    start_pull_in(t, y.crossed, task, P, w)
    if level == 1:
        for j in range(n):
            w.qrate[j] = y.v[j]


@jit_inline
def advance(y, hh, dE, dW, level, w):
    """The state y to the end of the accepted step of length hh (its last stage, stiffly
    accurate), which becomes stage 0 of the next (first same as last)."""
    n = y.q.shape[0]
    N = y.Q.shape[0]
    sl = w.Yq.shape[0] - 1
    y.energy[0] += dE
    y.energy[1] += dW
    for j in range(n):
        if level == 1:
            w.qrate[j] = (w.Yq[sl, j] - y.q[j]) / hh
            y.v[j] = w.qrate[j]
        else:
            y.v[j] = w.Yv[sl, j]
        y.q[j] = w.Yq[sl, j]
        w.Yq[0, j] = y.q[j]
        w.Yv[0, j] = y.v[j]
        w.Fv[0, j] = w.Fv[sl, j]
    for i in range(N):
        for k in range(4):
            y.e[i, k] = w.Ye[sl, i, k]
            w.Ye[0, i, k] = y.e[i, k]
            w.Fe[0, i, k] = w.Fe[sl, i, k]
            w.Se[0, i, k] = w.Se[1, i, k]
        w.SQ[0, i] = w.SQ[1, i]
        y.Q[i] = w.YQ[sl, i]
        w.YQ[0, i] = y.Q[i]
        w.FQ[0, i] = w.FQ[sl, i]
        w.Ya[0, i] = w.Ya[sl, i]
        w.DV[0, i] = w.DV[sl, i]
        w.Yf[0, i] = w.Yf[sl, i]
    w.Pw[0] = w.Pw[sl]
    w.Wp[0] = w.Wp[sl]


@jit_borrowed
def march(y, t, h, task, P, tab, out, mem, w):
    """Integrate the state y (advanced in place) from t [s] to out.t[-1], first step h [s],
    with the tableau tab; fills out at its times; returns a code of :mod:`.records`.
    Allocates nothing (compiled without reference counts)."""
    T = out.t.shape[0]
    S = tab.c.shape[0]
    sl = S - 1                  # stiffly accurate: the last stage is the solution
    t_end = out.t[T - 1]
    gam = tab.A[sl, sl]
    level = task.level
    stats = out.stats
    start(y, t, task, P, mem, w)
    k_out = steps = rejected = newton = failed = factorisations = int(0)
    code = OK
    # the stepper's memory from call to call (the factor in mem.bT, mem.dinv for c_factor)
    w.factor[0] = 1 if mem.flags[M_FACTOR] > 0.0 else 0
    w.eta[0] = mem.flags[M_ETA]
    c_factor = mem.flags[M_C]
    just_rejected = mem.flags[M_REJECTED] > 0.0
    while k_out < T:
        if steps + rejected >= task.max_steps:
            code = MAX_STEPS
            break
        # -- the stages of an attempt of length hh
        hh = step_length(h, t, t_end, out.t[k_out], level, task)
        c = gam * hh
        if c != c_factor:
            w.factor[0] = 0
            w.eta[0] = 1.0
            c_factor = c
        st, its, nf = stages(y, t, hh, c, task, P, tab, mem, w)
        newton += its
        factorisations += nf
        if st != CONVERGED:
            failed += 1
            w.factor[0] = 0
            h = STAGE_FAILURE_SHRINK * hh
            if h < min_step(t):
                code = BRANCH_LOST if (st == NOT_POSITIVE_DEFINITE and level == 1) \
                    else STEP_FAILED
                stats[S_T_EVENT] = t
                break
            continue
        # -- the error norm and the controller (fixed steps: always accepted)
        accepted, h_next = True, h
        if not task.fixed:
            err = local_error(hh, c, task, P, tab, mem, w)
            accepted, h_next = propose(err, hh, h, tab.expo, just_rejected)
        if not accepted:
            rejected += 1
            just_rejected = True
            h = h_next
            if h < min_step(t):
                code = STEP_FAILED
                stats[S_T_EVENT] = t
                break
            continue
        # -- accepted: the energies, the events, the outputs in (t, t_new]
        dE, dW = step_energy(hh, level, tab, w, P)
        t_new = t + hh
        event, index, t_event = first_event(t, hh, y.crossed, task, P, tab, w)
        if level == 0:
            second_rates(w.Yv[sl], w.Fe[sl], w.YQ[sl], w.FQ[sl], w.L, w.UX, w.UY, w.UT, w.C, P,
                         w.Wq, w.Se[1], w.SQ[1])
            if task.ramp or task.imax < np.inf:
                input_second_rates(task, P, w.FQ[sl], w.SQ[1])
        k_out = write_outputs(k_out, t, hh, t_event, dE, dW, y, level, out, w)
        if task.overshoot and k_out == T:
            keep_segment(t, t_new, out, w)
        if event != OK:
            code = event
            stats[S_T_EVENT] = t_event
            stats[S_TAXEL] = index
            break
        # -- advance (the last stage becomes stage 0: first same as last)
        steps += 1
        advance(y, hh, dE, dW, level, w)
        t = t_new
        if not task.fixed:
            h = h_next
            just_rejected = False
    stats[S_STEPS] = steps
    stats[S_REJECTED] = rejected
    stats[S_NEWTON] = newton
    stats[S_FAILED_STAGES] = failed
    stats[S_FACTORISATIONS] = factorisations
    stats[S_H] = h
    stats[S_OUTPUTS] = k_out
    mem.flags[M_C] = c_factor
    mem.flags[M_ETA] = w.eta[0]
    mem.flags[M_FACTOR] = 1.0 if w.factor[0] == 1 else 0.0
    mem.flags[M_REJECTED] = 1.0 if just_rejected else 0.0
    mem.flags[M_RATES] = 0.0
    return code


@jit
def compiled_integrate(y, t, h, task, P, tab, out, mem):
    """The compiled integration: allocates the :class:`~.records.Work` of :func:`march`
    (one per integration), then runs it; arguments as :func:`march`."""
    w = new_work(y.q.shape[0], y.Q.shape[0], tab.c.shape[0])
    return march(y, t, h, task, P, tab, out, mem, w)
