"""Real-time factor of the plant in-process (issue 2 target: >= 50).

Default scenario (single pendulum, sensor noise on, physics 1 kHz, controllers at their rates),
flying takeoff and velocity steps under the autopilot for 200 s of vehicle time. The numba
kernels are compiled (or loaded from cache) before timing. Repeats 5 times; prints each run,
the median, and as the last line ``real-time factor: X`` (the median).
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from swingdamp.sim.params import Scenario  # noqa: E402
from swingdamp.sim.plant import Plant  # noqa: E402
from swingdamp.sim.autopilot import PositionTarget  # noqa: E402
from swingdamp.sim.scripted import SETPOINT_PERIOD_S, enter_offboard, take_off  # noqa: E402

VEHICLE_TIME_S = 200.0


def one_run() -> float:
    plant = Plant(Scenario())
    steps = [(1.0, 10.0), (0.0, 10.0), (-1.0, 10.0), (0.0, 10.0)] * 4
    nan = float("nan")
    t0 = time.perf_counter()
    z = take_off(plant, 2.5)
    enter_offboard(plant, PositionTarget(pos=(nan, nan, z), vel=(0.0, 0.0, nan)))
    for v_n, dwell in steps:  # N velocity steps streamed at 50 Hz, as an offboard client would
        for _ in range(int(round(dwell / SETPOINT_PERIOD_S))):
            plant.autopilot.set_position_target(PositionTarget(pos=(nan, nan, z), vel=(v_n, 0.0, nan)))
            plant.advance(SETPOINT_PERIOD_S)
    plant.advance_to(VEHICLE_TIME_S)
    wall = time.perf_counter() - t0
    return plant.time_s / wall


def main() -> None:
    Plant(Scenario()).advance(1.0)  # JIT warm-up
    runs = []
    for i in range(5):
        rtf = one_run()
        runs.append(rtf)
        print(f"run {i + 1}: {VEHICLE_TIME_S:.0f} s of vehicle time at {rtf:.1f}x real time", flush=True)
    print(f"median over {len(runs)} runs, min {min(runs):.1f}, max {max(runs):.1f}")
    print(f"real-time factor: {statistics.median(runs):.1f}")


if __name__ == "__main__":
    main()
