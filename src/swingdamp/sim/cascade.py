"""PX4's multicopter control cascade, as the seed's section 5.2 and DESIGN.md section 5 describe.

position P -> velocity PID -> acceleration setpoint -> tilt limit and hover-thrust scaling ->
thrust vector and attitude setpoint -> quaternion attitude P (seed eq. 5.1-5.2) -> body-rate PID
(derivative on measurement, low-pass, integral and output saturation) -> mixer.

Plain floats (these run thousands of times per simulated second). Frames: NED world, FRD body.
Gains and limits come by PX4 parameter name from a ``dict`` (see ``swingdamp.sim.px4_params``); call
``configure`` again after a parameter changes.
"""

from __future__ import annotations

import math


from swingdamp.sim.dynamics import ROTOR_X, ROTOR_Y, ROTOR_YAW
from swingdamp.sim.params import GRAVITY_MPS2

G = GRAVITY_MPS2
NAN = float("nan")


def _finite(v: float) -> bool:
    return v == v and abs(v) != math.inf


# --- quaternion helpers (w, x, y, z), body -> NED ---------------------------------------------

def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


def quat_from_euler(roll: float, pitch: float, yaw: float):
    """Quaternion of the 3-2-1 Euler angles (rad)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def quat_to_euler(q):
    """3-2-1 Euler angles (roll, pitch, yaw) in rad of a unit quaternion."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_from_dcm(R):
    """Unit quaternion of a rotation matrix (Shepperd's method)."""
    tr = R[0][0] + R[1][1] + R[2][2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        return (0.25 * s, (R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s)
    if R[0][0] > R[1][1] and R[0][0] > R[2][2]:
        s = math.sqrt(1.0 + R[0][0] - R[1][1] - R[2][2]) * 2.0
        return ((R[2][1] - R[1][2]) / s, 0.25 * s, (R[0][1] + R[1][0]) / s, (R[0][2] + R[2][0]) / s)
    if R[1][1] > R[2][2]:
        s = math.sqrt(1.0 + R[1][1] - R[0][0] - R[2][2]) * 2.0
        return ((R[0][2] - R[2][0]) / s, (R[0][1] + R[1][0]) / s, 0.25 * s, (R[1][2] + R[2][1]) / s)
    s = math.sqrt(1.0 + R[2][2] - R[0][0] - R[1][1]) * 2.0
    return ((R[1][0] - R[0][1]) / s, (R[0][2] + R[2][0]) / s, (R[1][2] + R[2][1]) / s, 0.25 * s)


def body_z_to_attitude(body_z, yaw: float):
    """Attitude whose body z axis is ``body_z`` (unit, NED) with heading ``yaw`` (PX4's
    ControlMath::bodyzToAttitude)."""
    zx, zy, zz = body_z
    yc = (-math.sin(yaw), math.cos(yaw), 0.0)
    # body_x = y_C x body_z
    bx = (yc[1] * zz - yc[2] * zy, yc[2] * zx - yc[0] * zz, yc[0] * zy - yc[1] * zx)
    if zz < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])
    n = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
    if n < 1e-8:
        bx = (0.0, 0.0, 1.0)
    else:
        bx = (bx[0] / n, bx[1] / n, bx[2] / n)
    # body_y = body_z x body_x
    by = (zy * bx[2] - zz * bx[1], zz * bx[0] - zx * bx[2], zx * bx[1] - zy * bx[0])
    R = ((bx[0], by[0], zx), (bx[1], by[1], zy), (bx[2], by[2], zz))
    return quat_from_dcm(R)


# --- position and velocity control (50 Hz) ---------------------------------------------------

class PositionControl:
    """PX4 PositionControl: position P + velocity PID -> acceleration -> thrust vector.

    Setpoints per axis may be NaN (not controlled); every axis needs one finite entry. Outputs
    after :meth:`update`: ``thr_sp`` (normalised thrust vector, NED), ``acc_sp`` (m/s^2, NED, the
    controller's output acceleration setpoint that PX4 publishes) and ``vel_sp`` (m/s).
    """

    def __init__(self, params: dict[str, float]):
        self.configure(params)
        self.hover_thrust = params["MPC_THR_HOVER"]
        self.reset()

    def configure(self, p: dict[str, float]) -> None:
        self.kp_pos = (p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"])
        self.kp_vel = (p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"])
        self.ki_vel = (p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"])
        self.kd_vel = (p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"])
        self.vel_max_xy = p["MPC_XY_VEL_MAX"]
        self.vel_max_up = p["MPC_Z_VEL_MAX_UP"]
        self.vel_max_dn = p["MPC_Z_VEL_MAX_DN"]
        self.tilt_max = math.radians(p["MPC_TILTMAX_AIR"])
        self.thr_min = p["MPC_THR_MIN"]
        self.thr_max = p["MPC_THR_MAX"]
        self.thr_xy_margin = p["MPC_THR_XY_MARG"]

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]
        self.thr_sp = (0.0, 0.0, -self.hover_thrust)
        self.acc_sp = (0.0, 0.0, 0.0)
        self.vel_sp = (0.0, 0.0, 0.0)

    def update(self, pos, vel, vel_dot, pos_sp, vel_sp, acc_sp, dt: float) -> None:
        # Position P loop feeding the velocity setpoint (plus feed-forward).
        vsp = [NAN, NAN, NAN]
        for i in range(3):
            if _finite(pos_sp[i]):
                vsp[i] = self.kp_pos[i] * (pos_sp[i] - pos[i]) + (vel_sp[i] if _finite(vel_sp[i]) else 0.0)
            else:
                vsp[i] = vel_sp[i]
        if _finite(vsp[0]) and _finite(vsp[1]):
            n = math.hypot(vsp[0], vsp[1])
            if n > self.vel_max_xy:
                vsp[0] *= self.vel_max_xy / n
                vsp[1] *= self.vel_max_xy / n
        if _finite(vsp[2]):
            vsp[2] = min(max(vsp[2], -self.vel_max_up), self.vel_max_dn)

        # Velocity PID (derivative on the measured acceleration) adds to the acceleration.
        ve = [vsp[i] - vel[i] for i in range(3)]
        asp = [0.0, 0.0, 0.0]
        for i in range(3):
            ff = acc_sp[i] if _finite(acc_sp[i]) else 0.0
            if _finite(ve[i]):
                asp[i] = self.kp_vel[i] * ve[i] + self.vel_int[i] - self.kd_vel[i] * vel_dot[i] + ff
            else:
                asp[i] = ff  # a pure acceleration axis passes straight through
        self.vel_sp = (vsp[0], vsp[1], vsp[2])
        self.acc_sp = (asp[0], asp[1], asp[2])

        # Acceleration -> thrust vector: tilt limit and hover-thrust scaling.
        h = self.hover_thrust
        bz = [-asp[0], -asp[1], G - asp[2]]
        n = math.sqrt(bz[0] ** 2 + bz[1] ** 2 + bz[2] ** 2)
        bz = [bz[0] / n, bz[1] / n, bz[2] / n]
        # bz is the desired body z axis (down at hover); limitTilt against world down.
        cos_tilt = bz[2]
        if cos_tilt < math.cos(self.tilt_max):
            xy = math.hypot(bz[0], bz[1])
            s = math.sin(self.tilt_max) / xy
            bz = [bz[0] * s, bz[1] * s, math.cos(self.tilt_max)]
        thrust_ned_z = asp[2] * (h / G) - h
        collective = min(thrust_ned_z / bz[2], -self.thr_min)
        thr = [bz[0] * collective, bz[1] * collective, bz[2] * collective]

        # Vertical integrator anti-windup.
        if (thr[2] >= -self.thr_min and ve[2] >= 0.0) or (thr[2] <= -self.thr_max and ve[2] <= 0.0):
            ve[2] = 0.0
        # Prioritise vertical thrust, keeping a horizontal margin.
        txy = math.hypot(thr[0], thr[1])
        tmax2 = self.thr_max ** 2
        alloc_xy = min(txy, self.thr_xy_margin)
        thr[2] = max(thr[2], -math.sqrt(max(tmax2 - alloc_xy ** 2, 0.0)))
        txy_max2 = tmax2 - thr[2] ** 2
        txy_max = math.sqrt(txy_max2) if txy_max2 > 0.0 else 0.0
        if txy > txy_max:
            thr[0] *= txy_max / txy
            thr[1] *= txy_max / txy
        self.thr_sp = (thr[0], thr[1], thr[2])

        # Tracking anti-windup horizontally (Rundqwist 1990), as PX4.
        prod = (thr[0] * G / h, thr[1] * G / h)
        arw = 2.0 / self.kp_vel[0]
        if asp[0] ** 2 + asp[1] ** 2 > prod[0] ** 2 + prod[1] ** 2:
            lim = prod
        else:
            lim = (asp[0], asp[1])
        ve[0] -= arw * (asp[0] - lim[0])
        ve[1] -= arw * (asp[1] - lim[1])
        for i in range(3):
            if _finite(ve[i]):
                self.vel_int[i] += ve[i] * self.ki_vel[i] * dt
        self.vel_int[2] = max(-G, min(G, self.vel_int[2]))


class HoverThrustEstimator:
    """Zero-order hover-thrust EKF (PX4 mc_hover_thrust_estimator): state = hover thrust h.

    Measurement: upward specific acceleration a = g (T / h) - g from the normalised vertical
    thrust T; process noise HTE_HT_NOISE, innovation gate HTE_ACC_GATE; rejected innovations inflate the
    variance so the estimate re-converges after a mass change.
    """

    ACC_NOISE_MPS2 = 0.2  # vertical-acceleration noise incl. payload bounce (m/s^2)

    def __init__(self, params: dict[str, float]):
        self.configure(params)
        self.reset(params["MPC_THR_HOVER"])

    def configure(self, p: dict[str, float]) -> None:
        self.q = p["HTE_HT_NOISE"] ** 2
        self.gate = p["HTE_ACC_GATE"]
        self.p0 = p["HTE_HT_ERR_INIT"] ** 2

    def reset(self, h0: float) -> None:
        self.h = h0
        self.var = self.p0
        self.offset_lpf = 0.0

    def update(self, thrust_up: float, acc_up: float, dt: float) -> float:
        self.var += self.q * dt
        h = self.h
        pred = G * thrust_up / h - G
        H = -G * thrust_up / (h * h)
        S = H * self.var * H + self.ACC_NOISE_MPS2 ** 2
        innov = acc_up - pred
        ratio = innov * innov / (self.gate ** 2 * S)  # > 1: outside the gate
        self.offset_lpf += dt / (dt + 1.0) * (math.copysign(min(ratio, 1.0), innov) - self.offset_lpf)
        if ratio <= 1.0:
            K = self.var * H / S
            self.h = min(max(h + K * innov, 0.1), 0.9)
            self.var = max((1.0 - K * H) * self.var, 1e-8)
        elif abs(self.offset_lpf) > 0.2:
            # Innovations consistently one-sided and gated out: a real change (payload picked up
            # or dropped). Inflate the uncertainty so the estimate re-converges, as PX4's
            # bumpStateVariance does.
            self.var += 1e3 * self.q * dt
        return self.h


# --- attitude (250 Hz) and rate (500 Hz) control ----------------------------------------------

class AttitudeControl:
    """Quaternion P controller: q_e = q^-1 q_sp, omega_sp = 2 P sgn(q_e0) q_ev (seed eq. 5.1-5.2)."""

    def __init__(self, params: dict[str, float]):
        self.configure(params)

    def configure(self, p: dict[str, float]) -> None:
        self.kp = (p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"])
        self.rate_max = (math.radians(p["MC_ROLLRATE_MAX"]), math.radians(p["MC_PITCHRATE_MAX"]),
                         math.radians(p["MC_YAWRATE_MAX"]))

    def update(self, q, q_sp):
        qe = quat_mul(quat_conj(q), q_sp)
        s = 1.0 if qe[0] >= 0.0 else -1.0
        kp, m = self.kp, self.rate_max
        return (min(max(2.0 * kp[0] * s * qe[1], -m[0]), m[0]), min(max(2.0 * kp[1] * s * qe[2], -m[1]), m[1]),
                min(max(2.0 * kp[2] * s * qe[3], -m[2]), m[2]))


class LowPass2p:
    """PX4's math::LowPassFilter2p: a second-order Butterworth low-pass (bilinear transform with
    the cutoff pre-warped) at ``cutoff_hz`` for samples every ``dt_s``; started at its first
    sample's steady state. ``cutoff_hz`` <= 0 passes the samples through."""

    def __init__(self, cutoff_hz: float):
        self.cutoff_hz = cutoff_hz
        self._dt = None
        self._d = None

    def _design(self, dt_s: float) -> None:
        self._dt = dt_s
        ohm = math.tan(math.pi * self.cutoff_hz * dt_s)
        c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
        self._b0 = ohm * ohm / c
        self._a1 = 2.0 * (ohm * ohm - 1.0) / c
        self._a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c

    def reset(self) -> None:
        self._d = None

    def apply(self, sample: float, dt_s: float) -> float:
        if self.cutoff_hz <= 0.0 or self.cutoff_hz * dt_s >= 0.5:  # PX4: no filter at or past Nyquist
            return sample
        if dt_s != self._dt:
            self._design(dt_s)
        if self._d is None:
            self._d = sample / (4.0 * self._b0)  # b0 + b1 + b2 = 4 b0
            self._d2 = self._d
        d1, d2 = self._d, self._d2
        d0 = sample - d1 * self._a1 - d2 * self._a2
        self._d, self._d2 = d0, d1
        return self._b0 * (d0 + 2.0 * d1 + d2)


# PX4's IMU_GYRO_CUTOFF default in v1.12 (the release the shared ULog was flown with logs 30.0):
# the cutoff for a parameter table without IMU_GYRO_CUTOFF (swingdamp.sim.px4_params has it, off by default)
GYRO_CUTOFF_HZ = 30.0


class RateControl:
    """Body-rate PID per axis (PX4 RateControl): output normalised torque in [-1, 1].

    The rate it controls is the gyro's after PX4's low-pass at IMU_GYRO_CUTOFF (sensors/
    vehicle_angular_velocity: second-order Butterworth, :class:`LowPass2p`; the notch filters,
    off by default, are not modelled). Derivative on the measured rate, unfiltered by that
    low-pass as in PX4, then a first-order low-pass at IMU_DGYRO_CUTOFF; the integrator is
    clamped to the MC_*_INT_LIM limits and shrinks its gain for large errors as PX4 does.
    """

    def __init__(self, params: dict[str, float]):
        self.configure(params)
        self.reset()

    def configure(self, p: dict[str, float]) -> None:
        self.kp = (p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"])
        self.ki = (p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"])
        self.kd = (p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"])
        self.int_lim = (p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"])
        self.cutoff_hz = p["IMU_DGYRO_CUTOFF"]
        self.gyro_cutoff_hz = p.get("IMU_GYRO_CUTOFF", GYRO_CUTOFF_HZ)
        self.gyro_lp = [LowPass2p(self.gyro_cutoff_hz) for _ in range(3)]

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self.rate_prev = None
        self.dgyro = [0.0, 0.0, 0.0]
        for f in getattr(self, "gyro_lp", ()):
            f.reset()

    def update(self, rate_sp, rate, dt: float, landed: bool):
        # at 500 Hz the plant's hottest function: per-axis loop on locals, the same arithmetic
        prev = self.rate_prev
        if prev is None:
            prev = rate
        alpha = dt / (dt + 1.0 / (2.0 * math.pi * self.cutoff_hz)) if self.cutoff_hz > 0 else 1.0
        out = [0.0, 0.0, 0.0]
        dgyro, integral, lp = self.dgyro, self.integral, self.gyro_lp
        kp, ki, kd, int_lim = self.kp, self.ki, self.kd, self.int_lim
        for i in range(3):
            r = rate[i]
            d = dgyro[i]
            d += alpha * ((r - prev[i]) / dt - d)
            dgyro[i] = d
            err = rate_sp[i] - lp[i].apply(r, dt)
            # min(max(u, -1), 1) and max(0, f) written out: the builtins' calls were a third of this
            u = kp[i] * err + integral[i] - kd[i] * d
            u = -1.0 if -1.0 > u else u
            out[i] = 1.0 if 1.0 < u else u
            if not landed:
                f = 1.0 - (err / _INTEGRATOR_ERR_SCALE) ** 2
                f = f if f > 0.0 else 0.0
                lim = int_lim[i]
                v = integral[i] + f * ki[i] * err * dt
                v = -lim if -lim > v else v
                integral[i] = lim if lim < v else v
            else:
                integral[i] = 0.0
        self.rate_prev = rate
        return out


_INTEGRATOR_ERR_SCALE = math.radians(400.0)  # PX4: the integrator's gain shrinks as (err / 400 deg/s)^2


class Mixer:
    """Quad-X allocation: torques (N m, or PX4's normalised ones via :meth:`mix_normalized`) and
    collective thrust (normalised) -> rotor thrusts (N).

    Roll/pitch have priority: the collective is shifted, then roll/pitch scaled, to stay within
    [0, T_max] on every rotor; yaw takes what is left.
    """

    def __init__(self, arm_length_m: float, yaw_moment_per_thrust_m: float, max_thrust_n: float):
        a = arm_length_m / math.sqrt(2.0)
        self.tmax = max_thrust_n
        # PX4's normalised torque (the rate controller's output) in N m: its control allocation
        # scales the pseudo-inverse's roll/pitch columns to sqrt(|col|^2 / (n/2)) and yaw's to its
        # largest entry, so that on a quad X a unit roll or pitch torque moves each rotor by
        # +-sqrt(2)/2 of its range and a unit yaw torque by its whole range, whatever the size
        self.unit_torque = (2.0 * math.sqrt(2.0) * a * max_thrust_n, 2.0 * math.sqrt(2.0) * a * max_thrust_n,
                            4.0 * yaw_moment_per_thrust_m * max_thrust_n)
        # thrust per rotor for unit torque about each axis, with zero net thrust
        self.roll = [-ROTOR_Y[i] / (4 * a) for i in range(4)]
        self.pitch = [ROTOR_X[i] / (4 * a) for i in range(4)]
        self.yaw = [ROTOR_YAW[i] / (4 * yaw_moment_per_thrust_m) for i in range(4)]

    def mix_normalized(self, torque_norm, collective: float):
        """As :meth:`mix` for PX4's normalised torques (the rate controller's outputs, [-1, 1])."""
        k = self.unit_torque
        return self.mix((torque_norm[0] * k[0], torque_norm[1] * k[1], torque_norm[2] * k[2]), collective)

    def mix(self, torque, collective: float):
        tm = self.tmax
        base = collective * tm
        t0, t1, t2 = torque[0], torque[1], torque[2]
        roll, pitch, yaw = self.roll, self.pitch, self.yaw
        rp = [roll[0] * t0 + pitch[0] * t1, roll[1] * t0 + pitch[1] * t1,
              roll[2] * t0 + pitch[2] * t1, roll[3] * t0 + pitch[3] * t1]
        yw = [yaw[0] * t2, yaw[1] * t2, yaw[2] * t2, yaw[3] * t2]
        exact = [base + rp[0] + yw[0], base + rp[1] + yw[1], base + rp[2] + yw[2], base + rp[3] + yw[3]]
        if min(exact) >= 0.0 and max(exact) <= tm:
            return exact  # no saturation: the demanded torques and thrust exactly
        lo, hi = min(rp), max(rp)
        if hi - lo > tm:
            s = tm / (hi - lo)
            rp = [v * s for v in rp]
            lo, hi = lo * s, hi * s
        base = min(max(base, -lo), tm - hi)
        out = [base + rp[i] for i in range(4)]
        # scale yaw into the remaining headroom
        k = 1.0
        for i in range(4):
            if yw[i] > 1e-12:
                k = min(k, (tm - out[i]) / yw[i])
            elif yw[i] < -1e-12:
                k = min(k, out[i] / -yw[i])
        k = max(k, 0.0)
        return [min(max(out[i] + k * yw[i], 0.0), tm) for i in range(4)]
