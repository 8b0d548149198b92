"""The time response's physics (MODEL.md section 10): masses, dashpots, Maxwell branches, electrodes.

A :class:`DynamicSystem` is the *system* of the PyElastica split (the steppers that
advance it are in :mod:`dea_twin.model.integrator`). It is built from a static
:class:`~dea_twin.model.system.System` and adds what the time response needs:

* the constant diagonal mass matrix M (n,) of the lumping of MODEL.md 10: B_i and E_i
  carry m_S/2 + m_DE/2, an inner junction F_i m_S,i/2 + m_S,i+1/2, spacer i
  m_RF + m_DE at G_i and J_i = m_RF r^2/3 + m_DE r^2 (or the scene's spacer_inertia);
* the damping D(q) = alpha M + sum_j c_j grad l_j grad l_j^T (dashpots along the four
  membrane segments and the bias spring of every taxel; banded like the Hessian);
* the Maxwell branches W = sum_j 1/2 g k_j (l_j - l_0j - e_j)^2, tau e_j' = l_j - l_0j - e_j
  on the 4N membrane segments (k_j the stiffness before activation);
* the electrodes R_i Q_i' = u_i - Q_i / C_i(q), v_i = Q_i / C_i, a_i = (v_i / V_full)^2
  (R_i = 0: v_i = u_i).

The state of the time response is :class:`DynState`: q (n,), q' (n,), e (N, 4), Q (N,).

**The branches fold into the compiled kernel.** On a segment the elastic spring
1/2 k (l - l0)^2 and a branch 1/2 g k (l - l0 - e)^2 are together one spring of
stiffness k + g k and rest length l0 + g k e / (k + g k), plus a constant. So the
compiled energy/gradient/band of :mod:`dea_twin.model.kernels` (per-element k and l0)
evaluates V + W exactly, and inside an implicit stage, where e is eliminated
(e = (psi_e + b (l - l0)) / (1 + b), b = c / tau), the branch is the spring
g k / (1 + b) of rest length l0 + psi_e: the stage's residual is again a gradient and
its tangent a symmetric band, factorised by the compiled banded Cholesky.

All compiled functions here take the packed constants ``P`` of
:meth:`DynamicSystem.packed` (a tuple, see :data:`PACKED_FIELDS`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .energy import SceneTerms, band_to_dense
from .errors import SceneError
from .geometry import BLOCK, Q_GX, Q_GY, Q_TH
from .kernels import (JIT_OPTIONS, SCRATCH_X, SPRING_HEADS, SPRING_TAILS, jit_inline, local,
                      local_scratch, separation)
from .sensing import EPS0, annulus_area
from .trust_region import Scaling
from .system import System

try:
    from numba import njit
except ImportError:  # pragma: no cover
    njit = None

LEVELS = ('static', 'quasi_static', 'inertial', 'auto')
INERTIAL, QUASI_STATIC = 0, 1
N_BRANCHES = 4   # S_i1, DE_i1, DE_i2, S_i2 (the bias spring has no branch)
# The membrane points' weight in the error control (measured, bench and test_dynamics'
# test_rtol_bounds_the_global_stroke_error): at 1, the steps also follow the light
# membranes' kHz modes, which the strokes barely show (at N = 100 more Newton iterations
# for no smaller stroke error); at 0 (the spacers alone), the error the L-stable step
# makes on those modes reaches the strokes and the stroke error stops falling with rtol
# near 1e-5. Between, the stroke error stays about rtol down to 1e-7.
MEMBRANE_WEIGHT = 0.3

PACKED_FIELDS = ('k0', 'l0', 'r', 'H', 'kF', 'HF', 'gg', 'clamp', 'has_frame', 'has_gravity',
                 'mass', 'damping', 'alpha', 'gk', 'tau', 'R', 'V_full', 'drop', 'capk',
                 's', 'e_ref')


def _jit(f):
    return njit(**JIT_OPTIONS)(f) if njit is not None else f


# The small loops of the stage solve are inlined where they are called (numba IR
# inlining): their callers are compiled without reference counts
# (kernels.BORROWED_OPTIONS), and a call to a function compiled with them would bring
# back an atomic increment and decrement of each array it uses.
_inline = jit_inline


@dataclass(frozen=True)
class DynState:
    """The state of the time response (MODEL.md 10), SI units.

    t: time [s]; q (n,) coordinates [m, rad]; v (n,) their rates [m/s, rad/s] (for
    quasi_static the rate of the quasi-static path); e (N, 4) the branch elongations
    e_j [m] of S_i1, DE_i1, DE_i2, S_i2; Q (N,) the charges [C] (R_i = 0: C_i u_i).
    dissipated, work: energy [J] dissipated and done by the sources since the start.
    crossed: (N,) time [s] at which s a_i last rose to 1 (nan: below; for the delayed
    pull-in rule of :mod:`dea_twin.model.integrator`). h: the stepper's proposed next
    step [s] (0: none yet), so a chain of short calls keeps its step size.
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    e: np.ndarray
    Q: np.ndarray
    dissipated: float = 0.0
    work: float = 0.0
    crossed: np.ndarray | None = None
    h: float = 0.0


def lumped_mass(scene) -> np.ndarray:
    """Diagonal of M (n = 9N - 2,) [kg, kg m^2] of a scene (MODEL.md 10, the lumping of
    section 3): a function of the scene keys alone, so a scene can be checked for the
    inertial level without building its system."""
    s = scene
    N = s.n
    blocks = np.zeros((N, BLOCK))
    end = s.silicone_mass / 2 + s.de_mass / 2
    blocks[:, 0] = blocks[:, 1] = end                      # B_i
    blocks[:, 2] = blocks[:, 3] = s.spacer_mass + s.de_mass  # G_i
    J = (s.spacer_mass * s.spacer_radius**2 / 3 + s.de_mass * s.spacer_radius**2
         if s.spacer_inertia is None else s.spacer_inertia)
    blocks[:, 4] = J                                       # theta_i
    blocks[:, 5] = blocks[:, 6] = end                      # E_i
    junction = s.silicone_mass[:-1] / 2 + s.silicone_mass[1:] / 2
    blocks[:-1, 7] = blocks[:-1, 8] = junction             # F_i, i < N
    return np.ascontiguousarray(blocks.reshape(-1)[:9 * N - 2])


class DynamicSystem:
    """The time response's physics of one :class:`~dea_twin.model.system.System`.

    Raises SceneError for what the compiled time response does not cover (the
    'tension_only' membrane or 'bistable' bias laws).
    """

    def __init__(self, system: System):
        if not isinstance(system, System):
            raise TypeError(f'system must be a dea_twin System, got {type(system).__name__}')
        s = system.scene
        if s.membrane_model != 'linear' or s.bias_model != 'linear':
            raise SceneError("the time response covers the paper's laws only "
                             "(membrane_model and bias_model 'linear')")
        self.system = system
        self.scene = s
        self.geometry = system.geometry
        N = self.N = s.n
        n = self.n = system.n
        terms = SceneTerms.of(self.geometry)
        self.k0 = np.ascontiguousarray(terms.k, dtype=float)        # (N, 5), DE unactivated
        self.l0 = np.ascontiguousarray(terms.l0, dtype=float)       # (N, 5)
        self.mass = self._mass()
        self.damping = np.ascontiguousarray(np.column_stack(
            [s.silicone_damping, s.de_damping, s.de_damping, s.silicone_damping,
             s.bias_damping]), dtype=float)                           # (N, 5) [N s/m]
        self.alpha = float(s.mass_damping)
        self.strength = np.column_stack([s.silicone_relaxation_strength,
                                         s.de_relaxation_strength, s.de_relaxation_strength,
                                         s.silicone_relaxation_strength])       # (N, 4)
        self.tau = np.ascontiguousarray(np.column_stack(
            [s.silicone_relaxation_time, s.de_relaxation_time, s.de_relaxation_time,
             s.silicone_relaxation_time]), dtype=float)                          # (N, 4) [s]
        self.gk = np.ascontiguousarray(self.strength * self.k0[:, :4])          # (N, 4) [N/m]
        self.R = np.ascontiguousarray(s.electrode_resistance, dtype=float)      # (N,) [Ohm]
        A0 = annulus_area(s.spacer_radius, s.de_length)
        self.capk = np.ascontiguousarray(EPS0 * s.relative_permittivity
                                         / (s.de_thickness * A0))               # C = capk A^2
        sc = Scaling(system.energy(np.zeros(N)))
        self.scaling = sc
        kF = (terms.k_frame if terms.k_frame is not None else np.zeros(N))
        gg = (terms.gravity_gradient if terms.gravity_gradient is not None else np.zeros(n))
        self._packed = (self.k0, self.l0, np.ascontiguousarray(s.spacer_radius, dtype=float),
                        np.ascontiguousarray(self.geometry.bias_anchor, dtype=float),
                        np.ascontiguousarray(kF, dtype=float),
                        np.ascontiguousarray(terms.frame_anchor, dtype=float),
                        np.ascontiguousarray(gg, dtype=float),
                        np.ascontiguousarray(self.geometry.clamp_right, dtype=float),
                        terms.k_frame is not None, terms.gravity_gradient is not None,
                        self.mass, self.damping, self.alpha, self.gk, self.tau, self.R,
                        float(s.full_activation_voltage), float(s.activation_drop),
                        self.capk, np.ascontiguousarray(sc.s), float(sc.energy))

    # -- constant matrices ---------------------------------------------------------
    def _mass(self) -> np.ndarray:
        """Diagonal of M (n,) [kg, kg m^2] (:func:`lumped_mass`)."""
        return lumped_mass(self.scene)

    def packed(self) -> tuple:
        """The constants every compiled function takes (:data:`PACKED_FIELDS`)."""
        return self._packed

    @property
    def has_branches(self) -> bool:
        return bool(np.any(self.gk > 0))

    @property
    def has_resistance(self) -> bool:
        return bool(np.any(self.R > 0))

    @cached_property
    def error_weights(self) -> np.ndarray:
        """(n,) [1, m/rad]: the weight of each coordinate's local error in the step's
        error control (an error of 1 unit counts as weight x 1 m): the spacers' G_ix, G_iy
        1 and theta_i r_i (the displacement of the rim), where the slow motion the
        strokes show lives; the membrane's points B, E, F MEMBRANE_WEIGHT."""
        w = np.full(self.n, MEMBRANE_WEIGHT)
        w[Q_GX::BLOCK] = 1.0
        w[Q_GY::BLOCK] = 1.0
        w[Q_TH::BLOCK] = self.scene.spacer_radius
        return w

    @property
    def stroke_index(self) -> np.ndarray:
        """Indices of G_iy in q (the strokes)."""
        return np.arange(self.N) * BLOCK + Q_GY

    # -- states ----------------------------------------------------------------------
    def lengths(self, q: np.ndarray) -> np.ndarray:
        """(N, 5) lengths [m] of S_i1, DE_i1, DE_i2, S_i2, B_i at q."""
        L = np.empty((self.N, 5))
        _lengths(np.ascontiguousarray(q, dtype=float), self._packed, L)
        return L

    def capacitance(self, q: np.ndarray) -> np.ndarray:
        """(N,) C_i(q) [F] (MODEL.md 5)."""
        L = self.lengths(q)
        lbar = 0.5 * (L[:, 1] + L[:, 2])
        return self.capk * annulus_area(self.scene.spacer_radius, lbar) ** 2

    def relaxed(self, q: np.ndarray) -> np.ndarray:
        """(N, 4) branch elongations that carry nothing at q: e_j = l_j - l_0j."""
        return self.lengths(q)[:, :4] - self.l0[:, :4]

    def de_voltage(self, q: np.ndarray, Q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(N,) v_i = Q_i / C_i(q) [V], and u_i where R_i = 0."""
        return np.where(self.R > 0, Q / self.capacitance(q), u)

    def activation(self, v: np.ndarray) -> np.ndarray:
        return (np.asarray(v, dtype=float) / self.scene.full_activation_voltage) ** 2

    def folded(self, a: np.ndarray, e: np.ndarray, b: np.ndarray | float = 0.0):
        """(k, l0), each (N, 5): V at activations a plus the branches at elongations e
        folded into one spring per segment; b = c / tau inside an implicit stage (0: the
        instantaneous branch, e held). The constant left out is in :meth:`potential`."""
        k = self.k0.copy()
        k[:, 1:3] *= (1.0 - self.scene.activation_drop * np.asarray(a, float))[:, None]
        kb = self.gk / (1.0 + b)
        l0 = self.l0.copy()
        kk = k[:, :4] + kb
        with np.errstate(divide='ignore', invalid='ignore'):
            shift = np.where(kb > 0, kb * e / kk, 0.0)
        l0[:, :4] += shift
        k[:, :4] = kk
        return k, l0

    def energy(self, a: np.ndarray, e: np.ndarray):
        """The :class:`~dea_twin.model.energy.Energy` of V + W (less a constant) in q at
        activations a (N,) and branch elongations e (N, 4), e held."""
        from .energy import Energy
        k, l0 = self.folded(a, e)
        return Energy(self.geometry, k[:, 1:3], stiffness=k, rest_length=l0)

    def potential(self, q: np.ndarray, a: np.ndarray, e: np.ndarray) -> float:
        """V(q; a) + W(q, e) [J] (MODEL.md 3 and 10)."""
        k = self.k0.copy()
        k[:, 1:3] *= (1.0 - self.scene.activation_drop * np.asarray(a, float))[:, None]
        return float(_potential(np.ascontiguousarray(q, dtype=float), k,
                                np.ascontiguousarray(e, dtype=float), self._packed))

    def kinetic(self, v: np.ndarray) -> float:
        return 0.5 * float(np.sum(self.mass * v * v))

    # -- the linearisation -----------------------------------------------------------
    def stiffness(self, q: np.ndarray, a: np.ndarray, e: np.ndarray) -> np.ndarray:
        """K (n, n): the Hessian of V + W in q at activations a and elongations e held."""
        _, _, band = self.energy(a, e).evaluate(np.asarray(q, float))
        return band_to_dense(band)

    def length_gradients(self, q: np.ndarray) -> np.ndarray:
        """(N, 5, n) grad l_j of every segment (S_i1, DE_i1, DE_i2, S_i2, B_i) [1, m/rad]."""
        G = np.zeros((self.N, 5, self.n))
        _length_gradients(np.ascontiguousarray(q, dtype=float), self._packed, G)
        return G

    def damping_matrix(self, q: np.ndarray) -> np.ndarray:
        """D(q) (n, n) [N s/m]: alpha M + sum_j c_j grad l_j grad l_j^T."""
        Gl = self.length_gradients(q)
        D = np.diag(self.alpha * self.mass)
        c = self.damping
        return D + np.einsum('it,itj,itk->jk', c, Gl, Gl)


# -- compiled physics ------------------------------------------------------------------
# The five segments of a taxel are kernels.SPRING_TAILS / SPRING_HEADS (their x slots in
# the 11 local coordinates); the DE segments (1, 2) also depend on theta (slot 6).


@_inline
def _segments(q, P, L, UX, UY, UT, sc):
    """Per taxel and segment: length L (N, 5), unit vector (UX, UY) (N, 5) and dl/dtheta UT
    (N, 5) (nonzero for the DE segments). sc: :func:`kernels.local_scratch`."""
    r, Hb, clamp = P[2], P[3], P[7]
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


@_jit
def _lengths(q, P, L):
    N = L.shape[0]
    UX = np.empty((N, 5))
    UY = np.empty((N, 5))
    UT = np.empty((N, 5))
    _segments(q, P, L, UX, UY, UT, local_scratch())


@_inline
def _slots(i, t, N, UX, UY, UT, cols, vals):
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


@_inline
def _seg_rates(x, UX, UY, UT, W):
    """W (N, 5) = grad l_j . x for every segment (x (n,): a rate or a correction), from
    the unit vectors of :func:`_segments`; one pass, no per-segment index lists."""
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


@_inline
def _seg_scatter(coef, UX, UY, UT, g):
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


@_jit
def _length_gradients(q, P, G):
    N = G.shape[0]
    L = np.empty((N, 5))
    UX = np.empty((N, 5))
    UY = np.empty((N, 5))
    UT = np.empty((N, 5))
    _segments(q, P, L, UX, UY, UT, local_scratch())
    cols = np.empty(5, np.int64)
    vals = np.empty(5)
    for i in range(N):
        for t in range(5):
            m = _slots(i, t, N, UX, UY, UT, cols, vals)
            for a in range(m):
                G[i, t, cols[a]] = vals[a]


@_jit
def _potential(q, k, e, P):
    """V + W [J] with elastic stiffnesses k (N, 5) (activation applied) and elongations e."""
    l0, kF, HF, gg, has_frame, has_gravity, gk = P[1], P[4], P[5], P[6], P[8], P[9], P[13]
    N = k.shape[0]
    L = np.empty((N, 5))
    _lengths(q, P, L)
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


@_inline
def _add_outer(bT, cols, vals, m, coef):
    """bT (n, 11) transposed upper band += coef * w w^T for the sparse w (cols, vals, m)."""
    U = 10
    for a in range(m):
        ia = cols[a]
        for b in range(m):
            jb = cols[b]
            if ia <= jb:
                bT[jb, U + ia - jb] += coef * vals[a] * vals[b]


@_inline
def _electrodes(L, u, psQ, c, P, C, Q, vde):
    """C (N,), charge Q and DE voltage vde of the implicit stage Q = psQ + c Q' at lengths L.

    R_i > 0: R Q' = u - Q / C, so Q = (psQ + c u / R) / (1 + c / (R C)); R_i = 0: v = u,
    Q = C u. c = 0 gives the state itself (Q = psQ)."""
    R, capk, r = P[15], P[18], P[2]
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


@_inline
def _dC(L, P, C, i):
    """dC_i / d lbar_i [F/m] (lbar the mean DE length)."""
    capk, r = P[18], P[2]
    lbar = 0.5 * (L[i, 1] + L[i, 2])
    A = np.pi * (2.0 * r[i] * lbar + lbar * lbar)
    return capk[i] * 2.0 * A * np.pi * (2.0 * r[i] + 2.0 * lbar)


@_inline
def _fold(L, vde, pse, b_scale, P, kw, l0w, e_out, a_out):
    """Fold V at the DE voltages vde and the branches of the stage into kw, l0w (N, 5).

    b_scale = c (the stage coefficient [s]; 0: e held at pse). Each branch then is the
    spring g k / (1 + c / tau) of rest length l0 + pse, and e_out = (pse + b x) / (1 + b)."""
    k0, l0, gk, tau, Vf, drop = P[0], P[1], P[13], P[14], P[16], P[17]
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


@_jit
def _capacitance_rate(q, v, P, out):
    """dC_i/dt = dC/dlbar (grad lbar . q') [F/s] into out (N,)."""
    r = P[2]
    N = r.shape[0]
    L = np.empty((N, 5))
    UX = np.empty((N, 5))
    UY = np.empty((N, 5))
    UT = np.empty((N, 5))
    _segments(q, P, L, UX, UY, UT, local_scratch())
    C = np.empty(N)
    cols = np.empty(5, np.int64)
    vals = np.empty(5)
    for i in range(N):
        dl = 0.0
        for t in (1, 2):
            m = _slots(i, t, N, UX, UY, UT, cols, vals)
            for b in range(m):
                dl += 0.5 * vals[b] * v[cols[b]]
        out[i] = _dC(L, P, C, i) * dl


def capacitance_rate(dsys: DynamicSystem, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) dC_i/dt [F/s] at q moving with q' = v."""
    out = np.empty(dsys.N)
    _capacitance_rate(np.ascontiguousarray(q, float), np.ascontiguousarray(v, float),
                      dsys.packed(), out)
    return out


@_jit
def _state_terms(q, Q, e, u, P, C, vde, a):
    """At a state: C (N,) [F], the DE voltages vde (N,) [V] (Q / C where R > 0, else u),
    a (N,) and returns V + W [J] (one compiled call for the node's step)."""
    k0, R, Vf, drop = P[0], P[15], P[16], P[17]
    N = C.shape[0]
    L = np.empty((N, 5))
    _lengths(q, P, L)
    dummy = np.empty(N)
    _electrodes(L, u, Q, 0.0, P, C, dummy, vde)
    k = k0.copy()
    for i in range(N):
        if R[i] > 0.0:
            vde[i] = Q[i] / C[i]
        a[i] = (vde[i] / Vf) ** 2
        k[i, 1] *= 1.0 - drop * a[i]
        k[i, 2] *= 1.0 - drop * a[i]
    return _potential(q, k, e, P)


def state_terms(dsys: DynamicSystem, q: np.ndarray, Q: np.ndarray, e: np.ndarray,
                u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(C, v_de, a, V + W) at a state: capacitances (N,) [F], DE voltages (N,) [V],
    activations (N,) and the potential [J]; u (N,) the electrode voltages [V]."""
    N = dsys.N
    C, vde, a = np.empty(N), np.empty(N), np.empty(N)
    V = _state_terms(np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(Q, dtype=float),
                     np.ascontiguousarray(e, dtype=float), np.ascontiguousarray(u, dtype=float),
                     dsys.packed(), C, vde, a)
    return C, vde, a, float(V)


@_jit
def _outputs(q, v, Q, e, u, P, C, dC, vde, a, pot):
    """Per output k: C (K, N), dC/dt (K, N), the DE voltages vde (K, N), a (K, N) and
    V + W pot (K,), from q, v (K, n), Q (K, N), e (K, N, 4) (one compiled call per
    trajectory, not one per output time)."""
    K = q.shape[0]
    N = C.shape[1]
    Cr = np.empty(N)
    for k in range(K):
        pot[k] = _state_terms(q[k], Q[k], e[k], u, P, C[k], vde[k], a[k])
        _capacitance_rate(q[k], v[k], P, Cr)
        for i in range(N):
            dC[k, i] = Cr[i]


def outputs(dsys: DynamicSystem, q: np.ndarray, v: np.ndarray, Q: np.ndarray, e: np.ndarray,
            u: np.ndarray):
    """(C, dC/dt, v_de, a, V + W) at K states: (K, N) x 4 and (K,) (SI units)."""
    K, N = q.shape[0], dsys.N
    C, dC, vde, a = (np.empty((K, N)) for _ in range(4))
    pot = np.empty(K)
    if K:
        _outputs(np.ascontiguousarray(q, float), np.ascontiguousarray(v, float),
                 np.ascontiguousarray(Q, float), np.ascontiguousarray(e, float),
                 np.ascontiguousarray(u, float), dsys.packed(), C, dC, vde, a, pot)
    return C, dC, vde, a, pot
