"""PX4's MAVLink behaviour, driven in-process through the pure protocol object (no sockets)."""

import math
import random
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from swingdamp.sim.autopilot import HEADING_STABLE_S
from swingdamp.sim.params import Scenario
from swingdamp.sim.plant import Plant
from swingdamp.sim.px4_protocol import DEFAULT_RATES_HZ, M, Px4Protocol
from tests.test_endpoint_udp import ACC_NE_POS_D, VEL_NE_POS_D, hostile_messages, malformed

NAN = math.nan
GCS = M.MAVLink(None, srcSystem=255, srcComponent=190)


def decode(frames):
    p = M.MAVLink(None, 255, 190)
    out = []
    for f in frames:
        out.extend(p.parse_buffer(f) or [])
    return out


def command(proto, cmd, *params, target=(1, 1)):
    p = list(params) + [0.0] * (7 - len(params))
    frames = proto.receive_datagram(M.MAVLink_command_long_message(*target, cmd, 0, *p).pack(GCS))
    return decode(frames)


def ack(proto, cmd, *params, **kw):
    msgs = [m for m in command(proto, cmd, *params, **kw) if m.get_type() == "COMMAND_ACK"]
    assert len(msgs) == 1 and msgs[0].command == cmd
    assert msgs[0].target_system == 255 and msgs[0].target_component == 190
    return msgs[0].result


def setpoint(proto, mask, pos=(NAN,) * 3, vel=(NAN,) * 3, acc=(NAN,) * 3, frame=M.MAV_FRAME_LOCAL_NED, target=(1, 1)):
    return proto.receive_datagram(M.MAVLink_set_position_target_local_ned_message(
        0, *target, frame, mask, *pos, *vel, *acc, 0.0, 0.0).pack(GCS))


@pytest.fixture
def proto():
    plant = Plant(Scenario())
    plant.advance_to(HEADING_STABLE_S + 0.1)
    return Px4Protocol(plant)


def test_unknown_commands_are_unsupported_and_other_systems_ignored(proto):
    assert ack(proto, M.MAV_CMD_DO_CHANGE_SPEED, 1, 5) == M.MAV_RESULT_UNSUPPORTED
    assert command(proto, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(42, 1)) == []
    assert command(proto, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 99)) == []
    assert not proto.plant.autopilot.armed
    assert ack(proto, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(0, 0)) == M.MAV_RESULT_ACCEPTED  # broadcast


def test_do_set_mode_needs_the_custom_mode_flag(proto):
    assert ack(proto, M.MAV_CMD_DO_SET_MODE, 0, 4, 6) == M.MAV_RESULT_DENIED
    assert ack(proto, M.MAV_CMD_DO_SET_MODE, 1, 4, 6) == M.MAV_RESULT_ACCEPTED
    assert proto.plant.autopilot.nav_state.value == (4, 6)
    assert ack(proto, M.MAV_CMD_DO_SET_MODE, 1, 1, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED  # manual: no RC
    frames = proto.receive_datagram(M.MAVLink_set_mode_message(1, 1, (4 << 16) | (3 << 24)).pack(GCS))
    assert [m.result for m in decode(frames) if m.get_type() == "COMMAND_ACK"] == [0]
    assert proto.plant.autopilot.nav_state.value == (4, 3)


def test_mode_change_sends_current_mode_and_heartbeat(proto):
    proto.poll()
    ack(proto, M.MAV_CMD_DO_SET_MODE, 1, 4, 6)
    msgs = decode(proto.poll())
    cm = [m for m in msgs if m.get_type() == "CURRENT_MODE"]
    assert len(cm) == 1 and cm[0].custom_mode == (4 << 16) | (6 << 24)
    assert cm[0].standard_mode == M.MAV_STANDARD_MODE_LAND
    assert any(m.get_type() == "HEARTBEAT" for m in msgs)


def test_setpoint_rules_follow_px4(proto):
    ap = proto.plant.autopilot
    setpoint(proto, VEL_NE_POS_D, pos=(0, 0, -2.0), vel=(1.0, 0.5, 0.0))
    assert ap.position_target.vel[:2] == (1.0, 0.5) and math.isnan(ap.position_target.vel[2])
    assert ap.position_target.pos[2] == -2.0 and math.isnan(ap.position_target.pos[0])
    setpoint(proto, ACC_NE_POS_D, pos=(0, 0, -3.0), acc=(0.4, -0.2, 9.0))
    assert ap.position_target.acc[:2] == pytest.approx((0.4, -0.2)) and math.isnan(ap.position_target.acc[2])
    accepted = ap.last_setpoint_s
    for bad in [
        dict(mask=0, pos=(1, 1, -2), frame=M.MAV_FRAME_BODY_NED),  # BODY_NED position
        dict(mask=VEL_NE_POS_D, pos=(0, 0, -2), vel=(1, 0, 0), frame=M.MAV_FRAME_GLOBAL_INT),  # other frame
        dict(mask=VEL_NE_POS_D | 512, pos=(0, 0, -2), vel=(1, 0, 0)),  # force
        dict(mask=0b110111111011, vel=(1.0, 0, 0)),  # only v_N: E and D uncontrolled
        dict(mask=VEL_NE_POS_D, pos=(0, 0, -2), vel=(1e9, 0, 0)),  # absurd
        dict(mask=VEL_NE_POS_D, pos=(0, 0, NAN), vel=(1, 0, 0)),  # NaN where used
    ]:
        before = ap.position_target
        setpoint(proto, bad.pop("mask"), **bad)
        assert ap.position_target is before
    assert proto.stats["setpoint"] == 6
    # BODY_NED velocity is rotated by the heading
    setpoint(proto, 0b110111000111, vel=(1.0, 0.0, 0.0), frame=M.MAV_FRAME_BODY_NED)
    assert ap.last_setpoint_s >= accepted


def test_parameter_protocol_with_bytewise_int32(proto):
    msgs = decode(proto.receive_datagram(M.MAVLink_param_request_list_message(1, 1).pack(GCS)))
    assert {m.param_id for m in msgs} >= {"MPC_XY_VEL_P_ACC", "COM_OBL_RC_ACT", "MIS_TAKEOFF_ALT", "COM_OF_LOSS_T"}
    assert all(m.param_count == len(msgs) for m in msgs)
    rc = [m for m in msgs if m.param_id == "COM_OBL_RC_ACT"][0]
    assert rc.param_type == M.MAV_PARAM_TYPE_INT32 and struct.unpack("<i", struct.pack("<f", rc.param_value))[0] == 0
    raw5 = struct.unpack("<f", struct.pack("<i", 5))[0]
    (pv,) = decode(proto.receive_datagram(M.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", raw5,
                                                                      M.MAV_PARAM_TYPE_INT32).pack(GCS)))
    assert proto.plant.autopilot.params["COM_OBL_RC_ACT"] == 5
    (pv,) = decode(proto.receive_datagram(M.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_P_ACC", 1.2,
                                                                      M.MAV_PARAM_TYPE_REAL32).pack(GCS)))
    assert pv.param_value == pytest.approx(1.2) and proto.plant.autopilot.pos_ctl.kp_vel[0] == pytest.approx(1.2)
    (pv,) = decode(proto.receive_datagram(M.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_P_ACC", 99.0,
                                                                      M.MAV_PARAM_TYPE_REAL32).pack(GCS)))
    assert pv.param_value == pytest.approx(1.2)  # refused: the value in force is echoed
    (pv,) = decode(proto.receive_datagram(M.MAVLink_param_request_read_message(1, 1, b"MPC_XY_P", -1).pack(GCS)))
    assert pv.param_value == pytest.approx(0.95)


def test_request_message_and_timesync(proto):
    msgs = command(proto, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert [m.get_type() for m in msgs] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert msgs[1].capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    msgs = command(proto, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert msgs[1].get_type() == "HOME_POSITION" and msgs[1].latitude == int(47.397742e7)
    assert ack(proto, M.MAV_CMD_REQUEST_MESSAGE, 12345) == M.MAV_RESULT_DENIED
    (ts,) = decode(proto.receive_datagram(M.MAVLink_timesync_message(0, 777).pack(GCS)))
    assert ts.ts1 == 777 and ts.tc1 == proto.plant.time_us * 1000


def test_default_stream_rates_and_intervals(proto):
    plant = proto.plant
    counts = {}
    t0 = plant.time_s
    while plant.time_s < t0 + 10.0:
        plant.step()
        if proto.pending():
            for m in decode(proto.poll()):
                counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    for mid, hz in DEFAULT_RATES_HZ.items():
        name = M.mavlink_map[mid].msgname
        assert counts.get(name, 0) == pytest.approx(10.0 * hz, abs=1.0), name
    assert ack(proto, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    assert proto.stream_interval_us(M.MAVLINK_MSG_ID_ATTITUDE) == 0
    assert ack(proto, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0) == 0
    assert proto.stream_interval_us(M.MAVLINK_MSG_ID_ATTITUDE) == 10000
    # real PX4 SITL (main of 2026) answers a HEARTBEAT interval request with FAILED, and so do we
    assert ack(proto, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 100000) == M.MAV_RESULT_FAILED
    # PX4's set_message_interval: a NaN interval is the default rate; param3/4/7 other than 0 FAILED
    assert ack(proto, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    assert ack(proto, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, NAN) == 0
    assert proto.stream_interval_us(M.MAVLINK_MSG_ID_ATTITUDE) == 10000
    for i in (2, 3, 6):
        params = [M.MAVLINK_MSG_ID_ATTITUDE, 20000, 0, 0, 0, 0, 0]
        params[i] = 1
        assert ack(proto, M.MAV_CMD_SET_MESSAGE_INTERVAL, *params) == M.MAV_RESULT_FAILED
    assert proto.stream_interval_us(M.MAVLINK_MSG_ID_ATTITUDE) == 10000


def fly(fuzz_seed):
    """A scripted offboard flight through the protocol; optionally fuzzed between setpoints."""
    plant = Plant(Scenario(seed=3))
    proto = Px4Protocol(plant)
    rng = random.Random(fuzz_seed)
    good = [M.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(GCS),
            M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, VEL_NE_POS_D, 0, 0, -9, 3, 0, 0, 0, 0, 0, 0,
                                                            0).pack(GCS)]
    harmless = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 0, 0, 0, 0, 3).pack(GCS)
    plant.advance_to(HEADING_STABLE_S + 0.1)
    command(proto, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    command(proto, M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN)
    plant.advance_to(10.0)
    sent = 0
    while plant.time_s < 20.0:
        setpoint(proto, VEL_NE_POS_D, pos=(0, 0, -2.5), vel=(1.0 if plant.time_s > 12 else 0.0, 0.0, 0.0))
        if plant.time_s > 11.0 and plant.autopilot.nav_state.value != (6, 0):
            command(proto, M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        if fuzz_seed is not None:
            for _ in range(40):
                proto.receive_datagram(malformed(rng, good, harmless))
            for f in hostile_messages(GCS, rng):
                proto.receive_datagram(f)
            sent += 40 + 8
        plant.advance(0.03)
    return plant, proto, sent


def test_fuzzed_flight_is_bit_identical_to_the_clean_one():
    clean, _, _ = fly(None)
    fuzzed, proto, sent = fly(99)
    assert sent >= 10_000
    assert np.array_equal(clean.x, fuzzed.x)
    assert proto.stats["bad_data"] + proto.stats["incomplete"] + proto.stats["undecodable"] > 5000
    assert clean.truth().velocity_mps[0] == pytest.approx(1.0, abs=0.1)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_any_bytes_are_survived(data):
    plant = Plant(Scenario())
    proto = Px4Protocol(plant)
    proto.receive_datagram(data)
    assert not plant.autopilot.armed


# ---------------------------------------------------------------------- the plant speaking ArduPilot (issue 30)

def ardupilot_plant(**kw):
    from swingdamp.sim.ardupilot import ArduPilotProtocol

    plant = Plant(Scenario(seed=3), autopilot="ardupilot")
    return plant, ArduPilotProtocol(plant, **kw)


def fly_for(plant, proto, seconds):
    """Advance the plant, collecting what the protocol sends (decoded)."""
    out = []
    end = plant.time_s + seconds
    while plant.time_s < end:
        plant.step()
        if proto.pending():
            out.extend(decode(proto.poll()))
    return out


def ap_setpoint(proto, mask, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)):
    msg = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, 0, 0)
    return decode(proto.receive_datagram(msg.pack(GCS)))


def airborne_in_guided(altitude_m=3.0):
    from swingdamp.sim.ardupilot import GPS_READY_S, GUIDED

    plant, proto = ardupilot_plant()
    fly_for(plant, proto, GPS_READY_S + 0.2)
    assert ack(proto, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    assert ack(proto, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert ack(proto, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m) == M.MAV_RESULT_ACCEPTED
    fly_for(plant, proto, 8.0)
    assert plant.autopilot.submode == "pos" and -plant.telemetry().position_m[2] == pytest.approx(altitude_m, abs=0.15)
    return plant, proto


def test_ardupilot_plant_heartbeat_arming_delay_and_takeoff_rules():
    from swingdamp.sim.ardupilot import GPS_READY_S, GUIDED

    plant, proto = ardupilot_plant()
    hb = [m for m in fly_for(plant, proto, 1.2) if m.get_type() == "HEARTBEAT"]
    assert hb and hb[-1].autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb[-1].custom_mode == 0  # STABILIZE
    assert ack(proto, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED  # EKF not on GPS yet
    assert ack(proto, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_FAILED  # GUIDED needs a position too
    fly_for(plant, proto, GPS_READY_S)
    assert ack(proto, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED  # STABILIZE: no RC here
    assert ack(proto, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == M.MAV_RESULT_FAILED  # disarmed
    assert ack(proto, M.MAV_CMD_DO_SET_MODE, 1, 3) == M.MAV_RESULT_FAILED  # AUTO: not flown by the plant
    assert ack(proto, M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == M.MAV_RESULT_ACCEPTED
    out = fly_for(plant, proto, 0.05)
    assert [m.custom_mode for m in out if m.get_type() == "HEARTBEAT"][:1] == [GUIDED]  # announced at once
    assert not any(m.get_type() == "CURRENT_MODE" for m in out)
    assert ack(proto, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert ack(proto, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == M.MAV_RESULT_ACCEPTED
    fly_for(plant, proto, 8.0)
    assert plant.autopilot.ap_mode == GUIDED and plant.autopilot.submode == "pos"  # still GUIDED, holding
    assert -plant.telemetry().position_m[2] == pytest.approx(3.0, abs=0.15)
    assert ack(proto, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == M.MAV_RESULT_FAILED  # not landed


def test_ardupilot_guided_masks_the_silent_drop_the_partial_mask_stop_and_no_ack():
    plant, proto = airborne_in_guided()
    ap = plant.autopilot
    d0 = plant.telemetry().position_m[2]
    # acceleration + D position (0x0C3B): taken as acceleration alone, the D position 2 m higher dropped
    assert ap_setpoint(proto, 0x0C3B, pos=(0.0, 0.0, d0 - 2.0), acc=(0.5, 0.0, 0.0)) == []  # never a COMMAND_ACK
    assert ap.submode == "accel" and ap._cmd_acc == (0.5, 0.0, 0.0)
    out = []
    for _ in range(20):
        out += fly_for(plant, proto, 0.1)
        ap_setpoint(proto, 0x0C3B, pos=(0.0, 0.0, d0 - 2.0), acc=(0.5, 0.0, 0.0))
    pt = [m for m in out if m.get_type() == "POSITION_TARGET_LOCAL_NED"]
    assert pt and pt[-1].type_mask == 0x0C3F and pt[-1].afx == pytest.approx(0.5)
    tm = plant.telemetry()
    assert tm.velocity_mps[0] > 0.5 and abs(tm.position_m[2] - d0) < 0.3  # accelerating north, not climbing 2 m
    # one acceleration ignored (0x0D3F: afz's bit): the group is ignored, nothing else used -> stop
    ap_setpoint(proto, 0x0D3F, acc=(0.5, 0.0, 0.0))
    assert ap.submode == "velaccel" and ap._cmd_vel == (0.0, 0.0, 0.0) and ap._cmd_acc == (0.0, 0.0, 0.0)
    for _ in range(40):
        fly_for(plant, proto, 0.1)
        ap_setpoint(proto, 0x0D3F, acc=(0.5, 0.0, 0.0))
    assert abs(plant.telemetry().velocity_mps[0]) < 0.1  # stopped
    # PX4's acceleration + D position mask (2363: afz ignored too) stops ArduPilot the same way
    ap_setpoint(proto, 2363, pos=(0.0, 0.0, d0), acc=(1.0, 0.0, 0.0))
    assert ap._cmd_acc == (0.0, 0.0, 0.0)
    # outside GUIDED a setpoint is ignored and no POSITION_TARGET_LOCAL_NED is sent
    assert ack(proto, M.MAV_CMD_DO_SET_MODE, 1, 17) == M.MAV_RESULT_ACCEPTED  # BRAKE
    ap_setpoint(proto, 0x0C3F, acc=(1.0, 0.0, 0.0))
    assert ap._cmd_acc == (0.0, 0.0, 0.0)
    assert not any(m.get_type() == "POSITION_TARGET_LOCAL_NED" for m in fly_for(plant, proto, 1.0))


def test_ardupilot_guid_timeout_stops_the_vehicle_and_stays_in_guided():
    from swingdamp.sim.ardupilot import GUIDED

    plant, proto = airborne_in_guided()
    ap = plant.autopilot
    for _ in range(20):  # 2 s of 1 m/s^2 north, then silence
        ap_setpoint(proto, 0x0C3F, acc=(1.0, 0.0, 0.0))
        fly_for(plant, proto, 0.1)
    assert plant.telemetry().velocity_mps[0] > 1.0
    fly_for(plant, proto, 2.5)
    assert not ap.timed_out  # 2.5 s < GUID_TIMEOUT (3 s)
    fly_for(plant, proto, 0.7)
    assert ap.timed_out and ap.ap_mode == GUIDED
    fly_for(plant, proto, 6.0)
    assert abs(plant.telemetry().velocity_mps[0]) < 0.1 and ap.ap_mode == GUIDED  # braked and holding


def _tilt_after_step(proto, plant, acc_n, seconds):
    """ATTITUDE_TARGET's tilt acceleration (north, m/s^2) and the time (s) since ``acc_n`` (m/s^2
    north) was first asked for, over ``seconds`` of 0x0C3F setpoints at 20 Hz."""
    from swingdamp.link.dialect import tilt_acceleration

    t0, rows = plant.time_s, []
    while plant.time_s < t0 + seconds:
        ap_setpoint(proto, 0x0C3F, acc=(acc_n, 0.0, 0.0))
        for m in fly_for(plant, proto, 0.05):
            if m.get_type() == "ATTITUDE_TARGET":
                rows.append((m.time_boot_ms / 1000.0 - t0, tilt_acceleration(m.q)[0]))
    return rows


@pytest.mark.parametrize("tc", [0.15, 0.4])
def test_ardupilot_attitude_target_is_shaped_with_atc_input_tc(tc):
    """ArduPilot's ATTITUDE_TARGET is the attitude target after its input shaping (a first-order
    lag of ATC_INPUT_TC on the lean angle asked for), not the position controller's attitude:
    a 0.8 m/s^2 acceleration step reaches 63 % of its tilt about ATC_INPUT_TC later (plus the
    jerk limit's ramp), and the jerk limit is PSC_JERK_XY no more than the angular acceleration
    limit allows (0.5 sqrt(WPNAV_ACCEL * ATC_ACCEL_R_MAX g): 10.8 m/s^3 by default)."""
    plant, proto = airborne_in_guided()
    ap = plant.autopilot
    ap.set_ap_param("ATC_INPUT_TC", tc)
    ap.set_ap_param("PSC_JERK_XY", 20.0)
    ap.set_ap_param("GUID_OPTIONS", 32)  # the acceleration alone, as the damping flights fly it
    assert ap.jerk_limit_xy() == pytest.approx(0.5 * math.sqrt(2.5 * math.radians(1100.0) * 9.80665), rel=1e-6)
    _tilt_after_step(proto, plant, 0.0, 1.0)
    rows = _tilt_after_step(proto, plant, 0.8, 2.0)
    final = np.mean([a for t, a in rows if t > 1.5])
    assert final == pytest.approx(0.8, abs=0.1)
    t63 = next(t for t, a in rows if a >= 0.63 * final)
    ramp_s = 0.8 / ap.jerk_limit_xy()
    assert tc < t63 < tc + ramp_s + 0.15, (tc, t63)
    ap.set_ap_param("ATC_RATE_FF_ENAB", 0)  # no shaping: the target is the attitude asked for
    _tilt_after_step(proto, plant, 0.0, 1.5)
    rows = _tilt_after_step(proto, plant, 0.8, 1.0)
    assert next(t for t, a in rows if a >= 0.63 * final) < ramp_s + 0.1


def test_ardupilot_parameters_and_streams_as_ardupilot_answers_them():
    plant, proto = ardupilot_plant()
    read = lambda name: decode(proto.receive_datagram(  # noqa: E731
        M.MAVLink_param_request_read_message(1, 1, name.encode(), -1).pack(GCS)))
    (pv,) = read("PSC_VELXY_P")
    assert pv.param_type == M.MAV_PARAM_TYPE_REAL32 and pv.param_value == pytest.approx(
        plant.autopilot.params["MPC_XY_VEL_P_ACC"])
    assert read("PSC_NE_VEL_P") == [] and read("MPC_XY_VEL_P_ACC") == []  # unknown names: no answer
    (pv,) = read("GUID_OPTIONS")
    assert (pv.param_value, pv.param_type) == (0.0, M.MAV_PARAM_TYPE_INT32)  # a plain float, not bytewise
    (pv,) = decode(proto.receive_datagram(M.MAVLink_param_set_message(1, 1, b"GUID_OPTIONS", 32.0,
                                                                     M.MAV_PARAM_TYPE_INT32).pack(GCS)))
    assert pv.param_value == 32.0 and plant.autopilot.ap_params["GUID_OPTIONS"] == 32.0
    (pv,) = decode(proto.receive_datagram(M.MAVLink_param_set_message(1, 1, b"PSC_VELXY_P", 1.5,
                                                                     M.MAV_PARAM_TYPE_REAL32).pack(GCS)))
    assert plant.autopilot.params["MPC_XY_VEL_P_ACC"] == 1.5
    assert ack(proto, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_DEBUG_VECT, -1) == M.MAV_RESULT_FAILED
    assert ack(proto, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 15000) == \
        M.MAV_RESULT_ACCEPTED


def test_ardupilot_plant_payload_reports_as_its_own_system_at_10_hz_once_we_have_spoken():
    plant, proto = ardupilot_plant()
    before = fly_for(plant, proto, 2.0)
    assert not any(m.get_srcSystem() == 2 for m in before)  # no route to us yet
    ack(proto, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)  # anything we send teaches the route
    out = fly_for(plant, proto, 3.0)
    gpi = [m for m in out if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 2]
    assert all(m.get_srcComponent() == 35 for m in gpi)
    assert len(gpi) in (30, 31)  # 10 Hz
    hb = [m for m in out if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2]
    assert len(hb) == 3 and hb[0].autopilot == M.MAV_AUTOPILOT_INVALID
    truth = plant.truth()
    last = gpi[-1]
    home = plant.scenario.home
    assert last.alt % 10 == 0  # whole centimetres
    assert last.alt / 1000.0 == pytest.approx(home.alt_m - truth.payload_position_m[2], abs=0.02)


def test_a_known_lag_on_the_vehicles_position_is_compensated_by_the_payload_position_offset():
    """The plant speaking ArduPilot reports its payload's true position (as SITL's does); the
    vehicle's own GLOBAL_POSITION_INT is re-stamped 60 ms late (an EKF behind the payload's GPS).
    Its swing from ``position:2`` then reads a false swing of lag * v / l while the vehicle moves;
    with ``payload_offset_s`` = the lag it follows the true swing as closely as the plant's 2 cm
    position noise on its 1 m line allows (0.9 deg rms without any lag), closer than 20 ms either side."""
    from swingdamp.link.session import Px4Session

    lag_s = 0.06
    plant, proto = airborne_in_guided()
    sessions = {off: Px4Session(payload_vector=None, sample_time_s=0.03) for off in (0.0, 0.04, lag_s, 0.08)}
    for off, s in sessions.items():
        s.configure("ardupilot", 2, off)
    truth_ms, errors = {}, {off: [] for off in sessions}
    legs = [(1.5, 6.0), (0.0, 4.0), (-1.5, 6.0), (0.0, 4.0)]
    for v_n, seconds in legs:
        end = plant.time_s + seconds
        while plant.time_s < end:
            if plant.tick % 100 == 0:  # the velocity setpoint again, well inside GUID_TIMEOUT
                ap_setpoint(proto, 0x09C7, vel=(v_n, 0.0, 0.0))
            plant.step()
            truth_ms[plant.time_us // 1000] = plant.truth().payload_angles_rad[0]
            if not proto.pending():
                continue
            for msg in decode(proto.poll()):
                if msg.get_type() == "GLOBAL_POSITION_INT" and msg.get_srcSystem() == 1:
                    msg.time_boot_ms += int(lag_s * 1000)  # the vehicle's report of p(t) labelled t + lag
                for off, s in sessions.items():
                    if s.on_message(msg, 0.0) == "PAYLOAD_POSITION" and math.isfinite(s.state.payload_angles[0]):
                        errors[off].append(s.state.payload_angles[0] - truth_ms[msg.time_boot_ms])
    rms = {off: math.degrees(math.sqrt(np.mean(np.square(e)))) for off, e in errors.items()}
    assert min(len(e) for e in errors.values()) > 150  # the payload's 10 Hz over 20 s of flight
    assert rms[0.0] > 1.0  # the lag's false swing (1.5 m/s over the plant's line)
    assert rms[lag_s] < 0.3 * rms[0.0] and rms[lag_s] < 1.1
    assert rms[lag_s] < min(rms[0.04], rms[0.08])
