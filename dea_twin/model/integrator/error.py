"""The error norm of a step: the embedded estimate, filtered, in a weighted max norm.

The local error is the embedded estimate (weights b - b_hat of the tableau), filtered
by the stage tangent (Shampine's filter for stiff problems: (I - c J) x = est, so a
stiff mode's estimate is damped as the step damps the mode), measured in the max norm
on q weighted by :attr:`DynamicSystem.error_weights` (the spacers' G and r theta at 1,
the membrane's points at ``MEMBRANE_WEIGHT``), on the branch elongations and on the
charges: the step is accepted when that error is below ``rtol`` times the stroke scale
(and the charge scale) of the call, a normalised error <= 1. The filter reuses the
factor of the last stage's tangent (the geometry of the last stage solve is current).
"""

from __future__ import annotations

import numpy as np

from ..dynamics_kernels import dC, seg_rates, seg_scatter
from ..jit import jit_inline
from ..kernels import law_terms
from ..linalg import cho_solve
from .stage import add_stage_rates

NOT_FINITE_ERROR = 1e10      # the normalised error of an estimate that is not finite


@jit_inline
def filter_rhs(eq, ev, ee, eQ, c, level, q, Q, C, vde, L, UX, UY, UT, P, rhs, W):
    """The right-hand side of Shampine's filter (I - c J) x = est, condensed on x_q. W (N, 5):
    scratch."""
    l0, mass, cd, alpha, gk, tau, R, Vf, drop, k0 = (P.l0, P.mass, P.damping, P.alpha, P.gk,
                                                     P.tau, P.R, P.V_full, P.drop, P.k0)
    N = L.shape[0]
    n = q.shape[0]
    W[:, :] = 0.0
    for j in range(n):
        rhs[j] = 0.0
    if level == 0:
        ic = 1.0 / c
        for j in range(n):
            rhs[j] = mass[j] * (ev[j] * ic + eq[j] * ic * ic + alpha * eq[j] * ic)
        seg_rates(eq, UX, UY, UT, W)
        for i in range(N):
            for t in range(5):
                W[i, t] *= cd[i, t] * ic
    for i in range(N):
        for t in range(4):
            coef = 0.0
            if gk[i, t] != 0.0:
                coef += gk[i, t] / (1.0 + c / tau[i, t]) * ee[i, t]
            if (t == 1 or t == 2) and R[i] > 0.0:
                # -dF/dQ of the stage's charge error: through the activation (the
                # stiffness drop, the segment's tension f) or, under 'maxwell', through
                # the electrode force -1/2 (Q / C)^2 grad C
                if P.maxwell:
                    coef += (0.5 * vde[i] / C[i] * dC(L, P, C, i)
                             * eQ[i] / (1.0 + c / (R[i] * C[i])))
                elif P.law != 0:
                    f = law_terms(P.law, L[i, t], k0[i, t], l0[i, t], P.lock[t])[1]
                    coef += (drop * f * 2.0 * vde[i] / (Vf * Vf * C[i])
                             * eQ[i] / (1.0 + c / (R[i] * C[i])))
                else:
                    x = L[i, t] - l0[i, t]
                    coef += (drop * k0[i, t] * x * 2.0 * vde[i] / (Vf * Vf * C[i])
                             * eQ[i] / (1.0 + c / (R[i] * C[i])))
            W[i, t] += coef
    seg_scatter(W, UX, UY, UT, rhs)


@jit_inline
def local_error(hh, c, task, P, tab, mem, w):
    """The normalised local error of the step of length hh [s] (stage coefficient c [s])
    just solved: <= 1 meets the targets task.tol_s (strokes, elongations) and task.tol_Q
    (charges); NOT_FINITE_ERROR when the estimate is not finite."""
    n = w.eq.shape[0]
    N = w.eQ.shape[0]
    S = tab.c.shape[0]
    sl = S - 1
    level, tol_s, tol_Q, werr = task.level, task.tol_s, task.tol_Q, task.werr
    gk, tau, R, s, e_ref = P.gk, P.tau, P.R, P.s, P.e_ref
    Wq, rhs, z, C = w.Wq, w.rhs, w.z, w.C
    err = 0.0
    for j in range(n):
        w.eq[j] = 0.0
        w.ev[j] = 0.0
    for i in range(N):
        for k in range(4):
            w.ee[i, k] = 0.0
        w.eQ[i] = 0.0
    add_stage_rates(tab.err, S, hh, level == 0, w.Yv, w.Fv, w.Fe, w.FQ, w.eq, w.ev, w.ee, w.eQ)
    filter_rhs(w.eq, w.ev, w.ee, w.eQ, c, level, w.Yq[sl], w.YQ[sl], C, w.vde, w.L, w.UX,
               w.UY, w.UT, P, rhs, w.Ws)
    for j in range(n):
        z[j] = rhs[j] * s[j] / e_ref
    cho_solve(mem.bT, mem.dinv, z)
    for j in range(n):
        rhs[j] = s[j] * z[j]
    seg_rates(rhs, w.UX, w.UY, w.UT, Wq)
    for j in range(n):
        err = max(err, abs(rhs[j]) * werr[j] / tol_s)
    for i in range(N):
        for k in range(4):
            if gk[i, k] != 0.0:
                # e = (psi_e + b (l - l0)) / (1 + b): the filtered error of e
                b = c / tau[i, k]
                err = max(err, abs((w.ee[i, k] + b * Wq[i, k]) / (1.0 + b)) / tol_s)
        if R[i] > 0.0:
            dl = 0.5 * (Wq[i, 1] + Wq[i, 2])
            xQ = ((w.eQ[i] + c * w.YQ[sl, i] / (R[i] * C[i] * C[i]) * dC(w.L, P, C, i) * dl)
                  / (1.0 + c / (R[i] * C[i])))
            err = max(err, abs(xQ) / tol_Q[i])
    if not np.isfinite(err):
        err = NOT_FINITE_ERROR
    return err
