"""The hardware's terms inside a step (MODEL.md 12): the amplifier's input and current limit.

**The input u(t).** The amplifier's output is piecewise linear (dea_twin/model/amplifier.py:
constant, or a ramp at the slew rate), and a caller integrates one piece per call, so
inside a call u(t) = task.u + task.du (t - task.t_u), exact, evaluated at every stage's
time into w.us (task.ramp False: u held, w.us = task.u).

**The current limit.** I = clip((u - v) / R, -I_max, I_max) (task.imax; inf: none). In an
implicit stage Q = psi_Q + c Q' with Q' = I: the unlimited solution's current, when it is
beyond the limit, is replaced by +-I_max (the clipped law is monotone in Q, so this is its
one solution); Q'' is then 0.

**The work along a ramp** into an ideal source (R = 0): the activation follows the input,
so the source's power through it is dV/da da/dt (:func:`ramp_work_power`), added to the
stage's (inertial level; the quasi-static level's work is the rule in a along the stages,
which sees the ramp already).

:func:`stage_input` is compiled inline into the loop (every stage: it copies u when
task.ramp is False); the others are calls, made only when their term is on (task.imax
finite, task.ramp, task.breakdown), so the loop's code stays as short with every term
off as it was before them.
"""

from __future__ import annotations

import numpy as np

from ..jit import jit_borrowed, jit_inline


@jit_inline
def stage_input(task, t, us):
    """us (N,) [V] = u(t) of the call's piece at time t [s]."""
    u = task.u
    if task.ramp:
        du = task.du
        for i in range(u.shape[0]):
            us[i] = u[i] + du[i] * (t - task.t_u)
    else:
        for i in range(u.shape[0]):
            us[i] = u[i]


@jit_borrowed
def limit_current(psQ, c, task, P, C, Q, vde):
    """The stage's charges Q (N,) (and DE voltages vde) with the current |Q'| = |Q - psQ| / c
    at most task.imax where R_i > 0 (c > 0: an implicit stage)."""
    imax, R = task.imax, P.R
    for i in range(Q.shape[0]):
        if R[i] > 0.0:
            cur = (Q[i] - psQ[i]) / c
            if cur > imax:
                Q[i] = psQ[i] + c * imax
                vde[i] = Q[i] / C[i]
            elif cur < -imax:
                Q[i] = psQ[i] - c * imax
                vde[i] = Q[i] / C[i]


@jit_borrowed
def limit_rates(task, P, fQ):
    """Q' = fQ (N,) of a state clipped to +-task.imax where R_i > 0."""
    R, imax = P.R, task.imax
    for i in range(fQ.shape[0]):
        if R[i] > 0.0:
            if fQ[i] > imax:
                fQ[i] = imax
            elif fQ[i] < -imax:
                fQ[i] = -imax


@jit_borrowed
def input_second_rates(task, P, fQ, sQ):
    """Q'' = sQ (N,) of a state (from the held-input law) with the input's rate:
    R Q'' = u' - (Q' / C)', and 0 while the current is at its limit (Q' = fQ)."""
    R, imax = P.R, task.imax
    for i in range(fQ.shape[0]):
        if R[i] > 0.0:
            if abs(fQ[i]) >= imax * (1.0 - 1e-12):
                sQ[i] = 0.0
            elif task.ramp:
                sQ[i] += task.du[i] / R[i]


@jit_borrowed
def ramp_work_power(task, P, us, dVda):
    """The power [W] an ideal source (R_i = 0) does through the activation along its ramp,
    sum_i dV/da_i da_i/dt with a_i = (u_i / V_full)^2, da_i/dt = 2 u_i u_i' / V_full^2 (the
    held input's work is its jump, counted by the caller); dVda (N,) [J] at the stage."""
    R, Vf = P.R, P.V_full
    p = 0.0
    for i in range(us.shape[0]):
        if R[i] == 0.0 and task.du[i] != 0.0:
            p += dVda[i] * 2.0 * us[i] * task.du[i] / (Vf * Vf)
    return p


@jit_borrowed
def stage_field(vde, C, P, out):
    """out (N,) = |v_i| sqrt(C_i capk_i) = eps_i E_i [C/m^2]: the DE's field E = v / z
    (z = z0 A0 / A, C = capk A^2, capk = eps / (z0 A0)) times its permittivity eps (the
    breakdown event compares it with task.eb = eps E_b)."""
    capk = P.capk
    for i in range(vde.shape[0]):
        out[i] = abs(vde[i]) * np.sqrt(C[i] * capk[i])
