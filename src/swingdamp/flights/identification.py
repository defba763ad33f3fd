"""The identification flight: takeoff -> OFFBOARD -> velocity steps under the autopilot's own
velocity PID (N/E velocity + D position setpoints) -> Hold -> land, logged at Ts.

Written against the :class:`swingdamp.link.vehicle.Vehicle` protocol.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass
from typing import Callable

from swingdamp.logs import FlightLogWriter
from swingdamp.plan.flight_plan import FlightPlan, GeneratedSteps, generate_steps
from swingdamp.link.px4 import Setpoint
from swingdamp.plan.schedule import ScheduleClock, StepSchedule
from swingdamp.flights.common import (Progress, SafetyMonitor, gain_overrides, is_paused, land_after, log_row,
                                     progress_of, stop_reason)
from swingdamp.stage_names import Stage
from swingdamp.link.vehicle import Vehicle

STAGE = Stage.IDENTIFICATION.value


@dataclass
class IdentificationResult:
    steps: int
    planned_s: float  # vehicle time the schedule takes
    flown_s: float = 0.0
    peak_swing_deg: float = 0.0
    filled: int = 0  # ticks the companion missed, interpolated from the autopilot's samples


async def fly_identification(vehicle: Vehicle, plan: FlightPlan, writer: FlightLogWriter,
                             progress: Callable[[Progress], None] = lambda p: None,
                             report: Callable[[str], None] = lambda m: None,
                             abort: asyncio.Event | None = None,
                             pause: asyncio.Event | None = None) -> IdentificationResult:
    """Fly the plan's identification steps. While ``pause`` is set the schedule stops and the
    vehicle hovers (velocity 0); the rows stay identification data. Raises SafetyAbort,
    UserAbort, LinkLost or VehicleError (after holding and landing where the link allows)."""
    ident = plan.identification
    if ident is None:
        raise ValueError("the plan has no [identification] section")
    abort = abort or asyncio.Event()
    schedule = StepSchedule(ident.steps, lead_s=ident.settle_s, tail_s=ident.settle_s)
    result = IdentificationResult(steps=len(schedule), planned_s=schedule.total_s)
    async with gain_overrides(vehicle, ident.gains, report):
        report("arming")
        await vehicle.action.arm()
        report(f"taking off to {plan.takeoff_altitude_m} m")
        await vehicle.action.takeoff(plan.takeoff_altitude_m)
        n0, e0, p_d = vehicle.telemetry.state.position_ned
        yaw = vehicle.telemetry.yaw_rad()
        monitor = SafetyMonitor(plan.safety, (n0, e0))
        failure: Exception | None = None
        report("entering OFFBOARD")
        flown = False
        try:
            async with vehicle.offboard.session(Setpoint.velocity_ne(0.0, 0.0, p_d, yaw)):
                failure = await fly_steps(vehicle, schedule, writer, p_d, yaw, monitor, abort, result, progress,
                                          pause)
            flown = True
        finally:
            await land_after(vehicle, report, failing=not flown)
        if failure is not None:
            raise failure
    return result


async def fly_steps(vehicle: Vehicle, schedule: StepSchedule, writer: FlightLogWriter, p_d: float, yaw: float,
                    monitor: SafetyMonitor, abort: asyncio.Event, result: IdentificationResult,
                    progress: Callable[[Progress], None] = lambda p: None, pause: asyncio.Event | None = None,
                    stage: str = STAGE) -> Exception | None:
    """Fly ``schedule``'s velocity steps under the autopilot's PID inside an OFFBOARD session
    (N/E velocity, D position ``p_d``), logging every tick as ``stage``; fills ``result``'s
    flown time, peak swing and filled ticks. Returns the reason it stopped early, or None."""
    clock = ScheduleClock()
    peak = 0.0
    sp = Setpoint.velocity_ne(0.0, 0.0, p_d, yaw)
    async for s in vehicle.telemetry.ticks():
        paused = is_paused(pause)
        elapsed = clock.elapsed(s.t_s, paused)
        if s.filled:  # a missed tick: recorded from the autopilot's samples, the setpoint in force
            writer.append(log_row(s, sp, stage, schedule.at(elapsed)[0]))
            result.filled += 1
            continue
        result.flown_s = elapsed
        failure = stop_reason(abort, monitor, s)
        if failure is not None:
            return failure
        k, (vn, ve) = schedule.at(elapsed)
        if paused:
            vn = ve = 0.0
        sp = Setpoint.velocity_ne(vn, ve, p_d, yaw)
        vehicle.offboard.send_setpoint(sp)
        writer.append(log_row(s, sp, stage, k))
        if not math.isnan(s.payload_angles[0]):
            peak = max(peak, abs(s.payload_angles[0]), abs(s.payload_angles[1]))
            result.peak_swing_deg = math.degrees(peak)
        progress(progress_of(stage + (" (paused)" if paused else ""), s, sp, k, len(schedule)))
        if elapsed >= schedule.total_s:
            return None
    return None


REFIT_STEPS = 10  # steps of a re-identification segment: about a minute (the grey box's m_p within 1 %, l
# within 2 %, DMDc test NMAE 0.02-0.05 at the first fit's (q, p), measured on 0.4 kg / 1 m in lockstep)


def reidentification_schedule(plan: FlightPlan, n: int) -> StepSchedule:
    """The ``n``-th re-identification segment: ``REFIT_STEPS`` steps from the plan's generator
    (its seed + 1000 n; a plan that listed its steps gets the generator's defaults at their
    largest speed), on the identified axes, with the identification's settle before and after."""
    ident = plan.identification
    if ident is not None and ident.generated is not None:
        g = ident.generated
    else:
        fastest = max((math.hypot(s.v_n_mps, s.v_e_mps) for s in ident.steps), default=1.0) if ident else 1.0
        g = GeneratedSteps(amplitude_mps=min(fastest, plan.safety.max_horizontal_speed_mps))
    axis = ident.axis if ident is not None else "N"
    steps = generate_steps(g.seed + 1000 * n, REFIT_STEPS, g.amplitude_mps, g.dwell_min_s, g.dwell_max_s, axis)
    settle = ident.settle_s if ident is not None else 3.0
    return StepSchedule(steps, lead_s=settle, tail_s=settle)


async def return_to(vehicle: Vehicle, writer: FlightLogWriter, origin_ne: tuple[float, float], p_d: float,
                    yaw: float, monitor: SafetyMonitor, abort: asyncio.Event, speed_mps: float = 1.0,
                    timeout_s: float = 90.0, stage: str = Stage.RETURN.value) -> Exception | None:
    """Fly back over ``origin_ne`` under the autopilot's velocity PID (velocity toward it, at most
    ``speed_mps``), until within 0.3 m and slower than 0.1 m/s, or ``timeout_s`` of vehicle
    time; every tick logged as ``stage``. Returns the reason it stopped early, or None."""
    t0 = None
    sp = Setpoint.velocity_ne(0.0, 0.0, p_d, yaw)
    async for s in vehicle.telemetry.ticks():
        t0 = s.t_s if t0 is None else t0
        if s.filled:
            writer.append(log_row(s, sp, stage, 0))
            continue
        failure = stop_reason(abort, monitor, s)
        if failure is not None:
            return failure
        dn, de = origin_ne[0] - s.position_ned[0], origin_ne[1] - s.position_ned[1]
        dist = math.hypot(dn, de)
        if dist < 0.3 and math.hypot(*s.velocity_ned[:2]) < 0.1 or s.t_s - t0 > timeout_s:
            return None
        gain = min(0.8, speed_mps / dist) if dist > 0 else 0.0
        sp = Setpoint.velocity_ne(gain * dn, gain * de, p_d, yaw)
        vehicle.offboard.send_setpoint(sp)
        writer.append(log_row(s, sp, stage, 0))
    return None
