"""Watching the payload during the damping flights: a pick-up or a drop, seen in the thrust.

Holding altitude, the vertical component of the thrust carries the weight of the vehicle and
the payload: T cos(roll) cos(pitch) = (m_Q + m_p) g / k_T on average (the swing's cable tension
averages to m_p g; vertical accelerations average to zero under the altitude hold). The
normalised thrust setpoint of ATTITUDE_TARGET is linear in force near hover (PX4's default
THR_MDL_FAC = 0), so the ratio of its vertical component to the same figure during the
identification flight is the ratio of the total masses: no thrust model and no configured mass
enter it. On our plant a 2 s mean of it stays within 1.2 % of the flight's mean through the
identification's steps (sensor noise on), so a change of more than ``THRESHOLD`` (5 %), held
for ``HOLD_S``, is a payload change: 0.05 kg on our 1 kg vehicle-plus-payload, seen 3-5 s after
it happens.

Pure and deterministic: one :meth:`PayloadMonitor.update` per control tick.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

WINDOW_S = 2.0  # the running mean's length (vehicle time)
THRESHOLD = 0.05  # relative change of the total mass that counts as a payload change
HOLD_S = 3.0  # how long the running mean must stay beyond the threshold: longer than the window, so that
# no burst shorter than HOLD_S - WINDOW_S (a climb, a gust) counts, however strong


def vertical_thrust(thrust, roll, pitch):
    """The normalised thrust's vertical component (scalars or arrays; angles in rad)."""
    return thrust * np.cos(roll) * np.cos(pitch)


def hover_thrust_of(log) -> float:
    """The mean vertical thrust over a log's OFFBOARD rows of identification (or of the stage
    given rows), the reference a :class:`PayloadMonitor` compares with; NaN without attitude."""
    from swingdamp.fit.signals import identification_rows

    sel = log.select(identification_rows(log))
    v = vertical_thrust(sel["thrust"], sel["roll"], sel["pitch"])
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else math.nan


@dataclass(frozen=True)
class PayloadChange:
    """What the monitor saw: at ``t_s`` (vehicle time) the total mass became ``ratio`` times
    what it was when the models were identified."""

    t_s: float
    ratio: float

    def payload_mass_kg(self, vehicle_mass_kg: float, payload_mass_kg: float) -> float:
        """The new payload mass (kg) if the vehicle's own mass did not change."""
        return self.ratio * (vehicle_mass_kg + payload_mass_kg) - vehicle_mass_kg

    def describe(self) -> str:
        return (f"the payload changed at t = {self.t_s:.1f} s: the thrust holding altitude is "
                f"{self.ratio - 1.0:+.1%} off the identification's (total mass x{self.ratio:.3f})")


class PayloadMonitor:
    """Running mean of the vertical thrust against ``reference`` (the identification flight's,
    :func:`hover_thrust_of`; None: the mean of the first ``window_s`` seen)."""

    def __init__(self, reference: float | None, ts: float, window_s: float = WINDOW_S,
                 threshold: float = THRESHOLD, hold_s: float = HOLD_S):
        self.reference = reference if reference is not None and math.isfinite(reference) and reference > 0 else None
        self.n = max(1, int(round(window_s / ts)))
        self.hold = max(1, int(round(hold_s / ts)))
        self.threshold = threshold
        self._buf: deque[float] = deque(maxlen=self.n)
        self._sum = 0.0
        self._beyond = 0

    @property
    def ratio(self) -> float:
        """The running mean over the reference (NaN until both exist)."""
        if self.reference is None or len(self._buf) < self.n:
            return math.nan
        return self._sum / len(self._buf) / self.reference

    def update(self, t_s: float, thrust: float, roll: float, pitch: float) -> PayloadChange | None:
        """One tick; a :class:`PayloadChange` the tick the change is confirmed, else None."""
        v = float(vertical_thrust(thrust, roll, pitch))
        if not math.isfinite(v):
            return None
        if len(self._buf) == self.n:
            self._sum -= self._buf[0]
        self._buf.append(v)
        self._sum += v
        if len(self._buf) < self.n:
            return None
        if self.reference is None:
            self.reference = self._sum / self.n
            return None
        r = self.ratio
        self._beyond = self._beyond + 1 if abs(r - 1.0) > self.threshold else 0
        if self._beyond == self.hold:
            return PayloadChange(t_s, r)
        return None
