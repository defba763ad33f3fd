"""Swing angles from the payload's own position (``payload_angles = "position:SYSID"``, issue 30):
a payload that reports as its own MAVLink system (ArduPilot SITL's slung payload, sysid 2,
component 35; a payload with its own GPS) sends GLOBAL_POSITION_INT at about 10 Hz. Pure
numerics, no I/O.

The angles follow from the payload's position relative to the vehicle's at the payload's
``time_boot_ms`` (a line through the vehicle's own GLOBAL_POSITION_INTs within ``SMOOTH_S`` of it): r = p - q in NED,
theta_N = atan2(r_N, r_D), theta_E = atan2(r_E, r_D) (the plant's and the sensor's convention),
their rates from the relative velocity. Between two reports (the control ticks come at 1/Ts,
about three times as often) :class:`PendulumFill`, a Kalman filter on the pendulum the grey box
identifies, theta'' = -(g theta + a) / l per axis (the line length l measured by the reports,
the vehicle's acceleration a as its input: from its accelerometer and attitude, its setpoint
without them), corrects with each report and carries the
estimate to every tick; it fills for at most ``FILL_MAX_S`` after a report, so a payload that
stops reporting is stale for the controllers within their ``max_measurement_age_s``.

The two positions come from different estimators (the payload's GPS, or SITL's truth; the
vehicle's EKF), each with its own lag. A vehicle position that lags the payload's by d reads as a
false swing of d v / l (v the vehicle's speed, l the line): 1.5 deg per m/s for SITL's 26 ms on a
1 m line. The plan's ``flight.payload_position_offset_s`` (d, s; positive when the vehicle's
position is the later one) compares the payload's report of t with the vehicle's position of
t + d (:func:`interpolate` there; past the vehicle's newest fix by its velocity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_371_000.0  # the flat-earth radius of src/swingdamp/sim/px4_protocol.py's geodetic()
G = 9.80665
FILL_MAX_S = 0.35  # a fix is carried forward this long (vehicle s): 3.5 report periods at 10 Hz
FILL_STEP_S = 0.005  # the integration step of the fill
SMOOTH_S = 0.1  # the vehicle's fixes within this of a payload report make its position then (a line through them)
POSITION_SD_M = 0.02  # what the filter assumes of a reported position's noise (each of vehicle and payload)
VELOCITY_SD_MPS = 0.03  # and of a reported velocity's (cm/s resolution, the vehicle's estimate)
ACC_SD_MPS2 = 0.3  # the acceleration the pendulum model leaves out (the accelerometer's noise and vibration, drag)


@dataclass(frozen=True)
class GlobalFix:
    """One GLOBAL_POSITION_INT in SI: vehicle time (s), lat/lon (deg), altitude AMSL (m), NED velocity (m/s)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned: tuple

    @classmethod
    def of(cls, msg) -> "GlobalFix":
        return cls(msg.time_boot_ms / 1000.0, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt / 1000.0,
                   (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0))


def ned_offset(a: GlobalFix, b: GlobalFix) -> tuple[float, float, float]:
    """b's position relative to a's, NED metres (flat earth about a)."""
    n = math.radians(b.lat_deg - a.lat_deg) * EARTH_RADIUS_M
    e = math.radians(b.lon_deg - a.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(a.lat_deg))
    return n, e, a.alt_m - b.alt_m


def interpolate(history, t_s: float, span_s: float = SMOOTH_S) -> GlobalFix | None:
    """The vehicle's fix at ``t_s`` from its recent fixes (oldest first): a least-squares line
    in time through those within ``span_s`` of it (each coordinate; the velocity averaged), so
    that a white noise on each fix is averaged down; carried by the newest fix's velocity past
    it (at most 0.2 s); None when there is none near."""
    if not history:
        return None
    newest = history[-1]
    if t_s - newest.t_s > 0.2 or t_s < history[0].t_s - 1e-9:
        return None
    near = [f for f in history if abs(f.t_s - t_s) <= span_s]
    if len(near) < 3:
        return _moved(newest, t_s - newest.t_s) if t_s >= newest.t_s else min(history, key=lambda f: abs(f.t_s - t_s))
    n = len(near)
    tm = sum(f.t_s for f in near) / n
    stt = sum((f.t_s - tm) ** 2 for f in near)

    def at(values):
        mean = sum(values) / n
        if stt <= 0.0:
            return mean
        slope = sum((f.t_s - tm) * (v - mean) for f, v in zip(near, values)) / stt
        return mean + slope * (t_s - tm)
    lat0 = near[0].lat_deg
    lon0 = near[0].lon_deg
    lat = lat0 + at([f.lat_deg - lat0 for f in near])  # offsets: a degree's float has no room for 1e-9 sums
    lon = lon0 + at([f.lon_deg - lon0 for f in near])
    vel = tuple(sum(f.vel_ned[i] for f in near) / n for i in range(3))
    return GlobalFix(t_s, lat, lon, at([f.alt_m for f in near]), vel)


def _moved(f: GlobalFix, dt: float) -> GlobalFix:
    vn, ve, vd = f.vel_ned
    dlat = math.degrees(vn * dt / EARTH_RADIUS_M)
    dlon = math.degrees(ve * dt / (EARTH_RADIUS_M * math.cos(math.radians(f.lat_deg))))
    return GlobalFix(f.t_s + dt, f.lat_deg + dlat, f.lon_deg + dlon, f.alt_m - vd * dt, f.vel_ned)


def acceleration_ned(f_frd, rpy) -> tuple[float, float, float]:
    """The NED acceleration (m/s^2) of a vehicle whose accelerometer reads the specific force
    ``f_frd`` (body FRD) at attitude ``rpy`` (roll, pitch, yaw; ZYX): R f + g e_D."""
    cr, sr, cp, sp = math.cos(rpy[0]), math.sin(rpy[0]), math.cos(rpy[1]), math.sin(rpy[1])
    cy, sy = math.cos(rpy[2]), math.sin(rpy[2])
    fx, fy, fz = f_frd
    n = cp * cy * fx + (sr * sp * cy - cr * sy) * fy + (cr * sp * cy + sr * sy) * fz
    e = cp * sy * fx + (sr * sp * sy + cr * cy) * fy + (cr * sp * sy - sr * cy) * fz
    d = -sp * fx + sr * cp * fy + cr * cp * fz
    return n, e, d + G


@dataclass(frozen=True)
class SwingFix:
    """The swing at one payload report: angles (rad), their rates (rad/s), the line length (m)."""

    t_s: float
    angles: tuple
    rates: tuple
    length_m: float


def swing_fix(vehicle: GlobalFix, payload: GlobalFix) -> SwingFix | None:
    """The swing from the payload's fix and the vehicle's at the same time; None when the payload
    is not below the vehicle (on the ground beside it, or the line slack above it)."""
    rn, re_, rd = ned_offset(vehicle, payload)
    if rd <= 0.05:
        return None
    vn, ve, vd = (p - v for p, v in zip(payload.vel_ned, vehicle.vel_ned))
    angles = (math.atan2(rn, rd), math.atan2(re_, rd))
    # d/dt atan2(r_x, r_d) = (v_x r_d - r_x v_d) / (r_x^2 + r_d^2)
    rates = ((vn * rd - rn * vd) / (rn * rn + rd * rd), (ve * rd - re_ * vd) / (re_ * re_ + rd * rd))
    return SwingFix(payload.t_s, angles, rates, math.sqrt(rn * rn + re_ * re_ + rd * rd))


class PendulumFill:
    """The swing between and across reports: per axis a Kalman filter on the linear pendulum
    theta'' = -(g theta + a) / l (state [theta, theta_dot], the vehicle's acceleration a
    as its input), corrected by each report's angle and rate and carried forward to every tick.
    The reports' noise is a position's (``POSITION_SD_M`` on the vehicle and on the payload: a
    GPS or an EKF, and the 1e-7 deg / 1 cm of GLOBAL_POSITION_INT) and the model's what the
    pendulum leaves out (the cable's pull on the vehicle, the autopilot's tracking: ``ACC_SD_MPS2``
    of unmodelled acceleration); the line length is the reports' running mean."""

    def __init__(self) -> None:
        self.fix: SwingFix | None = None
        self.length_m = math.nan
        self._t = math.nan  # the time of the filter's state (the latest report)
        self._x: list[list[float]] = []  # per axis [theta, theta_dot] at self._t
        self._p: list[list[float]] = []  # per axis [P00, P01, P11]

    def reset(self) -> None:
        self.__init__()

    def update(self, fix: SwingFix, acc_ne=(0.0, 0.0)) -> None:
        """Correct with one report (predicted to its time first)."""
        l = fix.length_m if not math.isfinite(self.length_m) else self.length_m + 0.1 * (fix.length_m - self.length_m)
        self.length_m = l
        r_theta = (math.sqrt(2.0) * POSITION_SD_M / l) ** 2
        r_rate = (math.sqrt(2.0) * VELOCITY_SD_MPS / l) ** 2
        if self.fix is None or fix.t_s - self._t > FILL_MAX_S or fix.t_s < self._t:
            self._x = [[fix.angles[i], fix.rates[i]] for i in range(2)]
            self._p = [[r_theta, 0.0, r_rate] for _ in range(2)]
        else:
            self._x, self._p = self._predict(self._x, self._p, fix.t_s - self._t, acc_ne)
            for i in range(2):
                x, (p00, p01, p11) = self._x[i], self._p[i]
                # two scalar updates: the angle, then the rate
                k0, k1 = p00 / (p00 + r_theta), p01 / (p00 + r_theta)
                nu = fix.angles[i] - x[0]
                x[0] += k0 * nu
                x[1] += k1 * nu
                p00, p01, p11 = (1 - k0) * p00, (1 - k0) * p01, p11 - k1 * p01
                k0, k1 = p01 / (p11 + r_rate), p11 / (p11 + r_rate)
                nu = fix.rates[i] - x[1]
                x[0] += k0 * nu
                x[1] += k1 * nu
                p00, p01, p11 = p00 - k0 * p01, (1 - k1) * p01, (1 - k1) * p11
                self._p[i] = [p00, p01, p11]
        self.fix = fix
        self._t = fix.t_s

    def _predict(self, xs, ps, dt: float, acc_ne):
        a = [v if math.isfinite(v) else 0.0 for v in acc_ne[:2]]
        l = self.length_m
        w2 = G / l
        q = (ACC_SD_MPS2 / l) ** 2
        xs = [list(x) for x in xs]
        ps = [list(p) for p in ps]
        t = 0.0
        while t < dt - 1e-9:  # semi-implicit Euler, the acceleration held over the step
            h = min(FILL_STEP_S, dt - t)
            for x, p, ax in zip(xs, ps, a):
                x[1] += h * (-w2 * x[0] - ax / l)
                x[0] += h * x[1]
                # P <- A P A^T + Q h with A = [[1 - w2 h^2, h], [-w2 h, 1]] (the same step)
                a00, a01, a10 = 1.0 - w2 * h * h, h, -w2 * h
                p00, p01, p11 = p
                n00 = a00 * a00 * p00 + 2 * a00 * a01 * p01 + a01 * a01 * p11
                n01 = a00 * a10 * p00 + (a00 + a01 * a10) * p01 + a01 * p11
                n11 = a10 * a10 * p00 + 2 * a10 * p01 + p11 + q * h
                p[0], p[1], p[2] = n00, n01, n11
            t += h
        return xs, ps

    def at(self, t_s: float, acc_ne) -> tuple[tuple[float, float], float] | None:
        """((theta_N, theta_E), the time they are for) at vehicle time ``t_s``: the filter's
        estimate carried forward within FILL_MAX_S of the latest report; None before any report
        or past that."""
        fix = self.fix
        if fix is None or t_s - self._t > FILL_MAX_S:
            return None
        if t_s <= self._t + 1e-9:
            return (self._x[0][0], self._x[1][0]), self._t
        xs, _ = self._predict(self._x, self._p, t_s - self._t, acc_ne)
        return (xs[0][0], xs[1][0]), t_s


__all__ = ["FILL_MAX_S", "GlobalFix", "PendulumFill", "SwingFix", "interpolate", "ned_offset", "swing_fix"]
