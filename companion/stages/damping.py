"""The damping flight: takeoff -> OFFBOARD -> for each controller: settle under the autopilot's
PID, then the plan's velocity steps flown by that controller, one tick per Ts of vehicle time
(N/E acceleration + D position setpoints, type_mask 2363; PID flies velocity setpoints) ->
Hold -> land. One flight log per controller, with its internal state and compute time.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Callable

import numpy as np

from companion.control.base import Measurement
from companion.logs import FlightLogWriter
from companion.plans import FlightPlan
from companion.report.metrics import step_metrics
from companion.session import Setpoint
from companion.stages.common import Progress, SafetyMonitor, log_row, progress_of, stop_reason
from companion.vehicle import Vehicle


def step_windows(plan: FlightPlan) -> list[tuple[float, float, float, float]]:
    """(t_start, t_end, v_from, v_to) of each step, relative to the end of the settle."""
    out, t, v = [], 0.0, 0.0
    for s in plan.damping.steps:
        v_to = s.v_n_mps if plan.damping.axis == "N" else s.v_e_mps
        out.append((t, t + s.dwell_s, v, v_to))
        t += s.dwell_s
        v = v_to
    return out


async def fly_damping(vehicle: Vehicle, plan: FlightPlan, controllers: list[tuple[str, object]], out_dir: Path,
                      meta: dict, progress: Callable[[Progress], None] = lambda p: None,
                      report: Callable[[str], None] = lambda m: None, abort: asyncio.Event | None = None,
                      swing_period_s: float | None = None) -> dict:
    d = plan.damping
    abort = abort or asyncio.Event()
    axis = d.axis
    windows = step_windows(plan)
    total = windows[-1][1]
    results: dict[str, dict] = {}
    failure = None
    report("arming for the damping flights")
    await vehicle.arm()
    await vehicle.takeoff(plan.takeoff_altitude_m)
    n0, e0, p_d = vehicle.state.position_ned
    yaw = vehicle.capture_yaw()
    monitor = SafetyMonitor(plan.safety, (n0, e0))
    async with vehicle.offboard(Setpoint.velocity_ne(0.0, 0.0, p_d, yaw)):
        for name, ctl in controllers:
            extra = ["compute_s"] + (sorted(ctl.state()) if ctl is not None else [])
            writer = FlightLogWriter(Path(out_dir) / f"damping-{name}.csv", {**meta, "stage": "damping",
                                                                             "controller": name}, extra_columns=extra)
            report(f"{name}: settling for {d.settle_s:g} s, then {len(d.steps)} steps")
            rows = {k: [] for k in ("t", "v", "theta", "a", "compute_s")}
            t_start = None
            if ctl is not None:
                ctl.reset()
            async for s in vehicle.ticks():
                if t_start is None:
                    t_start = s.t_s + d.settle_s
                failure = stop_reason(abort, monitor, s, f" ({name})")
                if failure is not None:
                    break
                el = s.t_s - t_start
                k, v_sp = 0, 0.0
                for i, (a, b, _, v_to) in enumerate(windows, 1):
                    if a <= el < b:
                        k, v_sp = i, v_to
                ref = (v_sp, 0.0) if axis == "N" else (0.0, v_sp)
                compute = math.nan
                state = {}
                if ctl is None or k == 0:
                    sp = Setpoint.velocity_ne(ref[0], ref[1], p_d, yaw)
                    a_axis = s.acc_sp_ned[0 if axis == "N" else 1]
                else:
                    m = Measurement(s.t_s, s.velocity_ned[0], s.velocity_ned[1], *s.payload_angles)
                    a_n, a_e = ctl.step(m, ref)
                    compute = ctl.last_compute_s
                    state = ctl.state()
                    sp = Setpoint.acceleration_ne(a_n, a_e, p_d, yaw)
                    a_axis = a_n if axis == "N" else a_e
                vehicle.send_setpoint(sp)
                writer.append(log_row(s, sp, f"damping-{name}", k, compute_s=compute, **state))
                i_ax = 0 if axis == "N" else 1
                rows["t"].append(el)
                rows["v"].append(s.velocity_ned[i_ax])
                rows["theta"].append(s.payload_angles[i_ax])
                rows["a"].append(a_axis)
                rows["compute_s"].append(compute)
                progress(progress_of(f"damping {name}", s, Setpoint.velocity_ne(ref[0], ref[1], p_d, yaw), k,
                                     len(d.steps)))
                if el >= total:
                    break
            writer.close(status="ok" if failure is None else f"failed: {failure}")
            arr = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
            steps = [step_metrics(arr["t"], arr["v"], arr["theta"], arr["a"], a, v_from, v_to, b, swing_period_s,
                                  arr["compute_s"] if ctl is not None else None)
                     for a, b, v_from, v_to in windows if v_to != v_from and len(arr["t"]) and arr["t"][-1] >= b - 0.1]
            results[name] = {"log": str(writer.path), "rows": writer.rows, "steps": steps}
            if failure is not None:
                break
    report("holding, then landing")
    await vehicle.land(wait=True)
    if failure is not None:
        raise failure
    return results
