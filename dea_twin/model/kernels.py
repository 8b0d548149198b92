"""Compiled (numba) kernels behind the same API as the numpy core: energy and Newton solves.

Two backends compute :meth:`dea_twin.model.energy.Energy.evaluate`:

* ``'numpy'``: the batched numpy path of energy.py (every constitutive law);
* ``'numba'``: one fused loop over the taxels that writes the gradient and the
  LAPACK upper band directly, for linear bias springs and the membrane laws
  'linear' (the paper's), 'neo_hookean' and 'gent' (:func:`_evaluate`; MODEL.md
  11), with or without the Maxwell enthalpy's -sum_i 1/2 C_i v_i^2 (electromechanics
  'maxwell': an energy with DE voltages, :func:`maxwell_weights`); 'tension_only'
  and the bistable bias fall back to numpy.

The backend is chosen once at import: ``numba`` when it imports, else ``numpy``;
the environment variable ``DEA_TWIN_BACKEND=numpy`` (or :func:`set_backend`)
forces the numpy path. Both are tested against each other and against finite
differences (test/test_derivatives.py). Measured on this project's machine
(docs/BENCHMARKS.md): the compiled evaluation is ~30x faster at N = 3 (Python
overhead of the batched numpy path) and ~10x at N = 10 000.

:func:`newton_solve` is the compiled warm-start fast path: plain Newton steps
with the project's arc step and banded Cholesky (:mod:`dea_twin.model.linalg`), judged
by exactly the trust region's convergence certificate (an unshifted Cholesky factor of
the scaled Hessian at the returned point and a largest Newton correction <= tol). It
gives up (Status.FALLBACK) on anything a trust region is needed for: an indefinite
Hessian, a step longer than ``max_step``, a step that raises V past its
rounding level, the iteration limit. The caller then runs
:func:`dea_twin.model.trust_region.minimize`; so the fast path never changes *which*
states are reported as verified, only how fast the easy ones are found.

A chord step after a long Newton step (Shamanskii's variant: the next step solved
with the factor at hand, no Hessian) was measured and dropped: at N = 3 it saved one
factorisation of four on the longest warm step (~1.5 us of a 17 us update), but at
N = 1000 the Newton steps after it converged linearly (corrections 1.4e-6 then 8e-7
where Newton alone goes 5e-5, 1e-7, 4e-13) and some updates fell back to the trust
region: the median update took 2.3x as long.
"""

from __future__ import annotations

import os
import threading

import numpy as np

from .jit import HAVE_NUMBA, jit_borrowed, jit_inline
from .jit import jit as _jit

try:  # numba is optional: the numpy path is always there
    from numba import literal_unroll
except ImportError:  # pragma: no cover - exercised only without numba
    def literal_unroll(values):
        return values

from .geometry import BANDWIDTH, N_LOCAL
from .laws import MEMBRANE_LAWS, capacitance_scale
from .linalg import back_solve, cholesky_scaled
from .sensing import EPS0
from .status import Status

BACKENDS = ('numpy', 'numba')
_backend = os.environ.get('DEA_TWIN_BACKEND', 'numba' if HAVE_NUMBA else 'numpy')
if _backend not in BACKENDS or (_backend == 'numba' and not HAVE_NUMBA):
    _backend = 'numpy'

# newton_solve's status is one of the table of status.py (an int: see there): CONVERGED,
# NOT_FINITE, FALLBACK (the trust region decides), SOFTENED_AWAY (newton_solve_command's
# command leaves a DE without stiffness, s a_i >= 1: not solved).
NO_PINS = np.empty(0, dtype=np.int64)
# Read-only, as numba freezes it where a compiled caller names it: every pins array
# (this one and fidelity's mirror pins) then has one type, so the Newton kernels compile
# once, not once per writeable flag (measured: 2 more specialisations, ~12 s of a cold
# compile under load).
NO_PINS.setflags(write=False)


def pins(*coordinates: int) -> np.ndarray:
    """The coordinates a Newton step holds fixed, (k,) int64, read-only like NO_PINS."""
    out = np.array(coordinates, dtype=np.int64)
    out.setflags(write=False)
    return out


def backend() -> str:
    """The active backend of Energy.evaluate: 'numba' or 'numpy'."""
    return _backend


def set_backend(name: str) -> str:
    """Choose the backend ('numba' or 'numpy'); returns the previous one."""
    global _backend
    if name not in BACKENDS:
        raise ValueError(f'backend {name!r} must be one of {BACKENDS}')
    if name == 'numba' and not HAVE_NUMBA:
        raise RuntimeError('numba is not installed')
    old, _backend = _backend, name
    return old


# The membrane laws the compiled statics cover (MODEL.md 11), by their code in the
# kernels (LAW_CODES: the position in laws.MEMBRANE_LAWS; 0 is 'linear'). Not
# 'tension_only', whose kink the trust region handles.
LAW_CODES = {name: code for code, name in enumerate(MEMBRANE_LAWS)}
COMPILED_LAWS = ('linear', 'neo_hookean', 'gent')
# Packed.T, flat: the blocks l0 (N, 5) | r (N,) | H (N, 2) | kF (N,) | HF (N, 2), then Gent's
# J_m of the 4 membrane columns (4,) and the law's code (1,): T_PER_TAXEL N + T_TAIL entries.
T_PER_TAXEL, T_TAIL = 11, 5


def supports(energy) -> bool:
    """The compiled kernel covers the energy: linear bias springs and the membrane laws
    'linear', 'neo_hookean' and 'gent' (COMPILED_LAWS), with DE voltages or without (the
    Maxwell enthalpy of MODEL.md 11: :func:`maxwell_weights`)."""
    return energy.membrane_model in COMPILED_LAWS and not energy.bistable


# The Maxwell weights of an energy without DE voltages: empty, so that _evaluate skips the
# enthalpy with one branch (writeable C-contiguous float64, the type of every weights
# array: one specialisation; compiled callers pass an empty slice of one of their arrays).
NO_VOLTAGE = np.empty(0)


def maxwell_weights(energy) -> np.ndarray:
    """(N,) m_i = 1/2 v_i^2 eps_i / (z0_i A0_i) [J/m^4] of an energy with DE voltages v
    (MODEL.md 11): its enthalpy term is -1/2 C_i v_i^2 = -m_i A_i^2, A_i the DE's annulus
    area (:func:`maxwell_terms`); :data:`NO_VOLTAGE` (empty) when ``energy.voltage`` is
    None."""
    v = energy.voltage
    if v is None:
        return NO_VOLTAGE
    return 0.5 * v * v * packed(energy).cap


class Packed:
    """The constant arrays of one Energy, contiguous float64, as the kernels take them: all
    but the stiffness table, which the kernels take from ``energy.k`` (so the energies of
    the commands, which differ only there, share their template's Packed)."""

    __slots__ = ('l0', 'r', 'H', 'kF', 'HF', 'gg', 'clamp', 'has_frame', 'has_gravity',
                 'n_taxels', 'n', 'T', 'law', 'lock', 'cap')

    def __init__(self, energy):
        geo = energy.geometry
        N = geo.scene.n
        self.n_taxels, self.n = N, energy.n
        self.has_frame = energy.k_frame is not None
        self.has_gravity = energy.gravity_gradient is not None
        # The membrane law (LAW_CODES) and Gent's J_m of S_i1, DE_i1, DE_i2, S_i2 (4,).
        self.law = LAW_CODES[energy.membrane_model]
        # The per-taxel constants in one flat array T (T_PER_TAXEL N + T_TAIL,), for the
        # compiled solve's short argument list (numba's dispatch costs ~0.1 us per
        # argument); l0 .. lock are views of its blocks. So every kernel sees them with one
        # type, C-contiguous and writeable, whether a Python call or _newton_short passes
        # them (a strided column of a table, or a read-only array, is a type of its own
        # to numba: one more specialisation of the energy kernel each, ~10 s of compiling).
        kF = energy.k_frame if self.has_frame else np.zeros(N)
        self.T = pack_taxels(energy.l0, energy.r, geo.bias_anchor, kF, energy.frame_anchor,
                             energy.locking, self.law)
        self.l0, self.r, self.H, self.kF, self.HF, self.lock = getattr(_blocks, "py_func", _blocks)(self.T, N)
        self.gg = (np.array(energy.gravity_gradient, dtype=float) if self.has_gravity
                   else np.zeros(energy.n))
        self.clamp = np.array(geo.clamp_right, dtype=float)
        s = geo.scene        # eps / (z0 A0) (N,) [F/m^4]: the capacitance's scale (laws.py)
        self.cap = capacitance_scale(s.spacer_radius, s.de_length, s.de_thickness,
                                     EPS0 * s.relative_permittivity)


def pack_taxels(l0: np.ndarray, r: np.ndarray, H: np.ndarray, kF: np.ndarray, HF: np.ndarray,
                lock: np.ndarray, law: int) -> np.ndarray:
    """Packed.T (..., T_PER_TAXEL N + T_TAIL): l0 (..., N, 5), r (..., N), H (..., N, 2),
    kF (..., N), HF (..., N, 2), lock (..., 4) and the law's code, flat (leading axes: a
    stack of scenes; an argument without them is shared by all)."""
    l0 = np.asarray(l0, dtype=float)
    lead, N = l0.shape[:-2], l0.shape[-2]
    parts = ((l0, (N, 5)), (r, (N,)), (H, (N, 2)), (kF, (N,)), (HF, (N, 2)), (lock, (4,)),
             (law, (1,)))
    if not lead:        # one scene (every Twin's), without broadcasting (~3 us a part)
        return np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a, _ in parts])
    return np.concatenate([np.broadcast_to(np.asarray(a, dtype=float), lead + tail)
                           .reshape(lead + (-1,)) for a, tail in parts], axis=-1)


@jit_inline
def _blocks(T, N):
    """The views (l0 (N, 5), r (N,), H (N, 2), kF (N,), HF (N, 2), lock (4,)) of a flat T
    (see :class:`Packed`)."""
    return (T[:5 * N].reshape((N, 5)), T[5 * N:6 * N], T[6 * N:8 * N].reshape((N, 2)),
            T[8 * N:9 * N], T[9 * N:11 * N].reshape((N, 2)), T[11 * N:11 * N + 4])


def packed(energy) -> Packed:
    return energy.packed()


def _k(energy) -> np.ndarray:
    """energy.k (N, 5) as the kernels take it (C-contiguous float64: a no-op as built)."""
    return np.ascontiguousarray(energy.k, dtype=float)


def evaluate(energy, q: np.ndarray, order: int = 2):
    """Energy.evaluate with the compiled kernel: (V, g or None, band or None)."""
    p = packed(energy)
    q = np.ascontiguousarray(q, dtype=float)
    g = np.empty(p.n) if order >= 1 else np.empty(0)
    bT = np.empty((p.n if order >= 2 else 0, BANDWIDTH + 1))
    V = _evaluate(q, _k(energy), p.l0, p.law, p.lock, p.r, p.H, p.kF, p.HF,
                  maxwell_weights(energy), p.gg, p.clamp, p.has_frame, p.has_gravity,
                  int(order), g, bT, local_scratch())
    return V, (g if order >= 1 else None), (bT.T if order >= 2 else None)


def newton_solve(energy, q0: np.ndarray, s: np.ndarray, e_ref: float, norm_scale: float,
                 tol: float, max_iter: int, max_step: float, pins: np.ndarray = NO_PINS):
    """Compiled plain-Newton warm start; see the module docstring.

    pins: (k,) int64 indices of coordinates held at their q0 values (the solve is then
    the minimisation of V over the others; fidelity 'reduced' pins the rotations a
    mirror symmetry fixes).

    Returns (status, q, iterations, evaluations, V, largest scaled gradient entry at q,
    Hz band (11, n), largest scaled Newton correction at q, the same at q0 (inf: not
    positive definite), the largest move from q0 to q max_j |q_j - q0_j| / s_j). Scaled:
    z = q / s, V / e_ref.
    """
    p = packed(energy)
    return newton_solve_packed(p.T, _k(energy), maxwell_weights(energy), s, p.gg, p.clamp,
                               p.has_frame, p.has_gravity, np.asarray(q0, dtype=float), e_ref,
                               norm_scale, tol, max_iter, max_step, pins)


def newton_solve_packed(T: np.ndarray, k: np.ndarray, mw: np.ndarray, s: np.ndarray,
                        gg: np.ndarray, clamp: np.ndarray, has_frame: bool, has_gravity: bool,
                        q0: np.ndarray, e_ref: float, norm_scale: float, tol: float,
                        max_iter: int, max_step: float, pins: np.ndarray = NO_PINS):
    """:func:`newton_solve` of an energy given by its packed constants: T (Packed.T), k
    (N, 5), the Maxwell weights mw (:func:`maxwell_weights`), s and gg (n,), clamp (2,)
    and the flags, each C-contiguous float64 and writeable (one row of a stack of
    scenes is: a batch of cold starts, dea_twin/model/batch.py). The same tuple."""
    n = q0.shape[0]
    q = np.empty(n)                            # the answer: the caller keeps it
    HzT = np.empty((n, BANDWIDTH + 1))         # kept too (SolveResult.hessian)
    work, out = _work(n)
    status = _newton_short(q0, q, k, T, mw, s, gg, clamp, pins, e_ref, norm_scale, tol,
                           max_iter, max_step, has_frame, has_gravity, work, HzT)
    return _newton_answer(status, q, HzT, out)


def command_constants(template, s: np.ndarray, e_ref: float, norm_scale: float,
                      drop: float) -> np.ndarray:
    """Everything :func:`newton_solve_command` takes that is fixed for a scene, in one array
    (numba's dispatch costs ~0.05 us per argument: 18 were half the dispatch of a warm
    N = 3 update): ``template``'s per-taxel constants T (flat, see Packed) and stiffness
    table (N, 5), then s (n,), the gravity gradient (n,), the right clamp (2,), and drop,
    e_ref, norm_scale, has_frame, has_gravity (1 or 0). Build it once per scene."""
    p = template.packed()
    return pack_command(p.T, template.k, s, p.gg, p.clamp, drop, e_ref, norm_scale,
                        p.has_frame, p.has_gravity)


def pack_command(T: np.ndarray, k: np.ndarray, s: np.ndarray, gg: np.ndarray,
                 clamp: np.ndarray, drop, e_ref, norm_scale, has_frame: bool,
                 has_gravity: bool) -> np.ndarray:
    """The array of :func:`command_constants` from its parts: T (..., T_PER_TAXEL N +
    T_TAIL), k (..., N, 5), s and gg (..., n), clamp (..., 2), drop, e_ref and norm_scale
    (...) (leading axes: a stack of scenes; an argument without them is shared)."""
    T = np.asarray(T, dtype=float)
    lead = T.shape[:-1]
    k = np.asarray(k, dtype=float)
    if not lead:        # one scene (every Twin's), without broadcasting
        return np.concatenate((T, k.ravel(), s, gg, clamp, [drop, e_ref, norm_scale,
                                                             float(has_frame),
                                                             float(has_gravity)]))
    tail = np.stack(np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (
        drop, e_ref, norm_scale, float(has_frame), float(has_gravity)))), axis=-1)
    parts = (T, k.reshape(k.shape[:-2] + (-1,)), s, gg, clamp, tail)
    return np.concatenate([np.broadcast_to(np.asarray(a, dtype=float), lead + np.shape(a)[-1:])
                           for a in parts], axis=-1)


def newton_solve_command(constants: np.ndarray, activation: np.ndarray, q0: np.ndarray,
                         tol: float, max_iter: int, max_step: float):
    """:func:`newton_solve` for the energy of a command (the warm update's path), its
    stiffness table made in the same compiled call, in a work array: the template's (the
    energy at zero activation, whose DE columns are the k_DE,i) with the DE columns
    softened by the activations (N,), k_DE,i (1 - drop a_i) (:func:`soften`, MODEL.md
    section 4): the energy of System.energy for the command. constants: of
    :func:`command_constants`; activation: (N,) of its N taxels.

    Returns newton_solve's tuple; status Status.SOFTENED_AWAY, with nothing solved,
    when some drop a_i >= 1 (or is NaN).
    """
    n = 9 * activation.shape[0] - 2
    q = np.empty(n)
    HzT = np.empty((n, BANDWIDTH + 1))
    work, out = _work(n)
    status = _newton_command(activation, constants, np.asarray(q0, dtype=float), q, tol,
                             max_iter, max_step, work, HzT)
    return _newton_answer(status, q, HzT, out)


def _newton_answer(status: int, q: np.ndarray, HzT: np.ndarray, out: np.ndarray) -> tuple:
    """newton_solve's tuple from the kernel's outputs out (7,)."""
    it, ev, V, pn, first, gmax, move = out.tolist()
    return status, q, int(it), int(ev), V, gmax, HzT.T, pn, first, move


def _work(n: int) -> tuple:
    """Work array of :func:`_newton_short` and :func:`_newton_command` for n = 9 N - 2
    coordinates, kept per thread (as :func:`_scratch`): (work, its slice of the solve's
    outputs; layout: :func:`_work_layout`). One array, not four: numba's dispatch costs
    ~0.05 us per array argument."""
    buf = getattr(_local, 'short', None)
    if buf is None or buf[2] != n:
        o_out, _, _, size = _work_layout(n)
        work = np.empty(size)
        buf = _local.short = (work, work[o_out:o_out + 7], n)
    return buf[0], buf[1]


def tangent_step(energy, q0: np.ndarray, s: np.ndarray, e_ref: float):
    """One compiled Newton step from q0 (fidelity 'linear'): one evaluation, one Cholesky.

    Returns (positive definite, q0 + the step along the arcs (n,), V [J], gz (n,),
    Hz band (11, n), the scaled step p (n,)); scaled: z = q / s, V / e_ref. When the
    Hessian is not positive definite only the flag is meaningful.
    """
    pk = packed(energy)
    n = pk.n
    q = np.ascontiguousarray(q0, dtype=float)
    gz, p, q_new = np.empty(n), np.empty(n), np.empty(n)
    HzT = np.empty((n, BANDWIDTH + 1))
    _, out, g, band, dinv, *_ = _scratch(n)
    ok = _tangent(q, s, e_ref, _k(energy), pk.l0, pk.law, pk.lock, pk.r, pk.H, pk.kF, pk.HF,
                  maxwell_weights(energy), pk.gg, pk.clamp, pk.has_frame, pk.has_gravity, gz,
                  HzT, p, q_new, out, g, band, dinv, local_scratch())
    return ok, q_new, float(out[0]), gz, HzT.T, p


_local = threading.local()


def _scratch(n: int) -> tuple:
    """Work arrays of the compiled solves for n coordinates, kept per thread between calls:
    (gz (n,), out (6,), then the 8 of :func:`_newton`: g, band (n, 11), dinv, p, dq, q_try,
    g_try, b_try (n, 11)).

    Fresh (n, 11) arrays every call cost a page fault per 4 kB on first touch (~27 MB per
    solve at N = 10 000). Nothing in them outlives a call: what the caller keeps (q, Hz)
    is allocated by the caller each time. Only the last n is kept.
    """
    buf = getattr(_local, 'newton', None)
    if buf is None or buf[0].shape[0] != n:
        B = (n, BANDWIDTH + 1)
        buf = _local.newton = (np.empty(n), np.empty(6), np.empty(n), np.empty(B),
                               np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n),
                               np.empty(B))
    return buf


# The decorators (_jit, jit_borrowed, jit_inline, ...) and their options: dea_twin.model.jit.


# The five two-point elements of a taxel (S_i1, DE_i1, DE_i2, S_i2, B_i): the local x slot
# of each one's tail and head point (-1: no tail, the bias anchor H_i).
SPRING_TAILS = (0, 2, 4, 7, -1)
SPRING_HEADS = (2, 4, 7, 9, 4)
# The element numbers, for loops unrolled at compile time (literal_unroll): each copy of
# the body sees its element's number, and so its ends in the tables above, as a constant
# (the branches on them fold away: the energy's value costs half as much at N = 3).
SPRING_KINDS = (0, 1, 2, 3, 4)


@jit_inline
def separation(X, t, rc0, rc1, H):
    """u = head - tail (ux, uy) [m] of element t of a taxel from its local coordinates X
    (11,): C = G - r c and D = G + r c for the DE elements (rc0, rc1 = r c(theta)), H
    (2,) the bias anchor for B_i."""
    ta, hd = SPRING_TAILS[t], SPRING_HEADS[t]
    ux = X[hd]
    uy = X[hd + 1]
    if ta >= 0:
        ux -= X[ta]
        uy -= X[ta + 1]
    else:
        ux -= H[0]
        uy -= H[1]
    if t == 1 or t == 2:      # C - B with C = G - r c; E - D with D = G + r c
        ux -= rc0
        uy -= rc1
    return ux, uy


@jit_inline
def local(q, i, N, clamp, X):
    """X (11,) the local coordinates of taxel i (geometry.py's layout); slot a is q's
    entry 9 i - 2 + a unless it is a clamp (:func:`free_slot`)."""
    base = 9 * i - 2
    for a in range(N_LOCAL):
        if i == 0 and a < 2:
            X[a] = 0.0
        elif i == N - 1 and a >= 9:
            X[a] = clamp[a - 9]
        else:
            X[a] = q[base + a]


@jit_inline
def free_slot(i, N, a):
    """Whether local slot a of taxel i is a coordinate (not the clamp A_1 or F_N)."""
    return not ((i == 0 and a < 2) or (i == N - 1 and a >= 9))


# The work rows (N_LOCAL,) of one taxel's element loop (:func:`local_scratch`): X, its
# gradient, a column of the Cholesky factor (BANDWIDTH + 1 = N_LOCAL entries), then its
# Hessian (N_LOCAL rows), the membrane segments' (phi, phi') (SCRATCH_LAW: entries 0-3,
# 4-7) and phi'' (SCRATCH_LAW + 1: 0-3), and the Maxwell cross term's g_1, g_2
# (SCRATCH_CROSS, SCRATCH_CROSS + 1: d l_DE,i1 / d(local), d l_DE,i2 / d(local)).
SCRATCH_X, SCRATCH_G, SCRATCH_L, SCRATCH_H = 0, 1, 2, 3
SCRATCH_LAW = SCRATCH_H + N_LOCAL
SCRATCH_CROSS = SCRATCH_LAW + 2
SCRATCH_ROWS = SCRATCH_CROSS + 2


@_jit
def local_scratch():
    """The small work array (SCRATCH_ROWS, 11) of :func:`_evaluate`, the Newton kernels and
    the time response's segment loops, allocated once by the outermost call: those
    kernels are compiled without numba's reference counts (:data:`BORROWED_OPTIONS`) and
    cannot allocate."""
    return np.empty((SCRATCH_ROWS, N_LOCAL))


@jit_inline
def _work_layout(n):
    """Offsets into :func:`_work`'s array for n = 9 N - 2 coordinates: (the solve's outputs
    (7,), the command's stiffness table (N, 5), :func:`local_scratch`, the size); before
    the outputs, W (7, n) and B (2, n, 11) of :func:`_newton_short`."""
    o_out = (7 + 2 * (BANDWIDTH + 1)) * n
    o_k = o_out + 7
    o_sc = o_k + 5 * ((n + 2) // 9)
    return o_out, o_k, o_sc, o_sc + N_LOCAL * SCRATCH_ROWS


@jit_inline
def _add_spring_hessian(Hl, t, ta, hd, K00, K01, K11, uthx, uthy):
    """Hl (11, 11) += J^T K J of element t of a taxel: K = [[K00, K01], [K01, K11]] its
    stiffness d2E/du2 [N/m], J = du/d(local) with -I on the tail slots (ta, ta + 1; none
    for ta < 0), +I on the head slots (hd, hd + 1) and, for the DE elements (t 1, 2),
    u_theta = (uthx, uthy) on slot 6. Written out block by block: with t, ta and hd
    constants of an unrolled loop this is straight-line code (a loop over J's nonzero
    columns was a third of the evaluation at N = 3), and each entry receives the same
    products, in the same order, as that loop gave it."""
    if ta >= 0:
        Hl[ta, ta] += K00
        Hl[ta, ta + 1] += K01
        Hl[ta + 1, ta] += K01
        Hl[ta + 1, ta + 1] += K11
        Hl[ta, hd] -= K00
        Hl[ta, hd + 1] -= K01
        Hl[ta + 1, hd] -= K01
        Hl[ta + 1, hd + 1] -= K11
        Hl[hd, ta] -= K00
        Hl[hd, ta + 1] -= K01
        Hl[hd + 1, ta] -= K01
        Hl[hd + 1, ta + 1] -= K11
    Hl[hd, hd] += K00
    Hl[hd, hd + 1] += K01
    Hl[hd + 1, hd] += K01
    Hl[hd + 1, hd + 1] += K11
    if t == 1 or t == 2:
        kx = K00 * uthx + K01 * uthy           # K u_theta
        ky = K01 * uthx + K11 * uthy
        if ta >= 0:
            Hl[ta, 6] -= kx
            Hl[ta + 1, 6] -= ky
            Hl[6, ta] -= kx
            Hl[6, ta + 1] -= ky
        Hl[hd, 6] += kx
        Hl[hd + 1, 6] += ky
        Hl[6, hd] += kx
        Hl[6, hd + 1] += ky
        Hl[6, 6] += kx * uthx + ky * uthy


@jit_inline
def law_terms(law, l, k, l0, J):
    """(phi [J], phi' [N], phi'' [N/m]) of one membrane segment of length l [m] under the
    law of code ``law`` (LAW_CODES; k [N/m] its small-strain stiffness, l0 [m] its rest
    length, J Gent's J_m): the formulas of dea_twin/model/laws.py, one segment at a time
    (test/test_laws_time.py checks them against it). Gent at and past locking: (inf,
    nan, nan), which every caller turns into a rejected step, never a state."""
    if law == 0:
        x = l - l0
        return 0.5 * k * x * x, k * x, k
    if law == 1:
        x = l - l0
        if x > 0.0:
            return 0.5 * k * x * x, k * x, k
        return 0.0, 0.0, 0.0
    lam = l / l0
    inv2 = 1.0 / (lam * lam)
    inv4 = inv2 * inv2
    I = lam * lam + inv2 - 2.0
    dI = 2.0 * (lam - lam * inv4) / l0
    ddI = 2.0 * (1.0 + 3.0 * inv4) / (l0 * l0)
    c = 0.125 * k * l0 * l0
    if law == 2:
        return c * I, c * dI, c * ddI
    room = 1.0 - I / J
    if not room > 0.0:
        return np.inf, np.nan, np.nan
    return (-c * J * np.log1p(-I / J), c * dI / room,
            c * (ddI / room + dI * dI / (J * room * room)))


@jit_inline
def maxwell_terms(m, r, l1, l2):
    """(-1/2 C v^2 [J], its derivative in either DE length l1, l2 [N], every second
    derivative [N/m]) of one taxel: C v^2 / 2 = m A^2, A = pi ((r + lbar)^2 - r^2) the
    annulus of radial width lbar = (l1 + l2) / 2 around the spacer radius r [m], m its
    Maxwell weight (:func:`maxwell_weights`; MODEL.md 5, 11; laws.capacitance_terms is
    the numpy form)."""
    lb = 0.5 * (l1 + l2)
    A = np.pi * ((r + lb) * (r + lb) - r * r)
    dA = 2.0 * np.pi * (r + lb)                 # dA / dlbar; d2A / dlbar2 = 2 pi
    return -m * A * A, -m * A * dA, -0.5 * m * (dA * dA + A * 2.0 * np.pi)


@jit_borrowed
def _evaluate(q, k, l0, law, lock, r, Hb, kF, HF, mw, gg, clamp, has_frame, has_gravity, order,
              g, bT, sc):
    """V(q) [J]; fills g (n,) for order >= 1 and, for order 2, bT (n, 11), the transpose of
    the upper band: bT[j, u + i - j] = H[i, j] (contiguous per column, for the Cholesky).
    sc: :func:`local_scratch`. The membrane segments (S_i1, DE_i1, DE_i2, S_i2) by the law
    of code ``law`` (:func:`law_terms`, once per segment before the unrolled element loop;
    lock (4,) Gent's J_m of those columns; 0: the paper's linear springs, every law branch
    skipped): V = +inf past Gent's locking (its gradient NaN), which the Newton kernels
    reject. mw: (N,) the Maxwell weights (:func:`maxwell_weights`), or empty (no voltage:
    every Maxwell branch skipped). The Maxwell enthalpy -1/2 C_i v_i^2 of taxel i
    (:func:`maxwell_terms`) joins the DE segments' phi' and phi'' before the element loop,
    as the laws do (so the pair stiffness and the spacer's curvature term carry it); its
    DE_i1-DE_i2 cross term -1/2 v^2 d2C (g1 g2^T + g2 g1^T), g_a = d l_a / d(local), is
    added to the taxel's block after it. Every caller passes the same argument types
    (C-contiguous writeable float64 arrays, int64 ``law`` and ``order``: see
    dea_twin/model/jit.py), so it compiles once."""
    N = r.shape[0]
    n = q.shape[0]
    u = BANDWIDTH
    if order >= 1:
        g[:] = 0.0
    if order >= 2:
        bT[:, :] = 0.0
    X = sc[SCRATCH_X]
    gl = sc[SCRATCH_G]
    Hl = sc[SCRATCH_H:SCRATCH_H + N_LOCAL]
    LT = sc[SCRATCH_LAW]        # (phi, phi') of the four membrane segments, by law
    LT2 = sc[SCRATCH_LAW + 1]   # and their phi''
    G1, G2 = sc[SCRATCH_CROSS], sc[SCRATCH_CROSS + 1]
    maxwell = mw.shape[0] != 0
    tabled = law != 0 or maxwell     # the membrane segments' terms come from LT, LT2
    # (tail slot x, head slot x) of the five springs; -1: no tail (the bias anchor).
    tails, heads = SPRING_TAILS, SPRING_HEADS
    V = 0.0
    for i in range(N):
        base = 9 * i - 2
        local(q, i, N, clamp, X)
        th = X[6]
        cth, sth = np.cos(th), np.sin(th)
        rc0, rc1 = r[i] * cth, r[i] * sth
        if order >= 1:
            gl[:] = 0.0
        if order >= 2:
            Hl[:, :] = 0.0
        fth0 = 0.0
        fth1 = 0.0
        if tabled:
            for t in range(4):
                ux, uy = separation(X, t, rc0, rc1, Hb[i])
                LT[t], LT[4 + t], LT2[t] = law_terms(law, np.sqrt(ux * ux + uy * uy),
                                                     k[i, t], l0[i, t], lock[t])
        cross = 0.0
        if maxwell:
            # -1/2 C v^2 over the two DE lengths: its l-derivatives join both DE columns
            u1x, u1y = separation(X, 1, rc0, rc1, Hb[i])
            u2x, u2y = separation(X, 2, rc0, rc1, Hb[i])
            l1, l2 = np.sqrt(u1x * u1x + u1y * u1y), np.sqrt(u2x * u2x + u2y * u2y)
            pe, dpe, cross = maxwell_terms(mw[i], r[i], l1, l2)
            V += pe
            LT[5] += dpe
            LT[6] += dpe
            LT2[1] += cross
            LT2[2] += cross
            if order >= 2:
                # g_a = J_a^T e_a: DE_i1 B -> C (slots 2, 3 | 4, 5), DE_i2 D -> E (4, 5 |
                # 7, 8), both with u_theta = r (sin, -cos) on slot 6
                e1x, e1y, e2x, e2y = u1x / l1, u1y / l1, u2x / l2, u2y / l2
                G1[:] = 0.0
                G2[:] = 0.0
                G1[2], G1[3], G1[4], G1[5] = -e1x, -e1y, e1x, e1y
                G2[4], G2[5], G2[7], G2[8] = -e2x, -e2y, e2x, e2y
                G1[6] = e1x * rc1 - e1y * rc0
                G2[6] = e2x * rc1 - e2y * rc0
        for t in literal_unroll(SPRING_KINDS):
            ta, hd = tails[t], heads[t]
            ux, uy = separation(X, t, rc0, rc1, Hb[i])
            ll = np.sqrt(ux * ux + uy * uy)
            if tabled and t < 4:
                V += LT[t]
                dphi = LT[4 + t]
                kk = LT2[t]
            else:
                st = ll - l0[i, t]
                kk = k[i, t]
                V += 0.5 * kk * st * st
                dphi = kk * st
            if order == 0:
                continue
            ex, ey = ux / ll, uy / ll
            fx, fy = dphi * ex, dphi * ey
            if ta >= 0:
                gl[ta] -= fx
                gl[ta + 1] -= fy
            gl[hd] += fx
            gl[hd + 1] += fy
            uthx, uthy = 0.0, 0.0
            if t == 1 or t == 2:
                uthx, uthy = rc1, -rc0          # r (sin, -cos)
                gl[6] += fx * uthx + fy * uthy
                fth0 += fx
                fth1 += fy
            if order < 2:
                continue
            tt = dphi / ll
            a1 = kk - tt
            K00 = a1 * ex * ex + tt
            K01 = a1 * ex * ey
            K11 = a1 * ey * ey + tt
            _add_spring_hessian(Hl, t, ta, hd, K00, K01, K11, uthx, uthy)
        if order >= 2:
            Hl[6, 6] += fth0 * rc0 + fth1 * rc1
            if maxwell:       # the cross term of C(l1 + l2), over slots 2 .. 8
                for a in range(2, 9):
                    for b in range(2, 9):
                        Hl[a, b] += cross * (G1[a] * G2[b] + G2[a] * G1[b])
        if has_frame and kF[i] != 0.0:
            dx, dy = X[9] - HF[i, 0], X[10] - HF[i, 1]
            V += 0.5 * kF[i] * (dx * dx + dy * dy)
            if order >= 1:
                gl[9] += kF[i] * dx
                gl[10] += kF[i] * dy
            if order >= 2:
                Hl[9, 9] += kF[i]
                Hl[10, 10] += kF[i]
        if order >= 1:
            for a in range(N_LOCAL):
                if free_slot(i, N, a):
                    g[base + a] += gl[a]
        if order >= 2 and 0 < i < N - 1:    # interior taxel: every slot free
            for a in range(N_LOCAL):
                for b in range(a, N_LOCAL):
                    bT[base + b, u + a - b] += Hl[a, b]
        elif order >= 2:
            for a in range(N_LOCAL):
                if not free_slot(i, N, a):
                    continue
                for b in range(a, N_LOCAL):
                    if free_slot(i, N, b):
                        bT[base + b, u + a - b] += Hl[a, b]
    if has_gravity:
        for j in range(n):
            V += gg[j] * q[j]
            if order >= 1:
                g[j] += gg[j]
    return V


@jit_borrowed
def _scale(g, bT, s, e_ref, gz, HzT):
    n = g.shape[0]
    u = bT.shape[1] - 1
    for j in range(n):
        gz[j] = g[j] * s[j] / e_ref
        for d in range(u + 1):
            i = j - d
            if i >= 0:
                HzT[j, u - d] = bT[j, u - d] * s[i] * s[j] / e_ref
            else:
                HzT[j, u - d] = 0.0


@jit_borrowed
def _arc_step(q, dq, Hb, q_new):
    """Geometry.step: q + dq with each spacer's move about its bias anchor along the arc."""
    n = q.shape[0]
    for j in range(n):
        q_new[j] = q[j] + dq[j]
    N = Hb.shape[0]
    for i in range(N):
        jx = 9 * i + 2
        ux, uy = q[jx] - Hb[i, 0], q[jx + 1] - Hb[i, 1]
        rho = np.sqrt(ux * ux + uy * uy)
        ex, ey = ux / rho, uy / rho
        dx, dy = dq[jx], dq[jx + 1]
        radial = ex * dx + ey * dy
        wx, wy = ux + dx - radial * ex, uy + dy - radial * ey
        wl = np.sqrt(wx * wx + wy * wy)
        f = (rho + radial) / wl
        q_new[jx] = Hb[i, 0] + f * wx
        q_new[jx + 1] = Hb[i, 1] + f * wy


@jit_borrowed
def _pin(gz, bT, pins, s, e_ref):
    """Hold the coordinates ``pins`` fixed: their scaled gradient entries and their rows and
    columns of the (unscaled, transposed) band become 0, the diagonal a unit scaled
    pivot, so the Newton step leaves them where they are and the rest is the Newton step
    of V restricted to the other coordinates."""
    n = gz.shape[0]
    U = bT.shape[1] - 1
    for t in range(pins.shape[0]):
        m = pins[t]
        gz[m] = 0.0
        for c in range(U):                          # column m: H[i, m], i = m - U + c < m
            bT[m, c] = 0.0
        for j in range(m + 1, min(n, m + U + 1)):   # row m: H[m, j] = bT[j, U + m - j]
            bT[j, U + m - j] = 0.0
        bT[m, U] = e_ref / (s[m] * s[m])            # scaled: exactly 1


@jit_borrowed
def _tangent(q, s, e_ref, k, l0, law, lock, r, Hb, kF, HF, mw, gg, clamp, has_frame,
             has_gravity, gz, Hz, p, q_new, out, g, band, dinv, sc):
    # g, band, dinv: work arrays (see _scratch). Hz: (n, 11) transposed scaled band at q.
    # law, lock: the membrane law's code and Gent's J_m (4,) (Packed); mw: the Maxwell
    # weights (N,) or empty (maxwell_weights).
    n = q.shape[0]
    out[0] = _evaluate(q, k, l0, law, lock, r, Hb, kF, HF, mw, gg, clamp, has_frame,
                       has_gravity, int(2), g, band, sc)
    for j in range(n):
        gz[j] = g[j] * s[j] / e_ref
        p[j] = -gz[j]
    if not cholesky_scaled(band, band, Hz, dinv, s, e_ref, p, sc[SCRATCH_L]):
        return False
    back_solve(band, dinv, p)
    for j in range(n):
        g[j] = s[j] * p[j]                 # the step in q, in the work array g
    _arc_step(q, g, Hb, q_new)
    return True


@jit_inline
def _accepted(V, V_try, gz, p, g_try, s, e_ref, gmax):
    """The fast path's test of a step p (scaled) from a point with energy V, scaled
    gradient gz and largest entry gmax to one with V_try and unscaled gradient g_try:
    V must not rise past its rounding level; the step must give 1e-4 of the decrease
    its quadratic model predicts (p = -A^-1 gz for the factor A of the step: the
    prediction is -gz.p / 2), or, below V's rounding, lower the largest gradient entry.
    False otherwise (and for a V_try that is not finite): the trust region decides."""
    noise = 1e3 * 2.220446049250313e-16 * (abs(V) + e_ref)
    if not (np.isfinite(V_try) and V_try <= V + noise):
        return False
    predicted = 0.0
    for j in range(gz.shape[0]):
        predicted -= 0.5 * gz[j] * p[j]
    if predicted * e_ref <= noise:
        gmax_try = 0.0
        for j in range(gz.shape[0]):
            gmax_try = max(gmax_try, abs(g_try[j] * s[j] / e_ref))
        return gmax_try < gmax
    return (V - V_try) / e_ref >= 1e-4 * predicted


@jit_borrowed
def _newton(q, s, e_ref, norm_scale, tol, max_iter, max_step, k, l0, law, lock, r, Hb, kF, HF,
            mw, gg, clamp, has_frame, has_gravity, pins, gz, Hz, out, g, band, dinv, p, dq,
            q_try, g_try, b_try, sc):
    # Hz: (n, 11) transposed scaled band, filled at the returned point. g .. b_try: work
    # arrays (n,) or (n, 11) (see _scratch), overwritten before they are read; sc: see
    # local_scratch. The band is factorised in place (a smaller working set than a
    # separate factor). pins: indices of coordinates held at their q0 values (see _pin).
    # law, lock: the membrane law's code and Gent's J_m (4,) (Packed; V = inf past locking:
    # NOT_FINITE at q0, a rejected step after it, so the trust region decides); mw: the
    # Maxwell weights (N,) or empty (maxwell_weights: the enthalpy's Hessian may be
    # indefinite past a fold, which hands over to the trust region like any other).
    n = q.shape[0]
    V = _evaluate(q, k, l0, law, lock, r, Hb, kF, HF, mw, gg, clamp, has_frame, has_gravity,
                  int(2), g, band, sc)
    evaluations = 1
    iterations = 0
    status = Status.FALLBACK.value
    pn = np.inf
    out[4] = np.inf
    while True:
        if not np.isfinite(V):
            status = Status.NOT_FINITE.value
            break
        for j in range(n):
            gz[j] = g[j] * s[j] / e_ref
        _pin(gz, band, pins, s, e_ref)
        for j in range(n):
            p[j] = -gz[j]
        if not cholesky_scaled(band, band, Hz, dinv, s, e_ref, p, sc[SCRATCH_L]):
            break                                  # indefinite: the trust region's job
        back_solve(band, dinv, p)                  # p = -(R^T R)^-1 gz (R^-T p on the way)
        pn = 0.0
        p2 = 0.0
        gmax = 0.0
        for j in range(n):
            pn = max(pn, abs(p[j]))
            p2 += p[j] * p[j]
            gmax = max(gmax, abs(gz[j]))
        if not np.isfinite(pn):
            status = Status.NOT_FINITE.value
            break
        if evaluations == 1:
            out[4] = pn                            # the first Newton correction, at q0
        if pn <= tol:
            status = Status.CONVERGED.value
            break
        if iterations >= max_iter or norm_scale * np.sqrt(p2) > max_step:
            break
        iterations += 1
        for j in range(n):
            dq[j] = s[j] * p[j]
        _arc_step(q, dq, Hb, q_try)
        V_try = _evaluate(q_try, k, l0, law, lock, r, Hb, kF, HF, mw, gg, clamp, has_frame,
                          has_gravity, int(2), g_try, b_try, sc)
        evaluations += 1
        for t in range(pins.shape[0]):
            g_try[pins[t]] = 0.0
        if not _accepted(V, V_try, gz, p, g_try, s, e_ref, gmax):
            break                                  # let the trust region decide
        for j in range(n):
            q[j] = q_try[j]
        g, g_try = g_try, g
        V = V_try
        band, b_try = b_try, band
    if status != Status.CONVERGED:  # converged: gz, Hz are those at q; else band may be factorised
        if np.isfinite(V):
            _evaluate(q, k, l0, law, lock, r, Hb, kF, HF, mw, gg, clamp, has_frame,
                      has_gravity, int(2), g, band, sc)
        _scale(g, band, s, e_ref, gz, Hz)
    out[0] = iterations
    out[1] = evaluations
    out[2] = V
    out[3] = pn
    out[5] = 0.0
    for j in range(n):
        out[5] = max(out[5], abs(gz[j]))
    return status


# -- the warm update's small steps (dea_twin/model/activation.py, system.py, twin.py) ------
# One compiled call each where numpy would make three or four tiny reductions.

def bounds(a: np.ndarray) -> tuple[float, float]:
    """(min, max) of a 1-D float array; (nan, nan) when any entry is NaN, (inf, -inf) when
    empty."""
    return _bounds(a) if HAVE_NUMBA else _bounds_numpy(a)


def soften(k: np.ndarray, de_stiffness: np.ndarray, drop: float, a: np.ndarray) -> float:
    """k[:, 1] = k[:, 2] = de_stiffness (1 - drop a), in place (k: (N, 5) C-contiguous);
    returns max(drop a) (nan when any is NaN). MODEL.md section 4."""
    if HAVE_NUMBA:
        return _soften(k, de_stiffness, drop, a)
    worst = float(np.max(drop * a)) if a.size else -np.inf
    k[:, 1] = k[:, 2] = de_stiffness * (1.0 - drop * a)
    return worst


def largest_move(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> float:
    """max_j |a_j - b_j| w_j (0 for empty arrays)."""
    if HAVE_NUMBA:
        return _largest_move(a, b, w)
    return float(np.max(np.abs(a - b) * w, initial=0.0))


def _bounds_numpy(a):
    if not a.size:
        return np.inf, -np.inf
    lo, hi = float(a.min()), float(a.max())
    return lo, hi


@jit_borrowed
def _bounds(a):
    lo, hi = np.inf, -np.inf
    for j in range(a.shape[0]):
        x = a[j]
        if x != x:
            return np.nan, np.nan
        lo = min(lo, x)
        hi = max(hi, x)
    return lo, hi


@jit_borrowed
def _soften(k, de, drop, a):
    worst = -np.inf
    for i in range(a.shape[0]):
        d = drop * a[i]
        if d != d:
            worst = np.nan
        elif not worst != worst:
            worst = max(worst, d)
        ki = de[i] * (1.0 - d)
        k[i, 1] = ki
        k[i, 2] = ki
    return worst


@jit_borrowed
def _largest_move(a, b, w):
    m = 0.0
    for j in range(a.shape[0]):
        m = max(m, abs(a[j] - b[j]) * w[j])
    return m


@jit_borrowed
def _newton_short(q0, q, k, T, mw, s, gg, clamp, pins, e_ref, norm_scale, tol, max_iter,
                  max_step, has_frame, has_gravity, work, Hz):
    """:func:`_newton` from q = q0 (q: the answer), with its constants and work arrays in
    a few arrays (T: see Packed; mw: the Maxwell weights, maxwell_weights; work: see
    _work_layout): the same computation, a third of the arguments to dispatch; out[6] =
    the largest move max_j |q_j - q0_j| / s_j."""
    n = q.shape[0]
    for j in range(n):
        q[j] = q0[j]
    o_out, _, o_sc, size = _work_layout(n)
    W = work[:7 * n].reshape((7, n))
    B = work[7 * n:o_out].reshape((2, n, BANDWIDTH + 1))
    out = work[o_out:o_out + 7]
    sc = work[o_sc:size].reshape((SCRATCH_ROWS, N_LOCAL))
    N = (n + 2) // 9
    l0, r, H, kF, HF, lock = _blocks(T, N)
    status = _newton(q, s, e_ref, norm_scale, tol, max_iter, max_step, k, l0,
                     int(T[T_PER_TAXEL * N + 4]), lock, r, H, kF, HF, mw, gg, clamp, has_frame,
                     has_gravity, pins, W[0], Hz, out, W[1], B[0], W[2], W[3], W[4], W[5], W[6],
                     B[1], sc)
    move = 0.0
    for j in range(n):
        move = max(move, abs(q[j] - q0[j]) / s[j])
    out[6] = move
    return status


@jit_borrowed
def _newton_command(a, C, q0, q, tol, max_iter, max_step, work, Hz):
    """k = the template's stiffness table with its DE columns softened by the activations
    a (:func:`soften`, from the table's own DE column), in the tail of ``work`` (see
    _work), then :func:`_newton_short` with it (no pins); C: of :func:`command_constants`.
    Status.SOFTENED_AWAY without a solve when some drop a_i >= 1."""
    N = a.shape[0]
    n = q.shape[0]
    o = T_PER_TAXEL * N + T_TAIL
    T = C[:o]
    k0 = C[o:o + 5 * N].reshape((N, 5))
    o += 5 * N
    s = C[o:o + n]
    gg = C[o + n:o + 2 * n]
    clamp = C[o + 2 * n:o + 2 * n + 2]
    o += 2 * n + 2
    drop, e_ref, norm_scale = C[o], C[o + 1], C[o + 2]
    has_frame, has_gravity = C[o + 3] != 0.0, C[o + 4] != 0.0
    _, o_k, o_sc, _ = _work_layout(n)
    k = work[o_k:o_sc].reshape((N, 5))
    for i in range(N):
        for t in range(5):
            k[i, t] = k0[i, t]
    if not _soften(k, k0[:, 1], drop, a) < 1.0:
        return Status.SOFTENED_AWAY.value
    # T[:0]: no Maxwell weights (a command softens the DEs by s a: no voltage)
    return _newton_short(q0, q, k, T, T[:0], s, gg, clamp, NO_PINS, e_ref,
                         norm_scale, tol, max_iter, max_step, has_frame, has_gravity, work,
                         Hz)
