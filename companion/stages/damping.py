"""The damping flight: takeoff -> OFFBOARD -> for each controller: ``settle_s`` of hover flown by
that controller (the PID baseline: the autopilot's velocity hold; LQR and MPC hold the hover
themselves, their integral action held until the first step, so each starts its steps from a
payload it calmed rather than from the previous controller's residual swing: with the real
flights' payload damping the PID leaves 0.1 kg on 2 m swinging for ever), then the plan's
velocity steps, one tick per Ts of vehicle time
(N/E acceleration + D position setpoints, type_mask 2363; the PID baseline flies velocity
setpoints) -> Hold -> land. One flight log per controller, with its internal state and compute
time.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Awaitable, Callable

import numpy as np

from companion.control.base import Controller, Measurement, SetpointKind
from companion.frames import along
from companion.ident.online import PayloadChange, PayloadMonitor, hover_thrust_of
from companion.logs import FlightLogWriter, prediction_sink, read_log
from companion.plans import FlightPlan
from companion.px4 import Setpoint
from companion.report.metrics import schedule_metrics
from companion.schedule import ScheduleClock, StepSchedule
from companion.session import VehicleError
from companion.stages.common import (ControllerFailure, Progress, SafetyMonitor, gain_overrides, is_paused,
                                     land_after, log_row, progress_of, stop_reason)
from companion.stages.identification import (IdentificationResult, fly_steps, reidentification_schedule,
                                             return_to)
from companion.stages.names import LogStage, Stage
from companion.vehicle import Vehicle


@dataclass
class ControllerRun:
    """What one controller flew: its log and the figures of each step it finished."""

    name: str
    log: str
    rows: int = 0
    steps: list[dict] = field(default_factory=list)
    completed: bool = False
    compute_log: str | None = None  # compute time per tick, beside the log
    filled: int = 0  # ticks the companion missed, interpolated from the autopilot's samples
    handed_back: str = ""  # why the autopilot's velocity hold took over from the controller, if it did
    payload_change: str = ""  # the payload change that interrupted it (it flies again after a re-fit)
    pending: "RunTicks | None" = field(default=None, repr=False, compare=False)  # ticks whose figures are due

    @property
    def settled(self) -> bool:
        """Every step it flew had its swing settle (and it was not handed back)."""
        return not self.handed_back and bool(self.steps) and all(
            math.isfinite(s.get("swing_settling_s", math.inf)) for s in self.steps)


def damping_schedule(plan: FlightPlan) -> StepSchedule:
    """The plan's damping steps, after ``settle_s`` of hover (flown by the controller itself)."""
    return StepSchedule(plan.damping.steps, lead_s=plan.damping.settle_s)


MAX_REFITS = 3  # re-identifications in one damping flight; a payload that keeps changing ends it


Refit = Callable[[Path, PayloadChange, int, list], Awaitable[tuple[list, float | None, object]]]


async def fly_damping(vehicle: Vehicle, plan: FlightPlan, controllers: list[Controller], out_dir: Path,
                      meta: dict, runs: list[ControllerRun], progress: Callable[[Progress], None] = lambda p: None,
                      report: Callable[[str], None] = lambda m: None, abort: asyncio.Event | None = None,
                      swing_period_s: float | None = None, pause: asyncio.Event | None = None,
                      refit: Refit | None = None, payload_reference: float | None = None,
                      estimator=None, offload=None) -> None:
    """:func:`_fly_damping` under the autopilot dialect's damping parameters (ArduPilot: GUIDED's
    acceleration setpoints not tracked by its velocity loop, the widest jerk limit, as PX4 flies
    them; none for PX4), restored after landing."""
    session = getattr(vehicle, "session", None)
    overrides = session.dialect.damping_params() if session is not None else ()
    async with gain_overrides(vehicle, overrides, report):
        await _fly_damping(vehicle, plan, controllers, out_dir, {"ts": plan.sample_time_s, **meta}, runs, progress,
                           report, abort, swing_period_s, pause, refit, payload_reference, estimator, offload)


async def _fly_damping(vehicle: Vehicle, plan: FlightPlan, controllers: list[Controller], out_dir: Path,
                       meta: dict, runs: list[ControllerRun], progress: Callable[[Progress], None] = lambda p: None,
                       report: Callable[[str], None] = lambda m: None, abort: asyncio.Event | None = None,
                       swing_period_s: float | None = None, pause: asyncio.Event | None = None,
                       refit: Refit | None = None, payload_reference: float | None = None,
                       estimator=None, offload=None) -> None:
    """Fly every controller in turn; each finished (or interrupted) run is appended to ``runs``
    as it ends, so that a failure later keeps what was flown. While ``pause`` is set the step
    schedule stops and the controller holds a zero-velocity reference (the paused step's
    figures are left out).

    With ``refit``, a :class:`companion.ident.online.PayloadMonitor` (against the vertical
    thrust ``payload_reference`` of the identification) watches every tick: when the payload
    changes, the flying controller hands back to the autopilot's velocity hold, the vehicle
    returns to the damping start and flies a short re-identification segment (logged to
    ``reidentification-N.csv``), ``refit(log, change, N, names)`` fits it and builds the
    controllers still to fly (the interrupted one again first), with the new swing period and
    swing estimator, while PX4's Hold keeps the vehicle (the OFFBOARD session is left for the
    fit and entered again after it), and the flight goes on without landing. With ``estimator``
    (:class:`companion.control.swing_estimator.SwingEstimator`) the controllers fly on the swing
    it estimates from the IMU on every tick; a sensor's angles, if any, are logged beside it and
    give the step figures. The step figures are computed after landing, by ``await
    offload(fn, arg)`` when given (a worker: :meth:`companion.offload.Offloader.run`). Raises
    SafetyAbort, UserAbort, LinkLost or VehicleError after landing."""
    d = plan.damping
    abort = abort or asyncio.Event()
    unit = d.unit
    schedule = damping_schedule(plan)
    failure = None
    report("arming for the damping flights")
    await vehicle.action.arm()
    await vehicle.action.takeoff(plan.takeoff_altitude_m)
    n0, e0, p_d = vehicle.telemetry.state.position_ned
    yaw = vehicle.telemetry.yaw_rad()
    monitor = SafetyMonitor(plan.safety, (n0, e0))
    watch = PayloadMonitor(payload_reference, plan.sample_time_s) if refit is not None else None
    queue, refits, i = list(controllers), 0, 0
    flown = False
    try:
        while i < len(queue) and failure is None:
            change = log_path = None
            # one OFFBOARD session until a payload change; its exit asks PX4 for Hold, which keeps
            # the vehicle while the models are fitted again (no setpoint stream to keep up)
            async with vehicle.offboard.session(Setpoint.velocity_ne(0.0, 0.0, p_d, yaw)):
                while i < len(queue):
                    outcome = await _fly_one(vehicle, queue[i], schedule, unit, p_d, yaw, monitor, plan.safety,
                                             abort, out_dir, meta, runs, progress, report, swing_period_s, pause,
                                             watch, estimator)
                    if not isinstance(outcome, PayloadChange):
                        failure = outcome
                        if failure is not None:
                            break
                        i += 1
                        continue
                    change, refits = outcome, refits + 1
                    if refits > MAX_REFITS:
                        failure = ControllerFailure(f"{change.describe()}; {MAX_REFITS} re-identifications "
                                                    f"already in this flight: stopping")
                        break
                    report(f"{change.describe()}: returning to the start for re-identification {refits}")
                    log_path = Path(out_dir) / f"reidentification-{refits}.csv"
                    failure = await _reidentification(vehicle, plan, log_path,
                                                      {**meta, "stage": Stage.REIDENTIFICATION.value,
                                                       "payload_change": change.describe()},
                                                      refits, (n0, e0), p_d, yaw, monitor, abort, progress, report)
                    break
            if change is None or failure is not None:
                break
            report("holding (PX4 Hold) while the models are fitted again")
            try:
                queue[i:], swing_period_s, new_estimator = await refit(log_path, change, refits,
                                                                       [c.name for c in queue[i:]])
                estimator = new_estimator if estimator is not None else None
            except VehicleError as exc:
                failure = exc
                break
            watch = PayloadMonitor(hover_thrust_of(read_log(log_path)), plan.sample_time_s)
        flown = True
    finally:
        try:
            await land_after(vehicle, report, failing=not flown or failure is not None)
        finally:
            await _finish_figures(runs, offload)
    if failure is not None:
        raise failure


async def _reidentification(vehicle, plan: FlightPlan, log_path: Path, meta: dict, n: int, origin, p_d, yaw,
                            monitor, abort, progress, report) -> Exception | None:
    """Back to the damping start, then the n-th re-identification segment under the autopilot's
    PID (with the identification's gain overrides), into one log."""
    schedule = reidentification_schedule(plan, n)
    result = IdentificationResult(steps=len(schedule), planned_s=schedule.total_s)
    gains = plan.identification.gains if plan.identification is not None else ()
    writer = FlightLogWriter(log_path, meta)
    failure = None
    try:
        failure = await return_to(vehicle, writer, origin, p_d, yaw, monitor, abort)
        if failure is None:
            async with gain_overrides(vehicle, gains, report):
                report(f"re-identification {n}: {len(schedule)} steps, {schedule.total_s:.0f} s")
                failure = await fly_steps(vehicle, schedule, writer, p_d, yaw, monitor, abort, result, progress)
            vehicle.offboard.send_setpoint(Setpoint.velocity_ne(0.0, 0.0, p_d, yaw))
    finally:
        writer.close(status="ok" if failure is None else f"failed: {failure}")
    return failure


async def _fly_one(vehicle, ctl: Controller, schedule: StepSchedule, unit: tuple[float, float], p_d: float, yaw: float,
                   monitor: SafetyMonitor, safety, abort, out_dir, meta, runs, progress, report, swing_period_s,
                   pause=None, watch: PayloadMonitor | None = None, estimator=None):
    """One controller's flight; returns the reason it stopped early, a PayloadChange that ``watch``
    saw (the autopilot's velocity hold has the vehicle), or None when it flew to the end."""
    name = ctl.name
    extra = sorted(ctl.state()) + (sorted(ESTIMATE_COLUMNS) if estimator is not None else [])
    limit = getattr(ctl, "limit", None)  # the steps' physical limit, for the figures (and the report's)
    writer = FlightLogWriter(Path(out_dir) / f"damping-{name}.csv", {**meta, "stage": Stage.DAMPING.value,
                                                                      "controller": name,
                                                                      "swing_period_s": swing_period_s,
                                                                      "step_limit": limit and limit.as_dict()},
                             extra_columns=extra)
    run = ControllerRun(name, str(writer.path))
    runs.append(run)
    report(f"{name}: settling for {schedule.lead_s:g} s, then {len(schedule)} steps")
    # the ticks of the steps' figures: components along the steps' direction ``unit`` (and the swing across it)
    rows = {k: [] for k in ("t", "v", "theta", "theta_cross", "a", "compute_s")}
    ticks = {"t": [], "compute_s": [], "compute_cpu_s": []}  # every logged tick: the compute log, row for row with the flight log
    clock = ScheduleClock()
    stage_flying, stage_paused = (str(LogStage(Stage.DAMPING, name, p)) for p in (False, True))  # the log's stage
    paused_steps: set[int] = set()
    failure = None
    hold = Setpoint.velocity_ne(0.0, 0.0, p_d, yaw)  # the autopilot's own velocity hold
    sp = hold
    ctl.reset()
    hold_integrators = getattr(ctl, "hold_integrators", lambda hold: None)
    sink = prediction_sink()  # the live view: the controller's predictions (10 Hz), computed only for it
    predictions = sink.controller(name, ctl) if sink is not None else None
    try:
        async for s in vehicle.telemetry.ticks():
            est = {}
            if estimator is not None:  # the controllers fly on the estimate; the sensor, if any, is logged
                s, est = estimator.apply(s)
            paused = is_paused(pause)
            el = clock.elapsed(s.t_s, paused)
            k, ref = schedule.at(el)
            if paused:
                paused_steps.add(k)
                ref = (0.0, 0.0)
            hold_integrators(k == 0)
            compute, compute_cpu, state, m = math.nan, math.nan, {}, None
            if s.filled:  # a missed tick: recorded from the autopilot's samples, the setpoint in force
                a_ne = s.acc_sp_ned[:2] if sp.type_mask == hold.type_mask else sp.acc[:2]
                run.filled += 1
                if (k or ctl.kind is SetpointKind.ACCELERATION) and all(math.isfinite(a) for a in s.payload_angles):
                    ctl.observe(_measurement(s), ref)  # its estimator keeps time
            else:
                failure = stop_reason(abort, monitor, s, f" ({name})")
                if failure is not None:
                    break
                change = watch.update(s.t_s, s.thrust, *s.attitude_rpy[:2]) if watch is not None else None
                if change is not None:
                    vehicle.offboard.send_setpoint(hold)
                    run.payload_change = change.describe()
                    report(f"{name}: {run.payload_change}; the autopilot's velocity hold has the vehicle")
                    failure = change
                    break
                if k == 0 and ctl.kind is SetpointKind.VELOCITY:  # settling: the autopilot's PID holds the hover
                    sp = hold
                    a_ne = s.acc_sp_ned[:2]
                else:
                    failure = _stale(ctl, s, safety.max_measurement_age_s)
                    m = _measurement(s)
                    out = ctl.step(m, ref) if failure is None else (math.nan, math.nan)
                    compute, compute_cpu, state = ctl.last_compute_s, ctl.last_compute_cpu_s, ctl.state()
                    if failure is None and not all(math.isfinite(x) for x in out):
                        failure = ControllerFailure(f"{name} gave a non-finite setpoint {out} at t = {s.t_s:.2f} s")
                    if failure is not None:  # the autopilot's velocity hold takes over at once
                        vehicle.offboard.send_setpoint(hold)
                        report(f"{failure}; the autopilot's velocity hold has the vehicle")
                        break
                    swing = _swing_deg(s)
                    if ctl.kind is SetpointKind.ACCELERATION and swing > safety.handback_swing_deg:
                        run.handed_back = (f"{name} handed back to the autopilot's velocity hold at t = "
                                           f"{s.t_s:.2f} s: swing {swing:.1f} deg above safety.handback_swing_deg "
                                           f"= {safety.handback_swing_deg:g}")
                        vehicle.offboard.send_setpoint(hold)
                        report(run.handed_back)
                        await _hold_until_calm(vehicle, hold, safety.handback_swing_deg, report, swing_period_s)
                        break
                    if ctl.kind is SetpointKind.VELOCITY:
                        sp = Setpoint.velocity_ne(out[0], out[1], p_d, yaw)
                        a_ne = s.acc_sp_ned[:2]
                    else:
                        sp = Setpoint.acceleration_ne(out[0], out[1], p_d, yaw)
                        a_ne = out
                vehicle.offboard.send_setpoint(sp)
            writer.append(log_row(s, sp, stage_paused if paused else stage_flying, k, **state, **est))
            if predictions is not None and m is not None:  # a tick the controller stepped
                predictions(s.t_s, m, ref)
            progress(progress_of(f"damping {name}" + (" (paused)" if paused else ""), s,
                                 Setpoint.velocity_ne(ref[0], ref[1], p_d, yaw), k, len(schedule)))
            ticks["t"].append(s.t_s)
            ticks["compute_s"].append(compute)
            ticks["compute_cpu_s"].append(compute_cpu)
            if paused:  # the schedule stands still: these ticks belong to no step
                continue
            rows["t"].append(el - schedule.lead_s)
            rows["v"].append(along(*s.velocity_ned[:2], unit))
            angles = figures_angles(s, est)
            rows["theta"].append(along(*angles, unit))
            rows["theta_cross"].append(along(*angles, (-unit[1], unit[0])))
            rows["a"].append(along(*a_ne, unit))
            rows["compute_s"].append(compute)
            if el >= schedule.total_s:
                run.completed = True
                break
    finally:
        writer.close(status="ok" if run.completed else f"interrupted: {failure.describe()}"
                     if isinstance(failure, PayloadChange) else f"failed: {failure}" if failure else "incomplete")
        run.rows = writer.rows
        # the figures are computed once the vehicle is down (run_figures): tens of ms of numerics
        # here would stall the ticks of the next controller
        run.pending = RunTicks(writer.path, rows, ticks, schedule.windows, schedule.lead_s, unit, swing_period_s,
                               ctl.kind is SetpointKind.ACCELERATION, frozenset(paused_steps), limit)
    return failure


@dataclass(frozen=True)
class RunTicks:
    """What one controller flew, as the step figures need it (picklable, for a worker)."""

    log_path: Path
    rows: dict  # t, v, theta, theta_cross, a, compute_s along the steps' direction
    ticks: dict  # t, compute_s of every logged tick
    windows: list
    lead_s: float
    unit: tuple[float, float]
    swing_period_s: float | None
    has_compute: bool
    paused_steps: frozenset
    # the physical limit the steps' transfer times are held against (factory.step_limit), if any
    limit: object | None = None


def run_figures(r: RunTicks) -> tuple[list[dict], str]:
    """(the figures of each step, the compute-time log written beside the flight log); with
    ``r.limit``, each step's T* at its own peak swing and the transfer ratio (HiGHS LPs: run it
    in a worker)."""
    arr = {k: np.asarray(v, dtype=float) for k, v in r.rows.items()}
    t_all = np.asarray(r.ticks["t"], dtype=float)
    compute_log = _write_compute_times(r.log_path, t_all - (t_all[0] if len(t_all) else 0.0),
                                       np.asarray(r.ticks["compute_s"], dtype=float),
                                       np.asarray(r.ticks["compute_cpu_s"], dtype=float))
    steps = schedule_metrics(arr["t"], arr["v"], arr["theta"], arr["a"], r.windows, r.lead_s, r.unit,
                             r.swing_period_s, arr["compute_s"] if r.has_compute else None, skip=set(r.paused_steps),
                             theta_cross=arr["theta_cross"], t_star_s=r.limit.t_star_s if r.limit is not None else None)
    return steps, compute_log


async def _finish_figures(runs: list[ControllerRun], offload) -> None:
    """Every flown run's figures, computed by ``offload(run_figures, ticks)`` (a worker)."""
    for run in runs:
        if run.pending is not None:
            pending, run.pending = run.pending, None
            run.steps, run.compute_log = (await offload(run_figures, pending) if offload is not None
                                          else run_figures(pending))


ESTIMATE_COLUMNS = ("sensor_theta_n", "sensor_theta_e", "est_sd_n", "est_sd_e", "pseudo_theta_n", "pseudo_theta_e",
                    "payload_probability")


def figures_angles(s, est: dict) -> tuple[float, float]:
    """The swing the step figures are taken on: a sensor's when there is one (also under an
    estimator: the figures must not grade the estimate by itself), else what the controllers had."""
    sensor = (est.get("sensor_theta_n", math.nan), est.get("sensor_theta_e", math.nan))
    return sensor if est and all(math.isfinite(a) for a in sensor) else s.payload_angles


def _write_compute_times(log_path: Path, t_s: np.ndarray, compute_s: np.ndarray, compute_cpu_s: np.ndarray) -> str:
    """The controller's compute time per tick (wall seconds, and the same step's CPU seconds)
    beside the flight log, in a file of its own: the flight log itself is the same, byte for
    byte, on every run of a lockstep seed."""
    path = Path(log_path).with_name(Path(log_path).stem + "-compute.csv")
    np.savetxt(path, np.column_stack([t_s, compute_s, compute_cpu_s]), delimiter=",",
               header="t_from_start_s,compute_s,compute_cpu_s", comments="", fmt="%.9g")
    return str(path)


def _swing_deg(s) -> float:
    return max((abs(math.degrees(a)) for a in s.payload_angles if a == a), default=0.0)


async def _hold_until_calm(vehicle, hold: Setpoint, limit_deg: float, report, swing_period_s: float | None = None,
                           timeout_s: float = 30.0) -> None:
    """After a hand-back: the autopilot's velocity hold until the swing is back under half the
    limit for a whole swing period (a swinging payload passes through zero twice a period: one
    calm sample says nothing) or ``timeout_s`` of vehicle time, so that the next controller
    starts from a hover."""
    calm_for_s = swing_period_s if swing_period_s and math.isfinite(swing_period_s) else 3.0
    t0 = calm_since = None
    async for s in vehicle.telemetry.ticks():
        t0 = s.t_s if t0 is None else t0
        vehicle.offboard.send_setpoint(hold)
        if _swing_deg(s) >= 0.5 * limit_deg:
            calm_since = None
        elif calm_since is None:
            calm_since = s.t_s
        if (calm_since is not None and s.t_s - calm_since >= calm_for_s) or s.t_s - t0 > timeout_s:
            return


def _stale(ctl: Controller, s, max_age_s: float) -> ControllerFailure | None:
    """A controller failure when the measurement it needs is missing or older than ``max_age_s``
    (vehicle time): the payload angles, for the acceleration controllers."""
    if ctl.kind is SetpointKind.VELOCITY:
        return None
    age = s.t_s - s.payload_t_s
    if not all(math.isfinite(a) for a in s.payload_angles) or not age <= max_age_s:
        return ControllerFailure(f"{ctl.name}: no payload angles for {age:.2f} s at t = {s.t_s:.2f} s "
                                 f"(safety.max_measurement_age_s = {max_age_s:g})")
    return None


def _measurement(s) -> Measurement:
    return Measurement(s.t_s, s.velocity_ned[0], s.velocity_ned[1], *s.payload_angles)
