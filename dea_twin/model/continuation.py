"""Pseudo-arclength continuation of equilibria over a scene parameter or a command.

    branch = trace(scene, 'voltage:2', 0.0, 9000.0)
    branch.events        # folds, bifurcations, pull-in, with the parameter value
    branch.lam, branch.G, branch.stable

The branch is followed in y = (w z, mu): z the solver's scaled coordinates,
mu = lambda / |stop - start|, and w a weight that gives the displacement along the
whole range about unit length, so an arclength step means the same on flat and on
steep parts. Each step is an Euler predictor along the unit tangent and a Newton
corrector on the bordered system

    [ H_z / w   g_mu ] [dy_z]     [ g_z                 ]
    [ t_z       t_mu ] [dmu ] = - [ t . (y - y_pred)    ]

which stays regular through a fold, where H_z alone is singular (natural-parameter
continuation stops there). The lowest eigenvalue of H_z tells stable (> 0) from
unstable parts. A fold is where t_mu changes sign (under ``electromechanics: maxwell``
located to rounding by bisection along the chord of the step that crossed it); a bifurcation
is an eigenvalue crossing zero without it. g_mu = d(grad V)/d(mu) is a central
difference (any scene key can be the parameter); everything else is analytic.

Pull-in: under ``electromechanics: stiffness_drop`` (MODEL.md 4) the trace of a command
stops where s a reaches 1 (the DE would lose all stiffness), an event 'pull-in' at the
value extrapolated from the last points. Under ``maxwell`` (MODEL.md 11) there is no
such edge: pull-in is a true fold of the voltage branch, where stability is lost, and
that fold is reported as the event 'pull-in' with its voltage and taxel (the branch
goes on, unstable, past it). There a step that changes the stability without a fold
is halved until confirmed (a long step near the pull-in can land on another branch).

Dense linear algebra: tracing is an analysis tool for moderate N (n <= ~2000).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .activation import coupling
from .energy import Energy
from .linalg import band_to_dense
from .errors import EquilibriumError, PullInError, SceneError
from .geometry import Geometry
from .scene import GLOBAL, KEY_BY_NAME, Scene, shown
from .trust_region import Scaling
from .twin import Twin

FOLD, BIFURCATION, PULL_IN = 'fold', 'bifurcation', 'pull-in'


@dataclass(frozen=True)
class Event:
    """A special point on the branch: kind, parameter value, and the point index after it."""

    kind: str
    lam: float
    index: int
    note: str = ''


@dataclass
class Branch:
    """A traced branch. lam: (P,); q: (P, n); G: (P, N, 2) [m]; stable: (P,) bool;
    min_eigenvalue: (P,) lowest eigenvalue of the scaled Hessian [N/m]."""

    param: str
    lam: np.ndarray
    q: np.ndarray
    G: np.ndarray
    theta: np.ndarray
    stable: np.ndarray
    min_eigenvalue: np.ndarray
    events: list[Event] = field(default_factory=list)


@dataclass(frozen=True)
class Parameter:
    """How a parameter value lambda becomes an Energy: a scene key or a taxel command.
    taxel: the commanded taxel (0-based) of a 'voltage:i' or 'activation:i', else None;
    voltage_at: its DE voltage [V] at lambda (the pull-in event's voltage); lower: the
    smallest lambda with an energy, or None (an activation under ``maxwell`` is
    v = V_full sqrt(a): none below 0)."""

    name: str
    energy_at: Callable[[float], Energy]
    start_scene: Callable[[float], Scene]
    activation_at: Callable[[float], np.ndarray]
    taxel: int | None = None
    voltage_at: Callable[[float], float] | None = None
    lower: float | None = None        # below it lambda has no energy (a Maxwell activation)


def parameter(scene: Scene, spec: str, base_activation: np.ndarray | None = None) -> Parameter:
    """Parse ``spec``: 'voltage:i' or 'activation:i' (taxel i, 1-based), a scene key
    ('bias_stiffness', set on every taxel) or 'key:i' (one taxel's value)."""
    base = np.zeros(scene.n) if base_activation is None else np.asarray(base_activation, float)
    name, _, index = spec.partition(':')
    taxel = None
    if index:
        try:
            taxel = int(index) - 1
        except ValueError:
            raise SceneError(f"parameter '{spec}': taxel '{index}' is not a number") from None
        if not 0 <= taxel < scene.n:
            raise SceneError(f"parameter '{spec}': taxel {taxel + 1} is not in 1..{scene.n}")
    if name in ('voltage', 'activation'):
        if taxel is None:
            raise SceneError(f"parameter '{spec}': say which taxel, e.g. '{name}:2'")
        geometry = Geometry(scene)

        def activation_at(lam: float) -> np.ndarray:
            a = base.copy()
            a[taxel] = (lam / scene.full_activation_voltage) ** 2 if name == 'voltage' else lam
            return a

        def voltage_at(lam: float) -> float:
            return (float(lam) if name == 'voltage'
                    else scene.full_activation_voltage * math.sqrt(max(lam, 0.0)))

        maxwell = scene.electromechanics == 'maxwell'
        lower = 0.0 if maxwell and name == 'activation' else None

        def energy_at(lam: float) -> Energy:
            if lower is not None and lam < lower:
                raise SceneError(f"parameter '{spec}': activation {lam!r} < 0 has no voltage "
                                 'under electromechanics maxwell (v = V_full sqrt(a))')
            a = activation_at(lam)
            v = None
            if name == 'voltage' and maxwell:
                v = scene.full_activation_voltage * np.sqrt(base)
                v[taxel] = lam
            k_de, v_de = coupling(a, scene, v)
            return Energy(geometry, k_de, voltage=v_de)

        return Parameter(spec, energy_at, lambda lam: scene, activation_at, taxel, voltage_at,
                         lower)
    if name not in KEY_BY_NAME or KEY_BY_NAME[name].rule in ('choice', 'count'):
        raise SceneError(f"parameter '{spec}': not 'voltage:i', 'activation:i' or a numeric "
                         f'scene key')
    key = KEY_BY_NAME[name]
    if taxel is not None and key.shape == GLOBAL:
        raise SceneError(f"parameter '{spec}': '{name}' is one number for the scene")

    def scene_at(lam: float) -> Scene:
        if taxel is None:
            return scene.replace(**{name: float(lam)})
        values = np.array(getattr(scene, name), dtype=float)
        values[taxel] = lam
        return scene.replace(**{name: values.tolist()})

    def scene_energy(lam: float) -> Energy:
        s = scene_at(lam)
        k_de, v_de = coupling(base, s)
        return Energy(Geometry(s), k_de, voltage=v_de)

    return Parameter(spec, scene_energy, scene_at, lambda lam: base)


def _real(x: object) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


def _check_arguments(scene: Scene, spec: object, start: object, stop: object, step: object,
                     max_points: object, base_activation: object) -> None:
    """SceneError naming the first bad argument of :func:`trace`, before any solve."""
    if not isinstance(spec, str):
        raise SceneError(f'trace parameter {shown(spec)} must be text, e.g. \'voltage:2\'')
    if not (_real(start) and _real(stop)) or not (math.isfinite(start) and math.isfinite(stop)) \
            or start == stop:
        raise SceneError(f'trace range {shown(start)} .. {shown(stop)} must be two different '
                         'numbers, both finite')
    if not _real(step) or not (math.isfinite(step) and step > 0):
        raise SceneError(f'trace step {shown(step)} must be a finite number > 0')
    if isinstance(max_points, (bool, np.bool_)) or not isinstance(max_points, numbers.Integral) \
            or max_points < 2:
        raise SceneError(f'trace max_points {shown(max_points)} must be a whole number >= 2')
    if base_activation is not None:
        a = np.asarray(base_activation)
        if a.shape != (scene.n,) or a.dtype.kind not in 'fiu' or not np.all(np.isfinite(a)):
            raise SceneError(f'trace base_activation {shown(base_activation)} must be {scene.n} '
                             'finite numbers')


def trace(scene: Scene, spec: str, start: float, stop: float, *,
          base_activation: np.ndarray | None = None, step: float = 0.02,
          max_points: int = 400, q0: np.ndarray | None = None) -> Branch:
    """Follow the equilibrium branch from ``start`` towards ``stop`` (see module doc).

    The first point is the twin's physical state at ``start`` (cold start from (b),
    then the base command warm-started), or a given ``q0``. Raises SceneError on a bad
    parameter, EquilibriumError when the start is not a verified minimum.
    """
    _check_arguments(scene, spec, start, stop, step, max_points, base_activation)
    par = parameter(scene, spec, base_activation)
    span = stop - start                       # mu = (lam - start) / span runs 0 -> 1
    if q0 is None:
        twin = Twin(par.start_scene(start))
        state = twin.solve(par.activation_at(start), twin.reference.q)
        if not state.ok:
            raise EquilibriumError(f'start of the trace not solved: {state.message}', state.result)
        q0 = state.q
    sc = Scaling(par.energy_at(start))

    def grad(z: np.ndarray, mu: float) -> np.ndarray:
        return sc.gradient(par.energy_at(start + mu * span).gradient(z * sc.s))

    def hess(z: np.ndarray, mu: float) -> np.ndarray:
        band = par.energy_at(start + mu * span).hessian_band(z * sc.s)
        return band_to_dense(band * sc.band_scale)

    def grad_mu(z: np.ndarray, mu: float) -> np.ndarray:
        h = 1e-6
        if par.lower is not None and min(start + (mu - h) * span,
                                         start + (mu + h) * span) < par.lower:
            # one side of the difference leaves the parameter's domain: one-sided
            side = h if start + (mu + h) * span >= par.lower else -h
            return (grad(z, mu + side) - grad(z, mu)) / side
        return (grad(z, mu + h) - grad(z, mu - h)) / (2 * h)

    z = q0 / sc.s
    mu = 0.0
    H = hess(z, mu)
    dz = np.linalg.solve(H, -grad_mu(z, mu))
    # Weight: |dz/dmu| sampled at a few places of the range (it may vanish at the
    # start, as d(V^2)/dV does at V = 0), so the range is about unit arclength.
    rate = float(np.max(np.abs(dz)))
    for m in (0.25, 0.5):
        try:
            rate = max(rate, float(np.max(np.abs(np.linalg.solve(H, -grad_mu(z, m))))))
        except PullInError:
            break
    w = 1.0 / max(rate, 1e-9)
    t = _unit(np.concatenate([w * dz, [1.0]]))
    points = [(mu, z.copy(), H)]
    events: list[Event] = []
    maxwell = scene.electromechanics == 'maxwell'
    stable_last = maxwell and bool(np.linalg.eigvalsh(H)[0] > 0)
    ds = step
    while len(points) < max_points:
        y_prev = np.concatenate([w * z, [mu]])
        try:
            y, H_new, t_new, newton = _corrector(y_prev + ds * t, t, w, grad, hess, grad_mu)
        except (PullInError, SceneError) as e:
            # The predictor left the model's domain (s a >= 1, or a scene value out
            # of its range): close in on the edge, then stop there.
            if ds > 1e-4 * step:
                ds *= 0.5
                continue
            kind = PULL_IN if isinstance(e, PullInError) else 'domain edge'
            events.append(Event(kind, float('nan'), len(points), str(e)))
            break
        if y is None:
            if ds <= 1e-7:
                events.append(Event('stop', start + mu * span, len(points),
                                    'corrector failed at the smallest step'))
                break
            ds *= 0.5
            continue
        if t_new @ t < 0:                    # keep the orientation along the branch
            t_new = -t_new
        if maxwell:
            stable_new = bool(np.linalg.eigvalsh(H_new)[0] > 0)
            if stable_new != stable_last and t_new[-1] * t[-1] > 0 and ds > 1e-3 * step:
                # Stability changed in one step without a fold: near the pull-in a long
                # step may land on another branch; taken only once confirmed by shorter ones.
                ds *= 0.5
                continue
            stable_last = stable_new
        z, mu = y[:-1] / w, float(y[-1])
        if t_new[-1] * t[-1] < 0:
            # Under maxwell located to rounding (the pull-in voltage); else, as before
            # the Maxwell coupling, where t_mu, linear between the points, is 0.
            mu_f = _fold(y_prev, y, t, w, grad, hess, grad_mu) if maxwell else None
            if mu_f is None:
                frac = t[-1] / (t[-1] - t_new[-1])
                mu_f = float(y_prev[-1]) + frac * (mu - float(y_prev[-1]))
            events.append(_fold_event(par, scene, start + span * mu_f, len(points),
                                      points[-1][2], H_new))
        t = t_new
        points.append((mu, z.copy(), H_new))
        # Arclength control: lengthen while the corrector converges fast.
        if newton <= 3:
            ds = min(1.5 * ds, 10 * step)
        elif newton > 6:
            ds *= 0.5
        if mu >= 1.0 or mu < -1.0:
            break
    return _branch(par, scene, sc, start, span, points, events)


def _fold(y_prev, y_new, t, w, grad, hess, grad_mu, bisections: int = 48) -> float | None:
    """mu at the fold between the branch points y_prev (before it, tangent t) and y_new
    (after it): bisection along the chord between them, each point corrected onto the
    branch in the hyperplane normal to the chord, on the sign of the corrected
    tangent's mu part (0 at the fold), to rounding; None when a corrector fails."""
    chord = y_new - y_prev
    d = _unit(chord)
    lo, hi = 0.0, 1.0
    mu_lo = float(y_prev[-1])
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        y, _, t_mid, _ = _corrector(y_prev + mid * chord, d, w, grad, hess, grad_mu)
        if y is None:
            return None
        if t_mid[-1] * t[-1] > 0:
            lo, mu_lo = mid, float(y[-1])
        else:
            hi = mid
        if hi - lo <= 1e-13:
            break
    return mu_lo


def _fold_event(par: Parameter, scene: Scene, lam_f: float, index: int, H_before: np.ndarray,
                H_after: np.ndarray) -> Event:
    """The event of a fold at lam_f: 'pull-in' where a Maxwell voltage branch loses its
    stability there (MODEL.md 11), with the voltage and taxel; else 'fold'."""
    if (par.taxel is not None and scene.electromechanics == 'maxwell'
            and np.linalg.eigvalsh(H_before)[0] > 0 >= np.linalg.eigvalsh(H_after)[0]):
        return Event(PULL_IN, float(lam_f), index,
                     f'the voltage branch folds (Maxwell pull-in): taxel {par.taxel + 1} at '
                     f'{par.voltage_at(lam_f):.6g} V, stability lost')
    return Event(FOLD, lam_f, index, 'limit point: the branch turns back')


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _corrector(y, t, w, grad, hess, grad_mu, max_newton: int = 12, tol: float = 1e-11):
    """Newton on the bordered system; returns (y, H, tangent, iterations), y None on failure."""
    y_pred = y.copy()
    for it in range(1, max_newton + 1):
        z, mu = y[:-1] / w, float(y[-1])
        g = grad(z, mu)
        if not np.all(np.isfinite(g)):
            return None, None, None, it
        H = hess(z, mu)
        gm = grad_mu(z, mu)
        J = np.zeros((y.size, y.size))
        J[:-1, :-1] = H / w
        J[:-1, -1] = gm
        J[-1] = t
        r = np.concatenate([g, [t @ (y - y_pred)]])
        try:
            dy = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            return None, None, None, it
        y = y + dy
        if np.max(np.abs(dy)) < tol * max(1.0, float(np.max(np.abs(y)))):
            z, mu = y[:-1] / w, float(y[-1])
            H = hess(z, mu)
            J[:-1, :-1] = H / w
            J[:-1, -1] = grad_mu(z, mu)
            rhs = np.zeros(y.size)
            rhs[-1] = 1.0
            return y, H, _unit(np.linalg.solve(J, rhs)), it
    return None, None, None, max_newton


def _branch(par, scene, sc, start, span, points, events) -> Branch:
    lam = np.array([start + mu * span for mu, _, _ in points])
    q = np.array([z * sc.s for _, z, _ in points])
    eig = np.array([np.linalg.eigvalsh(H)[0] for _, _, H in points]) * sc.stiffness
    # G and theta are coordinates of q, whatever the parameter does to the anchors.
    geometry = Geometry(par.start_scene(start))
    pts = [geometry.points(qk) for qk in q]
    G, theta = [p.G for p in pts], [p.theta for p in pts]
    stable = eig > 0
    for e in events:
        if e.kind == 'domain edge':
            events[events.index(e)] = Event(e.kind, float(lam[-1]), e.index, e.note)
        if e.kind == PULL_IN and math.isnan(e.lam):
            # The DE stiffness, and with it the lowest eigenvalue, goes to zero at
            # pull-in: extrapolate the last two points linearly to eig = 0.
            lam_p = lam[-1]
            if len(lam) > 1 and eig[-1] != eig[-2]:
                lam_p = lam[-1] - eig[-1] * (lam[-1] - lam[-2]) / (eig[-1] - eig[-2])
            events[events.index(e)] = Event(PULL_IN, float(lam_p), e.index, e.note)
    for k in range(1, len(points)):
        if stable[k] != stable[k - 1] and not any(e.kind in (FOLD, PULL_IN) and e.index == k
                                                  for e in events):
            frac = eig[k - 1] / (eig[k - 1] - eig[k])
            events.append(Event(BIFURCATION, float(lam[k - 1] + frac * (lam[k] - lam[k - 1])), k,
                                'an eigenvalue crosses zero: stability changes'))
    events.sort(key=lambda e: e.index)
    return Branch(par.name, lam, q, np.array(G), np.array(theta), stable, eig, events)
