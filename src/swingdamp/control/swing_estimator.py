"""The swing without a payload-angle sensor: estimated from the accelerometer, the attitude and
the velocity that every PX4 streams (HIGHRES_IMU, ATTITUDE, LOCAL_POSITION_NED).

The cable pulls the vehicle toward the payload. The accelerometer measures the specific force
f = (F_thrust + F_cable + F_drag) / m_Q in body FRD; the thrust acts along body z, so the body
x and y components carry only the cable and the drag:

    f_xy = (T_c / m_Q) r_xy - (c / m_Q) v_xy - (c2 / m_Q) |v| v_xy  (body frame; T_c ~ m_p g)

with r the unit vector from the vehicle to the payload and c, c2 the vehicle's linear and
quadratic drag. Inverted: r_xy = (m_Q / (m_p g)) (f_xy - b + (c + c2 |v|) v_xy / m_Q), r_z =
sqrt(1 - |r_xy|^2), with m_p / m_Q, c, c2 and the bias b calibrated on the identification flight
(:func:`swingdamp.fit.sensorless.calibrate_with_angles`; the grey box's masses and linear c
when the model carries no calibration); rotated to NED with the attitude, r gives the projected
swing angles theta_N = atan2(r_N, r_D), theta_E = atan2(r_E, r_D) (the plant's and the sensor's
convention). Accelerometer noise sigma_f becomes sigma_f m_Q / (m_p g) of swing: 2.6 deg at
0.11 m/s^2 for 0.2 kg under 0.8 kg, so this pseudo-measurement z is fused, per axis, with the
identified pendulum (the grey box's x = [v, theta, theta_dot, a_f], DESIGN.md section 3, driven
by the autopilot's acceleration setpoint) in a steady-state Kalman filter (filterpy) with the
measured velocity and a bias state b on z (what the calibration leaves: drift, a steady wind):
y = [v, theta + b].

Is there a payload at all? A second filter per axis runs on the vehicle alone (x = [v, a_f, b],
y = [v, z - theta_line]: with no cable pull across the thrust the inversion returns the thrust
line's own angle, the vehicle's tilt), and the two hypotheses are weighed by their evidence
(multiple-model adaptive estimation; a two-state Markov chain lets the payload vanish or appear
with PAYLOAD_SWITCH_P per tick: a release, a pick-up). The estimate is the payload filter's
theta times the payload's probability: where there is no payload the estimator says there is
no swing instead of inventing one for the controllers to damp. The angle's evidence (each
filter's innovation of z) separates them only when the vehicle moves, and a swing-free move
(what the damping controllers fly) hardly at all: a payload that does not swing hangs along the
thrust line. The weight separates them at once: holding altitude, the vertical thrust carries
m_Q + m_p (:mod:`swingdamp.fit.online`), so against the identification's (``hover_thrust``,
the physical model's ``params["hover_thrust"]``) the ratio is 1 with the payload and 1 / (1 + r)
without it, scored per tick with a Student-t (THRUST_SD, THRUST_DOF: one climb's spike does not
decide alone). Measured on our plant: an empty vehicle flown with the default payload's models
shows 0.001 deg of swing (0.63 deg on the angle's evidence alone).

The estimate is good when m_p / m_Q is large enough that the cable force stands out of the
accelerometer's noise and vibration (the pseudo-measurement's noise scales with m_Q / m_p), and
degrades with heavy vibration, a gusty wind (drag beyond the calibration's) and large swings
(the tension's dynamic part, m_p l theta_dot^2, is neglected).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from swingdamp.control.estimator import SteadyKalman
from swingdamp.fit.accelerometer import cable_angles, thrust_line_angles
from swingdamp.fit.physical import G, PendulumParams, discrete_matrices, vehicle_matrices

SPECIFIC_FORCE_SD = 0.15  # m/s^2: what the filter assumes of the accelerometer's noise and vibration
VELOCITY_SD = 0.02  # m/s
MODEL_SD = (1e-3, 1e-3, 1e-2, 1e-2)  # one-tick model error of [v, theta, theta_dot, a_f]
BIAS_WALK_SD = 2e-4  # rad per tick: the pseudo-measurement's bias drifts (wind, drag) slowly
PAYLOAD_SWITCH_P = 1e-3  # per tick: the prior chance that the payload vanishes or appears
PAYLOAD_PRIOR = 0.5  # the payload's probability before any evidence
PAYLOAD_FLOOR = 1e-6  # neither hypothesis is ever ruled out for good
THRUST_SD = 0.02  # the vertical thrust's spread per tick over its hover value (1.4 % on our plant, identification)
THRUST_DOF = 4.0  # the Student-t's degrees of freedom


def _thrust_log_density(x: float) -> float:
    """The Student-t log-density (up to a constant) of the thrust ratio's deviation ``x``."""
    return -0.5 * (THRUST_DOF + 1.0) * math.log1p((x / THRUST_SD) ** 2 / THRUST_DOF)


class _Steady:
    """One steady-state Kalman filter (filterpy's recursion run to convergence) that also scores
    the innovation of its last output (the pseudo-measured angle): its Gaussian log-likelihood.
    Only that channel weighs the hypotheses: the velocity's innovations are dominated by what
    neither model of the vehicle holds (the autopilot's response, the drag), and the payload's
    model, with two more states, would always explain them better.

    Per tick one product: ``M`` [x; u; y] = [x+; nu_z], the update x+ = x- + L (y - C x-) with
    x- = A x + B u and the angle's innovation nu_z = y_z - C_z x-, folded at construction."""

    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray):
        self.kf = SteadyKalman(A, B, C, Q, R, n_model=0)
        self.A, self.B, self.C, self.L = A, B[:, 0], C, self.kf.L
        prior = A @ self.kf.P @ A.T + Q
        S = C @ prior @ C.T + R
        self._s_z = float(S[-1, -1])
        self._log_norm = -0.5 * math.log(2 * math.pi * self._s_z)
        n, m = A.shape[0], C.shape[0]
        nu_row = np.concatenate([-(C[-1] @ A), [-(C[-1] @ self.B)], np.eye(m)[-1]])  # nu_z on [x; u; y]
        self.M = np.vstack([self.kf.M, nu_row])
        self.n = n
        self._z = np.zeros(n + 1 + m)
        self.x: np.ndarray | None = None

    def step(self, u_prev: float, y, x0) -> float:
        """Advance and correct; returns the angle's log-likelihood (0 on the first call, which
        starts the state at ``x0``)."""
        if self.x is None:
            self.x = np.array(x0, dtype=float)
            return 0.0
        z, n = self._z, self.n
        z[:n] = self.x
        z[n] = u_prev
        z[n + 1:] = y
        out = self.M @ z
        self.x = out[:n]
        nu = float(out[n])
        return self._log_norm - 0.5 * nu ** 2 / self._s_z


class AxisSwingFilter:
    """One axis: the grey box plus the pseudo-measurement's bias (the payload's hypothesis), and
    the vehicle alone plus the bias (no payload's), each a steady-state Kalman filter; per tick
    both in one product (``_M``: the two filters' ``M`` side by side on z = [x_payload; x_bare;
    u; v; z; line], the bare filter's angle z - line folded in)."""

    def __init__(self, p: PendulumParams, ts: float, force_scale: float, force_sd: float = SPECIFIC_FORCE_SD):
        A4, B4, _ = discrete_matrices(p, ts)
        A = np.eye(5)
        A[:4, :4] = A4
        B = np.zeros((5, 1))
        B[:4] = B4
        z_sd = force_sd * force_scale
        R = np.diag([VELOCITY_SD ** 2, z_sd ** 2])
        Q = np.diag([*(s * s for s in MODEL_SD), BIAS_WALK_SD ** 2])
        C = np.array([[1.0, 0, 0, 0, 0], [0, 1.0, 0, 0, 1.0]])
        self.payload = _Steady(A, B, C, Q, R)
        self.theta_sd = float(math.sqrt(self.payload.kf.P[1, 1]))  # the steady posterior's 1-sigma (rad)
        A2, B2 = vehicle_matrices(p, ts)
        A0 = np.eye(3)
        A0[:2, :2] = A2
        B0 = np.zeros((3, 1))
        B0[:2] = B2
        Q0 = np.diag([MODEL_SD[0] ** 2, MODEL_SD[3] ** 2, BIAS_WALK_SD ** 2])
        self.bare = _Steady(A0, B0, np.array([[1.0, 0, 0], [0, 0, 1.0]]), Q0, R)
        npl, nb = self.payload.n, self.bare.n
        Mp, Mb = self.payload.M, self.bare.M
        M = np.zeros((npl + nb + 2, npl + nb + 4))  # rows [xp+; nu_p; xb+; nu_b], columns [xp; xb; u; v; z; line]
        M[:npl + 1, :npl] = Mp[:, :npl]
        M[:npl + 1, npl + nb:npl + nb + 3] = Mp[:, npl:]
        M[npl + 1:, npl:npl + nb] = Mb[:, :nb]
        M[npl + 1:, npl + nb:npl + nb + 3] = Mb[:, nb:]
        M[npl + 1:, -1] = -Mb[:, -1]  # the bare filter's angle is z - line
        self._M = M
        self._z = np.zeros(npl + nb + 4)
        self._np, self._nb = npl, nb
        self.reset()

    def reset(self) -> None:
        self.payload.x = self.bare.x = None

    def step(self, u_prev: float, v: float, z: float, line: float) -> tuple[float, float, float]:
        """Advance both hypotheses with the acceleration setpoint in effect since the last tick
        and correct with the measured velocity and the pseudo-measured angle z (without a
        payload, z is the thrust line's angle ``line`` plus the bias); returns (theta under the
        payload's hypothesis in rad, the log-likelihoods of this tick's angle with the payload
        and without)."""
        pay, bare = self.payload, self.bare
        if pay.x is None or bare.x is None:  # the first tick: both start from the measurement
            with_payload = pay.step(u_prev, (v, z), (v, z, 0.0, u_prev, 0.0))
            without = bare.step(u_prev, (v, z - line), (v, u_prev, z - line))
            return float(pay.x[1]), with_payload, without
        npl, nb, zz = self._np, self._nb, self._z
        zz[:npl] = pay.x
        zz[npl:npl + nb] = bare.x
        k = npl + nb
        zz[k] = u_prev
        zz[k + 1] = v
        zz[k + 2] = z
        zz[k + 3] = line
        out = self._M @ zz
        pay.x = out[:npl]
        bare.x = out[npl + 1:npl + 1 + nb]
        nu_p, nu_b = float(out[npl]), float(out[-1])
        return (float(out[1]), pay._log_norm - 0.5 * nu_p ** 2 / pay._s_z,
                bare._log_norm - 0.5 * nu_b ** 2 / bare._s_z)


class SwingEstimator:
    """Both axes from one sample per tick (:class:`swingdamp.link.session.Sample`).

    ``accelerometer``: the identification's calibration of the inversion (``mass_ratio`` m_p /
    m_Q, ``drag_per_g`` s/m, ``quadratic_drag_per_g`` s^2/m^2, ``bias`` over g; the physical
    model's ``params["accelerometer"]``, :func:`swingdamp.fit.sensorless.calibrate_with_angles`).
    Without it the inversion takes the grey box's masses and its linear drag c_air, and leaves
    the bias to the filter."""

    def __init__(self, north: PendulumParams, east: PendulumParams, ts: float, accelerometer: dict | None = None,
                 hover_thrust: float | None = None):
        self.hover_thrust = hover_thrust if hover_thrust is not None and math.isfinite(hover_thrust) else None
        if accelerometer:
            r = float(accelerometer["mass_ratio"])
            self.force_scale = (1.0 / (r * G),) * 2
            self.drag = (float(accelerometer["drag_per_g"]) * G,) * 2
            self.quadratic_drag = (float(accelerometer["quadratic_drag_per_g"]) * G,) * 2
            self.bias = tuple(float(b) * G for b in accelerometer["bias"])
        else:
            self.force_scale = tuple(p.vehicle_mass_kg / (p.payload_mass_kg * G) for p in (north, east))
            self.drag = tuple(p.c_air / p.vehicle_mass_kg for p in (north, east))
            self.quadratic_drag = (0.0, 0.0)
            self.bias = (0.0, 0.0)
        self.axes = tuple(AxisSwingFilter(p, ts, k) for p, k in zip((north, east), self.force_scale))
        self.bare_thrust = 1.0 / (1.0 + 1.0 / (self.force_scale[0] * G))  # the thrust ratio without the payload
        self.last = (math.nan, math.nan)
        self.pseudo = (math.nan, math.nan)
        self.payload_probability = PAYLOAD_PRIOR
        self._sd = (math.nan, math.nan)

    def reset(self) -> None:
        """A new flight segment: the filters start again from the next sample (whether there is
        a payload is the vehicle's, and is kept)."""
        for a in self.axes:
            a.reset()

    def update(self, s) -> tuple[float, float]:
        """(theta_N, theta_E) estimated at this tick (rad); NaN while the IMU has not been heard."""
        f, rpy, v, acc = s.specific_force, s.attitude_rpy, s.velocity_ned, s.acc_sp_ned
        fin = math.isfinite
        if not (fin(f[0]) and fin(f[1]) and fin(f[2]) and fin(rpy[0]) and fin(rpy[1]) and fin(rpy[2])
                and fin(v[0]) and fin(v[1]) and fin(acc[0]) and fin(acc[1])):
            self.last = (math.nan, math.nan)
            return self.last
        f = (f[0] - self.bias[0], f[1] - self.bias[1], f[2])
        z = cable_angles(f, rpy, v, self.force_scale, self.drag, self.quadratic_drag)
        self.pseudo = z
        line = thrust_line_angles(rpy)
        ax_n, ax_e = self.axes
        th_n, lp_n, lb_n = ax_n.step(acc[0], v[0], z[0], line[0])
        th_e, lp_e, lb_e = ax_e.step(acc[1], v[1], z[1], line[1])
        mu = self.payload_probability
        mu = (1.0 - PAYLOAD_SWITCH_P) * mu + PAYLOAD_SWITCH_P * (1.0 - mu)
        log_ratio = (lp_n - lb_n) + (lp_e - lb_e)  # the payload's likelihood over the bare vehicle's
        log_ratio += self._thrust_evidence(s)
        log_ratio = max(-50.0, min(50.0, log_ratio))
        mu = mu / (mu + (1.0 - mu) * math.exp(-log_ratio))
        self.payload_probability = min(1.0 - PAYLOAD_FLOOR, max(PAYLOAD_FLOOR, mu))
        mu = self.payload_probability
        self.last = (mu * th_n, mu * th_e)
        # the mixture's spread: the payload's posterior spread and the hypotheses' disagreement
        self._sd = (math.sqrt(mu * ax_n.theta_sd ** 2 + mu * (1.0 - mu) * th_n ** 2),
                    math.sqrt(mu * ax_e.theta_sd ** 2 + mu * (1.0 - mu) * th_e ** 2))
        return self.last

    def _thrust_evidence(self, s) -> float:
        """log p(thrust | payload) - log p(thrust | none): the vertical thrust over the
        identification's, against 1 and against 1 / (1 + r); 0 without a reference or a thrust."""
        if self.hover_thrust is None or not math.isfinite(s.thrust):
            return 0.0
        ratio = s.thrust * math.cos(s.attitude_rpy[0]) * math.cos(s.attitude_rpy[1]) / self.hover_thrust
        return _thrust_log_density(ratio - 1.0) - _thrust_log_density(ratio - self.bare_thrust)

    def apply(self, s):
        """The sample with its payload angles replaced by the estimate (the controllers' input),
        and the columns to log beside it: the sensor's angles (NaN without one), the estimate's
        1-sigma, the pseudo-measurement and the payload's probability."""
        sensor = s.payload_angles
        est = self.update(s)
        fresh = all(math.isfinite(a) for a in est)
        out = dataclasses.replace(s, payload_angles=est, payload_t_s=s.t_s if fresh else math.nan)
        cols = {"sensor_theta_n": sensor[0], "sensor_theta_e": sensor[1], "est_sd_n": self._sd[0],
                "est_sd_e": self._sd[1], "pseudo_theta_n": self.pseudo[0], "pseudo_theta_e": self.pseudo[1],
                "payload_probability": self.payload_probability}
        return out, cols
