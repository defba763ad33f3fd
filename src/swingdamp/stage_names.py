"""What the mission is doing, as typed values: :class:`Stage` (the ``stage`` callback's names,
the loop monitor's and the live view's) and :class:`LogStage` (a flight log row's ``stage``
column: ``identification``, ``return``, ``damping-NAME``, ``damping-NAME-paused``), written and
read back (the report) by the same class."""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Stage(enum.StrEnum):
    """A stage of the mission; the value is the text the callbacks, logs and summaries carry."""

    CONNECTING = "connecting"
    IDENTIFICATION = "identification"
    FITTING = "fitting"
    DESIGNING = "designing"
    DAMPING = "damping"
    REIDENTIFICATION = "reidentification"  # a payload change's identification flight (its log's sidecar)
    RETURN = "return"  # flying back over the start under the autopilot's velocity PID (a log row's stage)
    REPORT = "report"

    @staticmethod
    def refitting(n: int) -> str:
        """The mission's stage while re-identification ``n`` is fitted and designed."""
        return f"re-fitting {n}"


@dataclass(frozen=True)
class LogStage:
    """A log row's ``stage``: the stage, and for a damping row its controller and whether the
    step schedule was paused."""

    stage: Stage
    controller: str | None = None
    paused: bool = False

    def __str__(self) -> str:
        if self.controller is None:
            return self.stage.value
        return f"{self.stage.value}-{self.controller}" + ("-paused" if self.paused else "")

    @classmethod
    def parse(cls, text: str) -> "LogStage | None":
        """The stage of a log row's text; None for text no mission writes (an imported log's)."""
        head, _, rest = str(text).partition("-")
        if head != Stage.DAMPING.value or not rest:
            return cls(Stage(text)) if text in Stage._value2member_map_ else None
        paused = rest.endswith("-paused")
        return cls(Stage.DAMPING, rest[:-len("-paused")] if paused else rest, paused)
