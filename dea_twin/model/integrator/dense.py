"""Dense output: the state at any time inside an accepted step (cf. diffrax's interpolations).

Inertial: the quintic Hermite interpolant of q, e and Q on each step (values, first and
second derivatives at both ends: q'' from the stage, e'' and Q'' from the branch and
electrode laws, :func:`~dea_twin.model.dynamics_kernels.second_rates`; q' the derivative
of q's), O(h^6), one order above the highest scheme's, so output times neither limit the
step nor the accuracy (a cubic for e and Q, O(h^4), was the error of ESDIRK5's long
steps on an RC charge); the energy terms cubic Hermite with their powers.
Quasi-static: steps end on the output times (the state is the step's end).

A step's two ends are packed into one array each (:func:`pack_end`: q, q', q'', e, e',
e'', Q, Q', Q''); :class:`Segment` keeps the last step of a call, callable at any time
inside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..jit import jit, jit_inline
from .records import S_T_END, S_T_START


@jit_inline
def pack_end(out, q, v, a, e, fe, se, Q, fQ, sQ):
    """One end of a step into out (3 n + 15 N,): q, q', q'', e (N, 4), e', e'', Q, Q', Q''."""
    n = q.shape[0]
    N = Q.shape[0]
    for j in range(n):
        out[j] = q[j]
        out[n + j] = v[j]
        out[2 * n + j] = a[j]
    o = 3 * n
    for i in range(N):
        for k in range(4):
            out[o + 4 * i + k] = e[i, k]
            out[o + 4 * N + 4 * i + k] = fe[i, k]
            out[o + 8 * N + 4 * i + k] = se[i, k]
        out[o + 12 * N + i] = Q[i]
        out[o + 13 * N + i] = fQ[i]
        out[o + 14 * N + i] = sQ[i]


@jit_inline
def cubic_weights(th):
    """Cubic Hermite weights at th in [0, 1]: (h00, h10, h01, h11) on y0, h y0', y1, h y1'."""
    return ((1.0 + 2.0 * th) * (1.0 - th) * (1.0 - th), th * (1.0 - th) * (1.0 - th),
            th * th * (3.0 - 2.0 * th), th * th * (th - 1.0))


@jit_inline
def hermite_weights(th, hh):
    """The quintic Hermite weights on a step of length hh at th = (t - t0) / hh in [0, 1]:
    H0..H5 on y, h y', h^2 y'' at both ends (q, e and Q); D0..D5 their t-derivatives
    (D3 = -D0), for q'."""
    t2 = th * th
    t3 = t2 * th
    t4 = t3 * th
    t5 = t4 * th
    H0 = 1.0 - 10.0 * t3 + 15.0 * t4 - 6.0 * t5
    H1 = th - 6.0 * t3 + 8.0 * t4 - 3.0 * t5
    H2 = 0.5 * t2 - 1.5 * t3 + 1.5 * t4 - 0.5 * t5
    H3 = 10.0 * t3 - 15.0 * t4 + 6.0 * t5
    H4 = -4.0 * t3 + 7.0 * t4 - 3.0 * t5
    H5 = 0.5 * t3 - t4 + 0.5 * t5
    D0 = (-30.0 * t2 + 60.0 * t3 - 30.0 * t4) / hh
    D1 = 1.0 - 18.0 * t2 + 32.0 * t3 - 15.0 * t4
    D2 = (th - 4.5 * t2 + 6.0 * t3 - 2.5 * t4) * hh
    D4 = -12.0 * t2 + 28.0 * t3 - 15.0 * t4
    D5 = (1.5 * t2 - 4.0 * t3 + 2.5 * t4) * hh
    return H0, H1, H2, H3, H4, H5, D0, D1, D2, D4, D5


@jit_inline
def hermite_at(seg, th, hh, n, N, q, v, e, Q):
    """The state at th = (t - t0) / hh in [0, 1] of a step of length hh packed by
    :func:`pack_end` (seg (2, 3 n + 15 N)): q, e and Q quintic Hermite, q' the derivative
    of q's."""
    H0, H1, H2, H3, H4, H5, D0, D1, D2, D4, D5 = hermite_weights(th, hh)
    a, b = seg[0], seg[1]
    hq = hh * hh
    for j in range(n):
        q[j] = (H0 * a[j] + H1 * hh * a[n + j] + H2 * hq * a[2 * n + j]
                + H3 * b[j] + H4 * hh * b[n + j] + H5 * hq * b[2 * n + j])
        v[j] = (D0 * (a[j] - b[j]) + D1 * a[n + j] + D2 * a[2 * n + j]
                + D4 * b[n + j] + D5 * b[2 * n + j])
    o = 3 * n
    for i in range(N):
        for k in range(4):
            m = o + 4 * i + k
            e[i, k] = (H0 * a[m] + H1 * hh * a[m + 4 * N] + H2 * hq * a[m + 8 * N]
                       + H3 * b[m] + H4 * hh * b[m + 4 * N] + H5 * hq * b[m + 8 * N])
        m = o + 12 * N + i
        Q[i] = (H0 * a[m] + H1 * hh * a[m + N] + H2 * hq * a[m + 2 * N]
                + H3 * b[m] + H4 * hh * b[m + N] + H5 * hq * b[m + 2 * N])


@jit
def hermite(seg, t0, t1, t, n, N, q, v, e, Q):
    """The state at t in [t0, t1] on a step packed by :func:`pack_end` (seg (2, 3 n + 15 N)):
    the integrator's own output (:func:`hermite_at`)."""
    hh = t1 - t0
    hermite_at(seg, (t - t0) / hh, hh, n, N, q, v, e, Q)


@jit_inline
def write_outputs(k_out, t, hh, t_lim, dE, dW, y, level, out, w):
    """The outputs at the output times in (t, t_lim] of the accepted step [t, t + hh]
    (t_lim: its end, or an event inside it), from k_out on; returns the next k_out.
    dE, dW [J]: the step's dissipated energy and work (the quadrature of the tableau);
    y: the state at t (the step's end is the last stage of w)."""
    T = out.t.shape[0]
    n = y.q.shape[0]
    N = y.Q.shape[0]
    sl = w.Yq.shape[0] - 1
    packed = False
    while k_out < T and out.t[k_out] <= t_lim + 1e-12 * hh:
        th = (out.t[k_out] - t) / hh
        if th > 1.0:
            th = 1.0
        if level == 0:
            if not packed:
                # the step's ends: (q, q', q'', e, e', e'', Q, Q', Q'') at t and t + hh
                pack_end(w.ends[0], y.q, y.v, w.Fv[0], y.e, w.Fe[0], w.Se[0], y.Q, w.FQ[0],
                         w.SQ[0])
                pack_end(w.ends[1], w.Yq[sl], w.Yv[sl], w.Fv[sl], w.Ye[sl], w.Fe[sl], w.Se[1],
                         w.YQ[sl], w.FQ[sl], w.SQ[1])
                packed = True
            hermite_at(w.ends, th, hh, n, N, out.q[k_out], out.v[k_out], out.e[k_out],
                       out.Q[k_out])
        else:
            for j in range(n):
                out.q[k_out, j] = w.Yq[sl, j]
                out.v[k_out, j] = (w.Yq[sl, j] - y.q[j]) / hh
            for i in range(N):
                for k in range(4):
                    out.e[k_out, i, k] = w.Ye[sl, i, k]
                out.Q[k_out, i] = w.YQ[sl, i]
        # the energy terms cubic Hermite, with their rates at both ends
        _, g10, g01, g11 = cubic_weights(th)
        energy = y.energy
        out.E[k_out, 0] = energy[0] + g10 * hh * w.Pw[0] + g01 * dE + g11 * hh * w.Pw[sl]
        out.E[k_out, 1] = (energy[1] + g10 * hh * w.Wp[0] + g01 * dW + g11 * hh * w.Wp[sl]
                           if level == 0 else energy[1] + th * dW)
        k_out += 1
    return k_out


@jit_inline
def keep_segment(t, t_new, out, w):
    """The last step [t, t_new] of an overshooting call, its ends (packed for its outputs:
    overshoot is inertial) into out.seg."""
    for m in range(w.ends.shape[1]):
        out.seg[0, m] = w.ends[0, m]
        out.seg[1, m] = w.ends[1, m]
    out.stats[S_T_START] = t
    out.stats[S_T_END] = t_new


@dataclass(frozen=True)
class Segment:
    """One accepted step [t0, t1] [s] of the inertial level, both ends packed (q, q', q'',
    e, e', e'', Q, Q', Q''; :func:`pack_end`) in data (2, 3 n + 15 N). ``segment(t)`` is
    the state at t in [t0, t1]: (q (n,), q' (n,), e (N, 4), Q (N,)), interpolated as the
    integrator's own outputs."""

    data: np.ndarray
    t0: float
    t1: float
    n: int
    N: int

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        t = float(t)
        if not self.t0 <= t <= self.t1:
            raise ValueError(f't = {t!r} s is outside the step [{self.t0!r}, {self.t1!r}] s')
        n, N = self.n, self.N
        q, v, e, Q = np.empty(n), np.empty(n), np.empty((N, 4)), np.empty(N)
        hermite(self.data, self.t0, self.t1, t, n, N, q, v, e, Q)
        return q, v, e, Q


def segment_state(seg: Segment, t: float, n: int, N: int) -> tuple:
    """``seg(t)`` (the call of the response layer; n, N must be the segment's)."""
    if (n, N) != (seg.n, seg.N):
        raise ValueError(f'(n, N) = {(n, N)} does not match the segment {(seg.n, seg.N)}')
    return seg(t)
