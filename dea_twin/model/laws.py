"""Membrane laws and the Maxwell coupling of one taxel (MODEL.md 11), batched in numpy.

Segment laws: phi(l) of one two-point element and its first two l-derivatives, as
(phi [J], phi' [N], phi'' [N/m]) of arrays broadcast from l (...), k (...), l0 (...).
Each DE or silicone segment is a pure-shear strip (width held, incompressible) whose
small-strain stiffness is its k, so k keeps its meaning under every law; with
lambda = l / l0 and I = lambda^2 + lambda^-2 - 2 (I_1 - 3 in pure shear):

- :func:`linear_law` (section 3): 1/2 k (l - l0)^2;
- :func:`tension_only_law`: 1/2 k max(l - l0, 0)^2 (a slack strip wrinkles);
- :func:`neo_hookean_law`: (k l0^2 / 8) I, tension (k l0 / 4)(lambda - lambda^-3);
- :func:`gent_law`: -(k l0^2 J / 8) ln(1 - I / J), J the locking parameter J_m (> 0):
  tension (k l0 / 4)(lambda - lambda^-3) / (1 - I / J). The energy is +inf at and past
  I = J (and phi', phi'' NaN there): a solver must never step there, and a step that
  lands there is rejected by its energy, never taken.

All of them have phi(l0) = 0, phi'(l0) = 0, phi''(l0) = k: the same spring near rest.

The Maxwell coupling of a taxel: its capacitance C(l1, l2) = eps A(l)^2 / (z0 A0) of the
annulus of radial width l = (l1 + l2) / 2 (MODEL.md 5) over its two DE segment lengths,
with the first and second derivatives the electrical enthalpy -1/2 C v^2 needs
(:func:`capacitance_terms`), and the DE's field E = v / z, z = z0 A0 / A (the breakdown
check, :func:`field`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MEMBRANE_LAWS = ('linear', 'tension_only', 'neo_hookean', 'gent')


def linear_law(l, k, l0):
    """phi = 1/2 k (l - l0)^2 and its first two l-derivatives (the paper's springs)."""
    stretch = l - l0
    return 0.5 * k * stretch**2, k * stretch, k


def tension_only_law(l, k, l0):
    """A membrane that carries tension only: phi = 1/2 k max(l - l0, 0)^2.

    A slack membrane wrinkles instead of buckling as a strut. phi is C^1 with a
    jump of phi'' at l = l0 (0 below, k above); the trust region handles the kink,
    and the Hessian there takes the one-sided value of the side l lies on.
    """
    taut = l > l0
    stretch = np.where(taut, l - l0, 0.0)
    return 0.5 * k * stretch**2, k * stretch, np.where(taut, k, 0.0)


def _invariant(l, l0):
    """(lambda, I, dI/dl [1/m], d2I/dl2 [1/m^2]) of a pure-shear strip."""
    lam = l / l0
    inv2, inv4 = lam**-2, lam**-4
    I = lam * lam + inv2 - 2.0
    dI = 2.0 * (lam - lam * inv4) / l0           # 2 (lambda - lambda^-3) / l0
    ddI = 2.0 * (1.0 + 3.0 * inv4) / (l0 * l0)
    return lam, I, dI, ddI


def neo_hookean_law(l, k, l0):
    """phi = (k l0^2 / 8) I: a neo-Hookean strip in pure shear (module docstring)."""
    _, I, dI, ddI = _invariant(l, l0)
    c = 0.125 * k * l0 * l0
    return c * I, c * dI, c * ddI


def gent_law(l, k, l0, J):
    """phi = -(k l0^2 J / 8) ln(1 - I / J): a Gent strip, locking at I = J (module
    docstring); +inf (and NaN derivatives) at and past the locking stretch."""
    _, I, dI, ddI = _invariant(l, l0)
    c = 0.125 * k * l0 * l0
    room = 1.0 - I / J
    with np.errstate(divide='ignore', invalid='ignore'):
        locked = room <= 0.0
        # log1p: ln(1 - I/J) to full precision when I << J (J -> inf is neo-Hookean)
        phi = np.where(locked, np.inf, -c * J * np.log1p(-np.where(locked, 0.0, I / J)))
        dphi = np.where(locked, np.nan, c * dI / room)
        ddphi = np.where(locked, np.nan, c * (ddI / room + dI * dI / (J * room * room)))
    return phi, dphi, ddphi


def locking_stretch(J):
    """The stretch lambda > 1 where a Gent strip locks: lambda^2 + lambda^-2 - 2 = J."""
    J = np.asarray(J, dtype=float)
    x = 0.5 * (J + 2.0 + np.sqrt(J * (J + 4.0)))           # lambda^2, the root > 1
    return np.sqrt(x)


@dataclass(frozen=True)
class CapacitanceTerms:
    """C (N,) [F] of each taxel and its derivatives in its two DE lengths l1, l2: dC (N,)
    = dC/dl1 = dC/dl2 [F/m] and ddC (N,) = every second derivative d2C/dla dlb [F/m^2]
    (C depends on l1 + l2 only)."""

    C: np.ndarray
    dC: np.ndarray
    ddC: np.ndarray


def capacitance_scale(r, l_de0, z0, eps):
    """eps / (z0 A0) [F/m^4], A0 = pi ((r + l_de0)^2 - r^2): C = eps A^2 / (z0 A0) is this
    times A^2 (MODEL.md 5); arrays (N,) in SI units, eps = eps0 eps_r [F/m]."""
    A0 = np.pi * ((r + l_de0) ** 2 - r * r)
    return eps / (z0 * A0)


def capacitance_terms(l1, l2, r, l_de0, z0, eps) -> CapacitanceTerms:
    """C = eps A(l)^2 / (z0 A0), l = (l1 + l2) / 2, A(l) = pi ((r + l)^2 - r^2), A0 = A(l_de0)
    (MODEL.md 5); arrays (N,) in SI units, eps = eps0 eps_r [F/m]."""
    l = 0.5 * (np.asarray(l1, dtype=float) + np.asarray(l2, dtype=float))
    A = np.pi * ((r + l) ** 2 - r * r)
    dA = 2.0 * np.pi * (r + l)                     # dA/dl
    c = capacitance_scale(r, l_de0, z0, eps)
    C = c * A * A
    dC_dl = 2.0 * c * A * dA
    ddC_dl = 2.0 * c * (dA * dA + A * 2.0 * np.pi)
    return CapacitanceTerms(C, 0.5 * dC_dl, 0.25 * ddC_dl)


def field(v, l1, l2, r, l_de0, z0):
    """The DE's field E = v / z [V/m] at voltage v (N,), z = z0 A0 / A (MODEL.md 11)."""
    l = 0.5 * (np.asarray(l1, dtype=float) + np.asarray(l2, dtype=float))
    A = np.pi * ((r + l) ** 2 - r * r)
    A0 = np.pi * ((r + l_de0) ** 2 - r * r)
    return np.asarray(v, dtype=float) * A / (z0 * A0)
