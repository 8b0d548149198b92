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

Compiling once (issue 17: a cold compile of every path took 445 s, now ~100 s; the
numbers are ``python -m dea_twin.bench.compile``'s). numba compiles one specialisation
of a kernel per tuple of argument *types*, and a type here is finer than it looks:

* a constant passed to a compiled (not inlined) kernel is a type of its own: ``f(x, 2)``
  and ``f(x, n)`` compile ``f`` twice (``Literal[int](2)`` and ``int64``). Pass
  ``int(2)`` / ``bool(c)``: a plain int64 / bool;
* an array's layout and flags count: a strided column ``T[:, 5]`` ('A'), a transposed
  view ('F') and a read-only array are three more types than a C-contiguous writeable
  one. The kernels take their constants as C-contiguous writeable arrays only
  (kernels.Packed's flat blocks, dynamics.DynamicSystem's copies).

The energy kernel cost ~11 s per specialisation and had 9 of them. Inlining
(``jit_inline``) a large function is costly too: numba types the inlined body again at
each call site (kernels._evaluate's body inlined into two wrappers took 19 s to compile
where the body alone takes 9 s). A call instead of an inlined unit costs run time in
the stepper, though: measured (interleaved, 150 rounds) the 50 ms N = 3 step response
took 10 % longer with its per-step units (stages, error norm, events, outputs) called,
22 % with the per-stage segment kernels called too, so the stepper's units stay inlined.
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
