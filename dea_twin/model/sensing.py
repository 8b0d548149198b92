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
    l = 0.5 * (de_lengths[:, 0] + de_lengths[:, 1])
    A = annulus_area(scene.spacer_radius, l)
    A0 = annulus_area(scene.spacer_radius, scene.de_length)
    return EPS0 * scene.relative_permittivity * A**2 / (scene.de_thickness * A0)
