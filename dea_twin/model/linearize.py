"""A twin linearised about its state: scipy.signal.StateSpace, voltages -> strokes.

    sys = twin.linearize()              # inputs u (N,) [V], outputs strokes (N,) [m]

The states are q, q' (the inertial level), the Maxwell branches e_j with g > 0 and
the charges Q_i of every electrode with R > 0 (MODEL.md 10); the level is the one a
simulation would run at (dea_twin/model/response.py). Under electromechanics 'maxwell'
(MODEL.md 11) the input acts through the electrode force -1/2 v^2 grad C (v = u where
R = 0, Q / C where R > 0) instead of the stiffness drop: the system the stepper
integrates (dea_twin/model/integrator/stage.py).
"""

from __future__ import annotations

import numpy as np

from .modes import operating_point
from .response import check_rtol, level_code, level_of


def linearize(twin):
    """scipy.signal.StateSpace from the electrode voltages u (N,) [V] to the strokes (N,) [m]
    about the twin's state. States: q (n), q' (n), e_j of every branch with g > 0, Q_i of
    every electrode with R > 0 (in that order; ``quasi_static`` leaves q, q' out: q
    follows e and Q through K). D = 0."""
    from scipy.signal import StateSpace
    dsys = twin.clock.dynamic
    s = twin.scene
    y, a, u = operating_point(twin, dsys)
    n, N = dsys.n, dsys.N
    K = dsys.stiffness(y.q, a, y.e)
    Gl = dsys.length_gradients(y.q)                           # (N, 5, n)
    L = dsys.lengths(y.q)
    x = L - dsys.l0
    C = dsys.capacitance(y.q)
    v_de = dsys.de_voltage(y.q, y.Q, u)
    Vf, drop = s.full_activation_voltage, s.activation_drop
    r = s.spacer_radius
    lbar = 0.5 * (L[:, 1] + L[:, 2])
    A_ = np.pi * (2 * r * lbar + lbar**2)
    dC_dl = dsys.capk * 2 * A_ * np.pi * (2 * r + 2 * lbar)
    gradC = (dC_dl[:, None] * 0.5 * (Gl[:, 1] + Gl[:, 2]))    # (N, n)
    if dsys.maxwell:
        dF_da = np.zeros((N, n))              # no stiffness drop: the force is -1/2 v^2 grad C
    elif dsys.law == 'linear':
        dF_da = -drop * np.einsum('it,it,itj->ij', dsys.k0[:, 1:3], x[:, 1:3], Gl[:, 1:3])
    else:
        dF_da = -drop * np.einsum('it,itj->ij', dsys.de_tension(y.q), Gl[:, 1:3])  # (N, n)
    br = [(i, t) for i in range(N) for t in range(4) if dsys.gk[i, t] > 0]
    ch = [i for i in range(N) if dsys.R[i] > 0]
    nb, nc = len(br), len(ch)
    Fe = np.zeros((n, nb))
    for k, (i, t) in enumerate(br):
        Fe[:, k] = -dsys.gk[i, t] * Gl[i, t]
    FQ = np.zeros((n, nc))
    Bu_q = np.zeros((n, N))                                    # dF/du where R = 0
    Kt = K.copy()
    for k, i in enumerate(ch):
        if dsys.maxwell:
            # F = -1/2 (Q / C)^2 grad C: dF/dQ = -(v / C) grad C, and at fixed Q the
            # stiffness K (v held) gains v^2 / C grad C grad C^T
            FQ[:, k] = -v_de[i] / C[i] * gradC[i]
            Kt += v_de[i]**2 / C[i] * np.outer(gradC[i], gradC[i])
            continue
        FQ[:, k] = dF_da[i] * 2 * v_de[i] / (Vf**2 * C[i])
        # a = (Q / (C Vf))^2 at fixed Q: da/dq = -2 a / C grad C
        Kt += np.outer(dF_da[i], -2 * a[i] / C[i] * gradC[i])
    for i in range(N):
        if dsys.R[i] == 0:
            Bu_q[:, i] = (-u[i] * gradC[i] if dsys.maxwell
                          else dF_da[i] * 2 * u[i] / Vf**2)
    # internal rows: e' = (grad l . q - e) / tau; Q' = (u - Q / C + Q / C^2 grad C . q) / R
    Eq = np.array([Gl[i, t] / dsys.tau[i, t] for i, t in br]).reshape(nb, n)
    Ee = -np.diag([1 / dsys.tau[i, t] for i, t in br]).reshape(nb, nb)
    Cq = np.array([y.Q[i] / C[i]**2 * gradC[i] / dsys.R[i] for i in ch]).reshape(nc, n)
    Cc = -np.diag([1 / (dsys.R[i] * C[i]) for i in ch]).reshape(nc, nc)
    Bc = np.zeros((nc, N))
    for k, i in enumerate(ch):
        Bc[k, i] = 1 / dsys.R[i]
    out = np.zeros((N, n))
    out[np.arange(N), dsys.stroke_index] = 1.0
    level = level_of(twin, check_rtol(None, s))
    level_code(level, dsys)        # inertial needs every mass > 0 (1 / M), as simulate does
    if level == 'quasi_static':
        # q = -Kt^-1 (Fe e + FQ Q + Bu_q u): eliminate q.
        Ki = np.linalg.inv(Kt)
        Se, SQ, Su = -Ki @ Fe, -Ki @ FQ, -Ki @ Bu_q
        A = np.block([[Eq @ Se + Ee, Eq @ SQ], [Cq @ Se, Cq @ SQ + Cc]])
        B = np.vstack([Eq @ Su, Cq @ Su + Bc])
        Cm = np.hstack([out @ Se, out @ SQ])
        Dm = out @ Su
        return StateSpace(A, B, Cm, Dm)
    Minv = 1.0 / dsys.mass
    D = dsys.damping_matrix(y.q)
    Z = np.zeros
    A = np.block([
        [Z((n, n)), np.eye(n), Z((n, nb)), Z((n, nc))],
        [-Minv[:, None] * Kt, -Minv[:, None] * D, -Minv[:, None] * Fe, -Minv[:, None] * FQ],
        [Eq, Z((nb, n)), Ee, Z((nb, nc))],
        [Cq, Z((nc, n)), Z((nc, nb)), Cc]])
    B = np.vstack([Z((n, N)), -Minv[:, None] * Bu_q, Z((nb, N)), Bc])
    Cm = np.hstack([out, Z((N, n + nb + nc))])
    return StateSpace(A, B, Cm, np.zeros((N, N)))
