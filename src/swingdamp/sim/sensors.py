"""Sensor noise: seeded white Gaussian noise drawn in blocks (scalar draws are slow)."""

from __future__ import annotations

import numpy as np


class NoiseSource:
    """Standard-normal numbers from a seeded generator, handed out in fixed-size lists of Python
    floats (the plant's per-tick arithmetic on NumPy scalars costs several times its own)."""

    def __init__(self, rng: np.random.Generator, enabled: bool = True, block: int = 8192):
        self._rng = rng
        self._enabled = enabled
        self._block = block
        self._buf = rng.standard_normal(block).tolist() if enabled else [0.0] * block
        self._i = 0

    def take(self, n: int) -> list[float]:
        """n standard-normal samples (zeros when noise is disabled)."""
        if not self._enabled:
            return self._buf[:n]
        if self._i + n > self._block:
            self._buf = self._rng.standard_normal(self._block).tolist()
            self._i = 0
        out = self._buf[self._i:self._i + n]
        self._i += n
        return out
