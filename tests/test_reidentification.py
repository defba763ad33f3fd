"""A payload that changes mid-flight (issue 13): the thrust monitor, and S6 (0.2 -> 0.4 kg at
hover during the LQR's flight) flown in lockstep with sensor noise on: noticed, re-identified
and re-designed without landing."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swingdamp.fit.online import HOLD_S, THRESHOLD, PayloadMonitor
from swingdamp.mission import MissionStatus
from swingdamp.sim.lockstep import run_lockstep
from swingdamp.plan.flight_plan import load_plan
from swingdamp.sim.process import ROOT
from swingdamp.sim.scenario import load_scenario

TS = 0.03


def feed(monitor, values, t0=0.0):
    return [c for k, v in enumerate(values) if (c := monitor.update(t0 + k * TS, v, 0.0, 0.0)) is not None]


def test_a_step_in_the_hover_thrust_is_a_payload_change_once_it_has_held():
    m = PayloadMonitor(0.36, TS)
    assert feed(m, [0.36] * 200) == []
    changes = feed(m, [0.36 * 1.2] * 400, t0=6.0)
    assert len(changes) == 1
    c = changes[0]
    # the running mean crosses the threshold part-way into the 2 s window, then it must hold for HOLD_S
    assert 6.0 + HOLD_S < c.t_s < 6.0 + 2.0 + HOLD_S and 1.0 + THRESHOLD < c.ratio <= 1.2 + 1e-9
    assert c.payload_mass_kg(0.8, 0.2) == pytest.approx(c.ratio * 1.0 - 0.8)


def test_a_short_transient_is_not_a_change_and_the_reference_can_come_from_the_flight():
    m = PayloadMonitor(None, TS)
    assert feed(m, [0.36] * 100) == [] and m.reference == pytest.approx(0.36)
    assert feed(m, [0.5] * 10 + [0.36] * 300, t0=3.0) == []  # 0.3 s of a hard climb (+39 %)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-0.03, 0.03), min_size=50, max_size=400), st.floats(0.2, 0.6))
def test_thrust_within_three_percent_of_the_reference_never_fires(wiggle, ref):
    m = PayloadMonitor(ref, TS)
    assert feed(m, [ref * (1 + w) for w in wiggle * 3]) == []


@pytest.fixture(scope="module")
def s6(tmp_path_factory):
    plan = load_plan(ROOT / "flightplans" / "id_then_damp.toml")
    out = tmp_path_factory.mktemp("s6")
    return run_lockstep(plan, load_scenario(ROOT / "scenarios" / "s6_pickup.toml"), out), out


def test_s6_the_pick_up_is_noticed_refitted_and_flown_without_landing(s6):
    result, out = s6
    assert result.status is MissionStatus.OK, result.status_text
    assert len(result.reidentifications) == 1
    re = result.reidentifications[0]
    assert 288.0 < re["t_s"] < 294.0  # the pick-up is at 288 s
    assert abs(re["payload_mass"] - 0.4) <= 0.04 and abs(re["cable_length"] - 1.0) <= 0.05, re
    names = [r.name for r in result.damping]
    assert names == ["PID", "LQR", "LQR-refit", "MPC-refit"]
    interrupted = result.damping[1]
    assert "payload changed" in interrupted.payload_change and not interrupted.completed
    assert (out / "reidentification-1.csv").is_file() and (out / "refit-1" / "model-greybox.json").is_file()
    # one flight: the re-identification and the re-fitted controllers follow without a landing
    from swingdamp.logs import read_log
    assert read_log(out / "reidentification-1.csv")["mode"][0] == "OFFBOARD"


def test_s6_the_first_step_after_the_change_settles_within_two_periods(s6):
    result, out = s6
    for name in ("LQR-refit", "MPC-refit"):
        first = result.controllers[name]
        assert first["swing_periods"] <= 2.0 and first["overshoot"] <= 0.15, (name, first)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["reidentifications"][0]["n"] == 1
    assert math.isfinite(summary["controllers"]["LQR-refit"]["swing_periods"])
    assert "LQR-refit" in (out / "report.html").read_text()
