"""Wall time of the whole id_then_damp mission in lockstep (issue 9 target: >= 20x real time).

The companion's stages fly ``flightplans/id_then_damp.toml`` (identification, fits, PID / LQR /
MPC damping) against the default plant (0.2 kg on 1 m, sensor noise on) in this process through
:class:`swingdamp.sim.lockstep.LockstepVehicle`: real MAVLink bytes both ways, no sockets, no pacing.
The fits (in a worker thread, vehicle time frozen) count in the wall time, the report at the end
does not (benchmarks/campaign.py counts it). Three runs; prints
each, and as the last line ``lockstep real-time factor: X`` (the median).
"""

from __future__ import annotations

import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.mission import run_mission  # noqa: E402
from swingdamp.sim.lockstep import lockstep_vehicle  # noqa: E402
from swingdamp.plan.flight_plan import load_plan  # noqa: E402
from swingdamp.sim.params import Scenario  # noqa: E402


def one_run(plan, seed: int) -> tuple[float, float, float]:
    vehicle = lockstep_vehicle(plan, Scenario(seed=seed))  # compiles or loads the kernels first
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        result = asyncio.run(run_mission(vehicle, plan, Path(out), report=False))  # the flight, not the figures
        wall = time.perf_counter() - t0
    if result.status.value not in ("ok", "degraded"):  # degraded: flown to the end, a step not damped
        raise SystemExit(f"the mission failed: {result.status_text}")
    vehicle_s = vehicle.plant.time_s
    return vehicle_s, wall, vehicle_s / wall, result.status_text


def main() -> None:
    plan = load_plan(ROOT / "flightplans" / "id_then_damp.toml")
    factors = []
    for i in range(3):
        vehicle_s, wall, factor, status = one_run(plan, seed=i)
        factors.append(factor)
        print(f"run {i + 1}: {vehicle_s:.0f} s of vehicle time in {wall:.1f} s: {factor:.1f}x real time ({status})",
              flush=True)
    print(f"median over {len(factors)} runs, min {min(factors):.1f}, max {max(factors):.1f}")
    print(f"lockstep real-time factor: {statistics.median(factors):.1f}")


if __name__ == "__main__":
    main()
