"""The compiled physics of the time response (MODEL.md 10), per segment and per state.

The counterpart for :mod:`dea_twin.model.dynamics` of what :mod:`dea_twin.model.kernels`
is for the static energy: the functions every compiled caller (the stepper of
:mod:`dea_twin.model.integrator`, the outputs of :class:`~dea_twin.model.dynamics.DynamicSystem`)
shares. Every one takes the named constants record :class:`Constants` ``P`` of
:meth:`DynamicSystem.packed` (read as ``P.gk``, never by position) and the caller's
work arrays; none allocates but the entry points marked so (``jit``, numba's runtime on).

The five segments of a taxel are kernels.SPRING_TAILS / SPRING_HEADS (their x slots in
the 11 local coordinates); the DE segments (1, 2) also depend on theta (slot 6). Per
taxel i and segment t: L (N, 5) lengths [m], (UX, UY) (N, 5) unit vectors, UT (N, 5)
dl/dtheta [m/rad] (nonzero for the DE segments only).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import kernels
from .geometry import BANDWIDTH
from .jit import jit, jit_borrowed, jit_inline
from .kernels import (SCRATCH_G, SCRATCH_X, SPRING_HEADS, SPRING_TAILS, free_slot,
                      law_terms, local, local_scratch, separation)


class Constants(NamedTuple):
    """The constants of one :class:`~dea_twin.model.dynamics.DynamicSystem` that every
    compiled function takes (N taxels, n = 9N - 2 coordinates; SI units)."""

    k0: np.ndarray          # (N, 5) [N/m] segment stiffnesses, DE unactivated
    l0: np.ndarray          # (N, 5) [m] rest lengths
    r: np.ndarray           # (N,) [m] spacer radii
    H: np.ndarray           # (N, 2) [m] bias anchors
    kF: np.ndarray          # (N,) [N/m] frame springs (zeros: no frame)
    HF: np.ndarray          # (N, 2) [m] frame anchors
    gg: np.ndarray          # (n,) [N, N m] gravity gradient (zeros: no gravity)
    clamp: np.ndarray       # (2,) [m] the right clamp
    has_frame: bool
    has_gravity: bool
    mass: np.ndarray        # (n,) [kg, kg m^2] diagonal of M
    damping: np.ndarray     # (N, 5) [N s/m] dashpots c_j along the segments
    alpha: float            # [1/s] mass-proportional damping
    gk: np.ndarray          # (N, 4) [N/m] Maxwell branch stiffnesses g k
    tau: np.ndarray         # (N, 4) [s] branch relaxation times
    R: np.ndarray           # (N,) [Ohm] electrode resistances (0: ideal source)
    V_full: float           # [V] full-activation voltage
    drop: float             # activation drop s (k_DE (1 - s a))
    capk: np.ndarray        # (N,) [F/m^4] C = capk A^2
    s: np.ndarray           # (n,) [m, rad] the solver's coordinate scales (z = q / s)
    e_ref: float            # [J] the solver's energy unit
    law: int                # the membrane law (kernels.LAW_CODES: 0 linear, the paper's)
    lock: np.ndarray        # (4,) Gent's J_m of S_i1, DE_i1, DE_i2, S_i2 (law 'gent')
    maxwell: bool           # electromechanics 'maxwell' (False: the stiffness drop)



@jit_inline
def capacitance_at(L, P, i):
    """C_i [F] of taxel i at lengths L (N, 5): capk A^2, A = pi (2 r lbar + lbar^2)
    (MODEL.md 5; the formula of :func:`electrodes`)."""
    lbar = 0.5 * (L[i, 1] + L[i, 2])
    A = np.pi * (2.0 * P.r[i] * lbar + lbar * lbar)
    return P.capk[i] * A * A


@jit_inline
def capacitance_curvature(L, P, i):
    """(C'(lbar), C''(lbar)) [F/m, F/m^2] of taxel i at lengths L (N, 5): C = capk A^2,
    A = pi (2 r lbar + lbar^2), lbar the mean DE length (MODEL.md 5)."""
    capk, r = P.capk, P.r
    lbar = 0.5 * (L[i, 1] + L[i, 2])
    A = np.pi * (2.0 * r[i] * lbar + lbar * lbar)
    dA = 2.0 * np.pi * (r[i] + lbar)
    return 2.0 * capk[i] * A * dA, 2.0 * capk[i] * (dA * dA + 2.0 * np.pi * A)


@jit_inline
def segments(q, P, L, UX, UY, UT, sc):
    """Per taxel and segment: length L (N, 5), unit vector (UX, UY) (N, 5) and dl/dtheta UT
    (N, 5) (nonzero for the DE segments). sc: :func:`kernels.local_scratch`."""
    r, Hb, clamp = P.r, P.H, P.clamp
    N = r.shape[0]
    X = sc[SCRATCH_X]
    for i in range(N):
        local(q, i, N, clamp, X)
        cth, sth = np.cos(X[6]), np.sin(X[6])
        rc0, rc1 = r[i] * cth, r[i] * sth
        for t in range(5):
            ux, uy = separation(X, t, rc0, rc1, Hb[i])
            ll = np.sqrt(ux * ux + uy * uy)
            L[i, t] = ll
            il = 1.0 / ll
            UX[i, t] = ux * il
            UY[i, t] = uy * il
            UT[i, t] = (UX[i, t] * rc1 - UY[i, t] * rc0) if (t == 1 or t == 2) else 0.0


@jit_inline
def geometry(q, P):
    """(L, UX, UY, UT), each (N, 5), at q (:func:`segments`), allocated: for the entry
    points that own their arrays."""
    N = P.r.shape[0]
    L = np.empty((N, 5))
    UX = np.empty((N, 5))
    UY = np.empty((N, 5))
    UT = np.empty((N, 5))
    segments(q, P, L, UX, UY, UT, local_scratch())
    return L, UX, UY, UT


@jit
def lengths(q, P, L):
    """L (N, 5) [m] of every segment at q (allocates its scratch)."""
    UX, UY, UT = np.empty_like(L), np.empty_like(L), np.empty_like(L)
    segments(q, P, L, UX, UY, UT, local_scratch())


@jit_inline
def slots(i, t, N, UX, UY, UT, cols, vals):
    """The nonzero entries of grad l of segment t of taxel i: (global index, value), m of
    them (clamped slots left out). Returns m."""
    base = 9 * i - 2
    ta, hd = SPRING_TAILS[t], SPRING_HEADS[t]
    m = 0
    ex, ey = UX[i, t], UY[i, t]
    # tail and head (x, y) slots; the clamps A_1 (slots 0, 1 of taxel 1) and F_N (slots
    # 9, 10 of taxel N) are left out
    if ta >= 0 and not ((i == 0 and ta < 2) or (i == N - 1 and ta >= 9)):
        cols[0] = base + ta
        vals[0] = -ex
        cols[1] = base + ta + 1
        vals[1] = -ey
        m = 2
    if not ((i == 0 and hd < 2) or (i == N - 1 and hd >= 9)):
        cols[m] = base + hd
        vals[m] = ex
        cols[m + 1] = base + hd + 1
        vals[m + 1] = ey
        m += 2
    if t == 1 or t == 2:
        cols[m] = base + 6
        vals[m] = UT[i, t]
        m += 1
    return m


@jit_inline
def seg_rates(x, UX, UY, UT, W):
    """W (N, 5) = grad l_j . x for every segment (x (n,): a rate or a correction), from
    the unit vectors of :func:`segments`; one pass, no per-segment index lists."""
    N = UX.shape[0]
    for i in range(N):
        base = 9 * i - 2
        for t in range(5):
            ta, hd = SPRING_TAILS[t], SPRING_HEADS[t]
            ex, ey = UX[i, t], UY[i, t]
            w = 0.0
            if ta >= 0 and not ((i == 0 and ta < 2) or (i == N - 1 and ta >= 9)):
                w -= ex * x[base + ta] + ey * x[base + ta + 1]
            if not ((i == 0 and hd < 2) or (i == N - 1 and hd >= 9)):
                w += ex * x[base + hd] + ey * x[base + hd + 1]
            if t == 1 or t == 2:
                w += UT[i, t] * x[base + 6]
            W[i, t] = w


@jit_inline
def seg_scatter(coef, UX, UY, UT, g):
    """g (n,) += sum_j coef_j grad l_j over the segments (coef (N, 5); 0 skips one)."""
    N = UX.shape[0]
    for i in range(N):
        base = 9 * i - 2
        for t in range(5):
            cf = coef[i, t]
            if cf == 0.0:
                continue
            ta, hd = SPRING_TAILS[t], SPRING_HEADS[t]
            fx, fy = cf * UX[i, t], cf * UY[i, t]
            if ta >= 0 and not ((i == 0 and ta < 2) or (i == N - 1 and ta >= 9)):
                g[base + ta] -= fx
                g[base + ta + 1] -= fy
            if not ((i == 0 and hd < 2) or (i == N - 1 and hd >= 9)):
                g[base + hd] += fx
                g[base + hd + 1] += fy
            if t == 1 or t == 2:
                g[base + 6] += cf * UT[i, t]


@jit
def length_gradients(q, P, G):
    """G (N, 5, n) += grad l_j of every segment at q (G zeroed by the caller)."""
    N = G.shape[0]
    _, UX, UY, UT = geometry(q, P)
    cols = np.empty(5, np.int64)
    vals = np.empty(5)
    for i in range(N):
        for t in range(5):
            m = slots(i, t, N, UX, UY, UT, cols, vals)
            for a in range(m):
                G[i, t, cols[a]] = vals[a]


@jit
def potential(q, k, e, P):
    """V + W [J] with elastic stiffnesses k (N, 5) (activation applied) and elongations e;
    the membrane segments by the law of P.law (:func:`law_terms`; +inf past Gent's
    locking). Under 'maxwell' V is the mechanics' alone (the enthalpy's -1/2 C v^2 is
    the electrode's, whose work on the mechanics is counted as the sources')."""
    l0, kF, HF, gg, has_frame, has_gravity, gk = (P.l0, P.kF, P.HF, P.gg, P.has_frame,
                                                   P.has_gravity, P.gk)
    law, lock = P.law, P.lock
    N = k.shape[0]
    L = np.empty((N, 5))
    lengths(q, P, L)
    V = 0.0
    for i in range(N):
        for t in range(5):
            x = L[i, t] - l0[i, t]
            if law != 0 and t < 4:
                V += law_terms(law, L[i, t], k[i, t], l0[i, t], lock[t])[0]
            else:
                V += 0.5 * k[i, t] * x * x
            if t < 4 and gk[i, t] != 0.0:
                y = x - e[i, t]
                V += 0.5 * gk[i, t] * y * y
        if has_frame and i < N - 1 and kF[i] != 0.0:
            j = 9 * i + 7
            dx, dy = q[j] - HF[i, 0], q[j + 1] - HF[i, 1]
            V += 0.5 * kF[i] * (dx * dx + dy * dy)
    if has_gravity:
        for j in range(q.shape[0]):
            V += gg[j] * q[j]
    return V


@jit_inline
def add_outer(bT, cols, vals, m, coef):
    """bT (n, 11) transposed upper band += coef * w w^T for the sparse w (cols, vals, m)."""
    U = BANDWIDTH
    for a in range(m):
        ia = cols[a]
        for b in range(m):
            jb = cols[b]
            if ia <= jb:
                bT[jb, U + ia - jb] += coef * vals[a] * vals[b]


@jit_inline
def electrodes(L, u, psQ, c, P, C, Q, vde):
    """C (N,), charge Q and DE voltage vde of the implicit stage Q = psQ + c Q' at lengths L.

    R_i > 0: R Q' = u - Q / C, so Q = (psQ + c u / R) / (1 + c / (R C)); R_i = 0: v = u,
    Q = C u. c = 0 gives the state itself (Q = psQ)."""
    R, capk, r = P.R, P.capk, P.r
    N = L.shape[0]
    for i in range(N):
        lbar = 0.5 * (L[i, 1] + L[i, 2])
        A = np.pi * (2.0 * r[i] * lbar + lbar * lbar)
        C[i] = capk[i] * A * A
        if R[i] > 0.0:
            Q[i] = (psQ[i] + c * u[i] / R[i]) / (1.0 + c / (R[i] * C[i]))
            vde[i] = Q[i] / C[i]
        else:
            vde[i] = u[i]
            Q[i] = C[i] * u[i]


@jit_inline
def dC(L, P, C, i):
    """dC_i / d lbar_i [F/m] (lbar the mean DE length)."""
    capk, r = P.capk, P.r
    lbar = 0.5 * (L[i, 1] + L[i, 2])
    A = np.pi * (2.0 * r[i] * lbar + lbar * lbar)
    return capk[i] * 2.0 * A * np.pi * (2.0 * r[i] + 2.0 * lbar)


@jit_inline
def fold(L, vde, pse, b_scale, P, kw, l0w, e_out, a_out):
    """Fold V at the DE voltages vde and the branches of the stage into kw, l0w (N, 5).

    b_scale = c (the stage coefficient [s]; 0: e held at pse). Each branch then is the
    spring g k / (1 + c / tau) of rest length l0 + pse, and e_out = (pse + b x) / (1 + b).
    Under 'maxwell': :func:`fold_maxwell`; a law other than 'linear':
    :func:`fold_general`. Both are calls, not inlined: this loop, the paper's laws, is
    inlined twice into every Newton iteration of the stepper, which stays short with the
    other two out of it and no flag tested inside the loop. Returns False when a segment
    has no finite tension there (Gent at or past locking): kw is NaN there, so V is not
    finite."""
    if P.law != 0:
        return fold_general(L, vde, pse, b_scale, P, kw, l0w, e_out, a_out)
    if P.maxwell:
        return fold_maxwell(L, vde, pse, b_scale, P, kw, l0w, e_out, a_out)
    k0, l0, Vf, drop = P.k0, P.l0, P.V_full, P.drop
    N = L.shape[0]
    for i in range(N):
        a = (vde[i] / Vf) ** 2
        a_out[i] = a
        for t in range(5):
            kel = k0[i, t]
            if t == 1 or t == 2:
                kel *= 1.0 - drop * a
            if t < 4:
                fold_branch(i, t, kel, b_scale, L, pse, P, kw, l0w, e_out)
            else:
                kw[i, t] = kel
                l0w[i, t] = l0[i, t]
    return True


@jit_inline
def fold_branch(i, t, kel, b_scale, L, pse, P, kw, l0w, e_out):
    """Segment t of taxel i: its spring kel [N/m] and its branch in the stage (b = c /
    tau, rest length l0 + pse) folded into one spring kw[i, t] of rest length l0w[i, t];
    e_out[i, t] the branch's elongation. Returns kw[i, t]."""
    b = b_scale / P.tau[i, t]
    kb = P.gk[i, t] / (1.0 + b)
    x = L[i, t] - P.l0[i, t]
    e_out[i, t] = (pse[i, t] + b * x) / (1.0 + b)
    kk = kel + kb
    kw[i, t] = kk
    l0w[i, t] = P.l0[i, t] + (kb * pse[i, t] / kk if kb != 0.0 else 0.0)
    return kk


@jit_borrowed
def fold_maxwell(L, vde, pse, b_scale, P, kw, l0w, e_out, a_out):
    """:func:`fold` under 'maxwell' with the paper's linear springs: the DE springs keep
    k_DE (no drop) and carry the electrode's tension -1/4 v^2 C'(lbar) as a shift of their
    rest length (at v = 0 exactly the stiffness drop's fold at a = 0)."""
    k0, l0, Vf = P.k0, P.l0, P.V_full
    N = L.shape[0]
    for i in range(N):
        a_out[i] = (vde[i] / Vf) ** 2
        dCl, _ = capacitance_curvature(L, P, i)
        tension = -0.25 * vde[i] * vde[i] * dCl
        for t in range(4):
            kk = fold_branch(i, t, k0[i, t], b_scale, L, pse, P, kw, l0w, e_out)
            if t == 1 or t == 2:
                l0w[i, t] -= tension / kk
        kw[i, 4] = k0[i, 4]
        l0w[i, 4] = l0[i, 4]
    return True


@jit_borrowed
def fold_general(L, vde, pse, b_scale, P, kw, l0w, e_out, a_out):
    """:func:`fold` for a membrane law other than 'linear' (MODEL.md 11), under either coupling.

    Each membrane segment's energy is the law's phi(l) (its DE segments' scaled by
    1 - s a under the stiffness drop, none under 'maxwell'), the viscoelastic branch
    stays the linear spring g k / (1 + b) of rest length l0 + pse on top of it (the
    standard linear solid of MODEL.md 10 with a non-linear equilibrium spring), and
    under 'maxwell' each DE segment of taxel i carries the electrode's tension
    -1/4 v_i^2 C_i'(lbar) (the force +1/2 v^2 dC/dq of the enthalpy -1/2 C v^2 at the
    voltage v, lbar = (l_1 + l_2) / 2). These are folded, at the current lengths L, into
    one linear spring per segment with the same tension f and stiffness df/dl:
    kw = df/dl and l0w = L - f / kw, so the compiled energy kernel gives the exact
    gradient and the exact Hessian of the segment (its tension along the segment, the
    geometric stiffness f / l across it). Its energy value is not the segment's (that
    is :func:`potential`); the stage solve reads it only to see that it is finite.
    A segment with no stiffness and no tension (a slack 'tension_only' strip, no branch)
    is left without either (kw = 0, l0w = L)."""
    k0, l0, gk, tau, Vf, drop, law, lock = (P.k0, P.l0, P.gk, P.tau, P.V_full, P.drop,
                                            P.law, P.lock)
    maxwell = P.maxwell
    N = L.shape[0]
    ok = True
    for i in range(N):
        a = (vde[i] / Vf) ** 2
        a_out[i] = a
        soft = 1.0 if maxwell else 1.0 - drop * a
        tension = 0.0
        if maxwell:
            dCl, _ = capacitance_curvature(L, P, i)
            tension = -0.25 * vde[i] * vde[i] * dCl
        for t in range(4):
            b = b_scale / tau[i, t]
            kb = gk[i, t] / (1.0 + b)
            x = L[i, t] - l0[i, t]
            e_out[i, t] = (pse[i, t] + b * x) / (1.0 + b)
            _, f, kk = law_terms(law, L[i, t], k0[i, t], l0[i, t], lock[t])
            if t == 1 or t == 2:
                f = soft * f + tension
                kk = soft * kk
            f += kb * (x - pse[i, t])
            kk += kb
            if not (np.isfinite(f) and np.isfinite(kk)):
                ok = False
                kw[i, t] = np.nan
                l0w[i, t] = l0[i, t]
            elif kk > 0.0:
                kw[i, t] = kk
                l0w[i, t] = L[i, t] - f / kk
            else:
                kw[i, t] = 0.0
                l0w[i, t] = L[i, t]
        kw[i, 4] = k0[i, 4]
        l0w[i, 4] = l0[i, 4]
    return ok


@jit_borrowed
def maxwell_tangent(L, UX, UY, UT, C, vde, c, held, P, bT, sc):
    """bT (n, 11) += the part of the stage tangent of the electrode force
    -1/2 v^2 grad C that :func:`fold_general` does not give: per taxel the rank-one
    term k_e w w^T, w = grad lbar = (grad l_1 + grad l_2) / 2 (the DE segments' tension
    -1/4 v^2 C' carries the rest, C' Hess lbar, through the folded springs). With
    Q = (psi_Q + c u / R) / (1 + c / (R C)) of the stage (:func:`electrodes`),
    k_e = d(-1/2 Q^2 C^-2 C')/dlbar = -1/2 v^2 C'' + v^2 C'^2 / (C (1 + c / (R C))):
    exact and symmetric, since v depends on q through C alone; R = 0 (v = u) or held
    (the voltage held, as modes takes it): -1/2 v^2 C'' only; c = 0: the charge held.
    sc: :func:`kernels.local_scratch` (its gradient row is used: call after the energy
    kernel)."""
    R = P.R
    N = L.shape[0]
    for i in range(N):
        dCl, ddCl = capacitance_curvature(L, P, i)
        v2 = vde[i] * vde[i]
        coef = -0.5 * v2 * ddCl
        if R[i] > 0.0 and not held:
            coef += v2 * dCl * dCl / (C[i] * (1.0 + c / (R[i] * C[i])))
        if coef != 0.0:
            add_lbar_outer(i, N, UX, UY, UT, coef, bT, sc[SCRATCH_G])


@jit_inline
def add_lbar_outer(i, N, UX, UY, UT, coef, bT, wl):
    """bT (n, 11) += coef w w^T for w = grad lbar_i = (grad l_1 + grad l_2) / 2 of taxel i
    (its local slots B, G, theta, E), from the unit vectors of :func:`segments`; wl (11,):
    scratch."""
    U = BANDWIDTH
    for a in range(wl.shape[0]):
        wl[a] = 0.0
    for t in (1, 2):
        ta, hd = SPRING_TAILS[t], SPRING_HEADS[t]
        ex, ey = 0.5 * UX[i, t], 0.5 * UY[i, t]
        wl[ta] -= ex
        wl[ta + 1] -= ey
        wl[hd] += ex
        wl[hd + 1] += ey
        wl[6] += 0.5 * UT[i, t]
    base = 9 * i - 2
    for a in range(wl.shape[0]):
        if wl[a] == 0.0 or not free_slot(i, N, a):
            continue
        for b in range(a, wl.shape[0]):
            if wl[b] != 0.0 and free_slot(i, N, b):
                bT[base + b, U + a - b] += coef * wl[a] * wl[b]


@jit
def capacitance_rate(q, v, P, out):
    """dC_i/dt = dC/dlbar (grad lbar . q') [F/s] into out (N,)."""
    N = P.r.shape[0]
    L, UX, UY, UT = geometry(q, P)
    C = np.empty(N)
    cols = np.empty(5, np.int64)
    vals = np.empty(5)
    for i in range(N):
        dl = 0.0
        for t in (1, 2):
            m = slots(i, t, N, UX, UY, UT, cols, vals)
            for b in range(m):
                dl += 0.5 * vals[b] * v[cols[b]]
        out[i] = dC(L, P, C, i) * dl


@jit
def state_terms(q, Q, e, u, P, C, vde, a):
    """At a state: C (N,) [F], the DE voltages vde (N,) [V] (Q / C where R > 0, else u),
    a (N,) and returns V + W [J] (one compiled call for the node's step)."""
    k0, R, Vf, drop = P.k0, P.R, P.V_full, P.drop
    N = C.shape[0]
    L = np.empty((N, 5))
    lengths(q, P, L)
    dummy = np.empty(N)
    electrodes(L, u, Q, 0.0, P, C, dummy, vde)
    k = k0.copy()
    for i in range(N):
        if R[i] > 0.0:
            vde[i] = Q[i] / C[i]
        a[i] = (vde[i] / Vf) ** 2
        if not P.maxwell:
            k[i, 1] *= 1.0 - drop * a[i]
            k[i, 2] *= 1.0 - drop * a[i]
    return potential(q, k, e, P)


@jit
def outputs(q, v, Q, e, u, P, C, dCdt, vde, a, pot):
    """Per output k: C (K, N), dC/dt dCdt (K, N), the DE voltages vde (K, N), a (K, N) and
    V + W pot (K,), from q, v (K, n), Q (K, N), e (K, N, 4) and the electrode voltages
    u (K, N) (one compiled call per trajectory, not one per output time, also when the
    amplifier's output changes from one output time to the next)."""
    K = q.shape[0]
    N = C.shape[1]
    Cr = np.empty(N)
    for k in range(K):
        pot[k] = state_terms(q[k], Q[k], e[k], u[k], P, C[k], vde[k], a[k])
        capacitance_rate(q[k], v[k], P, Cr)
        for i in range(N):
            dCdt[k, i] = Cr[i]


# -- the rates and powers of a state (the stepper's physics) -----------------------------
@jit
def rates(q, v, e, Q, u, level, P, fv, fe, fQ, L, UX, UY, UT, C, vde, a, kw, l0w, et, g, bT,
          W, sc):
    """The rates at a state: q'' into fv (inertial, level 0), e' into fe, Q' into fQ. W (N, 5),
    sc: scratch (the caller allocates, :func:`kernels.local_scratch`)."""
    l0, r, mass, cd, alpha, tau, R = P.l0, P.r, P.mass, P.damping, P.alpha, P.tau, P.R
    N = r.shape[0]
    n = q.shape[0]
    segments(q, P, L, UX, UY, UT, sc)
    electrodes(L, u, Q, 0.0, P, C, et[:, 0], vde)      # et[:, 0]: the charge (unchanged)
    fold(L, vde, e, 0.0, P, kw, l0w, et, a)
    # P.gg[:0]: no Maxwell weights (the electrode force is the electrodes' own term)
    kernels._evaluate(q, kw, l0w, int(0), P.lock, r, P.H, P.kF, P.HF, P.gg[:0], P.gg,
                      P.clamp, P.has_frame, P.has_gravity, int(1), g, bT, sc)
    if level == 0:
        for j in range(n):
            g[j] += alpha * mass[j] * v[j]
        seg_rates(v, UX, UY, UT, W)
        for i in range(N):
            for t in range(5):
                W[i, t] *= cd[i, t]
        seg_scatter(W, UX, UY, UT, g)
        for j in range(n):
            fv[j] = -g[j] / mass[j]
    for i in range(N):
        for t in range(4):
            fe[i, t] = (L[i, t] - l0[i, t] - e[i, t]) / tau[i, t]
        fQ[i] = (u[i] - Q[i] / C[i]) / R[i] if R[i] > 0.0 else 0.0


@jit_inline
def second_rates(v, fe, Q, fQ, L, UX, UY, UT, C, P, W, se, sQ):
    """The second time derivatives of e and Q at a state (its geometry L, UX, UY, UT, C
    current; inertial: v = q'), for the quintic dense output: tau e'' = l' - e', and
    R Q'' = -(Q' / C - Q C' / C^2) (C' = dC/dlbar lbar'); sQ = 0 where R = 0 (there
    Q = C u is taken from q). W (N, 5): scratch."""
    tau, R = P.tau, P.R
    N = L.shape[0]
    seg_rates(v, UX, UY, UT, W)
    for i in range(N):
        for k in range(4):
            se[i, k] = (W[i, k] - fe[i, k]) / tau[i, k]
        if R[i] > 0.0:
            Cr = dC(L, P, C, i) * 0.5 * (W[i, 1] + W[i, 2])
            sQ[i] = -(fQ[i] / C[i] - Q[i] * Cr / (C[i] * C[i])) / R[i]
        else:
            sQ[i] = 0.0


@jit_inline
def powers(v, e, L, UX, UY, UT, a, level, P, dVda, W):
    """Dissipated power [W] at a stage, and dV/da_i (N,) [J] into dVda (under 'maxwell',
    where V does not depend on a, C_i [F] instead: the quasi-static work's quadrature in
    C, :func:`~dea_twin.model.integrator.stage.step_energy`). W (N, 5): scratch."""
    k0, l0, mass, cd, alpha, gk, tau, drop = (P.k0, P.l0, P.mass, P.damping, P.alpha, P.gk,
                                              P.tau, P.drop)
    law, lock, maxwell = P.law, P.lock, P.maxwell
    N = L.shape[0]
    p = 0.0
    if level == 0:
        for j in range(v.shape[0]):
            p += alpha * mass[j] * v[j] * v[j]
        seg_rates(v, UX, UY, UT, W)
        for i in range(N):
            for t in range(5):
                p += cd[i, t] * W[i, t] * W[i, t]
    for i in range(N):
        dVda[i] = 0.0
        for t in range(5):
            x = L[i, t] - l0[i, t]
            if t < 4 and gk[i, t] != 0.0:
                y = x - e[i, t]
                p += gk[i, t] * y * y / tau[i, t]
            if maxwell:
                continue
            if (t == 1 or t == 2) and law != 0:
                dVda[i] -= drop * law_terms(law, L[i, t], k0[i, t], l0[i, t], lock[t])[0]
            elif t == 1 or t == 2:
                dVda[i] -= 0.5 * drop * k0[i, t] * x * x
        if maxwell:
            dVda[i] = capacitance_at(L, P, i)
    return p


@jit_inline
def work_power(v, Q, fQ, L, UX, UY, UT, C, level, P, dVda, W, a):
    """The power the sources do through the activation, sum_i dV/da_i da_i/dt [W], at a
    stage (geometry L, UX, UY, UT and C current): a = (Q / (C V_full))^2 where R_i > 0
    (an ideal source holds a: 0). Under 'maxwell' the electrode force's power on the
    mechanics, sum_i 1/2 v_i^2 dC_i/dt (v_i^2 = V_full^2 a_i, a (N,) the stage's
    activations; inertial; quasi-static 0): the slopes of the dense output's energy
    (the step's work itself is step_energy's rule in C, exact for a held v).
    W (N, 5): scratch."""
    R, Vf = P.R, P.V_full
    N = L.shape[0]
    p = 0.0
    if P.maxwell:
        if level == 0:
            seg_rates(v, UX, UY, UT, W)
            for i in range(N):
                p += 0.5 * Vf * Vf * a[i] * dC(L, P, C, i) * 0.5 * (W[i, 1] + W[i, 2])
        return p
    W[:, :] = 0.0
    if level == 0:
        seg_rates(v, UX, UY, UT, W)
    for i in range(N):
        if R[i] > 0.0:
            Cr = 0.0
            if level == 0:
                dl = 0.5 * (W[i, 1] + W[i, 2])
                Cr = dC(L, P, C, i) * dl
            vd = Q[i] / C[i]
            rate = 2.0 * vd / (Vf * Vf) * (fQ[i] / C[i] - Q[i] * Cr / (C[i] * C[i]))
            p += dVda[i] * rate
    return p


@jit
def stiffness_band(q, e, a, P, bT):
    """The Hessian of V + W in q at the branch elongations e (N, 4) held and activations a
    (N,) (under 'maxwell': of V + W - sum 1/2 C v^2 at v^2 = V_full^2 a held) into bT
    (n, 11), the transposed upper band (zeroed here); returns the folded energy's value
    (not finite: a Gent segment at or past locking). The stage solve's own tangent at
    c = 0 and M = D = 0 (:func:`fold`, :func:`maxwell_tangent`), for modes and
    linearize (allocates; :func:`stiffness_at` is its core)."""
    N = P.r.shape[0]
    L, UX, UY, UT = geometry(q, P)
    sc = local_scratch()
    vde = np.empty(N)
    C = np.empty(N)
    for i in range(N):
        vde[i] = P.V_full * np.sqrt(a[i])
        C[i] = capacitance_at(L, P, i)
    kw = np.empty((N, 5))
    l0w = np.empty((N, 5))
    et = np.empty((N, 4))
    aa = np.empty(N)
    g = np.empty(q.shape[0])
    return stiffness_at(q, e, vde, C, P, L, UX, UY, UT, kw, l0w, et, aa, g, bT, sc)


@jit_inline
def stiffness_at(q, e, vde, C, P, L, UX, UY, UT, kw, l0w, et, aa, g, bT, sc):
    """:func:`stiffness_band` at the segment geometry (L, UX, UY, UT) of q (n,), the DE
    voltages vde (N,) [V] held and the capacitances C (N,) [F]: bT (n, 11) the Hessian,
    g (n,) the gradient; returns the folded energy's value. kw, l0w (N, 5), et (N, 4+),
    aa (N,): work (the fold's outputs); sc: :func:`kernels.local_scratch`. Allocates
    nothing (the stepper's Maxwell pull-in event, integrator/events.py)."""
    fold(L, vde, e, 0.0, P, kw, l0w, et, aa)
    V = kernels._evaluate(q, kw, l0w, int(0), P.lock, P.r, P.H, P.kF, P.HF, P.gg[:0], P.gg,
                          P.clamp, P.has_frame, P.has_gravity, int(2), g, bT, sc)
    if P.maxwell:
        maxwell_tangent(L, UX, UY, UT, C, vde, 0.0, True, P, bT, sc)
    return V
