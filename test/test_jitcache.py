"""The compiled kernels' cache directory follows the model's source (dea_twin/model/jitcache.py)."""

import os
import shutil
import subprocess
import sys

from dea_twin.model import jitcache


def test_the_digest_changes_with_any_source_file(tmp_path):
    for name in ('kernels.py', 'integrator.py'):
        shutil.copy(os.path.join(jitcache.HERE, name), tmp_path / name)
    paths = [str(tmp_path / 'kernels.py'), str(tmp_path / 'integrator.py')]
    before = jitcache.source_digest(paths)
    assert jitcache.source_digest(reversed(paths)) == before          # order-free
    with open(paths[0], 'a') as f:                                     # an edit of the callee
        f.write('\n# edited\n')
    assert jitcache.source_digest(paths) != before


def test_numba_uses_the_directory_of_this_source_unless_told_otherwise(tmp_path):
    code = ('import dea_twin, numba.core.config as c, dea_twin.model.jitcache as j; '
            'print(c.CACHE_DIR); print(j.cache_dir())')
    env = {k: v for k, v in os.environ.items() if k != 'NUMBA_CACHE_DIR'}
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=env, check=True).stdout.split()
    assert out[0] == out[1] and os.path.basename(out[0]).startswith('numba-')
    env['NUMBA_CACHE_DIR'] = str(tmp_path)
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=env, check=True).stdout.split()
    assert out[0] == str(tmp_path)
