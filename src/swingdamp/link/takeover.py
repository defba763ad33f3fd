"""Who is in charge of the vehicle (DESIGN.md section 4, "Who is in charge"), sans-I/O.

On a real vehicle the companion is never alone: the safety pilot's RC mode switch, a ground
station's Hold or Land, and PX4's own failsafes (battery, geofence, RC or data-link loss) change
the mode while the companion streams, and PX4 ignores the setpoints that keep arriving. The only
sign is the mode in HEARTBEAT / CURRENT_MODE (and the armed flag). :class:`ControlWatch` is fed
what the companion asked for (:meth:`ControlWatch.asked`) and what PX4 reports
(:meth:`ControlWatch.observe`); from the companion's first command that flies the vehicle on,
any mode change it did not ask for, and any disarm it did not ask for, is a :class:`Takeover`.
After one the run commands nothing more (:class:`swingdamp.link.session.Px4Session` enforces it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from swingdamp.link.px4 import Mode

# modes only a pilot's RC switch (or a ground station acting for one) selects: the companion never does
MANUAL_MODES = frozenset(m.name for m in (Mode.MANUAL, Mode.ALTCTL, Mode.POSCTL, Mode.STABILIZED))
# PX4's words when its commander acts on its own (failsafe framework, battery, geofence, RC and
# data-link loss); matched against the STATUSTEXTs around a takeover
_FAILSAFE_TEXT = re.compile(r"failsafe|battery|geofence|fence|link lost|rc lost|manual control lost|"
                            r"connection to .* lost|no rc|emergency", re.IGNORECASE)
TEXT_WINDOW_S = 3.0  # STATUSTEXTs this close to a takeover (session clock) explain it


@dataclass(frozen=True)
class Takeover:
    """A takeover as the companion saw it. ``at`` is the session's clock (the arrival of the
    HEARTBEAT / CURRENT_MODE that showed it), ``t_s`` vehicle time; modes by PX4's names as
    :func:`swingdamp.link.px4.mode_name` spells them."""

    at: float
    t_s: float
    mode: str  # PX4's mode after it
    was: str  # the mode before it
    disarmed: bool  # the vehicle was disarmed (not a mode change)

    def what(self) -> str:
        return "PX4 disarmed the vehicle" if self.disarmed else f"PX4 now in {self.mode}"

    def by(self, statustexts) -> str:
        """Who did it, from the STATUSTEXTs (``(at, severity, text)``) around it and the mode:
        PX4's failsafe (its own words), the pilot (a manual mode), or someone else."""
        near = [text for at, _, text in statustexts if abs(at - self.at) <= TEXT_WINDOW_S]
        failsafe = [text for text in near if _FAILSAFE_TEXT.search(text)]
        if failsafe:
            return f"PX4's failsafe: {failsafe[-1]!r}"
        if self.disarmed:
            return "the pilot or a ground station (kill switch or disarm command)"
        if self.mode in MANUAL_MODES:
            return "the pilot (RC mode switch)"
        return "a ground station or the pilot"

    def describe(self, statustexts=()) -> str:
        """``taken over (PX4 now in POSCTL, by the pilot (RC mode switch))``."""
        return f"taken over ({self.what()}, by {self.by(statustexts)})"


class ControlWatch:
    """Tells a takeover from the mode changes the companion asked for (pure, no clock).

    ``asked(modes)`` records a request whose outcome PX4 may report as any of ``modes`` (a
    DO_SET_MODE: that mode; NAV_TAKEOFF: Takeoff, then Hold; NAV_LAND: Land, then Hold once
    disarmed); the request before it stays allowed until the new one is seen in effect, so a
    late report of the old one is not mistaken for a takeover. ``observe`` is fed PX4's mode and
    armed flag from each of its HEARTBEATs and CURRENT_MODEs and returns the takeover, once.
    Before the companion's first command that flies the vehicle (``in_control``), changes are
    someone else's business and not a takeover.
    """

    def __init__(self) -> None:
        self.in_control = False
        self.allowed: frozenset[str] = frozenset()
        self._previous: frozenset[str] = frozenset()
        self.disarm_expected = False
        self.mode: str | None = None
        self.armed: bool | None = None
        self.takeover: Takeover | None = None

    def asked(self, modes=(), arm: bool = False, disarm: bool = False) -> None:
        """The companion sent a command: the mode names it may lead to; ``arm`` / ``disarm``:
        an arm request, or a request after which PX4 disarms by itself (land, disarm)."""
        self.in_control = True
        if modes:
            self._previous, self.allowed = self.allowed, frozenset(modes)
        if arm:
            self.disarm_expected = False
        if disarm:
            self.disarm_expected = True

    def observe(self, mode: str, armed: bool, at: float, t_s: float) -> Takeover | None:
        """PX4 reports ``mode`` and ``armed`` (a HEARTBEAT's or, with the last armed flag, a
        CURRENT_MODE's); the takeover this shows, the first time only."""
        was, was_armed = self.mode, self.armed
        self.mode, self.armed = mode, armed
        if was is None or self.takeover is not None or not self.in_control:
            return None
        if mode != was:
            if mode in self.allowed:
                self._previous = frozenset()  # the latest request is in effect
            elif mode not in self._previous:
                self.takeover = Takeover(at, t_s, mode, was, disarmed=False)
                return self.takeover
        if was_armed and not armed and not self.disarm_expected:
            self.takeover = Takeover(at, t_s, mode, was, disarmed=True)
            return self.takeover
        return None


__all__ = ["ControlWatch", "MANUAL_MODES", "Takeover"]
