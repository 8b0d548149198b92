"""The named records the compiled loop reads and writes, its return codes and stats slots.

numba passes a namedtuple of arrays to a compiled function as one argument and reads its
fields by name at no cost (each field is a struct member, no reference count when the
callee is compiled borrowed), so the loop takes nine records, not 41 positionals and a
45-tuple unpacked by position. N taxels, n = 9N - 2 coordinates, S stages, T outputs; SI
units. The records:

:class:`StateArrays` ``y``
    the state, advanced in place (q, v, e, Q, the pull-in crossing times, the energies);
:class:`Task` ``task``
    what the call asks (read only): voltages, level, tolerances, limits, the flags;
:class:`Outputs` ``out``
    the output times and the arrays filled at them, the stats, the kept last step;
:class:`Memory` ``mem``
    the stepper's memory from call to call (:class:`~.driver.StepperMemory`'s arrays);
:class:`Work` ``w``
    the work arrays of one integration (allocated by :func:`new_work`, once per call);

and the physics constants :class:`~dea_twin.model.dynamics_kernels.Constants` ``P`` and
the tableau :class:`~.tableaus.Butcher` ``tab``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .. import kernels
from ..geometry import BANDWIDTH
from ..jit import jit_inline
from ..status import Status

# Return codes of the compiled loop (:attr:`RawTrajectory.code`), members of the model's
# one status table (as plain ints, which numba compiles as constants).
OK = Status.INTEGRATED.value            # the last output time was reached
PULL_IN = Status.PULL_IN.value          # an event: a DE lost its stiffness (.events)
STEP_FAILED = Status.STEP_FAILED.value  # no step above the smallest meets the target
BRANCH_LOST = Status.FOLD.value         # quasi-static: the stage tangent is not positive
#                                         definite (the static branch ends at a fold)
MAX_STEPS = Status.MAX_STEPS.value      # the attempts ran out before the last output
BREAKDOWN = Status.BREAKDOWN.value      # an event: a DE's field reached E_b (.events)
# The default of a Task's hardware arrays (never read while their flag is off).
_NONE = np.zeros(0)
# Slots of Outputs.stats.
N_STATS = 11
(S_STEPS, S_REJECTED, S_NEWTON, S_FAILED_STAGES, S_H, S_T_EVENT, S_TAXEL, S_OUTPUTS,
 S_FACTORISATIONS, S_T_START, S_T_END) = range(N_STATS)
# Slots of Memory.flags.
M_C, M_ETA, M_FACTOR, M_REJECTED, M_RATES = range(5)


class StateArrays(NamedTuple):
    """The state at the start of the call, advanced in place to its end."""

    q: np.ndarray           # (n,) [m, rad]
    v: np.ndarray           # (n,) their rates (quasi-static: of the path)
    e: np.ndarray           # (N, 4) [m] branch elongations
    Q: np.ndarray           # (N,) [C] charges
    crossed: np.ndarray     # (N,) [s] when s a_i last rose to 1 (nan: below)
    energy: np.ndarray      # (2,) [J] dissipated, work by the sources


class Task(NamedTuple):
    """What one call asks of the loop (read only)."""

    u: np.ndarray           # (N,) [V] electrode voltages, held
    level: int              # INERTIAL (0) or QUASI_STATIC (1)
    tol_s: float            # [m] the stroke error target rtol * stroke scale
    tol_Q: np.ndarray       # (N,) [C] the charge error targets
    newton_tol: float       # [L_ref] of the stage solves
    max_newton: int         # iterations per stage solve
    max_steps: int          # attempts (accepted + rejected) per call
    h_max: float            # [s] the largest step (inf: none)
    fixed: bool             # steps of exactly h, no error control
    overshoot: bool         # the last step may end past t_out[-1] (inertial)
    gde: np.ndarray         # (N,) the DE branches' strengths g (pull-in rule)
    taude: np.ndarray       # (N,) [s] their relaxation times
    werr: np.ndarray        # (n,) [1, m/rad] error weights of q
    # the hardware of MODEL.md 12 (:mod:`.inputs`); off (the defaults): ramp False, imax
    # inf, breakdown False (du and eb are then not read)
    du: np.ndarray = _NONE  # (N,) [V/s] the input's rate: u(t) = u + du (t - t_u)
    t_u: float = 0.0        # [s] the time u holds at
    ramp: bool = False      # du is used (else u is held)
    imax: float = math.inf  # [A] the electrode current limit (inf: none)
    eb: np.ndarray = _NONE  # (N,) [C/m^2] eps_i E_b: the breakdown event's threshold (inf: off)
    breakdown: bool = False  # the breakdown event is checked
    t_stop: float = math.inf  # [s] overshoot: no step ends past it (the end of the
    #                           hardware's stretch; inf: none)


class Outputs(NamedTuple):
    """The output times and what the loop writes at them."""

    t: np.ndarray           # (T,) [s] absolute, increasing
    q: np.ndarray           # (T, n)
    v: np.ndarray           # (T, n)
    e: np.ndarray           # (T, N, 4)
    Q: np.ndarray           # (T, N)
    E: np.ndarray           # (T, 2) [J] dissipated, work
    stats: np.ndarray       # (N_STATS,) the S_* slots
    seg: np.ndarray         # (2, 3 n + 15 N) the last step's ends (overshoot), else (2, 1)


class Memory(NamedTuple):
    """The stepper's memory from one call of a chain to the next."""

    flags: np.ndarray       # (5,) the M_* slots: c of the factor, Newton eta, factor
    #                         valid, just rejected, rates valid
    bT: np.ndarray          # (n, BANDWIDTH + 1) the factor of the stage tangent
    dinv: np.ndarray        # (n,) its inverse pivots
    rates: np.ndarray       # (3 n + 15 N,) the last step's packed end, or (1,)


class Work(NamedTuple):
    """The work arrays of one integration. Stage 0 is the state at the start of the step."""

    L: np.ndarray           # (N, 5) [m] segment lengths of the last geometry evaluated
    UX: np.ndarray          # (N, 5) unit vectors, x
    UY: np.ndarray          # (N, 5) unit vectors, y
    UT: np.ndarray          # (N, 5) [m/rad] dl/dtheta
    C: np.ndarray           # (N,) [F] capacitances
    vde: np.ndarray         # (N,) [V] DE voltages
    kw: np.ndarray          # (N, 5) [N/m] the folded springs
    l0w: np.ndarray         # (N, 5) [m] their rest lengths
    et: np.ndarray          # (N, 5) scratch of the rates at a state
    g: np.ndarray           # (n,) the stage residual (gradient)
    Hz: np.ndarray          # (n, BANDWIDTH + 1) scratch of the factorisation
    z: np.ndarray           # (n,) the Newton correction (scaled)
    rhs: np.ndarray         # (n,) the error filter's right-hand side
    Yq: np.ndarray          # (S, n) stage values of q
    Yv: np.ndarray          # (S, n) the rate of q (inertial: q')
    Fv: np.ndarray          # (S, n) q'' (inertial)
    Ye: np.ndarray          # (S, N, 4) stage values of e
    Fe: np.ndarray          # (S, N, 4) e'
    YQ: np.ndarray          # (S, N) stage values of Q
    FQ: np.ndarray          # (S, N) Q'
    Ya: np.ndarray          # (S, N) activations
    DV: np.ndarray          # (S, N) [J] dV/da_i at each stage
    Pw: np.ndarray          # (S,) [W] dissipated power at each stage
    Wp: np.ndarray          # (S,) [W] the sources' power through the activation
    psq: np.ndarray         # (n,) the known part psi of a stage: q
    psv: np.ndarray         # (n,) v
    pse: np.ndarray         # (N, 4) e
    psQ: np.ndarray         # (N,) Q
    eq: np.ndarray          # (n,) the embedded error estimate: q
    ev: np.ndarray          # (n,) v
    ee: np.ndarray          # (N, 4) e
    eQ: np.ndarray          # (N,) Q
    left_prev: np.ndarray   # (N,) the pull-in rule's stiffness left at the step's start
    sa_prev: np.ndarray     # (N,) s a_i at the step's start
    qrate: np.ndarray       # (n,) quasi-static: the rate of q over the last step
    Wq: np.ndarray          # (N, 5) segment rates of the error
    Ws: np.ndarray          # (N, 5) scratch of the stage functions
    cols: np.ndarray        # (5,) int64 scratch of grad l's entries
    vals: np.ndarray        # (5,) their values
    sc: np.ndarray          # kernels.local_scratch()
    Se: np.ndarray          # (2, N, 4) e'' at the start (0) and the end (1) of the step
    SQ: np.ndarray          # (2, N) Q'' likewise
    ends: np.ndarray        # (2, 3 n + 15 N) the step's ends, packed (dense.pack_end)
    factor: np.ndarray      # (1,) int64 1: (bT, dinv) hold the factor of the tangent at c
    eta: np.ndarray         # (1,) the Newton contraction eta = rate / (1 - rate)
    us: np.ndarray          # (N,) [V] the input u at the stage being solved (:mod:`.inputs`)
    Yf: np.ndarray          # (S, N) [C/m^2] eps E of each DE at each stage (breakdown)
    Kb: np.ndarray          # (n, BANDWIDTH + 1) the Maxwell pull-in's Hessian, factorised
    Kd: np.ndarray          # (n,) its inverse pivots (0: not reached)
    Kx: np.ndarray          # (2, N) its charges and activations (work)


@jit_inline
def new_work(n, N, S):
    """The :class:`Work` of an integration of S stages (its caller owns the arrays)."""
    B = BANDWIDTH + 1
    return Work(np.empty((N, 5)), np.empty((N, 5)), np.empty((N, 5)), np.empty((N, 5)),
                np.empty(N), np.empty(N), np.empty((N, 5)), np.empty((N, 5)),
                np.empty((N, 5)), np.empty(n), np.empty((n, B)), np.empty(n), np.empty(n),
                np.zeros((S, n)), np.zeros((S, n)), np.zeros((S, n)), np.zeros((S, N, 4)),
                np.zeros((S, N, 4)), np.zeros((S, N)), np.zeros((S, N)), np.zeros((S, N)),
                np.zeros((S, N)), np.zeros(S), np.zeros(S), np.empty(n), np.zeros(n),
                np.empty((N, 4)), np.empty(N), np.zeros(n), np.zeros(n), np.empty((N, 4)),
                np.empty(N), np.empty(N), np.empty(N), np.zeros(n), np.empty((N, 5)),
                np.empty((N, 5)), np.empty(5, np.int64), np.empty(5), kernels.local_scratch(),
                np.zeros((2, N, 4)), np.zeros((2, N)), np.empty((2, 3 * n + 15 * N)),
                np.zeros(1, np.int64), np.ones(1), np.empty(N), np.zeros((S, N)),
                np.empty((n, B)), np.empty(n), np.empty((2, N)))
