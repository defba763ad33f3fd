"""Wind: a mean (constant, then steps at given times) plus seeded Gauss-Markov turbulence."""

from __future__ import annotations

import math

import numpy as np

from swingdamp.sim.params import WindParams


class Wind:
    """``update(t_s, dt_s) -> (3,) wind velocity (m/s, NED)``; deterministic given the generator.

    Turbulence is a first-order Gauss-Markov process per axis with RMS ``turbulence_mps`` and
    time constant ``turbulence_length_m / max(|mean wind|, 1 m/s)`` (a Dryden-like low-pass).
    """

    def __init__(self, params: WindParams, rng: np.random.Generator):
        self._p = params
        self._rng = rng
        self._steps = sorted(params.steps, key=lambda s: s.t_s)
        self._gust = np.zeros(3)
        self.velocity_mps = np.array(params.constant_mps, dtype=float)

    def mean_at(self, t_s: float) -> np.ndarray:
        mean = self._p.constant_mps
        for step in self._steps:
            if t_s >= step.t_s:
                mean = step.velocity_mps
            else:
                break
        return np.array(mean, dtype=float)

    def update(self, t_s: float, dt_s: float) -> np.ndarray:
        mean = self.mean_at(t_s)
        sigma = self._p.turbulence_mps
        if sigma > 0.0:
            tau = self._p.turbulence_length_m / max(float(np.linalg.norm(mean)), 1.0)
            a = math.exp(-dt_s / tau)
            self._gust = a * self._gust + sigma * math.sqrt(1.0 - a * a) * self._rng.standard_normal(3)
        self.velocity_mps = mean + self._gust
        return self.velocity_mps
