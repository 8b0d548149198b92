"""How the hot compiled kernels are compiled (what they compute is checked against
references elsewhere: test_linalg.py, test_derivatives.py, test_fidelity.py)."""

import pytest

from dea_twin.model import kernels, linalg

pytestmark = pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba not installed')


def test_hot_kernels_are_compiled_without_reference_counts():
    """The kernels of the hot paths are compiled with numba's ``_nrt`` off (an atomic
    increment and decrement per array per call otherwise: a quarter of an integration);
    what they compute is checked by the rest of the suite against references."""
    from dea_twin.model.integrator import march, stage
    hot = (kernels._evaluate, linalg.cholesky_scaled, linalg.cho_solve, linalg.back_solve,
           linalg.dot, kernels._newton, kernels._newton_short,
           kernels._newton_command, march.march)
    for f in hot:
        assert f.targetoptions.get('_nrt') is False, f.py_func.__name__
    # a stage's solve is inlined into march (compiled with its options): a call would pass
    # the records flattened, one argument per array's pointer, shape and strides
    assert stage.solve_stage.targetoptions.get('inline') == 'always'
    # the allocating entry points keep numba's runtime (they own the work arrays)
    assert march.compiled_integrate.targetoptions.get('_nrt', True) is not False
    assert linalg.cholesky_shifted.targetoptions.get('_nrt', True) is not False
