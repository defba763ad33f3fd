"""The MPC previewing a time-optimal transfer over its horizon (issue 26, swingdamp.control.mpc
``preview``): on its own model it flies the transfer exactly (the transfer's moves ride on the
QP's blocks, so blocking and the bounds do not bend it), its predictions stay right, changes that
overlap add, the disturbance estimate still makes it offset-free, and the factory builds it on the
grey box (else the MPC's own model) with the gentler output weights."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest

from swingdamp.control import mpc_settings
from swingdamp.design.factory import build_controller
from swingdamp.control.min_time import TransferProfiles
from swingdamp.control.mpc import AxisMPC, MPCSettings, PreviewTransfers, QPStatus
from swingdamp.fit.model import ModelKind
from swingdamp.fit.pipeline import fit_logs
from swingdamp.plan.flight_plan import plan_from_mapping
from tests.id_flights import id_flight
from tests.test_min_time import P, mission_plan

A_MAX, SLEW = 4.0, 20.0


@pytest.fixture(scope="module")
def dmdc_model():
    model, _ = fit_logs([id_flight(0.3, 2.0)], "dmdc", q=20, p=31)
    return model


@pytest.fixture(scope="module")
def preview(dmdc_model):
    m = dmdc_model
    prof = TransferProfiles(m.A, m.B, m.C, m.ts, [1.0, -1.0, 0.5], A_MAX * 0.9, SLEW, math.radians(8.0))
    return PreviewTransfers.of(prof, m.C)


def fly_own_model(model, ctl, v_sp, n=300, bias=0.0):
    """(moves sent, outputs) of the MPC on its own model (deviation coordinates), each move acting
    ``input_delay_steps`` ticks after it is sent; ``v_sp(k)`` the reference; ``bias`` an input
    disturbance (m/s^2)."""
    x = np.zeros(model.n_states)
    pipe = [0.0] * ctl.settings.input_delay_steps
    moves, ys = [], []
    for k in range(n):
        y = model.C @ x
        a = ctl.step(float(y[0]), float(y[1]), v_sp(k))
        pipe.append(a)
        x = model.A @ x + model.B[:, 0] * (pipe.pop(0) + bias)
        moves.append(a)
        ys.append(y)
    return np.array(moves), np.array(ys)


@pytest.mark.parametrize("kw", [
    dict(constrained=False),
    dict(),  # the plan's: |a| and slew bounds, 20 blocks
    dict(move_blocks=0),
    dict(input_delay_steps=2),
], ids=["unconstrained", "blocked", "unblocked", "delay2"])
def test_on_its_own_model_it_flies_the_previewed_transfer_exactly(dmdc_model, preview, kw):
    s = MPCSettings(a_max_mps2=A_MAX, slew_mps3=SLEW, **{"input_delay_steps": 1, **kw})
    ctl = AxisMPC(dmdc_model, s, u_trim=0.0, y_trim=np.zeros(2), preview=preview)
    moves, ys = fly_own_model(dmdc_model, ctl, lambda k: 1.0 if k >= 10 else 0.0)
    d, u, v, th = preview.transfers[0]
    assert d == 0.5
    d, u, v, th = preview.transfers[1]  # the 1 m/s change
    assert np.max(np.abs(moves[:10])) < 1e-12
    assert np.max(np.abs(moves[10:10 + len(u)] - u)) < 1e-9  # the transfer, sent from the step's tick
    delay = s.input_delay_steps
    assert np.max(np.abs(ys[10 + delay:10 + delay + len(v), 0] - v)) < 1e-9
    assert np.max(np.abs(ys[10 + delay:10 + delay + len(v), 1] - th)) < 1e-9
    assert abs(ys[-1, 0] - 1.0) < 0.003 and ctl.fallbacks == 0
    if s.bounded:
        assert ctl.last_status in (QPStatus.INACTIVE, QPStatus.OSQP)


def test_a_step_it_has_no_transfer_for_is_flown_as_before(dmdc_model, preview):
    s = MPCSettings(a_max_mps2=A_MAX, slew_mps3=SLEW)
    plain = AxisMPC(dmdc_model, s, u_trim=0.0, y_trim=np.zeros(2))
    ahead = AxisMPC(dmdc_model, s, u_trim=0.0, y_trim=np.zeros(2), preview=preview)
    big = lambda k: 1.5 if k >= 10 else 0.0  # noqa: E731 - above every previewed magnitude
    assert np.array_equal(fly_own_model(dmdc_model, plain, big)[0], fly_own_model(dmdc_model, ahead, big)[0])


def test_its_prediction_is_what_follows_on_its_own_model(dmdc_model, preview):
    s = MPCSettings(a_max_mps2=A_MAX, slew_mps3=SLEW)
    ctl = AxisMPC(dmdc_model, s, u_trim=0.0, y_trim=np.zeros(2), preview=preview)
    d = s.input_delay_steps
    x = np.zeros(dmdc_model.n_states)
    pipe = [0.0] * d
    plans, ys = {}, []
    for k in range(200):
        y = dmdc_model.C @ x
        ys.append(y)
        ctl.step(float(y[0]), float(y[1]), 1.0 if k >= 10 else 0.0)
        if k in (10, 25, 40):
            plans[k] = ctl.prediction(1.0)
        pipe.append(ctl.a)
        x = dmdc_model.A @ x + dmdc_model.B[:, 0] * pipe.pop(0)
    ys = np.array(ys)
    for k, (dd, v, th) in plans.items():
        n = min(len(v), len(ys) - k - dd - 1, 30)  # within the transfer, the plan is what happens
        assert np.max(np.abs(v[:n] - ys[k + dd + 1:k + dd + 1 + n, 0])) < 1e-6, k
        assert np.max(np.abs(th[:n] - ys[k + dd + 1:k + dd + 1 + n, 1])) < 1e-6, k


def test_changes_that_overlap_add_up(dmdc_model, preview):
    s = MPCSettings(constrained=False)
    ctl = AxisMPC(dmdc_model, s, u_trim=0.0, y_trim=np.zeros(2), preview=preview)
    moves, _ = fly_own_model(dmdc_model, ctl, lambda k: (1.0 if k >= 10 else 0.0) - (0.5 if k >= 30 else 0.0))
    _, u_h, _, _ = preview.transfers[0]
    _, u_1, _, _ = preview.transfers[1]
    n = 200 - 30
    ref = np.concatenate([u_1, np.full(400, u_1[-1])])[20:20 + n] - 0.5 * np.concatenate(
        [u_h, np.full(400, u_h[-1])])[:n]
    assert np.max(np.abs(moves[30:30 + n] - ref)) < 1e-3  # past the tables' ends, the step's law's tail


def test_its_disturbance_estimate_keeps_it_offset_free(dmdc_model, preview):
    s = MPCSettings(a_max_mps2=A_MAX, slew_mps3=SLEW)
    ctl = AxisMPC(dmdc_model, s, u_trim=0.0, y_trim=np.zeros(2), preview=preview)
    moves, ys = fly_own_model(dmdc_model, ctl, lambda k: 1.0 if k >= 10 else 0.0, n=1500, bias=0.2)
    assert abs(ys[-1, 0] - 1.0) < 0.005
    assert np.mean(moves[-50:]) == pytest.approx(ctl.m_r - 0.2, abs=0.01)  # the bias taken out


def test_a_pickled_previewing_mpc_goes_on_as_the_original(dmdc_model, preview):
    s = MPCSettings(a_max_mps2=A_MAX, slew_mps3=SLEW)
    ctl = AxisMPC(dmdc_model, s, u_trim=0.0, y_trim=np.zeros(2), preview=preview)
    for k in range(20):
        ctl.step(0.01 * k, 0.0, 1.0 if k >= 10 else 0.0)
    twin = pickle.loads(pickle.dumps(ctl))
    for k in range(20, 80):
        assert ctl.step(0.02 * k, 0.001, 1.0) == twin.step(0.02 * k, 0.001, 1.0)


def test_the_factory_previews_on_the_grey_box_with_gentler_output_weights_on_a_local_link(dmdc_model):
    from swingdamp.fit.physical import physical_model

    plan = dataclasses.replace(mission_plan(), sample_time_s=dmdc_model.ts)
    plan = dataclasses.replace(plan, damping=dataclasses.replace(plan.damping, controllers=["MPC"]))
    grey = physical_model(P, dmdc_model.ts, "test")
    both = build_controller("MPC", {ModelKind.DELAY: dmdc_model, ModelKind.PHYSICAL: grey}, plan)
    own = build_controller("MPC", {ModelKind.DELAY: dmdc_model}, plan)
    for ctl in (both, own):
        (d, u, v, th), = ctl.north.preview.transfers
        assert d == 1.0 and np.max(np.abs(u)) <= A_MAX * mpc_settings.PREVIEW_ACC_SHARE + 1e-9
        assert np.max(np.abs(th)) <= math.radians(mpc_settings.PREVIEW_SWING_DEG) + 1e-9
        assert ctl.east.preview is None  # the steps run north
        assert ctl.north.settings.w_y == pytest.approx(
            tuple(w * mpc_settings.PREVIEW_OUTPUT_WEIGHT_SCALE for w in plan.damping.mpc.w_y), rel=0.5)
    # the grey box's transfer (T* on it) is shorter than the one on the delay model, whose state
    # (its outputs' last q samples) must be still for a whole window
    assert len(both.north.preview.transfers[0][1]) < len(own.north.preview.transfers[0][1])
    # over a link (a round trip: the delay design) the MPC flies steps, as before the preview
    linked = build_controller("MPC", {ModelKind.DELAY: dmdc_model, ModelKind.PHYSICAL: grey}, plan, median_rtt_s=0.05)
    assert linked.north.settings.input_delay_steps > 1 and linked.north.preview is None
    assert linked.north.settings.w_y == pytest.approx(plan.damping.mpc.w_y, rel=0.5)
    # nor on estimated swing angles
    est = plan_from_mapping({"name": "est", "flight": {"payload_angles": "estimated"},
                             "safety": {"max_acceleration_mps2": 4.0},
                             "damping": {"controllers": ["MPC"], "steps": [[1.0, 12.0], [0.0, 10.0]]}})
    est = dataclasses.replace(est, sample_time_s=dmdc_model.ts)
    assert build_controller("MPC", {ModelKind.DELAY: dmdc_model, ModelKind.PHYSICAL: grey}, est).north.preview is None
    off = dataclasses.replace(plan, damping=dataclasses.replace(
        plan.damping, mpc=dataclasses.replace(plan.damping.mpc, preview=False)))  # [damping.mpc] preview = false
    plain = build_controller("MPC", {ModelKind.DELAY: dmdc_model, ModelKind.PHYSICAL: grey}, off)
    # nor behind an autopilot's attitude input shaping (design_damping's setpoint_lag_s)
    assert build_controller("MPC", {ModelKind.DELAY: dmdc_model, ModelKind.PHYSICAL: grey}, plan,
                            preview_ok=False).north.preview is None
    assert plain.north.preview is None and plain.north.settings.w_y != both.north.settings.w_y
