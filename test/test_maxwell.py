"""The Maxwell coupling and breakdown in the statics (MODEL.md 11): electromechanics 'maxwell'.

Oracles: central differences of the enthalpy's own value (gradient) and gradient
(Hessian), on non-default voltages and laws; the old model itself at v = 0; an
equilibrium of Pi written here from MODEL.md sections 1-3 and 5 (not dea_twin's
energy) and minimised by dense scipy.optimize; a bisection on the smallest eigenvalue
of the dense Hessian (numpy.linalg.eigvalsh) for the fold that ``trace`` reports; the
DE field v A / (z0 A0) computed here from the state's points for the breakdown rule.
"""

import numpy as np
import pytest

from dea_twin import load_scene
from dea_twin.model import kernels
from dea_twin.model.continuation import PULL_IN, trace
from dea_twin.model.energy import Energy
from dea_twin.model.errors import CommandError, SceneError
from dea_twin.model.geometry import BLOCK, Q_BX, Q_EX, Q_TH
from dea_twin.model.linalg import band_to_dense
from dea_twin.model.sensing import capacitance
from dea_twin.model.status import Status
from dea_twin.model.twin import Twin

from helpers import central_differences as _fd, dense_maxwell_minimum

# A film thinner than nominal (the coupling 2.5x stronger), a frame and unequal taxels.
BASE = dict(electromechanics='maxwell', de_thickness=2.0e-5, frame_stiffness=[40.0, 90.0],
            spacer_radius=[0.0025, 0.0022, 0.0028], max_voltage=8000.0)
VOLTS = np.array([2500.0, 4700.0, 1300.0])
# A soft-bias scene whose voltage branch of taxel 2 folds (pull-in) below max_voltage.
SOFT = dict(electromechanics='maxwell', bias_stiffness=300.0, de_stiffness=2000.0,
            max_voltage=30000.0)


def _scene(**over):
    return load_scene(None, **{**BASE, **over})


def _steps(twin):
    h = np.full(twin.system.n, 1e-7)
    h[Q_TH::BLOCK] = 1e-5
    return h


@pytest.mark.parametrize('law', ['linear', 'neo_hookean', 'gent'])
def test_enthalpy_gradient_and_hessian_against_differences(law):
    twin = Twin(_scene(membrane_model=law, de_locking=6.0))
    rng = np.random.default_rng(7)
    q = twin.reference.q + 2e-5 * rng.standard_normal(twin.system.n)
    h = _steps(twin)
    for v in (VOLTS, np.array([6100.0, 800.0, 3900.0])):
        e = twin.system.energy(np.zeros(3), voltage=v)
        assert e.voltage is not None and kernels.supports(e)    # the compiled kernel's
        V, g, band = e.evaluate(q)
        H = band_to_dense(band)
        g_fd = _fd(e.value, q, h)
        H_fd = _fd(e.gradient, q, h)
        np.testing.assert_allclose(g, g_fd, rtol=1e-6, atol=1e-7 * np.max(np.abs(g)))
        np.testing.assert_allclose(H, H_fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(H)))
        # The electrical part alone (the bias springs' 1e7 N/m would hide it above):
        # against differences of the electrical gradient, and far from zero.
        e0 = twin.system.energy(np.zeros(3))
        H_el = H - band_to_dense(e0.hessian_band(q))
        H_el_fd = _fd(lambda x: e.gradient(x) - e0.gradient(x), q, h)
        np.testing.assert_allclose(H_el, H_el_fd, rtol=1e-5, atol=1e-5 * np.max(np.abs(H_el)))
        assert np.max(np.abs(H_el)) > 1.0          # N/m
        # The DE_i1-DE_i2 cross term is in: B_i and E_i meet in no element of V, only
        # in C_i(l_i1 + l_i2).
        for i in range(3):
            b, x = BLOCK * i + Q_BX, BLOCK * i + Q_EX
            assert H_el[b, x] == H[b, x] and abs(H[b, x]) > 1e-3 * np.max(np.abs(H_el))
        # The value: -1/2 sum C v^2 below V, C the sensing module's capacitance.
        C = capacitance(twin.scene, twin.geometry.de_lengths(q, twin.geometry.points(q)))
        V0 = twin.system.energy(np.zeros(3)).value(q)
        assert V == pytest.approx(V0 - 0.5 * np.sum(C * v**2), rel=1e-12, abs=1e-15)


def test_maxwell_at_zero_voltage_is_the_old_model_exactly():
    old = Twin(_scene(electromechanics='stiffness_drop'))
    new = Twin(_scene())
    np.testing.assert_array_equal(new.reference.q, old.reference.q)
    q = old.reference.q + 1e-5
    for a in (np.zeros(3), None):
        e_new = new.system.energy(np.zeros(3), voltage=None if a is None else np.zeros(3))
        e_old = old.system.energy(np.zeros(3))
        assert e_new.voltage is None
        for x, y in zip(e_new.evaluate(q), e_old.evaluate(q)):
            np.testing.assert_array_equal(x, y)
    # An explicit zero voltage on the numpy path: the same numbers as the old numpy path.
    prev = kernels.set_backend('numpy')
    try:
        e_zero = Energy(new.geometry, old.system.energy(np.zeros(3)).k[:, 1:3],
                        voltage=np.zeros(3))
        for x, y in zip(e_zero.evaluate(q), old.system.energy(np.zeros(3)).evaluate(q)):
            np.testing.assert_array_equal(x, y)
    finally:
        kernels.set_backend(prev)
    # A solve: back to 0 V from a charged state lands on the reference (c).
    new.update(voltage=VOLTS)
    back = new.update(voltage=[0.0, 0.0, 0.0])
    assert back.ok
    np.testing.assert_allclose(back.q, old.reference.q, rtol=0, atol=1e-11)


def test_maxwell_equilibrium_against_a_dense_scipy_minimisation():
    twin = Twin(_scene())
    state = twin.update(voltage=VOLTS)
    assert state.ok
    moved = np.max(np.abs(state.G - twin.reference.G))
    assert moved > 1e-6            # the voltages move the spacers: the check is not empty
    G = dense_maxwell_minimum(twin.scene, VOLTS, twin.reference.points)   # from (c)
    np.testing.assert_allclose(state.G, G, rtol=0, atol=1e-9)


# -- the fold (pull-in) ------------------------------------------------------------------

def _stable_at(twin, v, q):
    """(stable, q): the equilibrium at [0, v, 0] warm from q, stable by the smallest
    eigenvalue of its dense Hessian (not the solver's certificate); a solve that jumps
    away (a spacer centre moving more than 0.2 mm) has not stayed on the branch."""
    volts = np.array([0.0, v, 0.0])
    a = (volts / twin.scene.full_activation_voltage) ** 2
    st = twin.solve(a, q, voltage=volts)
    G_old = twin.geometry.points(q).G
    if not st.converged or np.max(np.abs(st.G - G_old)) > 2e-4:
        return False, q
    band = twin.system.energy(a, voltage=volts).hessian_band(st.q)
    # theta as the arc r theta, so that every coordinate is a length
    s = np.ones(twin.system.n)
    s[Q_TH::BLOCK] = 1.0 / twin.scene.spacer_radius
    dense = band_to_dense(band) * np.outer(s, s)
    return bool(np.linalg.eigvalsh(dense)[0] > 0), st.q


def _walk(twin, v0, v1, q, steps=12):
    """(stable all the way, q at v1): the branch followed from v0 to v1 in short steps."""
    for v in np.linspace(v0, v1, steps + 1)[1:]:
        ok, q = _stable_at(twin, v, q)
        if not ok:
            return False, q
    return True, q


def _fold_by_bisection(twin, lo, hi, tol=0.05):
    ok, q = _walk(twin, 0.0, lo, twin.reference.q, 40)
    assert ok
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        ok, q_mid = _walk(twin, lo, mid, q)
        if ok:
            lo, q = mid, q_mid
        else:
            hi = mid
    return lo, hi


@pytest.fixture(scope='module')
def soft_trace():
    scene = load_scene(None, **SOFT)
    return scene, trace(scene, 'voltage:2', 0.0, 30000.0, max_points=120)


def test_trace_reports_the_maxwell_fold_as_pull_in_at_the_eigenvalue_bisection(soft_trace):
    scene, branch = soft_trace
    pulls = [e for e in branch.events if e.kind == PULL_IN]
    assert len(pulls) == 1, branch.events
    v_fold = pulls[0].lam
    assert 'taxel 2' in pulls[0].note and f'{v_fold:.6g} V' in pulls[0].note
    assert branch.stable[:pulls[0].index].all() and not branch.stable[pulls[0].index]
    lo, hi = _fold_by_bisection(Twin(scene), 0.5 * v_fold, 1.5 * v_fold, tol=0.005)
    assert lo - 1e-7 * v_fold <= v_fold <= hi + 1e-7 * v_fold, (lo, v_fold, hi)


def test_a_voltage_past_the_fold_is_flagged_pull_in_naming_taxel_and_fold(soft_trace):
    scene, branch = soft_trace
    v_fold = [e for e in branch.events if e.kind == PULL_IN][0].lam
    twin = Twin(scene)
    below = twin.update(voltage=[0.0, 0.9 * v_fold, 0.0])
    assert below.ok
    past = twin.update(voltage=[0.0, 1.1 * v_fold, 0.0])
    assert not past.ok and past.status == Status.FOLD
    assert 'pull-in' in past.message and 'taxel 2' in past.message
    named = float(past.message.split('taxel 2 at ')[1].split(' V')[0])
    assert named == pytest.approx(v_fold, rel=1e-4)
    assert twin.state is below            # nothing past the fold was adopted


# -- breakdown ---------------------------------------------------------------------------

def _fields(state, scene, v):
    """E_i = v_i / z_i, z_i = z0 A0 / A (MODEL.md 11, 5), from the state's points."""
    p = state.points
    l = 0.5 * (np.hypot(*(p.C - p.B).T) + np.hypot(*(p.E - p.D).T))
    r = scene.spacer_radius
    A = np.pi * ((r + l) ** 2 - r ** 2)
    A0 = np.pi * ((r + scene.de_length) ** 2 - r ** 2)
    return v / (scene.de_thickness * A0 / A)


@pytest.mark.parametrize('coupling', ['maxwell', 'stiffness_drop'])
def test_breakdown_flags_the_taxel_past_its_field_and_not_below(coupling):
    twin = Twin(_scene(electromechanics=coupling))
    v = np.array([1000.0, 4000.0, 0.0])
    st = twin.update(voltage=v) if coupling == 'maxwell' else twin.update(
        activation=(v / twin.scene.full_activation_voltage) ** 2)
    assert st.ok
    E = _fields(st, twin.scene, v)
    twin.reconfigure(breakdown_field=float(0.5 * (E[0] + E[1])))
    st = twin.state
    hit = [x for x in st.violations if 'breakdown' in x]
    assert not st.physical and len(hit) == 1 and hit[0].startswith('taxel 2:'), st.violations
    E = _fields(st, twin.scene, v)
    twin.reconfigure(breakdown_field=float(E[1] * (1 + 1e-6)))
    assert twin.state.physical, twin.state.violations


# -- every path --------------------------------------------------------------------------

def test_reconfigure_to_maxwell_matches_a_twin_built_so():
    twin = Twin(_scene(electromechanics='stiffness_drop'))
    twin.update(voltage=VOLTS)
    st = twin.reconfigure(electromechanics='maxwell')
    fresh = Twin(_scene()).update(voltage=VOLTS)
    assert st.ok and fresh.ok
    np.testing.assert_allclose(st.q, fresh.q, rtol=0, atol=1e-10)
    # an activation under maxwell is v = V_full sqrt(a)
    v = np.minimum(VOLTS, twin.scene.full_activation_voltage)
    a = (v / twin.scene.full_activation_voltage) ** 2
    by_v = Twin(_scene()).update(voltage=v)
    by_a = Twin(_scene()).update(activation=a)
    np.testing.assert_allclose(by_a.q, by_v.q, rtol=0, atol=1e-10)


def test_maxwell_strokes_are_not_the_stiffness_drop_strokes():
    """An activation of 1 under maxwell is V_full on the DE, not the 20 % rule."""
    a = [0.0, 1.0, 0.0]
    m = Twin(load_scene(None, electromechanics='maxwell')).update(activation=a)
    s = Twin(load_scene(None)).update(activation=a)
    assert m.ok and s.ok
    assert 3 < s.stroke[1] / m.stroke[1] < 100     # MODEL.md 11: ~14x at nominal values


def test_a_study_runs_under_maxwell():
    from dea_twin.model.studies import run_study
    r = run_study('bias_stiffness', load_scene(None, electromechanics='maxwell'),
                  values=[1e4, 1e6], activated=(2,))
    d = run_study('bias_stiffness', load_scene(None), values=[1e4, 1e6], activated=(2,))
    assert np.all(np.isfinite(r.stroke)) and not np.allclose(r.stroke, d.stroke)


# -- hostile -----------------------------------------------------------------------------

def test_nan_voltage_is_one_clear_error():
    twin = Twin(_scene())
    with pytest.raises(CommandError, match='taxel 2 value nan is not finite'):
        twin.update(voltage=[0.0, float('nan'), 0.0])
    with pytest.raises(ValueError, match='finite'):
        Energy(twin.geometry, np.full((3, 2), 19600.0), voltage=[0.0, np.nan, 0.0])


@pytest.mark.parametrize('value', [-1.0, float('nan'), float('inf'), 'high'])
def test_breakdown_field_out_of_range_is_a_scene_error(value):
    with pytest.raises(SceneError, match='breakdown_field'):
        load_scene(None, breakdown_field=value)


def test_electromechanics_bogus_is_a_scene_error():
    with pytest.raises(SceneError, match="electromechanics.*'maxwell'"):
        load_scene(None, electromechanics='bogus')


def test_no_stiffness_pull_in_rule_under_maxwell():
    """s a >= 1 is refused under stiffness_drop; under maxwell the same command solves."""
    scene = dict(activation_drop=0.5, max_voltage=8000.0)
    with pytest.raises(CommandError, match='pull-in'):
        Twin(load_scene(None, **scene)).update(voltage=[0.0, 6000.0, 0.0])
    st = Twin(load_scene(None, electromechanics='maxwell', **scene)).update(
        voltage=[0.0, 6000.0, 0.0])
    assert st.ok


def test_cli_solve_and_trace_take_maxwell(capsys, tmp_path):
    import json
    from dea_twin.cli import main
    sets = ['--set', 'electromechanics=maxwell', '--set', 'de_thickness=2.0e-5']
    assert main(['solve', 'config/three_taxel.yaml', *sets, '--voltage', '0,4000,0',
                 '--json']) == 0
    record = json.loads(capsys.readouterr().out)
    api = Twin(load_scene('config/three_taxel.yaml', electromechanics='maxwell',
                          de_thickness=2.0e-5)).update(voltage=[0.0, 4000.0, 0.0])
    assert record['converged'] and record['physical']
    np.testing.assert_allclose([t['stroke'] for t in record['taxels']], api.stroke,
                               rtol=0, atol=1e-12)
    soft = [x for k, v in SOFT.items() for x in ('--set', f'{k}={v}')]
    assert main(['trace', 'config/three_taxel.yaml', 'voltage:2', '0', '30000', *soft,
                 '--max-points', '40', '-o', str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert 'pull-in at voltage:2 = ' in out and 'taxel 2 at ' in out


def test_a_maxwell_state_is_a_verified_minimum_of_pi_for_each_law():
    from helpers import assert_verified_minimum
    for law in ('linear', 'neo_hookean', 'gent'):
        twin = Twin(_scene(membrane_model=law, de_locking=6.0))
        st = twin.update(voltage=VOLTS)
        assert_verified_minimum(twin, st)
        # and not one of V alone: the enthalpy's gradient is what vanishes there
        g_v = twin.system.energy(np.zeros(3)).gradient(st.q)
        assert np.max(np.abs(g_v)) > 1e-3


def test_an_activation_trace_folds_at_the_voltage_traces_pull_in(soft_trace):
    scene, branch = soft_trace
    v_fold = [e for e in branch.events if e.kind == PULL_IN][0].lam
    by_a = trace(scene, 'activation:2', 0.0, 30.0, max_points=60)
    pulls = [e for e in by_a.events if e.kind == PULL_IN]
    assert len(pulls) == 1
    v = scene.full_activation_voltage * np.sqrt(pulls[0].lam)
    assert v == pytest.approx(v_fold, rel=1e-7)
    assert f'{v:.6g} V' in pulls[0].note
    # the seam refuses an activation below 0, which has no voltage
    twin = Twin(scene)
    with pytest.raises(CommandError, match='taxel 2: activation -0.25 < 0'):
        twin.solve(np.array([0.0, -0.25, 0.0]), twin.reference.q)
