"""LQR with integral action on the planar pendulum model (seed section 5.3, DESIGN.md 7).

State x = [integral of (v_sp - v), v, theta, theta_dot, a_f], where a_f is the acceleration the
autopilot is producing: it follows the setpoint a with the attitude loop's first-order lag tau
(the grey box identifies it, about 0.1 s). The input is the setpoint a (m/s^2);
a = K (x_sp - x) with x_sp = [0, v_sp, 0, 0, 0]. Defaults (:mod:`swingdamp.control.defaults`)
Q = diag(0.1, 10, 0, 100) (no weight on a_f) and R = 13 on the force F = k (m_Q + m_p) a, as the
seed's design on F: with tau = 0 the gain is the seed's, divided by k (m_Q + m_p). The plan's Q is
the seed's at its design payload; :mod:`swingdamp.design.swing_scaling` carries it to the
payload flown. Designing
without the lag (the seed) is what made the LQR ring on short cables, whose swing (0.8 Hz at
0.5 m) the lag delays by about 25 degrees.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_continuous_are

from swingdamp.control import defaults
from swingdamp.fit.physical import PendulumParams, continuous_matrices, discrete_matrices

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


def lagged_model(p: PendulumParams) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) on x = [integral of (v_sp - v), v, theta, theta_dot, a_f], input the acceleration
    setpoint a (m/s^2): F = k (m_Q + m_p) a_f and a_f' = (a - a_f) / tau."""
    A4, B4 = augmented_model(p)
    gain = p.input_gain * (p.vehicle_mass_kg + p.payload_mass_kg)
    A = np.zeros((5, 5))
    A[:4, :4] = A4
    A[:4, 4] = B4[:, 0] * gain
    A[4, 4] = -1.0 / p.lag_s
    B = np.zeros((5, 1))
    B[4, 0] = 1.0 / p.lag_s
    return A, B


def lqr_gain(p: PendulumParams, Q=DEFAULT_Q, R=DEFAULT_R) -> np.ndarray:
    """K (1 x 5) such that the acceleration setpoint a = K (x_sp - x), x = [z, v, theta,
    theta_dot, a_f]; R weighs the force F = k (m_Q + m_p) a."""
    gain = p.input_gain * (p.vehicle_mass_kg + p.payload_mass_kg)
    if p.lag_s > 1e-6:
        A, B = lagged_model(p)
        K, _, _ = lqr(A, B, np.diag([*Q, 0.0]), np.array([[R * gain * gain]]))
        return K
    A, B = augmented_model(p)
    K, _, _ = lqr(A, B, np.diag(Q), np.array([[R]]))
    return np.hstack([K / gain, np.zeros((1, 1))])


class AxisLQR:
    """One axis. theta_dot from a low-passed backward difference (``theta_dot_cutoff_hz``).

    ``delay_steps`` > 0: a predictor for a link's round trip. The measured [v, theta, theta_dot]
    (with the autopilot's acceleration lag) is carried ``delay_steps`` ticks ahead through the
    discrete planar model with the setpoints already sent and not yet acting, and the gain acts
    on that prediction (a Smith predictor)."""

    def __init__(self, params: PendulumParams, ts: float, Q=DEFAULT_Q, R=DEFAULT_R,
                 theta_dot_cutoff_hz: float = 3.0, integral_limit: float = 5.0, theta_trim: float = 0.0,
                 delay_steps: int = 0):
        self.params = params
        self.ts = ts
        self.delay_steps = int(delay_steps)
        self.Ad, self.Bd, _ = discrete_matrices(params, ts)
        self.Q, self.R = tuple(float(q) for q in Q), float(R)  # the weights designed on
        self.K = lqr_gain(params, self.Q, R)[0]
        self.alpha = ts / (ts + 1.0 / (2 * math.pi * theta_dot_cutoff_hz))
        self.integral_limit = integral_limit
        self.theta_trim = theta_trim
        self.integrating = True  # False: the integral of the velocity error is held (a hover before the steps)
        # per tick in plain floats (numpy scalars and 4 x 4 products cost more than the arithmetic)
        self._k = tuple(float(k) for k in self.K)
        self._Ad = tuple(tuple(float(a) for a in row) for row in self.Ad)
        self._Bd = tuple(float(b) for b in self.Bd[:, 0])
        self._lag = float(self.Ad[3, 3])
        self.reset()

    def reset(self) -> None:
        self.z = 0.0
        self.theta_prev = None
        self.theta_dot = 0.0
        self.a = 0.0
        self.a_f = 0.0  # the autopilot's lagged acceleration, from the setpoints that acted
        self._pending = [0.0] * self.delay_steps  # sent, not acting yet (oldest first)
        self._measured = (0.0, 0.0, 0.0, 0.0)  # this tick's [v, theta - trim, theta_dot, a_f], for one_step
        self._acting = 0.0  # the setpoint acting over the next interval, for one_step

    def step(self, v: float, theta: float, v_sp: float) -> float:
        theta = theta - self.theta_trim
        self._update(v, theta, v_sp)
        v, theta, theta_dot, a_f = self._predicted(v, theta, self.theta_dot, self.a_f)
        k = self._k
        self.a = (k[0] * (0.0 - self.z) + k[1] * (v_sp - v) + k[2] * (0.0 - theta) + k[3] * (0.0 - theta_dot)
                  + k[4] * (0.0 - a_f))
        self._act(self.a)
        return self.a

    def _predicted(self, v: float, theta: float, theta_dot: float, a_f: float) -> tuple:
        """The Smith predictor: the state [v, theta, theta_dot, a_f] carried over the setpoints
        sent but not acting yet, X = Ad X + Bd u for each (plain floats: this is the tick)."""
        if self.delay_steps:
            (a0, a1, a2, a3), b = self._Ad, self._Bd
            for u in self._pending:
                v, theta, theta_dot, a_f = (
                    a0[0] * v + a0[1] * theta + a0[2] * theta_dot + a0[3] * a_f + b[0] * u,
                    a1[0] * v + a1[1] * theta + a1[2] * theta_dot + a1[3] * a_f + b[1] * u,
                    a2[0] * v + a2[1] * theta + a2[2] * theta_dot + a2[3] * a_f + b[2] * u,
                    a3[0] * v + a3[1] * theta + a3[2] * theta_dot + a3[3] * a_f + b[3] * u)
        return v, theta, theta_dot, a_f

    def _act(self, a: float) -> None:
        """The setpoint just sent joins the pipe; the one leaving it acts on the lag state."""
        if self.delay_steps:
            self._pending.append(a)
            acting = self._pending.pop(0)
        else:
            acting = a
        self._acting = acting
        lag = self._lag
        self.a_f = lag * self.a_f + (1.0 - lag) * acting

    def observe(self, v: float, theta: float, v_sp: float) -> None:
        """A tick at which no new setpoint can be sent: the filters and the integrator move on,
        the last setpoint stays in effect."""
        self._update(v, theta - self.theta_trim, v_sp)
        self._act(self.a)

    def one_step(self) -> tuple[float, float]:
        """The model's prediction of the next tick's measurement (v m/s, theta rad, absolute): this
        tick's measured state [v, theta, theta_dot, a_f] carried one tick by the discrete planar
        model with the setpoint acting over it. Right after step() or observe(); writes nothing."""
        (a0, a1, _, _), b = self._Ad, self._Bd
        v, theta, theta_dot, a_f = self._measured
        u = self._acting
        return (a0[0] * v + a0[1] * theta + a0[2] * theta_dot + a0[3] * a_f + b[0] * u,
                a1[0] * v + a1[1] * theta + a1[2] * theta_dot + a1[3] * a_f + b[1] * u + self.theta_trim)

    def _update(self, v: float, theta: float, v_sp: float) -> None:
        if self.theta_prev is not None:
            raw = (theta - self.theta_prev) / self.ts
            self.theta_dot += self.alpha * (raw - self.theta_dot)
        self.theta_prev = theta
        self._measured = (v, theta, self.theta_dot, self.a_f)
        if self.integrating:
            self.z = min(max(self.z + (v_sp - v) * self.ts, -self.integral_limit), self.integral_limit)

    def state(self) -> dict:
        return {"z": self.z, "theta_dot": self.theta_dot, "a": self.a}
