"""The implicit stages of one step, and the tableau's quadrature over them.

**One implicit stage.** With psi the known part of a stage (y = psi + c y'), the branch
elongations and the charges are *explicit* in q (e = (psi_e + b (l - l0)) / (1 + b),
b = c / tau; Q = (psi_Q + c u / R) / (1 + c / (R C(q)))), and v = (q - psi_q) / c. So
e and Q are integrated in the same stage as q (not lagged): the stage is one system
in q, M (v - psi_v) / c + D v + grad(V + W_stage) = 0, whose tangent
M / c^2 + D / c + K_stage is a symmetric band (the branch folded into each segment's
spring, :func:`~dea_twin.model.dynamics_kernels.fold`), factorised by the compiled banded
Cholesky of :mod:`dea_twin.model.linalg`. The Newton iteration on it is simplified: the
factor is kept across iterations, all stages and following steps while the step is the
same and the iteration contracts by at least 2 per iteration, else re-evaluated at the
current iterate. The tangent drops two small non-symmetric terms (dD/dq q', and the
change of a with C(q) when R > 0); the iteration converges linearly, to ``newton_tol``.
Quasi-static (M = D = 0): q is the minimum of V + W at the stage's e and a.

**Under 'maxwell'** (MODEL.md 11) the stage residual has the electrode force
-1/2 v^2 grad C with v = Q(q) / C(q), Q the stage's charge above (v = u where R = 0).
Q depends on q only through C, so this force is the gradient of a function of C(q)
alone and its exact derivative is symmetric: the tangent contains it whole,
-1/2 v^2 Hess C + v^2 / (C (1 + c / (R C))) grad C grad C^T (the second term the
charge held over the stage's RC; 0 where R = 0). Hess C is C'' grad lbar grad lbar^T
(:func:`~dea_twin.model.dynamics_kernels.maxwell_tangent`) plus C' Hess lbar (the DE
segments' electrode tension folded into their springs,
:func:`~dea_twin.model.dynamics_kernels.fold_general`). Unlike the stiffness drop's
dropped term this one is kept because it is the one that can make the tangent
indefinite (the Maxwell pull-in): with it a stage that is not positive definite is one
the physics has lost, not one the approximation has. The default (stiffness drop, the
paper's laws) takes neither branch: one flag per stage.

**Other segment laws** ('tension_only', 'neo_hookean', 'gent') fold into the same
linear springs at the current lengths (fold_general: exact gradient and Hessian, the
branch linear on top). A Gent segment at or past locking has no finite tension: the
stage is NOT_FINITE and the step is cut, also when only the last Newton correction
lands there; no state past locking is ever accepted.

**The guess** of a stage: a Taylor expansion from the computed stage nearest in time
(q, q', q'' there, and q''' from the next nearest), O(h^4); quasi-static, the last
step's rate of q.

**The energy terms** (dissipated, work by the sources) are the tableau's quadrature
(weights b, the last row of A) of their powers at the stages; quasi-static work: the
trapezoidal rule in a along the stages.
"""

from __future__ import annotations

import numpy as np

from .. import kernels
from ..dynamics_kernels import (add_outer, electrodes, fold, maxwell_tangent, powers, seg_rates,
                                seg_scatter, segments, slots, work_power)
from ..geometry import BANDWIDTH
from ..jit import jit_inline
from ..kernels import SCRATCH_L
from ..linalg import back_solve, cho_solve, cholesky_scaled
from ..status import Status
from .inputs import limit_current, ramp_work_power, stage_field, stage_input

# Codes of a stage solve, members of the model's status table (plain ints for numba).
CONVERGED = Status.CONVERGED.value
NOT_CONVERGED = Status.MAX_ITERATIONS.value        # no contraction, or out of iterations
NOT_POSITIVE_DEFINITE = Status.SADDLE.value        # the stage tangent is not positive definite
NOT_FINITE = Status.NOT_FINITE.value


@jit_inline
def add_stage_rates(row, count, hh, with_q, Yv, Fv, Fe, FQ, aq, av, ae, aQ):
    """a += hh sum_{j < count} row[j] (rate of stage j): the known part of a stage
    (row: its row of A) and the embedded error estimate (row: b - b_hat) are both this
    sum. q gets the stage's Yv and v its Fv (when with_q), e its Fe, Q its FQ; a stage of
    zero weight is skipped."""
    n = aq.shape[0]
    N = aQ.shape[0]
    for sj in range(count):
        w = hh * row[sj]
        if w == 0.0:
            continue
        if with_q:
            for j in range(n):
                aq[j] += w * Yv[sj, j]
                av[j] += w * Fv[sj, j]
        for i in range(N):
            for k in range(4):
                ae[i, k] += w * Fe[sj, i, k]
            aQ[i] += w * FQ[sj, i]


# Inlined into the loop (and so compiled with march's options: no reference counts). A
# call passes the records flattened, every array's pointer, shape and strides one
# argument: with the fields MODEL.md 11 and 12 added to Task, Work and Constants, the
# call of each stage made the 50 ms step response's integration 1.15x as long with every
# key off against the code before issues 21 and 22 (2.08 against 1.81 ms, the minima of
# 200 interleaved runs); inlined, 1.76 against 1.74 ms (120 runs).
@jit_inline
def solve_stage(si, c, task, P, mem, w):
    """Solve implicit stage si, y = psi + c y' (psi in w.psq, w.psv, w.pse, w.psQ), for
    q = w.Yq[si] (in place, from its guess); fills its v, e, Q, a (w.Yv[si], w.Ye[si],
    w.YQ[si], w.Ya[si]), w.C, w.vde and the segment geometry. Returns (code, iterations,
    factorisations), code one of CONVERGED, NOT_CONVERGED, NOT_POSITIVE_DEFINITE,
    NOT_FINITE.

    Simplified Newton: the factor of the stage tangent in (mem.bT, mem.dinv) is reused
    while w.factor[0] says it is valid for this c (every implicit stage of a step has the
    same c) and the iteration contracts by at least 2 per step; otherwise the tangent is
    evaluated and factorised again at the current iterate (w.factor[0] set)."""
    q, v, e, Q, a = w.Yq[si], w.Yv[si], w.Ye[si], w.YQ[si], w.Ya[si]
    psq, psv, pse, psQ = w.psq, w.psv, w.pse, w.psQ
    L, UX, UY, UT, C, vde, g, z, sc = w.L, w.UX, w.UY, w.UT, w.C, w.vde, w.g, w.z, w.sc
    bT, dinv, factor, eta = mem.bT, mem.dinv, w.factor, w.eta
    # the stage's input u (w.us, :func:`.inputs.stage_input`: the held u, or the piece's
    # ramp at the stage's time)
    u, level, newton_tol, max_newton = w.us, task.level, task.newton_tol, task.max_newton
    limited = task.imax < np.inf
    mass, cd, alpha, s, e_ref = P.mass, P.damping, P.alpha, P.s, P.e_ref
    N = P.r.shape[0]
    n = q.shape[0]
    U = BANDWIDTH
    ie = 1.0 / e_ref
    ic = 1.0 / c
    dz_prev = np.inf
    fresh = 0
    code = NOT_CONVERGED
    its = max_newton
    for it in range(max_newton):
        new = factor[0] == 0
        segments(q, P, L, UX, UY, UT, sc)
        electrodes(L, u, psQ, c, P, C, Q, vde)
        if limited:
            limit_current(psQ, c, task, P, C, Q, vde)
        fold(L, vde, pse, c, P, w.kw, w.l0w, e, a)
        # P.gg[:0]: no Maxwell weights (the electrode force is maxwell_tangent's, below)
        V = kernels._evaluate(q, w.kw, w.l0w, int(0), P.lock, P.r, P.H, P.kF, P.HF, P.gg[:0],
                              P.gg, P.clamp, P.has_frame, P.has_gravity, int(2 if new else 1),
                              g, bT, sc)
        if not np.isfinite(V):
            code, its = NOT_FINITE, it
            break
        if new and P.maxwell:
            maxwell_tangent(L, UX, UY, UT, C, vde, c, False, P, bT, sc)
        if level == 0:
            for j in range(n):
                vq = (q[j] - psq[j]) * ic
                v[j] = vq
                g[j] += mass[j] * ((vq - psv[j]) * ic + alpha * vq)
                if new:
                    bT[j, U] += mass[j] * (ic * ic + alpha * ic)
            seg_rates(v, UX, UY, UT, w.Ws)
            for i in range(N):
                for t in range(5):
                    w.Ws[i, t] *= cd[i, t]
            seg_scatter(w.Ws, UX, UY, UT, g)
            if new:
                for i in range(N):
                    for t in range(5):
                        if cd[i, t] > 0.0:
                            m = slots(i, t, N, UX, UY, UT, w.cols, w.vals)
                            add_outer(bT, w.cols, w.vals, m, cd[i, t] * ic)
        for j in range(n):
            z[j] = -g[j] * s[j] * ie
        if new:
            fresh += 1
            if not cholesky_scaled(bT, bT, w.Hz, dinv, s, e_ref, z, sc[SCRATCH_L]):
                factor[0] = 0
                code, its = NOT_POSITIVE_DEFINITE, it + 1
                break
            back_solve(bT, dinv, z)
            factor[0] = 1
        else:
            cho_solve(bT, dinv, z)
        dz = 0.0
        for j in range(n):
            dz = max(dz, abs(z[j]))
            q[j] += s[j] * z[j]
        if not np.isfinite(dz):
            factor[0] = 0
            code, its = NOT_FINITE, it + 1
            break
        done = dz <= newton_tol
        if not done and it == 0:
            # Hairer & Wanner's stopping rule with the contraction of the last stage: the
            # error left after this correction is about eta * dz.
            done = max(eta[0], 1e-4) ** 0.8 * dz <= newton_tol
        if not done and it > 0:
            rate = dz / dz_prev
            if rate >= 1.0 and new:
                code, its = NOT_CONVERGED, it + 1
                break
            if rate > 0.5 and not new:
                factor[0] = 0                    # contracts too slowly: a new tangent
            if rate < 1.0:
                eta[0] = rate / (1.0 - rate)
            done = rate < 1.0 and rate / (1.0 - rate) * dz <= newton_tol
        dz_prev = dz
        if done:
            # The stage's other variables at the final q (explicit in q).
            segments(q, P, L, UX, UY, UT, sc)
            electrodes(L, u, psQ, c, P, C, Q, vde)
            if limited:
                limit_current(psQ, c, task, P, C, Q, vde)
            if not fold(L, vde, pse, c, P, w.kw, w.l0w, e, a):
                factor[0] = 0                    # landed past Gent's locking: rejected
                code, its = NOT_FINITE, it + 1
                break
            if level == 0:
                for j in range(n):
                    v[j] = (q[j] - psq[j]) * ic
            code, its = CONVERGED, it + 1
            break
    return code, its, fresh


@jit_inline
def guess(si, hh, y, level, tab, w):
    """The starting q of stage si (w.Yq[si]) of the step of length hh from the state y."""
    TC = tab.c
    n = y.q.shape[0]
    Yq, Yv, Fv = w.Yq, w.Yv, w.Fv
    jn, kn = 0, -1
    for sj in range(1, si):
        if abs(TC[sj] - TC[si]) < abs(TC[jn] - TC[si]):
            jn = sj
    for sj in range(si):
        if sj != jn and TC[sj] != TC[jn] and (
                kn < 0 or abs(TC[sj] - TC[si]) < abs(TC[kn] - TC[si])):
            kn = sj
    ch = (TC[si] - TC[jn]) * hh
    # ch q^(3) / 6 = wj (q''_jn - q''_kn): the difference quotient at the two stages
    wj = ch / (6.0 * (TC[jn] - TC[kn]) * hh) if kn >= 0 else 0.0
    if kn < 0:
        kn = jn
    for j in range(n):
        if level == 0:
            Yq[si, j] = (Yq[jn, j] + ch * (Yv[jn, j] + ch * (
                0.5 * Fv[jn, j] + wj * (Fv[jn, j] - Fv[kn, j]))))
        else:
            Yq[si, j] = y.q[j] + TC[si] * hh * w.qrate[j]


@jit_inline
def stages(y, t, hh, c, task, P, tab, mem, w):
    """The implicit stages 1..S-1 of the step of length hh [s] from the state y at t [s],
    c = gamma hh: each one's input (:func:`.inputs.stage_input`), known part psi, guess,
    solve, rates (w.Fv, w.Fe, w.FQ) and powers
    (w.Pw, w.Wp, w.DV). Returns (code of the first stage that failed, else CONVERGED;
    Newton iterations; factorisations)."""
    S = tab.c.shape[0]
    n = y.q.shape[0]
    N = y.Q.shape[0]
    R, level = P.R, task.level
    ic = 1.0 / c
    st = CONVERGED
    newton = 0
    fresh = 0
    for si in range(1, S):
        # psi = y + h sum_{j < si} A[si, j] F_j
        for j in range(n):
            w.psq[j] = y.q[j]
            w.psv[j] = y.v[j]
        for i in range(N):
            for k in range(4):
                w.pse[i, k] = y.e[i, k]
            w.psQ[i] = y.Q[i]
        add_stage_rates(tab.A[si], si, hh, True, w.Yv, w.Fv, w.Fe, w.FQ, w.psq, w.psv, w.pse,
                        w.psQ)
        guess(si, hh, y, level, tab, w)
        stage_input(task, t + tab.c[si] * hh, w.us)
        st, its, nf = solve_stage(si, c, task, P, mem, w)
        newton += its
        fresh += nf
        if st != CONVERGED:
            break
        for j in range(n):
            w.Fv[si, j] = (w.Yv[si, j] - w.psv[j]) * ic
        for i in range(N):
            for k in range(4):
                w.Fe[si, i, k] = (w.Ye[si, i, k] - w.pse[i, k]) * ic
            w.FQ[si, i] = (w.YQ[si, i] - w.psQ[i]) * ic if R[i] > 0.0 else 0.0
        w.Pw[si] = powers(w.Yv[si], w.Ye[si], w.L, w.UX, w.UY, w.UT, w.Ya[si], level, P,
                          w.DV[si], w.Ws)
        w.Wp[si] = work_power(w.Yv[si], w.YQ[si], w.FQ[si], w.L, w.UX, w.UY, w.UT, w.C, level,
                              P, w.DV[si], w.Ws, w.Ya[si])
        if task.ramp and level == 0:
            w.Wp[si] += ramp_work_power(task, P, w.us, w.DV[si])
        if task.breakdown:
            stage_field(w.vde, w.C, P, w.Yf[si])
    return st, newton, fresh


@jit_inline
def step_energy(hh, level, tab, w, P):
    """(dissipated energy, work by the sources) [J] over the accepted step of length hh:
    the tableau's quadrature (b = the last row of A) of the powers at the stages; the
    quasi-static work is the trapezoidal rule in a along the stages in time order (no
    rate of q at the stages); under 'maxwell', at both levels, the electrode force's work
    int 1/2 v^2 dC by the same rule in C (w.DV holds C there,
    :func:`~dea_twin.model.dynamics_kernels.powers`; v^2 = V_full^2 a): exact while v
    is held (R = 0), second order in the stages' spacing where it charges."""
    S = tab.c.shape[0]
    N = w.Ya.shape[1]
    sl = S - 1
    TA, Pw, Wp = tab.A, w.Pw, w.Wp
    dE = 0.0
    dW = 0.0
    for sj in range(S):
        dE += hh * TA[sl, sj] * Pw[sj]
        dW += hh * TA[sl, sj] * Wp[sj]
    if level == 1 or P.maxwell:
        dW = 0.0
        for m in range(1, S):
            s0, s1 = tab.time_order[m - 1], tab.time_order[m]
            for i in range(N):
                if P.maxwell:
                    dW += (0.25 * P.V_full * P.V_full * (w.Ya[s0, i] + w.Ya[s1, i])
                           * (w.DV[s1, i] - w.DV[s0, i]))
                else:
                    dW += 0.5 * (w.DV[s0, i] + w.DV[s1, i]) * (w.Ya[s1, i] - w.Ya[s0, i])
    return dE, dW
