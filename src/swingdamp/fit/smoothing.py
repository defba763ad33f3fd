"""MATLAB ``smoothdata``'s Gaussian and loess smoothers, for the thesis's protocol (its pipeline
smooths the outputs with loess over 20 samples and the input with a Gaussian over 8).

Both follow smoothdata's window convention: an odd window of w samples is centred, an even one
covers w/2 samples before and w/2 - 1 after; at the ends the window is cut short and the weights
renormalised over the samples it holds.

- Gaussian: weights exp(-(j / sigma)^2 / 2) over the window's offsets j, sigma = w / 5
  (MathWorks' answer on smoothdata; tests reproduce its published example to 4 digits).
- Loess: a weighted quadratic regression over the window, evaluated at the sample; tricube
  weights (1 - (|j| / d)^3)^3 with d the window's farthest offset, so that the farthest sample
  weighs zero. That is smoothdata's: with it the thesis author's pipeline's figures on the two
  real single-pendulum flights come out to the 4 digits issue 29 gives (0.0506 / 0.0308, each
  output too; tests/test_thesis_protocol.py); d one sample further gives 0.0739 / 0.0335.
  ``reach_beyond=1`` is that wider window (every sample counts), which the sensorless swing
  estimate was tuned with and keeps. Where fewer than 3 samples carry weight (a 3-sample
  window, or one cut short at an end) the fit is the polynomial those samples allow.

Arrays are (n,) or (n, k) with time along the rows.
"""

from __future__ import annotations

import numpy as np


def window_offsets(window: int) -> np.ndarray:
    """The offsets (samples) of a smoothdata window of ``window`` samples around the current one."""
    w = int(window)
    if w < 1:
        raise ValueError(f"a smoothing window must be at least 1 sample, got {window}")
    return np.arange(-(w // 2), w - w // 2)


def _weighted(x: np.ndarray, window: int, weights_at) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    flat = x.ndim == 1
    X = x.reshape(len(x), -1)
    off = window_offsets(window)
    n = len(X)
    out = np.empty_like(X)
    for i in range(n):
        idx = i + off
        ok = (idx >= 0) & (idx < n)
        out[i] = weights_at(off[ok]) @ X[idx[ok]]
    return out[:, 0] if flat else out


def gaussian(x: np.ndarray, window: int) -> np.ndarray:
    """smoothdata(x, 'gaussian', window)."""
    sigma = window / 5.0

    def weights(j):
        k = np.exp(-0.5 * (j / sigma) ** 2)
        return k / k.sum()
    return x if window <= 1 else _weighted(x, window, weights)


def loess(x: np.ndarray, window: int, reach_beyond: float = 0.0) -> np.ndarray:
    """smoothdata(x, 'loess', window): local quadratic fits with tricube weights whose half-width
    is the window's farthest offset plus ``reach_beyond`` samples (0: smoothdata's)."""
    if window <= 2:
        return np.asarray(x, dtype=float)

    def weights(j):
        # the row of the weighted least-squares solution that gives the fit's value at j = 0,
        # over the samples that carry weight, with the polynomial their number allows
        d = float(np.max(np.abs(j))) + reach_beyond
        w = np.clip(1.0 - (np.abs(j) / d) ** 3, 0.0, None) ** 3 if d > 0 else (j == 0).astype(float)
        used = w > 0
        V = np.vander(j[used].astype(float), min(3, int(used.sum())), increasing=True)
        WV = V * w[used, None]
        row = np.zeros(len(j))
        row[used] = np.linalg.solve(V.T @ WV, WV.T)[0]
        return row
    return _weighted(x, window, weights)
