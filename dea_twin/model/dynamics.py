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

**Materials and electromechanics (MODEL.md 11).** ``membrane_model`` 'neo_hookean',
'gent' and 'tension_only' and ``electromechanics`` 'maxwell' take another fold
(:func:`~dea_twin.model.dynamics_kernels.fold_general`): at the current lengths each
segment's law, its branch and (under 'maxwell') the electrode's tension
-1/4 v^2 dC/dlbar on each DE segment become one linear spring with the same tension
and stiffness, so the same compiled kernel gives the exact gradient and Hessian. The
viscoelastic branch stays linear on top of the law (a standard linear solid whose
equilibrium spring is the law's strip). Under 'maxwell' there is no stiffness drop and
the electrode force on the mechanics is +1/2 v^2 dC/dq, v = Q / C(q) (v = u where
R = 0); its tangent is in :mod:`dea_twin.model.integrator.stage`. The default (linear,
stiffness drop) takes none of this: :func:`~dea_twin.model.dynamics_kernels.fold`
checks two flags per call.

The compiled functions are in :mod:`dea_twin.model.dynamics_kernels`; they take the
named constants record ``P`` of :meth:`DynamicSystem.packed` (:class:`Constants`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import dynamics_kernels as kern
from .dynamics_kernels import Constants
from .energy import SceneTerms
from .errors import SceneError
from .geometry import BANDWIDTH, BLOCK, Q_GX, Q_GY, Q_TH, Geometry
from .kernels import LAW_CODES
from .linalg import band_to_dense
from .sensing import EPS0, annulus_area
from .scene import Scene
from .trust_region import Scaling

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
    'bistable' bias law; 'tension_only' membranes under electromechanics 'maxwell').
    """

    def __init__(self, system) -> None:
        # Built by the twin's Clock (this module does not import system.py: no cycle), so
        # the check is on what is used: a Scene and a Geometry.
        if not (isinstance(getattr(system, 'scene', None), Scene)
                and isinstance(getattr(system, 'geometry', None), Geometry)):
            raise TypeError(f'system must be a dea_twin System, got {type(system).__name__}')
        s = system.scene
        if s.bias_model != 'linear':
            raise SceneError("the time response covers the linear bias spring only "
                             "(bias_model 'linear', not 'bistable')")
        if s.membrane_model == 'tension_only' and s.electromechanics == 'maxwell':
            raise SceneError("the time response does not cover membrane_model "
                             "'tension_only' with electromechanics 'maxwell' (a slack DE "
                             "strip cannot carry the electrode's tension); use "
                             "'neo_hookean', 'gent' or 'linear'")
        self.law = s.membrane_model
        self.maxwell = s.electromechanics == 'maxwell'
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
        # Fresh C-contiguous writeable copies: the energy kernel takes r .. clamp with the
        # types kernels.Packed gives them, so the statics and the stepper share its one
        # compiled specialisation (a read-only array is a type of its own to numba).
        def f(a, dtype=float):
            return np.array(a, dtype=dtype, order='C')
        self._packed = Constants(
            k0=self.k0, l0=self.l0, r=f(s.spacer_radius, dtype=float),
            H=f(self.geometry.bias_anchor, dtype=float), kF=f(kF, dtype=float),
            HF=f(terms.frame_anchor, dtype=float), gg=f(gg, dtype=float),
            clamp=f(self.geometry.clamp_right, dtype=float),
            has_frame=terms.k_frame is not None, has_gravity=terms.gravity_gradient is not None,
            mass=self.mass, damping=self.damping, alpha=self.alpha, gk=self.gk, tau=self.tau,
            R=self.R, V_full=float(s.full_activation_voltage), drop=float(s.activation_drop),
            capk=self.capk, s=f(sc.s), e_ref=float(sc.energy), law=LAW_CODES[s.membrane_model],
            lock=f([s.silicone_locking, s.de_locking, s.de_locking, s.silicone_locking],
                   dtype=float),
            maxwell=self.maxwell)

    # -- constant matrices ---------------------------------------------------------
    def _mass(self) -> np.ndarray:
        """Diagonal of M (n,) [kg, kg m^2] (:func:`lumped_mass`)."""
        return lumped_mass(self.scene)

    def packed(self) -> Constants:
        """The constants every compiled function takes (:class:`Constants`)."""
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
        kern.lengths(np.ascontiguousarray(q, dtype=float), self._packed, L)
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

    @property
    def paper_laws(self) -> bool:
        """The paper's laws and coupling (linear membranes, the stiffness drop): the
        default, whose compiled paths take none of the branches of MODEL.md 11."""
        return self.law == 'linear' and not self.maxwell

    def elastic(self, a: np.ndarray) -> np.ndarray:
        """(N, 5) [N/m] the elastic stiffnesses at activations a (N,): the DE columns
        k_DE (1 - s a) under the stiffness drop, unscaled under 'maxwell'."""
        k = self.k0.copy()
        if not self.maxwell:
            k[:, 1:3] *= (1.0 - self.scene.activation_drop * np.asarray(a, float))[:, None]
        return k

    def folded(self, a: np.ndarray, e: np.ndarray, b: np.ndarray | float = 0.0):
        """(k, l0), each (N, 5): V at activations a plus the branches at elongations e
        folded into one spring per segment; b = c / tau inside an implicit stage (0: the
        instantaneous branch, e held). The constant left out is in :meth:`potential`.
        The paper's linear springs only (a law's strip does not fold with its branch
        into one strip; the compiled stage folds at the current lengths instead)."""
        k = self.elastic(a)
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
        activations a (N,) and branch elongations e (N, 4), e held. SceneError under
        'maxwell' (that Energy has no electrode term) and for a law other than 'linear'
        with a branch (a law's strip and its branch are not one strip)."""
        from .energy import Energy
        if self.maxwell:
            raise SceneError("DynamicSystem.energy covers the stiffness drop only, not "
                             "electromechanics 'maxwell'")
        if self.law != 'linear' and self.has_branches:
            raise SceneError(f"DynamicSystem.energy: membrane_model '{self.law}' with a "
                             'relaxation branch is not one Energy')
        k, l0 = self.folded(a, e)
        return Energy(self.geometry, k[:, 1:3], stiffness=k, rest_length=l0)

    def potential(self, q: np.ndarray, a: np.ndarray, e: np.ndarray) -> float:
        """V(q; a) + W(q, e) [J] (MODEL.md 3 and 10; under 'maxwell' V does not depend on
        a, the electrode's part being its own)."""
        k = self.elastic(a)
        return float(kern.potential(np.ascontiguousarray(q, dtype=float), k,
                                    np.ascontiguousarray(e, dtype=float), self._packed))

    def kinetic(self, v: np.ndarray) -> float:
        return 0.5 * float(np.sum(self.mass * v * v))

    # -- the linearisation -----------------------------------------------------------
    def stiffness(self, q: np.ndarray, a: np.ndarray, e: np.ndarray) -> np.ndarray:
        """K (n, n): the Hessian of V + W in q at activations a and elongations e held;
        under 'maxwell' of V + W - sum_i 1/2 C_i v_i^2 at the DE voltages
        v_i^2 = V_full^2 a_i held (the enthalpy's, MODEL.md 11). The paper's laws under
        the stiffness drop: the numpy Energy's band; otherwise the compiled stage's own
        tangent at c = 0 (:func:`~dea_twin.model.dynamics_kernels.stiffness_band`), so
        modes and linearize see the Hessian the stepper solves with."""
        if self.paper_laws:
            _, _, band = self.energy(a, e).evaluate(np.asarray(q, float))
            return band_to_dense(band)
        bT = np.zeros((self.n, BANDWIDTH + 1))
        V = kern.stiffness_band(np.ascontiguousarray(q, dtype=float),
                                np.ascontiguousarray(e, dtype=float),
                                np.ascontiguousarray(a, dtype=float), self._packed, bT)
        if not np.isfinite(V):
            raise SceneError('the stiffness is not finite at this state (a Gent segment at or '
                             'past locking)')
        return band_to_dense(np.ascontiguousarray(bT.T))

    def de_tension(self, q: np.ndarray) -> np.ndarray:
        """(N, 2) [N] the unactivated law's tension phi'(l) of DE_i1, DE_i2 at q (k_DE
        (l - l0) for the paper's springs): dV/da_i = -s sum of phi, the force's
        derivative in a_i -s sum_t phi'_t grad l_t (the stiffness drop)."""
        from .laws import gent_law, linear_law, neo_hookean_law, tension_only_law
        L = self.lengths(q)[:, 1:3]
        k, l0 = self.k0[:, 1:3], self.l0[:, 1:3]
        if self.law == 'gent':
            return gent_law(L, k, l0, self.scene.de_locking)[1]
        law = {'linear': linear_law, 'tension_only': tension_only_law,
               'neo_hookean': neo_hookean_law}[self.law]
        return law(L, k, l0)[1]

    def length_gradients(self, q: np.ndarray) -> np.ndarray:
        """(N, 5, n) grad l_j of every segment (S_i1, DE_i1, DE_i2, S_i2, B_i) [1, m/rad]."""
        G = np.zeros((self.N, 5, self.n))
        kern.length_gradients(np.ascontiguousarray(q, dtype=float), self._packed, G)
        return G

    def damping_matrix(self, q: np.ndarray) -> np.ndarray:
        """D(q) (n, n) [N s/m]: alpha M + sum_j c_j grad l_j grad l_j^T."""
        Gl = self.length_gradients(q)
        D = np.diag(self.alpha * self.mass)
        c = self.damping
        return D + np.einsum('it,itj,itk->jk', c, Gl, Gl)


def capacitance_rate(dsys: DynamicSystem, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) dC_i/dt [F/s] at q moving with q' = v."""
    out = np.empty(dsys.N)
    kern.capacitance_rate(np.ascontiguousarray(q, float), np.ascontiguousarray(v, float),
                          dsys.packed(), out)
    return out


def state_terms(dsys: DynamicSystem, q: np.ndarray, Q: np.ndarray, e: np.ndarray,
                u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(C, v_de, a, V + W) at a state: capacitances (N,) [F], DE voltages (N,) [V],
    activations (N,) and the potential [J]; u (N,) the electrode voltages [V]."""
    N = dsys.N
    C, vde, a = np.empty(N), np.empty(N), np.empty(N)
    V = kern.state_terms(np.ascontiguousarray(q, dtype=float),
                         np.ascontiguousarray(Q, dtype=float), np.ascontiguousarray(e, dtype=float),
                         np.ascontiguousarray(u, dtype=float), dsys.packed(), C, vde, a)
    return C, vde, a, float(V)


def outputs(dsys: DynamicSystem, q: np.ndarray, v: np.ndarray, Q: np.ndarray, e: np.ndarray,
            u: np.ndarray):
    """(C, dC/dt, v_de, a, V + W) at K states: (K, N) x 4 and (K,) (SI units); u the
    electrode voltages [V], (N,) held or (K, N) one row per state."""
    K, N = q.shape[0], dsys.N
    C, dC, vde, a = (np.empty((K, N)) for _ in range(4))
    pot = np.empty(K)
    if K:
        uk = np.ascontiguousarray(np.broadcast_to(np.asarray(u, float), (K, N)))
        kern.outputs(np.ascontiguousarray(q, float), np.ascontiguousarray(v, float),
                     np.ascontiguousarray(Q, float), np.ascontiguousarray(e, float),
                     uk, dsys.packed(), C, dC, vde, a, pot)
    return C, dC, vde, a, pot
