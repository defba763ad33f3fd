"""The sans-I/O PX4 session on plain values: no sockets, no event loop, every time given."""

import math

import pytest

from companion.px4 import M, Mode, Setpoint, custom_mode, param_to_wire
from companion.session import CommandRefused, LinkLost, Px4Session, VehicleError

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
    s = Px4Session()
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
    from companion.session import stream_requests

    def hz(reqs):
        return {M.mavlink_map[r.msg_id].msgname: (1e6 / r.interval_us if r.interval_us > 0 else r.interval_us)
                for r in reqs}
    sensor = hz(stream_requests(0.03, "PAYLOAD"))  # a payload sensor: attitude, thrust, IMU once per tick
    assert sensor["LOCAL_POSITION_NED"] == sensor["POSITION_TARGET_LOCAL_NED"] == sensor["DEBUG_VECT"] == \
        pytest.approx(2 / 0.03)
    assert sensor["ATTITUDE"] == sensor["ATTITUDE_TARGET"] == sensor["HIGHRES_IMU"] == pytest.approx(1 / 0.03)
    imu = hz(stream_requests(0.03, None))  # no sensor: the IMU is the swing's source, no DEBUG_VECT
    assert imu["ATTITUDE"] == imu["HIGHRES_IMU"] == pytest.approx(2 / 0.03) and imu["DEBUG_VECT"] == -1
    assert imu["ATTITUDE_TARGET"] == pytest.approx(1 / 0.03)
    both = hz(stream_requests(0.03, "PAYLOAD", imu_swing=True))  # estimated, the sensor logged beside
    assert both["HIGHRES_IMU"] == both["ATTITUDE"] == both["DEBUG_VECT"] == pytest.approx(2 / 0.03)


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
