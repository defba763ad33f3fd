"""The PX4-like cascade and commander flown in-process against the dynamics."""

import math

import numpy as np
import pytest

from swingdamp.sim.autopilot import HEADING_STABLE_S, AttitudeTarget, LandedState, NavState, PositionTarget, Result
from swingdamp.sim.cascade import quat_from_euler, quat_to_euler
from swingdamp.sim.params import GRAVITY_MPS2 as G, NoiseParams, PayloadKind, PayloadParams, Scenario
from swingdamp.sim.plant import Plant
from tests.plant_helpers import hover, overshoot, rise_time, settling_time

NAN = math.nan
QUIET_HIGH = Scenario(noise=NoiseParams(enabled=False), payload=PayloadParams(kind=PayloadKind.NONE),
                      px4=(("MIS_TAKEOFF_ALT", 20.0),))


def offboard_attitude(plant, target, seconds, record):
    """Stream an attitude/rate target at 50 Hz for ``seconds``; record(plant) every 2 ms."""
    ap = plant.autopilot
    t0 = plant.time_s
    ts, ys = [], []
    while plant.time_s < t0 + seconds:
        if plant.tick % 10 == 0:
            ap.set_attitude_target(target)
        plant.step()
        ts.append(plant.time_s - t0)
        ys.append(record(plant))
    return np.array(ts), np.array(ys)


@pytest.mark.parametrize("axis", [0, 1])
def test_rate_loop_step_response(axis):
    """1 rad/s body-rate step: overshoot 2-6 %, rise 0.01-0.04 s (seed 5.2.1: 3.6 %, 0.024 s).

    The rate controller's output is PX4's normalised torque, allocated as PX4 does (real PX4 SITL
    showed the difference); on the Honeybee that is 1.5 times the authority of the newton-metre
    reading it had before, and the step rises in 0.014 s where the seed's vehicle took 0.024 s:
    what its motors and ESCs add is not modelled (the motors here are a first-order lag)."""
    plant = hover(Plant(QUIET_HIGH))
    ap = plant.autopilot
    h = ap.hover_thrust
    offboard_attitude(plant, AttitudeTarget(q=None, rates=(0.0, 0.0, 0.0), thrust=h), 0.1, lambda p: 0)
    assert ap.request_nav(NavState.OFFBOARD).ok
    offboard_attitude(plant, AttitudeTarget(q=None, rates=(0.0, 0.0, 0.0), thrust=h), 0.1, lambda p: 0)
    rates = [0.0, 0.0, 0.0]
    rates[axis] = 1.0
    t, y = offboard_attitude(plant, AttitudeTarget(q=None, rates=tuple(rates), thrust=h), 0.3,
                             lambda p: p.x[10 + axis])
    assert 0.02 <= overshoot(y, 1.0) <= 0.06
    assert 0.01 <= rise_time(t, y, 1.0) <= 0.04


def test_angle_loop_step_response():
    """1 rad pitch step: rise 0.2-0.4 s, settling (2 %) below 0.7 s (seed: 0.3 s, 0.47 s)."""
    plant = hover(Plant(QUIET_HIGH))
    ap = plant.autopilot
    h = ap.hover_thrust
    level = AttitudeTarget(q=quat_from_euler(0, 0, 0), rates=(0, 0, 0), thrust=h)
    offboard_attitude(plant, level, 0.1, lambda p: 0)
    assert ap.request_nav(NavState.OFFBOARD).ok
    offboard_attitude(plant, level, 0.2, lambda p: 0)
    t, y = offboard_attitude(plant, AttitudeTarget(q=quat_from_euler(0, 1.0, 0), rates=(0, 0, 0), thrust=h),
                             1.0, lambda p: quat_to_euler(tuple(p.x[6:10]))[1])
    assert 0.2 <= rise_time(t, y, 1.0) <= 0.4
    assert settling_time(t, y, 1.0) < 0.7
    assert overshoot(y, 1.0) < 0.05


def fly_velocity_step(plant, v_n, seconds):
    ap = plant.autopilot
    z = plant.telemetry().position_m[2]
    hold = PositionTarget(pos=(NAN, NAN, z), vel=(0.0, 0.0, NAN))
    for _ in range(50):
        ap.set_position_target(hold)
        plant.advance(0.02)
    assert ap.request_nav(NavState.OFFBOARD).ok
    step = PositionTarget(pos=(NAN, NAN, z), vel=(v_n, 0.0, NAN))
    t0 = plant.time_s
    t, v, th, alt = [], [], [], []
    while plant.time_s < t0 + seconds:
        if plant.tick % 10 == 0:
            ap.set_position_target(step)
        plant.step()
        if plant.tick % 15 == 0:
            tr = plant.truth()
            t.append(plant.time_s - t0)
            v.append(tr.velocity_mps[0])
            th.append(tr.payload_angles_rad[0])
            alt.append(tr.position_m[2])
    return np.array(t), np.array(v), np.array(th), np.array(alt), z


def test_pid_velocity_step_swings_lightly_damped():
    """Seed Figure 5.6 (l = 1 m, m_p = 0.2 kg): a big first swing that dies out slowly."""
    l, mp = 1.0, 0.2
    plant = hover(Plant(Scenario(payload=PayloadParams(mass_kg=mp, cable_length_m=l))))
    t, v, th, alt, z = fly_velocity_step(plant, 1.0, 20.0)
    mq = plant.scenario.vehicle.mass_kg
    period = 2 * math.pi / math.sqrt(G * (mq + mp) / (mq * l))
    i_peak = int(np.argmax(np.abs(th)))
    assert math.degrees(abs(th[i_peak])) > 5.0
    theta_ss = th[t > 15.0].mean()
    later = (t >= t[i_peak] + 3 * period - period / 2) & (t < t[i_peak] + 3 * period + period / 2)
    assert math.degrees(np.abs(th[later] - theta_ss).max()) > 1.0
    assert abs(v[t > 15.0].mean() - 1.0) < 0.05  # the PID does reach the setpoint
    assert np.abs(alt - z).max() < 0.2


def test_hover_thrust_estimate_reconverges_after_payload_mass_change():
    plant = hover(Plant(Scenario(payload=PayloadParams(mass_kg=0.3, cable_length_m=1.0))), settle_s=8.0)
    v = plant.scenario.vehicle
    true_hover = lambda m: (v.mass_kg + m) * G / (4 * v.max_thrust_per_motor_n)
    assert plant.autopilot.hover_thrust == pytest.approx(true_hover(0.3), abs=0.01)
    plant.change_payload_mass(0.1)
    t0 = plant.time_s
    converged_at = None
    while plant.time_s < t0 + 10.0:
        plant.advance(0.1)
        err = abs(plant.autopilot.hover_thrust - true_hover(0.1))
        if err < 0.01 and converged_at is None:
            converged_at = plant.time_s - t0
        elif err >= 0.01:
            converged_at = None
    assert converged_at is not None and converged_at <= 5.0


def stream_then_stop(plant, seconds):
    ap = plant.autopilot
    z = plant.telemetry().position_m[2]
    sp = PositionTarget(pos=(NAN, NAN, z), vel=(0.5, 0.0, NAN))
    for _ in range(50):
        ap.set_position_target(sp)
        plant.advance(0.02)
    assert ap.request_nav(NavState.OFFBOARD).ok
    for _ in range(int(seconds / 0.02)):
        ap.set_position_target(sp)
        plant.advance(0.02)
    return ap.last_setpoint_s


def test_offboard_loss_returns_home_and_lands_by_default():
    plant = hover(Plant(Scenario()))
    ap = plant.autopilot
    last = stream_then_stop(plant, 4.0)
    n_changes = len(ap.mode_changes)
    plant.advance(1.5)
    t_change, mode = ap.mode_changes[n_changes]
    assert mode == NavState.AUTO_RTL  # no RC: COM_OBL_RC_ACT 0 falls through to NAV_RCL_ACT Return
    delay = t_change - last - ap.params["COM_OF_LOSS_T"]
    assert 0.0 <= delay <= 0.02 + 1e-9  # within one position-controller period
    for _ in range(1200):
        plant.advance(0.1)
        if not ap.armed:
            break
    assert not ap.armed
    tr = plant.truth()
    assert math.hypot(tr.position_m[0], tr.position_m[1]) < 1.0
    assert tr.on_ground and ap.landed_state == LandedState.ON_GROUND


def test_offboard_loss_holds_when_configured():
    plant = hover(Plant(Scenario(px4=(("COM_OBL_RC_ACT", 5),))))
    ap = plant.autopilot
    last = stream_then_stop(plant, 2.0)
    plant.advance(1.5)
    t_change, mode = ap.mode_changes[-1]
    assert mode == NavState.AUTO_LOITER
    assert 0.0 <= t_change - last - 1.0 <= 0.02 + 1e-9
    plant.advance(10.0)
    assert ap.armed and ap.landed_state == LandedState.IN_AIR


def test_arming_rules():
    plant = Plant(Scenario())
    ap = plant.autopilot
    plant.advance_to(0.5)
    assert ap.arm().result == Result.TEMPORARILY_REJECTED  # estimator not ready
    assert ap.arming_refusal(heading_check=False) == "Preflight Fail: ekf2 not ready"
    plant.advance_to(1.5)
    # as PX4 SITL: the pre-arm checks pass, but arming is denied for a while after boot
    assert ap.arming_refusal(heading_check=False) is None
    res = ap.arm()
    assert res.result == Result.TEMPORARILY_REJECTED and res.text == "Arming denied: heading estimate not stable"
    plant.advance_to(HEADING_STABLE_S + 0.1)
    # as PX4: OFFBOARD without a setpoint stream is accepted while disarmed, and arming is then denied
    assert ap.request_nav(NavState.OFFBOARD).ok
    plant.advance(1.0)
    assert ap.nav_state == NavState.OFFBOARD  # no offboard-loss failsafe while disarmed
    res = ap.arm()
    assert res.result == Result.TEMPORARILY_REJECTED and res.text.startswith("Arming denied")
    assert ap.request_nav(NavState.AUTO_LOITER).ok
    assert ap.arm().ok
    assert ap.request_nav(NavState.OFFBOARD).result == Result.TEMPORARILY_REJECTED  # armed, no stream
    assert ap.arm().ok  # a retry is harmless
    plant.advance(11.0)
    assert not ap.armed  # COM_DISARM_PRFLT: no takeoff within 10 s
    assert any("auto-disarm" in text for _, _, text in ap.events)


def test_disarm_refused_in_air_and_land_disarms():
    plant = hover(Plant(Scenario()))
    ap = plant.autopilot
    assert ap.disarm().result == Result.TEMPORARILY_REJECTED
    assert ap.land().ok
    for _ in range(300):
        plant.advance(0.1)
        if not ap.armed:
            break
    assert not ap.armed
    assert any(text == "Landing detected" for _, _, text in ap.events)


def test_invalid_offboard_mixes_are_ignored():
    plant = Plant(Scenario())
    ap = plant.autopilot
    assert not ap.set_position_target(PositionTarget(vel=(1.0, NAN, 0.0)))  # N/E not paired
    assert not ap.set_position_target(PositionTarget(vel=(1.0, 1.0, NAN)))  # D uncontrolled
    assert not ap.set_position_target(PositionTarget(vel=(1e9, 0.0, 0.0)))
    assert ap.set_position_target(PositionTarget(pos=(NAN, NAN, -2.0), acc=(0.5, 0.0, NAN)))


def test_same_scenario_and_seed_give_identical_trajectories():
    from swingdamp.sim.scripted import enter_offboard, take_off
    runs = []
    for seed in (7, 7, 8):
        plant = Plant(Scenario(seed=seed))
        z = take_off(plant, 2.5)
        enter_offboard(plant, PositionTarget(pos=(NAN, NAN, z), vel=(1.0, 0.0, NAN)))
        theta, v = [], []
        for _ in range(200):  # 4 s of a 1 m/s step, sampled at 50 Hz
            plant.advance(0.02)
            tm = plant.telemetry()
            theta.append(tm.payload_angles_rad[0])
            v.append(tm.velocity_mps[0])
        runs.append((plant.x.copy(), np.array(theta), np.array(v)))
    assert np.array_equal(runs[0][0], runs[1][0])
    assert np.array_equal(runs[0][1], runs[1][1]) and np.array_equal(runs[0][2], runs[1][2])
    assert not np.array_equal(runs[0][1], runs[2][1])


# ---------------------------------------------------------------------- the plant speaking ArduPilot (issue 30)

def _swing_periods(result) -> dict:
    """Each controller's swing settling in periods, per step."""
    return {r.name: [s.get("swing_periods", math.inf) for s in r.steps] for r in result.damping}


def test_the_quick_mission_on_the_ardupilot_speaking_plant_matches_the_px4_speaking_one(tmp_path):
    """The whole quick id-then-damp mission in lockstep on the plant speaking ArduPilot (GUIDED,
    our altitude loop, the dialect told by the HEARTBEAT, the swing from the payload's own
    GLOBAL_POSITION_INT at 10 Hz) and on the plant speaking PX4 (OFFBOARD, DEBUG_VECT): both fly to
    the end with every swing settled, the same line length, and the swing settles within a period
    of the PX4-speaking figure, controller by controller."""
    import dataclasses

    from swingdamp.mission import MissionStatus
    from swingdamp.sim.lockstep import run_lockstep
    from swingdamp.plan.flight_plan import load_plan
    from tests.conftest import ROOT

    plan = load_plan(ROOT / "flightplans" / "quick_id_then_damp.toml")
    assert plan.autopilot == "auto"
    # the MPC flies steps on both (it previews its transfers only where no attitude input shaping
    # sits behind the setpoint: on PX4, not on ArduPilot), so that the two compare one controller
    plan = dataclasses.replace(plan, damping=dataclasses.replace(
        plan.damping, mpc=dataclasses.replace(plan.damping.mpc, preview=False)))
    scenario = Scenario(seed=11)
    ap = run_lockstep(dataclasses.replace(plan, payload_angles="position:2"), scenario, tmp_path / "ardupilot",
                      autopilot="ardupilot", report=False)
    px4 = run_lockstep(plan, scenario, tmp_path / "px4", report=False)
    assert ap.status is MissionStatus.OK, ap.status_text
    assert px4.status is MissionStatus.OK, px4.status_text
    log = (tmp_path / "ardupilot" / "identification.csv").read_text()
    assert ",OFFBOARD,identification," in log  # GUIDED, by its role: the fits took its rows
    length = scenario.payload.cable_length_m
    assert ap.fits["physical"].cable_length == pytest.approx(length, rel=0.05)
    assert ap.fits["physical"].cable_length == pytest.approx(px4.fits["physical"].cable_length, rel=0.03)
    periods_ap, periods_px4 = _swing_periods(ap), _swing_periods(px4)
    for name in ("LQR", "MPC"):
        mean_ap, mean_px4 = np.mean(periods_ap[name]), np.mean(periods_px4[name])
        assert mean_ap <= mean_px4 + 1.0, (name, periods_ap, periods_px4)
        assert max(periods_ap[name]) < 2.5, (name, periods_ap)
