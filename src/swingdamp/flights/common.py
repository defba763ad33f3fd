"""Pieces every flight stage uses: safety checks, PX4 gain overrides, log rows, progress."""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass

from swingdamp.plan.flight_plan import SafetyLimits
from swingdamp.link.px4 import Setpoint
from swingdamp.link.session import LinkLost, Sample, TakenOver, VehicleError
from swingdamp.link.vehicle import Vehicle


class SafetyAbort(VehicleError):
    """A safety limit of the plan was crossed; the stage holds and lands."""


class UserAbort(VehicleError):
    """The pilot asked to stop (Ctrl-C); the stage holds and lands."""


class AbortRequest(asyncio.Event):
    """Set to stop the mission (hold, then land); ``reason`` says who asked (the pilot's Ctrl-C,
    a ground station's ``abort`` over MQTT)."""

    def __init__(self) -> None:
        super().__init__()
        self.reason = "stopped by the pilot"

    def request(self, reason: str) -> None:
        if not self.is_set():
            self.reason = reason
            self.set()


def is_paused(pause: asyncio.Event | None) -> bool:
    """The step schedule is paused (set by a ground station's ``pause``, cleared by ``resume``)."""
    return pause is not None and pause.is_set()


class ControllerFailure(VehicleError):
    """A damping controller gave a non-finite setpoint or lacked a fresh measurement: the
    autopilot's velocity hold takes over, then the vehicle holds and lands."""


@dataclass(frozen=True)
class Progress:
    stage: str
    step: int  # 1-based, 0 while settling
    steps: int
    t_s: float  # vehicle time
    v_sp: tuple  # commanded (v_N, v_E) m/s, or NaN
    velocity: tuple  # (v_N, v_E) m/s
    swing_deg: tuple  # (theta_N, theta_E) in degrees
    mode: str = ""  # the autopilot's flight mode


class SafetyMonitor:
    """Checks each tick against the plan's limits (pure).

    Geofence: horizontal distance from ``origin``; altitude band above home; overspeed when the
    horizontal speed exceeds 1.5 x the limit (the PID may overshoot a legal step a little);
    payload swing beyond ``max_swing_deg`` (a controller gone unstable, or a snagged payload).
    """

    def __init__(self, limits: SafetyLimits, origin_ne: tuple[float, float], home_d: float = 0.0):
        self.limits = limits
        self.origin = origin_ne
        self.home_d = home_d

    def check(self, s: Sample) -> str | None:
        lim = self.limits
        n, e, d = s.position_ned
        dist = math.hypot(n - self.origin[0], e - self.origin[1])
        if dist > lim.geofence_radius_m:
            return f"geofence: {dist:.1f} m from the start (limit {lim.geofence_radius_m} m)"
        alt = self.home_d - d
        if not lim.altitude_min_m - 0.5 <= alt <= lim.altitude_max_m:
            return f"altitude {alt:.2f} m outside [{lim.altitude_min_m}, {lim.altitude_max_m}] m"
        speed = math.hypot(s.velocity_ned[0], s.velocity_ned[1])
        if speed > 1.5 * lim.max_horizontal_speed_mps:
            return f"horizontal speed {speed:.2f} m/s above 1.5 x {lim.max_horizontal_speed_mps} m/s"
        swing = max((abs(a) for a in s.payload_angles if a == a), default=0.0)
        if math.degrees(swing) > lim.max_swing_deg:
            return f"payload swing {math.degrees(swing):.1f} deg above {lim.max_swing_deg} deg"
        if not s.armed:
            return "the vehicle disarmed"
        return None


def stop_reason(abort, monitor: SafetyMonitor, s: Sample, label: str = "") -> VehicleError | None:
    """The reason to stop at this tick (the pilot's Ctrl-C or a crossed safety limit), if any."""
    if abort.is_set():
        return UserAbort(getattr(abort, "reason", "stopped by the pilot"))
    reason = monitor.check(s)
    if reason is not None:
        return SafetyAbort(f"safety{label}: {reason}")
    return None


async def autopilot_param_name(vehicle: Vehicle, name: str) -> str:
    """The autopilot's name for the plan's parameter ``name`` (PX4's names, or the autopilot's
    own): the session's dialect gives the candidates (ArduPilot: PSC_VELXY_P, then master's
    PSC_NE_VEL_P), and the first the autopilot answers is it."""
    session = getattr(vehicle, "session", None)
    try:
        names = session.dialect.param_names(name) if session is not None else (name,)
    except ValueError as exc:
        raise VehicleError(str(exc)) from None
    for candidate in names[:-1]:
        try:
            await vehicle.param.get(candidate)
            return candidate
        except (LinkLost, TakenOver):
            raise
        except VehicleError:
            continue
    return names[-1]


@contextlib.asynccontextmanager
async def gain_overrides(vehicle: Vehicle, gains, report=lambda msg: None):
    """Apply parameter overrides with PARAM_SET and restore the old values afterwards; names as
    the plan gives them (PX4's), translated for the autopilot (:func:`autopilot_param_name`)."""
    old = []
    try:
        for name, value in gains:
            name = await autopilot_param_name(vehicle, name)
            before = await vehicle.param.get(name)
            old.append((name, before))
            await vehicle.param.set(name, value)
            report(f"set {name} = {value:g} (was {before:g})")
        yield old
    finally:
        restore = old[::-1]
        for i, (name, value) in enumerate(restore):
            try:
                await vehicle.param.set(name, value)
                report(f"restored {name} = {value:g}")
            except TakenOver:  # the vehicle is someone else's: no PARAM_SET either; the operator restores them
                note = ("the vehicle was taken over, so the identification gains were not restored: set "
                        + ", ".join(f"{n} = {v:g}" for n, v in restore[i:]) + " (e.g. in QGroundControl)")
                report(note)
                getattr(vehicle, "warnings", []).append(note)
                break
            except VehicleError as exc:
                report(f"could not restore {name} = {value:g}: {exc}")


def log_row(s: Sample, sp: Setpoint, stage: str, step: int, **extra) -> dict:
    row = {
        "t": s.t_s, "t_meas": s.t_meas_s, "v_n": s.velocity_ned[0], "v_e": s.velocity_ned[1], "v_d": s.velocity_ned[2],
        "p_n": s.position_ned[0], "p_e": s.position_ned[1], "p_d": s.position_ned[2],
        "theta_n": s.payload_angles[0], "theta_e": s.payload_angles[1],
        "a_n_sp": s.acc_sp_ned[0], "a_e_sp": s.acc_sp_ned[1], "a_d_sp": s.acc_sp_ned[2],
        "sp_v_n": sp.vel[0], "sp_v_e": sp.vel[1], "sp_a_n": sp.acc[0], "sp_a_e": sp.acc[1], "sp_p_d": sp.pos[2],
        "thrust": s.thrust, "roll": s.attitude_rpy[0], "pitch": s.attitude_rpy[1], "yaw": s.attitude_rpy[2],
        "f_x": s.specific_force[0], "f_y": s.specific_force[1], "f_z": s.specific_force[2],
        "mode": s.mode, "stage": stage, "step": step, "filled": int(s.filled),
    }
    row.update(extra)
    return row


def progress_of(stage: str, s: Sample, sp: Setpoint, step: int, steps: int) -> Progress:
    deg = math.degrees
    return Progress(stage, step, steps, s.t_s, (sp.vel[0], sp.vel[1]), s.velocity_ned[:2],
                    (deg(s.payload_angles[0]), deg(s.payload_angles[1])), str(s.mode))


async def land_after(vehicle: Vehicle, report, failing: bool) -> None:
    """Land and wait for the disarm: the end of every flight, also on its failure path. When
    the flight is already failing (``failing``) a landing problem is reported, not raised, so
    that the first cause stays the one the pilot sees; with the link lost PX4's failsafe has
    the vehicle."""
    task = asyncio.current_task()
    if task is not None and task.cancelling():  # the pilot's second Ctrl-C: quit at once
        return
    if vehicle.session.takeover is not None:  # someone else has the vehicle: no Hold, no Land
        report("not landing: the vehicle is no longer the companion's")
        if not failing:
            vehicle.session.check()
        return
    report("holding, then landing")
    try:
        await vehicle.action.land(wait=True)
        report("landed and disarmed")
    except LinkLost as exc:
        if not failing:
            raise
        report(f"cannot land ({exc}): the autopilot's failsafe takes over")
    except VehicleError as exc:
        if not failing:
            raise
        report(f"landing: {exc}")
