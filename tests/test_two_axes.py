"""Both axes (issue 13): one identification flight exciting North and East, a model per axis,
and damping steps along the diagonal (1 m/s north-east), in lockstep with sensor noise on."""

import dataclasses
import math

import numpy as np
import pytest

from swingdamp.design.factory import build_controller
from swingdamp.fit.model import ModelKind
from swingdamp.fit.model_set import ModelSet
from swingdamp.logs import read_log
from swingdamp.mission import MissionStatus
from swingdamp.sim.lockstep import run_lockstep
from swingdamp.plan.flight_plan import PlanError, load_plan, plan_from_mapping
from swingdamp.report.metrics import step_metrics
from swingdamp.plan.schedule import StepSchedule
from swingdamp.sim.params import Scenario
from swingdamp.sim.process import ROOT


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    plan = load_plan(ROOT / "flightplans" / "two_axes.toml")
    out = tmp_path_factory.mktemp("two-axes")
    return plan, run_lockstep(plan, Scenario(seed=3), out, report=False), out


def test_each_axis_gets_its_own_models(flight):
    plan, result, out = flight
    assert result.status is MissionStatus.OK, result.status_text
    assert set(result.fits) == {"delay", "physical", "delay/E", "physical/E"}
    for key in ("physical", "physical/E"):
        assert abs(result.fits[key].cable_length - 1.0) <= 0.05, (key, result.fits[key])
        assert abs(result.fits[key].payload_mass - 0.2) <= 0.02, (key, result.fits[key])
    assert (out / "model-dmdc-E.json").is_file() and (out / "model-greybox-E.json").is_file()


def test_the_diagonal_step_settles_within_two_periods_on_both_axes(flight):
    plan, result, out = flight
    period = 2 * math.pi * math.sqrt(1.0 / 9.81)  # the default 1 m cable's free swing, nearly
    schedule = StepSchedule(plan.damping.steps, lead_s=plan.damping.settle_s)
    w = schedule.windows[0]
    for ctl in ("LQR", "MPC"):
        log = read_log(out / f"damping-{ctl}.csv")
        t = log["t"] - log["t"][0] - schedule.lead_s
        for axis in ("n", "e"):
            a = np.where(np.isfinite(log[f"sp_a_{axis}"]), log[f"sp_a_{axis}"], log[f"a_{axis}_sp"])
            m = step_metrics(t, log[f"v_{axis}"], log[f"theta_{axis}"], a, w.t0_s - schedule.lead_s,
                             0.0, math.sqrt(0.5), w.t1_s - schedule.lead_s, period)
            assert m["swing_periods"] <= 2.0, (ctl, axis, m["swing_periods"])
            assert m["overshoot"] <= 0.15, (ctl, axis, m["overshoot"])
        first = result.controllers[ctl]
        assert first["swing_periods"] <= 2.0 and first["cross_peak_theta_deg"] <= 1.5, (ctl, first)
    pid = result.controllers["PID"]["swing_settling_s"]
    assert pid >= 2 * max(result.controllers[c]["swing_settling_s"] for c in ("LQR", "MPC"))


def test_an_axis_without_a_model_of_its_own_flies_the_other_axis_model_at_zero_trims(flight):
    plan, result, out = flight
    from swingdamp.fit.model import LinearModel

    north = {ModelKind.DELAY: LinearModel.load(out / "model-dmdc.json"),
             ModelKind.PHYSICAL: LinearModel.load(out / "model-greybox.json")}
    east = LinearModel.load(out / "model-dmdc-E.json")
    assert ModelSet.of(north).for_axis(ModelKind.DELAY, "E") == (north[ModelKind.DELAY], False)
    both = ModelSet.of(north)
    both.add(east)
    assert both.for_axis(ModelKind.DELAY, "E") == (east, True) and both.label(ModelKind.DELAY, "E") == "delay/E"
    assert both.for_axis(ModelKind.DELAY, "N") == (north[ModelKind.DELAY], True)
    mpc = build_controller("MPC", both, plan)
    assert mpc.east.model is east and mpc.east.u_trim == pytest.approx(float(east.u_trim[0]))
    mpc = build_controller("MPC", north, plan)
    assert mpc.east.model is north[ModelKind.DELAY] and mpc.east.u_trim == 0.0


def test_direction_keys():
    base = {"damping": {"controllers": ["PID"], "steps": [[1.0, 5.0], [-1.0, 5.0]]}}
    plan = plan_from_mapping({"damping": {**base["damping"], "direction_deg": 90.0}})
    assert (plan.damping.steps[0].v_n_mps, plan.damping.steps[0].v_e_mps) == (0.0, 1.0)
    plan = plan_from_mapping({"damping": {**base["damping"], "direction_deg": 45.0}})
    assert plan.damping.steps[0].v_n_mps == pytest.approx(math.sqrt(0.5))
    assert plan.damping.steps[0].v_e_mps == pytest.approx(math.sqrt(0.5))
    with pytest.raises(PlanError, match="either 'axis' or 'direction_deg'"):
        plan_from_mapping({"damping": {**base["damping"], "direction_deg": 45.0, "axis": "N"}})
    with pytest.raises(PlanError, match="direction_deg"):
        plan_from_mapping({"damping": {**base["damping"], "direction_deg": "north"}})
    assert dataclasses.replace(plan.damping).unit == pytest.approx((math.sqrt(0.5), math.sqrt(0.5)))
