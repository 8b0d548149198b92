"""The ESDIRK Butcher tableaus of the stepper (:data:`TABLEAUS`).

ESDIRK tableaus: an explicit first stage and one diagonal value gamma, stiffly accurate
(the last stage is the step). The default ``esdirk5`` is the implicit part of Kennedy &
Carpenter's ARK5(4)8L[2]SA (order 5, embedded 4, L-stable, gamma = 41/200, seven
implicit stages; measured: for a given stroke error fewer Newton iterations than the
others, docs/DYNAMICS.md); ``esdirk4`` and ``esdirk3`` are ARK4(3)6L[2]SA and
ARK3(2)4L[2]SA; ``trbdf2`` is TR-BDF2 (Bank et al. 1985; Hosea & Shampine 1996, as
MATLAB's ode23tb; order 2 with its third-order companion); ``trapezoidal`` the
trapezoidal rule (fixed steps only). All implicit stages have the same coefficient
c = gamma h, so one kind of tangent, and one factor, serves every stage. L-stable: a
stiff mode left unresolved by the step is damped, never amplified (the membranes'
1-8.5 kHz modes and k_B up to 1e8 N/m need no step of their own); stiffly accurate
(the quasi-static level is an index-1 DAE).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

GAMMA = 2.0 - math.sqrt(2.0)
D_COEF = GAMMA / 2.0                 # the diagonal coefficient of both stages
W_COEF = math.sqrt(2.0) / 4.0        # BDF2 stage: y3 = y1 + w h (f1 + f2) + d h f3
E1 = (1.0 - 4.0 * W_COEF) / 3.0      # embedded third-order estimate (Hosea & Shampine)
E2 = 1.0 / 3.0
E3 = -2.0 * D_COEF / 3.0
SCHEMES = ('trbdf2', 'trapezoidal', 'esdirk4', 'esdirk3', 'esdirk5')


class Butcher(NamedTuple):
    """A tableau as the compiled loop reads it (:attr:`Tableau.compiled`)."""

    A: np.ndarray           # (S, S) lower triangular, first row 0, one diagonal value
    err: np.ndarray         # (S,) b - b_hat, the embedded error estimate's weights
    c: np.ndarray           # (S,) abscissae
    time_order: np.ndarray  # (S,) int64, the stages sorted by abscissa
    expo: float             # the step controller's exponent, 1 / (embedded order + 1)


@dataclass(frozen=True)
class Tableau:
    """An ESDIRK Butcher tableau (explicit first stage, one diagonal value, stiffly
    accurate: b is the last row of A). A (S, S), c (S,), err (S,) = b - b_hat (zeros:
    no embedded estimate, fixed steps only), order (of b), expo: the step controller's
    exponent, 1 / (order of the estimate + 1)."""

    name: str
    A: np.ndarray
    c: np.ndarray
    err: np.ndarray
    order: int
    expo: float

    time_order: np.ndarray = None      # the stages sorted by abscissa (set from c)

    def __post_init__(self):
        object.__setattr__(self, 'time_order',
                           np.argsort(self.c, kind='stable').astype(np.int64))

    @property
    def compiled(self) -> Butcher:
        """The record the compiled loop takes."""
        return Butcher(self.A, self.err, self.c, self.time_order, float(self.expo))


def _tableaus() -> dict:
    d = GAMMA / 2.0
    w = W_COEF
    trbdf2 = Tableau('trbdf2', np.array([[0, 0, 0], [d, d, 0], [w, w, d]], float),
                     np.array([0.0, GAMMA, 1.0]), -np.array([E1, E2, E3]), 2, 1.0 / 3.0)
    trap = Tableau('trapezoidal', np.array([[0, 0], [0.5, 0.5]], float), np.array([0.0, 1.0]),
                   np.zeros(2), 2, 0.5)
    # ARK4(3)6L[2]SA, implicit part (Kennedy & Carpenter, Appl. Numer. Math. 44, 139-181,
    # 2003; coefficients as SUNDIALS' ARKODE_ARK436L2SA_DIRK_6_3_4): order 4, embedded 3,
    # L-stable, stiffly accurate, stage order 2, gamma = 1/4.
    F = float
    A = np.zeros((6, 6))
    A[1, :2] = [1 / 4, 1 / 4]
    A[2, :3] = [F(8611) / 62500, F(-1743) / 31250, 1 / 4]
    A[3, :4] = [F(5012029) / 34652500, F(-654441) / 2922500, F(174375) / 388108, 1 / 4]
    A[4, :5] = [F(15267082809) / 155376265600, F(-71443401) / 120774400,
                F(730878875) / 902184768, F(2285395) / 8070912, 1 / 4]
    A[5, :6] = [F(82889) / 524892, 0.0, F(15625) / 83664, F(69875) / 102672,
                F(-2260) / 8211, 1 / 4]
    bhat = np.array([F(4586570599) / 29645900160, 0.0, F(178811875) / 945068544,
                     F(814220225) / 1159782912, F(-3700637) / 11593932, F(61727) / 225920])
    esdirk4 = Tableau('esdirk4', A, np.array([0.0, 1 / 2, 83 / 250, 31 / 50, 17 / 20, 1.0]),
                      A[5] - bhat, 4, 1.0 / 4.0)
    # ARK3(2)4L[2]SA, implicit part (Kennedy & Carpenter 2003; SUNDIALS'
    # ARKODE_ARK324L2SA_DIRK_4_2_3): order 3, embedded 2, L-stable, stiffly accurate.
    g3 = 0.4358665215084589994160194511935568425293
    A3 = np.zeros((4, 4))
    A3[1, :2] = [g3, g3]
    A3[2, :3] = [0.2576482460664272457999960162840797092643,
                 -0.09351476757488624521601546747763655179361, g3]
    A3[3, :4] = [0.1876410243467238251612921441668043913795,
                 -0.5952974735769549480478230275858851737782,
                 0.9717899277217721234705114322255239398694, g3]
    bhat3 = np.array([0.2147402862233891404862383406484193714659,
                      -0.4851622638849390928209050808398155895845,
                      0.86872500252038755116621237682951240796,
                      0.4016969751411624011684543633618838101586])
    esdirk3 = Tableau('esdirk3', A3, np.array([0.0, 0.8717330430169179988320389023871136850586,
                                               0.6, 1.0]), A3[3] - bhat3, 3, 1.0 / 3.0)
    # ARK5(4)8L[2]SA, implicit part (Kennedy & Carpenter 2003; SUNDIALS'
    # ARKODE_ARK548L2SA_DIRK_8_4_5): order 5, embedded 4, L-stable, stiffly accurate.
    A5 = np.zeros((8, 8))
    g5 = 41 / 200
    A5[1, :2] = [g5, g5]
    A5[2, :3] = [41 / 400, F(-567603406766) / 11931857230679, g5]
    A5[3, :4] = [F(683785636431) / 9252920307686, 0.0, F(-110385047103) / 1367015193373, g5]
    A5[4, :5] = [F(3016520224154) / 10081342136671, 0.0, F(30586259806659) / 12414158314087,
                 F(-22760509404356) / 11113319521817, g5]
    A5[5, :6] = [F(218866479029) / 1489978393911, 0.0, F(638256894668) / 5436446318841,
                 F(-1179710474555) / 5321154724896, F(-60928119172) / 8023461067671, g5]
    A5[6, :7] = [F(1020004230633) / 5715676835656, 0.0, F(25762820946817) / 25263940353407,
                 F(-2161375909145) / 9755907335909, F(-211217309593) / 5846859502534,
                 F(-4269925059573) / 7827059040749, g5]
    A5[7, :8] = [F(-872700587467) / 9133579230613, 0.0, 0.0, F(22348218063261) / 9555858737531,
                 F(-1143369518992) / 8141816002931, F(-39379526789629) / 19018526304540,
                 F(32727382324388) / 42900044865799, g5]
    bhat5 = np.array([F(-975461918565) / 9796059967033, 0.0, 0.0,
                      F(78070527104295) / 32432590147079, F(-548382580838) / 3424219808633,
                      F(-33438840321285) / 15594753105479, F(3629800801594) / 4656183773603,
                      F(4035322873751) / 18575991585200])
    c5 = np.array([0.0, 41 / 100, F(2935347310677) / 11292855782101,
                   F(1426016391358) / 7196633302097, 92 / 100, 24 / 100, 3 / 5, 1.0])
    esdirk5 = Tableau('esdirk5', A5, c5, A5[7] - bhat5, 5, 1.0 / 5.0)
    return {t.name: t for t in (trbdf2, trap, esdirk4, esdirk3, esdirk5)}


TABLEAUS = _tableaus()
