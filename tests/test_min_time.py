"""The minimum-time controller (swingdamp.control.min_time, issue 26 item 3): its reference
generation against the physical limit it is solved from, its closed loop on its own model (where
the feedback has nothing to correct, it flies the time-optimal transfer exactly), its integral
action, its design through the factory, and lockstep flights on both axes."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from swingdamp.control import min_time, physical_limit
from swingdamp.design.factory import MIN_TIME, build_controller, design_report, input_delay_steps
from swingdamp.control.min_time import AxisMinTime, TransferProfiles, plan_changes
from swingdamp.control.physical_limit import minimum_transfer
from swingdamp.settling import SWING_BAND_RAD
from swingdamp.fit.model import ModelKind
from swingdamp.fit.physical import PendulumParams, discrete_matrices, physical_model
from swingdamp.plan.flight_plan import Step, plan_from_mapping

TS = 0.03
P = PendulumParams(0.796, 0.2, 1.0, 0.004, 0.06, 0.98, 0.095)  # the default payload's grey box, nearly
A_MAX, SLEW = 3.6, 20.0


@pytest.fixture(scope="module")
def profiles():
    A, B, C = discrete_matrices(P, TS)
    return TransferProfiles(A, B, C, TS, [1.0, -1.0, 0.5, 0.0], A_MAX, SLEW)


def test_plan_changes_are_each_steps_change_and_each_return_to_zero():
    steps = [Step(1.0, 0.5, 10.0), Step(0.0, 0.0, 10.0), Step(-1.0, 0.0, 10.0)]
    assert plan_changes(steps, "N") == [1.0, -1.0, -1.0, -1.0, -0.0, 1.0]
    assert plan_changes(steps, "E") == [0.5, -0.5, 0.0, -0.5, -0.0, -0.0]


def test_the_profiles_are_the_minimum_transfers_per_unit_change(profiles):
    A, B, C = discrete_matrices(P, TS)
    assert [d for d, _ in profiles.profiles] == [0.5, 1.0]  # distinct magnitudes, zero left out
    for (d, rows), t_star in zip(profiles.profiles, profiles.t_star_s):
        r = minimum_transfer((A, B, C, TS), d, A_MAX, SLEW, v_band=min_time.REFERENCE_V_BAND)
        assert t_star == r.t_star_s and len(rows) == r.n_steps + 1
        u = np.array([row[0] for row in rows]) * d
        assert np.abs(u).max() <= A_MAX + 1e-9
        assert np.abs(np.diff(np.concatenate([[0.0], u]))).max() <= SLEW * TS + 1e-9
        end = np.array(rows[-1][1:]) * d  # at rest at the step's velocity: the model's equilibrium
        x_eq = np.array(profiles.x_eq) * d
        assert abs(end[0] - d) <= min_time.REFERENCE_V_BAND * d + 1e-9
        assert np.allclose(end[1:], x_eq[1:] * end[0] / d, atol=1e-9)
        assert rows[-1][0] * d == pytest.approx(profiles.u_eq * end[0], abs=1e-9)
    # the reference lands at its 0.2 % band no later than a tick or two after T* (2 % band)
    assert profiles.t_star_s[1] <= minimum_transfer((A, B, C, TS), 1.0, A_MAX, SLEW).t_star_s + 2 * TS
    assert profiles.for_change(0.3) is profiles.profiles[0][1]
    assert profiles.for_change(-0.8) is profiles.profiles[1][1]
    assert profiles.for_change(1.5) is None


def fly_model(ctl: AxisMinTime, refs, extra_delay: int = 0, bias: float = 0.0):
    """The controller on the discrete model it was built on, ``extra_delay`` ticks between its
    output and the model, ``bias`` (m/s^2) added to the model's input: (v, theta, a) per tick."""
    A, B, _ = discrete_matrices(P, TS)
    x = np.zeros(4)
    pipe = deque([0.0] * extra_delay)
    v, th, a = [], [], []
    for r in refs:
        v.append(x[0])
        th.append(x[1])
        a.append(ctl.step(float(x[0]), float(x[1]), r))
        pipe.append(a[-1])
        x = A @ x + B[:, 0] * (pipe.popleft() + bias)
    return np.array(v), np.array(th), np.array(a)


@pytest.mark.parametrize("delay", [0, 2])
def test_on_its_own_model_it_flies_the_time_optimal_transfer(profiles, delay):
    """No model error: the predicted state is the reference, the feedback adds nothing, and the
    velocity and swing are in their bands from T* (plus the loop delay) on."""
    ctl = AxisMinTime(P, TS, profiles, delay_steps=delay)
    n0, n = 10, 200
    v, th, a = fly_model(ctl, [0.0] * n0 + [1.0] * n, extra_delay=delay)
    k_star = profiles.profiles[1][1]
    u_ref = np.array([row[0] for row in k_star])
    assert np.allclose(a[n0:n0 + len(u_ref)], u_ref, atol=1e-9)  # the profile itself
    t_star = profiles.t_star_s[1]
    after = np.arange(len(v)) * TS >= (n0 + delay) * TS + t_star - 1e-9
    assert np.abs(v[after] - 1.0).max() <= 0.02 * 0.1 + 1e-6
    assert np.abs(th[after]).max() <= SWING_BAND_RAD * 0.01
    before = np.arange(len(v)) * TS < (n0 + delay) * TS + t_star - 2 * TS  # and not sooner: it is the limit
    assert np.abs(v[before] - 1.0).max() > 0.02 or np.abs(th[before]).max() > SWING_BAND_RAD


def test_changes_that_overlap_add_up(profiles):
    """A step back to zero in the middle of a transfer: on the linear model the response is the
    sum of the two transfers', and it ends at rest at zero."""
    ctl = AxisMinTime(P, TS, profiles)
    refs = [0.0] * 5 + [1.0] * 20 + [0.5] * 150
    v, th, a = fly_model(ctl, refs)
    one = np.array([r[0] for r in profiles.profiles[1][1]])
    half = np.array([r[0] for r in profiles.profiles[0][1]])  # -0.5 flies the 0.5 profile, negated
    expect = np.zeros(len(refs))
    expect[5:5 + len(one)] += one
    expect[5 + len(one):] += profiles.u_eq
    expect[25:25 + len(half)] -= 0.5 * half
    expect[25 + len(half):] -= 0.5 * profiles.u_eq
    assert np.allclose(a, expect, atol=1e-9)
    assert abs(v[-1] - 0.5) < 1e-3 and abs(th[-1]) < 1e-4


def test_its_integral_removes_an_input_bias(profiles):
    """A 0.1 m/s^2 bias on the model's input (a drag or gain error): the velocity still reaches
    the reference, within 1 % after 10 s, with the MinTime integral weight."""
    from swingdamp.control import defaults

    Q = (defaults.LQR_Q[0] * defaults.MIN_TIME_INTEGRAL_SCALE, *defaults.LQR_Q[1:])
    ctl = AxisMinTime(P, TS, profiles, Q=Q)
    v, _, _ = fly_model(ctl, [0.0] * 5 + [1.0] * 600, bias=0.1)
    assert abs(v[-1] - 1.0) < 0.01 and np.abs(v[-30:] - 1.0).max() < 0.01
    held = AxisMinTime(P, TS, profiles, Q=Q)
    held.integrating = False  # without it, the bias leaves a steady error
    v, _, _ = fly_model(held, [0.0] * 5 + [1.0] * 600, bias=0.1)
    assert abs(v[-1] - 1.0) > 0.05


def mission_plan(**damping):
    return plan_from_mapping({
        "name": "test_min_time",
        "safety": {"max_horizontal_speed_mps": 2.5, "max_acceleration_mps2": 4.0, "geofence_radius_m": 60.0},
        "damping": {"controllers": ["LQR", MIN_TIME], "settle_s": 5.0, "steps": [[1.0, 12.0], [0.0, 10.0]],
                    **damping}})


def test_the_factory_builds_it_solving_only_at_build_time(monkeypatch):
    m = physical_model(P, TS, "test")
    models = {ModelKind.PHYSICAL: m}
    plan = mission_plan()
    ctl = build_controller(MIN_TIME, models, plan)
    assert ctl.name == MIN_TIME and ctl.north.delay_steps == 1 and ctl.east.profiles.profiles == []
    assert [d for d, _ in ctl.north.profiles.profiles] == [1.0]
    over_link = build_controller(MIN_TIME, models, plan, median_rtt_s=0.05)
    assert over_link.north.delay_steps == input_delay_steps(TS, 0.05) == 4  # the MPC's loop delay
    dsg = design_report([ctl], models, plan)[MIN_TIME]
    assert dsg["designed_for_s"] == pytest.approx(2 * TS) and dsg["tolerates_s"] >= 0.0
    # a diagonal plan: each axis's profile keeps its share of the bounds, the resultant the plan's
    diag = build_controller(MIN_TIME, models, mission_plan(direction_deg=45.0))
    (dn, rn), = diag.north.profiles.profiles
    assert dn == pytest.approx(math.sqrt(0.5))
    a = np.hypot(*[np.array([r[0] for r in ax.profiles.profiles[0][1]]) * dn for ax in (diag.north, diag.east)])
    assert a.max() <= 4.0 * 0.9 + 1e-9

    def no_solve(*a, **k):
        raise AssertionError("a transfer solved in a tick")

    monkeypatch.setattr(physical_limit, "minimum_transfer", no_solve)
    monkeypatch.setattr(min_time, "minimum_transfer", no_solve)
    from swingdamp.control.base import Measurement

    ctl.reset()
    for k in range(100):
        ctl.step(Measurement(k * TS, 0.0, 0.0, 0.0, 0.0), (1.0 if k > 10 else 0.0, -0.5 if k > 50 else 0.0))


def test_on_a_double_pendulum_fit_the_transfers_are_planned_on_it_with_a_gentler_feedback():
    from swingdamp.fit.double_pendulum import DoublePendulumParams, discrete_matrices as double_matrices

    dp = DoublePendulumParams(0.796, 0.2, 0.5, 0.1, 0.6, 0.002, 0.002, 0.1, 1.0, 0.1)
    grey = physical_model(P, TS, "test", params={"swing_modes_hz": dp.modes_hz(),
                                                   "lqr_design": {**P.__dict__, "cable_length_m": 0.27}})
    plan = mission_plan()
    single = build_controller(MIN_TIME, {ModelKind.PHYSICAL: grey}, plan).north
    grey.params["double_pendulum"] = dict(dp.__dict__)
    double = build_controller(MIN_TIME, {ModelKind.PHYSICAL: grey}, plan).north
    assert double.Q[0] == single.Q[0]  # the integral's weight kept, the state's scaled
    np.testing.assert_allclose(np.array(double.Q[1:]) * min_time.STATE_WEIGHT_SCALE,
                               np.array(single.Q[1:]) * min_time.DOUBLE_PENDULUM_STATE_WEIGHT_SCALE)
    assert max(double.Q[1:]) > 0
    rows = np.array(double.profiles.profiles[0][1])
    assert rows.shape[1] == 7  # (u, v, th1, th1', a_f, th2, th2'): the fit's own state
    A, B, _ = double_matrices(dp, TS)
    expect = TransferProfiles(A, B, np.eye(2, 6), TS, [1.0], 4.0 * 0.9, 20.0,
                              math.radians(min_time.DOUBLE_PENDULUM_SWING_DEG))
    np.testing.assert_allclose(rows, np.array(expect.profiles[0][1]), atol=1e-9)
    assert np.abs(rows[:, 2]).max() <= math.radians(min_time.DOUBLE_PENDULUM_SWING_DEG) + 1e-9


@pytest.fixture(scope="module")
def grey_box():
    from swingdamp.fit.pipeline import fit_logs
    from tests.id_flights import id_flight

    gm, _ = fit_logs([id_flight(0.2, 1.0)], "greybox")  # the default payload's identification flight
    return gm


def fly(grey_box, out, controllers, direction_deg):
    """The damping flight in lockstep with the sensor noise off (the 2 % velocity band on a
    velocity measured with 0.02 m/s of noise is left by the noise alone in about 40 % of 20 s
    windows: benchmarks/physical_limit.py --noise-free is the same comparison)."""
    from swingdamp.sim.lockstep import run_lockstep
    from swingdamp.sim.params import NoiseParams, Scenario

    plan = mission_plan(controllers=controllers, direction_deg=direction_deg)
    result = run_lockstep(plan, Scenario(noise=NoiseParams(enabled=False)), out, models={ModelKind.PHYSICAL: grey_box},
                          report=False)
    assert result.status.value == "ok", result.status_text
    return plan, result, out


def test_on_the_plant_along_north_it_comes_within_1_3_of_the_limit(grey_box, tmp_path):
    _, result, _ = fly(grey_box, tmp_path, [MIN_TIME], 0.0)
    new = result.controllers[MIN_TIME]
    # the stage's own figures: T* at the step's peak swing on the design's grey box
    assert math.isfinite(new["t_star_s"]) and new["transfer_ratio"] == pytest.approx(
        new["transfer_time_s"] / new["t_star_s"])
    assert new["transfer_ratio"] <= 1.3 and new["overshoot"] <= 0.10, new


def test_on_the_plant_both_axes_on_the_diagonal(grey_box, tmp_path):
    """1 m/s north-east: each axis flies its share of the along-direction transfer."""
    from swingdamp.logs import read_log
    from swingdamp.report.metrics import step_metrics
    from swingdamp.plan.schedule import StepSchedule

    plan, result, out = fly(grey_box, tmp_path, ["LQR", MIN_TIME], 45.0)
    new, lqr = result.controllers[MIN_TIME], result.controllers["LQR"]
    assert new["transfer_ratio"] <= 1.8 and new["overshoot"] <= 0.10, new
    # the LQR flies its own step response (factory, ResponseProfiles): measured 1.99 s here, MinTime 1.54
    assert new["transfer_time_s"] < lqr["transfer_time_s"] and lqr["transfer_ratio"] <= 1.8, (new, lqr)
    schedule = StepSchedule(plan.damping.steps, lead_s=plan.damping.settle_s)
    w = schedule.windows[0]
    log = read_log(out / f"damping-{MIN_TIME}.csv")
    t = log["t"] - log["t"][0] - schedule.lead_s
    for axis in ("n", "e"):
        m = step_metrics(t, log[f"v_{axis}"], log[f"theta_{axis}"], log[f"sp_a_{axis}"], w.t0_s - schedule.lead_s,
                         0.0, math.sqrt(0.5), w.t1_s - schedule.lead_s, t_star_s=new["t_star_s"])
        print(axis, {k: round(m[k], 3) for k in ("overshoot", "settling_s", "swing_settling_s", "transfer_ratio")})
        assert m["overshoot"] <= 0.10 and m["transfer_ratio"] <= 1.8, (axis, m)


def test_the_lqr_tracks_its_own_step_response_with_the_integral_on_the_model_error():
    """ResponseProfiles: the LQR law's own step response on its model (hold feed-forward, the
    integral held) is the reference; on its own model with the loop's delay the LQR flown by
    AxisMinTime reproduces it exactly (setpoints and velocity), settles at the step and holds
    it; with an input bias its integral (against the response, not the step) removes the error;
    the factory builds the plan's LQR so for a single-mode grey box, the plain law otherwise."""
    from swingdamp.control import defaults
    from swingdamp.control.lqr import AxisLQR, lqr_gain
    from swingdamp.control.min_time import ResponseProfiles

    A, B, C = discrete_matrices(P, TS)
    Q = (defaults.LQR_Q[0] * defaults.LQR_INTEGRAL_SCALE, *defaults.LQR_Q[1:])
    resp = ResponseProfiles(A, B, C, TS, lqr_gain(P, Q, defaults.LQR_R))
    rows = resp.for_change(0.5)
    assert rows is resp.for_change(-2.0) and rows[0][1] == 0.0  # one unit response, from rest
    end = np.array(rows[-1][1:])
    assert np.allclose(end, resp.x_eq, atol=1e-5) and rows[-1][0] == pytest.approx(resp.u_eq, abs=1e-5)
    for delay in (0, 1):
        ctl = AxisMinTime(P, TS, resp, Q, defaults.LQR_R, delay_steps=delay)
        v, th, a = fly_model(ctl, [0.0] * 5 + [0.8] * 500, extra_delay=delay)
        u = 0.8 * np.array([r[0] for r in rows])
        assert np.allclose(a[5:5 + len(u)], u, atol=1e-9)
        n = len(rows)
        assert np.allclose(v[5 + delay:5 + delay + n], 0.8 * np.array([r[1] for r in rows]), atol=1e-9)
        assert abs(v[-1] - 0.8) < 1e-4 and abs(ctl.z) < 1e-6  # nothing for the integral to carry
    ctl = AxisMinTime(P, TS, resp, Q, defaults.LQR_R)
    v, _, _ = fly_model(ctl, [0.0] * 5 + [1.0] * 600, bias=0.1)
    assert np.abs(v[-30:] - 1.0).max() < 0.005
    plan = mission_plan()
    m = physical_model(P, TS, "greybox")
    lqr = build_controller("LQR", {ModelKind.PHYSICAL: m}, plan)
    assert isinstance(lqr.north, AxisMinTime) and isinstance(lqr.north.profiles, ResponseProfiles)
    m.params["lqr_design"] = {k: m.params[k] for k in PendulumParams.__dataclass_fields__}
    plain = build_controller("LQR", {ModelKind.PHYSICAL: m}, plan)
    assert type(plain.north) is AxisLQR
