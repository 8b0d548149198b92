"""``fit``: weighted least squares of the twin against one device's measurements.

The problem: free parameters x (fit space, :mod:`.parameters`), residuals
r(x) = (model(x) - data) / sigma over every row, taxel and measured output with a sigma;
the engine is scipy's ``least_squares`` (trf, the keys' bounds, ``x_scale='jac'``).

The model of a row:

- steady-state rows (no ``t``): the twin's static answer to the row's command, rows
  solved in file order, each warm-started from the last (as a rig is swept); strokes
  from the reference (c) at the zero command, as ``State.stroke``;
- a time series (``t``): from the reference at rest, the command of row k held on
  (t_k, t_k+1], the outputs at t_k (``Twin.simulate`` over each stretch of one command).

Sensitivities. Static rows use the implicit-function theorem, not finite differences of
the solve: at an equilibrium grad V(q; p) = 0, so dq/dp = -H^-1 d(grad V)/dp with H the
banded Hessian at the answer (LAPACK's banded Cholesky); d(grad V)/dp is a central
difference of the gradient at fixed q (exact to rounding where V is linear in the
parameter, as for every stiffness), and the outputs' own dependence on q and p is
differentiated along dq/dp. One Jacobian costs one Cholesky and 2P gradients per row
instead of 2P re-solves of every row, and it does not inherit the solver's tolerance as
noise. A time series has no such shortcut here (forward sensitivities through the
implicit stepper are not built), so its Jacobian is a central difference, two
re-simulations per parameter, at a tight stepper tolerance (FIT_RTOL) so that the
integration error is not read as slope.

The report follows lmfit's: standard errors from the Jacobian at the optimum with the
given sigmas (covariance (J^T J)^-1 of the weighted residuals, not rescaled by the
reduced chi-square, which is reported beside them), correlations, and a verdict:
a direction of x along which the weighted Jacobian is (nearly) null cannot be told from
the data, and the fit says which combination is undetermined instead of printing the
estimates as results.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from scipy.optimize import least_squares

from ..model.errors import DeaTwinError
from ..model.command import Command
from ..model.geometry import BLOCK, Q_GY
from ..model.scene import Scene
from ..model.sensing import capacitance
from ..model.system import System
from ..model.twin import State, Twin
from .data import OUTPUTS, FitData
from .errors import CalibrationError
from .parameters import FreeParameter, overrides, parse_free, start

# Identifiability (lmfit reports, it does not judge; these thresholds are ours). Not
# identifiable: a near-null direction of the weighted Jacobian, or a standard error
# above MAX_RELATIVE_ERROR of its value. A correlation above MAX_CORRELATION is noted
# but is no verdict by itself: with the bias stiffness known, k_DE and k_S correlate
# +0.9999 on a voltage sweep and still come back within 0.2 % (test_fit.py).
NULL_RATIO = 1e-6       # smallest / largest singular value of the weighted Jacobian
MAX_CORRELATION = 0.995
MAX_RELATIVE_ERROR = 0.5
GRADIENT_STEP = 1e-6    # central difference of grad V in x (relative in log space)
FD_STEP = 1e-3          # central difference of a time series in x (log: 0.1 %)
FIT_RTOL = 1e-8         # the stepper's rtol in a fit: its error, rtol x the stroke scale, is
                        # noise in r(x); at the default 1e-4 a difference step of 1e-3 read
                        # it as slope and a damping fit never moved (test_fit.py)
PENALTY = 1e6           # residual of a trial point where the model does not solve


@dataclass(frozen=True)
class FitResult:
    """What a fit found (cf. scipy's OptimizeResult and lmfit's MinimizerResult).

    names (P,); estimates, std_errors: name -> value in the key's own units;
    correlation (P, P) in the order of names (in fit space: log values for positive
    keys); chi2_reduced: sum r^2 / (m - P); identifiable and warnings (one line each);
    scene: the scene with the estimates in it; predicted: output name -> (T, N) at the
    estimates; status, message: scipy's; nfev, njev; seconds [s]."""

    names: tuple[str, ...]
    estimates: dict[str, float]
    std_errors: dict[str, float]
    correlation: np.ndarray
    chi2_reduced: float
    identifiable: bool
    warnings: tuple[str, ...]
    scene: Scene
    predicted: dict[str, np.ndarray] = field(repr=False)
    residual_sigma: dict[str, np.ndarray] = field(repr=False)
    status: int = 0
    message: str = ''
    nfev: int = 0
    njev: int = 0
    seconds: float = 0.0

    def report(self) -> dict:
        """The JSON form (REPORT.json of ``dea-twin fit``)."""
        return {'names': list(self.names), 'estimates': self.estimates,
                'std_errors': {k: _json_number(v) for k, v in self.std_errors.items()},
                'correlation': [[_json_number(v) for v in row] for row in self.correlation],
                'chi2_reduced': _json_number(self.chi2_reduced),
                'identifiable': self.identifiable, 'warnings': list(self.warnings),
                'status': self.status, 'message': self.message, 'nfev': self.nfev,
                'njev': self.njev, 'seconds': self.seconds}


def _json_number(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _outputs_of(state: State) -> dict[str, np.ndarray]:
    """Every output of :data:`OUTPUTS` at a state, (N,) each."""
    return {'stroke': state.stroke, 'capacitance': state.capacitance, 'G_x': state.G[:, 0],
            'G_y': state.G[:, 1], 'theta': state.theta}


def _outputs_at(system: System, q: np.ndarray, q_ref: np.ndarray) -> dict[str, np.ndarray]:
    """The outputs at coordinates q (reference q_ref) of ``system``: what a State gives."""
    g = system.geometry
    p = g.points(q)
    return {'stroke': q[Q_GY::BLOCK] - q_ref[Q_GY::BLOCK],
            'capacitance': capacitance(system.scene, g.de_lengths(q, p)),
            'G_x': p.G[:, 0], 'G_y': p.G[:, 1], 'theta': p.theta}


class Problem:
    """The fit's residuals and Jacobian for one (scene, data, free, sigma): the problem,
    apart from the solver (scipy's ``least_squares``)."""

    def __init__(self, scene: Scene, data: FitData, free: tuple[FreeParameter, ...],
                 sigma: Mapping[str, float]):
        if data.taxels != scene.n:
            raise CalibrationError(f'{data.source} has {data.taxels} taxels, the scene {scene.n}')
        if data.t is not None and scene.dynamics == 'static':
            raise CalibrationError(f"{data.source} is a time series (column t) but the scene's "
                                   "dynamics is 'static': set dynamics (e.g. --set "
                                   'dynamics=inertial) and its keys')
        self.scene, self.data, self.free = scene, data, free
        self.used = _check_sigma(sigma, data)
        self.sigma = {k: float(sigma[k]) for k in self.used}
        self.size = sum(data.outputs[k].size for k in self.used)

    # -- the model ------------------------------------------------------------
    def scene_at(self, x: np.ndarray) -> Scene:
        return self.scene.replace(**overrides(self.free, x, self.scene))

    def predict(self, x: np.ndarray) -> tuple[dict[str, np.ndarray], Twin, list[State]]:
        """(outputs name -> (T, N), the twin, the static states per row (empty in time))."""
        try:
            twin = Twin(self.scene_at(x))
        except DeaTwinError as e:
            raise CalibrationError(f'the twin at {self.describe(x)} has no reference state: {e}') from None
        if self.data.t is None:
            return self._static(twin, x)
        return self._in_time(twin, x), twin, []

    def _static(self, twin: Twin, x: np.ndarray):
        kind = self.data.command
        states = []
        for k, row in enumerate(self.data.commands):
            try:
                st = twin.update(**{kind: row})
            except DeaTwinError as e:
                raise CalibrationError(f'row {k + 1} at {self.describe(x)}: {e}') from None
            if not st.ok:
                raise CalibrationError(f'row {k + 1} at {self.describe(x)} does not solve: '
                                       f'{st.message}')
            states.append(st)
        out = {name: np.array([_outputs_of(s)[name] for s in states]) for name in self.used}
        return out, twin, states

    def _in_time(self, twin: Twin, x: np.ndarray) -> dict[str, np.ndarray]:
        kind, t = self.data.command, self.data.t
        out = {name: np.empty_like(self.data.outputs[name]) for name in self.used}
        held, now, pending = np.zeros(self.scene.n), 0.0, []

        def flush() -> None:
            nonlocal now
            if not pending:
                return
            times = t[pending] - now
            traj = twin.simulate(times, rtol=FIT_RTOL, **{kind: held})
            if not traj.ok or len(traj.t) != len(times):
                raise CalibrationError(f'rows {pending[0] + 1}..{pending[-1] + 1} at '
                                       f'{self.describe(x)}: {traj.message}')
            for name in self.used:
                out[name][pending] = _trajectory_output(traj, name)
            now = float(t[pending[-1]])
            pending.clear()

        for k, row in enumerate(self.data.commands):
            pending.append(k)
            if not np.array_equal(row, held):
                flush()
                held = row
        flush()
        return out

    def residuals(self, outputs: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([((outputs[k] - self.data.outputs[k]) / self.sigma[k]).ravel()
                               for k in self.used])

    def describe(self, x: np.ndarray) -> str:
        return ', '.join(f'{p.name}={p.from_x(xi):.6g}' for p, xi in zip(self.free, x))

    # -- sensitivities ----------------------------------------------------------
    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """d r / d x, (m, P): implicit-function theorem for steady-state rows, central
        differences for a time series (module docstring)."""
        if self.data.t is None:
            return self._implicit_jacobian(x)
        J = np.empty((self.size, len(self.free)))
        for j in range(len(self.free)):
            h = FD_STEP * max(1.0, abs(x[j]))
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            J[:, j] = (self.residuals(self.predict(xp)[0])
                       - self.residuals(self.predict(xm)[0])) / (2 * h)
        return J

    def _implicit_jacobian(self, x: np.ndarray) -> np.ndarray:
        outputs, twin, states = self.predict(x)
        system = twin.system
        q_ref = twin.reference.q
        plus, minus, steps = [], [], []
        for j in range(len(self.free)):
            h = GRADIENT_STEP * max(1.0, abs(x[j]))
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            plus.append(System(self.scene_at(xp)))
            minus.append(System(self.scene_at(xm)))
            steps.append(h)

        def dq_dx(activation: np.ndarray, voltage: np.ndarray | None, q: np.ndarray) -> np.ndarray:
            """(n, P): -H^-1 d(grad V)/dx at an equilibrium q of the command."""
            energy = system.energy(activation, voltage)
            band = energy.hessian_band(q)
            factor = scipy.linalg.cholesky_banded(band)
            dg = np.column_stack([(_gradient(sp, activation, voltage, q)
                                   - _gradient(sm, activation, voltage, q)) / (2 * h)
                                  for sp, sm, h in zip(plus, minus, steps)])
            return -scipy.linalg.cho_solve_banded((factor, False), dg)

        ref = twin.reference
        dq_ref = dq_dx(ref.activation, ref.voltage, q_ref)
        blocks = {name: np.empty((self.data.rows, self.scene.n, len(self.free))) for name in self.used}
        # The outputs at fixed q read a few keys only (radius, lengths, permittivity,
        # thickness): a parameter whose +-h systems give bitwise the same outputs at the
        # first row enters them nowhere, and its fixed-q term is skipped (a stiffness fit
        # spent 40 % of its time computing zeros).
        reads = [not all(np.array_equal(u, v) for u, v in zip(
                     _outputs_at(sp, states[0].q, q_ref).values(),
                     _outputs_at(sm, states[0].q, q_ref).values()))
                 for sp, sm in zip(plus, minus)]
        for k, st in enumerate(states):
            dq = dq_dx(st.activation, st.voltage, st.q)
            for j, (sp, sm, h) in enumerate(zip(plus, minus, steps)):
                # total derivative: along dq/dx (and dq_ref/dx) at fixed p, plus at fixed q
                e = 1e-3 * h
                a = _outputs_at(system, st.q + e * dq[:, j], q_ref + e * dq_ref[:, j])
                b = _outputs_at(system, st.q - e * dq[:, j], q_ref - e * dq_ref[:, j])
                for name in self.used:
                    blocks[name][k, :, j] = (a[name] - b[name]) / (2 * e)
                if reads[j]:
                    c, d = _outputs_at(sp, st.q, q_ref), _outputs_at(sm, st.q, q_ref)
                    for name in self.used:
                        blocks[name][k, :, j] += (c[name] - d[name]) / (2 * h)
        return np.vstack([(blocks[name] / self.sigma[name]).reshape(-1, len(self.free))
                          for name in self.used])


def _gradient(system: System, activation: np.ndarray, voltage: np.ndarray | None,
              q: np.ndarray) -> np.ndarray:
    """grad V (n,) of ``system`` at q under a command: a voltage command's activation is
    that system's own (it depends on full_activation_voltage, a parameter like any)."""
    if voltage is not None:
        activation = Command.of(system.scene, voltage=voltage).activation
    return system.energy(activation, voltage).gradient(q)


def _trajectory_output(traj, name: str) -> np.ndarray:
    if name == 'G_x':
        return traj.G[:, :, 0]
    if name == 'G_y':
        return traj.G[:, :, 1]
    return getattr(traj, name)


def _check_sigma(sigma: Mapping[str, float], data: FitData) -> tuple[str, ...]:
    """The outputs a fit compares: every one with a sigma; CalibrationError for a sigma
    of an output the data lack, a bad value, or a measured output without a sigma."""
    if not isinstance(sigma, Mapping) or not sigma:
        raise CalibrationError('--sigma names no output (e.g. --sigma stroke=1e-7)')
    for name, s in sigma.items():
        if name not in OUTPUTS:
            raise CalibrationError(f'--sigma {name!r}: not an output (known: {", ".join(OUTPUTS)})')
        if name not in data.outputs:
            raise CalibrationError(f'--sigma {name!r}: {data.source} has no {name} columns')
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not (math.isfinite(s) and s > 0):
            raise CalibrationError(f'--sigma {name}={s!r}: must be a finite number > 0 '
                                   '(the noise of that output, in its SI unit)')
    missing = [k for k in data.outputs if k not in sigma]
    if missing:
        raise CalibrationError(f'{data.source} measures {", ".join(missing)} but --sigma gives '
                               'no noise for it (add it, or drop the columns)')
    return tuple(k for k in OUTPUTS if k in sigma)


def _verdict(J: np.ndarray, x: np.ndarray, free: tuple[FreeParameter, ...]):
    """(cov_x, correlation, identifiable, warnings) from the weighted Jacobian at x."""
    _, s, Vt = np.linalg.svd(J, full_matrices=False)
    warnings = []
    if not (s.size and s[0] > 0):
        raise CalibrationError('the data do not depend on any free parameter (a zero Jacobian)')
    tiny = s <= NULL_RATIO * s[0]
    for row in Vt[tiny]:
        warnings.append(_null_direction(row, free))
    # (J^T J)^-1 by the SVD; an exactly null direction gets a floor of 1e-12 s_max, so its
    # standard errors are huge but finite and its correlations +-1, as lmfit's would be
    cov = (Vt.T / np.maximum(s, 1e-12 * s[0]) ** 2) @ Vt
    se = np.sqrt(np.diag(cov))
    corr = np.clip(cov / np.outer(se, se), -1.0, 1.0)
    undetermined = bool(np.any(tiny))
    for p, xi, e in zip(free, x, se):
        rel = e if p.log else e / max(abs(p.from_x(xi)), 1e-300)
        if math.isfinite(rel) and rel > MAX_RELATIVE_ERROR:
            undetermined = True
            warnings.append(f'{p.name}: standard error {100 * rel:.0f} % of its value')
    pairs = [f'{free[i].name}~{free[j].name} {corr[i, j]:+.4f}'
             for i in range(len(free)) for j in range(i + 1, len(free))
             if abs(corr[i, j]) > MAX_CORRELATION]
    if pairs:                   # a note: small standard errors still fix both of a pair
        warnings.append(f'strongly correlated (|r| > {MAX_CORRELATION}): ' + ', '.join(pairs))
    return cov, corr, not undetermined, tuple(warnings)


def _null_direction(v: np.ndarray, free: tuple[FreeParameter, ...]) -> str:
    """One line naming the combination of parameters a null direction v of J leaves free."""
    big = [i for i in range(len(v)) if abs(v[i]) >= 0.2 * np.max(np.abs(v))]
    names = [free[i].name for i in big]
    logs = all(free[i].log for i in big)
    same = len({np.sign(v[i]) for i in big}) == 1
    listed = ', '.join(names[:-1]) + f' and {names[-1]}' if len(names) > 1 else names[0]
    if len(big) == 1:
        return f'{names[0]} is not determined by the data (fix it with --set)'
    if logs and same:
        return (f'only the ratio of {listed} is determined: scaling them together leaves the '
                'residuals unchanged (fix one with --set)')
    if logs:
        return f'only a product of powers of {listed} is determined (fix one with --set)'
    return f'only a combination of {listed} is determined (fix one with --set)'


def fit(scene: Scene, data: FitData, free, sigma: Mapping[str, float], *,
        max_nfev: int = 200) -> FitResult:
    """Fit the free parameters of ``scene`` to ``data`` (module docstring).

    free: ``key`` / ``key:per_taxel`` names (list or comma text) or FreeParameters;
    sigma: output name -> noise standard deviation [SI]. Raises CalibrationError (or
    DataError) before any solve for bad input, and when the twin does not solve at the
    start values."""
    t0 = time.perf_counter()
    if not isinstance(scene, Scene):
        raise CalibrationError(f'scene must be a dea_twin.Scene, got {type(scene).__name__}')
    if not isinstance(data, FitData):
        raise CalibrationError(f'data must be a FitData (calibration.read_csv), got '
                               f'{type(data).__name__}')
    params = free if (isinstance(free, tuple) and free and
                      all(isinstance(p, FreeParameter) for p in free)) else parse_free(free, scene)
    problem = Problem(scene, data, params, sigma)
    x0 = start(params, scene)
    if problem.size <= len(params):
        raise CalibrationError(f'{problem.size} measurements for {len(params)} free parameters: '
                               'a fit needs more measurements than parameters')
    r0 = problem.residuals(problem.predict(x0)[0])         # raises if the start does not solve
    lo, hi = np.array([p.bounds_x() for p in params]).T
    cache: dict[bytes, np.ndarray] = {x0.tobytes(): r0}

    def fun(x: np.ndarray) -> np.ndarray:
        key = x.tobytes()
        if key not in cache:
            try:
                cache.clear()
                cache[key] = problem.residuals(problem.predict(x)[0])
            except CalibrationError:
                cache[key] = np.full(problem.size, PENALTY)
        return cache[key]

    def jac(x: np.ndarray) -> np.ndarray:
        return problem.jacobian(x)

    sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method='trf', x_scale='jac',
                        max_nfev=max_nfev)
    outputs = problem.predict(sol.x)[0]
    r = problem.residuals(outputs)
    J = sol.jac                          # at sol.x (a linear loss: not modified)
    cov, corr, identifiable, warnings = _verdict(J, sol.x, params)
    se_x = np.sqrt(np.diag(cov))
    estimates = {p.name: p.from_x(xi) for p, xi in zip(params, sol.x)}
    std_errors = {p.name: float(estimates[p.name] * e if p.log else e)
                  for p, e in zip(params, se_x)}
    dof = max(r.size - len(params), 1)
    return FitResult(
        names=tuple(p.name for p in params), estimates=estimates, std_errors=std_errors,
        correlation=corr, chi2_reduced=float(r @ r / dof), identifiable=identifiable,
        warnings=warnings, scene=problem.scene_at(sol.x), predicted=outputs,
        residual_sigma={k: (outputs[k] - data.outputs[k]) / problem.sigma[k] for k in problem.used},
        status=int(sol.status), message=str(sol.message), nfev=int(sol.nfev),
        njev=int(sol.njev or 0), seconds=time.perf_counter() - t0)
