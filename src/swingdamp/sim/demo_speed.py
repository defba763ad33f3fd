"""What speed factor this machine sustains for the demo over UDP.

The demo runs the plant as its own process at N times real time and the companion at the same
vehicle-time rate; on a companion-class computer 10x is more than either can keep up with, and a
companion that falls behind misses ticks and PX4's offboard deadline. The probe flies the
plant's PX4 protocol and the companion's session in lockstep in this process for a few seconds
of vehicle time (connect, the stream-rate check, then the 30 ms ticks with an LQR stepping on
each): the wall time per vehicle second it takes is both sides' CPU cost, the same codec, session
and physics as over UDP. The speed is chosen so that this cost, times the speed, stays within
``BUDGET`` of one core: room for the other side's jitter, the kernel's UDP work and whatever else
the machine is doing.

CPU is not all: on a machine whose cores are taken by other work the companion waits for the
scheduler, and at N x every wall millisecond of waiting is N ms of vehicle time (PX4 wants a
setpoint at least every 50 ms of its time; a tick is 30 ms). A second probe, a loop that works
1 ms and sleeps 1 ms (the companion's duty at speed), measures how late this machine wakes it
(p99, wall): the speed also keeps that lateness within ``LATE_BUDGET_S`` of vehicle time.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from swingdamp.plan.flight_plan import DEFAULT_SAMPLE_TIME_S

MAX_SPEED = 10.0
MIN_SPEED = 1.0
BUDGET = 0.6  # of one core, for both sides together, per second of wall time
PROBE_TICKS_S = 2.0  # vehicle seconds of control ticks after connecting
LATE_BUDGET_S = 0.008  # vehicle seconds of scheduling lateness allowed (about a quarter of a tick)
PROOF_OF_LIFE_S = 0.05  # PX4's offboard stream must come at 20 Hz or more (of its time)


@dataclass(frozen=True)
class SpeedChoice:
    speed: float  # the plant's speed factor to fly at (NaN when the machine cannot keep up at 1x)
    cost_s_per_s: float  # wall seconds this machine needs per vehicle second, both sides
    reason: str
    late_s: float = 0.0  # p99 of the scheduler's lateness waking a busy loop (wall s)

    @property
    def feasible(self) -> bool:
        return math.isfinite(self.speed)


def pick_speed(cost_s_per_s: float, late_s: float = 0.0, budget: float = BUDGET,
               late_budget_s: float = LATE_BUDGET_S) -> SpeedChoice:
    """The largest whole speed factor in [1, 10] whose CPU cost fits ``budget`` and whose
    scheduling lateness (``late_s`` wall, times the speed) fits ``late_budget_s`` (pure)."""
    by_cpu = budget / cost_s_per_s if cost_s_per_s > 0 else math.inf
    by_late = late_budget_s / late_s if late_s > 0 else math.inf
    if late_s <= PROOF_OF_LIFE_S / 2:  # at 1x a late tick is late, not lost: only PX4's deadline refuses
        by_late = max(by_late, MIN_SPEED)
    pct, late_ms = cost_s_per_s * 100.0, late_s * 1e3
    measured = f"the plant and the companion need {pct:.1f} % of a core at 1x here and the scheduler wakes a " \
               f"busy loop up to {late_ms:.1f} ms late (p99)"
    fits = min(by_cpu, by_late)
    if fits < MIN_SPEED:
        why = (f"more than the {budget * 100:.0f} % of a core the demo allows itself" if by_cpu < MIN_SPEED else
               f"more than the {late_budget_s * 1e3:.0f} ms of vehicle time a tick can be late")
        return SpeedChoice(math.nan, cost_s_per_s, f"{measured}: {why}; this machine cannot fly the demo in real time",
                           late_s)
    speed = float(min(MAX_SPEED, math.floor(fits + 1e-9)))
    limit = ("the demo's maximum" if speed == MAX_SPEED else f"{budget * 100:.0f} % of a core" if by_cpu <= by_late
             else f"{late_budget_s * 1e3:.0f} ms of lateness in vehicle time")
    return SpeedChoice(speed, cost_s_per_s, f"{measured}; {speed:g}x keeps them within {limit}", late_s)


def measure_lateness(duration_s: float = 1.0, busy_s: float = 0.001, sleep_s: float = 0.001) -> float:
    """p99 of how late (wall s) an event loop that works ``busy_s`` and sleeps ``sleep_s`` is
    woken on this machine now."""
    async def probe() -> float:
        lags = []
        end = time.perf_counter() + duration_s
        while time.perf_counter() < end:
            t = time.perf_counter()
            while time.perf_counter() - t < busy_s:
                pass
            t = time.perf_counter()
            await asyncio.sleep(sleep_s)
            lags.append(time.perf_counter() - t - sleep_s)
        lags.sort()
        return max(0.0, lags[int(0.99 * (len(lags) - 1))])

    return asyncio.run(probe())


def measure_cost(seed: int | None = None) -> float:
    """Wall seconds per vehicle second of the lockstep probe (the numba kernels loaded first)."""
    from swingdamp.control.base import Measurement, TwoAxis
    from swingdamp.control.lqr import AxisLQR
    from swingdamp.fit.physical import PendulumParams
    from swingdamp.sim.lockstep import LockstepVehicle
    from swingdamp.sim.params import PayloadParams, Scenario, VehicleParams
    from swingdamp.sim.plant import Plant

    scen = Scenario() if seed is None else Scenario(seed=seed)
    plant = Plant(scen)
    plant.warm_up()
    vehicle = LockstepVehicle(plant, sample_time_s=DEFAULT_SAMPLE_TIME_S)
    p = PendulumParams(VehicleParams().mass_kg, PayloadParams().mass_kg, PayloadParams().cable_length_m, 0.001, 0.1)
    lqr = TwoAxis("LQR", AxisLQR(p, vehicle.sample_time_s), AxisLQR(p, vehicle.sample_time_s))

    async def probe() -> tuple[float, float]:
        t0, v0 = time.perf_counter(), plant.time_s
        await vehicle.connect()
        lqr.reset()
        end = plant.time_s + PROBE_TICKS_S
        async for s in vehicle.telemetry.ticks():
            th = [a if a == a else 0.0 for a in s.payload_angles]
            lqr.step(Measurement(s.t_s, s.velocity_ned[0], s.velocity_ned[1], *th), (0.0, 0.0))
            if s.t_s >= end:
                break
        return time.perf_counter() - t0, plant.time_s - v0

    wall, vehicle_s = asyncio.run(probe())
    return wall / vehicle_s
