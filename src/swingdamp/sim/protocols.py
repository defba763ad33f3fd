"""The plant's MAVLink side for the autopilot it was built as (``Plant(autopilot=...)``): PX4's
:class:`swingdamp.sim.px4_protocol.Px4Protocol` or ArduPilot's :class:`swingdamp.sim.ardupilot.ArduPilotProtocol`."""

from __future__ import annotations


def protocol_for(plant, **kw):
    """The protocol object that answers for ``plant`` (keyword arguments as Px4Protocol's)."""
    if getattr(plant, "autopilot_kind", "px4") == "ardupilot":
        from swingdamp.sim.ardupilot import ArduPilotProtocol
        return ArduPilotProtocol(plant, **kw)
    from swingdamp.sim.px4_protocol import Px4Protocol
    return Px4Protocol(plant, **kw)
