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
from companion.plans import FlightPlan, Step
from companion.session import Setpoint
from companion.stages.common import Progress, SafetyMonitor, gain_overrides, log_row, progress_of, stop_reason
from companion.vehicle import Vehicle

STAGE = "identification"


@dataclass
class Schedule:
    """Velocity steps laid out in vehicle time from the first tick: settle, steps, settle."""

    steps: tuple[Step, ...]
    settle_s: float

    def __post_init__(self):
        self.bounds = []
        t = self.settle_s
        for s in self.steps:
            self.bounds.append((t, t + s.dwell_s))
            t += s.dwell_s
        self.total_s = t + self.settle_s

    def at(self, elapsed_s: float) -> tuple[int, float, float]:
        """(step number 1.. or 0 while settling, v_N, v_E) at ``elapsed_s`` after the start."""
        for k, ((t0, t1), s) in enumerate(zip(self.bounds, self.steps), 1):
            if t0 <= elapsed_s < t1:
                return k, s.v_n_mps, s.v_e_mps
        return 0, 0.0, 0.0


async def fly_identification(vehicle: Vehicle, plan: FlightPlan, writer: FlightLogWriter,
                             progress: Callable[[Progress], None] = lambda p: None,
                             report: Callable[[str], None] = lambda m: None,
                             abort: asyncio.Event | None = None) -> dict:
    """Fly the plan's identification steps. Returns a summary; raises SafetyAbort, UserAbort,
    LinkLost or VehicleError (after holding and landing where the link allows)."""
    ident = plan.identification
    if ident is None:
        raise ValueError("the plan has no [identification] section")
    abort = abort or asyncio.Event()
    schedule = Schedule(ident.steps, ident.settle_s)
    summary = {"steps": len(ident.steps), "planned_s": schedule.total_s}
    async with gain_overrides(vehicle, ident.gains, report):
        report("arming")
        await vehicle.arm()
        report(f"taking off to {plan.takeoff_altitude_m} m")
        await vehicle.takeoff(plan.takeoff_altitude_m)
        n0, e0, p_d = vehicle.state.position_ned
        yaw = vehicle.capture_yaw()
        monitor = SafetyMonitor(plan.safety, (n0, e0))
        failure: Exception | None = None
        report("entering OFFBOARD")
        async with vehicle.offboard(Setpoint.velocity_ne(0.0, 0.0, p_d, yaw)):
            t_start = None
            peak = 0.0
            async for s in vehicle.ticks():
                if t_start is None:
                    t_start = s.t_s
                elapsed = s.t_s - t_start
                failure = stop_reason(abort, monitor, s)
                if failure is not None:
                    break
                k, vn, ve = schedule.at(elapsed)
                sp = Setpoint.velocity_ne(vn, ve, p_d, yaw)
                vehicle.send_setpoint(sp)
                writer.append(log_row(s, sp, STAGE, k))
                if not math.isnan(s.payload_angles[0]):
                    peak = max(peak, abs(s.payload_angles[0]), abs(s.payload_angles[1]))
                progress(progress_of(STAGE, s, sp, k, len(ident.steps)))
                if elapsed >= schedule.total_s:
                    break
        summary.update(flown_s=(s.t_s - t_start) if t_start is not None else 0.0, peak_swing_deg=math.degrees(peak))
        report("holding, then landing")
        await vehicle.land(wait=True)
        report("landed and disarmed")
        if failure is not None:
            raise failure
    return summary
