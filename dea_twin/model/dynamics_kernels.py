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
from .jit import jit, jit_inline
from .kernels import SCRATCH_X, SPRING_HEADS, SPRING_TAILS, local, local_scratch, separation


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
    """V + W [J] with elastic stiffnesses k (N, 5) (activation applied) and elongations e."""
    l0, kF, HF, gg, has_frame, has_gravity, gk = (P.l0, P.kF, P.HF, P.gg, P.has_frame,
                                                   P.has_gravity, P.gk)
    N = k.shape[0]
    L = np.empty((N, 5))
    lengths(q, P, L)
    V = 0.0
    for i in range(N):
        for t in range(5):
            x = L[i, t] - l0[i, t]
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
    spring g k / (1 + c / tau) of rest length l0 + pse, and e_out = (pse + b x) / (1 + b)."""
    k0, l0, gk, tau, Vf, drop = P.k0, P.l0, P.gk, P.tau, P.V_full, P.drop
    N = L.shape[0]
    for i in range(N):
        a = (vde[i] / Vf) ** 2
        a_out[i] = a
        for t in range(5):
            kel = k0[i, t]
            if t == 1 or t == 2:
                kel *= 1.0 - drop * a
            if t < 4:
                b = b_scale / tau[i, t]
                kb = gk[i, t] / (1.0 + b)
                x = L[i, t] - l0[i, t]
                e_out[i, t] = (pse[i, t] + b * x) / (1.0 + b)
                kk = kel + kb
                kw[i, t] = kk
                l0w[i, t] = l0[i, t] + (kb * pse[i, t] / kk if kb != 0.0 else 0.0)
            else:
                kw[i, t] = kel
                l0w[i, t] = l0[i, t]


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
        k[i, 1] *= 1.0 - drop * a[i]
        k[i, 2] *= 1.0 - drop * a[i]
    return potential(q, k, e, P)


@jit
def outputs(q, v, Q, e, u, P, C, dCdt, vde, a, pot):
    """Per output k: C (K, N), dC/dt dCdt (K, N), the DE voltages vde (K, N), a (K, N) and
    V + W pot (K,), from q, v (K, n), Q (K, N), e (K, N, 4) (one compiled call per
    trajectory, not one per output time)."""
    K = q.shape[0]
    N = C.shape[1]
    Cr = np.empty(N)
    for k in range(K):
        pot[k] = state_terms(q[k], Q[k], e[k], u, P, C[k], vde[k], a[k])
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
    kernels._evaluate(q, kw, l0w, r, P.H, P.kF, P.HF, P.gg, P.clamp, P.has_frame,
                      P.has_gravity, 1, g, bT, sc)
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
    """Dissipated power [W] at a stage, and dV/da_i (N,) [J] into dVda. W (N, 5): scratch."""
    k0, l0, mass, cd, alpha, gk, tau, drop = (P.k0, P.l0, P.mass, P.damping, P.alpha, P.gk,
                                              P.tau, P.drop)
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
            if t == 1 or t == 2:
                dVda[i] -= 0.5 * drop * k0[i, t] * x * x
    return p


@jit_inline
def work_power(v, Q, fQ, L, UX, UY, UT, C, level, P, dVda, W):
    """The power the sources do through the activation, sum_i dV/da_i da_i/dt [W], at a
    stage (geometry L, UX, UY, UT and C current): a = (Q / (C V_full))^2 where R_i > 0
    (an ideal source holds a: 0). W (N, 5): scratch."""
    R, Vf = P.R, P.V_full
    N = L.shape[0]
    p = 0.0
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
