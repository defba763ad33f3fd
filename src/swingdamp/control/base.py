"""The controller contract: plain objects stepped once per Ts of vehicle time.

``reset()``; ``step(measurement, reference) -> (x_N, x_E)``, where ``kind`` says what the pair
is: acceleration setpoints (m/s^2, NED) for the damping controllers, or velocity setpoints (m/s)
for the autopilot's own PID (the baseline); ``last_compute_s`` is the wall time the last step
took (``time.perf_counter``, logged, never decided on), ``last_compute_cpu_s`` its CPU time
(``time.thread_time``: what a slower computer scales; 0 where a controller computes nothing),
and ``state()`` returns what is worth logging.
"""

from __future__ import annotations

import enum
import gc
import math
import time
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class Measurement:
    """What a controller sees at a tick (SI, NED, rad)."""

    t_s: float
    v_n: float
    v_e: float
    theta_n: float
    theta_e: float


class SetpointKind(enum.Enum):
    VELOCITY = "velocity"  # N/E velocity + D position: the autopilot's velocity PID flies it
    ACCELERATION = "acceleration"  # N/E acceleration + D position (type_mask 2363)


class AxisController(Protocol):
    def reset(self) -> None: ...
    def step(self, v: float, theta: float, v_sp: float) -> float: ...
    def observe(self, v: float, theta: float, v_sp: float) -> None: ...
    def state(self) -> dict: ...


class Controller(Protocol):
    name: str
    kind: SetpointKind
    last_compute_s: float
    last_compute_cpu_s: float

    def reset(self) -> None: ...
    def step(self, m: Measurement, reference: tuple[float, float]) -> tuple[float, float]: ...
    def observe(self, m: Measurement, reference: tuple[float, float]) -> None:
        """A tick at which nothing can be sent (missed, filled from the autopilot's samples):
        update what estimates and integrates; the last output stays in effect."""
    def state(self) -> dict: ...


class TwoAxis:
    """North and East flown by two instances of the same per-axis design."""

    kind = SetpointKind.ACCELERATION

    def __init__(self, name: str, north: AxisController, east: AxisController, max_acc_mps2: float = math.inf):
        self.name = name
        self.north, self.east = north, east
        self.max_acc = max_acc_mps2
        self.last_compute_s = 0.0
        self.last_compute_cpu_s = 0.0  # the same step's CPU time (this thread's), s

    def reset(self) -> None:
        self.north.reset()
        self.east.reset()

    def step(self, m: Measurement, reference: tuple[float, float]) -> tuple[float, float]:
        # No garbage collection inside the step: one that a step's few allocations would trigger
        # (a full one of a flight's heap takes milliseconds) runs after it, so that the compute
        # time is the controller's own (the loop monitor sees any pause). The step allocates no
        # container that outlives it.
        gc_on = gc.isenabled()
        if gc_on:
            gc.disable()
        try:
            t0, c0 = time.perf_counter(), time.thread_time()
            a_n = self.north.step(m.v_n, m.theta_n, reference[0])
            a_e = self.east.step(m.v_e, m.theta_e, reference[1])
            norm = math.hypot(a_n, a_e)
            if norm > self.max_acc:  # the plan's bound on the horizontal acceleration setpoint
                a_n, a_e = a_n * self.max_acc / norm, a_e * self.max_acc / norm
            self.last_compute_s = time.perf_counter() - t0
            self.last_compute_cpu_s = time.thread_time() - c0
        finally:
            if gc_on:
                gc.enable()
        return a_n, a_e

    def hold_integrators(self, hold: bool) -> None:
        """Hold (True) or run the axes' integral action, where they have one (the LQR's)."""
        for axis in (self.north, self.east):
            if hasattr(axis, "integrating"):
                axis.integrating = not hold

    def observe(self, m: Measurement, reference: tuple[float, float]) -> None:
        self.north.observe(m.v_n, m.theta_n, reference[0])
        self.east.observe(m.v_e, m.theta_e, reference[1])

    def state(self) -> dict:
        out = {f"n_{k}": v for k, v in self.north.state().items()}
        out.update({f"e_{k}": v for k, v in self.east.state().items()})
        return out
