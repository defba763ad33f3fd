"""The sans-I/O PX4 session on plain values: no sockets, no event loop, every time given."""

import math

import pytest

from swingdamp.link.px4 import M, Mode, Setpoint, custom_mode, param_to_wire
from swingdamp.link.session import CommandRefused, LinkLost, Px4Session, VehicleError
from swingdamp.plan.flight_plan import DEFAULT_SAMPLE_TIME_S

_PX4 = M.MAVLink(None, 1, 1)
_PARSER = M.MAVLink(None, 9, 9)


def px4(msg):
    """``msg`` as it arrives from PX4 (system 1, component 1): encoded and decoded."""
    (decoded,) = _PARSER.parse_buffer(msg.pack(_PX4))
    return decoded


def heartbeat(mode: Mode = Mode.HOLD, armed: bool = False):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return px4(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, mode.custom_mode, 3, 3))


def ack(command, result):
    return px4(M.MAVLink_command_ack_message(command, result, 0, 0, 245, M.MAV_COMP_ID_ONBOARD_COMPUTER))


def position(t_s):
    return px4(M.MAVLink_local_position_ned_message(int(t_s * 1000), 0, 0, -2.5, 0, 0, 0))


def sent(session, now, kind=None):
    out = session.poll(now)
    return [m for m in out if kind is None or m.get_type() == kind]


def connected(now=0.0) -> Px4Session:
    s = Px4Session(sample_time_s=DEFAULT_SAMPLE_TIME_S)
    s.on_message(heartbeat(), now)
    return s


def test_heartbeat_is_sent_at_1_hz_and_only_once_per_period():
    s = connected()
    assert len(sent(s, 0.0, "HEARTBEAT")) == 1
    assert sent(s, 0.5, "HEARTBEAT") == []
    assert len(sent(s, 1.0, "HEARTBEAT")) == 1


def test_command_retries_carry_the_confirmation_count_then_give_up():
    s = connected()
    op = s.command(M.MAV_CMD_NAV_LAND, now=0.0, what="land")
    (first,) = sent(s, 0.0, "COMMAND_LONG")
    assert first.confirmation == 0
    assert sent(s, 0.3, "COMMAND_LONG") == []
    assert [m.confirmation for m in sent(s, 0.5, "COMMAND_LONG")] == [1]
    for t in (1.0, 1.5, 2.0, 2.5, 3.0, 3.5):  # 8 tries in all: enough for a link that loses 20 %
        sent(s, t)
    assert not op.done
    sent(s, 4.0)
    assert op.done
    with pytest.raises(CommandRefused, match="land: no answer .no COMMAND_ACK after 8 tries"):
        op.result()


def test_accepted_command_completes_and_a_refusal_carries_the_statustext():
    s = connected()
    op = s.command(M.MAV_CMD_NAV_LAND, now=0.0, what="land")
    s.on_message(ack(M.MAV_CMD_NAV_LAND, M.MAV_RESULT_ACCEPTED), 0.1)
    assert op.done and op.result() == M.MAV_RESULT_ACCEPTED
    op = s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=1.0, what="arm")
    s.on_message(px4(M.MAVLink_statustext_message(4, b"Arming denied: heading estimate not stable")), 1.05)
    s.on_message(ack(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_TEMPORARILY_REJECTED), 1.1)
    with pytest.raises(CommandRefused, match="arm: MAV_RESULT_TEMPORARILY_REJECTED .Arming denied") as exc:
        op.result()
    assert exc.value.result == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_duplicate_acks_of_a_retried_command_are_harmless():
    s = connected()
    op = s.command(M.MAV_CMD_NAV_TAKEOFF, now=0.0)
    sent(s, 0.6)  # one retry went out; both copies get an answer
    s.on_message(ack(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED), 0.7)
    s.on_message(ack(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED), 0.71)
    assert op.result() == M.MAV_RESULT_ACCEPTED
    assert sent(s, 5.0, "COMMAND_LONG") == []


def test_a_mode_change_waits_for_the_heartbeat_not_the_ack():
    s = connected()
    op = s.set_mode(Mode.OFFBOARD, now=1.0)
    s.on_message(ack(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED), 1.1)
    assert not op.done  # ACCEPTED alone is not trusted
    s.on_message(heartbeat(Mode.OFFBOARD), 1.2)
    assert op.done and op.result() is Mode.OFFBOARD


def test_the_double_ack_early_accepted_then_denied_is_a_refusal():
    s = connected()
    op = s.set_mode(Mode.OFFBOARD, now=1.0)
    s.on_message(ack(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED), 1.1)
    s.on_message(ack(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_DENIED), 1.15)
    s.on_message(heartbeat(Mode.HOLD), 1.2)
    with pytest.raises(CommandRefused, match="switch to OFFBOARD: MAV_RESULT_DENIED"):
        op.result()


def test_current_mode_confirms_too_but_an_old_heartbeat_does_not():
    s = connected()
    s.on_message(heartbeat(Mode.LAND), 0.5)
    op = s.set_mode(Mode.LAND, now=1.0)
    s.on_message(ack(M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED), 1.1)
    assert not op.done  # the mode matches, but nothing has reported it since the request
    s.on_message(px4(M.MAVLink_current_mode_message(0, custom_mode(4, 6), custom_mode(4, 6))), 1.2)
    assert op.result() is Mode.LAND


def test_parameters_are_read_then_set_with_their_type_and_retried():
    s = connected()
    op = s.get_param("COM_OBL_RC_ACT", now=0.0, retry_s=1.0, attempts=2)
    (req,) = sent(s, 0.0, "PARAM_REQUEST_READ")
    assert req.param_id == "COM_OBL_RC_ACT"
    assert len(sent(s, 1.0, "PARAM_REQUEST_READ")) == 1  # retried
    raw, ptype = param_to_wire(0, True)
    s.on_message(px4(M.MAVLink_param_value_message(b"COM_OBL_RC_ACT", raw, ptype, 1, 0)), 1.2)
    assert op.result() == 0
    op = s.set_param("COM_OBL_RC_ACT", 5, now=2.0)
    (ps,) = sent(s, 2.0, "PARAM_SET")
    assert ps.param_type == M.MAV_PARAM_TYPE_INT32
    raw5, _ = param_to_wire(5, True)
    s.on_message(px4(M.MAVLink_param_value_message(b"COM_OBL_RC_ACT", raw5, ptype, 1, 0)), 2.1)
    assert op.result() == 5
    op = s.set_param("COM_OBL_RC_ACT", 7, now=3.0)  # the autopilot keeps its value
    s.on_message(px4(M.MAVLink_param_value_message(b"COM_OBL_RC_ACT", raw5, ptype, 1, 0)), 3.1)
    with pytest.raises(VehicleError, match="autopilot kept 5 instead of 7"):
        op.result()
    with pytest.raises(VehicleError, match="type is unknown"):
        s.set_param("MPC_XY_P", 1.0, now=4.0)
    op = s.get_param("NOPE", now=5.0, retry_s=1.0, attempts=2)
    sent(s, 6.0), sent(s, 7.0)
    with pytest.raises(VehicleError, match="NOPE: no PARAM_VALUE after 2"):
        op.result()


def test_prestream_and_keep_alive_in_vehicle_time():
    s = connected()
    s.on_message(position(10.0), 0.0)
    s.start_stream(Setpoint.velocity_ne(0.0, 0.0, -2.5, 0.0))
    assert len(sent(s, 0.0, "SET_POSITION_TARGET_LOCAL_NED")) == 1
    t = 10.0
    while t < 11.05:  # LOCAL_POSITION_NED every 15 ms: the session resends once per Ts (30 ms)
        t = round(t + 0.015, 3)
        s.on_message(position(t), 0.0)
    resent = sent(s, 0.0, "SET_POSITION_TARGET_LOCAL_NED")
    assert 34 <= len(resent) <= 36 and s.prestream_ok()
    assert all(m.type_mask == 2531 for m in resent)
    s.stop_stream()
    s.on_message(position(t + 0.5), 0.0)
    assert sent(s, 0.0, "SET_POSITION_TARGET_LOCAL_NED") == [] and not s.prestream_ok()


def test_a_non_finite_setpoint_is_never_sent():
    s = connected()
    s.on_message(position(1.0), 0.0)
    with pytest.raises(VehicleError, match="non-finite setpoint"):
        s.send_setpoint(Setpoint.acceleration_ne(math.nan, 0.0, -2.5, 0.0))
    with pytest.raises(VehicleError, match="non-finite setpoint"):
        s.send_setpoint(Setpoint.velocity_ne(0.0, math.inf, -2.5, 0.0))
    assert sent(s, 0.0, "SET_POSITION_TARGET_LOCAL_NED") == []


def test_the_watchdog_stops_the_stream_asks_for_hold_and_fails_pending_operations():
    s = connected()
    s.description = "udpin://127.0.0.1:1"
    s.on_message(position(1.0), 10.0)
    s.start_stream(Setpoint.velocity_ne(0.0, 0.0, -2.5, 0.0))
    op = s.command(M.MAV_CMD_NAV_LAND, now=10.0)
    sent(s, 10.4)
    assert s.lost is None
    out = sent(s, 10.6)
    assert s.lost == "no LOCAL_POSITION_NED for 0.60 s on udpin://127.0.0.1:1"
    hold = [m for m in out if m.get_type() == "COMMAND_LONG" and m.command == M.MAV_CMD_DO_SET_MODE]
    assert hold and (hold[0].param2, hold[0].param3) == Mode.HOLD.value
    with pytest.raises(LinkLost):
        op.result()
    s.on_message(position(1.1), 10.7)
    assert sent(s, 10.7, "SET_POSITION_TARGET_LOCAL_NED") == []  # commanding stopped
    with pytest.raises(LinkLost, match="link lost: no LOCAL_POSITION_NED"):
        s.command(M.MAV_CMD_NAV_LAND, now=11.0)


def test_messages_from_other_systems_are_ignored_after_the_first_heartbeat():
    s = connected()
    other = M.MAVLink(None, 2, 1)
    (msg,) = _PARSER.parse_buffer(M.MAVLink_local_position_ned_message(5000, 9, 9, 9, 0, 0, 0).pack(other))
    assert s.on_message(msg, 0.0) == "OTHER_SYSTEM" and s.state.n_positions == 0


def timesync_reply(ts1_ns):
    return px4(M.MAVLink_timesync_message(1, ts1_ns))


def test_a_round_trip_across_a_stall_of_ours_is_dropped_and_said():
    s = connected()
    s.on_message(position(0.0), 0.0)
    (req,) = sent(s, 0.0, "TIMESYNC")
    s.note_stall(0.6)  # our loop did not run from 0.0 to 0.6: the reply waited for us
    s.on_message(timesync_reply(req.ts1), 0.6)
    assert list(s.rtt_samples) == [] and s.rtt_dropped == 1
    (req,) = sent(s, 0.7, "TIMESYNC")
    s.on_message(timesync_reply(req.ts1), 0.71)
    assert list(s.rtt_samples) == pytest.approx([0.01]) and s.rtt_dropped == 1


def test_the_watchdog_counts_silence_only_while_we_were_listening():
    s = connected()
    s.on_message(position(1.0), 10.0)
    s.note_stall(10.8)  # our own stall: the telemetry of those 0.8 s waits in the socket
    sent(s, 10.8)
    assert s.lost is None
    sent(s, 11.2)
    assert s.lost is None
    sent(s, 11.4)  # 0.6 s of silence since we listened again: the link is lost
    assert s.lost is not None and s.lost.startswith("no LOCAL_POSITION_NED for 1.40 s")


def test_parameter_retries_are_sized_to_a_slow_link():
    s = connected()
    assert s.param_retry_s == 1.0  # no round trip measured yet
    s.rtt_samples.extend([0.4, 0.5, 0.6, 0.7, 0.9])  # a 57600 baud radio, a loaded PX4
    assert s.param_retry_s == pytest.approx(4 * 0.82)
    op = s.get_param("MPC_XY_VEL_P_ACC", now=0.0)
    assert op.retry_s == pytest.approx(3.28) and op.attempts == 5
    assert len(sent(s, 0.0, "PARAM_REQUEST_READ")) == 1
    assert sent(s, 3.0, "PARAM_REQUEST_READ") == []  # not resent before its answer could be back
    assert len(sent(s, 3.3, "PARAM_REQUEST_READ")) == 1


def test_stream_rates_follow_the_swing_source():
    from swingdamp.link.session import stream_requests

    def hz(reqs):
        return {M.mavlink_map[r.msg_id].msgname: (1e6 / r.interval_us if r.interval_us > 0 else r.interval_us)
                for r in reqs}
    sensor = hz(stream_requests(0.03, "PAYLOAD"))  # a payload sensor: everything once per tick
    assert sensor["LOCAL_POSITION_NED"] == sensor["POSITION_TARGET_LOCAL_NED"] == sensor["DEBUG_VECT"] == \
        sensor["ATTITUDE"] == sensor["ATTITUDE_TARGET"] == sensor["HIGHRES_IMU"] == pytest.approx(1 / 0.03)
    imu = hz(stream_requests(0.03, None))  # no sensor: the IMU is the swing's source, no DEBUG_VECT
    assert imu["ATTITUDE"] == imu["HIGHRES_IMU"] == pytest.approx(2 / 0.03) and imu["DEBUG_VECT"] == -1
    assert imu["ATTITUDE_TARGET"] == imu["LOCAL_POSITION_NED"] == pytest.approx(1 / 0.03)
    both = hz(stream_requests(0.03, "PAYLOAD", imu_swing=True))  # estimated, the sensor logged beside
    assert both["HIGHRES_IMU"] == both["ATTITUDE"] == pytest.approx(2 / 0.03)
    assert both["DEBUG_VECT"] == pytest.approx(1 / 0.03)


def test_the_keep_alive_does_not_resend_just_before_the_stages_next_setpoint():
    s = connected()
    s.on_message(position(10.0), 0.0)
    s.start_stream(Setpoint.velocity_ne(0.0, 0.0, -2.5, 0.0))
    sent(s, 0.0)
    t, resent = 10.0, 0
    for k in range(1, 41):  # the stage answers every second position (each Ts) with its own setpoint
        t = round(t + 0.015, 3)
        s.on_message(position(t), 0.0)
        resent += len(sent(s, 0.0, "SET_POSITION_TARGET_LOCAL_NED"))
        if k % 2 == 0:
            s.send_setpoint(Setpoint.velocity_ne(0.1 * k, 0.0, -2.5, 0.0))
            sent(s, 0.0)
    assert resent == 0
    for _ in range(6):  # the stage stops answering: resent 1.5 Ts after its last, then every Ts
        t = round(t + 0.015, 3)
        s.on_message(position(t), 0.0)
        resent += len(sent(s, 0.0, "SET_POSITION_TARGET_LOCAL_NED"))
    assert resent == 2


# ---------------------------------------------------------------------- ArduPilot's dialect (issue 30)

_AP = M.MAVLink(None, 1, 1)
_PAYLOAD = M.MAVLink(None, 2, 35)


def ardupilot(msg, mav=_AP):
    (decoded,) = _PARSER.parse_buffer(msg.pack(mav))
    return decoded


def ap_heartbeat(mode: int = 0, armed: bool = False):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return ardupilot(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, 3, 3))


def ap_position(t_s, d=-2.5, vd=0.0):
    return ardupilot(M.MAVLink_local_position_ned_message(int(round(t_s * 1000)), 0, 0, d, 0, 0, vd))


def test_the_heartbeat_picks_ardupilots_dialect_and_its_modes_go_by_their_roles():
    s = Px4Session(sample_time_s=DEFAULT_SAMPLE_TIME_S)
    s.on_message(ap_heartbeat(4), 0.0)
    assert s.dialect.name == "ardupilot"
    assert s.state.mode_name == "OFFBOARD"  # GUIDED: the companion flies it
    s.on_message(ap_heartbeat(17), 0.1)
    assert s.state.mode_name == "HOLD"  # BRAKE
    s.on_message(ap_heartbeat(5), 0.2)
    assert s.state.mode_name == "LOITER"
    op = s.set_mode(Mode.HOLD, 1.0)
    (cmd,) = sent(s, 1.0, "COMMAND_LONG")
    assert (cmd.command, cmd.param1, cmd.param2) == (M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 17)
    s.on_message(ardupilot(M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, 0, 0, 0, 245, 191)), 1.1)
    s.on_message(ap_heartbeat(17), 1.2)
    assert op.done and op.result() is Mode.HOLD
    assert connected().dialect.name == "px4"  # a PX4 HEARTBEAT keeps PX4's


def test_a_plan_for_px4_refuses_an_ardupilot_and_the_other_way_round():
    s = Px4Session(autopilot="px4", sample_time_s=DEFAULT_SAMPLE_TIME_S)
    s.on_message(ap_heartbeat(), 0.0)
    with pytest.raises(VehicleError, match="plan's autopilot is 'px4' but the vehicle's HEARTBEAT says ArduPilot"):
        s.check()
    s = Px4Session(autopilot="ardupilot", sample_time_s=DEFAULT_SAMPLE_TIME_S)
    s.on_message(heartbeat(), 0.0)
    with pytest.raises(VehicleError, match="'ardupilot' but the vehicle's HEARTBEAT says autopilot type 12"):
        s.check()
    with pytest.raises(ValueError, match="autopilot must be one of auto, px4, ardupilot"):
        Px4Session(autopilot="inav", sample_time_s=DEFAULT_SAMPLE_TIME_S)


def test_ardupilot_setpoints_hold_altitude_with_our_own_loop_never_a_d_position():
    s = Px4Session(sample_time_s=DEFAULT_SAMPLE_TIME_S)
    s.on_message(ap_heartbeat(4, armed=True), 0.0)
    s.on_message(ap_position(1.0, d=-2.0, vd=0.5), 0.0)  # 0.5 m below the 2.5 m asked for, sinking
    s.start_stream(Setpoint.velocity_ne(1.0, -0.5, -2.5, 0.3))
    (vel,) = sent(s, 0.0, "SET_POSITION_TARGET_LOCAL_NED")
    assert vel.type_mask == 0x09C7  # velocities (all three), yaw; no position, no acceleration group
    assert (vel.vx, vel.vy) == (1.0, -0.5) and vel.vz == pytest.approx(-0.5)  # climb at 1/s x 0.5 m
    assert vel.yaw == pytest.approx(0.3)
    s.send_setpoint(Setpoint.acceleration_ne(0.8, 0.1, -2.5, 0.3))
    (acc,) = sent(s, 0.0, "SET_POSITION_TARGET_LOCAL_NED")
    assert acc.type_mask == 0x083F  # all three accelerations go together
    assert (acc.afx, acc.afy) == pytest.approx((0.8, 0.1))
    assert acc.afz == pytest.approx(1.0 * -0.5 - 1.5 * 0.5)  # PD on the altitude: up, and against the sink
    s.on_message(ap_position(1.03, d=-2.5, vd=0.0), 0.03)  # on the altitude: no vertical correction
    s.send_setpoint(Setpoint.acceleration_ne(0.8, 0.1, -2.5, 0.3))
    (acc,) = sent(s, 0.03, "SET_POSITION_TARGET_LOCAL_NED")
    assert acc.afz == 0.0
    assert s.prestream_ok()  # GUIDED needs no pre-stream


def test_ardupilot_parameters_travel_as_plain_floats_and_takeoff_is_above_home():
    s = Px4Session(sample_time_s=DEFAULT_SAMPLE_TIME_S)
    s.on_message(ap_heartbeat(), 0.0)
    s.on_message(ardupilot(M.MAVLink_param_value_message(b"GUID_OPTIONS", 32.0, M.MAV_PARAM_TYPE_INT32, 900, 3)), 0.1)
    assert s.state.params["GUID_OPTIONS"] == 32.0  # not PX4's bytewise INT32
    op = s.set_param("GUID_OPTIONS", 0, 0.2)
    (msg,) = sent(s, 0.2, "PARAM_SET")
    assert (msg.param_value, msg.param_type) == (0.0, M.MAV_PARAM_TYPE_INT32)
    assert not op.done
    assert s.dialect.param_names("MPC_XY_VEL_P_ACC") == ("PSC_VELXY_P", "PSC_NE_VEL_P")
    with pytest.raises(ValueError, match="MPC_XY_CRUISE has no ArduPilot counterpart"):
        s.dialect.param_names("MPC_XY_CRUISE")
    assert s.dialect.takeoff_params(2.5, 584.0)[6] == 2.5  # metres above home, not AMSL as PX4's
    assert Px4Session(sample_time_s=DEFAULT_SAMPLE_TIME_S).dialect.takeoff_params(2.5, 584.0)[6] == 586.5


def gpi(mav, t_s, north_m=0.0, east_m=0.0, down_m=0.0, vel=(0.0, 0.0, 0.0), lat0=47.3977419, lon0=8.5455938,
        alt0=500.0):
    """A GLOBAL_POSITION_INT at NED (north, east, down) from (lat0, lon0, alt0), as GLOBAL_POSITION_INT rounds it."""
    lat = lat0 + math.degrees(north_m / 6_371_000.0)
    lon = lon0 + math.degrees(east_m / (6_371_000.0 * math.cos(math.radians(lat0))))
    return ardupilot(M.MAVLink_global_position_int_message(
        int(round(t_s * 1000)), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((alt0 - down_m) * 1000)),
        0, *(int(round(v * 100)) for v in vel), 0), mav)


def test_payload_angles_from_the_payload_systems_position_and_the_pendulum_between_reports():
    s = Px4Session(payload_vector=None, payload_sysid=2, sample_time_s=DEFAULT_SAMPLE_TIME_S)
    s.on_message(ap_heartbeat(4, armed=True), 0.0)
    theta0 = math.radians(10.0)
    r_n, r_d = 2.0 * math.sin(theta0), 2.0 * math.cos(theta0)  # a 2 m line swung 10 deg north, at rest
    for k in range(11):  # the vehicle's own fixes at 100 Hz, hovering
        s.on_message(gpi(_AP, 9.95 + 0.01 * k), 0.0)
    assert s.on_message(gpi(_PAYLOAD, 10.0, r_n, 0.0, r_d), 0.0) == "PAYLOAD_POSITION"
    assert s.state.n_payload == 1
    assert s.state.payload_angles[0] == pytest.approx(theta0, abs=math.radians(0.5))  # cm/1e-7 deg rounding
    assert s.state.payload_angles[1] == pytest.approx(0.0, abs=math.radians(0.5))
    # between reports each vehicle sample carries the swing on: a 2 m pendulum, 0.09 s later, no acceleration
    s.on_message(ap_position(10.09), 0.0)
    w = math.sqrt(9.80665 / 2.0)
    assert s.state.payload_t_s == pytest.approx(10.09)
    assert s.state.payload_angles[0] == pytest.approx(theta0 * math.cos(w * 0.09), abs=math.radians(0.5))
    assert s.state.payload_angles[0] < theta0 - math.radians(0.1)  # it did move, as the pendulum does
    # without reports the fill stops: the controllers see the angles age
    s.on_message(ap_position(10.5), 0.0)
    assert s.state.payload_t_s == pytest.approx(10.09)
    # the payload on the ground beside the vehicle (not below it): counted, but no swing
    s.on_message(gpi(_PAYLOAD, 10.6, 0.3, 0.0, 0.0), 0.0)
    assert s.state.n_payload == 2 and math.isnan(s.state.payload_angles[0])
    # other systems' positions are not the payload's
    s.on_message(gpi(M.MAVLink(None, 3, 1), 10.7, 0.3, 0.0, 2.0), 0.0)
    assert s.state.n_payload == 2


def test_stream_requests_with_a_payload_system_ask_for_the_vehicles_global_position():
    from swingdamp.link.session import stream_requests

    reqs = {r.msg_id: r for r in stream_requests(0.03, None, payload_sysid=2)}
    assert reqs[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT].interval_us == 15_000
    assert reqs[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT].essential
    assert M.MAVLINK_MSG_ID_DEBUG_VECT not in reqs  # ArduPilot has no such stream: not asked at all
    reqs = {r.msg_id: r for r in stream_requests(0.03, "PAYLOAD")}
    assert reqs[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT].interval_us == -1
