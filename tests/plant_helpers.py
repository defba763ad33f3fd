"""Shared helpers for plant tests: step-response figures and flying the plant to a hover."""

from __future__ import annotations

import math

import numpy as np

from swingdamp.sim.autopilot import HEADING_STABLE_S, LandedState, NavState
from swingdamp.sim.plant import Plant
from swingdamp.sim.process import ROOT


def rise_time(t: np.ndarray, y: np.ndarray, final: float) -> float:
    """10-90 % rise time (s) of a step response towards ``final``."""
    i10 = int(np.argmax(y >= 0.1 * final))
    i90 = int(np.argmax(y >= 0.9 * final))
    return float(t[i90] - t[i10])


def overshoot(y: np.ndarray, final: float) -> float:
    """Peak overshoot as a fraction of ``final``."""
    return float(y.max() / final - 1.0)


def settling_time(t: np.ndarray, y: np.ndarray, final: float, band: float = 0.02) -> float:
    out = np.where(np.abs(y - final) > band * abs(final))[0]
    return float(t[out[-1] + 1]) if len(out) else 0.0


def hover(plant: Plant, altitude_m: float | None = None, settle_s: float = 5.0) -> Plant:
    """Arm, take off (to MIS_TAKEOFF_ALT unless given) and wait in Hold."""
    ap = plant.autopilot
    plant.advance_to(HEADING_STABLE_S + 0.1)
    assert ap.arm().ok
    assert ap.takeoff(altitude_m if altitude_m is not None else math.nan).ok
    for _ in range(600):
        plant.advance(0.1)
        if ap.nav_state == NavState.AUTO_LOITER and ap.landed_state == LandedState.IN_AIR:
            break
    else:
        raise AssertionError("takeoff did not finish")
    plant.advance(settle_s)
    return plant


def zero_crossing_period(t: np.ndarray, y: np.ndarray) -> float:
    """Mean period from upward zero crossings (linear interpolation)."""
    y = y - y.mean()
    idx = np.where((y[:-1] < 0) & (y[1:] >= 0))[0]
    tc = t[idx] - y[idx] * (t[idx + 1] - t[idx]) / (y[idx + 1] - y[idx])
    return float(np.mean(np.diff(tc)))


def short_plan_file(tmp_path):
    """flightplans/id_then_damp.toml with 12 of its 30 identification steps and two damping steps
    (out and back): every stage of the mission, a third of its vehicle time."""
    text = (ROOT / "flightplans" / "id_then_damp.toml").read_text()
    text = text.replace("count = 30", "count = 12").replace(
        "steps = [[1.0, 20.0], [0.0, 12.0], [-1.0, 20.0], [0.0, 12.0]]", "steps = [[1.0, 12.0], [-1.0, 12.0]]")
    assert "count = 12" in text and "[-1.0, 12.0]]" in text
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path
