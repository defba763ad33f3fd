"""Swing angles from the payload's own position (``payload_angles = "position:SYSID"``, issue 30):
a payload that reports as its own MAVLink system (ArduPilot SITL's slung payload, sysid 2,
component 35; a payload with its own GPS) sends GLOBAL_POSITION_INT at about 10 Hz. Pure
numerics, no I/O.

The angles follow from the payload's position relative to the vehicle's at the payload's
``time_boot_ms`` (the vehicle's own GLOBAL_POSITION_INTs interpolated there): r = p - q in NED,
theta_N = atan2(r_N, r_D), theta_E = atan2(r_E, r_D) (the plant's and the sensor's convention),
their rates from the relative velocity. Between two reports (the control ticks come at 1/Ts,
about three times as often) :class:`PendulumFill` carries the last fix forward with the
pendulum the grey box identifies, theta'' = -(g theta + a) / l per axis, with the line length l
measured by the fix itself and the vehicle's acceleration setpoint a as its input; it fills
for at most ``FILL_MAX_S`` after a fix, so a payload that stops reporting is stale for the
controllers within their ``max_measurement_age_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_371_000.0  # the flat-earth radius of sim/px4_protocol.py's geodetic()
G = 9.80665
FILL_MAX_S = 0.35  # a fix is carried forward this long (vehicle s): 3.5 report periods at 10 Hz
FILL_STEP_S = 0.005  # the integration step of the fill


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


def interpolate(history, t_s: float) -> GlobalFix | None:
    """The vehicle's fix at ``t_s`` from its recent fixes (oldest first): linear between the two
    around it, carried by its velocity past the newest (at most 0.2 s), None when there is none."""
    if not history:
        return None
    newest = history[-1]
    if t_s >= newest.t_s:
        dt = t_s - newest.t_s
        if dt > 0.2:
            return None
        return _moved(newest, dt)
    after = None
    for f in reversed(history):
        if f.t_s <= t_s:
            if after is None or after.t_s <= f.t_s:
                return f
            w = (t_s - f.t_s) / (after.t_s - f.t_s)
            return GlobalFix(t_s, f.lat_deg + w * (after.lat_deg - f.lat_deg), f.lon_deg + w * (after.lon_deg - f.lon_deg),
                             f.alt_m + w * (after.alt_m - f.alt_m),
                             tuple(x + w * (y - x) for x, y in zip(f.vel_ned, after.vel_ned)))
        after = f
    return None  # older than every fix kept


def _moved(f: GlobalFix, dt: float) -> GlobalFix:
    vn, ve, vd = f.vel_ned
    dlat = math.degrees(vn * dt / EARTH_RADIUS_M)
    dlon = math.degrees(ve * dt / (EARTH_RADIUS_M * math.cos(math.radians(f.lat_deg))))
    return GlobalFix(f.t_s + dt, f.lat_deg + dlat, f.lon_deg + dlon, f.alt_m - vd * dt, f.vel_ned)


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
    """The swing between reports: the latest :class:`SwingFix` carried forward by the linear
    pendulum driven by the vehicle's acceleration (module docstring)."""

    def __init__(self) -> None:
        self.fix: SwingFix | None = None
        self._t = math.nan
        self._x: list[list[float]] = []  # per axis [theta, theta_dot] at self._t

    def update(self, fix: SwingFix) -> None:
        self.fix = fix
        self._t = fix.t_s
        self._x = [[fix.angles[0], fix.rates[0]], [fix.angles[1], fix.rates[1]]]

    def at(self, t_s: float, acc_ne) -> tuple[tuple[float, float], float] | None:
        """((theta_N, theta_E), the time they are for) at vehicle time ``t_s``: the fix itself up
        to its own time, carried forward within FILL_MAX_S of it; None before any fix or past that."""
        fix = self.fix
        if fix is None:
            return None
        if t_s <= fix.t_s + 1e-9:
            return fix.angles, fix.t_s
        if t_s - fix.t_s > FILL_MAX_S:
            return None
        a = [a if math.isfinite(a) else 0.0 for a in acc_ne[:2]]
        w2 = G / fix.length_m
        while self._t < t_s - 1e-9:  # semi-implicit Euler, the acceleration held over the step
            h = min(FILL_STEP_S, t_s - self._t)
            for x, ax in zip(self._x, a):
                x[1] += h * (-w2 * x[0] - ax / fix.length_m)
                x[0] += h * x[1]
            self._t += h
        return (self._x[0][0], self._x[1][0]), t_s


__all__ = ["FILL_MAX_S", "GlobalFix", "PendulumFill", "SwingFix", "interpolate", "ned_offset", "swing_fix"]
