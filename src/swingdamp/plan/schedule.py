"""The step schedule of a plan: velocity steps laid out in vehicle time.

``StepSchedule(steps, lead_s, tail_s)``: ``lead_s`` of hover (reference 0) before the first step,
the steps one after another, then ``tail_s`` of hover. ``at(t)`` gives (step index, (v_N, v_E))
at ``t`` seconds after the schedule's start; index 0 is hover. The identification flight holds
zero before and after its steps; the damping flight hovers under the autopilot's PID for
``settle_s`` and then flies the steps (no tail).
"""

from __future__ import annotations

from dataclasses import dataclass

from swingdamp.plan.flight_plan import Step


@dataclass(frozen=True)
class StepWindow:
    """One step: from ``t0_s`` to ``t1_s`` (schedule time), the reference goes from
    ``v_from`` to ``v_to`` (m/s, N and E)."""

    index: int  # 1-based
    t0_s: float
    t1_s: float
    v_from: tuple[float, float]
    v_to: tuple[float, float]


class StepSchedule:
    def __init__(self, steps: tuple[Step, ...] | list[Step], lead_s: float = 0.0, tail_s: float = 0.0):
        self.steps = tuple(steps)
        self.lead_s, self.tail_s = float(lead_s), float(tail_s)
        windows, t, v = [], self.lead_s, (0.0, 0.0)
        for i, s in enumerate(self.steps, 1):
            to = (s.v_n_mps, s.v_e_mps)
            windows.append(StepWindow(i, t, t + s.dwell_s, v, to))
            t, v = t + s.dwell_s, to
        self.windows = tuple(windows)
        self.steps_end_s = t
        self.total_s = t + self.tail_s

    def __len__(self) -> int:
        return len(self.steps)

    def at(self, t_s: float) -> tuple[int, tuple[float, float]]:
        """(step index 1.., or 0 outside the steps, (v_N, v_E) reference in m/s) at ``t_s``."""
        for w in self.windows:
            if w.t0_s <= t_s < w.t1_s:
                return w.index, w.v_to
        return 0, (0.0, 0.0)


class ScheduleClock:
    """Schedule time from vehicle time, stopped while the schedule is paused (a ground station's
    ``pause`` over MQTT), so that it resumes where it stopped. Without a pause it is exactly
    ``t_s - t_first``; the report replays it over a log's rows to get the same times."""

    def __init__(self) -> None:
        self.t0: float | None = None
        self.last = 0.0
        self.paused_s = 0.0

    def elapsed(self, t_s: float, paused: bool = False) -> float:
        """Schedule seconds at vehicle time ``t_s`` (s); ``paused``: the schedule is held at this tick."""
        if self.t0 is None:
            self.t0 = self.last = t_s
        if paused:
            self.paused_s += t_s - self.last
        self.last = t_s
        return (t_s - self.t0) - self.paused_s
