"""The cable's direction from one accelerometer sample (the static inversion the swing
estimator, :mod:`swingdamp.control.swing_estimator`, and the sensorless identification,
:mod:`swingdamp.fit.sensorless`, both rest on).

The accelerometer measures the specific force f = (F_thrust + F_cable + F_drag) / m_Q in body
FRD; the thrust acts along body z, so the body x and y components carry only the cable and the
drag: f_xy = (T_c / m_Q) r_xy - (c / m_Q) v_xy - (c2 / m_Q) |v| v_xy (T_c ~ m_p g), with r the
unit vector from the vehicle to the payload. Inverted: r_xy = (m_Q / (m_p g)) (f_xy + (c + c2 |v|)
v_xy / m_Q), r_z = sqrt(1 - |r_xy|^2); rotated to NED with the attitude (ZYX Euler, rad), r gives
the projected swing angles theta_N = atan2(r_N, r_D), theta_E = atan2(r_E, r_D).
"""

from __future__ import annotations

import math

import numpy as np


def body_to_ned(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation body FRD -> NED of ZYX Euler angles (rad)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), \
        math.sin(yaw)
    return np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                     [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                     [-sp, sr * cp, cr * cp]])


def cable_angles(f_frd, rpy, v_ned, force_scale: tuple[float, float], drag: tuple[float, float],
                 quadratic_drag: tuple[float, float] = (0.0, 0.0)) -> tuple:
    """(theta_N, theta_E) in rad from one accelerometer sample (the static inversion above);
    ``force_scale`` = m_Q / (m_p g) per body axis (s^2/m), ``drag`` = c / m_Q per body axis (1/s),
    ``quadratic_drag`` = c2 / m_Q per body axis (1/m), the drag c2 |v| v_b. Per tick, so in
    plain floats: :func:`body_to_ned`'s matrix, element by element (a 3 x 3 numpy product costs
    more than the arithmetic)."""
    roll, pitch, yaw = rpy[0], rpy[1], rpy[2]
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), \
        math.sin(yaw)
    r00, r01, r02 = cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy
    r10, r11, r12 = cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy
    r20, r21, r22 = -sp, sr * cp, cr * cp
    vn, ve, vd = float(v_ned[0]), float(v_ned[1]), float(v_ned[2])
    vb0 = r00 * vn + r10 * ve + r20 * vd  # v_b = R^T v
    vb1 = r01 * vn + r11 * ve + r21 * vd
    vb2 = r02 * vn + r12 * ve + r22 * vd
    speed = math.sqrt(vb0 * vb0 + vb1 * vb1 + vb2 * vb2)
    rx = force_scale[0] * (f_frd[0] + (drag[0] + quadratic_drag[0] * speed) * vb0)
    ry = force_scale[1] * (f_frd[1] + (drag[1] + quadratic_drag[1] * speed) * vb1)
    h2 = rx * rx + ry * ry
    if h2 > 0.98:  # beyond 80 deg: not a hanging payload (a jolt, a touchdown); cap the direction
        rx, ry = rx * math.sqrt(0.98 / h2), ry * math.sqrt(0.98 / h2)
        h2 = 0.98
    rz = math.sqrt(1.0 - h2)
    return (math.atan2(r00 * rx + r01 * ry + r02 * rz, r20 * rx + r21 * ry + r22 * rz),
            math.atan2(r10 * rx + r11 * ry + r12 * rz, r20 * rx + r21 * ry + r22 * rz))


def thrust_line_angles(rpy) -> tuple[float, float]:
    """(theta_N, theta_E) in rad of the body z axis: where :func:`cable_angles` puts a cable that
    pulls nothing across the thrust (no payload: the pseudo-measurement is the vehicle's tilt)."""
    roll, pitch, yaw = rpy[0], rpy[1], rpy[2]  # the third column of body_to_ned, without the matrix (per tick)
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), \
        math.sin(yaw)
    z_d = cr * cp
    return math.atan2(cr * sp * cy + sr * sy, z_d), math.atan2(cr * sp * sy - sr * cy, z_d)
