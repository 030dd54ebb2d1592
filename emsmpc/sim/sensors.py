"""Seeded joint-angle sensors: Gaussian noise plus a slowly drifting bias.

For each free joint j the sensor reports

    q_meas  = q  + b_j(t) + e_q,    e_q  ~ N(0, sigma_q^2)
    qd_meas = qd + e_qd,            e_qd ~ N(0, sigma_qd^2)
    b_j(t)  = B_j sin(2 pi t / T_j + phi_j)

with B_j uniform in [0.5, 1] x bias_max, T_j uniform in [20, 60] s and phi_j uniform
in [0, 2 pi), all drawn once from the seed. The bias is bounded by bias_max and drifts
over tens of seconds, like the orientation drift of IMU-based joint angles (OpenSense:
3-6 deg RMS against optical capture). Degrees only in the NoiseCase; rad inside.
"""

from __future__ import annotations

import math

import numpy as np

from emsmpc.checks import integer
from emsmpc.controllers.base import Measurement
from emsmpc.sim.scenario import NoiseCase

BIAS_PERIOD_RANGE_S = (20.0, 60.0)

__all__ = ["BIAS_PERIOD_RANGE_S", "JointSensor", "Measurement"]


class JointSensor:
    """Noisy, biased measurements of (q, qd); reproducible from ``seed``."""

    kind = "joint"

    def __init__(self, noise: NoiseCase, nq: int, seed: int = 0) -> None:
        integer(seed, "seed", low=0)  # numpy's generators take seeds >= 0
        self.noise = noise
        self.nq = nq
        self._rng = np.random.default_rng(seed)
        self.sigma_q = math.radians(noise.q_noise_deg)
        self.sigma_qd = math.radians(noise.qd_noise_deg_s)
        bmax = math.radians(noise.bias_max_deg)
        self.bias_amplitude = bmax * self._rng.uniform(0.5, 1.0, nq) if bmax > 0 else np.zeros(nq)
        self.bias_period = self._rng.uniform(*BIAS_PERIOD_RANGE_S, nq)
        self.bias_phase = self._rng.uniform(0.0, 2 * math.pi, nq)

    def bias(self, t: float) -> np.ndarray:
        """(nq,) rad, the bias at time t (s)."""
        return self.bias_amplitude * np.sin(2 * math.pi * t / self.bias_period + self.bias_phase)

    def measure(self, t: float, q: np.ndarray, qd: np.ndarray) -> Measurement:
        """A Measurement of the true (q, qd) at time t."""
        eq = self._rng.normal(0.0, self.sigma_q, self.nq) if self.sigma_q > 0 else 0.0
        eqd = self._rng.normal(0.0, self.sigma_qd, self.nq) if self.sigma_qd > 0 else 0.0
        return Measurement(t, np.asarray(q) + self.bias(t) + eq, np.asarray(qd) + eqd)
