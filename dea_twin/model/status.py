"""The status codes of every solve and step, in one table (cf. scipy.optimize's ``status``).

Each result object of the model (:class:`dea_twin.model.trust_region.SolveResult`, the
time response's results) carries a :class:`Status` and a message from
:data:`MESSAGES`; ``int(status)`` is stable across releases, so recordings and
``--json`` output may store it as a number.

The compiled kernels speak the same table: numba types a member as an integer constant,
so ``status == Status.CONVERGED`` compiles to an integer comparison, and a kernel returns
``Status.X.value`` (a plain int: the dispatcher then boxes an int, not an enum member)
that the Python side compares with the members as they are. Who uses which:

* the trust region (:mod:`dea_twin.model.trust_region`) and fidelity's solves: CONVERGED
  .. NOT_FINITE, LINEARISED, REDUCED_UNVERIFIED; the twin's branch tracking: FOLD;
* the compiled Newton fast path (:mod:`dea_twin.model.kernels`): CONVERGED, NOT_FINITE,
  and two hand-overs that never reach a result: FALLBACK (the trust region decides) and
  SOFTENED_AWAY (the caller raises PullInError);
* the time stepper: INTEGRATED (the march reached its last output), PULL_IN, STEP_FAILED,
  FOLD (the quasi-static branch ended: its tangent is no longer positive definite) and
  MAX_STEPS (the step limit); BREAKDOWN, an event that ends one integration where a DE
  breaks down (the hardware's response goes on, dea_twin/model/hardware_response.py). A trajectory reports MAX_STEPS as STEP_FAILED, with
  MAX_STEPS' message: the status recorded for a step limit has always been 9.
"""

from __future__ import annotations

from enum import IntEnum


class Status(IntEnum):
    """Why a solve or step ended."""

    SOFTENED_AWAY = -2       # a command leaves a DE without stiffness (s a >= 1): not solved
    FALLBACK = -1            # the compiled Newton fast path gave up: the trust region decides
    CONVERGED = 0            # a verified minimum (converged, positive-definite Hessian)
    MAX_ITERATIONS = 1       # iteration limit reached before convergence
    STEP_TOO_SMALL = 2       # the trust region collapsed
    SADDLE = 3               # a stationary point with an indefinite Hessian
    NOT_FINITE = 4           # the energy or its derivatives are not finite
    LINEARISED = 5           # fidelity 'linear': one tangent step, not verified
    REDUCED_UNVERIFIED = 6   # fidelity 'reduced': not within tol of the full model
    FOLD = 7                 # the branch followed ended at a fold (stability lost)
    PULL_IN = 8              # a DE lost all its stiffness (s a >= 1) during a time response
    STEP_FAILED = 9          # the time integrator could not take a step to tolerance
    INTEGRATED = 10          # a state in time, integrated to tolerance (not an equilibrium)
    MAX_STEPS = 11           # the time integrator's step limit came before the last output
    BREAKDOWN = 12           # an event, not a failure: a DE's field reached E_b (MODEL.md 11)


MESSAGES: dict[Status, str] = {
    Status.SOFTENED_AWAY: 'the command leaves a DE without stiffness (s a >= 1): not solved',
    Status.FALLBACK: 'the compiled Newton steps gave up: the trust region decides',
    Status.CONVERGED: 'converged to a verified minimum',
    Status.MAX_ITERATIONS: 'iteration limit reached before convergence',
    Status.STEP_TOO_SMALL: 'trust region collapsed: no step decreases the energy',
    Status.SADDLE: 'stationary point is a saddle (Hessian indefinite)',
    Status.NOT_FINITE: 'energy or its derivatives are not finite at the start point',
    Status.LINEARISED: 'linearised update: one tangent step from the last equilibrium, not a '
                       'verified equilibrium',
    Status.REDUCED_UNVERIFIED: 'equilibrium of the reduced model, not within tol of the full '
                               'model',
    Status.FOLD: 'stability lost at a fold: the branch followed ends',
    Status.PULL_IN: 'pull-in: a DE lost all its stiffness',
    Status.STEP_FAILED: 'time step failed: no step meets the error target',
    Status.INTEGRATED: 'a state in time, integrated to tolerance: not a static equilibrium',
    Status.MAX_STEPS: 'step limit reached before the last output time',
    Status.BREAKDOWN: "a DE's field reached the breakdown field: an event (the taxel is "
                      'shorted from then on), not a failure',
}

# A solve that failed (as opposed to one unverified by design, APPROXIMATE).
FAILURES = frozenset({Status.MAX_ITERATIONS, Status.STEP_TOO_SMALL, Status.SADDLE,
                      Status.NOT_FINITE, Status.FOLD, Status.PULL_IN, Status.STEP_FAILED,
                      Status.MAX_STEPS})
# States that are unverified by design (an approximation the scene asked for): shown,
# flagged, never adopted as twin.state.
APPROXIMATE = frozenset({Status.LINEARISED, Status.REDUCED_UNVERIFIED})
# Hand-overs between the compiled fast path and its caller: never the status of a result.
HANDOVERS = frozenset({Status.FALLBACK, Status.SOFTENED_AWAY})
