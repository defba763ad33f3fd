"""LQR with integral action on the planar pendulum model (seed section 5.3, DESIGN.md 7).

State x = [integral of (v_sp - v), v, theta, theta_dot], input F (N) on the vehicle;
u = K (x_sp - x) with x_sp = [0, v_sp, 0, 0]; the setpoint sent is a = F / (k (m_Q + m_p_hat)).
Defaults (:mod:`companion.control.defaults`) Q = diag(0.1, 10, 0, 100), R = 13.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_continuous_are

from companion.control import defaults
from companion.ident.physical import PendulumParams, continuous_matrices

DEFAULT_Q, DEFAULT_R = defaults.LQR_Q, defaults.LQR_R


def lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous LQR, python-control's signature: (K, S, E) with u = -K x, S the ARE solution,
    E the closed-loop eigenvalues."""
    A, B = np.atleast_2d(A), np.atleast_2d(B)
    Q, R = np.atleast_2d(Q), np.atleast_2d(R)
    S = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ S)
    E = np.linalg.eigvals(A - B @ K)
    return K, S, E


def augmented_model(p: PendulumParams) -> tuple[np.ndarray, np.ndarray]:
    """(A_A, B_A) on x = [integral of (v_sp - v), v, theta, theta_dot], input F (N)."""
    Ac, Bc = continuous_matrices(p)  # x = [v, theta, theta_dot]
    # reorder to [v, theta, theta_dot] -> the seed's [v, theta, theta_dot] after the integral state
    A = np.zeros((4, 4))
    A[0, 1] = -1.0
    A[1:, 1:] = Ac
    B = np.zeros((4, 1))
    B[1:, :] = Bc
    return A, B


def lqr_gain(p: PendulumParams, Q=DEFAULT_Q, R=DEFAULT_R) -> np.ndarray:
    """K (1 x 4) such that F = K (x_sp - x)."""
    A, B = augmented_model(p)
    K, _, _ = lqr(A, B, np.diag(Q), np.array([[R]]))
    return K


class AxisLQR:
    """One axis. theta_dot from a low-passed backward difference (``theta_dot_cutoff_hz``)."""

    def __init__(self, params: PendulumParams, ts: float, Q=DEFAULT_Q, R=DEFAULT_R,
                 theta_dot_cutoff_hz: float = 3.0, integral_limit: float = 5.0, theta_trim: float = 0.0):
        self.params = params
        self.ts = ts
        self.K = lqr_gain(params, Q, R)[0]
        self.force_per_acc = params.input_gain * (params.vehicle_mass_kg + params.payload_mass_kg)
        self.alpha = ts / (ts + 1.0 / (2 * math.pi * theta_dot_cutoff_hz))
        self.integral_limit = integral_limit
        self.theta_trim = theta_trim
        self.reset()

    def reset(self) -> None:
        self.z = 0.0
        self.theta_prev = None
        self.theta_dot = 0.0
        self.a = 0.0

    def step(self, v: float, theta: float, v_sp: float) -> float:
        theta = theta - self.theta_trim
        if self.theta_prev is not None:
            raw = (theta - self.theta_prev) / self.ts
            self.theta_dot += self.alpha * (raw - self.theta_dot)
        self.theta_prev = theta
        self.z = min(max(self.z + (v_sp - v) * self.ts, -self.integral_limit), self.integral_limit)
        k = self.K
        force = k[0] * (0.0 - self.z) + k[1] * (v_sp - v) + k[2] * (0.0 - theta) + k[3] * (0.0 - self.theta_dot)
        self.a = force / self.force_per_acc
        return self.a

    def state(self) -> dict:
        return {"z": self.z, "theta_dot": self.theta_dot, "a": self.a}
