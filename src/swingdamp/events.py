"""The mission's events and who hears them: one observer for :func:`swingdamp.mission.run_mission`
instead of a callback per kind of event.

An observer has any of these methods (:class:`MissionObserver`):

- ``say(text)``: a line for the pilot (fits, designs, warnings, hand-backs);
- ``progress(p)``: a :class:`swingdamp.flights.common.Progress` every tick (vehicle time);
- ``stage(name)``: a stage starting ("connecting", "identification", ..., then the final status);
- ``link_lost(reason)``: the autopilot's telemetry stopped (the companion stops commanding).

:class:`Observers` hands every event to each observer that has a method for it, in order: the
console (:class:`Console`), the Foxglove live view, the MQTT bridge.
"""

from __future__ import annotations

import math
import sys
from typing import Protocol


class MissionObserver(Protocol):
    def say(self, text: str) -> None: ...
    def progress(self, p) -> None: ...
    def stage(self, name: str) -> None: ...
    def link_lost(self, reason: str) -> None: ...


class Observers:
    """Several observers as one; ``None`` entries are left out."""

    def __init__(self, *observers):
        self.observers = [o for o in observers if o is not None]
        self._methods = {name: [getattr(o, name) for o in self.observers if callable(getattr(o, name, None))]
                         for name in ("say", "progress", "stage", "link_lost")}

    def say(self, text: str) -> None:
        for f in self._methods["say"]:
            f(text)

    def progress(self, p) -> None:
        for f in self._methods["progress"]:
            f(p)

    def stage(self, name: str) -> None:
        for f in self._methods["stage"]:
            f(name)

    def link_lost(self, reason: str) -> None:
        for f in self._methods["link_lost"]:
            f(reason)


class ProgressPrinter:
    """Prints a line when the step changes and every ``every_s`` of vehicle time."""

    def __init__(self, out=None, every_s: float = 5.0):
        self.out = out  # None: sys.stdout as it is at each line
        self.every = every_s
        self.last_step = None
        self.last_t = -math.inf

    def __call__(self, p) -> None:
        if p.step == self.last_step and p.t_s - self.last_t < self.every:
            return
        self.last_step, self.last_t = p.step, p.t_s
        step = f"step {p.step:>2}/{p.steps}" if p.step else "settling  "
        print(f"[{p.stage}] t={p.t_s:6.1f} s  {step}  v_sp N {p.v_sp[0]:+5.2f} E {p.v_sp[1]:+5.2f} m/s  "
              f"v N {p.velocity[0]:+5.2f} E {p.velocity[1]:+5.2f}  swing N {p.swing_deg[0]:+5.1f} "
              f"E {p.swing_deg[1]:+5.1f} deg", file=self.out or sys.stdout, flush=True)


class Console:
    """The terminal: lines as ``swingdamp: ...``, progress every few seconds (neither when
    ``quiet``), a lost link always (on stderr)."""

    def __init__(self, quiet: bool = False):
        self.quiet = quiet
        self._progress = None if quiet else ProgressPrinter()

    def say(self, text: str) -> None:
        if not self.quiet:
            print(f"swingdamp: {text}", flush=True)

    def progress(self, p) -> None:
        if self._progress is not None:
            self._progress(p)

    def link_lost(self, reason: str) -> None:
        print(f"swingdamp: LINK LOST: {reason}; stopped commanding, asked for Hold", file=sys.stderr, flush=True)
