"""Input shaping, the practitioner's baseline: the autopilot's own velocity PID flies a velocity
reference passed through a zero-vibration shaper tuned to the swing.

A shaper convolves the reference with impulses A_i at times t_i, chosen so that the swing mode
(damped frequency f_d, damping ratio zeta) the reference excites is cancelled at the end of
the last impulse: with K = exp(-zeta pi / sqrt(1 - zeta^2)) and the half period T = 1 / (2 f_d),

    ZV:  A = [1, K] / (1 + K),               t = [0, T]
    ZVD: A = [1, 2K, K^2] / (1 + K)^2,       t = [0, T, 2T]   (robust to frequency error)

(Singer and Seering 1990). The mode is that of the swing under the velocity PID that flies the
shaped reference, from the identified pendulum (:func:`swingdamp.fit.whitebox.closed_loop_swing_mode`),
so the shaper needs no payload-angle measurement in flight. The shaped reference reaches the
step's value T (ZV) or 2T (ZVD) late: that delay is the shaper's cost, and the step figures,
taken against the unshaped reference, show it.
"""

from __future__ import annotations

import math
from collections import deque

from swingdamp.control.base import Measurement, SetpointKind


def shaper_impulses(kind: str, f_d_hz: float, zeta: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(amplitudes, times in s) of a ``"ZV"`` or ``"ZVD"`` shaper for the damped frequency
    ``f_d_hz`` (Hz) and damping ratio ``zeta``; the amplitudes sum to 1."""
    if not f_d_hz > 0 or not 0 <= zeta < 1:
        raise ValueError(f"a shaper needs f_d > 0 and 0 <= zeta < 1, got f_d = {f_d_hz}, zeta = {zeta}")
    K = math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta * zeta))
    half = 0.5 / f_d_hz
    if kind == "ZV":
        return (1.0 / (1 + K), K / (1 + K)), (0.0, half)
    if kind == "ZVD":
        n = (1 + K) ** 2
        return (1.0 / n, 2 * K / n, K * K / n), (0.0, half, 2 * half)
    raise ValueError(f"unknown shaper {kind!r} (ZV or ZVD)")


class ShapedPID:
    """The autopilot's velocity PID flying the shaped reference (velocity setpoints, both axes)."""

    kind = SetpointKind.VELOCITY

    def __init__(self, shaper: str, f_d_hz: float, zeta: float):
        self.name = f"PID+{shaper}"
        self.shaper, self.f_d_hz, self.zeta = shaper, f_d_hz, zeta
        self.amplitudes, self.times = shaper_impulses(shaper, f_d_hz, zeta)
        self.last_compute_s = 0.0
        self.last_compute_cpu_s = 0.0
        self.reset()

    def reset(self) -> None:
        self._changes: deque[tuple[float, tuple[float, float]]] = deque()  # (t_s, reference from then on)

    def _reference_at(self, t_s: float) -> tuple[float, float]:
        ref = (0.0, 0.0)
        for t, r in self._changes:
            if t > t_s + 1e-9:
                break
            ref = r
        return ref

    def _record(self, m: Measurement, reference: tuple[float, float]) -> None:
        ref = (float(reference[0]), float(reference[1]))
        if not self._changes or self._changes[-1][1] != ref:
            self._changes.append((m.t_s, ref))
        horizon = m.t_s - self.times[-1]
        while len(self._changes) > 1 and self._changes[1][0] <= horizon + 1e-9:
            self._changes.popleft()  # older changes are superseded by one still inside the window

    def step(self, m: Measurement, reference: tuple[float, float]) -> tuple[float, float]:
        """The shaped velocity reference (v_N, v_E) in m/s at ``m.t_s`` (vehicle time)."""
        self._record(m, reference)
        n = e = 0.0
        for a, t in zip(self.amplitudes, self.times):
            rn, re = self._reference_at(m.t_s - t)
            n += a * rn
            e += a * re
        return n, e

    def observe(self, m: Measurement, reference: tuple[float, float]) -> None:
        self._record(m, reference)

    def state(self) -> dict:
        return {}
