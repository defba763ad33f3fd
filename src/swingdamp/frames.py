"""Horizontal directions in the local NED frame: headings in degrees from North toward East."""

from __future__ import annotations

import math


def heading_unit(direction_deg: float) -> tuple[float, float]:
    """(N, E) unit vector of a heading in degrees from North toward East."""
    r = math.radians(direction_deg)
    c, s = math.cos(r), math.sin(r)
    return (0.0 if abs(c) < 1e-12 else c), (0.0 if abs(s) < 1e-12 else s)


def heading_label(direction_deg: float) -> str:
    """"N" / "E" for the axes, else the heading, as in column and axis labels."""
    d = direction_deg % 360.0
    return {0.0: "N", 90.0: "E"}.get(d, f"{direction_deg:g}deg")


def along(n: float, e: float, unit: tuple[float, float]) -> float:
    """The component of the (N, E) vector along ``unit``."""
    return n * unit[0] + e * unit[1]
