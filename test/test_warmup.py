"""Ready at once (dea_twin/model/warmup.py, jitcache.py): after the warm-up nothing compiles,
and a read-only package folder still loads machine code instead of compiling it.

The oracle is numba's own report: its compile events (``numba.core.event``) and its
cache's debug lines (``NUMBA_DEBUG_CACHE``: "data saved" is a compile written to disk).
"""

import os
import shutil
import subprocess
import sys
import textwrap

import pytest

from dea_twin.model import jitcache

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = os.path.join(ROOT, 'dea_twin')

# Scenes and calls unlike the warm-up's own (other N, per-taxel values, gravity off, a
# frame, fidelity switched live, dynamics switched live, voltages, counts). A kernel
# specialisation that appears after the warm-up (compiled, or loaded from the cache) is a
# path the warm-up missed, or one that depends on a value: whatever the cache holds.
AFTER_WARMUP = textwrap.dedent('''
    import gc, numpy as np
    from numba.core.dispatcher import Dispatcher
    from dea_twin.model import warmup
    from dea_twin.model.scene import Scene
    from dea_twin.model.twin import Twin
    from dea_twin.model.continuation import trace
    WARM
    def loaded():
        return {(d.py_func.__qualname__, str(sig)) for d in gc.get_objects()
                if isinstance(d, Dispatcher) for sig in d.overloads}
    before = loaded()
    s = Scene.from_params(dict(taxels=5, spacer_radius=[0.002, 0.0025, 0.003, 0.0025, 0.002],
                               gravity=0.0, frame_stiffness=500.0, bias_stiffness=3e6))
    t = Twin(s)
    t.update(activation=[0, 0.5, 1, 0, 0]); t.update(voltage=[0, 0, 3000, 0, 0])
    for level in ('linear', 'reduced', 'auto', 'full'):
        t.reconfigure(fidelity=level); t.update(activation=[0.3, 0, 0, 0, 0.3])
    t.reconfigure(bias_stiffness=4e6)
    trace(s, 'activation:3', 0.0, 0.8, max_points=5)
    d = Twin(s.replace(**warmup.DYNAMIC, de_mass=2e-5, spacer_mass=0.02))
    d.simulate(np.linspace(0, 3e-3, 7), voltage=[0, 0, 2500, 0, 0])
    for _ in range(3):
        d.advance(1e-3, activation=[0, 0, 1, 0, 0])
    d.advance(2e-6, voltage=[1000, 0, 0, 0, 0])
    d.modes(2); d.linearize()
    d.reconfigure(dynamics='quasi_static'); d.advance(1e-3, activation=[1, 0, 0, 0, 0])
    d.reconfigure(dynamics='static'); d.update(activation=[0, 1, 0, 0, 0])
    g = Twin(s.replace(membrane_model='neo_hookean')); g.update(activation=[0, 0.5, 0, 0, 0])
    g.system.energy(np.array([0, 0.5, 0, 0, 0.0])).evaluate(g.state.q)
    m = Twin(s.replace(**warmup.DYNAMIC, membrane_model='gent', electromechanics='maxwell',
                       de_locking=50.0))
    m.simulate(np.linspace(0, 1e-3, 3), voltage=[0, 2000, 0, 0, 0]); m.modes(2); m.linearize()
    print(sorted({name for name, _ in loaded() - before}))
''')


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != jitcache.ENV}
    env.update(extra)
    return env


def test_nothing_compiles_after_the_warm_up():
    # the check can fail: without the dynamic path, the stepper's kernels appear later
    out = subprocess.run([sys.executable, '-c', AFTER_WARMUP.replace('WARM', "warmup.warm(['static'])")],
                         capture_output=True, text=True, env=_env(), timeout=900, cwd=ROOT)
    assert '_integrate' in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]
    out = subprocess.run([sys.executable, '-c', AFTER_WARMUP.replace('WARM', 'warmup.warm()')], capture_output=True, text=True,
                         env=_env(), timeout=900, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == '[]', (
        f'compiled after the warm-up (a path or type the warm-up misses): {out.stdout[-2000:]}')


def test_a_cache_is_seeded_once_and_atomically(tmp_path):
    source, target = tmp_path / 'pkg' / 'numba-x', tmp_path / 'user' / 'numba-x'
    (source / 'model_abc').mkdir(parents=True)
    (source / 'model_abc' / 'k.f-1.py311.nbi').write_bytes(b'index')
    (source / 'model_abc' / 'k.f-1.py311.1.nbc').write_bytes(b'code')
    assert jitcache.seed(str(source), str(target))
    assert (target / 'model_abc' / 'k.f-1.py311.1.nbc').read_bytes() == b'code'
    (target / 'model_abc' / 'k.f-1.py311.1.nbc').write_bytes(b'newer')
    assert not jitcache.seed(str(source), str(target))          # a cache there is kept
    assert (target / 'model_abc' / 'k.f-1.py311.1.nbc').read_bytes() == b'newer'
    assert not jitcache.seed(str(tmp_path / 'empty'), str(tmp_path / 'other'))
    assert [p.name for p in (tmp_path / 'user').iterdir()] == ['numba-x']   # no staging left


def test_numba_cache_dir_wins_and_the_package_folder_is_the_default(tmp_path):
    code = ('import dea_twin, numba.core.config as c, dea_twin.model.jitcache as j; '
            'print(c.CACHE_DIR); print(j.cache_dir())')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=_env(), check=True).stdout.split()
    assert out[0] == out[1]
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=_env(NUMBA_CACHE_DIR=str(tmp_path)), check=True).stdout.split()
    assert out[0] == str(tmp_path)


def _read_only_run(home: str, command: str) -> subprocess.CompletedProcess:
    """``command`` in a mount namespace where the package folder is a read-only bind mount."""
    script = (f'mount --bind -o ro {PACKAGE} {PACKAGE} && '
              f'HOME={home} XDG_CACHE_HOME= NUMBA_DEBUG_CACHE=1 {command}')
    return subprocess.run(['unshare', '-m', '--propagation', 'private', 'bash', '-c', script],
                          capture_output=True, text=True, timeout=600, env=_env(), cwd=ROOT)


@pytest.mark.skipif(shutil.which('unshare') is None, reason='unshare (util-linux) not installed')
def test_a_read_only_package_folder_loads_the_warm_cache_instead_of_compiling(tmp_path):
    probe = subprocess.run(['unshare', '-m', 'true'], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f'no mount namespace here: {probe.stderr.decode().strip()[:200]}')
    warm = subprocess.run([sys.executable, '-m', 'dea_twin.cli', 'warmup', '--path', 'static'],
                          capture_output=True, text=True, env=_env(), cwd=ROOT, timeout=900)
    assert warm.returncode == 0, warm.stderr[-2000:]
    solve = f'{sys.executable} -m dea_twin.cli solve config/three_taxel.yaml --set taxels=4'
    out = _read_only_run(str(tmp_path), solve)
    assert out.returncode == 0, out.stderr[-2000:]
    assert 'data loaded' in out.stdout + out.stderr
    assert 'data saved' not in out.stdout + out.stderr, 'compiled although a cache was there'
    seeded = tmp_path / '.cache' / 'dea_twin' / jitcache.folder_name()
    assert jitcache.has_cache(str(seeded))
    # the package folder really was read-only in there (so the test can fail)
    out = _read_only_run(str(tmp_path), f'touch {PACKAGE}/probe')
    assert out.returncode != 0 and 'Read-only' in out.stderr
