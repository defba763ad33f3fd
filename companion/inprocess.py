"""Identification flights of the built-in plant in-process, without MAVLink, recorded as the
FlightLog the companion would write: the same telemetry on the same Ts grid (used by tests and
benchmarks where many flights are needed quickly)."""

from __future__ import annotations

import numpy as np

from companion.logs import FlightLog
from companion.plans import Step
from sim.params import Scenario
from sim.plant import Plant
from sim.scripted import enter_offboard, fly_velocity_steps, take_off


def identification_log(scenario: Scenario, steps: list[Step], gains: tuple[tuple[str, float], ...] = (),
                       settle_s: float = 3.0, ts: float = 0.03) -> FlightLog:
    """Fly North velocity ``steps`` under the plant's autopilot with PX4 ``gains`` set."""
    plant = Plant(scenario)
    for name, value in gains:
        plant.autopilot.set_param(name, value)
    rec = fly_velocity_steps(plant, [(s.v_n_mps, s.dwell_s) for s in steps], settle_s=settle_s, ts=ts)
    cols = {k: np.asarray(v, dtype=float) for k, v in rec.columns().items()}
    cols["t"] = np.round(cols["t"] - cols["t"][0], 9)
    cols["sp_v_n"] = cols.pop("v_n_sp")
    n = len(cols["t"])
    cols["mode"] = np.full(n, "OFFBOARD", dtype=object)
    cols["stage"] = np.full(n, "identification", dtype=object)
    p = scenario.payload
    meta = {"ts": ts, "source": f"in-process plant ({p.kind.name.lower()} m_p={p.mass_kg} l={p.cable_length_m})",
            "plan": {"identification": {"gains": [list(g) for g in gains]}}, "scenario": scenario.name}
    return FlightLog(cols, meta)


def damping_run(scenario: Scenario, controller, steps: list[tuple[float, float]], ts: float = 0.03,
                altitude_m: float = 2.5, settle_s: float = 3.0) -> dict[str, np.ndarray]:
    """Take off and fly North velocity ``steps`` [(v_sp, dwell)] with ``controller`` (a
    :class:`companion.control.base.Controller`, or None for the autopilot's own velocity PID)
    sending N/E acceleration + D position setpoints every ``ts`` of vehicle time, in-process.
    Returns arrays t (from the start of the settle), t_vehicle, v_n, theta_n (true, rad), theta_n_meas, a_n (sent or autopilot's), v_sp."""
    import math

    from companion.control.base import Measurement
    from sim.autopilot import PositionTarget

    nan = math.nan
    plant = Plant(scenario)
    ap = plant.autopilot
    z = take_off(plant, altitude_m)
    enter_offboard(plant, PositionTarget(pos=(nan, nan, z), vel=(0.0, 0.0, nan)))
    schedule = [(0.0, settle_s)] + list(steps)
    out = {k: [] for k in ("t", "t_vehicle", "v_n", "theta_n", "theta_n_meas", "a_n", "v_sp", "p_d")}
    if controller is not None:
        controller.reset()
    t0 = plant.time_s
    for v_sp, dwell in schedule:
        end = plant.time_s + dwell
        while plant.time_s < end - 1e-9:
            tm = plant.telemetry()
            if controller is None:
                ap.set_position_target(PositionTarget(pos=(nan, nan, z), vel=(v_sp, 0.0, nan)))
                a_n = tm.acceleration_sp_mps2[0]
            else:
                m = Measurement(plant.time_s, tm.velocity_mps[0], tm.velocity_mps[1], *tm.payload_angles_rad)
                a_n, a_e = controller.step(m, (v_sp, 0.0))
                ap.set_position_target(PositionTarget(pos=(nan, nan, z), acc=(a_n, a_e, nan)))
            tr = plant.truth()
            out["t"].append(plant.time_s - t0)
            out["t_vehicle"].append(plant.time_s)
            out["v_n"].append(tr.velocity_mps[0])
            out["theta_n"].append(tr.payload_angles_rad[0])
            out["theta_n_meas"].append(tm.payload_angles_rad[0])
            out["a_n"].append(a_n)
            out["v_sp"].append(v_sp)
            out["p_d"].append(tr.position_m[2])
            plant.advance(ts)
    return {k: np.asarray(v) for k, v in out.items()}
