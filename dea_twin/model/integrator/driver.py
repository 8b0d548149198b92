"""The stepper's entry point: :func:`integrate` (options, records in, compiled loop, results out).

Validates up front (:class:`IntegratorOptions`), builds the named records of
:mod:`.records` from the state and the options, runs the compiled loop
(:func:`.march.compiled_integrate`) and returns a :class:`RawTrajectory` (outputs at the
times reached, a code of :mod:`.records`, counts) and the final state.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..dynamics import INERTIAL, DynamicSystem, DynState
from ..geometry import BANDWIDTH
from ..status import Status
from .dense import Segment
from .march import compiled_integrate
from .records import (BREAKDOWN, M_RATES, N_STATS, OK, PULL_IN, S_FACTORISATIONS, S_H, S_NEWTON, S_OUTPUTS,
                      S_REJECTED, S_STEPS, S_T_END, S_T_EVENT, S_T_START, S_TAXEL, Memory,
                      Outputs, StateArrays, Task)
from .tableaus import SCHEMES, TABLEAUS

NEWTON_FLOOR = 1e-13   # smallest Newton tolerance, units of L_ref
NEWTON_SHARE = 0.1    # Newton tolerance of a stage, relative to rtol * stroke scale


@dataclass(frozen=True)
class IntegratorOptions:
    """What one integration is asked to do.

    rtol: relative error target of the strokes (and charges): the local error of a step
    on every coordinate that carries the motion (:mod:`.error`).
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


@dataclass(frozen=True)
class Inputs:
    """The hardware's terms of one call (MODEL.md 12; :mod:`.inputs`): the input
    u(t) = u + du (t - t_u) (du (N,) [V/s], t_u [s]; ramp False: u held), the electrode
    current limit [A] (inf: none), and the breakdown event's threshold eps_i E_b (N,)
    [C/m^2] (inf: not checked)."""

    du: np.ndarray
    t_u: float
    current_limit: float
    breakdown: np.ndarray
    ramp: bool
    checks_breakdown: bool

    @classmethod
    def of(cls, du: np.ndarray, t_u: float, current_limit: float, breakdown: np.ndarray
           ) -> 'Inputs':
        du = np.ascontiguousarray(du, dtype=float)
        eb = np.ascontiguousarray(breakdown, dtype=float)
        return cls(du, float(t_u), float(current_limit), eb, bool(np.any(du != 0.0)),
                   bool(np.any(np.isfinite(eb))))

    @staticmethod
    @lru_cache(maxsize=16)
    def off(N: int) -> 'Inputs':
        """Every term off (one record per N, shared: never written)."""
        return Inputs.of(np.zeros(N), 0.0, math.inf, np.full(N, math.inf))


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
    code: Status         # OK (INTEGRATED), PULL_IN, STEP_FAILED, BRANCH_LOST (FOLD), MAX_STEPS
    event_time: float    # time of the pull-in / failure [s] (nan: none)
    event_taxel: int     # taxel of a pull-in (0-based; -1: none)
    steps: int
    rejected: int
    newton_iterations: int
    wall_time: float
    factorisations: int = 0
    segment: 'Segment | None' = None     # the last step (integrate(..., overshoot=True))
    next_step: float = 0.0   # [s] the step proposed when the call ended (as final.h)
    crossed: 'np.ndarray | None' = None  # (N,) the pull-in crossing times when it ended


@dataclass
class StepperMemory:
    """What the compiled loop keeps from one call of a chain to the next: flags (5,) =
    (c of the factor, Newton eta, factor valid, just rejected, rates valid), the factor
    (bT (n, BANDWIDTH + 1), dinv (n,)) and the packed end of the last step (rates: its q'',
    e', e'', Q', Q'' are the next call's first rates)."""

    flags: np.ndarray
    bT: np.ndarray
    dinv: np.ndarray
    rates: np.ndarray | None = None

    @classmethod
    def new(cls, n: int, N: int) -> 'StepperMemory':
        return cls(np.array([-1.0, 1.0, 0.0, 0.0, 0.0]), np.zeros((n, BANDWIDTH + 1)),
                   np.ones(n))

    def follow(self, seg: 'Segment') -> None:
        """The next call starts at the end of ``seg`` with its rates."""
        self.rates = np.ascontiguousarray(seg.data[1])
        self.flags[M_RATES] = 1.0


def charge_target(dsys: DynamicSystem, rtol: float, q: np.ndarray, Q: np.ndarray,
                  u: np.ndarray) -> np.ndarray:
    """The charge error target (N,) [C] of a call from the state (q (n,), Q (N,) [C]) with
    the input u (N,) [V]: rtol C(q) max(|u|, |Q / C|, 1 V) (what :func:`integrate` uses
    unless it is given one; a chain of calls computes it once)."""
    C0 = dsys.capacitance(q)
    return rtol * C0 * max(float(np.max(np.abs(u), initial=0.0)),
                           float(np.max(np.abs(Q / C0), initial=0.0)), 1.0)


def integrate(dsys: DynamicSystem, y0: DynState, t_out: np.ndarray, u: np.ndarray,
              level: int, options: IntegratorOptions,
              charge_tol: np.ndarray | None = None,
              overshoot: bool = False,
              memory: 'StepperMemory | None' = None,
              inputs: 'Inputs | None' = None,
              t_stop: float = math.inf) -> tuple[RawTrajectory, DynState]:
    """Integrate from y0 to the output times t_out (T,) [s, absolute, increasing, > y0.t]
    with the electrode voltages u (N,) [V] held; returns the outputs and the final state
    (at t_out[-1], or at the last good step before a pull-in / failure). charge_tol (N,)
    [C]: the charge error target (default rtol C(q0) max(|u|, |v_de|, 1 V); a caller
    that steps one command many times passes it once computed). overshoot (inertial
    only): the steps are not cut at t_out[-1]; the last one ends at or past it, the
    final state is that step's end (its time final.t >= t_out[-1]) and raw.segment
    holds the step (:class:`Segment`, callable at times inside it). memory: the
    :class:`StepperMemory` of the previous call of a chain (updated in place; with the
    previous call's segment it continues that call's steps exactly). inputs: the
    hardware's terms of the call (:class:`Inputs`: the input's ramp, the current limit,
    the breakdown event; None: off); with a breakdown (code BREAKDOWN, an event) the
    outputs stop at it and the final state is the last output's. t_stop [s] (overshoot):
    no step ends past it (a step reaching it is cut there, as one reaching t_out[-1]
    without overshoot; the hardware's stretches, dea_twin/model/hardware_response.py)."""
    t_out = np.ascontiguousarray(t_out, dtype=float)
    if t_out[0] <= y0.t:          # an output at the start: the initial state itself
        rest, final = (integrate(dsys, y0, t_out[1:], u, level, options, inputs=inputs)
                       if len(t_out) > 1 else (None, y0))
        first = RawTrajectory(t=t_out[:1].copy(), q=y0.q[None].copy(), v=y0.v[None].copy(),
                              e=np.asarray(y0.e, float).reshape(1, dsys.N, 4).copy(),
                              Q=y0.Q[None].copy(), dissipated=np.array([y0.dissipated]),
                              work=np.array([y0.work]), code=Status(OK),
                              event_time=float('nan'),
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
    y = StateArrays(q=np.array(y0.q, dtype=float), v=np.array(y0.v, dtype=float),
                    e=np.array(y0.e, dtype=float).reshape(N, 4), Q=np.array(y0.Q, dtype=float),
                    crossed=(np.full(N, np.nan) if y0.crossed is None
                             else np.array(y0.crossed, float)),
                    energy=np.array([y0.dissipated, y0.work]))
    s = dsys.scene
    o = options
    tol_s = o.rtol * o.stroke_scale
    tol_Q = charge_target(dsys, o.rtol, y.q, y.Q, u) if charge_tol is None else charge_tol
    # (floored above rounding: q / L_ref is O(1), so a correction below ~1e-13 is noise)
    newton_tol = o.newton_tol or max(NEWTON_SHARE * tol_s / dsys.scaling.length, NEWTON_FLOOR)
    h0 = o.first_step or y0.h or 1e-5
    overshoot = bool(overshoot) and level == INERTIAL and not o.fixed_step
    hw = inputs if inputs is not None else Inputs.off(N)
    task = Task(u=np.ascontiguousarray(u, dtype=float), level=int(level), tol_s=float(tol_s),
                tol_Q=np.ascontiguousarray(tol_Q, dtype=float), newton_tol=float(newton_tol),
                max_newton=int(o.max_newton), max_steps=int(o.max_steps),
                h_max=float(o.max_step) if o.max_step > 0.0 else math.inf,
                fixed=bool(o.fixed_step), overshoot=overshoot,
                gde=np.ascontiguousarray(s.de_relaxation_strength, dtype=float),
                taude=np.ascontiguousarray(s.de_relaxation_time, dtype=float),
                werr=dsys.error_weights, du=hw.du, t_u=float(hw.t_u), ramp=hw.ramp,
                imax=float(hw.current_limit), eb=hw.breakdown, breakdown=hw.checks_breakdown,
                t_stop=float(t_stop))
    out = Outputs(t=t_out, q=np.empty((T, n)), v=np.empty((T, n)), e=np.empty((T, N, 4)),
                  Q=np.empty((T, N)), E=np.empty((T, 2)), stats=np.zeros(N_STATS),
                  seg=np.zeros((2, 3 * n + 15 * N)) if overshoot else np.zeros((2, 1)))
    if memory is None or memory.bT.shape[0] != n:
        memory = StepperMemory.new(n, N)
    if memory.rates is None:
        memory.flags[M_RATES] = 0.0
    mem = Memory(memory.flags, memory.bT, memory.dinv,
                 memory.rates if memory.rates is not None else np.zeros(1))
    stats = out.stats
    t0 = time.perf_counter()
    code = compiled_integrate(y, float(y0.t), float(h0), task, P, TABLEAUS[o.scheme].compiled,
                              out, mem)
    wall = time.perf_counter() - t0
    K = int(stats[S_OUTPUTS])
    h_next = float(stats[S_H]) if not o.fixed_step and stats[S_H] > 0 else y0.h
    raw = RawTrajectory(t=t_out[:K].copy(), q=out.q[:K], v=out.v[:K], e=out.e[:K],
                        Q=out.Q[:K], dissipated=out.E[:K, 0], work=out.E[:K, 1],
                        code=Status(int(code)),
                        event_time=float(stats[S_T_EVENT]) if code != OK else float('nan'),
                        event_taxel=(int(stats[S_TAXEL]) if code in (PULL_IN, BREAKDOWN)
                                     else -1),
                        steps=int(stats[S_STEPS]), rejected=int(stats[S_REJECTED]),
                        newton_iterations=int(stats[S_NEWTON]), wall_time=wall,
                        factorisations=int(stats[S_FACTORISATIONS]), next_step=h_next,
                        crossed=y.crossed)
    if overshoot and K == T:
        raw.segment = Segment(out.seg, float(stats[S_T_START]), float(stats[S_T_END]), n, N)
    if code == OK:
        t_fin = float(stats[S_T_END]) if overshoot else float(t_out[-1])
        final = DynState(t=t_fin, q=y.q, v=y.v, e=y.e, Q=y.Q, dissipated=float(y.energy[0]),
                         work=float(y.energy[1]), crossed=y.crossed, h=h_next)
    elif K:
        final = DynState(t=float(raw.t[-1]), q=raw.q[-1].copy(), v=raw.v[-1].copy(),
                         e=raw.e[-1].copy(), Q=raw.Q[-1].copy(),
                         dissipated=float(raw.dissipated[-1]), work=float(raw.work[-1]),
                         crossed=y.crossed, h=h_next)
    else:
        final = y0
    return raw, final
