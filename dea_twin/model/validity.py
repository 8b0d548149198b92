"""Physical validity of a state: what a minimum of V can be that the hardware cannot.

The lumped model of MODEL.md has minima that no real array reaches: a spacer hanging
below the membrane on a spring wrapped through its anchor (MODEL.md section 8), a
spacer spun round, a membrane folded through itself, a segment stretched past where
the film tears. A verified minimum (``State.ok``) can still be one of these, so each
state is also checked against the rules below (``State.physical``,
``State.violations``), separately from ``ok``:

* **below the plane**: a spacer centre G_i below the membrane plane (G_iy < 0, the
  line between the clamps);
* **spring turned over**: its bias spring turned more than 90 degrees from its
  anchor's vertical ((G_i - H_i)_y < 0);
* **spacer turned**: |theta_i| > pi / 2, theta wrapped to (-pi, pi] (a quarter turn
  from level: C_i and D_i have swapped sides; V depends on theta only through C_i and
  D_i, so a spacer turned by a whole turn more is the same configuration);
* **membrane crossing**: the membrane polyline A_1 B_1 C_1 D_1 E_1 F_1 B_2 ... F_N (the
  rigid spacers C_i D_i included) crosses itself: two segments that are not
  neighbours along it intersect (so taxels' membranes crossing each other count);
* **torn**: a membrane segment (DE or silicone) stretched beyond ``max_stretch``
  (l / l_0);
* **breakdown** (scene key ``breakdown_field`` E_b > 0, MODEL.md 11): the field in a
  taxel's DE, E_i = v_i / z_i with z_i = z_0 A_0 / A (:func:`dea_twin.model.laws.field`),
  at or past E_b, under either coupling (v_i the DE's voltage: the commanded one, or
  V_full sqrt(a_i) of an activation, or Q_i / C_i of a state in time).

Cost: O(N) vectorised checks, and the crossing test is O(N) too when the polyline's
x is increasing (a graph over x cannot cross itself, the usual case); otherwise the
segments whose x-ranges overlap are tested pairwise (a sweep over x).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .geometry import Points, stack_last
from .laws import field
from .scene import Scene

# Violations named per state, at most: a folded 10 000-taxel array is one line each
# for the first few and a count of the rest.
MAX_REPORTED = 8


class Validity(NamedTuple):
    """physical: no rule broken. violations: one line per broken rule and taxel."""

    physical: bool
    violations: tuple[str, ...]


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """theta wrapped to (-pi, pi] [rad]."""
    w = np.mod(np.asarray(theta, dtype=float) + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def _segments(p: Points) -> tuple[np.ndarray, np.ndarray]:
    """(M, 2) tails and heads of the membrane polyline, M = 5N, in order along it."""
    chain = np.stack([p.A, p.B, p.C, p.D, p.E], axis=1).reshape(-1, 2)   # (5N, 2)
    ends = np.vstack([chain[1:], p.F[-1:]])
    return chain, ends


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - \
        (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def _intersect(p1, p2, p3, p4) -> np.ndarray:
    """Do segments p1-p2 and p3-p4 cross (proper crossings and touching), batched."""
    d1, d2 = _cross(p3, p4, p1), _cross(p3, p4, p2)
    d3, d4 = _cross(p1, p2, p3), _cross(p1, p2, p4)
    return (d1 * d2 <= 0) & (d3 * d4 <= 0) & ~((d1 == 0) & (d2 == 0) & (d3 == 0) & (d4 == 0))


def graph_over_x(p: Points) -> np.ndarray:
    """(...) True where the membrane polyline's x increases along it (points with leading
    axes: a stack of states): a graph over x, which cannot cross itself."""
    x = stack_last(p.A[..., 0], p.B[..., 0], p.C[..., 0], p.D[..., 0], p.E[..., 0])
    x = np.concatenate([x.reshape(x.shape[:-2] + (-1,)), p.F[..., -1:, 0]], axis=-1)
    return np.all(np.diff(x, axis=-1) > 0, axis=-1)


def crossings(p: Points, limit: int = MAX_REPORTED) -> list[tuple[int, int]]:
    """Pairs (j, k), j < k - 1, of membrane segments (indices along the polyline) that cross."""
    if graph_over_x(p):
        return []              # a graph over x: no crossing
    tail, head = _segments(p)
    lo = np.minimum(tail[:, 0], head[:, 0])
    hi = np.maximum(tail[:, 0], head[:, 0])
    order = np.argsort(lo, kind='stable')
    found: list[tuple[int, int]] = []
    # Sweep: each segment against the later-starting ones whose x-range it overlaps.
    starts = lo[order]
    for rank, j in enumerate(order):
        stop = int(np.searchsorted(starts, hi[j], side='right'))
        cand = order[rank + 1:stop]
        cand = cand[np.abs(cand - j) > 1]          # neighbours share a point
        if not len(cand):
            continue
        hit = _intersect(tail[j], head[j], tail[cand], head[cand])
        for k in cand[hit]:
            found.append((int(min(j, k)), int(max(j, k))))
            if len(found) >= limit:
                return sorted(found)
    return sorted(found)


_SEGMENT_NAMES = ('silicone segment 1', 'DE segment 1', 'spacer', 'DE segment 2',
                  'silicone segment 2')


def _segment_name(j: int) -> str:
    return f'taxel {j // 5 + 1} {_SEGMENT_NAMES[j % 5]}'


def segment_lengths(points: Points) -> np.ndarray:
    """(..., N, 4) lengths [m] of S_i1 (A-B), DE_i1 (B-C), DE_i2 (D-E), S_i2 (E-F)."""
    p = points
    return stack_last(*(np.hypot((b - a)[..., 0], (b - a)[..., 1]) for a, b in
                        ((p.A, p.B), (p.B, p.C), (p.D, p.E), (p.E, p.F))))


class Rules(NamedTuple):
    """The per-taxel rules of a state (leading axes: a stack of states), each (..., N)
    True where broken, and what they were judged on. The crossing rule is
    :func:`crossings`, the breakdown rule is in :func:`check`."""

    below: np.ndarray          # G_iy < 0
    turned: np.ndarray         # (G_i - H_i)_y < 0
    spun: np.ndarray           # |theta_i| > pi / 2, wrapped
    torn: np.ndarray           # some l / l_0 > max_stretch
    theta: np.ndarray          # (..., N) wrapped to (-pi, pi] [rad]
    spring: np.ndarray         # (..., N, 2) G_i - H_i [m]
    lengths: np.ndarray        # (..., N, 4) membrane segment lengths [m] (segment_lengths)
    stretch: np.ndarray        # (..., N, 4) l / l_0

    def any(self) -> np.ndarray:
        """(...) some taxel breaks one of these rules."""
        return np.any(self.below | self.turned | self.spun | self.torn, axis=-1)


def rules(points: Points, bias_anchor: np.ndarray, silicone_length: np.ndarray,
          de_length: np.ndarray, max_stretch) -> Rules:
    """:class:`Rules` of the state at ``points`` (each (..., N, 2)): bias_anchor H_i
    (..., N, 2) [m], the rest lengths l_S0,i and l_DE0,i (..., N) [m], max_stretch (...)."""
    q_theta = wrap_angle(points.theta)
    u = points.G - bias_anchor
    lengths = segment_lengths(points)
    stretch = lengths / stack_last(silicone_length, de_length, de_length, silicone_length)
    limit = (max_stretch if np.ndim(max_stretch) == 0
             else np.asarray(max_stretch, dtype=float)[..., None, None])
    torn = np.any(stretch > limit, axis=-1)
    return Rules(points.G[..., 1] < 0, u[..., 1] < 0, np.abs(q_theta) > np.pi / 2, torn,
                 q_theta, u, lengths, stretch)


def check(scene: Scene, points: Points, bias_anchor: np.ndarray,
          voltage: np.ndarray | None = None) -> Validity:
    """The rules of the module docstring for one state.

    points: the state's named points; bias_anchor: (N, 2) H_i [m]; voltage: (N,) the DE
    voltages v_i [V] (None: no voltage, nothing to break down).
    """
    r = rules(points, bias_anchor, scene.silicone_length, scene.de_length, scene.max_stretch)
    q_theta, u, lengths, stretch = r.theta, r.spring, r.lengths, r.stretch
    out: list[str] = []

    def report(rule: str, idx: np.ndarray, text) -> None:
        for i in idx[:MAX_REPORTED]:
            out.append(text(int(i)))
        if len(idx) > MAX_REPORTED:
            out.append(f'{rule}: {len(idx) - MAX_REPORTED} more taxels')

    G = points.G
    below = np.flatnonzero(r.below)
    report('below the plane', below,
           lambda i: f'taxel {i + 1}: spacer centre {-G[i, 1] * 1e3:.4g} mm below the '
                     f'membrane plane')
    turned = np.flatnonzero(r.turned)
    report('spring turned over', turned,
           lambda i: f'taxel {i + 1}: bias spring turned '
                     f'{np.degrees(np.arctan2(abs(u[i, 0]), u[i, 1])):.1f} deg from its '
                     f"anchor's vertical (more than 90)")
    spun = np.flatnonzero(r.spun)
    report('spacer turned', spun,
           lambda i: f'taxel {i + 1}: spacer turned {np.degrees(q_theta[i]):.1f} deg '
                     f'(more than a quarter turn)')
    torn = np.flatnonzero(r.torn)
    names = [_SEGMENT_NAMES[j] for j in (0, 1, 3, 4)]
    report('torn', torn,
           lambda i: (lambda j: f'taxel {i + 1}: {names[j]} stretched {stretch[i, j]:.3g}x '
                                f'(max_stretch {scene.max_stretch:g})')(
               int(np.argmax(stretch[i]))))
    E_b = scene.breakdown_field
    if E_b > 0 and voltage is not None:
        E = np.abs(field(voltage, lengths[:, 1], lengths[:, 2], scene.spacer_radius,
                         scene.de_length, scene.de_thickness))
        report('breakdown', np.flatnonzero(~(E < E_b)),        # NaN breaks it too
               lambda i: f'taxel {i + 1}: breakdown, DE field {E[i]:.4g} V/m at '
                         f'{float(voltage[i]):.6g} V >= breakdown_field {E_b:g} V/m')
    for j, k in crossings(points):
        out.append(f'membrane crossing: {_segment_name(j)} crosses {_segment_name(k)}')
    return Validity(not out, tuple(out))
