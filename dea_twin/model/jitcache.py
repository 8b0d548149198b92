"""Where numba keeps the compiled kernels: one cache directory per version of this package's source.

numba's ``cache=True`` keys a cached function on its own source file only. A compiled
function that calls a kernel of another file (``integrator._stage`` calls
``kernels._evaluate``) keeps the callee's machine code of the day it was compiled: after
an edit of kernels.py, integrator.py's cache still runs the old kernel (seen here: an
edit that made the energy kernel 1.5x faster did not reach the integrator until its
cache was deleted). So the cache directory is named after a digest of every ``.py`` file
of ``dea_twin/model`` (:func:`source_digest`): any change there compiles afresh, and two
versions side by side do not share machine code. ``NUMBA_CACHE_DIR``, when set, wins
(the caller then owns the staleness). Imported first by :mod:`dea_twin.model`, before
any compiled function is defined (numba picks a function's cache directory when it is
decorated).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable

HERE = os.path.dirname(os.path.abspath(__file__))


def source_digest(paths: Iterable[str]) -> str:
    """12 hex digits of SHA-256 over the files' names and bytes, in sorted order."""
    h = hashlib.sha256()
    for path in sorted(paths):
        h.update(os.path.basename(path).encode())
        with open(path, 'rb') as f:
            h.update(f.read())
    return h.hexdigest()[:12]


def cache_dir() -> str:
    """The cache directory for this source: ``dea_twin/model/__pycache__/numba-<digest>``."""
    sources = [os.path.join(HERE, name) for name in os.listdir(HERE) if name.endswith('.py')]
    return os.path.join(HERE, '__pycache__', f'numba-{source_digest(sources)}')


def configure() -> str | None:
    """Point numba's cache at :func:`cache_dir` unless NUMBA_CACHE_DIR is set; the directory
    used, or None when numba is missing."""
    try:
        from numba.core import config
    except ImportError:  # pragma: no cover - numpy backend only
        return None
    if os.environ.get('NUMBA_CACHE_DIR'):
        return config.CACHE_DIR
    config.CACHE_DIR = cache_dir()
    return config.CACHE_DIR


configure()
