"""Benchmarks of the time response: work-precision against scipy, and real-time factors.

* :func:`work_precision`: a 50 ms step response of N = 3 (config/three_taxel_dynamic.yaml,
  taxel 2 to 3 kV) integrated by the project's TR-BDF2 (:mod:`dea_twin.model.integrator`)
  and by scipy.integrate.solve_ivp's Radau, BDF and LSODA, all calling the same
  compiled force (:func:`dea_twin.model.dynamics_kernels.rates`) and the same Jacobian (the
  compiled band of K, the compiled length gradients for D and the couplings). Error =
  the largest stroke error over the 51 output times and the taxels, relative to the
  largest stroke, against Radau at rtol 1e-8 (cross-checked against LSODA at rtol
  1e-8: the difference is reported as reference_cross_check). Time: the best of
  ``repeats`` calls. solve_ivp's atol is rtol times each component's typical size.
* :func:`real_time_factor`: simulated seconds per wall second of a step response at
  N = 3, 100, 1000 (the dynamic scene's terms on :func:`dea_twin.bench.core.scene_for`).

Each returns a list of records (dicts), for ``make bench`` to write.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
from scipy.integrate import solve_ivp

from ..model import integrator, kernels, response
from ..model.dynamics_kernels import rates
from ..model.dynamics import INERTIAL
from ..scenefile import load_scene
from ..model.twin import Twin
from .core import scene_for

HERE = os.path.dirname(os.path.abspath(__file__))
SCENE = os.path.join(HERE, '..', '..', 'config', 'three_taxel_dynamic.yaml')
DYNAMIC_KEYS = dict(dynamics='inertial', mass_damping=40.0, de_damping=0.16,
                    silicone_damping=0.16, bias_damping=20.0, de_relaxation_strength=0.1,
                    de_relaxation_time=0.1, silicone_relaxation_strength=0.1,
                    silicone_relaxation_time=0.1, electrode_resistance=1.0e6)


DEFAULT_SCHEME = integrator.IntegratorOptions().scheme
OUR_SCHEMES = {name: f"{label} (dea_twin{', default' if name == DEFAULT_SCHEME else ''})"
               for name, label in (('esdirk5', 'ESDIRK5'), ('esdirk4', 'ESDIRK4'),
                                   ('esdirk3', 'ESDIRK3'), ('trbdf2', 'TR-BDF2'))}
SCIPY = ('solve_ivp Radau', 'solve_ivp BDF', 'solve_ivp LSODA')


class FirstOrder:
    """The inertial equations as y' = f(y), y = (q, q', e, Q of the R > 0 taxels), with the
    compiled force and a dense Jacobian from the compiled band (for solve_ivp)."""

    def __init__(self, twin: Twin, u: np.ndarray):
        self.twin = twin
        self.d = d = response.dynamic_system(twin.system)
        self.u = np.asarray(u, dtype=float)
        self.n, self.N = d.n, d.N
        self.charged = np.flatnonzero(d.R > 0)
        N, n = self.N, self.n
        self._w = dict(fv=np.zeros(n), fe=np.zeros((N, 4)), fQ=np.zeros(N),
                       L=np.empty((N, 5)), UX=np.empty((N, 5)), UY=np.empty((N, 5)),
                       UT=np.empty((N, 5)), C=np.empty(N), vde=np.empty(N), a=np.empty(N),
                       kw=np.empty((N, 5)), l0w=np.empty((N, 5)), et=np.empty((N, 5)),
                       g=np.empty(n), bT=np.empty((n, 11)), W=np.empty((N, 5)),
                       sc=kernels.local_scratch())
        self.evaluations = 0
        self.jacobians = 0

    def pack(self, y: integrator.DynState) -> np.ndarray:
        return np.concatenate([y.q, y.v, y.e.reshape(-1), y.Q[self.charged]])

    def unpack(self, y: np.ndarray):
        n, N = self.n, self.N
        q, v = y[:n], y[n:2 * n]
        e = y[2 * n:2 * n + 4 * N].reshape(N, 4)
        Q = self.d.capacitance(q) * self.u
        Q[self.charged] = y[2 * n + 4 * N:]
        return q, v, e, Q

    def f(self, t, y):
        self.evaluations += 1
        q, v, e, Q = self.unpack(y)
        w = self._w
        rates(np.ascontiguousarray(q), np.ascontiguousarray(v),
              np.ascontiguousarray(e), Q, self.u, INERTIAL, self.d.packed(),
              w['fv'], w['fe'], w['fQ'], w['L'], w['UX'], w['UY'], w['UT'], w['C'],
              w['vde'], w['a'], w['kw'], w['l0w'], w['et'], w['g'], w['bT'], w['W'], w['sc'])
        return np.concatenate([v, w['fv'], w['fe'].reshape(-1), w['fQ'][self.charged]])

    def jac(self, t, y):
        """The Jacobian of f (dense), as linearize builds it, at y."""
        self.jacobians += 1
        d = self.d
        q, v, e, Q = self.unpack(y)
        n, N = self.n, self.N
        C = d.capacitance(q)
        vde = d.de_voltage(q, Q, self.u)
        a = d.activation(vde)
        K = d.stiffness(q, a, e)
        Gl = d.length_gradients(q)
        D = d.damping_matrix(q)
        tau = d.tau
        Minv = 1.0 / d.mass
        nb = 4 * N
        nc = len(self.charged)
        J = np.zeros((2 * n + nb + nc,) * 2)
        J[:n, n:2 * n] = np.eye(n)
        J[n:2 * n, :n] = -Minv[:, None] * K
        J[n:2 * n, n:2 * n] = -Minv[:, None] * D
        for i in range(N):
            for t_ in range(4):
                k = 2 * n + 4 * i + t_
                J[n:2 * n, k] = Minv * d.gk[i, t_] * Gl[i, t_]
                J[k, :n] = Gl[i, t_] / tau[i, t_]
                J[k, k] = -1.0 / tau[i, t_]
        for k, i in enumerate(self.charged):
            row = 2 * n + nb + k
            J[row, row] = -1.0 / (d.R[i] * C[i])
        return J


def _step_twin(keys: dict | None = None, scene=None) -> Twin:
    scene = scene if scene is not None else load_scene(SCENE)
    return Twin(scene.replace(**keys) if keys else scene)


def work_precision(repeats: int = 3, quick: bool = False) -> list[dict]:
    """Error against wall time of a 50 ms step response, N = 3 (see the module doc)."""
    twin = _step_twin()
    u = np.array([0.0, 3000.0, 0.0])
    t_out = np.linspace(0, 0.05, 51)[1:]
    d = response.dynamic_system(twin.system)
    y0 = response.initial_state(twin, d)
    fo = FirstOrder(twin, u)
    opts_scale = response.stroke_scale(twin, u, True, d)
    n, N = d.n, d.N
    typical = np.concatenate([np.full(n, opts_scale), np.full(n, opts_scale * 2 * np.pi * 100),
                              np.full(4 * N, opts_scale),
                              np.full(len(fo.charged), float(np.max(d.capacitance(y0.q)))
                                      * float(np.max(u)))])

    def scipy_solve(method, rtol):
        return solve_ivp(fo.f, (0, t_out[-1]), fo.pack(y0), method=method, t_eval=t_out,
                         jac=fo.jac, rtol=rtol, atol=rtol * typical)

    # The reference: Radau at rtol 1e-8, cross-checked by LSODA at rtol 1e-8.
    ref = scipy_solve('Radau', 1e-8)
    s_ref = ref.y[d.stroke_index].T - twin.reference.reference_y
    scale = float(np.max(np.abs(s_ref)))
    check = scipy_solve('LSODA', 1e-8)
    cross = float(np.max(np.abs((check.y[d.stroke_index].T - twin.reference.reference_y)
                                - s_ref))) / scale
    records = []

    def best_interleaved(runs: dict, rounds: int) -> dict:
        """{key: (best wall [s], last output)} of ``runs`` {key: fn}. The runs take turns
        (each round runs every one once), so a slow spell of the shared machine costs
        each run a sample, not one run all of its samples (seen: a default-rtol point
        at twice its time, best of 7 back to back)."""
        best = {k: (np.inf, None) for k in runs}
        for _ in range(rounds):
            for k, fn in runs.items():
                t0 = time.perf_counter()
                out = fn()
                best[k] = (min(best[k][0], time.perf_counter() - t0), out)
        return best

    ours = ((1e-3, 1e-4, 1e-5) if quick else (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8))
    runs = {}
    for scheme in OUR_SCHEMES:
        for rtol in ours:
            opts = integrator.IntegratorOptions(rtol=rtol, stroke_scale=opts_scale, scheme=scheme)
            integrator.integrate(d, y0, t_out, u, INERTIAL, opts)        # warm-up
            runs[scheme, rtol] = (lambda o=opts: integrator.integrate(d, y0, t_out, u,
                                                                      INERTIAL, o))
    for (scheme, rtol), (wall, (raw, _)) in best_interleaved(
            runs, max(repeats, 3 if quick else 7)).items():
        s = raw.q[:, d.stroke_index] - twin.reference.reference_y
        records.append({'method': OUR_SCHEMES[scheme], 'scheme': scheme, 'rtol': rtol,
                        'wall_s': wall, 'error': float(np.max(np.abs(s - s_ref))) / scale,
                        'ok': raw.code == integrator.OK, 'steps': raw.steps,
                        'newton': raw.newton_iterations,
                        'factorisations': raw.factorisations,
                        'reference_cross_check': cross})
    runs = {(method, rtol): (lambda m=method, r=rtol: scipy_solve(m, r))
            for method in ('Radau', 'BDF', 'LSODA')
            for rtol in ((1e-2,) if quick else (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6))}
    for (method, rtol), (wall, sol) in best_interleaved(runs, repeats).items():
        if sol.success and sol.y.shape[1] == len(t_out):
            s = sol.y[d.stroke_index].T - twin.reference.reference_y
            err = float(np.max(np.abs(s - s_ref))) / scale
        else:
            err = float('nan')
        records.append({'method': f'solve_ivp {method}', 'rtol': rtol, 'wall_s': wall,
                        'error': err, 'ok': bool(sol.success),
                        'f_evaluations': int(sol.nfev), 'jacobians': int(sol.njev),
                        'reference_cross_check': cross})
    return records


def real_time_factor(sizes=(3, 100, 1000), durations=(0.01, 0.05)) -> list[dict]:
    """Simulated seconds per wall second of a step response (taxel N/2 to 3 kV) over each
    of ``durations`` [s] (its first 10 ms, where the steps are shortest, and the 50 ms
    of the N = 3 target's response) at the default rtol, the dynamic scene's terms on
    scene_for(N); the whole Twin.simulate from the reference state."""
    return [r for duration in durations for r in _real_time_factor(sizes, duration)]


def _real_time_factor(sizes, duration: float) -> list[dict]:
    records = []
    for n in sizes:
        twin = _step_twin(DYNAMIC_KEYS, scene_for(n))
        u = np.zeros(n)
        u[n // 2] = 3000.0
        twin.simulate([1e-4], voltage=np.zeros(n))          # compile / warm up
        twin.state = twin.reference
        t0 = time.perf_counter()
        traj = twin.simulate(np.linspace(0, duration, 11)[1:], voltage=u)
        wall = time.perf_counter() - t0
        records.append({'taxels': n, 'simulated_s': duration, 'wall_s': wall,
                        'integrator_s': traj.wall_time, 'real_time_factor': duration / wall,
                        'steps': traj.steps, 'newton': traj.newton_iterations,
                        'rtol': traj.rtol, 'ok': bool(traj.ok)})
    return records




def schemes_fixed_step(steps=(2e-5, 1e-5, 5e-6)) -> list[dict]:
    """TR-BDF2 against the trapezoidal rule (its first stage alone) at fixed steps, on an
    undamped 20 ms step response of N = 3 (nominal scene, taxel 1 to 3 kV, no gravity):
    the stroke error against the trapezoidal rule at 1 us, and the drift of T + V (which
    is conserved exactly by the equations), relative to the energy the step released."""
    twin = Twin(load_scene(None, gravity=0.0))
    u = np.array([3000.0, 0.0, 0.0])
    t_out = np.linspace(0, 0.02, 201)[1:]
    d = response.dynamic_system(twin.system)
    y0 = response.initial_state(twin, d)
    a = d.activation(u)
    scale = response.stroke_scale(twin, u, True, d)
    ref = integrator.integrate(d, y0, t_out, u, INERTIAL, integrator.IntegratorOptions(
        first_step=1e-6, fixed_step=True, scheme='trapezoidal', stroke_scale=scale))[0]
    s_ref = ref.q[:, d.stroke_index]
    E0 = d.potential(y0.q, a, y0.e)
    released = E0 - d.potential(twin.update(voltage=u).q, a, d.relaxed(twin.state.q))
    twin.state = twin.reference
    records = []
    for scheme in integrator.SCHEMES:
        for h in steps:
            opts = integrator.IntegratorOptions(first_step=h, fixed_step=True, scheme=scheme,
                                                stroke_scale=scale)
            integrator.integrate(d, y0, t_out, u, INERTIAL, opts)
            raw = integrator.integrate(d, y0, t_out, u, INERTIAL, opts)[0]
            E = np.array([d.kinetic(raw.v[k]) + d.potential(raw.q[k], a, raw.e[k])
                          for k in range(len(raw.t))])
            records.append({'scheme': scheme, 'h_s': h, 'steps': raw.steps,
                            'wall_s': raw.wall_time,
                            'stroke_error': float(np.max(np.abs(raw.q[:, d.stroke_index]
                                                                - s_ref))) / scale,
                            'energy_drift': float(np.max(np.abs(E - E0))) / released})
    return records


# The hardware of MODEL.md 12 in the step response's rows (issue 22's speed target): the
# sensors alone, and everything a rig has (the amplifier's delay, slew and bits too).
NOISE_KEYS = {'capacitance_noise': 2e-13, 'capacitance_drift': 1e-13,
              'capacitance_drift_time': 0.02, 'stroke_noise': 1e-7, 'noise_seed': 7}
HARDWARE_KEYS = dict(NOISE_KEYS, amplifier_delay=2e-4, amplifier_slew_rate=5e5,
                     amplifier_bits=12)


def step_response_time(repeats: int = 7, keys: dict | None = None) -> dict:
    """The whole ``Twin.simulate`` of the 50 ms step response (N = 3, the dynamic scene,
    taxel 2 to 3 kV, 51 output times) at the scene's default rtol: the best of
    ``repeats`` calls from the reference state [s] (the static stroke of the command,
    which rtol is relative to, is computed once per command and kept). keys: scene keys
    to change (e.g. :data:`NOISE_KEYS`); a twin with hardware starts each call from
    ``Twin.reset`` (the reference at its current time: its sensor stream runs forward)."""
    twin = _step_twin(keys)
    u = np.array([0.0, 3000.0, 0.0])
    t = np.linspace(0, 0.05, 51)
    best, traj = np.inf, None
    for _ in range(repeats):
        if twin.hardware.active:
            twin.reset()
        else:
            twin.state = twin.reference
        t0 = time.perf_counter()
        traj = twin.simulate(t, voltage=u)
        best = min(best, time.perf_counter() - t0)
    return {'wall_s': best, 'integrator_s': traj.wall_time, 'rtol': traj.rtol,
            'steps': traj.steps, 'ok': bool(traj.ok), 'keys': dict(keys or {})}


def advance_rate(time_steps=(1e-3, 1e-4), seconds: float = 1.0) -> list[dict]:
    """The node's step path in-process: ``Twin.advance(time_step, voltage=u)`` called back
    to back for ``seconds`` of wall time (what the node's timer does at real_time_factor
    0, without the executor and the publishing), on config/three_taxel_dynamic.yaml
    after a step to 3 kV on taxel 2 (the first 10 ms of the response after its first
    step, which also solves the command's static stroke, then settled: both are timed).
    achieved = simulated / wall time; per_step_us the mean wall time
    of one call, integrator_us its compiled loop."""
    records = []
    for dt in time_steps:
        twin = _step_twin()
        u = np.array([0.0, 3000.0, 0.0])
        for phase in ('ringing', 'settled'):
            if phase == 'settled':
                twin.simulate([0.2], voltage=u)
            else:
                # warm up: the first call of a command also solves its static stroke (the
                # stroke scale, once per command); not a step's cost
                twin.advance(dt, voltage=np.zeros(3))
                twin.advance(dt, voltage=u)
            t_sim0 = twin.state.t
            calls, integ = 0, 0.0
            limit = 0.01 if phase == 'ringing' else np.inf   # the ringing: its first 10 ms
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds and twin.state.t - t_sim0 < limit - dt / 2:
                st = twin.advance(dt, voltage=u)
                calls += 1
                integ += st.result.solve_time
            wall = time.perf_counter() - t0
            records.append({'time_step_s': dt, 'phase': phase, 'calls': calls,
                            'simulated_s': twin.state.t - t_sim0, 'wall_s': wall,
                            'achieved_factor': (twin.state.t - t_sim0) / wall,
                            'per_step_us': wall / calls * 1e6,
                            'integrator_us': integ / calls * 1e6})
        records.append(_changing(dt))
    return records


CHANGING_STEPS = 300     # calls of the 'changing' phase (a new command every call)


def changing_command(t: float) -> np.ndarray:
    """The 'changing' phase's command at time t [s]: 3 kV +- 0.5 kV at 5 Hz on taxel 2, as
    the closed loop of dea_twin/ros/loop.py sends it (a new value every step)."""
    return np.array([0.0, 3000.0 + 500.0 * math.sin(2 * math.pi * 5.0 * t), 0.0])


def _changing(dt: float) -> dict:
    """A controller's pattern: a new command every call, CHANGING_STEPS calls from rest;
    timed, and its strokes against the same chain at rtol 1e-9 (max_error_m)."""
    def chain(rtol=None):
        twin = _step_twin()
        strokes, integ = [], 0.0
        t0 = time.perf_counter()
        for k in range(CHANGING_STEPS):
            st = twin.advance(dt, voltage=changing_command(k * dt), rtol=rtol)
            strokes.append(st.stroke)
            integ += st.result.solve_time
        return np.array(strokes), time.perf_counter() - t0, integ
    chain()                                      # warm: the first command's static solve
    got, wall, integ = chain()
    ref = chain(1e-9)[0]
    return {'time_step_s': dt, 'phase': 'changing', 'calls': CHANGING_STEPS,
            'simulated_s': CHANGING_STEPS * dt, 'wall_s': wall,
            'achieved_factor': CHANGING_STEPS * dt / wall,
            'per_step_us': wall / CHANGING_STEPS * 1e6,
            'integrator_us': integ / CHANGING_STEPS * 1e6,
            'max_error_m': float(np.max(np.abs(got - ref))),
            'max_stroke_m': float(np.max(np.abs(ref)))}


# step_rate's --toggle [s of simulated time] per phase: ringing, a step and back every
# 20 ms (the 107 Hz mode, ~3 % damped, rings for ~50 ms, so the array never settles)
NODE_PHASES = {'ringing': 0.02, 'settled': 0.0}


def node_rates(time_steps=(1e-3, 1e-4), seconds: float = 6.0) -> list[dict]:
    """The running node's achieved real-time factor at each time_step (real_time_factor 0:
    as fast as it can), from its /diagnostics: :mod:`dea_twin.ros.step_rate` in a child
    process on loopback DDS, a ROS_DOMAIN_ID in 100..140; per phase of NODE_PHASES
    ('ringing': the step command to taxel 2 and back every 20 ms of simulated time, so
    the array never settles; 'settled': no command). A failed run gives a record with
    'error'."""
    import subprocess
    import sys
    from ..ros.env import own_domain
    out = []
    k = 0
    for dt in time_steps:
        for phase, toggle in NODE_PHASES.items():
            domain = 100 + (own_domain(first=0, count=41) + k) % 41
            k += 1
            try:
                p = subprocess.run([sys.executable, '-m', 'dea_twin.ros.step_rate',
                                    '--time-step', repr(dt), '--seconds', repr(seconds),
                                    '--toggle', repr(toggle), '--json', '--domain',
                                    str(domain)], capture_output=True, text=True,
                                   timeout=seconds + 120)
                rec = (json.loads(p.stdout.strip().splitlines()[-1]) if p.returncode == 0
                       else {'time_step_s': dt, 'error': p.stderr[-300:]})
            except (subprocess.TimeoutExpired, ValueError, IndexError) as e:
                rec = {'time_step_s': dt, 'error': str(e)[:300]}
            rec['phase'] = phase
            out.append(rec)
    return out


def measure(quick: bool = False, output: str | None = None, ros: bool = True) -> dict:
    """Everything the dynamics section of docs/BENCHMARKS.md shows (records only), and
    the work-precision PNG in ``output`` (bench_dynamics_wp.png). ros: also run the node
    (:func:`node_rates`)."""
    rec = {'work_precision': work_precision(repeats=2 if quick else 3, quick=quick),
           'step_response': step_response_time(),
           'step_response_noise': step_response_time(keys=NOISE_KEYS),
           'step_response_hardware': step_response_time(keys=HARDWARE_KEYS),
           'real_time_factor': real_time_factor((3, 100) if quick else (3, 100, 1000)),
           'advance': advance_rate(seconds=0.2 if quick else 1.0),
           'node': node_rates(seconds=4.0 if quick else 8.0) if ros else []}
    if output is not None:
        rec['png'] = 'bench_dynamics_wp.png'
        plot_work_precision(rec['work_precision'], os.path.join(output, rec['png']))
    return rec


def plot_work_precision(records: list[dict], path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.8))
    marks = dict(zip(list(OUR_SCHEMES.values()) + list(SCIPY), 'osx+^vD'))
    for method, mk in marks.items():
        pts = [(r['wall_s'], r['error'], r['rtol']) for r in records
               if r['method'] == method and r['ok'] and r['error'] == r['error']]
        if not pts:
            continue
        w, e, tol = zip(*pts)
        ax.loglog(np.array(w) * 1e3, e, '-' + mk, label=method)
        for x, y, tt in pts:
            ax.annotate(f'{tt:g}', (x * 1e3, y), fontsize=6, alpha=0.6,
                        xytext=(3, 2), textcoords='offset points')
    ax.set_xlabel('wall time [ms] (best of repeats)')
    ax.set_ylabel('max stroke error / max stroke')
    ax.set_title('50 ms step response, N = 3 (labels: rtol)')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fastest_scipy(records: list[dict], error: float):
    """The fastest scipy run with an error <= error: (wall [s], record) or (None, None)."""
    ok = [r for r in records if r['method'] in SCIPY and r['ok'] and r['error'] <= error]
    if not ok:
        return None, None
    r = min(ok, key=lambda r: r['wall_s'])
    return r['wall_s'], r


def _scipy_at(records: list[dict], error: float):
    """scipy's wall time at exactly ``error``: per method, its work-precision curve
    interpolated log-log between the two runs that bracket the error (a method whose
    runs do not bracket it is left out), and any run at an error no larger (it bounds
    the cost of that error from above); the fastest. (wall [s], method) or (None, None)."""
    t_run, run = _fastest_scipy(records, error)
    best = (None, None) if run is None else (t_run, run['method'])
    for method in SCIPY:
        pts = sorted((r['error'], r['wall_s']) for r in records
                     if r['method'] == method and r['ok'] and r['error'] > 0)
        for (e0, w0), (e1, w1) in zip(pts, pts[1:]):
            if e0 <= error <= e1 and e1 > e0:
                f = np.log(error / e0) / np.log(e1 / e0)
                w = float(np.exp(np.log(w0) + f * np.log(w1 / w0)))
                if best[0] is None or w < best[0]:
                    best = (w, method)
                break
    return best


def equal_error_ratios(records: list[dict], scheme: str = DEFAULT_SCHEME) -> list[dict]:
    """Per point of ``scheme``: the ratio of wall times (scipy / ours) at equal error, two
    ways: against scipy's cost of our error (:func:`_scipy_at`: its curves interpolated
    to our error, or a faster run at an error no larger; 'ratio') and against the
    fastest scipy run at an error no larger ('ratio_run', which favours us where the
    next scipy run is much more accurate than we are)."""
    out = []
    for r in records:
        if r.get('scheme') != scheme or not r['ok']:
            continue
        t_s, best = _fastest_scipy(records, r['error'])
        t_i, method = _scipy_at(records, r['error'])
        out.append({'rtol': r['rtol'], 'error': r['error'], 'wall_s': r['wall_s'],
                    'scipy': None if best is None else f"{best['method']} rtol {best['rtol']:g}",
                    'scipy_wall_s': t_s,
                    'ratio_run': None if t_s is None else t_s / r['wall_s'],
                    'scipy_interpolated': method, 'scipy_interpolated_wall_s': t_i,
                    'ratio': None if t_i is None else t_i / r['wall_s']})
    return out


def targets(rec: dict, default_rtol: float) -> list[dict]:
    """Issue 9 item 6's targets, met or missed, from the records of :func:`measure`."""
    out = []
    sr = rec['step_response']
    out.append({'target': 'N = 3, 50 ms step response at the default rtol in <= 5 ms of wall '
                          'time (>= 10x real time)',
                'measured': f"{sr['wall_s'] * 1e3:.2f} ms (rtol {sr['rtol']:g}; integrator "
                            f"{sr['integrator_s'] * 1e3:.2f} ms, {sr['steps']} steps)",
                'met': bool(sr['ok'] and sr['wall_s'] <= 5e-3)})
    for name, what in (('step_response_noise', 'the sensors on (noise, drift)'),
                       ('step_response_hardware', 'the sensors and the amplifier on (delay, '
                                                  'slew, bits)')):
        hw = rec.get(name)
        if hw is not None:
            out.append({'target': f'the same with {what}: >= 10x real time (issue 22)',
                        'measured': f"{hw['wall_s'] * 1e3:.2f} ms ({0.05 / hw['wall_s']:.1f}x "
                                    f"real time, {hw['steps']} steps)",
                        'met': bool(hw['ok'] and hw['wall_s'] <= 5e-3)})
    ratios = equal_error_ratios(rec['work_precision'])
    at = [r for r in ratios if r['rtol'] == default_rtol]
    have = [r['ratio'] for r in ratios if r['ratio'] is not None]
    if at and at[0]['ratio'] is not None:
        a = at[0]
        out.append({'target': '>= 20x faster than the fastest scipy integrator at equal error '
                              '(the default rtol; scipy at our error: its curves interpolated)',
                    'measured': f"{a['ratio']:.1f}x at rtol {default_rtol:g} (error "
                                f"{a['error']:.1e}: {a['wall_s'] * 1e3:.2f} ms against "
                                f"{a['scipy_interpolated']} "
                                f"{a['scipy_interpolated_wall_s'] * 1e3:.1f} ms; against its "
                                f"nearest more accurate run, {a['scipy']}: "
                                f"{a['ratio_run']:.1f}x); {min(have):.1f}x .. {max(have):.1f}x "
                                'over the rtol points',
                    'met': bool(a['ratio'] >= 20)})
    rows = sorted((r for r in rec['real_time_factor'] if r['taxels'] == 100),
                  key=lambda r: -r['simulated_s'])
    if rows:
        # read on the N = 3 target's response (50 ms); its first 10 ms shown too
        out.append({'target': 'N = 100 at least real time (step response, 50 ms; its first '
                              '10 ms alongside)',
                    'measured': '; '.join(f"{r['real_time_factor']:.2f}x over "
                                          f"{r['simulated_s'] * 1e3:g} ms ({r['wall_s'] * 1e3:.1f} "
                                          'ms wall)' for r in rows),
                    'met': bool(rows[0]['ok'] and rows[0]['real_time_factor'] >= 1)})
    for dt in sorted({r['time_step_s'] for r in rec['advance']}, reverse=True):
        rows = [r for r in rec['advance'] if r['time_step_s'] == dt]
        node = [r for r in rec.get('node', []) if r['time_step_s'] == dt
                and r.get('reported_factor') is not None]
        inproc = ', '.join(f"{r['phase']} {r['achieved_factor']:.2f}x "
                           f"({r['per_step_us']:.0f} us/step)" for r in rows)
        if node:
            worst = min(node, key=lambda r: r['reported_factor'])
            out.append({'target': f'the node keeps real time at time_step {dt * 1e3:g} ms '
                                  '(achieved factor at real_time_factor 0, its /diagnostics)',
                        'measured': ', '.join(f"{r.get('phase', '')} {r['reported_factor']:.2f}x"
                                              for r in node)
                                    + f'; advance() alone, in-process: {inproc}',
                        'met': bool(worst['reported_factor'] >= 1)})
        else:
            worst = min(rows, key=lambda r: r['achieved_factor'])
            out.append({'target': f'the node keeps real time at time_step {dt * 1e3:g} ms '
                                  '(node not run: advance() in-process, no executor)',
                        'measured': inproc, 'met': bool(worst['achieved_factor'] >= 1)})
    return out


def markdown(rec: dict, default_rtol: float) -> str:
    wp = rec['work_precision']
    s = ['## Time response (issue 9 item 6; dea_twin/bench/dynamics.py)\n']
    if rec.get('png'):
        s.append(f"![dynamics work-precision]({rec['png']})\n")
    cross = wp[0]['reference_cross_check'] if wp else float('nan')
    s.append('50 ms step response of config/three_taxel_dynamic.yaml (taxel 2 to 3 kV), '
             'error = largest stroke error over 50 output times and the taxels, relative to '
             'the largest stroke, against solve_ivp Radau at rtol 1e-8 (LSODA at rtol 1e-8 '
             f'differs from it by {cross:.1e}). scipy calls the same compiled force and '
             'Jacobian. Time: best of repeats of the integration alone.\n')
    s.append('| method | rtol | error | wall [ms] | steps / f-evals | Newton / Jacobians |')
    s.append('|---|---:|---:|---:|---:|---:|')
    for r in wp:
        ours = 'steps' in r
        s.append(f"| {r['method']} | {r['rtol']:g} | {r['error']:.2e} | {r['wall_s'] * 1e3:.3g} | "
                 f"{r['steps'] if ours else r['f_evaluations']} | "
                 f"{r['newton'] if ours else r['jacobians']} |")
    s.append('\nAt equal error: our point against what our error costs scipy (its '
             'work-precision curves interpolated log-log to our error, or a run at an error '
             'no larger where that is faster; the fastest method), and against the fastest '
             'scipy run whose error is no larger (that run is more accurate than ours, so '
             'this ratio favours us):\n')
    s.append(f'| rtol | error | {OUR_SCHEMES[DEFAULT_SCHEME]} [ms] | scipy at that error '
             '[ms] | ratio | fastest scipy run at <= that error | [ms] | ratio |')
    s.append('|---:|---:|---:|---|---:|---|---:|---:|')

    for r in equal_error_ratios(wp):
        s.append(f"| {r['rtol']:g} | {r['error']:.2e} | {r['wall_s'] * 1e3:.3g} | "
                 + ('n/a | n/a' if r['ratio'] is None else
                    f"{r['scipy_interpolated']} {r['scipy_interpolated_wall_s'] * 1e3:.3g} | "
                    f"{r['ratio']:.1f}x") + ' | '
                 + ('n/a | | n/a |' if r['ratio_run'] is None else
                    f"{r['scipy']} | {r['scipy_wall_s'] * 1e3:.3g} | {r['ratio_run']:.1f}x |"))
    sr = rec['step_response']
    s.append(f"\nWhole `Twin.simulate` of that response (51 output times, default rtol "
             f"{sr['rtol']:g}): {sr['wall_s'] * 1e3:.2f} ms, of which the integrator "
             f"{sr['integrator_s'] * 1e3:.2f} ms ({sr['steps']} steps).\n")
    s.append('Real-time factor (step response of taxel N/2 to 3 kV, the dynamic terms on '
             '`scene_for(N)`, whole `Twin.simulate` incl. the static stroke of the command):\n')
    s.append('| N | simulated [ms] | wall [ms] | integrator [ms] | steps | real-time factor |')
    s.append('|---:|---:|---:|---:|---:|---:|')
    for r in rec['real_time_factor']:
        s.append(f"| {r['taxels']} | {r['simulated_s'] * 1e3:g} | {r['wall_s'] * 1e3:.3g} | "
                 f"{r['integrator_s'] * 1e3:.3g} | {r['steps']} | {r['real_time_factor']:.3g} |")
    s.append("\nThe node's step path (`Twin.advance(time_step, voltage=u)` back to back, "
             'in-process: the upper bound of what the node achieves at real_time_factor 0; '
             "the node's executor and publishing come on top):\n")
    s.append('| time_step [ms] | phase | calls | per call [us] | integrator [us] '
             '| achieved factor |')
    s.append('|---:|---|---:|---:|---:|---:|')
    for r in rec['advance']:
        s.append(f"| {r['time_step_s'] * 1e3:g} | {r['phase']} | {r['calls']} | "
                 f"{r['per_step_us']:.0f} | {r['integrator_us']:.0f} | "
                 f"{r['achieved_factor']:.3g} |")
    changing = [r for r in rec['advance'] if r['phase'] == 'changing']
    if changing:
        s.append('\n"changing": a new command every call (3 kV +- 0.5 kV at 5 Hz on taxel 2, '
                 "a controller's pattern) from rest; its largest stroke error against the same "
                 'chain at rtol 1e-9: ' + '; '.join(
                     f"{r['max_error_m']:.2g} m of a {r['max_stroke_m'] * 1e6:.2g} um stroke at "
                     f"{r['time_step_s'] * 1e3:g} ms" for r in changing) + '.')
    if rec.get('node'):
        s.append('\nThe running node (`dea-twin run config/three_taxel_dynamic.yaml --ros-args -p '
                 'time_step:=DT -p real_time_factor:=0`, loopback DDS; '
                 f"`python -m dea_twin.ros.step_rate`, ringing: `--toggle {NODE_PHASES['ringing']:g}`, "
                 f"the step command and back every {NODE_PHASES['ringing'] * 1e3:g} ms of "
                 'simulated time, so it also publishes every step to that subscriber; '
                 'settled: no command, so a batch is capped at '
                 '20 ms of simulated time, docs/ROS.md): the achieved factor it reports in '
                 '/diagnostics, and the slope of its sim_time over the messages\' arrival:\n')
        s.append('| time_step [ms] | phase | achieved factor (reported) | steps/s '
                 '| sim_time slope |')
        s.append('|---:|---|---:|---:|---:|')
        for r in rec['node']:
            ph = r.get('phase', '')
            if r.get('reported_factor') is None:
                s.append(f"| {r['time_step_s'] * 1e3:g} | {ph} | n/a "
                         f"({r.get('error', '')[:80]}) | | |")
                continue
            sl = r.get('slope_factor')
            s.append(f"| {r['time_step_s'] * 1e3:g} | {ph} | {r['reported_factor']:.3g} | "
                     f"{r['steps_per_s']:.0f} | {'n/a' if sl is None else f'{sl:.3g}'} |")
    s.append('\n| target | measured | met |')
    s.append('|---|---|---|')
    for t in targets(rec, default_rtol):
        s.append(f"| {t['target']} | {t['measured']} | {'yes' if t['met'] else '**no**'} |")
    return '\n'.join(s) + '\n'


def main() -> None:  # pragma: no cover - a manual run
    import json
    rec = measure(quick=True)
    print(json.dumps(rec, default=float))


if __name__ == '__main__':  # pragma: no cover
    main()
