"""Pieces shared by the benchmarks: their scenes and the machine they ran on."""

from __future__ import annotations

import os
import platform

from ..model.scene import Scene
from ..scenefile import load_scene


def scene_for(n: int) -> Scene:
    """N taxels with the nominal per-segment pre-strain (d scales with N), no gravity
    for N > 3: under gravity a long array tips over (docs/PHYSICS.md), which is not a
    timing case."""
    return load_scene(None, taxels=n, prestretch=0.01 * n / 3, gravity=0.0 if n > 3 else 9.81)


def machine() -> str:
    """One line naming the CPU, the OS, Python and the numerics libraries."""
    import numpy
    import scipy

    from ..model import kernels
    try:
        import numba
        nb = f', numba {numba.__version__}'
    except ImportError:
        nb = ''
    cpu = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo') as f:
            cpu = next(l.split(':', 1)[1].strip() for l in f if l.startswith('model name'))
    except (OSError, StopIteration):
        pass
    return (f'{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, '
            f'Python {platform.python_version()}, numpy {numpy.__version__}, '
            f'scipy {scipy.__version__}{nb}; energy backend: {kernels.backend()}')
