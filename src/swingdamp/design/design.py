"""The damping design as typed results: each controller's :class:`ControllerDesign` (its gain or
shaper, the loop delay it was designed for and the delay it tolerates on its own model) and the
flight's :class:`Design` (built by :func:`swingdamp.design.factory.design_damping`)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class ControllerDesign:
    """One controller's design figures; ``as_dict()`` is its entry in summary.json ``designs``."""

    name: str
    designed_for_s: float | None = None  # loop delay (s) the law was designed for (an acceleration controller)
    tolerates_s: float | None = None  # loop delay (s) it still settles at on its own model (swingdamp.design.margins)
    gain: tuple[float, ...] | None = None  # the LQR's K (MinTime's LQR around its profiles)
    Q: tuple[float, ...] | None = None  # the LQR's weights as designed (rescaled to the identified swing)
    gain_norm: float | None = None  # the MPC's first-move gain on the state, |K_x|
    shaper: str | None = None  # a shaped PID: "ZV"/"ZVD", tuned to f_d_hz (Hz) and zeta
    f_d_hz: float | None = None
    zeta: float | None = None
    impulses: tuple[tuple[float, float], ...] = ()  # the shaper's (amplitude, time s)
    fallback_from_s: float | None = None  # flown at designed_for_s because the design for this did not settle

    def as_dict(self) -> dict:
        if self.shaper is not None:
            out = {"shaper": self.shaper, "f_d_hz": self.f_d_hz, "zeta": self.zeta, "impulses": list(self.impulses)}
        elif self.gain is not None:
            out = {"gain": list(self.gain), "Q": list(self.Q), "designed_for_s": self.designed_for_s,
                   "tolerates_s": self.tolerates_s}
        else:
            out = {"gain_norm": self.gain_norm, "designed_for_s": self.designed_for_s, "tolerates_s": self.tolerates_s}
        if self.fallback_from_s is not None:
            out["fallback_from_s"] = self.fallback_from_s
        return out

    @property
    def settles(self) -> bool:
        """It settles on its own model at the delay it was designed for (a shaper: always)."""
        return self.tolerates_s is None or self.tolerates_s >= 0.0

    def describe(self) -> str:
        """The line the mission says about it."""
        if self.shaper is not None:
            return (f"{self.name}: {self.shaper} shaper on the swing under PX4's velocity PID, f_d = "
                    f"{self.f_d_hz:.3f} Hz, zeta = {self.zeta:.3f}, impulses at "
                    f"{', '.join(f'{t:.2f}' for _, t in self.impulses)} s")
        gain = (f"K = [{', '.join(f'{k:.3f}' for k in self.gain)}]" if self.gain is not None
                else f"|K_x| = {self.gain_norm:.3f}")
        return (f"{self.name}: {gain}, designed for {self.designed_for_s * 1e3:.0f} ms of loop delay, "
                f"tolerates {self.tolerates_s * 1e3:.0f} ms on its model")


@dataclass
class Design:
    """The damping flight's controllers as designed (picklable: built in a worker process) with
    their design figures (none for the plain PID), what the design said, the designs it refused,
    the swing estimator and the swing period (s)."""

    controllers: list
    designs: dict[str, ControllerDesign] = field(default_factory=dict)
    said: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)
    estimator: object | None = None
    swing_period_s: float | None = None

    def summary(self) -> dict[str, dict]:
        """summary.json ``designs``: per controller, its figures."""
        return {name: d.as_dict() for name, d in self.designs.items()}
