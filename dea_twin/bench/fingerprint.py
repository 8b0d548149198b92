"""Bitwise fingerprint of the twin's outputs, for refactors that must not change a number.

    python -m dea_twin.bench.fingerprint -o before.npz          # on the old code
    python -m dea_twin.bench.fingerprint --compare before.npz   # on the new code

A fixed set of computations on scenes that differ from the defaults (soft bias, gravity
off, prestretch, a folded array, bistable springs, the fidelity levels, every integrator
scheme, both dynamics levels, chained advance() calls with a held and a changed command,
modes, linearize, trace through a snap-through, a small study in-process, simulate and
chained advance() through the hardware of MODEL.md 12) writes every
float array it produces to one ``.npz``. ``--compare`` runs the same set and exits 1 unless
every array is bitwise equal to the stored one (NaN equal to NaN), printing the largest
difference of each array that is not. Used for issue 20 (docs/STRUCTURE.md).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator

import numpy as np

CONFIG = 'config/three_taxel.yaml'
DYNAMIC = 'config/three_taxel_dynamic.yaml'
BISTABLE = 'config/bistable_one_taxel.yaml'
# Fields that measure the host, not the computation.
CLOCKS = frozenset({'wall_time', 'seconds', 'elapsed'})


def _floats(prefix: str, obj) -> Iterator[tuple[str, np.ndarray]]:
    """Every float/int array (or number) attribute of a result record, by name."""
    fields = getattr(obj, '__dataclass_fields__', None) or {}
    names = list(fields) or [n for n in dir(obj) if not n.startswith('_')]
    for name in names:
        try:
            value = getattr(obj, name)
        except Exception:       # a property that does not apply to this record
            continue
        if callable(value) or name in CLOCKS:
            continue
        arr = np.asarray(value) if isinstance(value, (np.ndarray, float, int, bool, np.number)) \
            else None
        if arr is not None and arr.dtype.kind in 'fiub':
            yield f'{prefix}.{name}', arr


def _state(prefix: str, state) -> Iterator[tuple[str, np.ndarray]]:
    yield f'{prefix}.q', np.asarray(state.q)
    yield f'{prefix}.stroke', np.asarray(state.stroke)
    yield f'{prefix}.capacitance', np.asarray(state.capacitance)
    yield f'{prefix}.physical', np.asarray(state.physical)
    yield f'{prefix}.status', np.asarray(int(state.result.status) if state.result else -1)


def _statics() -> Iterator[tuple[str, np.ndarray]]:
    from dea_twin import Twin, load_scene
    cases = {
        'soft': dict(bias_stiffness=1.2e4),
        'nograv': dict(gravity=0.0, bias_stiffness=3e5),
        'stretched': dict(prestretch=0.013, de_stiffness=[18000.0, 21000.0, 19600.0]),
        'folded': dict(prestretch=-0.2),
        'tension': dict(membrane_model='tension_only', prestretch=-0.002),
        'linear_fid': dict(fidelity='linear', bias_stiffness=2e5),
        'frame': dict(frame_stiffness=[3e3, 5e3]),
    }
    for name, over in cases.items():
        twin = Twin(load_scene(CONFIG, **over))
        yield from _state(f'static.{name}.ref', twin.state)
        for k, act in enumerate(([0, 1, 0], [0.3, 0.7, 1.0], [1, 1, 1], [0, 0, 0])):
            yield from _state(f'static.{name}.a{k}', twin.update(activation=act))
        yield from _state(f'static.{name}.v', twin.update(voltage=[1200.0, 3700.0, 0.0]))
        yield from _state(f'static.{name}.reconf',
                          twin.reconfigure(bias_stiffness=2.5e4, activation_drop=0.23))
    twin = Twin(load_scene(BISTABLE))
    yield from _state('static.bistable.ref', twin.state)
    for k, act in enumerate(np.linspace(0, 1, 6)):
        yield from _state(f'static.bistable.a{k}', twin.update(activation=[act]))


def _trace() -> Iterator[tuple[str, np.ndarray]]:
    from dea_twin import load_scene
    from dea_twin.model.continuation import trace
    for name, path, spec, over, stop in (
            ('soft', CONFIG, 'voltage:2', dict(bias_stiffness=1.2e4), 4500.0),
            ('bistable', BISTABLE, 'activation:1', {}, 1.0)):
        branch = trace(load_scene(path, **over), spec, 0.0, stop)
        yield from _floats(f'trace.{name}', branch)
        yield f'trace.{name}.events', np.array([[e.lam for e in branch.events]], float)


def _dynamics() -> Iterator[tuple[str, np.ndarray]]:
    from dea_twin import Twin, load_scene
    t = np.linspace(0.0, 0.03, 61)
    base = dict(bias_stiffness=4e6, de_damping=0.2, electrode_resistance=2e6)
    for level in ('inertial', 'quasi_static'):
        twin = Twin(load_scene(DYNAMIC, dynamics=level, **base))
        traj = twin.simulate(t, voltage=[0.0, 3600.0, 1800.0])
        yield from _floats(f'sim.{level}', traj)
        traj = twin.simulate(t, activation=[0.2, 0.0, 0.9], rtol=3e-6)
        yield from _floats(f'sim.{level}.tight', traj)
        yield from _floats(f'modes.{level}', twin.modes())
        ss = twin.linearize()
        for m in 'ABCD':
            yield f'lin.{level}.{m}', np.asarray(getattr(ss, m))
        chain = Twin(load_scene(DYNAMIC, dynamics=level, **base))
        for k in range(40):
            v = [0.0, 4000.0, 0.0] if k < 25 else [2500.0, 0.0, 0.0]
            traj = chain.advance(0.001, voltage=v)
            yield from _floats(f'adv.{level}.{k}', traj)
    for scheme in ('esdirk5', 'esdirk4', 'esdirk3', 'trbdf2'):
        yield from _scheme(scheme, False)
    yield from _scheme('trapezoidal', True)
    yield from _scheme('esdirk5', True)


def _scheme(scheme: str, fixed: bool) -> Iterator[tuple[str, np.ndarray]]:
    from dea_twin import Twin, load_scene
    from dea_twin.model import response
    from dea_twin.model.integrator import IntegratorOptions
    twin = Twin(load_scene(DYNAMIC, bias_stiffness=6e6, mass_damping=25.0))
    u = np.array([3000.0, 0.0, 4200.0])
    opts = IntegratorOptions(rtol=2e-5, stroke_scale=1e-4, scheme=scheme, fixed_step=fixed,
                             first_step=2e-5 if fixed else 0.0)
    _, _, _, raw, final, _ = response.run(twin, np.linspace(0, 0.01, 21), u, True, 2e-5,
                                          options=opts)
    yield from _floats(f'scheme.{scheme}.{int(fixed)}', raw)
    yield from _floats(f'scheme.{scheme}.{int(fixed)}.final', final)


def _study() -> Iterator[tuple[str, np.ndarray]]:
    from dea_twin import Twin, load_scene
    scene = load_scene(CONFIG, gravity=4.0)
    for k, kb in enumerate(np.geomspace(8e3, 5e6, 7)):
        twin = Twin(scene.replace(bias_stiffness=float(kb)) if hasattr(scene, 'replace')
                    else load_scene(CONFIG, gravity=4.0, bias_stiffness=float(kb)))
        yield from _state(f'study.{k}', twin.update(activation=[1.0, 0.5, 0.0]))


def _hardware() -> Iterator[tuple[str, np.ndarray]]:
    """The response through the hardware (MODEL.md 12): simulate and a chain of advance
    through a delayed, slewing, quantised, current-limited amplifier with faults, a
    breakdown field and noisy sensors (both walk hardware_response.Walk)."""
    from dea_twin import Twin, load_scene
    keys = dict(amplifier_delay=7e-4, amplifier_slew_rate=1.6e6, amplifier_bits=9,
                amplifier_current_limit=3e-4, capacitance_noise=2e-13,
                capacitance_drift=3e-13, capacitance_drift_time=3e-3, stroke_noise=1e-8,
                noise_seed=4, faults=['short:1@0.0027', 'stuck:3@0.0019'])
    u = [800.0, 3200.0, 2100.0]
    for name, over in (('amp', {}), ('ideal', dict(electrode_resistance=0.0,
                                                   amplifier_current_limit=0.0,
                                                   breakdown_field=1.0e8))):
        twin = Twin(load_scene(DYNAMIC, **{**keys, **over}))
        traj = twin.simulate(np.linspace(0.0, 0.006, 25)[1:], voltage=u)
        yield from _floats(f'hw.sim.{name}', traj)
        yield f'hw.sim.{name}.events', np.array([[e.time, e.taxel] for e in traj.events],
                                                float).reshape(-1, 2)
        chain = Twin(load_scene(DYNAMIC, **{**keys, **over}))
        for k in range(8):
            st = chain.advance(0.001, voltage=u if k < 6 else [0.0, 1000.0, 0.0])
            yield from _state(f'hw.adv.{name}.{k}', st)
            yield f'hw.adv.{name}.{k}.measured', np.array([st.measured_capacitance,
                                                            st.measured_stroke])
            yield f'hw.adv.{name}.{k}.amplifier', np.asarray(st.amplifier_output)


SECTIONS: dict[str, Callable[[], Iterator[tuple[str, np.ndarray]]]] = {
    'statics': _statics, 'trace': _trace, 'dynamics': _dynamics, 'study': _study,
    'hardware': _hardware}


def fingerprint() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for section in SECTIONS.values():
        for name, arr in section():
            if name in out:
                raise RuntimeError(f'fingerprint name {name} twice')
            out[name] = np.array(arr)
    return out


def compare(old: dict, new: dict) -> list[str]:
    """The differences of new from old, one line each (empty: bitwise the same)."""
    lines = [f'missing now: {k}' for k in sorted(set(old) - set(new))]
    lines += [f'new now: {k}' for k in sorted(set(new) - set(old))]
    for k in sorted(set(old) & set(new)):
        a, b = old[k], new[k]
        if a.shape != b.shape or a.dtype != b.dtype:
            lines.append(f'{k}: shape/dtype {a.shape} {a.dtype} -> {b.shape} {b.dtype}')
        elif not np.array_equal(a, b, equal_nan=a.dtype.kind == 'f'):
            d = np.nanmax(np.abs(a.astype(float) - b.astype(float)))
            lines.append(f'{k}: differs, largest |diff| {d:.3e}')
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='python -m dea_twin.bench.fingerprint',
                                 description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument('-o', '--output', help='write the fingerprint here (.npz)')
    g.add_argument('--compare', help='compare with this stored fingerprint (.npz)')
    args = ap.parse_args(argv)
    new = fingerprint()
    if args.output:
        np.savez_compressed(args.output, **new)
        print(f'{len(new)} arrays, {sum(a.size for a in new.values())} values -> {args.output}')
        return 0
    with np.load(args.compare) as f:
        old = {k: f[k] for k in f.files}
    lines = compare(old, new)
    for line in lines:
        print(line)
    print(f'{len(old)} arrays compared: '
          + ('bitwise the same' if not lines else f'{len(lines)} differ'))
    return 1 if lines else 0


if __name__ == '__main__':
    sys.exit(main())
