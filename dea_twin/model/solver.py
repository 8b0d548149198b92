"""The former name of :mod:`dea_twin.model.trust_region` (issue 20), kept only for the
branches that still import it while they are merged: it re-exports their names. Nothing
in this branch imports it; remove it once no module does."""

from .linalg import band_matvec, lowest_eigenvalue, positive_definite_factor  # noqa: F401
from .trust_region import (SolveResult, Scaling, minimize,  # noqa: F401
                           trust_region_step)
