"""Self-sensing: the capacitance of each taxel's DE (MODEL.md section 5).

The DE of taxel i is an annulus of radial width l = (l_DE,i1 + l_DE,i2) / 2 around
the spacer radius r: A(l) = pi ((r + l)^2 - r^2). At constant volume its thickness
is z = z0 A0 / A, so C = eps A / z = eps A^2 / (z0 A0), with eps = eps0 eps_r.
"""

from __future__ import annotations

import numpy as np

from .scene import Scene

EPS0 = 8.8541878128e-12  # vacuum permittivity [F/m]


def annulus_area(r: np.ndarray, l: np.ndarray) -> np.ndarray:
    """pi ((r + l)^2 - r^2) [m^2] for inner radius r and radial width l [m]."""
    return np.pi * ((r + l) ** 2 - r**2)


def capacitance(scene: Scene, de_lengths: np.ndarray) -> np.ndarray:
    """(N,) capacitance [F] from the (N, 2) DE segment lengths [m]."""
    return capacitance_of(de_lengths, scene.spacer_radius, scene.de_length, scene.de_thickness,
                          scene.relative_permittivity)


def capacitance_of(de_lengths: np.ndarray, spacer_radius: np.ndarray, de_length: np.ndarray,
                   de_thickness: np.ndarray, relative_permittivity) -> np.ndarray:
    """(..., N) capacitance [F] from the DE segment lengths (..., N, 2) [m] and the scene's
    r_i, l_DE0,i, z0_i (..., N) [m] and eps_r (...) (leading axes: a stack of scenes)."""
    l = 0.5 * (de_lengths[..., 0] + de_lengths[..., 1])
    A = annulus_area(spacer_radius, l)
    A0 = annulus_area(spacer_radius, de_length)
    eps = EPS0 * (relative_permittivity if np.ndim(relative_permittivity) == 0
                  else np.asarray(relative_permittivity, dtype=float)[..., None])
    return eps * A**2 / (de_thickness * A0)
