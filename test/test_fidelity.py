"""Fidelity levels (dea_twin/model/fidelity.py) and the compiled fast path."""

import numpy as np
import pytest
from helpers import assert_allclose, assert_verified_minimum

from dea_twin.model import fidelity, kernels
from dea_twin.model.scene import load_scene
from dea_twin.model.trust_region import minimize
from dea_twin.model.status import Status
from dea_twin.model.twin import Twin
from dea_twin.model.activation import effective_de_stiffness
from dea_twin.model.energy import Energy

A2 = [0.0, 1.0, 0.0]


@pytest.fixture(scope='module')
def full_twin():
    return Twin(load_scene(None))


def test_fidelity_is_a_scene_key():
    assert load_scene(None).fidelity == 'full'
    assert load_scene(None, fidelity='auto').fidelity == 'auto'
    with pytest.raises(Exception, match='fidelity'):
        load_scene(None, fidelity='fast')


def test_full_equals_trust_region_solver(full_twin):
    s = full_twin.solve(np.array(A2), full_twin.reference.q)
    assert s.ok
    assert_verified_minimum(full_twin, s)
    energy = Energy(full_twin.geometry, effective_de_stiffness(np.array(A2), full_twin.scene))
    r = minimize(energy, full_twin.reference.q, tol=1e-12)
    assert_allclose(s.q, r.x, rtol=0, atol=1e-12)


def test_linear_is_flagged_and_never_becomes_the_state():
    twin = Twin(load_scene(None, fidelity='linear'))
    ref = twin.state
    s = twin.update(activation=A2)
    assert not s.ok and not s.converged
    assert s.status == fidelity.LINEARISED
    assert twin.state is ref                       # the twin keeps the verified state
    # a tangent step is close to, but not, the equilibrium
    full = Twin(load_scene(None)).update(activation=A2)
    err = np.max(np.abs(s.G - full.G))
    assert 0 < err < 1e-5
    # the same command as the equilibrium: no step needed, verified
    same = twin.solve(np.zeros(3), twin.reference.q)
    assert same.ok and same.status == 0


def test_reduced_within_claimed_tolerance_or_flagged():
    loose = Twin(load_scene(None, fidelity='reduced', solver_tolerance=1e-3))
    tight = Twin(load_scene(None, fidelity='reduced', solver_tolerance=1e-12))
    full = Twin(load_scene(None, solver_tolerance=1e-12)).update(activation=A2)
    s = loose.update(activation=A2)
    assert s.ok          # gravity's shift (5e-5 L_ref) is below 1e-3 L_ref: certified for the full model
    L = float(np.mean(loose.scene.de_length))
    assert np.max(np.abs(s.G - full.G)) < 1e-3 * L
    t = tight.update(activation=A2)
    assert not t.ok and t.status == fidelity.REDUCED_UNVERIFIED
    assert t.result.error_estimate > 1e-12 * L


def test_auto_chooses_reduced_only_when_provably_within_tol():
    loose = Twin(load_scene(None, fidelity='auto', solver_tolerance=1e-3))
    tight = Twin(load_scene(None, fidelity='auto', solver_tolerance=1e-12))
    assert fidelity.choose(loose.system, loose.reference.q, 1e-3) == 'reduced'
    assert fidelity.choose(tight.system, tight.reference.q, 1e-12) == 'full'
    for twin in (loose, tight):
        s = twin.update(activation=A2)
        assert s.ok
    no_g = Twin(load_scene(None, fidelity='auto', gravity=0.0))
    assert fidelity.gravity_shift(no_g.system, no_g.reference.q) == 0.0
    assert fidelity.choose(no_g.system, no_g.reference.q, no_g.options.tol) == 'reduced'


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba not installed')
def test_fast_path_falls_back_on_hard_starts():
    """From the flat state (b) the Hessian is indefinite: the fast path must hand over."""
    twin = Twin(load_scene(None))
    energy = Energy(twin.geometry, effective_de_stiffness(np.zeros(3), twin.scene))
    m = fidelity._model(twin.geometry, energy)
    status = kernels.newton_solve(energy, twin.geometry.q_flat, m.s, m.energy, m.norm_scale,
                                  1e-10, 100, 0.25)[0]
    assert status != Status.CONVERGED
    r = fidelity.solve_full(energy, twin.reference.q, tol=1e-10, max_iter=100, max_step=0.25)
    assert r.ok and r.error_estimate <= 1e-10 * m.length


def test_fast_path_reports_first_correction_like_minimize(full_twin):
    """Twin's snap-through detection compares the move with the first Newton correction."""
    energy = Energy(full_twin.geometry, effective_de_stiffness(np.array(A2), full_twin.scene))
    q0 = full_twin.reference.q
    fast = fidelity.solve_full(energy, q0, tol=1e-10, max_iter=100, max_step=0.25)
    slow = minimize(energy, q0, tol=1e-10)
    if hasattr(slow, 'first_correction'):
        assert_allclose(fast.first_correction, slow.first_correction, rtol=1e-6)
        assert fast.indefinite_steps == 0


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba is not installed')
@pytest.mark.parametrize('n_taxels', [1, 3, 7])
def test_linear_step_same_on_both_backends(n_taxels):
    """The compiled tangent step is the numpy/LAPACK one: same point, Hessian and flags."""
    scene = load_scene(None, taxels=n_taxels)
    twin = Twin(scene)
    a = np.zeros(n_taxels)
    a[n_taxels // 2] = 1.0
    energy = Energy(twin.geometry, effective_de_stiffness(a, scene))
    q0 = twin.reference.q
    compiled = fidelity.solve_linear(energy, q0, tol=1e-10)
    old = kernels.set_backend('numpy')
    try:
        reference = fidelity.solve_linear(Energy(twin.geometry, effective_de_stiffness(a, scene)),
                                          q0, tol=1e-10)
    finally:
        kernels.set_backend(old)
    assert compiled.status == reference.status == fidelity.LINEARISED
    assert_allclose(compiled.x, reference.x, rtol=0, atol=1e-14)
    assert_allclose(compiled.hessian, reference.hessian, rtol=1e-12, atol=1e-12)
    assert_allclose(compiled.first_correction, reference.first_correction, rtol=1e-10)
    assert_allclose(compiled.energy, reference.energy, rtol=1e-13)


def test_mirror_pins_only_for_mirror_symmetric_scenes_and_commands():
    def pins(scene, a):
        twin = Twin(scene)
        return fidelity.mirror_pins(Energy(twin.geometry, effective_de_stiffness(
            np.asarray(a, float), scene))).tolist()
    nominal = load_scene(None)
    assert pins(nominal, [0, 1, 0]) == [9 * 1 + 4]          # theta of the middle spacer
    assert pins(nominal, [0.3, 0, 0.3]) == [9 * 1 + 4]
    assert pins(nominal, [1, 0, 0]) == []                    # the command breaks the mirror
    assert pins(load_scene(None, taxels=4), [0, 0, 0, 0]) == []          # even N: no middle
    assert pins(load_scene(None, de_length=[0.01, 0.01, 0.011]), [0, 0, 0]) == []
    assert pins(load_scene(None, taxels=5, frame_stiffness=[1.0, 2.0, 2.0, 1.0]),
                [0, 0, 1, 0, 0]) == [9 * 2 + 4]
    assert pins(load_scene(None, taxels=5, frame_stiffness=[1.0, 2.0, 3.0, 1.0]),
                [0, 0, 1, 0, 0]) == []


def test_mirror_rotation_is_held_at_zero_and_certified():
    """The pinned rotation is exact by symmetry: the full model agrees to its tolerance."""
    scene = load_scene(None, fidelity='reduced', gravity=0.0)
    s = Twin(scene).update(activation=A2)
    full = Twin(load_scene(None, gravity=0.0)).update(activation=A2)
    assert s.ok, s.message
    assert 'rotation held at 0' in s.message
    assert s.theta[1] == 0.0                                     # pinned, exactly
    assert abs(full.theta[1]) < 1e-12                            # what the full model gives
    assert_allclose(s.q, full.q, rtol=0, atol=1e-12)
    assert_verified_minimum(Twin(load_scene(None, gravity=0.0)), s)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba is not installed')
def test_pinned_newton_holds_the_pin_and_minimises_the_rest(full_twin):
    """A pin also where no symmetry fixes it: held at its start value, every other
    gradient entry driven to the tolerance, the pinned-off Hessian positive definite."""
    a = np.array([1.0, 0.0, 0.0])
    energy = Energy(full_twin.geometry, effective_de_stiffness(a, full_twin.scene))
    m = fidelity._model(full_twin.geometry, energy)
    q0 = full_twin.reference.q.copy()
    pin = np.array([9 + 4], dtype=np.int64)
    q0[pin] = 0.01
    r = fidelity.solve_full(energy, q0, tol=1e-12, max_iter=100, max_step=0.25, pins=pin)
    assert r.ok
    assert r.x[pin[0]] == 0.01
    gz = energy.gradient(r.x) * m.s / m.energy
    free = np.ones(energy.n, bool)
    free[pin] = False
    assert np.max(np.abs(gz[free])) < 1e-9
    assert abs(gz[pin[0]]) > 1e-6            # the pin holds against a real torque


def test_mirror_pin_only_from_the_symmetric_branch_and_on_the_compiled_path():
    """A pin must not move the twin to another branch: from an asymmetric start the
    rotation is solved, not held; and only the compiled kernel holds pins."""
    twin = Twin(load_scene(None, fidelity='reduced', gravity=0.0))
    twin.update(activation=[1.0, 0.0, 0.0])                # the middle spacer tilts
    s = twin.update(activation=A2)
    assert s.ok and 'rotation held' not in s.message
    again = twin.update(activation=A2)                     # now on the symmetric branch
    assert again.ok and 'rotation held at 0' in again.message and again.theta[1] == 0.0
    energy = Energy(twin.geometry, effective_de_stiffness(np.array(A2), twin.scene))
    assert len(fidelity.mirror_pins(energy)) == 1
    old = kernels.set_backend('numpy')
    try:
        assert len(fidelity.mirror_pins(energy)) == 0
        numpy_state = twin.update(activation=A2)
        assert numpy_state.ok and 'rotation held' not in numpy_state.message
    finally:
        kernels.set_backend(old)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba is not installed')
def test_warm_update_makes_its_energy_once_in_the_compiled_call(monkeypatch):
    """The warm update's hot path: one compiled call (the stiffness table of the command,
    the Newton steps and the move from the start), no Energy built in Python
    (System.energy is not called), the move not measured again (Twin._adopt's
    largest_move is not called), and the same state, bitwise, as solve_full of the
    Energy that System.energy builds."""
    import dea_twin.model.twin as twin_module
    from dea_twin.model.system import System
    twin = Twin(load_scene(None, de_stiffness=[1.9e4, 2.1e4, 2.0e4], activation_drop=0.3))
    q0 = twin.state.q.copy()
    a = np.array([0.2, 0.9, 0.4])
    energy = twin.system.energy(a)
    m = fidelity._model(twin.geometry, energy)
    o = twin.options
    plain = fidelity.solve_full(energy, q0, tol=o.tol, max_iter=o.max_iter, max_step=o.max_step)
    calls = {'energy': 0, 'compiled': 0, 'move': 0}
    real_energy, real_compiled = System.energy, kernels.newton_solve_command
    real_move = twin_module.largest_move

    def counted_move(*args):
        calls['move'] += 1
        return real_move(*args)

    def counted_energy(self, *args, **kw):
        calls['energy'] += 1
        return real_energy(self, *args, **kw)

    def counted_compiled(*args, **kw):
        calls['compiled'] += 1
        return real_compiled(*args, **kw)

    monkeypatch.setattr(System, 'energy', counted_energy)
    monkeypatch.setattr(kernels, 'newton_solve_command', counted_compiled)
    monkeypatch.setattr(twin_module, 'largest_move', counted_move)
    s = twin.update(activation=a)
    assert calls == {'energy': 0, 'compiled': 1, 'move': 0}
    arc = twin._move_scale[0]
    assert_allclose(s.result.moved, real_move(s.q, q0, arc), rtol=1e-12)
    assert s.ok and s.result.error_estimate <= o.tol * m.length
    assert np.array_equal(s.q, plain.x) and np.array_equal(s.result.hessian, plain.hessian)
    assert (s.iterations, s.result.evaluations) == (plain.iterations, plain.evaluations)
    assert s.result.error_estimate == plain.error_estimate


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba is not installed')
def test_command_solve_refuses_like_system_energy():
    """solve_command raises what System.energy raises (a pull-in named by taxel, a wrong
    shape), before any solve."""
    from dea_twin.model.errors import PullInError
    twin = Twin(load_scene(None, activation_drop=0.5))
    o = twin.options
    q0 = twin.state.q.copy()
    for bad, error, words in ((np.array([0.0, 0.0, 2.0]), PullInError, 'taxel 3'),
                              (np.array([0.0, 1.0]), ValueError, 'shape')):
        with pytest.raises(error, match=words):
            fidelity.solve_command(twin.system, bad, None, q0, tol=o.tol,
                                   max_iter=o.max_iter, max_step=o.max_step)
    assert np.array_equal(twin.state.q, q0)


@pytest.mark.parametrize('tol', [1e-10, 1e-12])
def test_long_warm_step_is_the_reference_minimum(tol):
    """A full activation of the middle taxel from state (c), the compiled path's longest
    warm step: a verified minimum
    within tol of the trust-region solver's answer to 1e-14 on the numpy backend."""
    twin = Twin(load_scene(None, solver_tolerance=tol))
    a = np.array(A2)
    energy = Energy(twin.geometry, effective_de_stiffness(a, twin.scene))
    m = fidelity._model(twin.geometry, energy)
    old = kernels.set_backend('numpy')
    try:
        ref = minimize(energy, twin.reference.q, tol=1e-14, max_iter=300)
    finally:
        kernels.set_backend(old)
    assert ref.ok
    for command in (a, np.zeros(3), a):          # there, back to (c), there again
        s = twin.update(activation=command)
        assert s.ok and s.result.error_estimate <= tol * m.length
        assert_verified_minimum(twin, s)
    # In units of L_ref, rotations as the arc r theta (the units of the certificate).
    assert_allclose(s.q / m.s, ref.x / m.s, rtol=0, atol=10 * tol)
    assert_allclose(twin.update(activation=np.zeros(3)).q / m.s, twin.reference.q / m.s,
                    rtol=0, atol=10 * tol)
