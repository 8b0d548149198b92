"""Physical validity (State.physical / violations), the physical branch, messages that tell
the truth (issue 10, items 1-3). Every check here is against something computed
independently of dea_twin/model/validity.py: G and the segment lengths straight from
the points, a brute-force segment-intersection test, the continuation's fold."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import dea_twin
from dea_twin import Twin, load_scene
from dea_twin.model.continuation import trace
from dea_twin.model.geometry import Points
from dea_twin.model.status import Status
from dea_twin.model.validity import crossings, wrap_angle

from helpers import assert_verified_minimum


def _brute_force_crossings(p: Points) -> set[tuple[int, int]]:
    """Every pair of non-neighbouring membrane segments that intersect, O(M^2), with the
    orientation test written out (not validity.py's)."""
    pts = []
    for i in range(len(p.G)):
        pts += [p.A[i], p.B[i], p.C[i], p.D[i], p.E[i]]
    pts.append(p.F[-1])
    pts = np.array(pts, dtype=float)

    def orient(a, b, c):
        v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        return 0 if v == 0 else (1 if v > 0 else -1)

    def on(a, b, c):   # c on segment a-b, given collinear
        return min(a[0], b[0]) <= c[0] <= max(a[0], b[0]) and \
            min(a[1], b[1]) <= c[1] <= max(a[1], b[1])

    out = set()
    M = len(pts) - 1
    for j, k in itertools.combinations(range(M), 2):
        if k - j <= 1:
            continue
        a, b, c, d = pts[j], pts[j + 1], pts[k], pts[k + 1]
        o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
        hit = (o1 != o2 and o3 != o4) or (o1 == 0 and on(a, b, c)) or \
            (o2 == 0 and on(a, b, d)) or (o3 == 0 and on(c, d, a)) or (o4 == 0 and on(c, d, b))
        if hit and not (o1 == o2 == o3 == o4 == 0):
            out.add((j, k))
    return out


def test_nominal_hundred_taxels_is_verified_but_not_physical():
    # Issue 10: the nominal scene with taxels=100 passed as ok with spacers hanging
    # below the membrane. It is still a verified minimum; now it is flagged.
    s = Twin(load_scene(None, taxels=100)).reference
    assert s.ok
    below = np.flatnonzero(s.G[:, 1] < 0)
    assert len(below) > 10
    assert not s.physical
    for i in below[:3]:
        assert any(v.startswith(f'taxel {i + 1}: spacer centre') for v in s.violations)
    assert all(len(v) < 200 and '\n' not in v for v in s.violations)
    assert len(s.violations) < 30          # a count, not 100 lines


def test_stretched_beyond_max_stretch_is_torn():
    s = Twin(load_scene(None, prestretch=10.0)).reference
    assert s.ok and not s.physical
    p = s.points
    de = np.hypot(*(p.C - p.B).T) / load_scene(None).de_length
    assert de.max() > 5.5                           # independent: from the points
    assert any('stretched' in v for v in s.violations)
    # max_stretch is a scene key: the nominal state (stretch ~1.03) is torn at 1.01.
    nominal = Twin(load_scene(None, max_stretch=1.01)).reference
    assert not nominal.physical and any('stretched' in v for v in nominal.violations)
    assert Twin(load_scene(None)).reference.physical


def test_folded_array_is_flagged():
    s = Twin(load_scene(None, prestretch=-0.2)).reference
    assert not s.physical
    assert s.ok
    assert _brute_force_crossings(s.points) or np.any(s.G[:, 1] < 0)


def test_theta_is_reported_wrapped():
    s = Twin(load_scene(None, taxels=150)).reference
    th = s.theta
    assert np.all(th > -np.pi) and np.all(th <= np.pi)
    # the angles are the configuration's: C and D from the wrapped angle are the points
    r = load_scene(None, taxels=150).spacer_radius
    C = s.G - r[:, None] * np.column_stack([np.cos(th), np.sin(th)])
    np.testing.assert_allclose(C, s.points.C, atol=1e-15)
    assert wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 4.0]))[:3].tolist() == [np.pi] * 3


def test_cold_start_reaches_the_upright_branch_with_gravity():
    # Issue 10: N = 70 with gravity left 42 spacers below the plane although an
    # upright state exists; it is reached by ramping gravity in with reconfigure.
    cold = Twin(load_scene(None, taxels=70)).reference
    assert cold.physical, cold.violations
    assert np.all(cold.G[:, 1] > 0)
    ramp = Twin(load_scene(None, taxels=70, gravity=0.0))
    for g in np.linspace(1.0, 9.81, 6):
        ramp.reconfigure(gravity=float(g))
    assert np.max(np.abs(ramp.reference.G - cold.G)) < 1e-9
    assert_verified_minimum(Twin(load_scene(None, taxels=70)), cold)


def test_reconfigure_that_jumps_branches_records_a_snap_through():
    # Issue 10: at N = 100, gravity 0 -> 9.6 jumped 40 mm with no event.
    twin = Twin(load_scene(None, taxels=100, gravity=0.0))
    before = twin.state.G.copy()
    s = twin.reconfigure(gravity=9.6)
    jump = float(np.max(np.abs(s.G - before)))
    assert jump > 0.02
    assert s.snap is not None and twin.snap_throughs and twin.snap_throughs[-1] is s.snap
    assert s.snap.jump == pytest.approx(jump)
    assert 'gravity=9.6' in s.snap.cause


def test_small_reconfigure_is_no_snap_through():
    twin = Twin(load_scene(None, bias_stiffness=2e4))
    s = twin.reconfigure(bias_stiffness=2.2e4)
    assert s.ok and s.snap is None and not twin.snap_throughs


def test_stability_lost_names_the_fold():
    scene = load_scene(None, max_voltage=9000.0)
    events = trace(scene, 'voltage:2', 0.0, 9000.0).events
    lost = min(e.lam for e in events if e.kind in ('fold', 'bifurcation'))
    for v in (8943.8, 8944.1):
        s = Twin(scene).update(voltage=[0.0, v, 0.0])
        assert not s.ok and s.status == Status.FOLD
        m = re.search(r'stability lost at the fold, taxel 2 at ([0-9.]+) V', s.message)
        assert m, s.message
        assert abs(float(m.group(1)) - lost) < 0.05


def test_iteration_budget_is_not_called_a_fold():
    twin = Twin(load_scene(None, bias_stiffness=1e3, max_iterations=1))
    s = twin.update(activation=[1, 1, 1])
    assert not s.ok and s.status == Status.MAX_ITERATIONS


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), st.floats(0.05, 2.0))
def test_crossing_sweep_agrees_with_brute_force(seed, n, spread):
    # n taxels' polylines (A B C D E per taxel, then F_N): vertices along x with random
    # jitter of `spread`, so some polylines fold back and cross and some do not.
    r = np.random.default_rng(seed)
    pts = np.column_stack([np.arange(5 * n + 1) + r.uniform(-spread, spread, 5 * n + 1) * 3,
                           r.uniform(-spread, spread, 5 * n + 1)])
    P = pts[:-1].reshape(n, 5, 2)
    F = np.vstack([P[1:, 0], pts[-1:]])
    p = Points(A=P[:, 0], B=P[:, 1], C=P[:, 2], D=P[:, 3], E=P[:, 4], F=F, G=P[:, 2],
               theta=np.zeros(n))
    assert set(crossings(p, limit=10**6)) == _brute_force_crossings(p)


def test_solve_json_carries_physical_and_violations(tmp_path):
    import json
    import subprocess
    import sys
    out = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'solve', 'config/three_taxel.yaml',
                          '--set', 'prestretch=10', '--json'], capture_output=True, text=True,
                         cwd=dea_twin.__path__[0] + '/..')
    rec = json.loads(out.stdout)
    assert rec['physical'] is False and any('stretched' in v for v in rec['violations'])
    assert out.returncode == 1 and len(out.stderr.strip().splitlines()) == 1
