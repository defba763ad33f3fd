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

from swingdamp.control.base import Controller, SetpointKind
from swingdamp.fit.online import PayloadChange, PayloadMonitor, hover_thrust_of
from swingdamp.logs import FlightLogWriter, prediction_sink, read_log
from swingdamp.plan.flight_plan import FlightPlan
from swingdamp.link.px4 import Setpoint
from swingdamp.report.metrics import schedule_metrics
from swingdamp.plan.schedule import StepSchedule
from swingdamp.link.session import VehicleError
from swingdamp.flights.common import ControllerFailure, Progress, SafetyMonitor, gain_overrides, land_after
from swingdamp.flights.damping_loop import ESTIMATE_COLUMNS, DampingLoop, Stop, swing_deg
from swingdamp.flights.identification import (IdentificationResult, fly_steps, reidentification_schedule,
                                             return_to)
from swingdamp.stage_names import Stage
from swingdamp.link.vehicle import Vehicle
from swingdamp.loop_monitor import yield_to_loop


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

    With ``refit``, a :class:`swingdamp.fit.online.PayloadMonitor` (against the vertical
    thrust ``payload_reference`` of the identification) watches every tick: when the payload
    changes, the flying controller hands back to the autopilot's velocity hold, the vehicle
    returns to the damping start and flies a short re-identification segment (logged to
    ``reidentification-N.csv``), ``refit(log, change, N, names)`` fits it and builds the
    controllers still to fly (the interrupted one again first), with the new swing period and
    swing estimator, while PX4's Hold keeps the vehicle (the OFFBOARD session is left for the
    fit and entered again after it), and the flight goes on without landing. With ``estimator``
    (:class:`swingdamp.control.swing_estimator.SwingEstimator`) the controllers fly on the swing
    it estimates from the IMU on every tick; a sensor's angles, if any, are logged beside it and
    give the step figures. The step figures are computed after landing, by ``await
    offload(fn, arg)`` when given (a worker: :meth:`swingdamp.offload.Offloader.run`). Raises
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
                    await yield_to_loop()  # the log just closed; the next controller's log opens next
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
    """One controller's flight (the I/O around :class:`~swingdamp.flights.damping_loop.DampingLoop`,
    which decides every tick); returns the reason it stopped early, a PayloadChange that ``watch``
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
    await yield_to_loop()
    loop = DampingLoop(ctl, schedule, unit, p_d, yaw, monitor, safety, abort, pause, watch, estimator)
    flown = loop.flown
    sink = prediction_sink()  # the live view: the controller's predictions (10 Hz), computed only for it
    predictions = sink.controller(name, ctl) if sink is not None else None
    send = vehicle.offboard.send_setpoint
    failure = None
    try:
        async for s in vehicle.telemetry.ticks():
            out = loop.on_sample(s)
            if isinstance(out, Stop):
                failure = out.why
                if out.setpoint is not None:
                    send(out.setpoint)
                if out.message:
                    report(out.message)
                if out.calm:
                    await _hold_until_calm(vehicle, out.setpoint, safety.handback_swing_deg, report, swing_period_s)
                break
            if out.setpoint is not None:
                send(out.setpoint)
            writer.append(out.row)
            if predictions is not None and out.measurement is not None:  # a tick the controller stepped
                predictions(s.t_s, out.measurement, out.ref)
            progress(out.progress)
            if out.done:
                break
    finally:
        run.filled, run.completed = flown.filled, flown.completed
        run.handed_back, run.payload_change = flown.handed_back, flown.payload_change
        writer.close(status="ok" if run.completed else f"interrupted: {failure.describe()}"
                     if isinstance(failure, PayloadChange) else f"failed: {failure}" if failure else "incomplete")
        run.rows = writer.rows
        # the figures are computed once the vehicle is down (run_figures): tens of ms of numerics
        # here would stall the ticks of the next controller
        run.pending = RunTicks(writer.path, flown.rows, flown.ticks, schedule.windows, schedule.lead_s, unit,
                               swing_period_s, ctl.kind is SetpointKind.ACCELERATION, frozenset(flown.paused_steps),
                               limit)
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


def _write_compute_times(log_path: Path, t_s: np.ndarray, compute_s: np.ndarray, compute_cpu_s: np.ndarray) -> str:
    """The controller's compute time per tick (wall seconds, and the same step's CPU seconds)
    beside the flight log, in a file of its own: the flight log itself is the same, byte for
    byte, on every run of a lockstep seed."""
    path = Path(log_path).with_name(Path(log_path).stem + "-compute.csv")
    np.savetxt(path, np.column_stack([t_s, compute_s, compute_cpu_s]), delimiter=",",
               header="t_from_start_s,compute_s,compute_cpu_s", comments="", fmt="%.9g")
    return str(path)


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
        if swing_deg(s) >= 0.5 * limit_deg:
            calm_since = None
        elif calm_since is None:
            calm_since = s.t_s
        if (calm_since is not None and s.t_s - calm_since >= calm_for_s) or s.t_s - t0 > timeout_s:
            return
