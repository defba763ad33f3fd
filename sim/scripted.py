"""A scripted flight of the plant in-process: takeoff, velocity steps under the autopilot's own
PID (OFFBOARD N/E velocity + D position setpoints, as the identification flight flies), land.

Used by the benchmark and, until the companion flies over MAVLink, by ``swingdamp demo``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from sim.autopilot import LandedState, NavState, PositionTarget
from sim.plant import Plant

NAN = float("nan")
SETPOINT_PERIOD_S = 0.02  # 50 Hz offboard stream


@dataclass
class FlightRecord:
    """Telemetry sampled every ``ts`` s of vehicle time during the steps, as the autopilot streams
    it (SI units, NED, rad): the same quantities the companion logs."""

    ts: float
    t: list[float] = field(default_factory=list)
    v_n: list[float] = field(default_factory=list)
    v_e: list[float] = field(default_factory=list)
    v_d: list[float] = field(default_factory=list)
    theta_n: list[float] = field(default_factory=list)
    theta_e: list[float] = field(default_factory=list)
    a_n_sp: list[float] = field(default_factory=list)
    a_e_sp: list[float] = field(default_factory=list)
    thrust: list[float] = field(default_factory=list)
    roll: list[float] = field(default_factory=list)
    pitch: list[float] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    v_n_sp: list[float] = field(default_factory=list)
    step: list[int] = field(default_factory=list)

    def columns(self) -> dict[str, list]:
        return {k: v for k, v in self.__dict__.items() if isinstance(v, list)}


def take_off(plant: Plant, altitude_m: float, hover_s: float = 2.0) -> float:
    """Arm (after the estimator is ready), take off, wait in Hold for ``hover_s``; returns the
    D position (m) held there."""
    ap = plant.autopilot
    plant.advance_to(max(plant.time_s, 2.5))
    res = ap.arm()
    if not res.ok:
        raise RuntimeError(f"arming refused: {res.text}")
    ap.takeoff(altitude_m)
    deadline = plant.time_s + 30.0
    while ap.nav_state != NavState.AUTO_LOITER or ap.landed_state != LandedState.IN_AIR:
        plant.advance(0.1)
        if plant.time_s > deadline:
            raise RuntimeError("takeoff did not complete within 30 s")
    plant.advance(hover_s)
    return plant.telemetry().position_m[2]


def enter_offboard(plant: Plant, target: PositionTarget, prestream_s: float = 1.0) -> None:
    """Stream ``target`` at 50 Hz for ``prestream_s`` (PX4's proof of life), then switch."""
    ap = plant.autopilot
    for _ in range(int(round(prestream_s / SETPOINT_PERIOD_S))):
        ap.set_position_target(target)
        plant.advance(SETPOINT_PERIOD_S)
    res = ap.request_nav(NavState.OFFBOARD)
    if not res.ok:
        raise RuntimeError(f"offboard refused: {res.text}")


def fly_velocity_steps(plant: Plant, steps: list[tuple[float, float]], altitude_m: float = 2.5,
                       ts: float = 0.03, progress: Callable[[str], None] | None = None,
                       settle_s: float = 0.0) -> FlightRecord:
    """Arm, take off, fly North velocity ``steps`` [(v_N m/s, dwell s), ...] (after ``settle_s``
    of hovering in OFFBOARD, also recorded as step 0), land and disarm."""
    ap = plant.autopilot
    say = progress or (lambda _msg: None)
    say(f"t={max(plant.time_s, 2.5):5.1f} s  arming, taking off to {altitude_m} m")
    z_hold = take_off(plant, altitude_m)
    rec = FlightRecord(ts=ts)
    target = PositionTarget(pos=(NAN, NAN, z_hold), vel=(0.0, 0.0, NAN))

    next_rec = None  # one recording grid across all the steps

    def stream(duration: float) -> None:
        nonlocal next_rec
        end = plant.time_s + duration
        next_sp = plant.time_s
        if next_rec is None:
            next_rec = plant.time_s
        while plant.time_s < end - 1e-9:
            if plant.time_s >= next_sp - 1e-9:
                ap.set_position_target(target)
                next_sp += SETPOINT_PERIOD_S
            if plant.time_s >= next_rec - 1e-9:
                tm = plant.telemetry()
                rec.t.append(plant.time_s)
                for name, value in zip(("v_n", "v_e", "v_d"), tm.velocity_mps):
                    getattr(rec, name).append(value)
                rec.theta_n.append(tm.payload_angles_rad[0])
                rec.theta_e.append(tm.payload_angles_rad[1])
                rec.a_n_sp.append(tm.acceleration_sp_mps2[0])
                rec.a_e_sp.append(tm.acceleration_sp_mps2[1])
                rec.thrust.append(tm.thrust_sp)
                for name, value in zip(("roll", "pitch", "yaw"), tm.euler_rad):
                    getattr(rec, name).append(value)
                rec.v_n_sp.append(target.vel[0])
                rec.step.append(step_no)
                next_rec = rec.t[0] + len(rec.t) * ts
            plant.step()

    step_no = 0
    enter_offboard(plant, target)
    if settle_s > 0:
        stream(settle_s)
    for k, (v_n, dwell) in enumerate(steps, 1):
        step_no = k
        target = PositionTarget(pos=(NAN, NAN, z_hold), vel=(v_n, 0.0, NAN))
        say(f"t={plant.time_s:5.1f} s  step {k}/{len(steps)}: v_N = {v_n:+.2f} m/s for {dwell:.1f} s")
        stream(dwell)
    ap.land()
    say(f"t={plant.time_s:5.1f} s  landing")
    deadline = plant.time_s + 60.0
    while ap.armed:
        plant.advance(0.1)
        if plant.time_s > deadline:
            raise RuntimeError("vehicle did not land and disarm within 60 s")
    say(f"t={plant.time_s:5.1f} s  landed and disarmed")
    return rec
