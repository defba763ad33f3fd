"""One controller's damping flight as a function of the samples, sans I/O (as
:mod:`swingdamp.link.session` is for the protocol): :meth:`DampingLoop.on_sample` takes the tick's
:class:`~swingdamp.link.session.Sample` and says what to do, a :class:`Tick` (the setpoint to send,
the log row, the progress) or a :class:`Stop` (the setpoint to leave the vehicle in, why, and
whether to hold until the payload is calm). The async driver in :mod:`swingdamp.flights.damping`
reads the ticks, sends, writes and reports; everything decided here is synchronous and
deterministic, and testable by feeding samples.

Frames: N/E velocities (m/s) and accelerations (m/s^2) in NED; swing angles theta_N/theta_E
(rad); times in vehicle seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from swingdamp.control.base import Controller, Measurement, SetpointKind
from swingdamp.frames import along
from swingdamp.fit.online import PayloadChange, PayloadMonitor
from swingdamp.link.px4 import Setpoint
from swingdamp.plan.schedule import ScheduleClock, StepSchedule
from swingdamp.link.session import Sample, VehicleError
from swingdamp.flights.common import (ControllerFailure, Progress, SafetyMonitor, is_paused, log_row, progress_of,
                                     stop_reason)
from swingdamp.stage_names import LogStage, Stage

ESTIMATE_COLUMNS = ("sensor_theta_n", "sensor_theta_e", "est_sd_n", "est_sd_e", "pseudo_theta_n", "pseudo_theta_e",
                    "payload_probability")


@dataclass(slots=True)
class Tick:
    """Fly on: send ``setpoint`` (None on a filled tick: the one in force stands), log ``row``,
    report ``progress``; ``measurement``/``ref`` are what the controller stepped on (None when it
    did not), for the live view's predictions; ``done``: the schedule's end, the flight is over."""

    setpoint: Setpoint | None
    row: dict
    progress: Progress
    measurement: Measurement | None = None
    ref: tuple[float, float] = (0.0, 0.0)
    done: bool = False


@dataclass(frozen=True)
class Stop:
    """End the flight before the schedule's end, at this tick (not logged): ``why`` (a
    VehicleError, or the PayloadChange the monitor saw, or None for a hand-back); ``setpoint``
    the one to send first (the autopilot's velocity hold; None when the vehicle is already
    leaving offboard, e.g. a safety abort); ``message`` what to tell the pilot; ``calm``: hold
    until the payload is calm before the next controller (a hand-back)."""

    why: VehicleError | PayloadChange | None
    setpoint: Setpoint | None = None
    message: str = ""
    calm: bool = False


@dataclass
class FlownTicks:
    """What the step figures need of the ticks flown: ``rows`` (the schedule's ticks, paused ones
    left out: t from the first step, v, theta and the acceleration along the steps' direction,
    theta across it, compute_s), ``ticks`` (every logged tick: t, compute_s, compute_cpu_s)."""

    rows: dict = field(default_factory=lambda: {k: [] for k in ("t", "v", "theta", "theta_cross", "a", "compute_s")})
    ticks: dict = field(default_factory=lambda: {"t": [], "compute_s": [], "compute_cpu_s": []})
    paused_steps: set = field(default_factory=set)
    filled: int = 0
    completed: bool = False
    handed_back: str = ""
    payload_change: str = ""


class DampingLoop:
    """One controller ``ctl`` flying ``schedule`` along ``unit`` (N, E unit vector) at altitude
    ``p_d`` (m, NED) and heading ``yaw`` (rad): settling (the autopilot's velocity hold for a
    velocity controller, the controller itself otherwise), then the steps. Stops on the pilot's
    abort or a safety limit (``abort``, ``monitor``), a payload change ``watch`` sees, a stale
    measurement or a non-finite setpoint (``safety.max_measurement_age_s``), or a swing above
    ``safety.handback_swing_deg`` (acceleration controllers: a hand-back). ``estimator``, if any,
    replaces the sample's angles by its estimate (the sensor's are logged beside)."""

    def __init__(self, ctl: Controller, schedule: StepSchedule, unit: tuple[float, float], p_d: float, yaw: float,
                 monitor: SafetyMonitor, safety, abort, pause=None, watch: PayloadMonitor | None = None,
                 estimator=None):
        self.ctl, self.schedule, self.unit = ctl, schedule, unit
        self.monitor, self.safety, self.abort, self.pause = monitor, safety, abort, pause
        self.watch, self.estimator = watch, estimator
        self.hold = Setpoint.velocity_ne(0.0, 0.0, p_d, yaw)  # the autopilot's own velocity hold
        self.p_d, self.yaw = p_d, yaw
        self.sp = self.hold
        self.flown = FlownTicks()
        self._clock = ScheduleClock()
        self._stages = {p: str(LogStage(Stage.DAMPING, ctl.name, p)) for p in (False, True)}  # the log's stage
        self._hold_integrators = getattr(ctl, "hold_integrators", lambda hold: None)
        ctl.reset()

    def on_sample(self, s: Sample) -> Tick | Stop:
        """What to do at the tick of ``s``."""
        ctl, name, flown = self.ctl, self.ctl.name, self.flown
        est = {}
        if self.estimator is not None:  # the controllers fly on the estimate; the sensor, if any, is logged
            s, est = self.estimator.apply(s)
        paused = is_paused(self.pause)
        el = self._clock.elapsed(s.t_s, paused)
        k, ref = self.schedule.at(el)
        if paused:
            flown.paused_steps.add(k)
            ref = (0.0, 0.0)
        self._hold_integrators(k == 0)
        compute, compute_cpu, state, m, send = math.nan, math.nan, {}, None, None
        if s.filled:  # a missed tick: recorded from the autopilot's samples, the setpoint in force
            a_ne = s.acc_sp_ned[:2] if self.sp.type_mask == self.hold.type_mask else self.sp.acc[:2]
            flown.filled += 1
            if (k or ctl.kind is SetpointKind.ACCELERATION) and all(math.isfinite(a) for a in s.payload_angles):
                ctl.observe(measurement_of(s), ref)  # its estimator keeps time
        else:
            failure = stop_reason(self.abort, self.monitor, s, f" ({name})")
            if failure is not None:
                return Stop(failure)
            change = self.watch.update(s.t_s, s.thrust, *s.attitude_rpy[:2]) if self.watch is not None else None
            if change is not None:
                flown.payload_change = change.describe()
                return Stop(change, self.hold, f"{name}: {flown.payload_change}; "
                                               "the autopilot's velocity hold has the vehicle")
            if k == 0 and ctl.kind is SetpointKind.VELOCITY:  # settling: the autopilot's PID holds the hover
                self.sp = self.hold
                a_ne = s.acc_sp_ned[:2]
            else:
                failure = stale(ctl, s, self.safety.max_measurement_age_s)
                m = measurement_of(s)
                out = ctl.step(m, ref) if failure is None else (math.nan, math.nan)
                compute, compute_cpu, state = ctl.last_compute_s, ctl.last_compute_cpu_s, ctl.state()
                if failure is None and not all(math.isfinite(x) for x in out):
                    failure = ControllerFailure(f"{name} gave a non-finite setpoint {out} at t = {s.t_s:.2f} s")
                if failure is not None:  # the autopilot's velocity hold takes over at once
                    return Stop(failure, self.hold, f"{failure}; the autopilot's velocity hold has the vehicle")
                swing = swing_deg(s)
                if ctl.kind is SetpointKind.ACCELERATION and swing > self.safety.handback_swing_deg:
                    flown.handed_back = (f"{name} handed back to the autopilot's velocity hold at t = "
                                         f"{s.t_s:.2f} s: swing {swing:.1f} deg above safety.handback_swing_deg "
                                         f"= {self.safety.handback_swing_deg:g}")
                    return Stop(None, self.hold, flown.handed_back, calm=True)
                if ctl.kind is SetpointKind.VELOCITY:
                    self.sp = Setpoint.velocity_ne(out[0], out[1], self.p_d, self.yaw)
                    a_ne = s.acc_sp_ned[:2]
                else:
                    self.sp = Setpoint.acceleration_ne(out[0], out[1], self.p_d, self.yaw)
                    a_ne = out
            send = self.sp
        row = log_row(s, self.sp, self._stages[paused], k, **state, **est)
        progress = progress_of(f"damping {name}" + (" (paused)" if paused else ""), s,
                               Setpoint.velocity_ne(ref[0], ref[1], self.p_d, self.yaw), k, len(self.schedule))
        ticks, rows = flown.ticks, flown.rows
        ticks["t"].append(s.t_s)
        ticks["compute_s"].append(compute)
        ticks["compute_cpu_s"].append(compute_cpu)
        done = False
        if not paused:  # a paused schedule stands still: its ticks belong to no step
            unit = self.unit
            rows["t"].append(el - self.schedule.lead_s)
            rows["v"].append(along(*s.velocity_ned[:2], unit))
            angles = figures_angles(s, est)
            rows["theta"].append(along(*angles, unit))
            rows["theta_cross"].append(along(*angles, (-unit[1], unit[0])))
            rows["a"].append(along(*a_ne, unit))
            rows["compute_s"].append(compute)
            done = flown.completed = el >= self.schedule.total_s
        return Tick(send, row, progress, m, ref, done)


def figures_angles(s: Sample, est: dict) -> tuple[float, float]:
    """The swing the step figures are taken on: a sensor's when there is one (also under an
    estimator: the figures must not grade the estimate by itself), else what the controllers had."""
    sensor = (est.get("sensor_theta_n", math.nan), est.get("sensor_theta_e", math.nan))
    return sensor if est and all(math.isfinite(a) for a in sensor) else s.payload_angles


def swing_deg(s: Sample) -> float:
    """The larger swing angle of ``s`` (deg), 0 without angles."""
    return max((abs(math.degrees(a)) for a in s.payload_angles if a == a), default=0.0)


def stale(ctl: Controller, s: Sample, max_age_s: float) -> ControllerFailure | None:
    """A controller failure when the measurement it needs is missing or older than ``max_age_s``
    (vehicle time): the payload angles, for the acceleration controllers."""
    if ctl.kind is SetpointKind.VELOCITY:
        return None
    age = s.t_s - s.payload_t_s
    if not all(math.isfinite(a) for a in s.payload_angles) or not age <= max_age_s:
        return ControllerFailure(f"{ctl.name}: no payload angles for {age:.2f} s at t = {s.t_s:.2f} s "
                                 f"(safety.max_measurement_age_s = {max_age_s:g})")
    return None


def measurement_of(s: Sample) -> Measurement:
    """What a controller steps on: the tick's N/E velocity (m/s) and swing angles (rad)."""
    return Measurement(s.t_s, s.velocity_ned[0], s.velocity_ned[1], *s.payload_angles)
