"""Shared test helpers: one tolerance helper, seeded RNGs, the equilibrium certificate, and
a recording written message by message."""

from __future__ import annotations

import numpy as np
import numpy.testing as npt

from dea_twin.model.activation import effective_de_stiffness
from dea_twin.model.energy import Energy
from dea_twin.model.linalg import band_to_dense
from dea_twin.model.trust_region import Scaling
from dea_twin.recording.schema import message_definition
from dea_twin.recording.writer import RecordingWriter

RTOL = 1e-7
ATOL = 0.0


def assert_allclose(actual, desired, rtol: float = RTOL, atol: float = ATOL, err_msg: str = ''):
    """The project's one tolerance helper (numpy's, with the project's defaults)."""
    npt.assert_allclose(actual, desired, rtol=rtol, atol=atol, err_msg=err_msg)


def dense_to_band(A: np.ndarray, u: int) -> np.ndarray:
    """LAPACK upper band storage (u + 1, n) of a symmetric band matrix A (n, n): the
    tests' own, written from LAPACK's layout (not the project's band code)."""
    n = A.shape[0]
    ab = np.zeros((u + 1, n))
    for d in range(min(u, n - 1) + 1):
        ab[u - d, d:] = np.diag(A, d)
    return ab


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def energy_of(twin, state) -> Energy:
    """The Energy a state was solved with (its activation folded in; under
    electromechanics 'maxwell' the enthalpy at its DE voltages)."""
    if twin.scene.electromechanics == 'maxwell':
        return twin.system.energy(state.activation, state.voltage)
    return Energy(twin.geometry, effective_de_stiffness(state.activation, twin.scene))


def assert_verified_minimum(twin, state, force_tol: float = 1e-6, dense_limit: int = 400):
    """Independent certificate of a minimum: small gradient, positive-definite Hessian.

    The gradient is re-evaluated here (not taken from the solver) and the
    eigenvalues come from numpy's dense eigvalsh of the scaled Hessian (the solver
    uses banded Cholesky), for n <= dense_limit; above it, from the banded
    eigensolver via the result. The residual force is held to force_tol [N], or, where
    the stiffest spring makes more, to what it makes over 10x the solve's own length
    tolerance (a 7e6 N/m bias spring 1e-12 m from its equilibrium pulls 7e-6 N).
    """
    assert state.ok, state.message
    energy = energy_of(twin, state)
    _, g, band = energy.evaluate(state.q)
    sc = Scaling(energy)
    force = sc.force(sc.gradient(g))
    s = twin.scene
    k_max = max(float(np.max(np.abs(np.asarray(getattr(s, key), dtype=float)), initial=0.0))
                for key in ('de_stiffness', 'silicone_stiffness', 'bias_stiffness',
                            'frame_stiffness'))
    force_tol = max(force_tol, 10.0 * k_max * twin.options.tol * sc.length)
    assert force < force_tol, f'residual force {force:.3g} N (bound {force_tol:.3g} N)'
    if energy.n <= dense_limit:
        lam = np.linalg.eigvalsh(band_to_dense(band * sc.band_scale))[0]
    else:
        lam = state.result.smallest_eigenvalue() / sc.stiffness
    assert lam > 0, f'smallest scaled eigenvalue {lam:.3g} <= 0: not a minimum'
    return lam


class Recording:
    """An MCAP recording under construction with the project's writer (keyword arguments
    go to RecordingWriter): ``write(topic, type, payload, log_ns)`` in any order, the
    channel added at a topic's first message (no offered QoS: no reader here uses it)."""

    def __init__(self, path, **writer):
        self.path = str(path)
        self.w = RecordingWriter(self.path, **writer)
        self.ids: dict[str, int] = {}

    def write(self, topic: str, type_name: str, data: bytes, log_ns: int) -> None:
        if topic not in self.ids:
            self.ids[topic] = self.w.add_channel(topic, type_name, message_definition(type_name),
                                                 [])
        self.w.write(self.ids[topic], data, log_ns)

    def close(self) -> str:
        self.w.close()
        return self.path
