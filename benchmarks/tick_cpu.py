"""CPU budget of the 30 ms control tick (issue "Real time on a companion computer", item 3).

Per repeat, in the same process and one after the other: a short identification flight
(``flightplans/id_only.toml`` cut to STEPS steps) in lockstep through
:class:`swingdamp.sim.lockstep.LockstepVehicle` (companion + MAVLink bytes both ways + plant), then
the plant alone flying velocity steps for the same vehicle time (as benchmarks/plant_speed.py).
Prints, as medians over REPEATS, the wall and CPU time per 30 ms tick (ms) of each, and the
ratio of the two real-time factors (target >= 0.5): the share of the lockstep run's time that is
the plant's (also in CPU time, steadier on a shared machine). ``--decode-all``: the companion's
codec decodes every frame (as before ``MavlinkCodec.decode_only``). Last line:
``lockstep/plant ratio: X`` (wall time).
"""

from __future__ import annotations

import asyncio
import dataclasses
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
from swingdamp.sim.autopilot import PositionTarget  # noqa: E402
from swingdamp.sim.params import Scenario  # noqa: E402
from swingdamp.sim.plant import Plant  # noqa: E402
from swingdamp.sim.scripted import SETPOINT_PERIOD_S, enter_offboard, take_off  # noqa: E402

REPEATS = 5
STEPS = 8  # identification steps flown (about 60 s of vehicle time with takeoff and landing)
DECODE_ONLY = "--decode-all" not in sys.argv  # the companion decodes only what its session reads


def lockstep_run(plan) -> tuple[float, float, float]:
    """(vehicle s, wall s, CPU s) of one lockstep identification flight."""
    vehicle = lockstep_vehicle(plan, Scenario(seed=1))  # as run_lockstep, keeping the plant's clock
    if not DECODE_ONLY:  # as before MavlinkCodec.decode_only: every frame taken apart
        vehicle.codec.decode_only(None)
    with tempfile.TemporaryDirectory() as out:
        w0, c0 = time.perf_counter(), time.process_time()
        result = asyncio.run(run_mission(vehicle, plan, Path(out), report=False))
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if result.status.value not in ("ok", "degraded"):
        raise SystemExit(f"the flight failed: {result.status_text}")
    return vehicle.plant.time_s, wall, cpu


def plant_run(vehicle_s: float) -> tuple[float, float, float]:
    """(vehicle s, wall s, CPU s) of the plant alone flying velocity steps for ``vehicle_s``."""
    plant = Plant(Scenario(seed=1))
    plant.warm_up()
    nan = float("nan")
    w0, c0 = time.perf_counter(), time.process_time()
    t_end = plant.time_s + vehicle_s
    z = take_off(plant, 2.5)
    enter_offboard(plant, PositionTarget(pos=(nan, nan, z), vel=(0.0, 0.0, nan)))
    v_n = 1.0
    while plant.time_s < t_end:
        for _ in range(int(round(5.0 / SETPOINT_PERIOD_S))):
            plant.autopilot.set_position_target(PositionTarget(pos=(nan, nan, z), vel=(v_n, 0.0, nan)))
            plant.advance(SETPOINT_PERIOD_S)
        v_n = -v_n
    return vehicle_s, time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    plan = load_plan(ROOT / "flightplans" / "id_only.toml")
    ident = plan.identification
    plan = dataclasses.replace(plan, identification=dataclasses.replace(ident, steps=ident.steps[:STEPS]))
    ticks_per_s = 1.0 / plan.sample_time_s
    print(f"companion codec decodes {'only the session ids' if DECODE_ONLY else 'every frame'}")
    lockstep_run(dataclasses.replace(plan, identification=dataclasses.replace(ident, steps=ident.steps[:1])))  # warm-up
    rows = {"lockstep": [], "plant": []}
    ratios, cpu_ratios = [], []
    for i in range(REPEATS):
        lv, lw, lc = lockstep_run(plan)
        pv, pw, pc = plant_run(lv)
        rows["lockstep"].append((lw / (lv * ticks_per_s), lc / (lv * ticks_per_s), lv / lw))
        rows["plant"].append((pw / (pv * ticks_per_s), pc / (pv * ticks_per_s), pv / pw))
        ratios.append((lv / lw) / (pv / pw))
        cpu_ratios.append((lv / lc) / (pv / pc))
        print(f"repeat {i + 1}: lockstep {lv:.0f} s in {lw:.1f} s ({lv / lw:.1f}x), plant {pv / pw:.1f}x, "
              f"ratio {ratios[-1]:.3f}", flush=True)
    for name, r in rows.items():
        wall, cpu, rtf = (statistics.median(c) for c in zip(*r))
        print(f"{name:8s}: {wall * 1e3:.2f} ms wall, {cpu * 1e3:.2f} ms CPU per 30 ms tick; {rtf:.1f}x real time")
    codec = (statistics.median(r[1] for r in rows["lockstep"]) - statistics.median(r[1] for r in rows["plant"]))
    print(f"companion + link (lockstep - plant): {codec * 1e3:.2f} ms CPU per tick")
    print(f"lockstep/plant ratio in CPU time: {statistics.median(cpu_ratios):.3f}")
    print(f"lockstep/plant ratio: {statistics.median(ratios):.3f}")


if __name__ == "__main__":
    main()
