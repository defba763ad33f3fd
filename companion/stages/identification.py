"""The identification flight: takeoff -> OFFBOARD -> velocity steps under the autopilot's own
velocity PID (N/E velocity + D position setpoints) -> Hold -> land, logged at Ts.

Written against the :class:`companion.vehicle.Vehicle` protocol.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass
from typing import Callable

from companion.logs import FlightLogWriter
from companion.plans import FlightPlan
from companion.px4 import Setpoint
from companion.schedule import ScheduleClock, StepSchedule
from companion.stages.common import (Progress, SafetyMonitor, gain_overrides, is_paused, land_after, log_row,
                                     progress_of, stop_reason)
from companion.vehicle import Vehicle

STAGE = "identification"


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
            sp = Setpoint.velocity_ne(0.0, 0.0, p_d, yaw)
            async with vehicle.offboard.session(sp):
                clock = ScheduleClock()
                peak = 0.0
                async for s in vehicle.telemetry.ticks():
                    paused = is_paused(pause)
                    elapsed = clock.elapsed(s.t_s, paused)
                    if s.filled:  # a missed tick: recorded from the autopilot's samples, the setpoint in force
                        writer.append(log_row(s, sp, STAGE, schedule.at(elapsed)[0]))
                        result.filled += 1
                        continue
                    result.flown_s = elapsed
                    failure = stop_reason(abort, monitor, s)
                    if failure is not None:
                        break
                    k, (vn, ve) = schedule.at(elapsed)
                    if paused:
                        vn = ve = 0.0
                    sp = Setpoint.velocity_ne(vn, ve, p_d, yaw)
                    vehicle.offboard.send_setpoint(sp)
                    writer.append(log_row(s, sp, STAGE, k))
                    if not math.isnan(s.payload_angles[0]):
                        peak = max(peak, abs(s.payload_angles[0]), abs(s.payload_angles[1]))
                        result.peak_swing_deg = math.degrees(peak)
                    progress(progress_of(STAGE + (" (paused)" if paused else ""), s, sp, k, len(schedule)))
                    if elapsed >= schedule.total_s:
                        break
            flown = True
        finally:
            await land_after(vehicle, report, failing=not flown)
        if failure is not None:
            raise failure
    return result

