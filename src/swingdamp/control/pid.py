"""The baseline: the autopilot's own velocity PID (PX4's MPC_XY_VEL_*), flown by sending it the
velocity reference as N/E velocity setpoints. A controller object like the others so that the
damping flight treats every row of the comparison the same way."""

from __future__ import annotations

from swingdamp.control.base import Measurement, SetpointKind


class AutopilotPID:
    name = "PID"
    kind = SetpointKind.VELOCITY

    def __init__(self) -> None:
        self.last_compute_s = 0.0
        self.last_compute_cpu_s = 0.0

    def reset(self) -> None:
        pass

    def step(self, m: Measurement, reference: tuple[float, float]) -> tuple[float, float]:
        """The velocity reference (v_N, v_E) in m/s, unchanged: PX4 flies it."""
        return reference

    def observe(self, m: Measurement, reference: tuple[float, float]) -> None:
        pass

    def state(self) -> dict:
        return {}
