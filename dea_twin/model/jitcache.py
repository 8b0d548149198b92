"""Where numba keeps the compiled kernels: one cache directory per version of this package's source.

numba's ``cache=True`` keys a cached function on its own source file only. A compiled
function that calls a kernel of another file (``integrator.stage.solve_stage`` calls
``kernels._evaluate``) keeps the callee's machine code of the day it was compiled: after
an edit of kernels.py, the integrator's cache still runs the old kernel (seen here: an
edit that made the energy kernel 1.5x faster did not reach the integrator until its
cache was deleted). So the cache directory is named after a digest of every ``.py`` file
of ``dea_twin/model`` and its packages (:func:`source_digest`): any change there compiles
afresh, and two versions side by side do not share machine code.

Which directory (:func:`choose`), first match wins:

1. ``NUMBA_CACHE_DIR``, when set (the caller then owns the staleness);
2. ``dea_twin/model/__pycache__/numba-<digest>`` when the package folder is writable
   (a checkout, an editable or a per-user install): ``make``'s set-up and
   ``dea-twin warmup`` fill it once;
3. else ``$XDG_CACHE_HOME/dea_twin/numba-<digest>`` (``~/.cache`` by default), else the
   same under the temporary directory. A package folder that is not writable (a colcon
   install to /opt, a read-only container, a second user) would otherwise compile again
   in every process: numba needs to write next to the code it loads, so it skips a
   read-only cache. When the read-only package folder holds a cache (warmed at install),
   that cache is copied into the user's folder once (~6 MB, milliseconds), so even the
   first process of a new user loads machine code instead of compiling it.

numba's index also checks each source file's modification time and size, and its
cached paths embed the source's absolute folder, so a copied cache stays valid exactly
as long as the files it was compiled from. Imported first by :mod:`dea_twin.model`,
before any compiled function is defined (numba picks a function's cache directory when
it is decorated).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from collections.abc import Iterable

HERE = os.path.dirname(os.path.abspath(__file__))
ENV = 'NUMBA_CACHE_DIR'


def source_digest(paths: Iterable[str]) -> str:
    """12 hex digits of SHA-256 over the files' names and bytes, in sorted order."""
    h = hashlib.sha256()
    for path in sorted(paths):
        h.update(os.path.basename(path).encode())
        with open(path, 'rb') as f:
            h.update(f.read())
    return h.hexdigest()[:12]


def sources(here: str = HERE) -> list[str]:
    """The ``.py`` files in ``here`` and its packages (e.g. ``integrator/``), caches left out."""
    out = []
    for root, dirs, files in os.walk(here):
        dirs[:] = sorted(d for d in dirs if d != '__pycache__')
        out += [os.path.join(root, name) for name in files if name.endswith('.py')]
    return out


def folder_name(here: str = HERE) -> str:
    """``numba-<digest>`` of the ``.py`` files in ``here`` and its packages."""
    return f'numba-{source_digest(sources(here))}'


def cache_dir(here: str = HERE) -> str:
    """The in-package cache directory for this source: ``<here>/__pycache__/numba-<digest>``."""
    return os.path.join(here, '__pycache__', folder_name(here))


def user_cache_root() -> str:
    """``$XDG_CACHE_HOME/dea_twin``, or ``~/.cache/dea_twin``."""
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'dea_twin')


def writable(path: str) -> bool:
    """True when ``path`` (or, if it does not exist yet, its nearest existing parent) can be
    written: a file can be created in it (an actual try: ``os.access`` is wrong for root on
    a read-only mount on some kernels, and for ACLs)."""
    probe = path
    while not os.path.isdir(probe):
        parent = os.path.dirname(probe)
        if parent == probe:
            return False
        probe = parent
    try:
        tempfile.TemporaryFile(dir=probe).close()
    except OSError:
        return False
    return True


def has_cache(path: str) -> bool:
    """True when ``path`` holds numba index files (``*.nbi``) anywhere below it."""
    for _, _, files in os.walk(path):
        if any(name.endswith('.nbi') for name in files):
            return True
    return False


def seed(source: str, target: str) -> bool:
    """Copy the cache tree ``source`` into ``target`` unless ``target`` has one; True when
    copied. Copied to a sibling temporary folder first and renamed into place, so two
    processes seeding at once never see half a cache."""
    if not has_cache(source) or has_cache(target):
        return False
    parent = os.path.dirname(target)
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(dir=parent, prefix='.seed-')
    try:
        shutil.copytree(source, staging, dirs_exist_ok=True)
        try:
            os.rename(staging, target)
        except OSError:                  # another process got there first, or target exists
            shutil.copytree(staging, target, dirs_exist_ok=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return True


def choose(here: str = HERE) -> str:
    """The cache directory to use (see the module docstring for the order)."""
    if os.environ.get(ENV):
        return os.environ[ENV]
    package = cache_dir(here)
    if writable(package):
        return package
    name = folder_name(here)
    for root in (user_cache_root(), os.path.join(tempfile.gettempdir(), f'dea_twin-{os.getuid()}')):
        target = os.path.join(root, name)
        if writable(target):
            try:
                seed(package, target)
            except OSError:              # a copy that failed leaves numba to compile there
                pass
            return target
    return package                       # nothing writable: numba compiles in memory


def prune(directory: str) -> list[str]:
    """Remove the other ``numba-<digest>`` folders beside ``directory`` (machine code of
    older versions of this source, ~6 MB each, never loaded again); the paths removed.
    A ``NUMBA_CACHE_DIR`` of the user's (not named ``numba-*``) is left alone."""
    name, parent = os.path.basename(directory), os.path.dirname(directory)
    if not name.startswith('numba-') or not os.path.isdir(parent):
        return []
    removed = []
    for other in sorted(os.listdir(parent)):
        path = os.path.join(parent, other)
        if other.startswith('numba-') and other != name and os.path.isdir(path) \
                and not os.path.islink(path):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def configure() -> str | None:
    """Point numba's cache at :func:`choose`; the directory used, or None when numba is
    missing."""
    try:
        from numba.core import config
    except ImportError:  # pragma: no cover - numpy backend only
        return None
    config.CACHE_DIR = choose()
    return config.CACHE_DIR


configure()
