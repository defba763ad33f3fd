"""Kalman filter for the MPC's augmented model (state + input disturbance), with filterpy.

The filter's covariance recursion runs at design time until the gain settles (the model is
time-invariant), started from the discrete algebraic Riccati equation's solution (scipy) so
that it settles in a few steps instead of thousands (0.1 s per filter otherwise, enough to
stall the flight loop); each control step then costs one small matrix-vector product, the
steady update x = (I - L C) A x + (I - L C) B u + L y folded into one matrix M at construction
and applied to the stacked [x; u; y] (filterpy designs the gain; it is not in the flight path).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg import LinAlgError, solve_discrete_are


def _steady_posterior(A, C, Q, R) -> np.ndarray:
    """The steady posterior covariance from the filter's Riccati equation, or the identity where
    it has no stabilising solution (the recursion then starts from there)."""
    try:
        P = solve_discrete_are(A.T, C.T, Q, R)  # the prior's
    except (LinAlgError, ValueError):
        return np.eye(A.shape[0])
    if not np.all(np.isfinite(P)):
        return np.eye(A.shape[0])
    S = C @ P @ C.T + R
    return P - P @ C.T @ np.linalg.solve(S, C @ P)


class SteadyKalman:
    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray,
                 n_model: int | None = None, max_iter: int = 5000, tol: float = 1e-12):
        n, m = A.shape[0], C.shape[0]
        kf = KalmanFilter(dim_x=n, dim_z=m, dim_u=B.shape[1])
        kf.F, kf.B, kf.H, kf.Q, kf.R = A, B, C, Q, R
        kf.P = _steady_posterior(A, C, Q, R)
        K_prev = None
        for i in range(max_iter):
            kf.predict(u=np.zeros(B.shape[1]))
            kf.update(np.zeros(m))
            if K_prev is not None and np.max(np.abs(kf.K - K_prev)) < tol:
                break
            K_prev = kf.K.copy()
        self.iterations = i + 1
        self.L = kf.K.copy()
        self.P = kf.P.copy()
        self.A, self.B, self.C = A, B, C
        self._IA = A - self.L @ C @ A  # x = (I - L C) A x + (I - L C) B u + L y
        self._IB = (B - self.L @ C @ B)[:, 0]
        self.M = np.hstack([self._IA, self._IB[:, None], self.L])  # x = M [x; u; y]: one product per tick
        self._z = np.zeros(n + 1 + m)  # the stacked [x; u; y] (a scratch buffer, rewritten every step)
        self.n, self.m = n, m
        self.n_model = n - 3 if n_model is None else n_model  # delay-model states before the augmentation
        self.reset()

    def reset(self) -> None:
        self.x = np.zeros(self.n)
        self._started = False

    def step(self, u_prev: float, y: np.ndarray) -> np.ndarray:
        """Advance with the input applied since the last step and correct with measurement y.
        The first call starts the delay states from y itself (the vehicle at rest)."""
        if not self._started:  # start from the first measurement: newest outputs and delays
            self._started = True
            ny = len(y)
            k = self.n_model
            self.x[:k] = np.tile(y, k // ny + 1)[:k]
            self.x[k] = y[1]
            return self.x
        z, n = self._z, self.n
        z[:n] = self.x
        z[n] = u_prev
        z[n + 1:] = y
        self.x = self.M @ z  # a new array: an x returned earlier is never overwritten
        return self.x
