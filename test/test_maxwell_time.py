"""electromechanics 'maxwell' in time (MODEL.md 10 and 11): the electrode force +1/2 v^2 dC/dq.

Every reference is written here from MODEL.md's formulas (the geometry of section 1,
state (b) and the anchors of section 2, V of section 3, C of section 5, the enthalpy
Pi = V - sum 1/2 C v^2 and the RC of section 10), never from dea_twin's statics or
dynamics: a dense scipy.optimize minimisation of Pi, and a stiff scipy.integrate.solve_ivp
(Radau) of the same equations of motion. Scenes are non-default throughout (per-taxel
voltages, R > 0 and R = 0 in one scene, dashpots, frame springs, gravity).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize

import dea_twin
from dea_twin.model.errors import SceneError

from helpers import assert_allclose

EPS0 = 8.8541878128e-12
SCENE = dict(taxels=3, spacer_mass=0.008, de_stiffness=15000.0, silicone_stiffness=21000.0,
             bias_stiffness=3.0e6, spacer_radius=[0.0022, 0.0025, 0.0028], de_mass=1.5e-5,
             frame_stiffness=50.0, de_thickness=[4.0e-5, 3.0e-5, 5.0e-5],
             relative_permittivity=4.0, electromechanics='maxwell')
VOLTAGE = [3500.0, 4800.0, 2500.0]


def twin_of(**keys) -> dea_twin.Twin:
    return dea_twin.Twin(dea_twin.load_scene(None, **{**SCENE, **keys}))


class Pi:
    """MODEL.md 1-5 and 11 for one scene, in numpy, vectorised over leading axes of q
    (..., n) and complex-safe (so gradients are complex-step derivatives, exact to
    rounding)."""

    def __init__(self, scene):
        s = self.s = scene
        N = self.N = s.n
        self.n = 9 * N - 2
        k = np.column_stack([s.silicone_stiffness, s.de_stiffness, s.de_stiffness,
                             s.silicone_stiffness])
        l0 = np.column_stack([s.silicone_length, s.de_length, s.de_length, s.silicone_length])
        self.k, self.l0 = k, l0
        # state (b): one tension through the 4N segments in series (MODEL.md 2)
        L = float(np.sum(2 * s.silicone_length + 2 * s.de_length + 2 * s.spacer_radius))
        T = s.prestretch / np.sum(1.0 / k)
        lb = l0 + T / k
        x, Gx, Fx = 0.0, [], []
        for i in range(N):
            x += lb[i, 0] + lb[i, 1] + s.spacer_radius[i]
            Gx.append(x)
            x += s.spacer_radius[i] + lb[i, 2] + lb[i, 3]
            Fx.append(x)
        assert abs(x - (L + s.prestretch)) < 1e-12
        self.clamp = L + s.prestretch
        self.H = np.column_stack([Gx, np.full(N, -s.bias_anchor_depth)])
        self.HF = np.column_stack([Fx, np.zeros(N)])
        A0 = np.pi * ((s.spacer_radius + s.de_length) ** 2 - s.spacer_radius ** 2)
        self.capc = EPS0 * s.relative_permittivity / (s.de_thickness * A0)

    def points(self, q):
        """A, B, G, theta, E, F of every taxel (each (..., N, 2) or (..., N))."""
        N = self.N
        full = np.concatenate([q, np.zeros(q.shape[:-1] + (2,), dtype=q.dtype)], axis=-1)
        blk = full.reshape(q.shape[:-1] + (N, 9))
        B, G, th, E = blk[..., 0:2], blk[..., 2:4], blk[..., 4], blk[..., 5:7]
        F = blk[..., 7:9].copy()
        F[..., N - 1, 0] = self.clamp
        F[..., N - 1, 1] = 0.0
        A = np.concatenate([np.zeros_like(F[..., :1, :]), F[..., :-1, :]], axis=-2)
        return A, B, G, th, E, F

    def lengths(self, q):
        """(..., N, 5) l_S1, l_DE1, l_DE2, l_S2, l_B."""
        A, B, G, th, E, F = self.points(q)
        r = self.s.spacer_radius
        c = np.stack([np.cos(th), np.sin(th)], axis=-1) * r[:, None]
        C, D = G - c, G + c

        def norm(u):
            return np.sqrt(u[..., 0] ** 2 + u[..., 1] ** 2)
        return np.stack([norm(B - A), norm(C - B), norm(E - D), norm(F - E),
                         norm(G - self.H)], axis=-1)

    def capacitance(self, q):
        """(..., N) C_i = eps A^2 / (z0 A0) of MODEL.md 5."""
        L = self.lengths(q)
        lbar = 0.5 * (L[..., 1] + L[..., 2])
        r = self.s.spacer_radius
        A = np.pi * ((r + lbar) ** 2 - r * r)
        return self.capc * A * A

    def V(self, q):
        s = self.s
        L = self.lengths(q)
        V = np.sum(0.5 * self.k * (L[..., :4] - self.l0) ** 2, axis=(-1, -2))
        V = V + np.sum(0.5 * s.bias_stiffness * (L[..., 4] - s.bias_free_length) ** 2, axis=-1)
        A, B, G, th, E, F = self.points(q)
        dF = F[..., :-1, :] - self.HF[:-1]
        V = V + np.sum(0.5 * s.frame_stiffness * (dF[..., 0] ** 2 + dF[..., 1] ** 2), axis=-1)
        g = s.gravity
        # C_y + D_y = 2 G_y
        V = V + g * np.sum(s.spacer_mass * G[..., 1]
                           + s.de_mass * (B[..., 1] + E[..., 1] + 2 * G[..., 1]) / 2
                           + s.silicone_mass * (B[..., 1] + A[..., 1] + E[..., 1] + F[..., 1]) / 2,
                           axis=-1)
        return V

    def enthalpy(self, q, v):
        return self.V(q) - np.sum(0.5 * self.capacitance(q) * np.asarray(v) ** 2, axis=-1)

    def grad(self, f, q, h=1e-30):
        """The complex-step gradient (..., n) of a real function f of q (..., n)."""
        n = q.shape[-1]
        Z = q[..., None, :] + 1j * h * np.eye(n)
        return np.imag(f(Z)) / h

    def jacobian(self, f, q, h=1e-30):
        """(..., m, n) of a vector function f (..., m) by complex steps."""
        n = q.shape[-1]
        Z = q[..., None, :] + 1j * h * np.eye(n)
        return np.moveaxis(np.imag(f(Z)) / h, -2, -1)


def static_minimum(pi: Pi, v, q0):
    """The minimum of Pi at DE voltages v, by a dense scipy.optimize minimisation (trust
    region with the exact gradient and a difference Hessian of it), then Newton polish."""
    v = np.asarray(v, float)

    def f(q):
        return float(pi.enthalpy(q, v))

    def g(q):
        return pi.grad(lambda Z: pi.enthalpy(Z, v), q)

    def H(q, d=1e-8):
        n = q.shape[0]
        M = np.empty((n, n))
        for j in range(n):
            e = np.zeros(n)
            e[j] = d
            M[:, j] = (g(q + e) - g(q - e)) / (2 * d)
        return 0.5 * (M + M.T)

    res = minimize(f, q0, jac=g, hess=H, method='trust-exact', options={'gtol': 1e-10})
    q = res.x
    for _ in range(4):
        q = q - np.linalg.solve(H(q), g(q))
    assert np.max(np.abs(g(q))) < 1e-7
    assert np.linalg.eigvalsh(H(q))[0] > 0          # a minimum, not a saddle
    return q


def test_damped_step_settles_on_the_minimum_of_the_enthalpy():
    twin = twin_of(mass_damping=250.0, de_damping=0.4, silicone_damping=0.2,
                   electrode_resistance=[2.0e6, 0.0, 5.0e5], de_relaxation_strength=0.3,
                   de_relaxation_time=0.01)
    ref = twin.state.q.copy()
    traj = twin.simulate([0.1, 0.4], voltage=VOLTAGE, rtol=1e-8)
    assert traj.ok, traj.message
    pi = Pi(twin.scene)
    q_star = static_minimum(pi, VOLTAGE, ref)
    # the answer moved (a dropped electrode force would leave it at the reference)
    assert np.max(np.abs(q_star - ref)[twin.clock.dynamic.stroke_index]) > 1e-7
    assert_allclose(traj.q[-1], q_star, rtol=0, atol=1e-9)
    # the charges settled on C(q*) v (R > 0), the DE voltages on the command
    assert_allclose(traj.voltage[-1], VOLTAGE, rtol=1e-9)


def test_maxwell_at_zero_voltage_is_the_stiffness_drop_exactly():
    keys = dict(mass_damping=40.0, de_damping=0.3, electrode_resistance=[1.0e6, 0.0, 3.0e6],
                silicone_relaxation_strength=0.5, silicone_relaxation_time=0.002)
    t = np.linspace(0.0, 0.01, 21)
    runs = []
    start = None
    for em in ('maxwell', 'stiffness_drop'):
        twin = twin_of(electromechanics=em, **keys)
        if start is None:
            # one start off the equilibrium for both, so that something moves at v = 0
            start = twin.state.q.copy()
            start[twin.clock.dynamic.stroke_index] += 2e-6
        twin.state = replace(twin.state, q=start.copy())
        runs.append(twin.simulate(t, voltage=[0.0, 0.0, 0.0], rtol=1e-7))
    a, b = runs
    assert a.ok and b.ok
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.charge, b.charge)
    np.testing.assert_array_equal(a.potential, b.potential)
    assert np.max(np.abs(a.stroke[-1] - a.stroke[0])) > 1e-8


def _ode(pi: Pi, scene, u):
    """The equations of motion of MODEL.md 10 with the Maxwell force, written out:
    y = (q, q', Q) with M q'' + D(q) q' + grad V - 1/2 v^2 grad C = 0, R Q' = u - Q / C."""
    from dea_twin.model.dynamics import lumped_mass
    M = lumped_mass(scene)            # checked against MODEL.md in test_dynamics.py
    n, N = pi.n, pi.N
    R = scene.electrode_resistance
    c = np.column_stack([scene.silicone_damping, scene.de_damping, scene.de_damping,
                         scene.silicone_damping, scene.bias_damping])
    alpha = scene.mass_damping
    u = np.asarray(u, float)

    def rhs(t, y):
        q, w, Q = y[:n], y[n:2 * n], y[2 * n:]
        C = pi.capacitance(q)
        v = np.where(R > 0, Q / C, u)
        gV = pi.grad(pi.V, q)
        gC = pi.jacobian(pi.capacitance, q)          # (N, n)
        Gl = pi.jacobian(lambda Z: pi.lengths(Z).reshape(Z.shape[:-1] + (5 * N,)), q)
        rate = Gl @ w                                  # (5N,) segment length rates
        F = gV - 0.5 * (v ** 2) @ gC + Gl.T @ (c.reshape(-1) * rate) + alpha * M * w
        dQ = np.where(R > 0, (u - Q / C) / np.where(R > 0, R, 1.0), 0.0)
        return np.concatenate([w, -F / M, dQ])
    return rhs


def test_step_response_against_a_stiff_solve_ivp_of_the_same_equations():
    twin = twin_of(mass_damping=60.0, de_damping=0.3, electrode_resistance=[4.0e6, 0.0, 1.0e7])
    s = twin.scene
    pi = Pi(s)
    t = np.linspace(0.0, 0.004, 9)[1:]
    traj = twin.simulate(t, voltage=VOLTAGE, rtol=1e-9)
    assert traj.ok, traj.message
    n = pi.n
    q0 = dea_twin.Twin(s).state.q
    y0 = np.concatenate([q0, np.zeros(n), np.zeros(s.n)])
    sol = solve_ivp(_ode(pi, s, VOLTAGE), (0.0, t[-1]), y0, method='Radau', t_eval=t,
                    rtol=1e-10, atol=np.concatenate([np.full(n, 1e-14), np.full(n, 1e-11),
                                                     np.full(s.n, 1e-18)]))
    assert sol.success, sol.message
    idx = twin.clock.dynamic.stroke_index
    ref_stroke = sol.y[idx].T - (q0[idx])
    got = traj.q[:, idx] - q0[idx]
    scale = np.max(np.abs(ref_stroke))
    assert scale > 1e-7                            # it moved
    assert_allclose(got, ref_stroke, rtol=0, atol=2e-5 * scale)
    # the charges of the resistive electrodes likewise
    assert_allclose(traj.charge[:, [0, 2]], sol.y[2 * n:][[0, 2]].T, rtol=1e-5)


def test_modes_and_linearize_describe_the_stepper_s_system():
    """modes at a Maxwell state: K = Hess Pi (v held) against the dense Hessian of the
    test's Pi; linearize's DC gain from u to the strokes against a small static step of
    the test's minimisation."""
    keys = dict(mass_damping=100.0, de_damping=0.3, electrode_resistance=[0.0, 2.0e6, 0.0])
    twin = twin_of(**keys)
    traj = twin.simulate([0.3], voltage=VOLTAGE, rtol=1e-8)
    assert traj.ok
    pi = Pi(twin.scene)
    q = twin.state.q
    dsys = twin.clock.dynamic
    a = (np.array(VOLTAGE) / twin.scene.full_activation_voltage) ** 2
    K = dsys.stiffness(q, a, twin.state.internal)

    def g(z):
        return pi.grad(lambda Z: pi.enthalpy(Z, VOLTAGE), z)
    d = 1e-8
    Kd = np.column_stack([(g(q + d * e) - g(q - d * e)) / (2 * d) for e in np.eye(pi.n)])
    assert_allclose(K, 0.5 * (Kd + Kd.T), rtol=0, atol=1e-6 * np.max(np.abs(Kd)))
    from scipy.linalg import eigh
    w = eigh(0.5 * (Kd + Kd.T), np.diag(dsys.mass), eigvals_only=True)
    f = np.sqrt(w[:3]) / (2 * np.pi)
    assert_allclose(twin.modes(count=3).frequencies, f, rtol=1e-6)
    # DC gain of linearize: d stroke / d u_j = -C K^-1 B at s = 0
    ss = twin.linearize()
    gain = ss.D - ss.C @ np.linalg.solve(ss.A, ss.B)
    du = 20.0
    for j in range(3):
        v2 = np.array(VOLTAGE)
        v2[j] += du
        q2 = static_minimum(pi, v2, q)
        v1 = np.array(VOLTAGE)
        v1[j] -= du
        q1 = static_minimum(pi, v1, q)
        dstroke = (q2 - q1)[dsys.stroke_index] / (2 * du)
        assert_allclose(gain[:, j], dstroke, rtol=1e-3, atol=1e-4 * np.max(np.abs(dstroke)))


def test_tension_only_with_maxwell_is_refused_in_time():
    twin = twin_of(membrane_model='tension_only')
    with pytest.raises(SceneError, match="tension_only.*maxwell"):
        twin.simulate([0.001], voltage=VOLTAGE)


def test_quasi_static_charging_settles_on_the_minimum_of_the_enthalpy():
    """dynamics quasi_static (M = D = 0): q follows the minimum of Pi at the DE voltages
    Q / C while every electrode charges through its R; settled, Q = C v = C u."""
    twin = twin_of(dynamics='quasi_static', electrode_resistance=[2.0e6, 4.0e6, 1.0e6])
    ref = twin.state.q.copy()
    traj = twin.simulate([0.005, 0.1], voltage=VOLTAGE, rtol=1e-8)
    assert traj.ok and traj.level == 'quasi_static', traj.message
    q_star = static_minimum(Pi(twin.scene), VOLTAGE, ref)
    assert_allclose(traj.q[-1], q_star, rtol=0, atol=1e-9)
    # the work of the electrode force on the mechanics went into V (no dissipation
    # without dashpots or branches): work = V(end) - V(start)
    assert_allclose(traj.work[-1] - traj.work[0], traj.potential[-1] - traj.potential[0],
                    rtol=1e-6)


def test_undamped_energy_balance_with_the_electrode_work():
    """No damping, no branches, R = 0: the electrode force's work on the mechanics is
    int 1/2 u^2 dC = 1/2 u^2 (C(t) - C(0)) in closed form at the held u, and T + V - work
    is conserved up to the scheme's numerical damping (MODEL.md 10's check with the
    Maxwell force; the stiffness drop's test is in test_dynamics.py)."""
    twin = twin_of()
    pi = Pi(twin.scene)
    q0 = twin.state.q.copy()
    traj = twin.simulate(np.linspace(0, 0.01, 21)[1:], voltage=VOLTAGE, rtol=1e-8)
    assert traj.ok, traj.message
    u2 = np.array(VOLTAGE) ** 2
    closed = 0.5 * (pi.capacitance(traj.q) - pi.capacitance(q0)) @ u2
    assert np.max(np.abs(closed)) > 1e-6
    # at the last output (a step's end) exactly the closed form; between, the dense
    # output's interpolation
    assert_allclose(traj.work[-1], closed[-1], rtol=1e-10)
    assert_allclose(traj.work, closed, rtol=0, atol=1e-5 * np.max(np.abs(closed)))
    assert_allclose(traj.potential - traj.potential[0] + traj.kinetic - traj.kinetic[0],
                    pi.V(traj.q) - pi.V(traj.q[0]) + traj.kinetic - traj.kinetic[0],
                    rtol=0, atol=1e-9 * np.max(np.abs(closed)))
    assert np.max(np.abs(traj.energy_residual)) < 1e-3 * np.max(traj.kinetic)
