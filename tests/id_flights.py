"""Identification flights of the plant for the identification tests: the companion's own
identification stage flown through the lockstep vehicle, cached per payload: in this process,
and on disk for every pytest-xdist worker of the same session (``$SWINGDAMP_ID_FLIGHTS``, set by
tests/conftest.py in the controller: the first worker to need a flight flies it, under a lock,
the others read its log)."""

from __future__ import annotations

import fcntl
import functools
import os
import tempfile
import tomllib
from pathlib import Path

from swingdamp.logs import FlightLog, read_log
from swingdamp.sim.lockstep import run_lockstep
from swingdamp.plan.flight_plan import plan_from_mapping
from swingdamp.sim.params import PayloadParams, Scenario

ID_GAINS = {"MPC_XY_VEL_P_ACC": 1.5, "MPC_XY_VEL_I_ACC": 0.3, "MPC_XY_VEL_D_ACC": 0.2}
_RUNS = Path(os.environ.get("SWINGDAMP_ID_FLIGHTS") or tempfile.mkdtemp(prefix="swingdamp-id-flights-"))


def id_plan(seed: int = 2021, count: int = 30):
    return plan_from_mapping({
        "name": "id_test",
        "safety": {"max_horizontal_speed_mps": 2.5, "geofence_radius_m": 40.0, "altitude_max_m": 10.0},
        "identification": {"axis": "N", "settle_s": 3.0, "gains": ID_GAINS,
                           "generated": {"seed": seed, "count": count, "amplitude_mps": 1.5, "dwell_min_s": 4.0,
                                         "dwell_max_s": 7.0}}})


def short_id_plan(count: int, connection: str | None = None, **sections):
    """flightplans/id_only.toml with ``count`` generated steps, the connection URL, and whole
    extra sections (e.g. ``mqtt={"url": ...}``, ``foxglove={"listen": ...}``)."""
    data = tomllib.loads((Path(__file__).resolve().parent.parent / "flightplans" / "id_only.toml").read_text())
    data["identification"]["generated"]["count"] = count
    data.update(sections)
    if connection:
        data["connection"]["url"] = connection
    return plan_from_mapping(data, "short_id")


@functools.lru_cache(maxsize=None)
def id_flight(payload_mass_kg: float, cable_length_m: float, seed: int = 2021, count: int = 30) -> FlightLog:
    s = Scenario(payload=PayloadParams(mass_kg=payload_mass_kg, cable_length_m=cable_length_m), seed=seed)
    out = _RUNS / f"mp{payload_mass_kg}-l{cable_length_m}-s{seed}-n{count}"
    done = out / "flown"  # written once the flight's log is complete
    _RUNS.mkdir(parents=True, exist_ok=True)
    with open(_RUNS / f"{out.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another worker flying the same flight: wait for it
        if not done.exists():
            result = run_lockstep(id_plan(seed, count), s, out, report=False)
            assert result.status.value == "ok", result.status_text
            done.write_text(result.log)
    return read_log(done.read_text())
