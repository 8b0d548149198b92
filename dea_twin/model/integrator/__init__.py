"""The time steppers of a :class:`~dea_twin.model.dynamics.DynamicSystem`: ESDIRK, compiled.

The stepper side of the PyElastica split (the physics is in
:mod:`dea_twin.model.dynamics` and its compiled kernels in
:mod:`dea_twin.model.dynamics_kernels`). Two levels share one loop:

``inertial``
    M q'' + D(q) q' + F(q, e, a) = 0, tau e' = l(q) - l0 - e, R Q' = u - Q / C(q).
``quasi_static``
    M = D = 0: q is the minimum of V + W at the current e and a (an algebraic
    variable, index 1), while e and Q evolve; it also stops where its tangent stops
    being positive definite (the static branch is lost, BRANCH_LOST).

A package of small units along diffrax's seams, each one compiled and inlined into the
loop (docs/STRUCTURE.md, "The stepper"):

:mod:`.tableaus`
    the ESDIRK Butcher tableaus (:data:`TABLEAUS`);
:mod:`.stage`
    one implicit stage (simplified Newton on a banded tangent), the stages of a step,
    their guess and the tableau's quadrature of the energy terms;
:mod:`.error`
    the error norm (the embedded estimate, Shampine's filter, a weighted max norm);
:mod:`.controller`
    the step-size controller (one function for accept and reject), the smallest step;
:mod:`.events`
    the events that end an integration inside a step (pull-in, breakdown);
:mod:`.inputs`
    the hardware's terms inside a step (MODEL.md 12): the input's ramp, the current limit;
:mod:`.dense`
    dense output: the quintic Hermite state inside a step, :class:`Segment`;
:mod:`.records`
    the named records the loop takes, its codes and stats slots;
:mod:`.march`
    the loop;
:mod:`.driver`
    :func:`integrate`, :class:`IntegratorOptions`, :class:`RawTrajectory`,
    :class:`StepperMemory`, :func:`charge_target`.
"""

from ..dynamics import INERTIAL, QUASI_STATIC, DynState
from .controller import STEP_HOLD
from .dense import Segment, segment_state
from .driver import (NEWTON_FLOOR, NEWTON_SHARE, Inputs, IntegratorOptions, RawTrajectory,
                     StepperMemory, charge_target, integrate)
from .records import BREAKDOWN, BRANCH_LOST, MAX_STEPS, OK, PULL_IN, STEP_FAILED
from .tableaus import SCHEMES, TABLEAUS, Tableau

__all__ = ['BREAKDOWN', 'BRANCH_LOST', 'Inputs', 'DynState', 'INERTIAL', 'IntegratorOptions', 'MAX_STEPS',
           'NEWTON_FLOOR', 'NEWTON_SHARE', 'OK', 'PULL_IN', 'QUASI_STATIC', 'RawTrajectory',
           'SCHEMES', 'STEP_FAILED', 'STEP_HOLD', 'Segment', 'StepperMemory', 'TABLEAUS',
           'Tableau', 'charge_target', 'integrate', 'segment_state']
