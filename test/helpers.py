"""Shared test helpers: one tolerance helper, seeded RNGs, the equilibrium certificate, a
recording written message by message, and an independent Maxwell enthalpy with its dense
scipy.optimize minimum."""

from __future__ import annotations

import numpy as np
import numpy.testing as npt
from scipy.optimize import minimize

from dea_twin.model.activation import effective_de_stiffness
from dea_twin.model.energy import Energy
from dea_twin.model.linalg import band_to_dense
from dea_twin.model.trust_region import Scaling
from dea_twin.recording.schema import message_definition
from dea_twin.recording.writer import RecordingWriter

RTOL = 1e-7
ATOL = 0.0


def assert_allclose(actual, desired, rtol: float = RTOL, atol: float = ATOL, err_msg: str = ''):
    """The project's one tolerance helper (numpy's, with the project's defaults)."""
    npt.assert_allclose(actual, desired, rtol=rtol, atol=atol, err_msg=err_msg)


def dense_to_band(A: np.ndarray, u: int) -> np.ndarray:
    """LAPACK upper band storage (u + 1, n) of a symmetric band matrix A (n, n): the
    tests' own, written from LAPACK's layout (not the project's band code)."""
    n = A.shape[0]
    ab = np.zeros((u + 1, n))
    for d in range(min(u, n - 1) + 1):
        ab[u - d, d:] = np.diag(A, d)
    return ab


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def energy_of(twin, state) -> Energy:
    """The Energy a state was solved with (its activation folded in; under
    electromechanics 'maxwell' the enthalpy at its DE voltages)."""
    if twin.scene.electromechanics == 'maxwell':
        return twin.system.energy(state.activation, state.voltage)
    return Energy(twin.geometry, effective_de_stiffness(state.activation, twin.scene))


def assert_verified_minimum(twin, state, force_tol: float = 1e-6, dense_limit: int = 400):
    """Independent certificate of a minimum: small gradient, positive-definite Hessian.

    The gradient is re-evaluated here (not taken from the solver) and the
    eigenvalues come from numpy's dense eigvalsh of the scaled Hessian (the solver
    uses banded Cholesky), for n <= dense_limit; above it, from the banded
    eigensolver via the result. The residual force is held to force_tol [N], or, where
    the stiffest spring makes more, to what it makes over 10x the solve's own length
    tolerance (a 7e6 N/m bias spring 1e-12 m from its equilibrium pulls 7e-6 N).
    """
    assert state.ok, state.message
    energy = energy_of(twin, state)
    _, g, band = energy.evaluate(state.q)
    sc = Scaling(energy)
    force = sc.force(sc.gradient(g))
    s = twin.scene
    k_max = max(float(np.max(np.abs(np.asarray(getattr(s, key), dtype=float)), initial=0.0))
                for key in ('de_stiffness', 'silicone_stiffness', 'bias_stiffness',
                            'frame_stiffness'))
    force_tol = max(force_tol, 10.0 * k_max * twin.options.tol * sc.length)
    assert force < force_tol, f'residual force {force:.3g} N (bound {force_tol:.3g} N)'
    if energy.n <= dense_limit:
        lam = np.linalg.eigvalsh(band_to_dense(band * sc.band_scale))[0]
    else:
        lam = state.result.smallest_eigenvalue() / sc.stiffness
    assert lam > 0, f'smallest scaled eigenvalue {lam:.3g} <= 0: not a minimum'
    return lam


class Recording:
    """An MCAP recording under construction with the project's writer (keyword arguments
    go to RecordingWriter): ``write(topic, type, payload, log_ns)`` in any order, the
    channel added at a topic's first message (no offered QoS: no reader here uses it)."""

    def __init__(self, path, **writer):
        self.path = str(path)
        self.w = RecordingWriter(self.path, **writer)
        self.ids: dict[str, int] = {}

    def write(self, topic: str, type_name: str, data: bytes, log_ns: int) -> None:
        if topic not in self.ids:
            self.ids[topic] = self.w.add_channel(topic, type_name, message_definition(type_name),
                                                 [])
        self.w.write(self.ids[topic], data, log_ns)

    def close(self) -> str:
        self.w.close()
        return self.path


# -- an independent Pi, from MODEL.md sections 1-3, 5 and 11 ------------------------------

EPS0 = 8.8541878128e-12


def _segment_energy(law, l, k, l0, J):
    """One membrane segment's energy under a MODEL.md 11 law (lambda = l / l0,
    I = lambda^2 + lambda^-2 - 2), written from the contract, not dea_twin/model/laws.py."""
    if law == 'linear':
        return 0.5 * k * (l - l0) ** 2
    lam = l / l0
    I = lam ** 2 + lam ** -2 - 2.0
    if law == 'neo_hookean':
        return k * l0 ** 2 / 8.0 * I
    if law == 'gent':
        return -k * l0 ** 2 * J / 8.0 * np.log(1.0 - I / J)
    raise ValueError(f'no test law {law!r}')


def maxwell_enthalpy(scene, v):
    """(Pi(x), pack): Pi with x = per taxel [B_x, B_y, G_x, G_y, theta, E_x, E_y] then F_i
    (i < N), written from MODEL.md 1-3, 5 and 11 (state (b) and the anchors of section 2,
    the membrane law of the scene, -1/2 C v^2); pack(points) is x of a State's points.
    Complex arguments pass through (a complex-step derivative)."""
    N = scene.n
    r, lde, ls = scene.spacer_radius, scene.de_length, scene.silicone_length
    kde, ks, kb = scene.de_stiffness, scene.silicone_stiffness, scene.bias_stiffness
    kf = np.asarray(scene.frame_stiffness, float)
    law, Jde, Js = scene.membrane_model, scene.de_locking, scene.silicone_locking
    g = scene.gravity
    L = float(np.sum(2 * ls + 2 * lde + 2 * r))
    d = scene.prestretch
    # state (b): 4N segments in series, one tension (the linear flat pre-stretch, MODEL.md 11)
    seg_k = np.column_stack([ks, kde, kde, ks]).ravel()
    T = d / np.sum(1.0 / seg_k)
    lb = np.column_stack([ls, lde, lde, ls]) + T / np.column_stack([ks, kde, kde, ks])
    x_a = 0.0
    Hx, HF = [], []
    for i in range(N):
        Hx.append(x_a + lb[i, 0] + lb[i, 1] + r[i])
        x_a += lb[i, 0] + lb[i, 1] + 2 * r[i] + lb[i, 2] + lb[i, 3]
        HF.append(x_a)
    H = np.column_stack([Hx, np.full(N, -scene.bias_anchor_depth)])
    HF = np.column_stack([HF, np.zeros(N)])
    eps = EPS0 * scene.relative_permittivity
    A0 = np.pi * ((r + lde) ** 2 - r ** 2)

    def norm(u):
        return np.sqrt(u[0] ** 2 + u[1] ** 2)

    def unpack(x):
        blocks = x[:7 * N].reshape(N, 7)
        F = list(x[7 * N:].reshape(N - 1, 2)) + [np.array([L + d, 0.0])]
        return blocks, F

    def pi(x):
        blocks, F = unpack(x)
        total = 0.0
        A_pt = np.array([0.0, 0.0])
        for i in range(N):
            B, G, th, E = blocks[i, 0:2], blocks[i, 2:4], blocks[i, 4], blocks[i, 5:7]
            c = np.array([np.cos(th), np.sin(th)])
            C, D = G - r[i] * c, G + r[i] * c
            l1, l2 = norm(C - B), norm(E - D)
            s1, s2 = norm(B - A_pt), norm(F[i] - E)
            total += scene.spacer_mass[i] * g * G[1]
            total += (_segment_energy(law, l1, kde[i], lde[i], Jde)
                      + _segment_energy(law, l2, kde[i], lde[i], Jde))
            total += scene.de_mass[i] * g * ((C[1] + B[1]) / 2 + (D[1] + E[1]) / 2)
            total += (_segment_energy(law, s1, ks[i], ls[i], Js)
                      + _segment_energy(law, s2, ks[i], ls[i], Js))
            total += scene.silicone_mass[i] * g * ((B[1] + A_pt[1]) / 2 + (E[1] + F[i][1]) / 2)
            total += 0.5 * kb[i] * (norm(G - H[i]) - scene.bias_free_length[i]) ** 2
            if i < N - 1:
                total += 0.5 * kf[i] * np.sum((F[i] - HF[i]) ** 2)
            lw = 0.5 * (l1 + l2)
            A = np.pi * ((r[i] + lw) ** 2 - r[i] ** 2)
            total -= 0.5 * eps * A ** 2 / (scene.de_thickness[i] * A0[i]) * v[i] ** 2
            A_pt = F[i]
        return total

    def pack(points):
        x = np.column_stack([points.B, points.G, points.theta, points.E]).ravel()
        return np.concatenate([x, points.F[:-1].ravel()])

    return pi, pack


def central_differences(f, q, h):
    """Central differences of f (n,) -> (m,) or scalar at q, step h (n,): (n, m)."""
    cols = []
    for j in range(q.size):
        e = np.zeros_like(q)
        e[j] = h[j]
        cols.append((np.asarray(f(q + e)) - np.asarray(f(q - e))) / (2 * h[j]))
    return np.array(cols)


def dense_maxwell_minimum(scene, v, start_points, e_ref: float = 19600.0 * 1e-4):
    """The spacer centres G (N, 2) [m] of the minimum of :func:`maxwell_enthalpy` at DE
    voltages v (N,) [V], by dense scipy.optimize (trust-exact, complex-step gradient,
    differenced Hessian) from start_points (a State's points, not the answer), certified
    here: scaled gradient < 1e-8, Hessian positive definite."""
    pi, pack = maxwell_enthalpy(scene, v)
    x0 = pack(start_points)
    s = np.where(np.arange(x0.size) % 7 == 4, 1.0, 1e-2)
    s[7 * scene.n:] = 1e-2

    def f(z):
        return pi(z * s) / e_ref

    def jac(z, h=1e-20):            # complex step: exact to rounding
        out = np.empty(z.size)
        for j in range(z.size):
            zc = z.astype(complex)
            zc[j] += 1j * h
            out[j] = f(zc).imag / h
        return out

    def hess(z, h=1e-6):
        return 0.5 * (lambda M: M + M.T)(central_differences(jac, z, np.full(z.size, h)))

    z = minimize(f, x0 / s, jac=jac, hess=hess, method='trust-exact',
                 options={'gtol': 1e-12, 'maxiter': 500}).x
    for _ in range(4):              # dense Newton polish (trust-exact can stall near 1e-8)
        gz = jac(z)
        if np.max(np.abs(gz)) < 1e-11:
            break
        z = z - np.linalg.solve(hess(z), gz)
    assert np.max(np.abs(jac(z))) < 1e-8     # scaled: ~2e-7 N
    assert np.linalg.eigvalsh(hess(z))[0] > 0
    return (z * s)[:7 * scene.n].reshape(-1, 7)[:, 2:4]
