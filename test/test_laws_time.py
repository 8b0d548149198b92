"""The segment laws of MODEL.md 11 in time (the compiled fold of dea_twin/model/dynamics_kernels.py).

Checked against the numpy statics with the laws (Energy._laws, dea_twin/model/laws.py:
tested against finite differences in test_laws.py), which Twin.update uses with the
trust region for these laws: a damped step settles on its static minimum; the compiled
potential and stiffness equal the numpy Energy's value and Hessian; Gent near locking
never gives a NaN. Scenes are non-default (per-taxel radii, branches, dashpots, frame
springs).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import dea_twin
from dea_twin.model import integrator
from dea_twin.model.energy import Energy
from dea_twin.model.errors import SceneError
from dea_twin.model.linalg import band_to_dense

from helpers import assert_allclose

SCENE = dict(taxels=3, spacer_mass=0.008, de_stiffness=15000.0, silicone_stiffness=21000.0,
             bias_stiffness=3.0e6, spacer_radius=[0.0022, 0.0025, 0.0028], de_mass=1.5e-5,
             frame_stiffness=50.0, de_locking=3.0, silicone_locking=5.0)
VOLTAGE = [3000.0, 4200.0, 1800.0]
DAMPED = dict(mass_damping=250.0, de_damping=0.4, silicone_damping=0.2,
              electrode_resistance=[1.0e6, 0.0, 3.0e6], de_relaxation_strength=0.3,
              de_relaxation_time=0.01)


def twin_of(**keys) -> dea_twin.Twin:
    return dea_twin.Twin(dea_twin.load_scene(None, **{**SCENE, **keys}))


@pytest.mark.parametrize('law', ['neo_hookean', 'gent', 'tension_only'])
def test_damped_step_settles_on_the_numpy_static_minimum(law):
    twin = twin_of(membrane_model=law, **DAMPED)
    traj = twin.simulate([0.1, 0.4], voltage=VOLTAGE, rtol=1e-8)
    assert traj.ok, traj.message
    static = twin_of(membrane_model=law, **DAMPED)
    st = static.update(voltage=VOLTAGE)
    assert st.ok, st.result.message
    assert_allclose(traj.q[-1], st.q, rtol=0, atol=1e-9)
    # the law is read: the linear springs settle elsewhere (not for tension_only, whose
    # taut strips are the linear springs)
    lin = twin_of(**DAMPED).update(voltage=VOLTAGE)
    if law != 'tension_only':
        assert np.max(np.abs(lin.q - st.q)) > 1e-7


@pytest.mark.parametrize('law', ['neo_hookean', 'gent'])
def test_compiled_potential_and_stiffness_are_the_numpy_energy_s(law):
    """No branch (W = 0): the compiled V and its Hessian at a stretched, activated state
    against the numpy Energy of the same law and activations."""
    twin = twin_of(membrane_model=law)
    st = twin.update(voltage=VOLTAGE)
    dsys = twin.clock.dynamic
    a = st.activation
    q = st.q + 1e-5 * np.sin(np.arange(dsys.n))        # off the equilibrium
    e = dsys.relaxed(q)
    k = dsys.k0.copy()
    k[:, 1:3] *= (1.0 - twin.scene.activation_drop * a)[:, None]
    E = Energy(twin.geometry, k[:, 1:3])
    V, _, band = E.evaluate(q)
    assert_allclose(dsys.potential(q, a, e), V, rtol=1e-12)
    K = dsys.stiffness(q, a, e)
    assert_allclose(K, band_to_dense(band), rtol=0, atol=1e-9 * np.max(np.abs(K)))
    assert twin.modes(count=2).ok


def test_maxwell_with_a_law_at_zero_voltage_is_the_stiffness_drop_exactly():
    runs = []
    start = None
    for em in ('maxwell', 'stiffness_drop'):
        twin = twin_of(membrane_model='gent', electromechanics=em, **DAMPED)
        if start is None:
            start = twin.state.q.copy()
            start[twin.clock.dynamic.stroke_index] += 3e-6
        twin.state = replace(twin.state, q=start.copy())
        runs.append(twin.simulate(np.linspace(0, 0.005, 11), voltage=[0.0] * 3, rtol=1e-7))
    a, b = runs
    assert a.ok and b.ok
    np.testing.assert_array_equal(a.q, b.q)
    assert np.max(np.abs(a.q[-1] - a.q[0])) > 1e-8


J_NEAR = 0.04      # the DE's I is 0.62 J at this reference, and rings to 0.8 J at 5 kV


def _near_locking_twin():
    # J just above the DE's invariant at the reference: a softening step with little
    # damping rings it towards locking
    return twin_of(membrane_model='gent', de_locking=J_NEAR, mass_damping=20.0)


def test_gent_near_locking_never_gives_nan():
    twin = _near_locking_twin()
    dsys = twin.clock.dynamic
    L = dsys.lengths(twin.state.q)
    lam = L[:, 1:3] / dsys.l0[:, 1:3]
    I = lam**2 + lam**-2 - 2
    assert np.max(I) / J_NEAR > 0.5                      # near locking already
    traj = twin.simulate(np.linspace(0, 0.02, 41), voltage=[5000.0, 5000.0, 5000.0],
                         rtol=1e-6)
    for name in ('q', 'velocity', 'charge', 'potential', 'work', 'dissipated'):
        assert np.all(np.isfinite(getattr(traj, name))), name
    L = np.array([dsys.lengths(q) for q in traj.q])
    lam = L[..., 1:3] / dsys.l0[:, 1:3]
    I = lam**2 + lam**-2 - 2
    assert np.max(I) > 0.75 * J_NEAR                  # it went nearer
    assert np.all(I < J_NEAR)                         # never at or past locking
    assert traj.ok or traj.status.name in ('STEP_FAILED', 'PULL_IN'), traj.message


def test_a_stage_landing_past_locking_is_rejected_not_taken():
    """A first step far too long (ten times the ringing period) from a step command: its
    stage Newton starts far from the answer; whatever it meets, no output is NaN and no
    state past locking is accepted."""
    twin = _near_locking_twin()
    dsys = twin.clock.dynamic
    from dea_twin.model.clock import initial_state
    y0 = initial_state(twin, dsys)
    opts = integrator.IntegratorOptions(rtol=1e-6, stroke_scale=1e-5, first_step=0.05)
    raw, final = integrator.integrate(dsys, y0, np.array([0.002, 0.01]),
                                      np.full(3, 5000.0), integrator.INERTIAL, opts)
    assert np.all(np.isfinite(raw.q)) and np.all(np.isfinite(final.q))
    for q in list(raw.q) + [final.q]:
        lam = dsys.lengths(q)[:, 1:3] / dsys.l0[:, 1:3]
        assert np.all(lam**2 + lam**-2 - 2 < J_NEAR)


def test_bistable_bias_is_still_refused_with_its_message():
    twin = twin_of(bias_model='bistable')
    with pytest.raises(SceneError, match='bistable'):
        twin.simulate([0.001], voltage=VOLTAGE)


# -- the laws in the compiled statics (kernels._evaluate, the compiled Newton) -------
@pytest.mark.parametrize('law', ['neo_hookean', 'gent'])
def test_compiled_energy_of_a_law_is_the_numpy_energy_to_rounding(law):
    from dea_twin.model import kernels
    twin = twin_of(membrane_model=law)
    st = twin.update(voltage=VOLTAGE)
    E = twin.system.energy(st.activation)
    assert kernels.supports(E)
    q = st.q + 2e-5 * np.cos(np.arange(len(st.q)))
    fast = E.evaluate(q)
    old = kernels.set_backend('numpy')
    try:
        slow = E.evaluate(q)
    finally:
        kernels.set_backend(old)
    assert_allclose(fast[0], slow[0], rtol=1e-13)
    assert_allclose(fast[1], slow[1], rtol=0, atol=1e-11 * np.max(np.abs(slow[1])))
    assert_allclose(fast[2], slow[2], rtol=0, atol=1e-11 * np.max(np.abs(slow[2])))
    # past Gent's locking the compiled energy is +inf, never a number
    if law == 'gent':
        far = st.q.copy()
        far[twin.clock.dynamic.stroke_index] += 0.02
        assert fast[0] < np.inf and E.evaluate(far, 0)[0] == np.inf


@pytest.mark.parametrize('law', ['neo_hookean', 'gent'])
def test_update_with_a_law_takes_the_compiled_newton_and_the_trust_region_s_answer(
        law, monkeypatch):
    from dea_twin.model import kernels
    from dea_twin.model.status import Status
    twin = twin_of(membrane_model=law)
    twin.update(voltage=[1000.0, 2000.0, 500.0])
    seen = []
    solve = kernels.newton_solve_command

    def spy(*args, **kw):
        out = solve(*args, **kw)
        seen.append(out[0])
        return out
    monkeypatch.setattr(kernels, 'newton_solve_command', spy)
    st = twin.update(voltage=VOLTAGE)                 # a warm update
    assert st.ok
    assert seen and seen[-1] == Status.CONVERGED     # the compiled fast path answered
    monkeypatch.undo()
    old = kernels.set_backend('numpy')
    try:
        ref = twin_of(membrane_model=law)
        ref.update(voltage=[1000.0, 2000.0, 500.0])
        slow = ref.update(voltage=VOLTAGE)           # the trust region on the numpy energy
    finally:
        kernels.set_backend(old)
    assert slow.ok
    assert_allclose(st.q, slow.q, rtol=0, atol=1e-12)


def test_a_segment_past_locking_gives_the_stage_no_tension_to_take():
    """The compiled fold (what every stage solves with) flags a Gent segment past its
    locking stretch (returns False, NaN stiffness: the stage is NOT_FINITE and its step
    cut) and takes one just short of it; a configuration past locking has V = +inf and
    no stiffness (modes refuse it with SceneError)."""
    from dea_twin.model import dynamics_kernels as kern
    from dea_twin.model.laws import locking_stretch
    twin = _near_locking_twin()
    dsys = twin.clock.dynamic
    P = dsys.packed()
    N = dsys.N
    out = [np.empty((N, 5)), np.empty((N, 5)), np.empty((N, 5)), np.empty(N)]
    lock = float(locking_stretch(J_NEAR))
    L = dsys.lengths(twin.state.q)
    for factor, finite in ((1.0 - 1e-6, True), (1.0 + 1e-9, False), (1.5, False)):
        L2 = L.copy()
        L2[1, 1] = dsys.l0[1, 1] * lock * factor
        ok = kern.fold(L2, np.zeros(N), np.zeros((N, 4)), 0.0, P, *out)
        assert ok == finite
        assert np.isfinite(out[0][1, 1]) == finite
        assert np.all(np.isfinite(np.delete(out[0].reshape(-1), 5 + 1)))
    q = twin.state.q.copy()
    q[dsys.stroke_index[1]] += 0.01                # spacer 2 lifted 1 cm: its DEs locked
    e = dsys.relaxed(twin.state.q)
    assert dsys.potential(q, np.zeros(N), e) == np.inf
    with pytest.raises(SceneError, match='locking'):
        dsys.stiffness(q, np.zeros(N), e)
