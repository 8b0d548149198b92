"""The compiled kernels' cache directory follows the model's source (dea_twin/model/jitcache.py)."""

import os
import shutil

from dea_twin.model import jitcache


def test_the_digest_changes_with_any_source_file(tmp_path):
    for name in ('kernels.py', 'dynamics_kernels.py'):
        shutil.copy(os.path.join(jitcache.HERE, name), tmp_path / name)
    paths = [str(tmp_path / 'kernels.py'), str(tmp_path / 'dynamics_kernels.py')]
    before = jitcache.source_digest(paths)
    assert jitcache.source_digest(reversed(paths)) == before          # order-free
    with open(paths[0], 'a') as f:                                     # an edit of the callee
        f.write('\n# edited\n')
    assert jitcache.source_digest(paths) != before
