"""The undamped modes of a twin at its state: K phi = omega^2 M phi.

    m = twin.modes()                    # m.frequencies [Hz] ascending, m.shapes (n, m)

K is the Hessian of V + W in q with the Maxwell branches e held (under electromechanics
'maxwell' of V + W - sum 1/2 C v^2 with the DE voltages held), M the lumped masses
(dea_twin/model/dynamics.py). The state-space model about the same point is
dea_twin/model/linearize.py.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field

import numpy as np

from .clock import held_voltage, initial_state
from .dynamics import DynamicSystem, DynState
from .errors import CommandError, SceneError
from .scene import shown


@dataclass(frozen=True)
class Modes:
    """The undamped linearisation K phi = omega^2 M phi at a state (K: Hessian of V + W
    in q with e held). frequencies (m,) [Hz] ascending; shapes (n, m) M-orthonormal
    columns; ok False when K is not positive definite there (a negative eigenvalue
    gives a negative 'frequency', -sqrt(-lambda) / 2 pi)."""

    frequencies: np.ndarray
    shapes: np.ndarray = field(repr=False)
    ok: bool = True
    message: str = ''



def operating_point(twin, dsys: DynamicSystem) -> tuple[DynState, np.ndarray, np.ndarray]:
    """What a linearisation at twin.state is taken about: (its DynState, the activations
    (N,) there, the electrode voltages u (N,) [V] held)."""
    y = initial_state(twin, dsys)
    u = held_voltage(twin)
    a = dsys.activation(dsys.de_voltage(y.q, y.Q, u))
    return y, a, u


# A coordinate whose own frequency^2 K_ii / M_ii is more than 1 / MASSLESS_RATIO times
# the lowest coordinate's is condensed out of modes() as massless. eigh(K, M) loses the
# low eigenvalues to the rounding of the highest (absolute error ~eps lambda_max):
# spacer_inertia 1e-30 kg m^2 (K_ii / M_ii ~ 1e29 s^-2) returned twelve equal negative
# 'frequencies' (-2.6e5 Hz, "unstable") at a verified minimum (measured). At a ratio of
# 1 / 1.5e-8 the rounding costs the lowest mode ~1e-8 relative, and the condensation
# (Guyan) about as much (its error goes as the ratio of the squared frequencies).
# A ratio of masses would not do: a rotation's M_ii [kg m^2] is small by its units.
MASSLESS_RATIO = 1.5e-8


def _resolved(k: np.ndarray, M: np.ndarray) -> np.ndarray:
    """(n,) bool: the coordinates modes() keeps, M_ii > 0 and K_ii / M_ii [s^-2] at most
    1 / MASSLESS_RATIO times the lowest positive one; k (n,) the diagonal of K."""
    w2 = np.full(M.shape, np.inf)
    np.divide(k, M, out=w2, where=M > 0)
    positive = w2[(M > 0) & (w2 > 0)]
    cut = positive.min() / MASSLESS_RATIO if positive.size else np.inf
    return (M > 0) & (w2 <= cut)


def _check_count(count) -> int | None:
    """modes()' count as an int >= 1 (None: all); CommandError otherwise."""
    if count is None:
        return None
    if isinstance(count, (bool, np.bool_)) or not isinstance(count, numbers.Integral) or (
            count < 1):
        raise CommandError(f'modes count={shown(count)} must be a whole number >= 1 '
                           '(or None for all)')
    return int(count)


def modes(twin, count: int | None = None) -> Modes:
    """K phi = omega^2 M phi at the twin's state (K of V + W, e held). count: the lowest
    ``count`` modes (default all). Massless coordinates are condensed out (Guyan: exact
    for the remaining modes), and so are those far too light for their stiffness to be
    resolved next to the others (their modes are lost; see MASSLESS_RATIO)."""
    from scipy.linalg import eigh
    count = _check_count(count)
    dsys = twin.clock.dynamic
    M = dsys.mass
    if not np.any(M > 0):
        raise SceneError('modes need a lumped mass > 0: every one is 0 (de_mass, '
                         'silicone_mass, spacer_mass, spacer_inertia), so there is no mode')
    y, a, _ = operating_point(twin, dsys)
    K = dsys.stiffness(y.q, a, y.e)
    heavy = _resolved(np.diag(K), M)
    if not np.all(heavy):
        Kmm = K[np.ix_(heavy, heavy)]
        Km0 = K[np.ix_(heavy, ~heavy)]
        K00 = K[np.ix_(~heavy, ~heavy)]
        K = Kmm - Km0 @ np.linalg.solve(K00, Km0.T)
        M = M[heavy]
    n = len(M)
    sel = None if count is None or count >= n else (0, count - 1)
    w, phi = eigh(K, np.diag(M), subset_by_index=sel)
    f = np.sign(w) * np.sqrt(np.abs(w)) / (2 * np.pi)
    if not np.all(heavy):
        full = np.zeros((dsys.n, phi.shape[1]))
        full[heavy] = phi
        full[~heavy] = -np.linalg.solve(K00, Km0.T @ phi)
        phi = full
    ok = bool(w[0] > 0)
    return Modes(frequencies=f, shapes=phi, ok=ok,
                 message='' if ok else 'K is not positive definite: the state is unstable')
