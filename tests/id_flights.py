"""Cached in-process identification flights of the plant for the identification tests."""

from __future__ import annotations

import functools

from companion.inprocess import identification_log
from companion.logs import FlightLog
from companion.plans import generate_steps
from sim.params import PayloadParams, Scenario

ID_GAINS = (("MPC_XY_VEL_P_ACC", 1.5), ("MPC_XY_VEL_I_ACC", 0.3), ("MPC_XY_VEL_D_ACC", 0.2))


@functools.lru_cache(maxsize=None)
def id_flight(payload_mass_kg: float, cable_length_m: float, seed: int = 2021, count: int = 30) -> FlightLog:
    s = Scenario(payload=PayloadParams(mass_kg=payload_mass_kg, cable_length_m=cable_length_m), seed=seed)
    return identification_log(s, generate_steps(seed, count, 1.5, 4.0, 7.0), ID_GAINS)
