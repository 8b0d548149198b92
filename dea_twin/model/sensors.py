"""The sensors around the array (MODEL.md 12): measured capacitance and stroke.

The twin keeps its exact outputs (its ground truth); beside them a rig's sensors read

    C_meas,i(t_k) = C_i(t_k) + bias + x_i(t_k) + sigma_C w_C,ik
    s_meas,i(t_k) = s_i(t_k) + sigma_s w_s,ik

with w white, unit-normal, independent per sample and taxel, and x_i the drift: a
first-order Gauss-Markov process of standard deviation sigma_x and time constant tau,
sampled exactly at any (irregular) sample times:

    x(t_k+1) = phi x(t_k) + sigma_x sqrt(1 - phi^2) w_x,   phi = exp(-(t_k+1 - t_k) / tau),

started from its stationary law N(0, sigma_x^2) at the first sample (Gazebo's sensor
noise models are the convention: bias, Gauss-Markov drift, white noise). Its
autocorrelation at lag L is exp(-L / tau): 1/e at L = tau.

One seed (``noise_seed``) drives three independent streams (numpy's ``SeedSequence``
spawned in three, PCG64): drift, capacitance noise, stroke noise, each drawn in sample
order and taxel order, so the same seed and sample times give the same numbers, and
turning one noise on or off does not change another's. A :class:`Sensors` object keeps
the streams and the drift between calls (a node steps one sample at a time; the numbers
are the same as one call over all the samples).

Faults (:mod:`.faults`): ``open`` reads capacitance 0, ``short`` reads NaN,
``sensor_dropout`` reads NaN for both outputs of the taxel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import CommandError
from .faults import FaultMasks


@dataclass(frozen=True)
class SensorSpec:
    """The scene's sensor keys. capacitance_noise, capacitance_bias, capacitance_drift
    [F]; capacitance_drift_time [s] (> 0); stroke_noise [m]; seed (int >= 0)."""

    capacitance_noise: float = 0.0
    capacitance_bias: float = 0.0
    capacitance_drift: float = 0.0
    capacitance_drift_time: float = 1.0
    stroke_noise: float = 0.0
    seed: int = 0

    @classmethod
    def of(cls, scene) -> 'SensorSpec':
        return cls(float(scene.capacitance_noise), float(scene.capacitance_bias),
                   float(scene.capacitance_drift), float(scene.capacitance_drift_time),
                   float(scene.stroke_noise), int(scene.noise_seed))

    @property
    def exact(self) -> bool:
        """True when the measured outputs are the exact ones (every term off)."""
        return (self.capacitance_noise == 0 and self.capacitance_bias == 0
                and self.capacitance_drift == 0 and self.stroke_noise == 0)


@dataclass(frozen=True)
class Measured:
    """Measured outputs at the sample times: capacitance (T, N) [F], stroke (T, N) [m]."""

    capacitance: np.ndarray
    stroke: np.ndarray


def read_faults(capacitance: np.ndarray, stroke: np.ndarray, faults: FaultMasks
                ) -> tuple[np.ndarray, np.ndarray]:
    """What a rig reads under ``faults``: the (T, N) capacitance and stroke (copies when a
    fault acts): ``open`` reads capacitance 0, ``short`` NaN, ``sensor_dropout`` NaN for
    both."""
    if faults.any:
        capacitance, stroke = capacitance.copy(), stroke.copy()
        capacitance[:, faults.open] = 0.0
        capacitance[:, faults.short] = np.nan
        capacitance[:, faults.sensor_dropout] = np.nan
        stroke[:, faults.sensor_dropout] = np.nan
    return capacitance, stroke


class Sensors:
    """The sensors of one twin: the random streams and the drift state, (N,) taxels."""

    def __init__(self, spec: SensorSpec, n: int):
        self.spec, self.n = spec, n
        drift, cap, stroke = np.random.SeedSequence(spec.seed).spawn(3)
        self._rng_drift = np.random.Generator(np.random.PCG64(drift))
        self._rng_cap = np.random.Generator(np.random.PCG64(cap))
        self._rng_stroke = np.random.Generator(np.random.PCG64(stroke))
        self._x: np.ndarray | None = None       # the drift at the last sample [F]
        self._t = -math.inf                     # the last sample's time [s]

    def _drift(self, t: np.ndarray) -> np.ndarray:
        """(T, N) drift at the sample times t (T,), continuing the process.

        One draw of (T, N) normals is the stream of T draws of N, so chained calls equal
        one call; the recursion runs on Python floats (the same operations, in the same
        order, as on (N,) arrays: a 51-sample call 254 -> 97 us, the numpy rows' calls
        were most of its cost)."""
        sd, tau = self.spec.capacitance_drift, self.spec.capacitance_drift_time
        if sd == 0:
            return np.zeros((len(t), self.n))
        w = self._rng_drift.standard_normal((len(t), self.n)).tolist()
        x = None if self._x is None else self._x.tolist()
        last = self._t
        rows = []
        for tk, wk in zip(np.asarray(t, dtype=float).tolist(), w):
            if x is None:
                x = [sd * wi for wi in wk]                     # the stationary law
            else:
                phi = math.exp(-(tk - last) / tau)
                gain = sd * math.sqrt(max(1.0 - phi * phi, 0.0))
                x = [phi * xi + gain * wi for xi, wi in zip(x, wk)]
            rows.append(x)
            last = tk
        if x is not None:
            self._x = np.array(x)
        return np.array(rows, dtype=float).reshape(len(t), self.n)

    def measure(self, t: np.ndarray, capacitance: np.ndarray, stroke: np.ndarray,
                faults: FaultMasks | None = None) -> Measured:
        """The measured outputs at sample times t (T,) [s] (non-decreasing, not before the
        last call's) of the exact capacitance and stroke (T, N); ``faults`` in force over
        these samples (one set for the call: a response splits at fault onsets)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        C = np.asarray(capacitance, dtype=float).reshape(len(t), self.n)
        s = np.asarray(stroke, dtype=float).reshape(len(t), self.n)
        if len(t) and (np.any(np.diff(t) < 0) or t[0] < self._t):
            raise CommandError('sensor samples must come in time order')
        sp = self.spec
        Cm = C + sp.capacitance_bias + self._drift(t)
        if sp.capacitance_noise:
            Cm = Cm + sp.capacitance_noise * self._rng_cap.standard_normal(C.shape)
        sm = s + sp.stroke_noise * self._rng_stroke.standard_normal(s.shape) if sp.stroke_noise \
            else s.copy()
        if faults is not None:
            Cm, sm = read_faults(Cm, sm, faults)
        if len(t):
            self._t = float(t[-1])
        return Measured(Cm, sm)
