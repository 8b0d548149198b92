"""Coordinates, reference states and points of the DEA array (MODEL.md sections 1-2).

Layout of the generalised coordinates q, shape (9N - 2,), SI units (m, rad).
The paper orders q by kind ([B_x, B_y, G_x, ...], each block over the taxels).
Here q is ordered *taxel-major*::

    q = [B_1x, B_1y, G_1x, G_1y, theta_1, E_1x, E_1y, F_1x, F_1y,  B_2x, ...,  E_Ny]

so that every energy term couples only neighbouring blocks and the Hessian is
banded with half-bandwidth 10, whatever N. :func:`to_paper_order` gives the
paper's ordering.

Each taxel's energy depends on 11 *local* coordinates::

    local = [A_x, A_y, B_x, B_y, G_x, G_y, theta, E_x, E_y, F_x, F_y]

with A_1 = (0, 0) and F_N = (L + d, 0) clamped, and A_{i+1} = F_i shared.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Scene

BLOCK = 9          # coordinates per taxel block (the last block has 7: no F_N)
N_LOCAL = 11       # local coordinates per taxel
BANDWIDTH = 10     # half-bandwidth of the Hessian in the taxel-major layout
# Local slots (per taxel, 11).
AX, AY, BX, BY, GX, GY, TH, EX, EY, FX, FY = range(N_LOCAL)
# Offsets inside a global block of q (per taxel, 9).
Q_BX, Q_BY, Q_GX, Q_GY, Q_TH, Q_EX, Q_EY, Q_FX, Q_FY = range(BLOCK)


def n_coordinates(n_taxels: int) -> int:
    """9N - 2: B, G, theta, E for every taxel and F for the N - 1 junctions."""
    return BLOCK * n_taxels - 2


@dataclass(frozen=True)
class Layout:
    """Index maps between global q (n,) and the per-taxel local coordinates (N, 11).

    ``gather`` indexes the extended vector [q, A_1x, A_1y, F_Nx, F_Ny]; local
    slots with ``free`` False are the clamps.
    """

    n_taxels: int
    gather: np.ndarray       # (N, 11) int
    free: np.ndarray         # (N, 11) bool
    grad_index: np.ndarray   # (M,) global index of each free local slot, in free order
    hess_mask: np.ndarray    # (N, 11, 11) bool: local pairs that land in the upper band
    hess_index: np.ndarray   # flat index into the (BANDWIDTH + 1, n) band of each pair

    @classmethod
    def build(cls, n_taxels: int) -> 'Layout':
        n = n_coordinates(n_taxels)
        base = BLOCK * np.arange(n_taxels)[:, None]
        gather = base + np.arange(-2, N_LOCAL - 2)[None, :]
        gather[0, [AX, AY]] = [n, n + 1]
        gather[-1, [FX, FY]] = [n + 2, n + 3]
        free = gather < n
        # LAPACK upper band storage: ab[u + i - j, j] = H[i, j] for i <= j. Each
        # unordered local pair is kept once (gi <= gj), so a symmetric local
        # Hessian scatters without double counting.
        gi, gj = gather[:, :, None], gather[:, None, :]
        hess_mask = free[:, :, None] & free[:, None, :] & (gi <= gj)
        hess_index = ((BANDWIDTH + gi - gj) * n + gj)[hess_mask]
        return cls(n_taxels, gather, free, gather[free], hess_mask, hess_index)

    @property
    def size(self) -> int:
        return n_coordinates(self.n_taxels)


def to_paper_order(q: np.ndarray, n_taxels: int) -> np.ndarray:
    """q in the paper's ordering (eq. 1): [B_x, B_y, G_x, G_y, theta, E_x, E_y, F_x, F_y]."""
    q = np.asarray(q, dtype=float)
    blocks = np.concatenate([q, [np.nan, np.nan]]).reshape(n_taxels, BLOCK)
    return np.concatenate([blocks[:, j] for j in range(7)]
                          + [blocks[:-1, 7], blocks[:-1, 8]])


def from_paper_order(p: np.ndarray, n_taxels: int) -> np.ndarray:
    """Inverse of :func:`to_paper_order`."""
    p = np.asarray(p, dtype=float)
    N = n_taxels
    blocks = np.full((N, BLOCK), np.nan)
    for j in range(7):
        blocks[:, j] = p[j * N:(j + 1) * N]
    blocks[:-1, 7] = p[7 * N:8 * N - 1]
    blocks[:-1, 8] = p[8 * N - 1:]
    return blocks.reshape(-1)[:n_coordinates(N)]


@dataclass(frozen=True)
class Points:
    """Every named point of the array, each (N, 2) [m], and theta (N,) [rad]."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    E: np.ndarray
    F: np.ndarray
    G: np.ndarray
    theta: np.ndarray


class Geometry:
    """The fixed geometry of a scene: clamps, flat pre-stretch (b), anchors H and H_F."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.layout = Layout.build(scene.n)
        self.clamp_right = clamp_right(scene.silicone_length, scene.de_length,
                                       scene.spacer_radius, scene.prestretch)
        self.q_flat = flat_prestretch(scene.silicone_length, scene.de_length,
                                      scene.silicone_stiffness, scene.de_stiffness,
                                      scene.spacer_radius, scene.prestretch)
        # Indices of G_1x, G_1y, G_2x, ... in q.
        self._g_index = (BLOCK * np.arange(scene.n)[:, None] + np.array([Q_GX, Q_GY])).reshape(-1)
        self.bias_anchor, self.frame_anchor = anchors(self.q_flat, scene.bias_anchor_depth)

    def assembled(self) -> np.ndarray:
        """The cold start's predictor (:func:`assembled`)."""
        s = self.scene
        return assembled(self.q_flat, s.bias_free_length, s.bias_anchor_depth)

    def step(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """q + dq, with each spacer's move about its bias anchor taken along the arc.

        A stiff bias spring near its free length leaves G_i free only on a circle
        about H_i (radius d_i0 = 2 cm at nominal values): a straight Newton step
        along the tangent leaves that circle by h^2 / (2 d_i0) and pays k_B for it,
        so straight steps must stay tiny and the solver crawls (worst for long
        arrays, whose spacers swing together). Here the radial part of dG is kept
        and the tangential part is taken as an arc. The difference from q + dq is
        O(|dq|^2), so Newton's quadratic convergence is kept.
        """
        q_new = q + dq
        gx = self._g_index
        G = q[gx].reshape(-1, 2)
        dG = dq[gx].reshape(-1, 2)
        u = G - self.bias_anchor
        rho = np.hypot(u[:, 0], u[:, 1])
        e = u / rho[:, None]
        radial = np.sum(e * dG, axis=1)
        w = u + dG - radial[:, None] * e          # tangential move only
        w_len = np.hypot(w[:, 0], w[:, 1])
        G_new = self.bias_anchor + ((rho + radial) / w_len)[:, None] * w
        q_new[gx] = G_new.reshape(-1)
        return q_new

    def local(self, q: np.ndarray) -> np.ndarray:
        """Local coordinates (N, 11) of every taxel, clamps filled in."""
        ext = np.concatenate([q, [0.0, 0.0], self.clamp_right])
        return ext[self.layout.gather]

    def points(self, q: np.ndarray) -> Points:
        """The named points of MODEL.md section 1 at configuration q (:func:`points`)."""
        return points(self.layout, q, self.scene.spacer_radius, self.clamp_right)

    def de_lengths(self, q: np.ndarray, points: Points | None = None) -> np.ndarray:
        """(N, 2) DE segment lengths l_DE,i1 = |C_i - B_i|, l_DE,i2 = |E_i - D_i| [m].

        points: ``self.points(q)`` when the caller has it already (not recomputed)."""
        return de_lengths(self.points(q) if points is None else points)


def stack_last(*arrays) -> np.ndarray:
    """np.stack(arrays, axis=-1), each broadcast to the first's shape, without np.stack's
    checks (~3 us a call; these run several times in every Twin's construction)."""
    out = np.empty(np.shape(arrays[0]) + (len(arrays),))
    for i, a in enumerate(arrays):
        out[..., i] = a
    return out


# The formulas of a Geometry as functions of the scene's arrays, so that they also take
# a stack of scenes of one size: every argument may carry leading axes (...), one set of
# values per scene (a study's batch of cold starts: dea_twin/model/batch.py). Without
# them they are the Geometry's own, to the bit.

def clamp_right(silicone_length: np.ndarray, de_length: np.ndarray,
                spacer_radius: np.ndarray, prestretch) -> np.ndarray:
    """F_N = (L + d, 0) (..., 2) [m], the right clamp: L = sum_i (2 l_S0,i + 2 l_DE0,i +
    2 r_i) (Scene.total_length) of (..., N) arrays, d the prestretch (...)."""
    L = np.sum(2 * silicone_length + 2 * de_length + 2 * spacer_radius, axis=-1)
    out = np.zeros(np.shape(L) + (2,))
    out[..., 0] = L + prestretch
    return out


def flat_prestretch(silicone_length: np.ndarray, de_length: np.ndarray,
                    silicone_stiffness: np.ndarray, de_stiffness: np.ndarray,
                    spacer_radius: np.ndarray, prestretch) -> np.ndarray:
    """State (b), q (..., 9N - 2): the 4N segments in series carry one tension
    T = d / sum(1/k_j).

    Segment j then has length l_0,j + T / k_j, the membrane is straight (y = 0) and
    every spacer is level (theta = 0). Arguments (..., N), the prestretch d (...).
    """
    T = np.asarray(prestretch, dtype=float)[..., None] / np.sum(
        2.0 / silicone_stiffness + 2.0 / de_stiffness, axis=-1, keepdims=True)
    l_s = silicone_length + T / silicone_stiffness
    l_de = de_length + T / de_stiffness
    r = spacer_radius
    # x of B, C, G, D, E, F per taxel, chained left to right from A_1 = 0.
    steps = stack_last(l_s, l_de, r, r, l_de, l_s)                     # (..., N, 6)
    lead, N = steps.shape[:-2], steps.shape[-2]
    x = np.cumsum(steps.reshape(lead + (6 * N,)), axis=-1).reshape(steps.shape)
    blocks = np.zeros(lead + (N, BLOCK))
    blocks[..., Q_BX] = x[..., 0]
    blocks[..., Q_GX] = x[..., 2]
    blocks[..., Q_EX] = x[..., 4]
    blocks[..., Q_FX] = x[..., 5]
    return blocks.reshape(lead + (N * BLOCK,))[..., :n_coordinates(N)].copy()


def anchors(q_flat: np.ndarray, bias_anchor_depth) -> tuple[np.ndarray, np.ndarray]:
    """(the bias anchors H_i (..., N, 2), the frame anchors H_F,i (..., N - 1, 2)) [m] of
    state (b) q_flat (..., n): H_i below G_i at depth w (MODEL.md 2, reading), H_F,i =
    F_i, i < N."""
    gx = q_flat[..., Q_GX::BLOCK]
    H = np.empty(gx.shape + (2,))
    H[..., 0] = gx
    H[..., 1] = -np.asarray(bias_anchor_depth, dtype=float)[..., None]
    HF = stack_last(q_flat[..., Q_FX::BLOCK], q_flat[..., Q_FY::BLOCK])
    return H, HF


def assembled(q_flat: np.ndarray, bias_free_length: np.ndarray, bias_anchor_depth) -> np.ndarray:
    """The cold start's predictor (..., n): the array as assembled on stiff bias springs.

    Each spacer stands level on its spring at the free length (G_iy = d_i0 - w), the
    membrane laid over the spacers at their height (B_i, E_i at G_iy, an inner junction
    F_i at the mean of its two neighbours), x as in state (b) q_flat, the clamps A_1 and
    F_N at 0. With k_B >> k_DE (nominal: 500x) the springs sit within F / k_B of their
    free length in state (c), so Newton converges from here in a few steps without
    meeting a compressed (laterally unstable) spring, where the assembly path from (b)
    needs tens of trust-region steps (docs/HARD_CASES.md).
    """
    h = bias_free_length - np.asarray(bias_anchor_depth, dtype=float)[..., None]
    q = q_flat.copy()
    for off in (Q_BY, Q_GY, Q_EY):
        q[..., off::BLOCK] = h
    q[..., Q_FY::BLOCK] = 0.5 * (h[..., :-1] + h[..., 1:])
    return q


_ORIGIN = np.zeros(2)      # A_1 (read only by points)


def points(layout: Layout, q: np.ndarray, spacer_radius: np.ndarray,
           clamp: np.ndarray) -> Points:
    """The named points of MODEL.md section 1 at q (..., n): each (..., N, 2), theta
    (..., N); spacer_radius r_i (..., N) [m], clamp the right clamp F_N (..., 2)."""
    q = np.asarray(q, dtype=float)
    lead = q.shape[:-1]
    if lead:
        ext = np.concatenate([q, np.zeros(lead + (2,)), np.broadcast_to(clamp, lead + (2,))],
                             axis=-1)
    else:       # one state (the per-state path: every published step) without broadcasting
        ext = np.concatenate([q, _ORIGIN, clamp])
    X = ext[..., layout.gather]                                          # (..., N, 11)
    # Each point's (x, y) are neighbouring local slots: slices, not copies.
    G = X[..., GX:GY + 1]
    th = X[..., TH]
    rc = np.empty_like(G)
    np.multiply(spacer_radius, np.cos(th), out=rc[..., 0])
    np.multiply(spacer_radius, np.sin(th), out=rc[..., 1])
    return Points(A=X[..., AX:AY + 1], B=X[..., BX:BY + 1], C=G - rc, D=G + rc,
                  E=X[..., EX:EY + 1], F=X[..., FX:FY + 1], G=G, theta=th)


def de_lengths(p: Points) -> np.ndarray:
    """(..., N, 2) DE segment lengths l_DE,i1 = |C_i - B_i|, l_DE,i2 = |E_i - D_i| [m]."""
    out = np.empty(p.G.shape)
    for j, (tail, head) in enumerate(((p.B, p.C), (p.D, p.E))):
        u = head - tail
        np.hypot(u[..., 0], u[..., 1], out=out[..., j])
    return out
