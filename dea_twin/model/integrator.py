"""The time steppers of a :class:`~dea_twin.model.dynamics.DynamicSystem`: ESDIRK, compiled.

The stepper side of the PyElastica split (the physics is in
:mod:`dea_twin.model.dynamics`). Two levels share one loop:

``inertial``
    M q'' + D(q) q' + F(q, e, a) = 0, tau e' = l(q) - l0 - e, R Q' = u - Q / C(q).
``quasi_static``
    M = D = 0: q is the minimum of V + W at the current e and a (an algebraic
    variable, index 1), while e and Q evolve.

**The schemes** (:data:`TABLEAUS`): ESDIRK tableaus, an explicit first stage and one
diagonal value gamma, stiffly accurate (the last stage is the step). The default
``esdirk5`` is the implicit part of Kennedy & Carpenter's ARK5(4)8L[2]SA (order 5,
embedded 4, L-stable, gamma = 41/200, seven implicit stages; measured: for a given
stroke error fewer Newton iterations than the others, docs/DYNAMICS.md); ``esdirk4``
and ``esdirk3`` are ARK4(3)6L[2]SA and ARK3(2)4L[2]SA; ``trbdf2`` is TR-BDF2 (Bank et
al. 1985; Hosea & Shampine 1996, as MATLAB's ode23tb; order 2 with its third-order
companion); ``trapezoidal`` the trapezoidal rule (fixed steps only). All implicit
stages have the same coefficient c = gamma h, so one kind of tangent, and one factor,
serves every stage. L-stable: a
stiff mode left unresolved by the step is damped, never amplified (the membranes'
1-8.5 kHz modes and k_B up to 1e8 N/m need no step of their own); stiffly accurate
(the quasi-static level is an index-1 DAE). The local error is the embedded estimate,
filtered by the stage tangent (Shampine's filter for stiff problems), measured in the
max norm on q weighted by :attr:`DynamicSystem.error_weights` (the spacers' G and
r theta at 1, the membrane's points at ``MEMBRANE_WEIGHT``), on the branch elongations
and on the charges: the step is accepted when that error is below ``rtol`` times the
stroke scale (and the charge scale) of the call. On the strokes alone (the first
version) the errors of theta and G_x, never checked, came back into the strokes: the
global error of a ringing response was tens of times rtol; now it is about rtol
(docs/DYNAMICS.md).

**One implicit stage.** With psi the known part of a stage (y = psi + c y'), the branch
elongations and the charges are *explicit* in q (e = (psi_e + b (l - l0)) / (1 + b),
b = c / tau; Q = (psi_Q + c u / R) / (1 + c / (R C(q)))), and v = (q - psi_q) / c. So
e and Q are integrated in the same stage as q (not lagged): the stage is one system
in q, M (v - psi_v) / c + D v + grad(V + W_stage) = 0, whose tangent
M / c^2 + D / c + K_stage is a symmetric band (the branch folded into each segment's
spring, :mod:`dea_twin.model.dynamics`), factorised by the compiled banded Cholesky
of :mod:`dea_twin.model.kernels`. The Newton iteration on it is simplified: the factor
is kept across iterations, all stages and following steps while the step is the same
and the iteration contracts by at least 2 per iteration, else re-evaluated at the
current iterate. The tangent drops two small non-symmetric terms (dD/dq q', and the
change of a with C(q) when R > 0); the iteration converges linearly, to ``newton_tol``.

**Output.** Inertial: the quintic Hermite interpolant of q, e and Q on each step
(values, first and second derivatives at both ends: q'' from the stage, e'' and Q''
from the branch and electrode laws; q' the derivative of q's), O(h^6), one order above
the highest scheme's, so output times neither limit the step nor the accuracy (a cubic
for e and Q, O(h^4), was the error of ESDIRK5's long steps on an RC charge); the energy
terms cubic Hermite with their powers. Quasi-static:
steps end on the output times. The energy terms (dissipated, work by the sources)
are the tableau's quadrature (weights b) of their powers at the stages (quasi-static
work: the trapezoidal rule in a along the stages).

**Pull-in** (MODEL.md 4 and 10): taxel i has pulled in at the first time its DE's
stiffness on the time scale of its relaxation is gone,
(1 - s a_i(t)) + g_i exp(-(t - t_i) / tau_i) <= 0, with t_i the time s a_i last rose
to 1 (g_i, tau_i the DE branch; without a branch this is s a_i >= 1). It is the
relaxation modulus of the standard linear solid: the instantaneous stiffness
(1 - s a + g) k_DE carries a voltage above the static pull-in, and the branch's
share decays with tau. The quasi-static level also stops where its tangent stops
being positive definite (the static branch is lost).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from . import kernels
from .dynamics import INERTIAL, QUASI_STATIC  # noqa: F401  (the level codes, re-exported)
from .dynamics import (DynamicSystem, DynState, _add_outer, _dC, _electrodes, _fold, _jit,
                       _seg_rates, _seg_scatter, _segments, _slots)

GAMMA = 2.0 - math.sqrt(2.0)
D_COEF = GAMMA / 2.0                 # the diagonal coefficient of both stages
W_COEF = math.sqrt(2.0) / 4.0        # BDF2 stage: y3 = y1 + w h (f1 + f2) + d h f3
E1 = (1.0 - 4.0 * W_COEF) / 3.0      # embedded third-order estimate (Hosea & Shampine)
E2 = 1.0 / 3.0
E3 = -2.0 * D_COEF / 3.0
SCHEMES = ('trbdf2', 'trapezoidal', 'esdirk4', 'esdirk3', 'esdirk5')


@dataclass(frozen=True)
class Tableau:
    """An ESDIRK Butcher tableau (explicit first stage, one diagonal value, stiffly
    accurate: b is the last row of A). A (S, S), c (S,), err (S,) = b - b_hat (zeros:
    no embedded estimate, fixed steps only), order (of b), expo: the step controller's
    exponent, 1 / (order of the estimate + 1)."""

    name: str
    A: np.ndarray
    c: np.ndarray
    err: np.ndarray
    order: int
    expo: float

    time_order: np.ndarray = None      # the stages sorted by abscissa (set from c)

    def __post_init__(self):
        object.__setattr__(self, 'time_order',
                           np.argsort(self.c, kind='stable').astype(np.int64))


def _tableaus() -> dict:
    d = GAMMA / 2.0
    w = W_COEF
    trbdf2 = Tableau('trbdf2', np.array([[0, 0, 0], [d, d, 0], [w, w, d]], float),
                     np.array([0.0, GAMMA, 1.0]), -np.array([E1, E2, E3]), 2, 1.0 / 3.0)
    trap = Tableau('trapezoidal', np.array([[0, 0], [0.5, 0.5]], float), np.array([0.0, 1.0]),
                   np.zeros(2), 2, 0.5)
    # ARK4(3)6L[2]SA, implicit part (Kennedy & Carpenter, Appl. Numer. Math. 44, 139-181,
    # 2003; coefficients as SUNDIALS' ARKODE_ARK436L2SA_DIRK_6_3_4): order 4, embedded 3,
    # L-stable, stiffly accurate, stage order 2, gamma = 1/4.
    F = float
    A = np.zeros((6, 6))
    A[1, :2] = [1 / 4, 1 / 4]
    A[2, :3] = [F(8611) / 62500, F(-1743) / 31250, 1 / 4]
    A[3, :4] = [F(5012029) / 34652500, F(-654441) / 2922500, F(174375) / 388108, 1 / 4]
    A[4, :5] = [F(15267082809) / 155376265600, F(-71443401) / 120774400,
                F(730878875) / 902184768, F(2285395) / 8070912, 1 / 4]
    A[5, :6] = [F(82889) / 524892, 0.0, F(15625) / 83664, F(69875) / 102672,
                F(-2260) / 8211, 1 / 4]
    bhat = np.array([F(4586570599) / 29645900160, 0.0, F(178811875) / 945068544,
                     F(814220225) / 1159782912, F(-3700637) / 11593932, F(61727) / 225920])
    esdirk4 = Tableau('esdirk4', A, np.array([0.0, 1 / 2, 83 / 250, 31 / 50, 17 / 20, 1.0]),
                      A[5] - bhat, 4, 1.0 / 4.0)
    # ARK3(2)4L[2]SA, implicit part (Kennedy & Carpenter 2003; SUNDIALS'
    # ARKODE_ARK324L2SA_DIRK_4_2_3): order 3, embedded 2, L-stable, stiffly accurate.
    g3 = 0.4358665215084589994160194511935568425293
    A3 = np.zeros((4, 4))
    A3[1, :2] = [g3, g3]
    A3[2, :3] = [0.2576482460664272457999960162840797092643,
                 -0.09351476757488624521601546747763655179361, g3]
    A3[3, :4] = [0.1876410243467238251612921441668043913795,
                 -0.5952974735769549480478230275858851737782,
                 0.9717899277217721234705114322255239398694, g3]
    bhat3 = np.array([0.2147402862233891404862383406484193714659,
                      -0.4851622638849390928209050808398155895845,
                      0.86872500252038755116621237682951240796,
                      0.4016969751411624011684543633618838101586])
    esdirk3 = Tableau('esdirk3', A3, np.array([0.0, 0.8717330430169179988320389023871136850586,
                                               0.6, 1.0]), A3[3] - bhat3, 3, 1.0 / 3.0)
    # ARK5(4)8L[2]SA, implicit part (Kennedy & Carpenter 2003; SUNDIALS'
    # ARKODE_ARK548L2SA_DIRK_8_4_5): order 5, embedded 4, L-stable, stiffly accurate.
    A5 = np.zeros((8, 8))
    g5 = 41 / 200
    A5[1, :2] = [g5, g5]
    A5[2, :3] = [41 / 400, F(-567603406766) / 11931857230679, g5]
    A5[3, :4] = [F(683785636431) / 9252920307686, 0.0, F(-110385047103) / 1367015193373, g5]
    A5[4, :5] = [F(3016520224154) / 10081342136671, 0.0, F(30586259806659) / 12414158314087,
                 F(-22760509404356) / 11113319521817, g5]
    A5[5, :6] = [F(218866479029) / 1489978393911, 0.0, F(638256894668) / 5436446318841,
                 F(-1179710474555) / 5321154724896, F(-60928119172) / 8023461067671, g5]
    A5[6, :7] = [F(1020004230633) / 5715676835656, 0.0, F(25762820946817) / 25263940353407,
                 F(-2161375909145) / 9755907335909, F(-211217309593) / 5846859502534,
                 F(-4269925059573) / 7827059040749, g5]
    A5[7, :8] = [F(-872700587467) / 9133579230613, 0.0, 0.0, F(22348218063261) / 9555858737531,
                 F(-1143369518992) / 8141816002931, F(-39379526789629) / 19018526304540,
                 F(32727382324388) / 42900044865799, g5]
    bhat5 = np.array([F(-975461918565) / 9796059967033, 0.0, 0.0,
                      F(78070527104295) / 32432590147079, F(-548382580838) / 3424219808633,
                      F(-33438840321285) / 15594753105479, F(3629800801594) / 4656183773603,
                      F(4035322873751) / 18575991585200])
    c5 = np.array([0.0, 41 / 100, F(2935347310677) / 11292855782101,
                   F(1426016391358) / 7196633302097, 92 / 100, 24 / 100, 3 / 5, 1.0])
    esdirk5 = Tableau('esdirk5', A5, c5, A5[7] - bhat5, 5, 1.0 / 5.0)
    return {t.name: t for t in (trbdf2, trap, esdirk4, esdirk3, esdirk5)}


TABLEAUS = _tableaus()
NEWTON_FLOOR = 1e-13   # smallest Newton tolerance, units of L_ref
NEWTON_SHARE = 0.1    # Newton tolerance of a stage, relative to rtol * stroke scale
STEP_HOLD = 1.5       # a proposed growth below this keeps the step (and its factor)
PI_I, PI_P = 1.0 / 3.0, 0.0    # exponents of the step-size controller (I: 1/3, 0)

# Return codes of the compiled loop.
OK, PULL_IN, STEP_FAILED, BRANCH_LOST, MAX_STEPS = 0, 1, 2, 3, 4
# stats slots
(S_STEPS, S_REJECTED, S_NEWTON, S_FAILED_STAGES, S_H, S_T_EVENT, S_TAXEL, S_OUTPUTS,
 S_FACTORISATIONS, S_T_START, S_T_END) = range(11)


@dataclass(frozen=True)
class IntegratorOptions:
    """What one integration is asked to do.

    rtol: relative error target of the strokes (and charges): the local error of a step
    on every coordinate that carries the motion (see the module docstring).
    stroke_scale: [m] the stroke size that rtol is relative to (the caller's response
    scale; see :func:`dea_twin.model.response.simulate`). first_step, max_step [s]: the
    first step (0: the system's last step, else 10 us) and the largest step (0: none).
    fixed_step: take steps of exactly first_step, no error control (for convergence
    studies). scheme: a name in :data:`TABLEAUS` ('esdirk5', the default; 'esdirk4',
    'esdirk3', 'trbdf2'; 'trapezoidal' with fixed_step only). newton_tol: of the stage
    solves, in units of L_ref (0: NEWTON_SHARE * rtol * stroke scale / L_ref, floored
    at NEWTON_FLOOR). max_steps: per call.
    """

    rtol: float = 1e-4
    stroke_scale: float = 1e-4
    first_step: float = 0.0
    max_step: float = 0.0
    fixed_step: bool = False
    newton_tol: float = 0.0
    max_newton: int = 12
    max_steps: int = 1_000_000
    scheme: str = 'esdirk5'     # or 'esdirk4', 'trbdf2', 'trapezoidal' (fixed steps only)

    def __post_init__(self):
        for name in ('rtol', 'stroke_scale'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f'{name}={v!r} must be a finite number > 0')
        if self.fixed_step and not self.first_step > 0:
            raise ValueError('fixed_step needs first_step > 0')
        if self.scheme not in SCHEMES:
            raise ValueError(f'scheme {self.scheme!r} must be one of {SCHEMES}')
        if self.scheme == 'trapezoidal' and not self.fixed_step:
            raise ValueError("scheme 'trapezoidal' has no error estimate: fixed_step only")


@dataclass
class RawTrajectory:
    """Outputs of :func:`integrate` at the output times that were reached (K <= T)."""

    t: np.ndarray        # (K,)
    q: np.ndarray        # (K, n)
    v: np.ndarray        # (K, n)
    e: np.ndarray        # (K, N, 4)
    Q: np.ndarray        # (K, N)
    dissipated: np.ndarray   # (K,)
    work: np.ndarray     # (K,)
    code: int            # OK, PULL_IN, STEP_FAILED, BRANCH_LOST, MAX_STEPS
    event_time: float    # time of the pull-in / failure [s] (nan: none)
    event_taxel: int     # taxel of a pull-in (0-based; -1: none)
    steps: int
    rejected: int
    newton_iterations: int
    wall_time: float
    factorisations: int = 0
    segment: 'Segment | None' = None     # the last step (integrate(..., overshoot=True))


@dataclass
class StepperMemory:
    """What the compiled loop keeps from one call of a chain to the next: flags (5,) =
    (c of the factor, Newton eta, factor valid, just rejected, rates valid), the factor
    (bT (n, 11), dinv (n,)) and the packed end of the last step (rates: its q'', e', e'',
    Q', Q'' are the next call's first rates)."""

    flags: np.ndarray
    bT: np.ndarray
    dinv: np.ndarray
    rates: np.ndarray | None = None

    @classmethod
    def new(cls, n: int, N: int) -> 'StepperMemory':
        return cls(np.array([-1.0, 1.0, 0.0, 0.0, 0.0]), np.zeros((n, 11)), np.ones(n))

    def follow(self, seg: 'Segment') -> None:
        """The next call starts at the end of ``seg`` with its rates."""
        self.rates = np.ascontiguousarray(seg.data[1])
        self.flags[4] = 1.0


@dataclass(frozen=True)
class Segment:
    """One accepted step [t0, t1] of the inertial level, both ends packed (q, q', q'', e,
    e', e'', Q, Q', Q''; :func:`_pack_end`), for states at times inside it
    (:func:`segment_state`)."""

    data: np.ndarray       # (2, 3 n + 15 N)
    t0: float
    t1: float


def segment_state(seg: Segment, t: float, n: int, N: int) -> tuple:
    """(q (n,), q' (n,), e (N, 4), Q (N,)) at t in [seg.t0, seg.t1], interpolated as the
    integrator's own output."""
    q, v, e, Q = np.empty(n), np.empty(n), np.empty((N, 4)), np.empty(N)
    _hermite(seg.data, seg.t0, seg.t1, float(t), n, N, q, v, e, Q)
    return q, v, e, Q


def integrate(dsys: DynamicSystem, y0: DynState, t_out: np.ndarray, u: np.ndarray,
              level: int, options: IntegratorOptions,
              charge_tol: np.ndarray | None = None,
              overshoot: bool = False,
              memory: 'StepperMemory | None' = None) -> tuple[RawTrajectory, DynState]:
    """Integrate from y0 to the output times t_out (T,) [s, absolute, increasing, > y0.t]
    with the electrode voltages u (N,) [V] held; returns the outputs and the final state
    (at t_out[-1], or at the last good step before a pull-in / failure). charge_tol (N,)
    [C]: the charge error target (default rtol C(q0) max(|u|, |v_de|, 1 V); a caller
    that steps one command many times passes it once computed). overshoot (inertial
    only): the steps are not cut at t_out[-1]; the last one ends at or past it, the
    final state is that step's end (its time final.t >= t_out[-1]) and raw.segment
    holds the step (:class:`Segment`) for :func:`segment_state`. memory: the
    :class:`StepperMemory` of the previous call of a chain (updated in place; with the
    previous call's segment it continues that call's steps exactly)."""
    t_out = np.ascontiguousarray(t_out, dtype=float)
    if t_out[0] <= y0.t:          # an output at the start: the initial state itself
        rest, final = (integrate(dsys, y0, t_out[1:], u, level, options) if len(t_out) > 1
                       else (None, y0))
        first = RawTrajectory(t=t_out[:1].copy(), q=y0.q[None].copy(), v=y0.v[None].copy(),
                              e=np.asarray(y0.e, float).reshape(1, dsys.N, 4).copy(),
                              Q=y0.Q[None].copy(), dissipated=np.array([y0.dissipated]),
                              work=np.array([y0.work]), code=OK, event_time=float('nan'),
                              event_taxel=-1, steps=0, rejected=0, newton_iterations=0,
                              wall_time=0.0)
        if rest is None:
            return first, final
        joined = RawTrajectory(
            t=np.concatenate([first.t, rest.t]), q=np.vstack([first.q, rest.q]),
            v=np.vstack([first.v, rest.v]), e=np.concatenate([first.e, rest.e]),
            Q=np.vstack([first.Q, rest.Q]),
            dissipated=np.concatenate([first.dissipated, rest.dissipated]),
            work=np.concatenate([first.work, rest.work]), code=rest.code,
            event_time=rest.event_time, event_taxel=rest.event_taxel, steps=rest.steps,
            rejected=rest.rejected, newton_iterations=rest.newton_iterations,
            wall_time=rest.wall_time, factorisations=rest.factorisations)
        return joined, final
    P = dsys.packed()
    T = t_out.shape[0]
    N, n = dsys.N, dsys.n
    q = np.array(y0.q, dtype=float)
    v = np.array(y0.v, dtype=float)
    e = np.array(y0.e, dtype=float).reshape(N, 4)
    Q = np.array(y0.Q, dtype=float)
    s = dsys.scene
    o = options
    tol_s = o.rtol * o.stroke_scale
    if charge_tol is None:
        C0 = dsys.capacitance(q)
        tol_Q = o.rtol * C0 * max(float(np.max(np.abs(u), initial=0.0)),
                                  float(np.max(np.abs(Q / C0), initial=0.0)), 1.0)
    else:
        tol_Q = charge_tol
    # (floored above rounding: q / L_ref is O(1), so a correction below ~1e-13 is noise)
    newton_tol = o.newton_tol or max(NEWTON_SHARE * tol_s / dsys.scaling.length, NEWTON_FLOOR)
    h0 = o.first_step or y0.h or 1e-5
    crossed = (np.full(N, np.nan) if y0.crossed is None else np.array(y0.crossed, float))
    energy = np.array([y0.dissipated, y0.work])
    out_q = np.empty((T, n))
    out_v = np.empty((T, n))
    out_e = np.empty((T, N, 4))
    out_Q = np.empty((T, N))
    out_E = np.empty((T, 2))
    stats = np.zeros(11)
    tab = TABLEAUS[o.scheme]
    overshoot = bool(overshoot) and level == INERTIAL and not o.fixed_step
    seg = np.zeros((2, 3 * n + 15 * N)) if overshoot else np.zeros((2, 1))
    if memory is None or memory.bT.shape[0] != n:
        memory = StepperMemory.new(n, N)
    rates0 = memory.rates if memory.rates is not None else np.zeros(1)
    if memory.rates is None:
        memory.flags[4] = 0.0
    t0 = time.perf_counter()
    code = _integrate(q, v, e, Q, float(y0.t), t_out, np.ascontiguousarray(u, dtype=float),
                      level, P, o.rtol, tol_s, np.ascontiguousarray(tol_Q), h0,
                      o.max_step, o.fixed_step, newton_tol, o.max_newton, o.max_steps,
                      np.ascontiguousarray(s.de_relaxation_strength, dtype=float),
                      np.ascontiguousarray(s.de_relaxation_time, dtype=float), crossed, energy,
                      out_q, out_v, out_e, out_Q, out_E, stats, tab.A, tab.err, tab.c,
                      tab.time_order, tab.expo, overshoot, seg, memory.flags, memory.bT,
                      memory.dinv, rates0, dsys.error_weights)
    wall = time.perf_counter() - t0
    K = int(stats[S_OUTPUTS])
    h_next = float(stats[S_H]) if not o.fixed_step and stats[S_H] > 0 else y0.h
    raw = RawTrajectory(t=t_out[:K].copy(), q=out_q[:K], v=out_v[:K], e=out_e[:K],
                        Q=out_Q[:K], dissipated=out_E[:K, 0], work=out_E[:K, 1], code=int(code),
                        event_time=float(stats[S_T_EVENT]) if code != OK else float('nan'),
                        event_taxel=int(stats[S_TAXEL]) if code == PULL_IN else -1,
                        steps=int(stats[S_STEPS]), rejected=int(stats[S_REJECTED]),
                        newton_iterations=int(stats[S_NEWTON]), wall_time=wall,
                        factorisations=int(stats[S_FACTORISATIONS]))
    if overshoot and K == T:
        raw.segment = Segment(seg, float(stats[S_T_START]), float(stats[S_T_END]))
    if code == OK:
        t_fin = float(stats[S_T_END]) if overshoot else float(t_out[-1])
        final = DynState(t=t_fin, q=q, v=v, e=e, Q=Q, dissipated=float(energy[0]),
                         work=float(energy[1]), crossed=crossed, h=h_next)
    elif K:
        final = DynState(t=float(raw.t[-1]), q=raw.q[-1].copy(), v=raw.v[-1].copy(),
                         e=raw.e[-1].copy(), Q=raw.Q[-1].copy(),
                         dissipated=float(raw.dissipated[-1]), work=float(raw.work[-1]),
                         crossed=crossed, h=h_next)
    else:
        final = y0
    return raw, final


def step(dsys: DynamicSystem, y: DynState, t: float, dt: float, u: np.ndarray, level: int,
         options: IntegratorOptions) -> tuple[DynState, float]:
    """One step of the stepper protocol: from y at time t to t + dt (one or more internal
    steps), u (N,) held; returns the new state and the error estimate of the call (the
    largest accepted normalised local error is not kept: the estimate returned is rtol
    times the stroke scale, met by every internal step), or raises on failure."""
    if y.t != t:
        y = DynState(t=t, q=y.q, v=y.v, e=y.e, Q=y.Q, dissipated=y.dissipated, work=y.work,
                     crossed=y.crossed, h=y.h)
    raw, final = integrate(dsys, y, np.array([t + dt]), u, level, options)
    if raw.code != OK:
        from .errors import DeaTwinError
        raise DeaTwinError(f'time step from t = {t!r} s failed (code {raw.code}) at '
                           f'{raw.event_time!r} s')
    return final, options.rtol * options.stroke_scale


# -- the compiled stepper ----------------------------------------------------------------
@_jit
def _rates(q, v, e, Q, u, level, P, fv, fe, fQ, L, UX, UY, UT, C, vde, a, kw, l0w, et, g, bT,
           W, sc):
    """The rates at a state: q'' into fv (inertial), e' into fe, Q' into fQ. W (N, 5), sc:
    scratch (the caller allocates, :func:`kernels.local_scratch`)."""
    k0, l0, r, Hb, kF, HF, gg, clamp, has_frame, has_gravity = P[:10]
    mass, cd, alpha, tau, R = P[10], P[11], P[12], P[14], P[15]
    N = r.shape[0]
    n = q.shape[0]
    _segments(q, P, L, UX, UY, UT, sc)
    _electrodes(L, u, Q, 0.0, P, C, et[:, 0], vde)      # et[:, 0]: the charge (unchanged)
    _fold(L, vde, e, 0.0, P, kw, l0w, et, a)
    kernels._evaluate(q, kw, l0w, r, Hb, kF, HF, gg, clamp, has_frame, has_gravity, 1, g, bT,
                      sc)
    if level == 0:
        for j in range(n):
            g[j] += alpha * mass[j] * v[j]
        _seg_rates(v, UX, UY, UT, W)
        for i in range(N):
            for t in range(5):
                W[i, t] *= cd[i, t]
        _seg_scatter(W, UX, UY, UT, g)
        for j in range(n):
            fv[j] = -g[j] / mass[j]
    for i in range(N):
        for t in range(4):
            fe[i, t] = (L[i, t] - l0[i, t] - e[i, t]) / tau[i, t]
        fQ[i] = (u[i] - Q[i] / C[i]) / R[i] if R[i] > 0.0 else 0.0


@kernels.jit_borrowed
def _stage(q, psq, psv, pse, psQ, c, u, level, P, newton_tol, max_newton,
           v, e, Q, C, vde, a, L, UX, UY, UT, g, bT, Hz, dinv, z, kw, l0w, factor, eta,
           cols, vals, W, sc):
    """Solve one implicit stage y = psi + c y' for q (in place, from its guess); fills v,
    e, Q, C, vde, a and the segment geometry. Returns (code, iterations, factorisations):
    0 converged, 1 not converged, 2 tangent not positive definite, 3 not finite. cols
    (5,) int, vals (5,), W (N, 5), sc (:func:`kernels.local_scratch`): scratch.

    Simplified Newton: the factor of the stage tangent in (bT, dinv) is reused while
    factor[0] says it is valid for this c (every implicit stage of a step has the same
    c) and the iteration contracts by at least 2 per step; otherwise the tangent is evaluated
    and factorised again at the current iterate (factor[0] set)."""
    k0, l0, r, Hb, kF, HF, gg, clamp, has_frame, has_gravity = P[:10]
    mass, cd, alpha = P[10], P[11], P[12]
    s, e_ref = P[19], P[20]
    N = r.shape[0]
    n = q.shape[0]
    U = 10
    ie = 1.0 / e_ref
    ic = 1.0 / c
    dz_prev = np.inf
    fresh = 0
    code = 1
    its = max_newton
    for it in range(max_newton):
        new = factor[0] == 0
        _segments(q, P, L, UX, UY, UT, sc)
        _electrodes(L, u, psQ, c, P, C, Q, vde)
        _fold(L, vde, pse, c, P, kw, l0w, e, a)
        V = kernels._evaluate(q, kw, l0w, r, Hb, kF, HF, gg, clamp, has_frame, has_gravity,
                              2 if new else 1, g, bT, sc)
        if not np.isfinite(V):
            code, its = 3, it
            break
        if level == 0:
            for j in range(n):
                vq = (q[j] - psq[j]) * ic
                v[j] = vq
                g[j] += mass[j] * ((vq - psv[j]) * ic + alpha * vq)
                if new:
                    bT[j, U] += mass[j] * (ic * ic + alpha * ic)
            _seg_rates(v, UX, UY, UT, W)
            for i in range(N):
                for t in range(5):
                    W[i, t] *= cd[i, t]
            _seg_scatter(W, UX, UY, UT, g)
            if new:
                for i in range(N):
                    for t in range(5):
                        if cd[i, t] > 0.0:
                            m = _slots(i, t, N, UX, UY, UT, cols, vals)
                            _add_outer(bT, cols, vals, m, cd[i, t] * ic)
        for j in range(n):
            z[j] = -g[j] * s[j] * ie
        if new:
            fresh += 1
            if not kernels._cholesky(bT, bT, Hz, dinv, s, e_ref, z, sc):
                factor[0] = 0
                code, its = 2, it + 1
                break
            kernels._back_solve(bT, dinv, z)
            factor[0] = 1
        else:
            kernels._cho_solve(bT, dinv, z)
        dz = 0.0
        for j in range(n):
            dz = max(dz, abs(z[j]))
            q[j] += s[j] * z[j]
        if not np.isfinite(dz):
            factor[0] = 0
            code, its = 3, it + 1
            break
        done = dz <= newton_tol
        if not done and it == 0:
            # Hairer & Wanner's stopping rule with the contraction of the last stage: the
            # error left after this correction is about eta * dz.
            done = max(eta[0], 1e-4) ** 0.8 * dz <= newton_tol
        if not done and it > 0:
            rate = dz / dz_prev
            if rate >= 1.0 and new:
                code, its = 1, it + 1
                break
            if rate > 0.5 and not new:
                factor[0] = 0                    # contracts too slowly: a new tangent
            if rate < 1.0:
                eta[0] = rate / (1.0 - rate)
            done = rate < 1.0 and rate / (1.0 - rate) * dz <= newton_tol
        dz_prev = dz
        if done:
            # The stage's other variables at the final q (explicit in q).
            _segments(q, P, L, UX, UY, UT, sc)
            _electrodes(L, u, psQ, c, P, C, Q, vde)
            _fold(L, vde, pse, c, P, kw, l0w, e, a)
            if level == 0:
                for j in range(n):
                    v[j] = (q[j] - psq[j]) * ic
            code, its = 0, it + 1
            break
    return code, its, fresh


@kernels.jit_inline
def _powers(v, e, L, UX, UY, UT, a, level, P, dVda, W):
    """Dissipated power [W] at a stage, and dV/da_i (N,) [J] into dVda. W (N, 5): scratch."""
    k0, l0, mass, cd, alpha, gk, tau, drop = P[0], P[1], P[10], P[11], P[12], P[13], P[14], P[17]
    N = L.shape[0]
    p = 0.0
    if level == 0:
        for j in range(v.shape[0]):
            p += alpha * mass[j] * v[j] * v[j]
        _seg_rates(v, UX, UY, UT, W)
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


@kernels.jit_inline
def _work_power(v, Q, fQ, L, UX, UY, UT, C, level, P, dVda, W):
    """The power the sources do through the activation, sum_i dV/da_i da_i/dt [W], at a
    stage (geometry L, UX, UY, UT and C current): a = (Q / (C V_full))^2 where R_i > 0
    (an ideal source holds a: 0). W (N, 5): scratch."""
    R, Vf = P[15], P[16]
    N = L.shape[0]
    p = 0.0
    W[:, :] = 0.0
    if level == 0:
        _seg_rates(v, UX, UY, UT, W)
    for i in range(N):
        if R[i] > 0.0:
            Cr = 0.0
            if level == 0:
                dl = 0.5 * (W[i, 1] + W[i, 2])
                Cr = _dC(L, P, C, i) * dl
            vd = Q[i] / C[i]
            rate = 2.0 * vd / (Vf * Vf) * (fQ[i] / C[i] - Q[i] * Cr / (C[i] * C[i]))
            p += dVda[i] * rate
    return p


@kernels.jit_inline
def _filter_rhs(eq, ev, ee, eQ, c, level, q, Q, C, vde, L, UX, UY, UT, P, rhs, W):
    """The right-hand side of Shampine's filter (I - c J) x = est, condensed on x_q. W (N, 5):
    scratch."""
    l0, mass, cd, alpha, gk, tau, R, Vf, drop, k0 = (P[1], P[10], P[11], P[12], P[13], P[14],
                                                     P[15], P[16], P[17], P[0])
    N = L.shape[0]
    n = q.shape[0]
    W[:, :] = 0.0
    for j in range(n):
        rhs[j] = 0.0
    if level == 0:
        ic = 1.0 / c
        for j in range(n):
            rhs[j] = mass[j] * (ev[j] * ic + eq[j] * ic * ic + alpha * eq[j] * ic)
        _seg_rates(eq, UX, UY, UT, W)
        for i in range(N):
            for t in range(5):
                W[i, t] *= cd[i, t] * ic
    for i in range(N):
        for t in range(4):
            coef = 0.0
            if gk[i, t] != 0.0:
                coef += gk[i, t] / (1.0 + c / tau[i, t]) * ee[i, t]
            if (t == 1 or t == 2) and R[i] > 0.0:
                x = L[i, t] - l0[i, t]
                coef += (drop * k0[i, t] * x * 2.0 * vde[i] / (Vf * Vf * C[i])
                         * eQ[i] / (1.0 + c / (R[i] * C[i])))
            W[i, t] += coef
    _seg_scatter(W, UX, UY, UT, rhs)


@kernels.jit_inline
def _pack_end(out, q, v, a, e, fe, se, Q, fQ, sQ):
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


@kernels.jit_inline
def _second_rates(v, fe, Q, fQ, L, UX, UY, UT, C, P, W, se, sQ):
    """The second time derivatives of e and Q at a state (its geometry L, UX, UY, UT, C
    current; inertial: v = q'), for the quintic dense output: tau e'' = l' - e', and
    R Q'' = -(Q' / C - Q C' / C^2) (C' = dC/dlbar lbar'); sQ = 0 where R = 0 (there
    Q = C u is taken from q). W (N, 5): scratch."""
    tau, R = P[14], P[15]
    N = L.shape[0]
    _seg_rates(v, UX, UY, UT, W)
    for i in range(N):
        for k in range(4):
            se[i, k] = (W[i, k] - fe[i, k]) / tau[i, k]
        if R[i] > 0.0:
            Cr = _dC(L, P, C, i) * 0.5 * (W[i, 1] + W[i, 2])
            sQ[i] = -(fQ[i] / C[i] - Q[i] * Cr / (C[i] * C[i])) / R[i]
        else:
            sQ[i] = 0.0


@kernels.jit_inline
def _cubic_weights(th):
    """Cubic Hermite weights at th in [0, 1]: (h00, h10, h01, h11) on y0, h y0', y1, h y1'."""
    return ((1.0 + 2.0 * th) * (1.0 - th) * (1.0 - th), th * (1.0 - th) * (1.0 - th),
            th * th * (3.0 - 2.0 * th), th * th * (th - 1.0))


@kernels.jit_inline
def _hermite_weights(th, hh):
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


@_jit
def _hermite(seg, t0, t1, t, n, N, q, v, e, Q):
    """The state at t in [t0, t1] on a step packed by :func:`_pack_end` (seg (2, 3 n + 15 N)):
    the integrator's own output (:func:`_hermite_at`)."""
    hh = t1 - t0
    _hermite_at(seg, (t - t0) / hh, hh, n, N, q, v, e, Q)


@kernels.jit_inline
def _hermite_at(seg, th, hh, n, N, q, v, e, Q):
    """The state at th = (t - t0) / hh in [0, 1] of a step of length hh packed by
    :func:`_pack_end` (seg (2, 3 n + 15 N)): q, e and Q quintic Hermite, q' the derivative
    of q's."""
    H0, H1, H2, H3, H4, H5, D0, D1, D2, D4, D5 = _hermite_weights(th, hh)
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


@kernels.jit_inline
def _add_stage_rates(row, count, hh, with_q, Yv, Fv, Fe, FQ, aq, av, ae, aQ):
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


@kernels.jit_inline
def _stiffness_left(sa, g, tau, crossed, t):
    """1 - s a + g exp(-(t - t_cross) / tau) (the pull-in rule; 1 - s a + g when not
    crossed yet at this value)."""
    if np.isnan(crossed):
        return 1.0 - sa + g
    return 1.0 - sa + g * np.exp(-(t - crossed) / tau)


@_jit
def _integrate(q, v, e, Q, t, t_out, u, level, P, rtol, tol_s, tol_Q, h, h_max, fixed,
               newton_tol, max_newton, max_steps, gde, taude, crossed, energy,
               out_q, out_v, out_e, out_Q, out_E, stats, TA, TE, TC, TORDER, expo,
               overshoot, seg, mem, bT, dinv, rates0, werr):
    """The compiled integration: allocates the work arrays of :func:`_march` (one call
    per integration), then runs it; arguments as :func:`_march`."""
    N = P[2].shape[0]
    n = q.shape[0]
    S = TC.shape[0]
    L = np.empty((N, 5))
    UX = np.empty((N, 5))
    UY = np.empty((N, 5))
    UT = np.empty((N, 5))
    C = np.empty(N)
    vde = np.empty(N)
    kw = np.empty((N, 5))
    l0w = np.empty((N, 5))
    et = np.empty((N, 5))
    g = np.empty(n)
    Hz = np.empty((n, 11))
    z = np.empty(n)
    rhs = np.empty(n)
    # stage values (stage 0: the state at the start of the step) and their rates
    Yq = np.zeros((S, n))
    Yv = np.zeros((S, n))         # the rate of q (inertial: q')
    Fv = np.zeros((S, n))         # q'' (inertial)
    Ye = np.zeros((S, N, 4))
    Fe = np.zeros((S, N, 4))
    YQ = np.zeros((S, N))
    FQ = np.zeros((S, N))
    Ya = np.zeros((S, N))
    DV = np.zeros((S, N))         # dV/da_i at each stage
    Pw = np.zeros(S)              # dissipated power at each stage
    Wp = np.zeros(S)              # the sources' power through the activation at each stage
    psq = np.empty(n)
    psv = np.zeros(n)
    pse = np.empty((N, 4))
    psQ = np.empty(N)
    eq = np.zeros(n)
    ev = np.zeros(n)
    ee = np.empty((N, 4))
    eQ = np.empty(N)
    left_prev = np.empty(N)
    sa_prev = np.empty(N)
    qrate = np.zeros(n)           # quasi-static: the rate of q over the last step
    Wq = np.empty((N, 5))
    Ws = np.empty((N, 5))         # scratch of the stage functions
    cols = np.empty(5, np.int64)
    vals = np.empty(5)
    sc = kernels.local_scratch()
    Se = np.zeros((2, N, 4))      # e'' at the start (0) and the end (1) of the step (inertial)
    SQ = np.zeros((2, N))         # Q'' likewise
    ends = np.empty((2, 3 * n + 15 * N))  # the step's ends, packed (_pack_end), for outputs
    factor = np.zeros(1, np.int64)  # 1: (bT, dinv) hold the factor of the tangent at c
    eta = np.ones(1)              # the Newton contraction eta = rate / (1 - rate)
    work = (L, UX, UY, UT, C, vde, kw, l0w, et, g, Hz, z, rhs, Yq, Yv, Fv, Ye, Fe, YQ, FQ, Ya,
            DV, Pw, Wp, psq, psv, pse, psQ, eq, ev, ee, eQ, left_prev, sa_prev, qrate, Wq, Ws,
            cols, vals, sc, Se, SQ, ends, factor, eta)
    return _march(q, v, e, Q, t, t_out, u, level, P, rtol, tol_s, tol_Q, h, h_max, fixed,
                  newton_tol, max_newton, max_steps, gde, taude, crossed, energy, out_q, out_v,
                  out_e, out_Q, out_E, stats, TA, TE, TC, TORDER, expo, overshoot, seg, mem,
                  bT, dinv, rates0, werr, work)


MIN_STEP_RELATIVE = 1e-14     # the smallest step, relative to the time (see _march)


@kernels.jit_borrowed
def _march(q, v, e, Q, t, t_out, u, level, P, rtol, tol_s, tol_Q, h, h_max, fixed,
           newton_tol, max_newton, max_steps, gde, taude, crossed, energy,
           out_q, out_v, out_e, out_Q, out_E, stats, TA, TE, TC, TORDER, expo,
           overshoot, seg, mem, bT, dinv, rates0, werr, work):
    """The compiled loop of an ESDIRK tableau (TA (S, S) lower triangular, first row 0,
    one diagonal value; stiffly accurate: the solution is the last stage): TE (S,) the
    error weights (b - b_hat), TC (S,) the abscissae, TORDER (S,) the stages in time
    order, expo the step controller's exponent (1 / (embedded order + 1)); work: the work
    arrays of :func:`_integrate`. Allocates nothing (compiled without reference counts,
    :data:`kernels.BORROWED_OPTIONS`)."""
    r, gk, tau, R, drop, s, e_ref = P[2], P[13], P[14], P[15], P[17], P[19], P[20]
    N = r.shape[0]
    n = q.shape[0]
    T = t_out.shape[0]
    S = TC.shape[0]
    t_end = t_out[T - 1]
    gam = TA[S - 1, S - 1]
    (L, UX, UY, UT, C, vde, kw, l0w, et, g, Hz, z, rhs, Yq, Yv, Fv, Ye, Fe, YQ, FQ, Ya, DV, Pw,
     Wp, psq, psv, pse, psQ, eq, ev, ee, eQ, left_prev, sa_prev, qrate, Wq, Ws, cols, vals, sc,
     Se, SQ, ends, factor, eta) = work

    for j in range(n):
        Yq[0, j] = q[j]
        Yv[0, j] = v[j]
    for i in range(N):
        for k in range(4):
            Ye[0, i, k] = e[i, k]
        YQ[0, i] = Q[i]
    _rates(q, v, e, Q, u, level, P, Fv[0], Fe[0], FQ[0], L, UX, UY, UT, C, vde, Ya[0], kw,
           l0w, et, g, bT, Ws, sc)
    Pw[0] = _powers(v, e, L, UX, UY, UT, Ya[0], level, P, DV[0], Ws)
    if mem[4] > 0.0:
        # the rates of the state as the last step of the previous call left them (first
        # same as last): a chain of calls takes the steps one call would
        o = 3 * n
        for j in range(n):
            Fv[0, j] = rates0[2 * n + j]
        for i in range(N):
            for k in range(4):
                Fe[0, i, k] = rates0[o + 4 * N + 4 * i + k]
                Se[0, i, k] = rates0[o + 8 * N + 4 * i + k]
            FQ[0, i] = rates0[o + 13 * N + i]
            SQ[0, i] = rates0[o + 14 * N + i]
    elif level == 0:
        _second_rates(v, Fe[0], Q, FQ[0], L, UX, UY, UT, C, P, Wq, Se[0], SQ[0])
    Wp[0] = _work_power(v, Q, FQ[0], L, UX, UY, UT, C, level, P, DV[0], Ws)
    for i in range(N):
        sa_prev[i] = drop * Ya[0, i]
        left_prev[i] = _stiffness_left(sa_prev[i], gde[i], taude[i], crossed[i], t)
    if level == 1:
        for j in range(n):
            qrate[j] = v[j]
    k_out = 0
    steps = 0
    rejected = 0
    newton = 0
    failed = 0
    # The smallest step: 1e-14 of the current time (below ~50 roundings of t, t + h
    # is t), floored at 1e-17 s near t = 0. Relative to t, not to t_end: one output
    # time far away (simulate([1e15])) made it 10 s and failed the first stiff step.
    if h_max <= 0.0:
        h_max = np.inf
    code = 0
    # the stepper's memory from call to call (mem: c of the factor in (bT, dinv), eta,
    # factor valid, just rejected, rates0 valid)
    factor[0] = 1 if mem[2] > 0.0 else 0
    eta[0] = mem[1]
    c_factor = mem[0]
    factorisations = 0
    err = 0.0
    just_rejected = mem[3] > 0.0
    while k_out < T:
        if steps + rejected >= max_steps:
            code = 4
            break
        # overshoot (inertial): the steps are the error control's own, the last one ends
        # at or past t_end (the outputs are interpolated; seg keeps that step's ends)
        hh = min(h, h_max) if overshoot else min(h, h_max, t_end - t)
        if level == 1:
            hh = min(hh, t_out[k_out] - t)
        # A sliver left before the end (or, quasi-static, an output) is taken with this
        # step: a step of a rounding error's length would be ill-conditioned (M / c^2).
        if not overshoot and t + hh > t_end - 1e-3 * hh:
            hh = t_end - t
        if level == 1 and t + hh > t_out[k_out] - 1e-3 * hh:
            hh = t_out[k_out] - t
        c = gam * hh
        ic = 1.0 / c
        if c != c_factor:
            factor[0] = 0
            eta[0] = 1.0
            c_factor = c
        st = 0
        for si in range(1, S):
            # psi = y + h sum_{j < si} A[si, j] F_j
            for j in range(n):
                psq[j] = q[j]
                psv[j] = v[j]
            for i in range(N):
                for k in range(4):
                    pse[i, k] = e[i, k]
                psQ[i] = Q[i]
            _add_stage_rates(TA[si], si, hh, True, Yv, Fv, Fe, FQ, psq, psv, pse, psQ)
            # The guess: a Taylor expansion from the computed stage nearest in time (q, q',
            # q'' there, and q''' from the next nearest), O(h^4).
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
                    Yq[si, j] = q[j] + TC[si] * hh * qrate[j]
            st, its, nf = _stage(Yq[si], psq, psv, pse, psQ, c, u, level, P, newton_tol,
                                 max_newton, Yv[si], Ye[si], YQ[si], C, vde, Ya[si], L, UX,
                                 UY, UT, g, bT, Hz, dinv, z, kw, l0w, factor, eta, cols,
                                 vals, Ws, sc)
            newton += its
            factorisations += nf
            if st != 0:
                break
            for j in range(n):
                Fv[si, j] = (Yv[si, j] - psv[j]) * ic
            for i in range(N):
                for k in range(4):
                    Fe[si, i, k] = (Ye[si, i, k] - pse[i, k]) * ic
                FQ[si, i] = (YQ[si, i] - psQ[i]) * ic if R[i] > 0.0 else 0.0
            Pw[si] = _powers(Yv[si], Ye[si], L, UX, UY, UT, Ya[si], level, P, DV[si], Ws)
            Wp[si] = _work_power(Yv[si], YQ[si], FQ[si], L, UX, UY, UT, C, level, P, DV[si],
                                 Ws)
        if st != 0:
            failed += 1
            factor[0] = 0
            h = 0.25 * hh
            if h < MIN_STEP_RELATIVE * max(abs(t), 1e-3):
                code = 3 if (st == 2 and level == 1) else 2
                stats[S_T_EVENT] = t
                break
            continue
        sl = S - 1                  # stiffly accurate: the last stage is the solution
        # -- the local error, filtered by the stage tangent, on the strokes and charges
        # (the geometry L, UX, UY, UT, C, vde of the last stage solve is current)
        if not fixed:
            err = 0.0
            for j in range(n):
                eq[j] = 0.0
                ev[j] = 0.0
            for i in range(N):
                for k in range(4):
                    ee[i, k] = 0.0
                eQ[i] = 0.0
            _add_stage_rates(TE, S, hh, level == 0, Yv, Fv, Fe, FQ, eq, ev, ee, eQ)
            _filter_rhs(eq, ev, ee, eQ, c, level, Yq[sl], YQ[sl], C, vde, L, UX, UY, UT, P,
                        rhs, Ws)
            for j in range(n):
                z[j] = rhs[j] * s[j] / e_ref
            kernels._cho_solve(bT, dinv, z)
            for j in range(n):
                rhs[j] = s[j] * z[j]
            _seg_rates(rhs, UX, UY, UT, Wq)
            for j in range(n):
                err = max(err, abs(rhs[j]) * werr[j] / tol_s)
            for i in range(N):
                for k in range(4):
                    if gk[i, k] != 0.0:
                        # e = (psi_e + b (l - l0)) / (1 + b): the filtered error of e
                        b = c / tau[i, k]
                        err = max(err, abs((ee[i, k] + b * Wq[i, k]) / (1.0 + b)) / tol_s)
                if R[i] > 0.0:
                    dl = 0.5 * (Wq[i, 1] + Wq[i, 2])
                    xQ = ((eQ[i] + c * YQ[sl, i] / (R[i] * C[i] * C[i]) * _dC(L, P, C, i) * dl)
                          / (1.0 + c / (R[i] * C[i])))
                    err = max(err, abs(xQ) / tol_Q[i])
            if not np.isfinite(err):
                err = 1e10
            if err > 1.0:
                rejected += 1
                just_rejected = True
                h = hh * max(0.2, 0.9 * err ** (-expo))
                if h < MIN_STEP_RELATIVE * max(abs(t), 1e-3):
                    code = 2
                    stats[S_T_EVENT] = t
                    break
                continue
        # -- accepted: the energy terms (the quadrature of the tableau, b = the last row
        # of A, on the dissipated power and the sources' power), then the pull-in rule
        dE = 0.0
        dW = 0.0
        for sj in range(S):
            dE += hh * TA[sl, sj] * Pw[sj]
            dW += hh * TA[sl, sj] * Wp[sj]
        if level == 1:
            # quasi-static: no rate of q at the stages, so the work is the trapezoidal
            # rule in a along the stages in time order
            dW = 0.0
            for m in range(1, S):
                s0, s1 = TORDER[m - 1], TORDER[m]
                for i in range(N):
                    dW += 0.5 * (DV[s0, i] + DV[s1, i]) * (Ya[s1, i] - Ya[s0, i])
        t_new = t + hh
        event = -1
        t_event = t_new
        for i in range(N):
            tp = t
            sp = sa_prev[i]
            lp = left_prev[i]
            for m in range(1, S):
                sj = TORDER[m]
                ts = t + TC[sj] * hh
                sa = drop * Ya[sj, i]
                if np.isnan(crossed[i]) and sa >= 1.0:
                    crossed[i] = tp + (1.0 - sp) / (sa - sp) * (ts - tp) if sa != sp else ts
                elif not np.isnan(crossed[i]) and sa < 1.0:
                    crossed[i] = np.nan
                lf = _stiffness_left(sa, gde[i], taude[i], crossed[i], ts)
                if lf <= 0.0:
                    te = tp + lp / (lp - lf) * (ts - tp) if lp > lf else ts
                    if te < t_event:
                        t_event = te
                        event = i
                    break
                tp, sp, lp = ts, sa, lf
            sa_prev[i] = drop * Ya[sl, i]
            left_prev[i] = _stiffness_left(sa_prev[i], gde[i], taude[i], crossed[i], t_new)
        if level == 0:
            _second_rates(Yv[sl], Fe[sl], YQ[sl], FQ[sl], L, UX, UY, UT, C, P, Wq, Se[1],
                          SQ[1])
        # -- outputs in (t, t_new]
        t_lim = t_event if event >= 0 else t_new
        packed = False
        while k_out < T and t_out[k_out] <= t_lim + 1e-12 * hh:
            th = (t_out[k_out] - t) / hh
            if th > 1.0:
                th = 1.0
            if level == 0:
                if not packed:
                    # the step's ends: (q, q', q'', e, e', e'', Q, Q', Q'') at t and t_new
                    _pack_end(ends[0], q, v, Fv[0], e, Fe[0], Se[0], Q, FQ[0], SQ[0])
                    _pack_end(ends[1], Yq[sl], Yv[sl], Fv[sl], Ye[sl], Fe[sl], Se[1], YQ[sl],
                              FQ[sl], SQ[1])
                    packed = True
                _hermite_at(ends, th, hh, n, N, out_q[k_out], out_v[k_out], out_e[k_out],
                            out_Q[k_out])
            else:
                for j in range(n):
                    out_q[k_out, j] = Yq[sl, j]
                    out_v[k_out, j] = (Yq[sl, j] - q[j]) / hh
                for i in range(N):
                    for k in range(4):
                        out_e[k_out, i, k] = Ye[sl, i, k]
                    out_Q[k_out, i] = YQ[sl, i]
            # the energy terms cubic Hermite, with their rates at both ends
            _, g10, g01, g11 = _cubic_weights(th)
            out_E[k_out, 0] = energy[0] + g10 * hh * Pw[0] + g01 * dE + g11 * hh * Pw[sl]
            out_E[k_out, 1] = (energy[1] + g10 * hh * Wp[0] + g01 * dW + g11 * hh * Wp[sl]
                               if level == 0 else energy[1] + th * dW)
            k_out += 1
        if overshoot and k_out == T:
            # the last step's ends (packed for its outputs: overshoot is inertial)
            for m in range(ends.shape[1]):
                seg[0, m] = ends[0, m]
                seg[1, m] = ends[1, m]
            stats[S_T_START] = t
            stats[S_T_END] = t_new
        if event >= 0:
            code = 1
            stats[S_T_EVENT] = t_event
            stats[S_TAXEL] = event
            break
        # -- advance (the last stage becomes stage 0: first same as last)
        steps += 1
        energy[0] += dE
        energy[1] += dW
        for j in range(n):
            if level == 1:
                qrate[j] = (Yq[sl, j] - q[j]) / hh
                v[j] = qrate[j]
            else:
                v[j] = Yv[sl, j]
            q[j] = Yq[sl, j]
            Yq[0, j] = q[j]
            Yv[0, j] = v[j]
            Fv[0, j] = Fv[sl, j]
        for i in range(N):
            for k in range(4):
                e[i, k] = Ye[sl, i, k]
                Ye[0, i, k] = e[i, k]
                Fe[0, i, k] = Fe[sl, i, k]
                Se[0, i, k] = Se[1, i, k]
            SQ[0, i] = SQ[1, i]
            Q[i] = YQ[sl, i]
            YQ[0, i] = Q[i]
            FQ[0, i] = FQ[sl, i]
            Ya[0, i] = Ya[sl, i]
            DV[0, i] = DV[sl, i]
        Pw[0] = Pw[sl]
        Wp[0] = Wp[sl]
        t = t_new
        if not fixed:
            # Elementary control (a PI controller, 0.7/3 and 0.4/3, measured more attempts).
            e_now = max(err, 1e-6)
            fac = min(5.0, max(0.2, 0.9 * e_now ** -expo))
            if just_rejected:
                fac = min(fac, 1.0)
            elif 1.0 <= fac <= STEP_HOLD:
                fac = 1.0       # keep h: the factor of the tangent is kept as well
            just_rejected = False
            # A step cut short by an output time or the end does not shrink the next.
            h = hh * fac if hh >= 0.999 * h else max(h, hh * fac)
    stats[S_STEPS] = steps
    stats[S_REJECTED] = rejected
    stats[S_NEWTON] = newton
    stats[S_FAILED_STAGES] = failed
    stats[S_FACTORISATIONS] = factorisations
    stats[S_H] = h
    stats[S_OUTPUTS] = k_out
    mem[0] = c_factor
    mem[1] = eta[0]
    mem[2] = 1.0 if factor[0] == 1 else 0.0
    mem[3] = 1.0 if just_rejected else 0.0
    mem[4] = 0.0
    return code
