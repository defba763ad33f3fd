"""The damping controllers a plan can name, as a registry of specs: what each flies (its setpoint
kind), which fitted models and whether the payload's swing angles it needs, and its shaper.

Everything that asks "what is this controller?" asks :func:`spec_of` (plans' validation, the fit's
choice of models, flyability, the mission's "did it damp?") instead of testing names. A
controller re-designed after a re-identification flies as ``NAME-refit`` (``NAME-refitN`` from
the second one on, :func:`refit_name`); :func:`base_name` gives ``NAME`` back.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from swingdamp.control.base import SetpointKind
from swingdamp.fit.model import ModelKind


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    setpoint: SetpointKind  # VELOCITY: PX4's velocity PID flies it; ACCELERATION: the controller's own law
    models: frozenset[ModelKind] = frozenset()  # the fitted models its design needs
    shaper: str | None = None  # "ZV"/"ZVD": the PID on a reference shaped by that input shaper

    @property
    def needs_angles(self) -> bool:
        """It flies on the payload's swing angles (and is expected to settle the swing): the
        acceleration controllers; the PID and the shaped PIDs fly on the vehicle's velocity only."""
        return self.setpoint is SetpointKind.ACCELERATION


_V, _A = SetpointKind.VELOCITY, SetpointKind.ACCELERATION
_PHYSICAL, _DELAY = frozenset({ModelKind.PHYSICAL}), frozenset({ModelKind.DELAY})

# the plan's order (the report's order too); MinTime: the time-optimal transfer with the LQR around it
SPECS: dict[str, ControllerSpec] = {s.name: s for s in (
    ControllerSpec("PID", _V),
    ControllerSpec("PID+ZV", _V, _PHYSICAL, shaper="ZV"),
    ControllerSpec("PID+ZVD", _V, _PHYSICAL, shaper="ZVD"),
    ControllerSpec("LQR", _A, _PHYSICAL),
    ControllerSpec("MPC", _A, _DELAY),
    ControllerSpec("MinTime", _A, _PHYSICAL),
)}

_REFIT = re.compile(r"-refit[0-9]*$")


def refit_name(name: str, n: int) -> str:
    """The name a controller flies under after re-identification ``n`` (1, 2, ...)."""
    return base_name(name) + ("-refit" if n == 1 else f"-refit{n}")


def base_name(name: str) -> str:
    """``name`` without a re-identification's suffix."""
    return _REFIT.sub("", name)


def spec_of(name: str) -> ControllerSpec:
    """The spec of a controller (a re-designed one's too); ValueError for an unknown name."""
    spec = SPECS.get(base_name(name))
    if spec is None:
        raise ValueError(f"unknown controller {name!r}")
    return spec


def models_needed(names, estimated_angles: bool = False) -> frozenset[ModelKind]:
    """The fitted models the controllers ``names`` need; a swing estimated from the IMU also
    needs the physical model (the pendulum the estimator runs on)."""
    out = frozenset().union(*(spec_of(n).models for n in names))
    return out | _PHYSICAL if estimated_angles else out
