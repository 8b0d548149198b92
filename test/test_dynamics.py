"""The time response (MODEL.md 10; dea_twin/model/dynamics.py, integrator/, response.py).

Each test checks against something independent of the integrator: the static solver,
closed forms, a dense scipy.linalg.eigh of a finite-difference Hessian, or MODEL.md's
numbers. Scenes are non-nominal unless the check is defined at the nominal values.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import eigh

import dea_twin
from dea_twin.model import clock, integrator, response
from dea_twin.model.simulate import simulate
from dea_twin.model.dynamics import DynState
from dea_twin.model.errors import CommandError, PullInError, SceneError
from dea_twin.model.geometry import BLOCK
from dea_twin.model.status import Status

from helpers import assert_allclose

SCENE = dict(taxels=3, spacer_mass=0.008, de_stiffness=15000.0, silicone_stiffness=21000.0,
             bias_stiffness=3.0e6, spacer_radius=[0.0022, 0.0025, 0.0028], de_mass=1.5e-5,
             frame_stiffness=50.0)


def twin_of(**keys) -> dea_twin.Twin:
    return dea_twin.Twin(dea_twin.load_scene(None, **{**SCENE, **keys}))


def lumped_mass(scene) -> np.ndarray:
    """M (n,) written again from MODEL.md 10 (not from dynamics.py)."""
    N = scene.n
    m = []
    for i in range(N):
        end = scene.silicone_mass[i] / 2 + scene.de_mass[i] / 2
        r = scene.spacer_radius[i]
        J = (scene.spacer_mass[i] * r * r / 3 + scene.de_mass[i] * r * r
             if scene.spacer_inertia is None else scene.spacer_inertia[i])
        m += [end, end, scene.spacer_mass[i] + scene.de_mass[i],
              scene.spacer_mass[i] + scene.de_mass[i], J, end, end]
        if i < N - 1:
            f = scene.silicone_mass[i] / 2 + scene.silicone_mass[i + 1] / 2
            m += [f, f]
    return np.array(m)


# -- modes ------------------------------------------------------------------------------
def test_modes_at_the_nominal_reference_are_model_md_s():
    twin = dea_twin.Twin(dea_twin.load_scene())
    f = twin.modes().frequencies[:6]
    assert_allclose(f, [104.23, 178.33, 212.62, 377.21, 396.11, 400.29], atol=0.006)


def test_modes_against_dense_eigh_of_a_finite_difference_hessian():
    twin = twin_of(spacer_inertia=[2e-8, 3e-8, 2.5e-8], de_relaxation_strength=0.4)
    twin.update(voltage=[1500.0, 3000.0, 800.0])
    st = twin.state
    scene = twin.scene
    # V + W with the branches relaxed at this state: V from the static energy, W's
    # gradient by central differences of W written here from the points.
    energy = twin.system.energy(st.activation)
    geo = twin.geometry
    k_de = scene.de_stiffness
    g = scene.de_relaxation_strength

    def de_lengths(q):
        return geo.de_lengths(q)

    e = de_lengths(st.q) - scene.de_length[:, None]

    def W(q):
        x = de_lengths(q) - scene.de_length[:, None]
        return 0.5 * float(np.sum(g[:, None] * k_de[:, None] * (x - e) ** 2))

    def grad(q):
        gW = np.empty(q.size)
        for j in range(q.size):
            hj = 1e-7
            d = np.zeros(q.size)
            d[j] = hj
            gW[j] = (W(q + d) - W(q - d)) / (2 * hj)
        return energy.gradient(q) + gW

    n = st.q.size
    K = np.empty((n, n))
    h = 1e-8
    for j in range(n):
        d = np.zeros(n)
        d[j] = h
        K[:, j] = (grad(st.q + d) - grad(st.q - d)) / (2 * h)
    K = 0.5 * (K + K.T)
    w = eigh(K, np.diag(lumped_mass(scene)), eigvals_only=True)
    expected = np.sqrt(w) / (2 * np.pi)
    m = twin.modes()
    assert m.ok
    assert_allclose(m.frequencies, expected, rtol=2e-4)
    # the shapes are M-orthonormal eigenvectors
    M = lumped_mass(scene)
    assert_allclose(m.shapes.T @ (M[:, None] * m.shapes), np.eye(n), atol=1e-8)


# -- the response settles on the static equilibrium ------------------------------------------
def test_step_response_settles_on_the_static_equilibrium():
    keys = dict(dynamics='inertial', mass_damping=400.0, de_damping=1.0, bias_damping=20.0,
                electrode_resistance=2e5)
    twin = twin_of(**keys)
    u = [2500.0, 0.0, 3500.0]
    traj = twin.simulate(np.linspace(0.01, 0.25, 25), voltage=u)
    assert traj.ok, traj.message
    static = twin_of(**keys)
    target = static.update(voltage=u)
    assert target.ok
    dq = np.abs(twin.state.q - target.q)
    dq[4::BLOCK] *= twin.scene.spacer_radius
    assert dq.max() < 1e-9
    assert twin.state.t == pytest.approx(0.25)
    # the DE voltages have charged to the command
    assert_allclose(traj.voltage[-1], u, rtol=1e-9, atol=1e-9)


def test_ring_down_frequency_matches_the_modes():
    twin = twin_of(mass_damping=3.0, gravity=0.0)
    u = [0.0, 3000.0, 0.0]
    target = twin_of(mass_damping=3.0, gravity=0.0)
    target.update(voltage=u)
    f_modes = target.modes().frequencies
    T = 0.4
    t = np.linspace(0, T, 8001)[1:]
    traj = twin.simulate(t, voltage=u, rtol=1e-4)
    assert traj.ok, traj.message
    y = traj.stroke[:, 0] - traj.stroke[-2000:, 0].mean()
    y = y * np.hanning(y.size)
    pad = 16 * y.size
    spec = np.abs(np.fft.rfft(y, pad))
    freq = np.fft.rfftfreq(pad, t[1] - t[0])
    k = int(np.argmax(spec[1:])) + 1
    # parabolic interpolation of the peak
    a, b, c = np.log(spec[k - 1:k + 2])
    peak = freq[k] + 0.5 * (a - c) / (a - 2 * b + c) * (freq[1] - freq[0])
    nearest = f_modes[np.argmin(np.abs(f_modes - peak))]
    assert abs(peak - nearest) < 0.005 * nearest, (peak, nearest)


# -- energy ------------------------------------------------------------------------------------
@pytest.mark.parametrize('scheme', ['trbdf2', 'esdirk4', 'esdirk5'])
def test_undamped_motion_conserves_kinetic_plus_potential_energy(scheme):
    """TR-BDF2 dissipates: T + V decays by about 1.5 rtol per period of the resolved mode
    (docs/DYNAMICS.md). Bound tested: 10 periods at rtol 1e-5 lose < 1 %, and never gain.
    ESDIRK5 (the default) and ESDIRK4 keep T + V within 1e-3 over the 10 periods and gain
    at most 1e-4 between steps (their Hermite output, not the steps)."""
    twin = twin_of(gravity=0.0)
    u = np.array([1000.0, 2000.0, 3000.0])
    twin.update(voltage=u)
    modes = twin.modes()
    d = response.dynamic_system(twin.system)
    y0 = clock.initial_state(twin, d)
    phi = modes.shapes[:, 0]
    amp = 1e-6 / np.max(np.abs(phi[d.stroke_index]))
    y0 = DynState(t=0.0, q=y0.q + amp * phi, v=y0.v, e=y0.e, Q=y0.Q)
    a = d.activation(u)
    E_min = d.potential(twin.state.q, a, y0.e)
    E0 = d.potential(y0.q, a, y0.e) - E_min
    periods = 10 / modes.frequencies[0]
    t = np.linspace(0, periods, 201)[1:]
    opts = integrator.IntegratorOptions(rtol=1e-5, stroke_scale=1e-6, scheme=scheme)
    raw, _ = integrator.integrate(d, y0, t, u, integrator.INERTIAL, opts)
    assert raw.code == integrator.OK
    E = np.array([d.kinetic(raw.v[k]) + d.potential(raw.q[k], a, raw.e[k])
                  for k in range(len(t))]) - E_min
    if scheme == 'trbdf2':
        assert np.all(E <= E0 * (1 + 1e-6))
        assert abs(E[-1] - E0) < 1e-2 * E0
    else:
        assert np.all(E <= E0 * (1 + 1e-4))
        assert np.max(np.abs(E - E0)) < 1e-3 * E0


def test_trapezoidal_rule_keeps_the_energy_an_ideal_step_releases():
    """The comparison scheme (fixed steps resolving the membrane modes) conserves T + V of
    an undamped ideal-source step, where TR-BDF2 damps the modes its step leaves out."""
    twin = twin_of(gravity=0.0)
    u = np.array([3000.0, 0.0, 1500.0])
    d = response.dynamic_system(twin.system)
    y0 = clock.initial_state(twin, d)
    a = d.activation(u)
    E0 = d.potential(y0.q, a, y0.e)
    released = E0 - d.potential(twin_of(gravity=0.0).update(voltage=u).q, a, y0.e)
    t = np.linspace(0, 2e-3, 41)[1:]
    drift = {}
    for scheme in integrator.SCHEMES:
        opts = integrator.IntegratorOptions(first_step=2.5e-6, fixed_step=True, scheme=scheme)
        raw, _ = integrator.integrate(d, y0, t, u, integrator.INERTIAL, opts)
        E = np.array([d.kinetic(raw.v[k]) + d.potential(raw.q[k], a, raw.e[k])
                      for k in range(len(t))])
        drift[scheme] = np.max(np.abs(E - E0)) / released
    assert drift['trapezoidal'] < 1e-4
    assert drift['trbdf2'] > 10 * drift['trapezoidal']


def test_energy_balance_with_damping_relaxation_and_resistance():
    twin = twin_of(dynamics='inertial', mass_damping=80.0, de_damping=0.3, silicone_damping=0.2,
                   bias_damping=5.0, de_relaxation_strength=0.3, de_relaxation_time=0.01,
                   silicone_relaxation_strength=0.2, silicone_relaxation_time=0.02,
                   electrode_resistance=1e6)
    traj = twin.simulate(np.linspace(0, 0.05, 101), voltage=[3000.0, 1000.0, 2000.0], rtol=1e-5)
    assert traj.ok, traj.message
    E = traj.kinetic + traj.potential + traj.dissipated - traj.work
    assert traj.work[-1] < 0 and traj.dissipated[-1] > 0    # work done, energy dissipated
    # the balance closes to 2 % of what was dissipated (1 % measured; it tightens with rtol)
    assert np.max(np.abs(E - E[0])) < 2e-2 * traj.dissipated[-1]


# -- order -----------------------------------------------------------------------------------
@pytest.mark.parametrize('scheme, order', [('trbdf2', 2), ('esdirk4', 4)])
def test_measured_convergence_order(scheme, order):
    """Fixed steps, h halved: the order of TR-BDF2 and ESDIRK4 (at larger h ESDIRK4 shows
    its stage order 2 on the stiff components: order reduction). ESDIRK5, the default,
    has no clean window on this problem (order reduction above h ~ 4e-5, the 1e-13 m
    floor below): its order conditions are checked below, its accuracy against rtol by
    test_rtol_bounds_the_global_stroke_error."""
    twin = twin_of(mass_damping=50.0, electrode_resistance=2e6, de_relaxation_strength=0.2,
                   de_relaxation_time=0.005)
    d = response.dynamic_system(twin.system)
    y0 = clock.initial_state(twin, d)
    u = np.array([0.0, 2000.0, 0.0])
    T = 2e-3
    finals = []
    for h in (4e-5, 2e-5, 1e-5, 5e-6):
        opts = integrator.IntegratorOptions(first_step=h, fixed_step=True, scheme=scheme)
        raw, final = integrator.integrate(d, y0, np.array([T]), u, integrator.INERTIAL, opts)
        assert raw.code == integrator.OK
        finals.append(np.concatenate([final.q[d.stroke_index], final.Q * 1e6]))
    e1 = np.max(np.abs(finals[0] - finals[1]))
    e2 = np.max(np.abs(finals[1] - finals[2]))
    e3 = np.max(np.abs(finals[2] - finals[3]))
    orders = np.log2([e1 / e2, e2 / e3])
    assert np.all(orders > order - 0.2), orders


def test_rtol_bounds_the_global_stroke_error():
    """What rtol buys (docs/DYNAMICS.md): the largest stroke error of a whole ringing step
    response, relative to the largest stroke, stays within 2 rtol at rtol 1e-3 .. 1e-5,
    against scipy's LSODA at rtol 1e-10 on the same equations (it agrees with Radau at
    rtol 1e-10, and with ESDIRK5 at fixed 5 us steps, to 2.4e-8; the local error is
    controlled on every coordinate; controlled on the strokes alone it was ~50 rtol).
    Every segment has its dashpot here, as in config/three_taxel_dynamic.yaml (the
    limits of this bound are in docs/DYNAMICS.md)."""
    from scipy.integrate import solve_ivp
    from dea_twin.bench.dynamics import FirstOrder
    twin = twin_of(mass_damping=30.0, de_damping=0.12, silicone_damping=0.2,
                   bias_damping=10.0, electrode_resistance=1.5e6,
                   de_relaxation_strength=0.15, de_relaxation_time=0.02)
    u = np.array([1500.0, 0.0, 2500.0])
    t = np.linspace(0, 0.03, 31)[1:]
    d = response.dynamic_system(twin.system)
    y0 = clock.initial_state(twin, d)
    fo = FirstOrder(twin, u)
    ref = solve_ivp(fo.f, (0, t[-1]), fo.pack(y0), method='LSODA', t_eval=t, jac=fo.jac,
                    rtol=1e-10, atol=1e-15)
    assert ref.success
    s_ref = ref.y[d.stroke_index].T
    scale = np.max(np.abs(s_ref - y0.q[d.stroke_index]))
    errors = []
    for rtol in (1e-3, 1e-4, 1e-5):
        twin.state = twin.reference
        traj = twin.simulate(t, voltage=u, rtol=rtol)
        assert traj.ok, traj.message
        errors.append(np.max(np.abs(traj.G[:, :, 1] - s_ref)) / scale)
        assert errors[-1] < 2 * rtol, (rtol, errors)
    assert errors[0] > errors[1] > errors[2]


@pytest.mark.parametrize('name', ['trbdf2', 'esdirk3', 'esdirk4', 'esdirk5'])
def test_tableaus_satisfy_their_order_conditions(name):
    """The Butcher conditions of order p (written out here, up to p = 5), row sums = c,
    stiffly accurate (b = last row), one diagonal value, and an embedded estimate of
    order p - 1 (TR-BDF2: its third-order companion) that is not of order p."""
    tab = integrator.TABLEAUS[name]
    A, c = tab.A, tab.c
    b = A[-1]
    assert_allclose(A.sum(axis=1), c, atol=1e-14)
    assert np.all(np.triu(A, 1) == 0) and A[0, 0] == 0
    assert np.allclose(np.diag(A)[1:], A[-1, -1])
    cond = {1: [(b.sum(), 1.0)],
            2: [(b @ c, 1 / 2)],
            3: [(b @ c**2, 1 / 3), (b @ A @ c, 1 / 6)],
            4: [(b @ c**3, 1 / 4), (b @ (c * (A @ c)), 1 / 8), (b @ A @ c**2, 1 / 12),
                (b @ A @ A @ c, 1 / 24)],
            5: [(b @ c**4, 1 / 5), (b @ (c**2 * (A @ c)), 1 / 10), (b @ ((A @ c)**2), 1 / 20),
                (b @ (c * (A @ c**2)), 1 / 15), (b @ A @ c**3, 1 / 20),
                (b @ (c * (A @ A @ c)), 1 / 30), (b @ A @ (c * (A @ c)), 1 / 40),
                (b @ A @ A @ c**2, 1 / 60), (b @ A @ A @ A @ c, 1 / 120)]}
    for p in range(1, tab.order + 1):
        for got, want in cond[p]:
            assert got == pytest.approx(want, abs=1e-12), (p, got, want)
    # the embedded solution b_hat = b - err: order p - 1, not p
    bh = b - tab.err
    assert bh.sum() == pytest.approx(1.0, abs=1e-12)
    low = {2: [bh @ c - 1 / 2], 3: [bh @ c**2 - 1 / 3, bh @ A @ c - 1 / 6],
           4: [bh @ c**3 - 1 / 4, bh @ (c * (A @ c)) - 1 / 8, bh @ A @ c**2 - 1 / 12,
               bh @ A @ A @ c - 1 / 24]}
    p_hat = 3 if name == 'trbdf2' else tab.order - 1     # TR-BDF2's companion is third order
    for p in range(2, p_hat + 1):
        assert_allclose(low[p], 0.0, atol=1e-12)
    if name != 'trbdf2':
        assert max(abs(x) for x in low.get(tab.order, [bh @ c**4 - 1 / 5])) > 1e-6


# -- electrodes and branches against closed forms -----------------------------------------------
def test_rc_charging_matches_its_closed_form_with_the_geometry_held():
    heavy = dict(spacer_mass=1e3, de_mass=1e3, silicone_mass=1e3, gravity=0.0,
                 electrode_resistance=[1e6, 2e6, 5e5])
    twin = twin_of(**heavy)
    C0 = twin.state.capacitance
    R = twin.scene.electrode_resistance
    u = np.array([3000.0, 2000.0, 1000.0])
    t = np.linspace(0, 3e-3, 61)[1:]
    traj = twin.simulate(t, voltage=u, rtol=1e-6)
    assert traj.ok, traj.message
    expected = u * (1 - np.exp(-t[:, None] / (R * C0)))
    assert_allclose(traj.voltage, expected, atol=2e-4 * u.max())
    assert_allclose(traj.current, (u - expected) / R, atol=2e-4 * (u / R).max())


def test_standard_linear_solid_creep_of_one_taxel():
    """Quasi-static creep of one taxel, DE branches only: by the mirror symmetry both
    branches relax alike, so the linearised creep is one exponential with rate
    (1 - kappa) / tau, kappa = dx/de of the quasi-static DE stretch (static solves)."""
    keys = dict(taxels=1, spacer_radius=0.0025, frame_stiffness=0.0, dynamics='quasi_static',
                de_relaxation_strength=0.6, de_relaxation_time=0.05)
    twin = twin_of(**keys)
    d = response.dynamic_system(twin.system)
    a = np.array([0.4])
    x_of = {}

    def solve_at(e):
        energy = d.energy(a, e)
        r = twin.solver.solve(twin.system, energy, twin.state.q, twin.options.replace(tol=1e-12))
        assert r.ok
        return r.x

    e0 = d.relaxed(twin.state.q)                     # relaxed at the reference
    q_inst = solve_at(e0)                            # the instantaneous response
    final = twin_of(**keys).update(activation=a)     # relaxed: the static answer
    e_star = d.relaxed(final.q)
    de = 1e-7
    for sgn in (-1, 1):
        x_of[sgn] = d.relaxed(solve_at(e_star + sgn * de * np.array([[0, 1, 1, 0]])))[0, 1]
    kappa = (x_of[1] - x_of[-1]) / (2 * de)
    rate = (1 - kappa) / twin.scene.de_relaxation_time[0]
    s_inst = q_inst[3] - twin.reference.reference_y[0]
    s_star = final.stroke[0]
    t = np.linspace(0, 0.3, 61)[1:]
    traj = twin.simulate(t, activation=a, rtol=1e-6)
    assert traj.ok, traj.message
    expected = s_star + (s_inst - s_star) * np.exp(-rate * t)
    assert abs(s_inst - s_star) > 1e-7
    assert np.max(np.abs(traj.stroke[:, 0] - expected)) < 0.01 * abs(s_inst - s_star)


def test_a_voltage_above_the_static_pull_in_is_carried_then_pulls_in_as_the_branch_relaxes():
    g, tau, R = 1.0, 0.02, 1e4
    keys = dict(max_voltage=15000.0, de_relaxation_strength=g, de_relaxation_time=tau,
                electrode_resistance=R, mass_damping=200.0, bias_damping=20.0)
    twin = twin_of(**keys)
    s = twin.scene
    sa = 1.4                                             # above the static pull-in (s a = 1)
    u = np.array([0.0, s.full_activation_voltage * np.sqrt(sa / s.activation_drop), 0.0])
    with pytest.raises(PullInError):
        twin.update(voltage=u)                           # the static model refuses it
    before = twin.state
    t = np.linspace(0, 0.04, 401)[1:]
    traj = twin.simulate(t, voltage=u, rtol=1e-4)
    assert not traj.ok and traj.status == Status.PULL_IN and traj.event_taxel == 2
    # crossing of s a = 1 while charging (RC with C ~ its initial value), then the
    # relaxation modulus 1 - s a + g exp(-(t - t_1)/tau) reaches 0
    RC = R * before.capacitance[1]
    v_pull = s.full_activation_voltage / np.sqrt(s.activation_drop)
    t1 = -RC * np.log(1 - v_pull / u[1])
    expected = t1 + tau * np.log(g / (sa - 1))
    assert traj.event_time == pytest.approx(expected, rel=5e-3)
    assert traj.t[-1] <= traj.event_time and len(traj.t) >= 180   # carried until then
    assert np.all(np.isfinite(traj.stroke))
    assert twin.state.t <= traj.event_time
    # without a branch the DE pulls in as s a reaches 1 while it charges
    plain = twin_of(max_voltage=15000.0, electrode_resistance=R, mass_damping=200.0)
    tr = plain.simulate(np.linspace(0, 2e-4, 201)[1:], voltage=u, rtol=1e-5)
    assert not tr.ok and tr.status == Status.PULL_IN
    assert tr.event_time == pytest.approx(t1, rel=1e-2)
    assert np.all(tr.activation[:, 1] * s.activation_drop < 1)
    # R = 0 and no instantaneous stiffness left: refused at once, nothing changes
    twin0 = twin_of(max_voltage=15000.0, de_relaxation_strength=0.1)
    st0 = twin0.state
    with pytest.raises(PullInError):
        twin0.simulate([0.01], voltage=u)
    assert twin0.state is st0


# -- the linearisation -------------------------------------------------------------------------
def test_linearize_dc_gain_equals_finite_differences_of_update():
    twin = twin_of(dynamics='inertial', mass_damping=30.0, de_damping=0.2,
                   electrode_resistance=[1e6, 5e5, 2e6], de_relaxation_strength=0.3,
                   silicone_relaxation_strength=0.1)
    u0 = np.array([2000.0, 2500.0, 1500.0])
    twin.update(voltage=u0)
    ss = twin.linearize()
    n = twin.system.n
    assert ss.A.shape[0] == 2 * n + 12 + 3
    dc = -ss.C @ np.linalg.solve(ss.A, ss.B) + ss.D
    fd = np.empty((3, 3))
    dv = 1.0
    for j in range(3):
        s = []
        for sgn in (1, -1):
            u = u0.copy()
            u[j] += sgn * dv
            st = twin.solve(twin.scene.full_activation_voltage ** -2 * u ** 2, twin.state.q,
                            voltage=u, options=twin.options.replace(tol=1e-13))
            assert st.ok
            s.append(st.stroke)
        fd[:, j] = (s[0] - s[1]) / (2 * dv)
    assert_allclose(dc, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())
    # every pole in the left half-plane (a stable, damped equilibrium)
    assert np.all(np.linalg.eigvals(ss.A).real < 0)


# -- the API: chaining, advance, levels, bad input -------------------------------------------------
def test_simulate_chains_and_advance_agrees():
    keys = dict(mass_damping=100.0, electrode_resistance=5e5)
    a, b = twin_of(**keys), twin_of(**keys)
    u = [1000.0, 3000.0, 0.0]
    a.simulate(np.linspace(0, 0.004, 5)[1:], voltage=u, rtol=1e-6)
    a.simulate([0.002, 0.004], voltage=u, rtol=1e-6)
    for _ in range(8):
        st = b.advance(0.001, voltage=u, rtol=1e-6)
    assert st.ok and st.t == pytest.approx(0.008) and a.state.t == pytest.approx(0.008)
    assert st.velocity is not None and st.charge is not None and st.internal.shape == (3, 4)
    assert np.max(np.abs(a.state.stroke - st.stroke)) < 1e-3 * np.max(np.abs(st.stroke))


def test_a_chain_of_advance_takes_the_steps_of_one_simulate():
    """advance() repeating a command goes on with the integrator's own steps (the twin's
    clock.hold: the last step's end, its rates and the factor are kept; a call ending inside a step
    is interpolated in it): the chain's states equal one simulate over the same times
    (to rounding, but for simulate's last output, where its last step is cut at the end).
    Dropping that memory before every call (every call the full path, its last step cut
    at its end) agrees only to the error control. A new command (also one changed in
    place in the caller's array) is taken at once; bad input still changes nothing."""
    keys = dict(mass_damping=80.0, electrode_resistance=[5e5, 1e6, 2e5],
                de_relaxation_strength=0.2, de_relaxation_time=0.01)
    u = np.array([1500.0, 3000.0, 500.0])
    for dt in (1e-4, 5e-4, 3e-3):
        a, b, c = twin_of(**keys), twin_of(**keys), twin_of(**keys)
        K = int(round(0.012 / dt))
        chain = np.array([a.advance(dt, voltage=u).q for _ in range(K)])
        # simulate past the chain's end: its last step, cut at its end, is not compared
        traj = b.simulate(dt * np.arange(1, K + 1 + int(0.01 / dt)), voltage=u)
        assert traj.ok and a.state.t == pytest.approx(traj.t[K - 1], abs=1e-15)
        scale = np.abs(traj.stroke).max()
        assert_allclose(chain, traj.q[:K], rtol=0, atol=1e-14)   # [m], q ~ 1e-2 m
        fresh = []
        for _ in range(K):
            c.clock.hold = None
            fresh.append(c.advance(dt, voltage=u).stroke)
        assert_allclose(np.array(fresh), traj.stroke[:K], rtol=0, atol=2e-2 * scale)
    assert a.clock.hold.state is a.state                # the fast path was taken
    u[1] = 1000.0                                        # the caller's array, changed in place
    expected, _ = simulate(a, [0.002], voltage=u.copy())            # a is not changed
    sa = a.advance(0.002, voltage=u)
    assert_allclose(sa.stroke, expected.stroke[-1], rtol=0,
                    atol=2e-3 * np.abs(expected.stroke).max())
    assert_allclose(a.state.voltage, [1500.0, 1000.0, 500.0])
    before = a.state
    with pytest.raises(CommandError):
        a.advance(0.001, voltage=[0.0, -5.0, 0.0])
    with pytest.raises(CommandError):
        a.advance(-0.001, voltage=u)
    assert a.state is before


def test_segment_interpolation_is_the_integrator_s_own_output():
    """integrate(..., overshoot=True): the last step ends past the end; the state
    interpolated in it (the Segment called at a time) at an output time equals that output,
    and at its end the final state."""
    twin = twin_of(mass_damping=60.0, electrode_resistance=1e6, de_relaxation_strength=0.3)
    d = response.dynamic_system(twin.system)
    y0 = clock.initial_state(twin, d)
    u = np.array([0.0, 2500.0, 1000.0])
    opts = integrator.IntegratorOptions(rtol=1e-5, stroke_scale=1e-6)
    t_out = np.array([0.0031, 0.0047])
    raw, final = integrator.integrate(d, y0, t_out, u, integrator.INERTIAL, opts, overshoot=True)
    seg = raw.segment
    assert raw.code == integrator.OK and seg is not None
    assert seg.t0 < t_out[-1] <= seg.t1 == final.t
    q, v, e, Q = seg(t_out[-1])
    assert_allclose(q, raw.q[-1], rtol=0, atol=1e-15)
    assert_allclose(v, raw.v[-1], rtol=1e-12, atol=1e-15)
    assert_allclose(Q, raw.Q[-1], rtol=1e-12)
    q1, v1, e1, Q1 = seg(seg.t1)
    assert_allclose(q1, final.q, rtol=0, atol=1e-15)
    assert_allclose(e1, final.e, rtol=0, atol=1e-15)
    # without overshoot the steps end on the last output time
    raw2, final2 = integrator.integrate(d, y0, t_out, u, integrator.INERTIAL, opts)
    assert final2.t == t_out[-1] and raw2.segment is None


def test_trajectory_terms_match_the_system_s_own_functions():
    """The compiled per-output terms (dynamics.outputs) against DynamicSystem's numpy
    capacitance, potential and capacitance_rate, output by output."""
    from dea_twin.model.dynamics import capacitance_rate
    twin = twin_of(dynamics='inertial', mass_damping=60.0, electrode_resistance=[1e6, 0.0, 3e5],
                   de_relaxation_strength=0.3)
    u = np.array([2500.0, 1200.0, 3000.0])
    traj = twin.simulate(np.linspace(0, 0.004, 9), voltage=u)
    assert traj.ok
    d = response.dynamic_system(twin.system)
    for k in range(len(traj.t)):
        C = d.capacitance(traj.q[k])
        assert_allclose(traj.capacitance[k], C, rtol=1e-13)
        v_de = np.where(d.R > 0, traj.charge[k] / C, u)
        assert_allclose(traj.voltage[k], v_de, rtol=1e-12)
        assert traj.potential[k] == pytest.approx(
            d.potential(traj.q[k], d.activation(v_de), traj.internal[k]), rel=1e-12)
        dC = capacitance_rate(d, traj.q[k], traj.velocity[k])
        assert traj.current[k, 1] == pytest.approx(u[1] * dC[1], rel=1e-10, abs=1e-18)
    assert_allclose(traj.G[:, :, 1] - twin.reference.reference_y, traj.stroke, atol=1e-15)


def test_auto_level_and_quasi_static_without_inertia():
    slow = twin_of(dynamics='auto', electrode_resistance=1e11)       # RC ~ 50 s
    fast = twin_of(dynamics='auto', electrode_resistance=1e5)
    assert response.level_of(slow, 1e-4) == 'quasi_static'
    assert response.level_of(fast, 1e-4) == 'inertial'
    traj = slow.simulate([0.0, 0.1, 0.2], voltage=[0.0, 3000.0, 0.0])
    assert traj.ok and traj.level == 'quasi_static' and len(traj.t) == 3
    assert np.all(traj.kinetic == 0)
    assert_allclose(traj.stroke[0], 0.0, atol=1e-15)      # t = 0: the start itself


@pytest.mark.parametrize('key, value', [('de_damping', -1.0), ('mass_damping', -0.1),
                                        ('de_relaxation_time', 0.0),
                                        ('silicone_relaxation_time', -1.0),
                                        ('electrode_resistance', -5.0),
                                        ('dynamics', 'ballistic')])
def test_bad_scene_values_are_refused(key, value):
    with pytest.raises(SceneError, match=key):
        dea_twin.load_scene(None, **{key: value})


@pytest.mark.parametrize('t', [[0.01, 0.005], [0.01, 0.01], [-0.01, 0.01], [0.01, np.nan],
                               [], [0.0]])
def test_bad_times_and_commands_change_nothing(t):
    twin = twin_of(mass_damping=10.0)
    before = twin.state
    with pytest.raises(CommandError):
        twin.simulate(t, voltage=[0.0, 1000.0, 0.0])
    with pytest.raises(CommandError):
        twin.simulate([0.01], voltage=[0.0, 1000.0])
    with pytest.raises(CommandError):
        twin.simulate([0.01], voltage=[0.0, 1000.0, 0.0], rtol=-1.0)
    assert twin.state is before


# -- issue 18 -------------------------------------------------------------------------------
def test_energy_residual_is_the_numerical_damping_of_an_undamped_step():
    # Undamped, ideal source (no dashpot, branch or resistor): K + V is conserved at its
    # value just after the step, V(q0; a) (the static model's energy, energy.py, not the
    # dynamics kernel). The Trajectory's energy_residual is the departure from it.
    from dea_twin.model.activation import effective_de_stiffness
    from dea_twin.model.energy import Energy
    scene = dea_twin.load_scene(None, taxels=2, spacer_mass=0.006, de_stiffness=14000.0)
    for key in ('de_damping', 'silicone_damping', 'bias_damping', 'de_relaxation_strength',
                'electrode_resistance'):
        assert not np.any(getattr(scene, key)), key
    u = np.array([2500.0, 0.0])
    t = np.linspace(0.0, 0.05, 51)
    runs = {}
    for rtol in (1e-4, 1e-6):
        twin = dea_twin.Twin(scene)
        q0 = twin.state.q
        runs[rtol] = traj = twin.simulate(t, voltage=u, rtol=rtol)
        energy = Energy(twin.geometry,
                        effective_de_stiffness((u / scene.full_activation_voltage) ** 2, scene))
        closed = np.array([energy.evaluate(q)[0] for q in traj.q]) + traj.kinetic
        closed -= energy.evaluate(q0)[0]
        assert traj.ok and not np.any(traj.dissipated)
        assert_allclose(traj.energy_residual, closed, atol=1e-12 * traj.kinetic.max())
        assert traj.energy['residual'] is traj.energy_residual
    coarse, fine = runs[1e-4].energy_residual, runs[1e-6].energy_residual
    assert coarse[0] == 0.0
    # the default rtol's numerical damping takes > 10 % of the peak kinetic energy
    # (measured 25 %) while 'dissipated' stays 0; the residual shows it, and it falls
    # with rtol
    assert coarse[-1] < -0.1 * runs[1e-4].kinetic.max()
    assert abs(fine[-1]) < 0.1 * abs(coarse[-1])


def test_one_far_output_time_is_reached():
    # The minimum step was 1e-14 of the end time: simulate([1e15]) set it at 10 s and
    # failed at 1.4 ms ("no step meets the error target").
    twin = twin_of(mass_damping=30.0)
    traj = twin.simulate([1e15], voltage=[0.0, 2000.0, 0.0])
    assert traj.ok, traj.message
    settled = dea_twin.Twin(twin.scene).update(voltage=[0.0, 2000.0, 0.0])
    assert_allclose(traj.stroke[-1], settled.stroke, rtol=1e-4, atol=1e-10)


def test_rtol_has_the_scene_key_s_floor():
    replace = dea_twin.load_scene().replace
    lo = response.KEY_BY_NAME['dynamics_rtol'].bounds[0]
    assert response.RTOL_FLOOR == lo == 1e-9
    twin = twin_of()
    with pytest.raises(CommandError, match=r'rtol=5e-10 must be a number in \[1e-09, 1\)'):
        twin.simulate([1e-3], voltage=[0.0, 1000.0, 0.0], rtol=5e-10)
    with pytest.raises(CommandError, match='rtol=1e-16'):
        twin.advance(1e-3, voltage=[0.0, 1000.0, 0.0], rtol=1e-16)
    with pytest.raises(SceneError, match="'dynamics_rtol': value 5e-10"):
        replace(dynamics_rtol=5e-10)
    assert twin.simulate([1e-3], voltage=[0.0, 1000.0, 0.0], rtol=np.float32(1e-5)).ok


def test_lumped_mass_of_a_scene_is_model_md_s():
    scene = dea_twin.load_scene(None, **SCENE)
    from dea_twin.model.dynamics import lumped_mass as of_scene
    assert_allclose(of_scene(scene), lumped_mass(scene), rtol=1e-15)


def test_massless_scenes_refuse_inertia_and_have_no_modes():
    massless = dict(de_mass=0.0, silicone_mass=0.0, spacer_mass=0.0)
    twin = twin_of(dynamics='inertial', **massless)
    with pytest.raises(SceneError, match='needs every lumped mass > 0'):
        twin.linearize()           # was a StateSpace with 1625 NaN/inf entries
    with pytest.raises(SceneError, match='needs every lumped mass > 0'):
        twin.simulate([1e-3], voltage=[0.0, 1000.0, 0.0])
    with pytest.raises(SceneError, match='needs every lumped mass > 0'):
        response.check_dynamics(twin.scene)
    quasi = twin_of(dynamics='quasi_static', electrode_resistance=1e6, **massless)
    response.check_dynamics(quasi.scene)
    assert np.all(np.isfinite(quasi.linearize().A))
    with pytest.raises(SceneError, match='modes need a lumped mass > 0'):
        twin.modes()               # was scipy's IndexError
    # spacer_inertia > 0 the only mass left: the modes of the rotations alone
    m = twin_of(spacer_inertia=[1e-8, 2e-8, 3e-8], **massless).modes()
    assert m.ok and len(m.frequencies) == 3


def test_a_coordinate_far_lighter_than_the_rest_is_condensed_out_of_the_modes():
    # spacer_inertia 1e-30 kg m^2: eigh(K, M) returned twelve equal negative
    # 'frequencies' (-2.6e5 Hz, "unstable") at a verified minimum. Condensed out, the
    # other modes are those of a light inertia's limit.
    light = twin_of(spacer_inertia=1e-30).modes()
    lighter = twin_of(spacer_inertia=1e-13).modes(count=6)
    assert light.ok and np.all(light.frequencies > 0)
    assert len(light.frequencies) == 25 - 3
    assert_allclose(light.frequencies[:6], lighter.frequencies, rtol=1e-5)


@pytest.mark.parametrize('count', [0, -1, 'a', float('nan'), True, 2.0, None])
def test_modes_count_is_a_whole_number(count):
    twin = twin_of()
    if count is None:
        assert len(twin.modes(count=count).frequencies) == 25
        return
    with pytest.raises(CommandError, match='must be a whole number >= 1'):
        twin.modes(count=count)
    assert len(twin.modes(count=np.int64(2)).frequencies) == 2
