"""The swing without a payload-angle sensor: estimated from the accelerometer, the attitude and
the velocity that every PX4 streams (HIGHRES_IMU, ATTITUDE, LOCAL_POSITION_NED).

The cable pulls the vehicle toward the payload. The accelerometer measures the specific force
f = (F_thrust + F_cable + F_drag) / m_Q in body FRD; the thrust acts along body z, so the body
x and y components carry only the cable and the drag:

    f_xy = (T_c / m_Q) r_xy - (c / m_Q) v_xy        (body frame; T_c ~ m_p g, the tension)

with r the unit vector from the vehicle to the payload and c the vehicle's linear drag (grey
box). Inverted: r_xy = (m_Q / (m_p g)) (f_xy + (c / m_Q) v_xy), r_z = sqrt(1 - |r_xy|^2); rotated
to NED with the attitude, r gives the projected swing angles theta_N = atan2(r_N, r_D),
theta_E = atan2(r_E, r_D) (the plant's and the sensor's convention). Accelerometer noise sigma_f
becomes sigma_f m_Q / (m_p g) of swing: 2.6 deg at 0.11 m/s^2 for 0.2 kg under 0.8 kg, so this
pseudo-measurement z is fused, per axis, with the identified pendulum (the grey box's
x = [v, theta, theta_dot, a_f], DESIGN.md section 3, driven by the autopilot's acceleration
setpoint) in a steady-state Kalman filter (filterpy) with the measured velocity and a bias state
b on z (the accelerometer's bias, unmodelled drag and a steady wind): y = [v, theta + b].

The estimate is good when m_p / m_Q is large enough that the cable force stands out of the
accelerometer's noise and vibration (the pseudo-measurement's noise scales with m_Q / m_p), and
degrades with heavy vibration, a gusty wind (drag the linear c does not model) and large swings
(the tension's dynamic part, m_p l theta_dot^2, is neglected).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from companion.control.estimator import SteadyKalman
from companion.ident.physical import G, PendulumParams, discrete_matrices

SPECIFIC_FORCE_SD = 0.15  # m/s^2: what the filter assumes of the accelerometer's noise and vibration
VELOCITY_SD = 0.02  # m/s
MODEL_SD = (1e-3, 1e-3, 1e-2, 1e-2)  # one-tick model error of [v, theta, theta_dot, a_f]
BIAS_WALK_SD = 2e-4  # rad per tick: the pseudo-measurement's bias drifts (wind, drag) slowly


def body_to_ned(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation body FRD -> NED of ZYX Euler angles (rad)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), \
        math.sin(yaw)
    return np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                     [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                     [-sp, sr * cp, cr * cp]])


def cable_angles(f_frd, rpy, v_ned, force_scale: tuple[float, float], drag: tuple[float, float]) -> tuple:
    """(theta_N, theta_E) in rad from one accelerometer sample (the static inversion above);
    ``force_scale`` = m_Q / (m_p g) per body axis (s^2/m), ``drag`` = c / m_Q per body axis (1/s)."""
    R = body_to_ned(*rpy)
    v_b = R.T @ np.asarray(v_ned, dtype=float)
    rx = force_scale[0] * (f_frd[0] + drag[0] * v_b[0])
    ry = force_scale[1] * (f_frd[1] + drag[1] * v_b[1])
    h2 = rx * rx + ry * ry
    if h2 > 0.98:  # beyond 80 deg: not a hanging payload (a jolt, a touchdown); cap the direction
        rx, ry = rx * math.sqrt(0.98 / h2), ry * math.sqrt(0.98 / h2)
        h2 = 0.98
    r = R @ np.array([rx, ry, math.sqrt(1.0 - h2)])
    return math.atan2(r[0], r[2]), math.atan2(r[1], r[2])


class AxisSwingFilter:
    """One axis: the grey box plus the pseudo-measurement's bias, steady-state Kalman gain."""

    def __init__(self, p: PendulumParams, ts: float, force_sd: float = SPECIFIC_FORCE_SD):
        A4, B4, _ = discrete_matrices(p, ts)
        A = np.eye(5)
        A[:4, :4] = A4
        B = np.zeros((5, 1))
        B[:4] = B4
        C = np.array([[1.0, 0, 0, 0, 0], [0, 1.0, 0, 0, 1.0]])
        z_sd = force_sd * p.vehicle_mass_kg / (p.payload_mass_kg * G)
        Q = np.diag([*(s * s for s in MODEL_SD), BIAS_WALK_SD ** 2])
        self.kf = SteadyKalman(A, B, C, Q, np.diag([VELOCITY_SD ** 2, z_sd ** 2]), n_model=0)
        self.A, self.B, self.C, self.L = A, B[:, 0], C, self.kf.L
        self.theta_sd = float(math.sqrt(self.kf.P[1, 1]))  # the steady posterior's 1-sigma (rad)
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None

    def step(self, u_prev: float, v: float, z: float) -> float:
        """Advance with the acceleration setpoint in effect since the last tick and correct
        with the measured velocity and the pseudo-measured angle; returns theta (rad)."""
        y = np.array([v, z])
        if self.x is None:
            self.x = np.array([v, z, 0.0, u_prev, 0.0])
            return z
        x = self.A @ self.x + self.B * u_prev
        self.x = x + self.L @ (y - self.C @ x)
        return float(self.x[1])


class SwingEstimator:
    """Both axes from one sample per tick (:class:`companion.session.Sample`)."""

    def __init__(self, north: PendulumParams, east: PendulumParams, ts: float):
        self.axes = (AxisSwingFilter(north, ts), AxisSwingFilter(east, ts))
        self.force_scale = tuple(p.vehicle_mass_kg / (p.payload_mass_kg * G) for p in (north, east))
        self.drag = tuple(p.c_air / p.vehicle_mass_kg for p in (north, east))
        self.last = (math.nan, math.nan)
        self.pseudo = (math.nan, math.nan)

    def reset(self) -> None:
        for a in self.axes:
            a.reset()

    def update(self, s) -> tuple[float, float]:
        """(theta_N, theta_E) estimated at this tick (rad); NaN while the IMU has not been heard."""
        f = s.specific_force
        if not all(math.isfinite(x) for x in (*f, *s.attitude_rpy[:3], *s.velocity_ned[:2], *s.acc_sp_ned[:2])):
            self.last = (math.nan, math.nan)
            return self.last
        z = cable_angles(f, s.attitude_rpy, s.velocity_ned, self.force_scale, self.drag)
        self.pseudo = z
        self.last = tuple(a.step(s.acc_sp_ned[i], s.velocity_ned[i], z[i]) for i, a in enumerate(self.axes))
        return self.last

    def apply(self, s):
        """The sample with its payload angles replaced by the estimate (the controllers' input),
        and the columns to log beside it: the sensor's angles (NaN without one), the estimate's
        1-sigma and the pseudo-measurement."""
        sensor = s.payload_angles
        est = self.update(s)
        fresh = all(math.isfinite(a) for a in est)
        out = dataclasses.replace(s, payload_angles=est, payload_t_s=s.t_s if fresh else math.nan)
        cols = {"sensor_theta_n": sensor[0], "sensor_theta_e": sensor[1], "est_sd_n": self.axes[0].theta_sd,
                "est_sd_e": self.axes[1].theta_sd, "pseudo_theta_n": self.pseudo[0],
                "pseudo_theta_e": self.pseudo[1]}
        return out, cols
