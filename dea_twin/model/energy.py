"""The potential energy V(q) of MODEL.md section 3, with its analytic gradient and Hessian.

V = V_RF + V_DE + V_S + V_B + V_F, in J, q in m and rad.

Five kinds of two-point element make up the elastic part, each taxel having

    S_i1:  A_i -> B_i   k_S,i,   rest l_S0,i      (V_S)
    DE_i1: B_i -> C_i   k_DE,i1, rest l_DE0,i     (V_DE)
    DE_i2: D_i -> E_i   k_DE,i2, rest l_DE0,i     (V_DE)
    S_i2:  E_i -> F_i   k_S,i,   rest l_S0,i      (V_S)
    B_i:   H_i -> G_i   k_B,i,   rest d_i0        (V_B)

all of the form 1/2 k (|u| - l0)^2 on a separation u in the paper; a scene may
choose a tension-only membrane or a bistable bias law instead (any energy
phi(|u|), see :func:`pair_kernel`). They are evaluated in one batch over taxels
and kinds. The frame springs V_F = 1/2 k_F |F_i - H_F,i|^2 are
assembled only when some k_F > 0, and the gravity terms (V_RF and the mass terms
of V_DE, V_S) only when g > 0; gravity is linear in q, so it is one constant
gradient and adds nothing to the Hessian.

Under ``electromechanics: maxwell`` (MODEL.md 11) an Energy carries the DE voltages
v (N,) [V] and is the electrical enthalpy Pi(q) = V(q) - sum_i 1/2 C_i v_i^2, C_i the
capacitance of taxel i over its two DE lengths (dea_twin/model/laws.py,
:func:`~dea_twin.model.laws.capacitance_terms`): the per-element part goes into each DE
column's phi', phi'' (so :func:`pair_kernel` and the spacer's curvature term carry it),
and the cross term between DE_i1 and DE_i2, -1/2 v^2 d2C (g1 g2^T + g2 g1^T) with
g_a = J_a^T e_a, is added to taxel i's local block. The compiled kernel evaluates the
same terms (dea_twin/model/kernels.py, ``_evaluate`` with the Maxwell weights
``kernels.maxwell_weights``), so the Newton fast path covers such an energy. With
every v_i = 0 the voltage is None and the energy is the old model exactly.

The Hessian is returned in LAPACK upper band storage, shape (BANDWIDTH + 1, n) = (11, n),
never dense (the layout: dea_twin/model/linalg.py).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from . import kernels as _kernels
from .geometry import (AX, AY, BANDWIDTH, BX, BY, EX, EY, FX, FY, GX, GY, N_LOCAL, TH,
                       Geometry, stack_last)
from .laws import capacitance_terms, gent_law, linear_law, neo_hookean_law, tension_only_law
from .sensing import EPS0
from .text import shown

N_SPRINGS = 5  # S_i1, DE_i1, DE_i2, S_i2, B_i


def _jacobian_template() -> np.ndarray:
    """(5, 2, 11) du/d(local) of each spring's separation u, theta column left zero."""
    J = np.zeros((N_SPRINGS, 2, N_LOCAL))
    pairs = [((AX, AY), (BX, BY)),    # S_i1:  u = B - A
             ((BX, BY), (GX, GY)),    # DE_i1: u = C - B, C = G - r c(theta)
             ((GX, GY), (EX, EY)),    # DE_i2: u = E - D, D = G + r c(theta)
             ((EX, EY), (FX, FY)),    # S_i2:  u = F - E
             (None, (GX, GY))]        # B_i:   u = G - H, H fixed
    for t, (tail, head) in enumerate(pairs):
        if tail is not None:
            J[t, [0, 1], list(tail)] = -1.0
        J[t, [0, 1], list(head)] = 1.0
    return J


_J0 = _jacobian_template()
_EYE = np.eye(2)


def bistable_law(l, k, lc, gap):
    """A double-well bias element: phi = a ((l - lc)^2 - gap^2)^2 with a = k / (8 gap^2).

    Stable lengths lc -/+ gap, where phi'' = k; between them a negative-stiffness
    region (phi''(lc) = -k/2), the barrier k gap^2 / 8. [J, N, N/m]
    """
    x = l - lc
    a = k / (8.0 * gap**2)
    w = x * x - gap * gap
    return a * w * w, 4.0 * a * x * w, a * (12.0 * x * x - 4.0 * gap * gap)


def pair_kernel(u: np.ndarray, phi: np.ndarray, dphi: np.ndarray, ddphi: np.ndarray, l, order=2):
    """Force and stiffness of two-point elements with energy phi(|u|), batched.

    u: (..., 2) separations [m]; phi, dphi, ddphi: the energy [J] and its first two
    derivatives in l = |u| [N, N/m]. Returns f = dE/du (..., 2) [N] and, for order
    2, K = d2E/du2 = phi'' e e^T + (phi' / l) (I - e e^T) (..., 2, 2) [N/m], with
    e = u / l. The transverse part phi'/l is the tension over the length: negative
    for a compressed spring (its lateral instability).
    """
    e = u / l[..., None]
    f = dphi[..., None] * e
    if order == 1:
        return f, None
    t = dphi / l
    K = ((ddphi - t)[..., None, None] * e[..., :, None] * e[..., None, :]
         + t[..., None, None] * _EYE)
    return f, K


@dataclass(frozen=True)
class SceneTerms:
    """The parts of V that the scene alone fixes, built once per :class:`Geometry`.

    k, l0: (N, 5) stiffness [N/m] and rest length [m] of S_i1, DE_i1, DE_i2, S_i2, B_i
    (the DE columns of k are the unactivated k_DE,i). k_frame: (N,) k_F,i [N/m] padded
    with 0 for the clamped F_N, or None when every k_F = 0. frame_anchor: (N, 2) H_F,i
    [m], padded likewise. gravity_gradient: (n,) the constant dV/dq of the gravity
    terms [J/m], or None when g = 0 or every mass is 0. Shared by every Energy of
    the geometry: never written to.
    """

    k: np.ndarray
    l0: np.ndarray
    k_frame: np.ndarray | None
    frame_anchor: np.ndarray
    gravity_gradient: np.ndarray | None

    @classmethod
    def of(cls, geometry: Geometry) -> 'SceneTerms':
        t = _SCENE_TERMS.get(geometry)
        if t is None:
            s = geometry.scene
            t = _SCENE_TERMS[geometry] = cls(
                k=element_table(s.silicone_stiffness, s.de_stiffness, s.bias_stiffness),
                l0=element_table(s.silicone_length, s.de_length, s.bias_free_length),
                k_frame=(np.concatenate([s.frame_stiffness, [0.0]])
                         if np.any(s.frame_stiffness > 0) else None),
                frame_anchor=np.vstack([geometry.frame_anchor, [[0.0, 0.0]]]),
                gravity_gradient=_gravity_gradient(geometry))
        return t


_SCENE_TERMS: 'weakref.WeakKeyDictionary[Geometry, SceneTerms]' = weakref.WeakKeyDictionary()


def element_table(silicone: np.ndarray, de: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """(..., N, 5) a per-element table (k or l0) of S_i1, DE_i1, DE_i2, S_i2, B_i from the
    silicone, DE and bias values (..., N) (leading axes: a stack of scenes)."""
    return stack_last(silicone, de, de, silicone, bias)


def _gravity_gradient(geometry: Geometry) -> np.ndarray | None:
    """dV/dq of V_RF + the mass terms of V_DE and V_S: constant, since they are linear.

    Per taxel (the y slots of its local coordinates), with C_y + D_y = 2 G_y:
      V_RF:  m_RF g G_y
      V_DE:  m_DE g (C_y + B_y)/2 + m_DE g (D_y + E_y)/2 = m_DE g (B_y + E_y + 2 G_y)/2
      V_S:   m_S g (B_y + A_y)/2 + m_S g (E_y + F_y)/2
    The clamped A_1 and F_N have y = 0 and drop out.
    """
    s = geometry.scene
    if s.gravity == 0 or not (np.any(s.spacer_mass) or np.any(s.de_mass)
                              or np.any(s.silicone_mass)):
        return None
    g = s.gravity
    c = np.zeros((s.n, N_LOCAL))
    c[:, GY] = s.spacer_mass * g + s.de_mass * g
    c[:, BY] = s.de_mass * g / 2 + s.silicone_mass * g / 2
    c[:, EY] = s.de_mass * g / 2 + s.silicone_mass * g / 2
    c[:, AY] = s.silicone_mass * g / 2
    c[:, FY] = s.silicone_mass * g / 2
    return _scatter_gradient(geometry.layout, c)


def _scatter_gradient(layout, g_local: np.ndarray) -> np.ndarray:
    """The global gradient (n,) from per-taxel local gradients (N, 11)."""
    return np.bincount(layout.grad_index, weights=g_local[layout.free], minlength=layout.size)


class Energy:
    """V(q) of one scene at one set of DE stiffnesses (activation folded in).

    geometry: the scene's :class:`Geometry`. k_de: (N, 2) effective DE stiffnesses
    k_DE,ij [N/m] after activation (MODEL.md section 4). bias_free_length: (N,)
    d_i0 [m] to use instead of the scene's (the cold start's loading path).
    gravity_scale: the fraction of g to apply (the cold start ramps gravity in).
    stiffness, rest_length: (N, 5) per-element k [N/m] and l0 [m] of S_i1, DE_i1, DE_i2,
    S_i2, B_i that replace the whole tables (keyword only; k_de and bias_free_length
    are then ignored for what they replace). The time response folds each Maxwell
    branch into its segment's spring this way (dea_twin/model/dynamics.py): a parallel
    spring g k of rest length l_0 + e is one spring k + g k with a shifted rest length,
    plus a constant.
    like: an Energy of the same geometry whose terms this one shares, all but the
    stiffness table: given as ``stiffness`` (N, 5), taken as is (not copied), or as k_de
    ((N, 2), or (N,): one value for both segments of a taxel); bias_free_length and
    gravity_scale must be left at their defaults. The warm update's path: the packed
    arrays of ``like`` (kernels.Packed: all but the stiffness table) are shared too.
    voltage: (N,) the DE voltages v_i [V] of the Maxwell coupling (MODEL.md 11; the energy
    is then the enthalpy V - sum_i 1/2 C_i v_i^2), or None (no electrical term: the
    paper's model). Finite, else ValueError; taken with ``like`` too.
    """

    def __init__(self, geometry: Geometry, k_de: np.ndarray | None,
                 bias_free_length: np.ndarray | None = None, gravity_scale: float = 1.0, *,
                 stiffness: np.ndarray | None = None, rest_length: np.ndarray | None = None,
                 like: 'Energy | None' = None, voltage: np.ndarray | None = None):
        if voltage is not None:
            voltage = np.array(voltage, dtype=float)
            if voltage.shape != (geometry.scene.n,) or not np.all(np.isfinite(voltage)):
                raise ValueError(f'Energy voltage must be {geometry.scene.n} finite numbers '
                                 f'[V], got {shown(voltage)}')
        if like is not None:
            if (like.geometry is not geometry or bias_free_length is not None
                    or gravity_scale != 1.0 or rest_length is not None):
                raise ValueError('Energy(like=...) takes the same geometry and only stiffnesses')
            self.__dict__.update(like.__dict__)
            if stiffness is None:
                stiffness = like.k.copy()
                k_de = np.asarray(k_de, dtype=float)
                stiffness[:, 1:3] = k_de[:, None] if k_de.ndim == 1 else k_de
            self.k = stiffness
            self.voltage = voltage
            return
        s = geometry.scene
        t = SceneTerms.of(geometry)
        self.geometry = geometry
        self.layout = geometry.layout
        self.n = self.layout.size
        self.k = t.k.copy()
        self.k[:, 1:3] = np.asarray(k_de, dtype=float).reshape(s.n, 2)
        if bias_free_length is None:
            self.l0 = t.l0
        else:
            self.l0 = t.l0.copy()
            self.l0[:, 4] = bias_free_length
        if stiffness is not None:
            self.k = np.array(stiffness, dtype=float).reshape(s.n, N_SPRINGS)
        if rest_length is not None:
            self.l0 = np.array(rest_length, dtype=float).reshape(s.n, N_SPRINGS)
        self.r = s.spacer_radius
        self.membrane_model = s.membrane_model
        self.tension_only = s.membrane_model == 'tension_only'
        self.bistable = s.bias_model == 'bistable'
        # Gent's J_m per membrane column S_i1, DE_i1, DE_i2, S_i2 (MODEL.md 11)
        self.locking = np.array([s.silicone_locking, s.de_locking, s.de_locking,
                                 s.silicone_locking])
        self.gap = s.bistable_gap
        self.voltage = voltage                  # (N,) [V] of the Maxwell coupling, or None
        self.k_frame = t.k_frame               # the frame springs of the junctions
        self.frame_anchor = t.frame_anchor
        self.gravity_gradient = t.gravity_gradient
        if gravity_scale != 1.0 and t.gravity_gradient is not None:
            # The cold start's path: gravity ramped in from 0 (a scaled copy, or none).
            self.gravity_gradient = (t.gravity_gradient * gravity_scale if gravity_scale > 0
                                     else None)

    def packed(self):
        """The constant arrays as the compiled kernels take them (built on first use)."""
        p = self.__dict__.get('_packed')
        if p is None:
            p = self._packed = _kernels.Packed(self)
        return p

    def without_gravity(self) -> 'Energy':
        """A copy of this energy without the gravity terms (fidelity 'reduced')."""
        red = Energy.__new__(Energy)
        red.__dict__.update({k: v for k, v in self.__dict__.items() if k != '_packed'})
        red.gravity_gradient = None
        return red

    def _laws(self, l: np.ndarray):
        """(N, 5) energy phi and its l-derivatives of every two-point element: the
        membrane columns by ``membrane_model`` (dea_twin/model/laws.py), the bias column
        linear or bistable."""
        m = self.membrane_model
        if m == 'gent':
            laws = gent_law(l[:, :4], self.k[:, :4], self.l0[:, :4], self.locking)
        else:
            law = {'linear': linear_law, 'tension_only': tension_only_law,
                   'neo_hookean': neo_hookean_law}[m]
            laws = law(l[:, :4], self.k[:, :4], self.l0[:, :4])
        phi, dphi, ddphi = (np.empty_like(l) for _ in range(3))
        for out, a in zip((phi, dphi, ddphi), laws):
            out[:, :4] = a
        bias = (bistable_law(l[:, 4], self.k[:, 4], self.l0[:, 4], self.gap) if self.bistable
                else linear_law(l[:, 4], self.k[:, 4], self.l0[:, 4]))
        for out, a in zip((phi, dphi, ddphi), bias):
            out[:, 4] = a
        return phi, dphi, ddphi

    def _capacitance(self, l: np.ndarray):
        """(C, dC/dl_a, d2C of every taxel (laws.CapacitanceTerms), 1/2 v^2 (N,) [V^2]) at
        the element lengths l (N, 5) [m]: the Maxwell coupling's terms."""
        s = self.geometry.scene
        cap = capacitance_terms(l[:, 1], l[:, 2], s.spacer_radius, s.de_length,
                                s.de_thickness, EPS0 * s.relative_permittivity)
        return cap, 0.5 * self.voltage**2

    def _separations(self, X: np.ndarray):
        """(N, 5, 2) spring separations u, and (N, 2) c(theta) = (cos, sin)."""
        th = X[:, TH]
        c = np.column_stack([np.cos(th), np.sin(th)])
        rc = self.r[:, None] * c
        A, B, G = X[:, [AX, AY]], X[:, [BX, BY]], X[:, [GX, GY]]
        E, F = X[:, [EX, EY]], X[:, [FX, FY]]
        H = self.geometry.bias_anchor
        u = np.stack([B - A, (G - rc) - B, E - (G + rc), F - E, G - H], axis=1)
        return u, c

    def evaluate(self, q: np.ndarray, order: int = 2):
        """V(q) [J]; with order >= 1 also dV/dq (n,); with order 2 also the band (11, n).

        Returns (V, g, H_band), with None for what was not asked for.
        """
        # Backend switch (dea_twin.model.kernels): the compiled kernel for the laws it covers.
        if _kernels.backend() == 'numba' and _kernels.supports(self):
            return _kernels.evaluate(self, q, order)
        X = self.geometry.local(q)
        u, c = self._separations(X)
        l = np.hypot(u[..., 0], u[..., 1])
        phi, dphi, ddphi = self._laws(l)
        V = float(np.sum(phi))
        if self.voltage is not None:
            # The enthalpy's -1/2 C v^2: its l-derivatives join the DE columns.
            cap, w = self._capacitance(l)
            V -= float(np.sum(w * cap.C))
            dphi[:, 1:3] -= (w * cap.dC)[:, None]
            ddphi[:, 1:3] -= (w * cap.ddC)[:, None]
        if self.k_frame is not None:
            dF = X[:, [FX, FY]] - self.frame_anchor
            V += 0.5 * float(np.sum(self.k_frame * np.sum(dF**2, axis=1)))
        if self.gravity_gradient is not None:
            V += float(self.gravity_gradient @ q)
        if order == 0:
            return V, None, None
        f, K = pair_kernel(u, phi, dphi, ddphi, l, order)

        # du/dtheta of both DE springs is r (sin, -cos); d2u/dtheta2 is r (cos, sin).
        J = np.broadcast_to(_J0, (X.shape[0],) + _J0.shape).copy()
        u_th = self.r[:, None] * np.column_stack([c[:, 1], -c[:, 0]])
        J[:, 1, :, TH] = u_th
        J[:, 2, :, TH] = u_th
        g_loc = np.einsum('ntai,nta->ni', J, f)
        if self.k_frame is not None:
            g_loc[:, [FX, FY]] += self.k_frame[:, None] * dF
        g = _scatter_gradient(self.layout, g_loc)
        if self.gravity_gradient is not None:
            g += self.gravity_gradient
        if order == 1:
            return V, g, None

        Jt = np.swapaxes(J, -1, -2)
        H_loc = np.sum(Jt @ K @ J, axis=1)                      # (N, 11, 11)
        # Curvature of the rigid-spacer map: f . d2u/dtheta2 for both DE springs.
        rc = self.r[:, None] * c
        H_loc[:, TH, TH] += np.sum((f[:, 1] + f[:, 2]) * rc, axis=1)
        if self.k_frame is not None:
            H_loc[:, FX, FX] += self.k_frame
            H_loc[:, FY, FY] += self.k_frame
        if self.voltage is not None:
            # The cross term of C(l1 + l2): -1/2 v^2 d2C (g1 g2^T + g2 g1^T), g_a = J_a^T e_a.
            e = u[:, 1:3] / l[:, 1:3, None]                          # (N, 2, 2)
            g12 = np.einsum('ntai,nta->nti', J[:, 1:3], e)         # (N, 2, 11)
            outer = g12[:, 0, :, None] * g12[:, 1, None, :]
            H_loc -= (w * cap.ddC)[:, None, None] * (outer + np.swapaxes(outer, 1, 2))
        band = np.bincount(self.layout.hess_index, weights=H_loc[self.layout.hess_mask],
                           minlength=(BANDWIDTH + 1) * self.n).reshape(BANDWIDTH + 1, self.n)
        return V, g, band

    def value(self, q: np.ndarray) -> float:
        return self.evaluate(q, 0)[0]

    def gradient(self, q: np.ndarray) -> np.ndarray:
        return self.evaluate(q, 1)[1]

    def hessian_band(self, q: np.ndarray) -> np.ndarray:
        return self.evaluate(q, 2)[2]

