"""The one status table (dea_twin/model/status.py): its numbers, its messages, and that the
compiled kernels speak it.

Oracles: the numbers recordings and ``--json`` outputs have stored since they were
written (pinned here by hand, not read from the table), and numba compiling a member
comparison on the pinned numba version.
"""

import numpy as np
import pytest

from dea_twin import load_scene
from dea_twin.model import jit, kernels
from dea_twin.model.activation import effective_de_stiffness
from dea_twin.model.energy import Energy
from dea_twin.model.status import APPROXIMATE, FAILURES, HANDOVERS, MESSAGES, Status
from dea_twin.model.system import System
from dea_twin.model.trust_region import Scaling

# What recordings, study outputs and `dea-twin solve --json` store (int and name).
RECORDED = {'CONVERGED': 0, 'MAX_ITERATIONS': 1, 'STEP_TOO_SMALL': 2, 'SADDLE': 3,
            'NOT_FINITE': 4, 'LINEARISED': 5, 'REDUCED_UNVERIFIED': 6, 'FOLD': 7,
            'PULL_IN': 8, 'STEP_FAILED': 9, 'INTEGRATED': 10}


def test_recorded_numbers_and_names_are_unchanged():
    for name, value in RECORDED.items():
        assert int(Status[name]) == value and Status(value).name == name


def test_one_message_for_each_status_and_no_alias():
    assert set(MESSAGES) == set(Status)
    assert len(set(MESSAGES.values())) == len(MESSAGES)
    assert len({int(s) for s in Status}) == len(Status.__members__)   # no alias member


def test_the_sets_partition_sensibly():
    assert not (FAILURES & APPROXIMATE) and not (FAILURES & HANDOVERS)
    assert Status.CONVERGED not in FAILURES | APPROXIMATE | HANDOVERS
    assert all(int(s) < 0 for s in HANDOVERS)     # never a recorded result's number


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba not installed')
def test_numba_compares_members_as_ints_and_returns_their_value():
    import numba

    @numba.njit(**jit.BORROWED_OPTIONS)
    def code(x):
        status = Status.FALLBACK.value
        if x > 0.0:
            status = Status.CONVERGED.value
        elif x != x:
            status = Status.NOT_FINITE.value
        return status

    @numba.njit(**jit.BORROWED_OPTIONS)
    def is_converged(status):
        return status == Status.CONVERGED

    for x, want in ((1.0, Status.CONVERGED), (-1.0, Status.FALLBACK),
                    (np.nan, Status.NOT_FINITE)):
        got = code(x)
        assert type(got) is int and got == want          # an int, equal to the member
    assert is_converged(0) and not is_converged(4) and is_converged(Status.CONVERGED)


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason='numba not installed')
def test_the_newton_kernels_return_members_of_the_table():
    scene = load_scene(None)
    system = System(scene)
    energy = Energy(system.geometry, effective_de_stiffness(np.zeros(scene.n), scene))
    m = Scaling(energy)
    q0 = np.full(energy.n, np.nan)
    status = kernels.newton_solve(energy, q0, m.s, m.energy, m.norm_scale, 1e-10, 20, 0.25)[0]
    assert status == Status.NOT_FINITE
    status = kernels.newton_solve(energy, system.geometry.q_flat, m.s, m.energy,
                                  m.norm_scale, 1e-10, 20, 0.25)[0]
    assert status == Status.FALLBACK                  # indefinite at the flat state
    c = kernels.command_constants(system.template, m.s, m.energy, m.norm_scale,
                                  scene.activation_drop)
    a = np.full(scene.n, 2.0 / scene.activation_drop)   # s a = 2: no DE stiffness left
    status = kernels.newton_solve_command(c, a, system.geometry.q_flat, 1e-10, 20, 0.25)[0]
    assert status == Status.SOFTENED_AWAY
