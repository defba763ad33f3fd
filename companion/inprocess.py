"""Identification flights of the built-in plant in-process, without MAVLink, recorded as the
FlightLog the companion would write: the same telemetry on the same Ts grid (used by tests and
benchmarks where many flights are needed quickly)."""

from __future__ import annotations

import numpy as np

from companion.logs import FlightLog
from companion.plans import Step
from sim.params import Scenario
from sim.plant import Plant
from sim.scripted import fly_velocity_steps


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
