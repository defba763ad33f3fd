"""Equations of motion of a quadrotor carrying a cable-suspended payload, and their integrator.

Pure functions compiled with numba (the plant must run >= 50x real time at 1 kHz physics).

State vector ``x`` (float64, length ``N_STATE``), world frame NED, body frame FRD:

====== ========================================================================
index  meaning
====== ========================================================================
0:3    vehicle position p (m, NED, from home; D = 0 is the ground)
3:6    vehicle velocity v (m/s, NED)
6:10   attitude quaternion q = (w, x, y, z), body FRD -> NED
10:13  body rates omega (rad/s, FRD)
13:17  rotor thrusts T_1..T_4 (N), PX4 quad-X numbering
17:20  unit vector r1 from the attachment point (vehicle CoM) to the first mass
20:23  its derivative dr1/dt (1/s)
23:26  unit vector r2 from the first mass to the second (double pendulum only)
26:29  dr2/dt (1/s)
====== ========================================================================

The cable is rigid and massless and attached at the vehicle's centre of mass, so the payload
exerts a force but no torque on the vehicle. Using the cable direction on the unit sphere avoids
any singularity at small angles; the tension is the Lagrange multiplier that keeps |r| = 1 and is
solved in closed form each evaluation. Cable damping is a force pair -(c/l) dr/dt on the mass and
+(c/l) dr/dt on the body it hangs from (torque c * angular rate, always dissipative).

Parameters are packed into one float64 array (indices ``P_*``) built by :func:`pack_params`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from swingdamp.sim.params import GRAVITY_MPS2, Scenario

# --- state layout ---------------------------------------------------------------------------
IX_POS, IX_VEL, IX_Q, IX_W, IX_MOTOR, IX_R1, IX_R1D, IX_R2, IX_R2D = 0, 3, 6, 10, 13, 17, 20, 23, 26
N_STATE = 29

# --- parameter layout -----------------------------------------------------------------------
(P_MQ, P_JX, P_JY, P_JZ, P_ARM, P_TAU_M, P_TMAX, P_KYAW, P_CDX, P_CDY, P_CDZ, P_RHO,
 P_KIND, P_M1, P_L1, P_C1, P_CDP1, P_M2, P_L2, P_C2, P_CDP2, P_G, P_CAPTIVE, P_GROUND) = range(24)
N_PARAM = 24

# Rotor geometry, PX4 quad X: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
# Columns: x (forward), y (right) as a multiple of arm/sqrt(2); yaw reaction sign.
ROTOR_X = np.array([1.0, -1.0, 1.0, -1.0])
ROTOR_Y = np.array([1.0, -1.0, -1.0, 1.0])
ROTOR_YAW = np.array([1.0, 1.0, -1.0, -1.0])

# --- auxiliary outputs of an evaluation (for IMU, telemetry and tests) -----------------------
AUX_ACC = 0  # 0:3 vehicle acceleration (m/s^2, NED)
AUX_T1 = 3  # cable tension at the vehicle (N)
AUX_T2 = 4  # tension in link 2 (N)
AUX_GROUNDED = 5  # 1 when the ground holds the vehicle
N_AUX = 6


def pack_params(scenario: Scenario) -> np.ndarray:
    """Pack a :class:`Scenario`'s physical parameters into the array the kernels read."""
    v, p = scenario.vehicle, scenario.payload
    P = np.zeros(N_PARAM)
    P[P_MQ] = v.mass_kg
    P[P_JX], P[P_JY], P[P_JZ] = v.inertia_kgm2
    P[P_ARM] = v.arm_length_m / math.sqrt(2.0)
    P[P_TAU_M] = v.motor_time_constant_s
    P[P_TMAX] = v.max_thrust_per_motor_n
    P[P_KYAW] = v.yaw_moment_per_thrust_m
    P[P_CDX], P[P_CDY], P[P_CDZ] = v.drag_area_m2
    P[P_RHO] = v.air_density_kgpm3
    P[P_KIND] = float(int(p.kind))
    P[P_M1], P[P_L1], P[P_C1], P[P_CDP1] = p.mass_kg, p.cable_length_m, p.cable_damping_nms, p.drag_area_m2
    P[P_M2], P[P_L2], P[P_C2], P[P_CDP2] = p.mass2_kg, p.length2_m, p.damping2_nms, p.drag_area_m2
    P[P_G] = GRAVITY_MPS2
    P[P_CAPTIVE] = 0.0  # 1: vehicle held at constant velocity (a test stand)
    P[P_GROUND] = 1.0  # 1: ground contact at D = 0 is modelled
    return P


def initial_state(scenario: Scenario) -> np.ndarray:
    """The state vector at t = 0: level (given yaw), motors idle, payload at the given angles."""
    x = np.zeros(N_STATE)
    ini = scenario.initial
    x[IX_POS:IX_POS + 3] = ini.position_m
    x[IX_VEL:IX_VEL + 3] = ini.velocity_mps
    x[IX_Q:IX_Q + 4] = (math.cos(ini.yaw_rad / 2), 0.0, 0.0, math.sin(ini.yaw_rad / 2))
    x[IX_R1:IX_R1 + 3] = unit_from_angles(*ini.payload_angles_rad)
    x[IX_R2:IX_R2 + 3] = unit_from_angles(*ini.payload_angles2_rad)
    return x


def unit_from_angles(theta_n: float, theta_e: float) -> np.ndarray:
    """Unit cable vector (NED) whose projected angles are (theta_N, theta_E), hanging down."""
    u = np.array([math.tan(theta_n), math.tan(theta_e), 1.0])
    return u / np.linalg.norm(u)


@njit(cache=True)
def projected_angles(r):
    """Projected swing angles (theta_N, theta_E) of a cable vector r (NED), in rad."""
    return math.atan2(r[0], r[2]), math.atan2(r[1], r[2])


@njit(cache=True)
def specific_force_body(q, acc, out):
    """The accelerometer's specific force R^T (a - g) in body FRD (m/s^2) of a vehicle with
    attitude q (w, x, y, z; body -> NED) and NED acceleration acc; written into out (3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    a0, a1, a2 = acc[0], acc[1], acc[2] - GRAVITY_MPS2
    out[0] = (1 - 2 * (y * y + z * z)) * a0 + 2 * (x * y + w * z) * a1 + 2 * (x * z - w * y) * a2
    out[1] = 2 * (x * y - w * z) * a0 + (1 - 2 * (x * x + z * z)) * a1 + 2 * (y * z + w * x) * a2
    out[2] = 2 * (x * z + w * y) * a0 + 2 * (y * z - w * x) * a1 + (1 - 2 * (x * x + y * y)) * a2


@njit(cache=True)
def quat_to_dcm(q, R):
    """Fill R (3x3) with the rotation body FRD -> NED of the unit quaternion q = (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True)
def _payload_drag(v, wind, cda, rho, out):
    """Quadratic drag (N) on a point mass moving at v (NED) in wind."""
    rx, ry, rz = v[0] - wind[0], v[1] - wind[1], v[2] - wind[2]
    s = math.sqrt(rx * rx + ry * ry + rz * rz)
    k = -0.5 * rho * cda * s
    out[0], out[1], out[2] = k * rx, k * ry, k * rz


@njit(cache=True)
def derivative(x, motor_cmd, wind, f_ext, P, dx, aux):
    """Time derivative of the state.

    Parameters
    ----------
    x : (N_STATE,) state, see module docstring.
    motor_cmd : (4,) commanded rotor thrusts (N), clipped to [0, T_max].
    wind : (3,) wind velocity (m/s, NED).
    f_ext : (3,) extra force on the vehicle (N, NED), for tests and disturbances.
    P : (N_PARAM,) packed parameters.
    dx : (N_STATE,) output, dx/dt.
    aux : (N_AUX,) output, acceleration, tensions, ground flag.
    """
    g = P[P_G]
    mq = P[P_MQ]
    R = np.empty((3, 3))
    q = x[IX_Q:IX_Q + 4]
    quat_to_dcm(q, R)
    T = x[IX_MOTOR:IX_MOTOR + 4]
    arm = P[P_ARM]
    kyaw = P[P_KYAW]

    # Rotor forces and torques (body FRD). Thrust acts along -z_body.
    t_sum = T[0] + T[1] + T[2] + T[3]
    tau_x = -arm * (T[0] * 1.0 + T[1] * -1.0 + T[2] * -1.0 + T[3] * 1.0)
    tau_y = arm * (T[0] * 1.0 + T[1] * -1.0 + T[2] * 1.0 + T[3] * -1.0)
    tau_z = kyaw * (T[0] + T[1] - T[2] - T[3])

    # Body drag against the air-relative velocity, anisotropic in the body frame.
    vx, vy, vz = x[IX_VEL] - wind[0], x[IX_VEL + 1] - wind[1], x[IX_VEL + 2] - wind[2]
    spd = math.sqrt(vx * vx + vy * vy + vz * vz)
    bx = R[0, 0] * vx + R[1, 0] * vy + R[2, 0] * vz
    by = R[0, 1] * vx + R[1, 1] * vy + R[2, 1] * vz
    bz = R[0, 2] * vx + R[1, 2] * vy + R[2, 2] * vz
    k = -0.5 * P[P_RHO] * spd
    fbx, fby, fbz = k * P[P_CDX] * bx, k * P[P_CDY] * by, k * P[P_CDZ] * bz - t_sum
    # Non-gravity force on the vehicle (N, NED): thrust + drag + external.
    fn = np.empty(3)
    for i in range(3):
        fn[i] = R[i, 0] * fbx + R[i, 1] * fby + R[i, 2] * fbz + f_ext[i]

    kind = int(P[P_KIND])
    r1 = x[IX_R1:IX_R1 + 3]
    r1d = x[IX_R1D:IX_R1D + 3]
    r2 = x[IX_R2:IX_R2 + 3]
    r2d = x[IX_R2D:IX_R2D + 3]
    l1, m1, c1 = P[P_L1], P[P_M1], P[P_C1]
    l2, m2, c2 = P[P_L2], P[P_M2], P[P_C2]

    # Cable damping reaction on the vehicle.
    if kind >= 1:
        for i in range(3):
            fn[i] += (c1 / l1) * r1d[i]

    # Acceleration of the vehicle without the cable tension, and whether it is held.
    a0 = np.empty(3)
    for i in range(3):
        a0[i] = fn[i] / mq
    a0[2] += g
    held = P[P_CAPTIVE] > 0.5
    grounded = False
    if not held and P[P_GROUND] > 0.5 and x[IX_POS + 2] >= 0.0:
        # Ground contact: the ground pushes back as long as the vehicle would move into it.
        total_m = mq
        if kind == 1:
            total_m += m1
        elif kind == 2:
            total_m += m1 + m2
        if fn[2] + total_m * g >= 0.0:
            grounded = True
    if held or grounded:
        a0[0] = 0.0
        a0[1] = 0.0
        a0[2] = 0.0
        iq = 0.0
    else:
        iq = 1.0 / mq

    tension1 = 0.0
    tension2 = 0.0
    d1 = np.zeros(3)
    d2 = np.zeros(3)
    vp1 = np.empty(3)
    if kind >= 1:
        for i in range(3):
            vp1[i] = x[IX_VEL + i] + l1 * r1d[i]
        _payload_drag(vp1, wind, P[P_CDP1], P[P_RHO], d1)
        for i in range(3):
            d1[i] -= (c1 / l1) * r1d[i]
    if kind == 1:
        r1d2 = r1d[0] * r1d[0] + r1d[1] * r1d[1] + r1d[2] * r1d[2]
        rhs = 0.0
        for i in range(3):
            rhs += r1[i] * (d1[i] / m1 - a0[i])
        rhs += r1[2] * g + l1 * r1d2
        tension1 = rhs / (1.0 / m1 + iq)
        for i in range(3):
            aq = a0[i] + iq * tension1 * r1[i]
            ap = d1[i] / m1 - tension1 * r1[i] / m1
            if i == 2:
                ap += g
            dx[IX_VEL + i] = aq
            dx[IX_R1D + i] = (ap - aq) / l1
    elif kind == 2:
        vp2 = np.empty(3)
        for i in range(3):
            vp2[i] = vp1[i] + l2 * r2d[i]
        _payload_drag(vp2, wind, P[P_CDP2], P[P_RHO], d2)
        for i in range(3):
            d2[i] -= (c2 / l2) * r2d[i]
            d1[i] += (c2 / l2) * r2d[i]
        c12 = r1[0] * r2[0] + r1[1] * r2[1] + r1[2] * r2[2]
        r1d2 = r1d[0] * r1d[0] + r1d[1] * r1d[1] + r1d[2] * r1d[2]
        r2d2 = r2d[0] * r2d[0] + r2d[1] * r2d[1] + r2d[2] * r2d[2]
        b1 = r1[2] * g + l1 * r1d2
        b2 = l2 * r2d2
        for i in range(3):
            b1 += r1[i] * (d1[i] / m1 - a0[i])
            b2 += r2[i] * (d2[i] / m2 - d1[i] / m1)
        a11 = 1.0 / m1 + iq
        a12 = -c12 / m1
        a22 = 1.0 / m1 + 1.0 / m2
        det = a11 * a22 - a12 * a12
        tension1 = (b1 * a22 - a12 * b2) / det
        tension2 = (a11 * b2 - a12 * b1) / det
        for i in range(3):
            aq = a0[i] + iq * tension1 * r1[i]
            a1 = (d1[i] - tension1 * r1[i] + tension2 * r2[i]) / m1
            a2 = (d2[i] - tension2 * r2[i]) / m2
            if i == 2:
                a1 += g
                a2 += g
            dx[IX_VEL + i] = aq
            dx[IX_R1D + i] = (a1 - aq) / l1
            dx[IX_R2D + i] = (a2 - a1) / l2
    else:
        for i in range(3):
            dx[IX_VEL + i] = a0[i]
    if kind < 1:
        for i in range(3):
            dx[IX_R1D + i] = 0.0
    if kind < 2:
        for i in range(3):
            dx[IX_R2D + i] = 0.0
    for i in range(3):
        dx[IX_POS + i] = x[IX_VEL + i]
        dx[IX_R1 + i] = r1d[i] if kind >= 1 else 0.0
        dx[IX_R2 + i] = r2d[i] if kind == 2 else 0.0

    # Attitude kinematics and rigid-body rotation.
    w0, w1, w2 = x[IX_W], x[IX_W + 1], x[IX_W + 2]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    dx[IX_Q] = 0.5 * (-qx * w0 - qy * w1 - qz * w2)
    dx[IX_Q + 1] = 0.5 * (qw * w0 + qy * w2 - qz * w1)
    dx[IX_Q + 2] = 0.5 * (qw * w1 - qx * w2 + qz * w0)
    dx[IX_Q + 3] = 0.5 * (qw * w2 + qx * w1 - qy * w0)
    jx, jy, jz = P[P_JX], P[P_JY], P[P_JZ]
    if grounded:
        dx[IX_W] = 0.0
        dx[IX_W + 1] = 0.0
        dx[IX_W + 2] = 0.0
    else:
        dx[IX_W] = (tau_x - (jz - jy) * w1 * w2) / jx
        dx[IX_W + 1] = (tau_y - (jx - jz) * w2 * w0) / jy
        dx[IX_W + 2] = (tau_z - (jy - jx) * w0 * w1) / jz

    # First-order rotor lag towards the (saturated) command.
    tmax = P[P_TMAX]
    tau_m = P[P_TAU_M]
    for i in range(4):
        c = min(max(motor_cmd[i], 0.0), tmax)
        dx[IX_MOTOR + i] = (c - T[i]) / tau_m

    for i in range(3):
        aux[AUX_ACC + i] = dx[IX_VEL + i]
    aux[AUX_T1] = tension1
    aux[AUX_T2] = tension2
    aux[AUX_GROUNDED] = 1.0 if grounded else 0.0


@njit(cache=True)
def _project(x, P):
    """Put the state back on its manifold: unit quaternion, unit cables, dr orthogonal to r."""
    n = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
    for i in range(4):
        x[IX_Q + i] /= n
    for base, dbase in ((IX_R1, IX_R1D), (IX_R2, IX_R2D)):
        n = math.sqrt(x[base] ** 2 + x[base + 1] ** 2 + x[base + 2] ** 2)
        for i in range(3):
            x[base + i] /= n
        d = x[base] * x[dbase] + x[base + 1] * x[dbase + 1] + x[base + 2] * x[dbase + 2]
        for i in range(3):
            x[dbase + i] -= d * x[base + i]
    if P[P_GROUND] > 0.5 and P[P_CAPTIVE] < 0.5 and x[IX_POS + 2] > 0.0:
        x[IX_POS + 2] = 0.0
        if x[IX_VEL + 2] > 0.0:
            x[IX_VEL + 2] = 0.0


@njit(cache=True)
def rk4_steps(x, motor_cmd, wind, f_ext, P, dt, n, aux):
    """Advance x in place by n classical RK4 steps of dt seconds; aux gets the last evaluation."""
    k1 = np.empty(N_STATE)
    k2 = np.empty(N_STATE)
    k3 = np.empty(N_STATE)
    k4 = np.empty(N_STATE)
    xt = np.empty(N_STATE)
    scratch = np.empty(N_AUX)
    for _ in range(n):
        derivative(x, motor_cmd, wind, f_ext, P, k1, aux)
        for i in range(N_STATE):
            xt[i] = x[i] + 0.5 * dt * k1[i]
        derivative(xt, motor_cmd, wind, f_ext, P, k2, scratch)
        for i in range(N_STATE):
            xt[i] = x[i] + 0.5 * dt * k2[i]
        derivative(xt, motor_cmd, wind, f_ext, P, k3, scratch)
        for i in range(N_STATE):
            xt[i] = x[i] + dt * k3[i]
        derivative(xt, motor_cmd, wind, f_ext, P, k4, scratch)
        for i in range(N_STATE):
            x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        _project(x, P)
        if aux[AUX_GROUNDED] > 0.5:
            # Resting on the ground: no sliding, no rotation.
            for i in range(3):
                x[IX_VEL + i] = 0.0
                x[IX_W + i] = 0.0


@njit(cache=True)
def mechanical_energy(x, P):
    """Kinetic + gravitational potential energy (J) of vehicle and payload (NED: -m g p_D)."""
    g = P[P_G]
    mq = P[P_MQ]
    v = x[IX_VEL:IX_VEL + 3]
    w = x[IX_W:IX_W + 3]
    e = 0.5 * mq * (v[0] ** 2 + v[1] ** 2 + v[2] ** 2) - mq * g * x[IX_POS + 2]
    e += 0.5 * (P[P_JX] * w[0] ** 2 + P[P_JY] * w[1] ** 2 + P[P_JZ] * w[2] ** 2)
    kind = int(P[P_KIND])
    if kind >= 1:
        l1, m1 = P[P_L1], P[P_M1]
        v1 = v + l1 * x[IX_R1D:IX_R1D + 3]
        p1 = x[IX_POS + 2] + l1 * x[IX_R1 + 2]
        e += 0.5 * m1 * (v1[0] ** 2 + v1[1] ** 2 + v1[2] ** 2) - m1 * g * p1
        if kind == 2:
            l2, m2 = P[P_L2], P[P_M2]
            v2 = v1 + l2 * x[IX_R2D:IX_R2D + 3]
            p2 = p1 + l2 * x[IX_R2 + 2]
            e += 0.5 * m2 * (v2[0] ** 2 + v2[1] ** 2 + v2[2] ** 2) - m2 * g * p2
    return e
