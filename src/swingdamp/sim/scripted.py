"""Plant-level primitives for the plant's own tests and benchmarks: take off and enter OFFBOARD
by calling the autopilot directly (no MAVLink, no companion). Flights of the companion go
through its stages and a Vehicle (``swingdamp.sim.lockstep.LockstepVehicle`` in process)."""

from __future__ import annotations

from swingdamp.sim.autopilot import HEADING_STABLE_S, LandedState, NavState, PositionTarget
from swingdamp.sim.plant import Plant

SETPOINT_PERIOD_S = 0.02  # 50 Hz offboard stream


def take_off(plant: Plant, altitude_m: float, hover_s: float = 2.0) -> float:
    """Arm (after the estimator is ready), take off, wait in Hold for ``hover_s``; returns the
    D position (m) held there."""
    ap = plant.autopilot
    plant.advance_to(max(plant.time_s, HEADING_STABLE_S + 0.1))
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
