"""The one home of the model's numba decorators: every compiled module takes its ``jit`` here.

numba is optional: without it each decorator returns the function unchanged (the numpy
path of :mod:`dea_twin.model.kernels` and a pure-Python stepper, slow but the same
formulas). Five kinds, one compile option set:

``jit``
    a compiled function with numba's runtime (it may allocate: the entry points that own
    their work arrays, e.g. :func:`dea_twin.model.integrator.march.compiled_integrate`).
``jit_borrowed``
    a hot kernel that allocates nothing and keeps no array beyond the call, compiled
    without reference counting (:data:`BORROWED_OPTIONS`).
``jit_inline``
    a small kernel inlined where it is called (numba IR inlining): a borrowed caller
    stays free of reference counts, which a call to a function compiled *with* them
    would bring back (an atomic increment and decrement of each array it uses).
``jit_fast``, ``jit_fast_borrowed``
    reassociation allowed (:data:`FASTMATH`: vectorised dot products; no NaN/inf
    assumptions), with or without numba's runtime.
"""

from __future__ import annotations

try:  # numba is optional: the numpy path is always there
    from numba import njit
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    njit = None
    HAVE_NUMBA = False

# error_model='numpy': a division by zero gives inf or nan, as in numpy, instead of
# raising; the kernels check finiteness themselves (a raise path also costs the
# reference-count pruning below).
JIT_OPTIONS = dict(cache=True, nogil=True, error_model='numpy')
# The hot kernels allocate nothing and keep no array beyond the call, so they are
# compiled without numba's reference counting (its nopython target's ``_nrt`` flag): each
# array they use is owned by their caller for the whole call. With it, every such call
# made an atomic increment and decrement of every array it touched, numba's pruning
# pass removing them only in a function without calls, views or early returns: measured
# 25 % of all samples of an integration (perf: the two instructions after ``lock incq``
# and ``lock decq``), 75 ns against 10 ns for a six-array loop. A kernel compiled so
# cannot allocate (numba refuses at compile time). ``_nrt`` is a private option of numba
# (the version is pinned in requirements.txt; test_kernels checks that it is honoured).
BORROWED_OPTIONS = dict(JIT_OPTIONS, _nrt=False)
FASTMATH = {'reassoc', 'contract', 'nsz', 'arcp'}


def jit(f):
    """A compiled function with numba's runtime (it may allocate)."""
    return njit(fastmath=False, **JIT_OPTIONS)(f) if HAVE_NUMBA else f


def jit_borrowed(f):
    """A kernel that allocates nothing, compiled without reference counting (above)."""
    return njit(fastmath=False, **BORROWED_OPTIONS)(f) if HAVE_NUMBA else f


def jit_inline(f):
    """A small kernel inlined where it is called (numba IR inlining, no call overhead)."""
    return njit(inline='always', **JIT_OPTIONS)(f) if HAVE_NUMBA else f


def jit_fast(f):
    """Reassociation allowed (vectorised dot products; no NaN/inf assumptions)."""
    return njit(fastmath=FASTMATH, **JIT_OPTIONS)(f) if HAVE_NUMBA else f


def jit_fast_borrowed(f):
    """:func:`jit_fast` for a kernel that allocates nothing (as :func:`jit_borrowed`)."""
    return njit(fastmath=FASTMATH, **BORROWED_OPTIONS)(f) if HAVE_NUMBA else f
