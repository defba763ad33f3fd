"""The plant over real UDP on loopback (``python -m swingdamp.sim`` as a process), flown by pymavlink."""

import math
import random

import numpy as np
import pytest

from tests.sim_process import M, NAN, MavClient
from swingdamp.sim.autopilot import HEADING_STABLE_S
from swingdamp.sim.process import SimProcess

ARMABLE_S = HEADING_STABLE_S + 0.1  # vehicle time from which the plant (as PX4) arms

AUTO, POSCTL, OFFBOARD = 4, 3, 6
TAKEOFF, LOITER, RTL, LAND = 2, 3, 5, 6
VEL_NE_POS_D = 2531  # N/E velocity + D position + yaw (DESIGN.md section 4)
ACC_NE_POS_D = 2363  # N/E acceleration + D position + yaw


@pytest.fixture
def link():
    client = MavClient()
    sim = SimProcess(client.port, speed=10.0)
    client.wait(lambda m: m.get_type() == "HEARTBEAT", 10.0, "first heartbeat")
    yield client, sim
    rc, output = sim.stop()
    client.close()
    assert rc == 0, output  # clean exit on SIGTERM


def fly_to_hover(c: MavClient) -> float:
    assert c.set_mode(AUTO, LOITER) == M.MAV_RESULT_ACCEPTED
    c.wait_vehicle_time(ARMABLE_S - c.time_s if c.time_s < ARMABLE_S else 0.0)
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
    c.wait_mode(AUTO, LOITER, timeout=30.0)
    c.wait_vehicle_time(3.0)
    return c.latest["LOCAL_POSITION_NED"].z


def test_heartbeat_arming_takeoff_offboard_failsafes_and_landing(link):
    c, sim = link
    hb = c.latest["HEARTBEAT"]
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert c.custom_mode() == (AUTO, LOITER) and hb.system_status in (M.MAV_STATE_STANDBY, M.MAV_STATE_ACTIVE)

    # Arming refused right after boot with PX4's text, in Land mode (PX4 does not arm in Land/Return),
    # accepted in Hold.
    c.wait_vehicle_time(1.5 - c.time_s)
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.wait(lambda m: m.get_type() == "STATUSTEXT" and "heading estimate not stable" in m.text, 5.0,
                  "the heading refusal")
    c.wait_vehicle_time(ARMABLE_S - c.time_s)
    assert c.set_mode(AUTO, LAND) == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.wait(lambda m: m.get_type() == "STATUSTEXT" and "Arming denied" in m.text, 5.0,
                  "STATUSTEXT explaining the refusal")
    z_hold = fly_to_hover(c)
    hb = c.wait(lambda m: m.get_type() == "HEARTBEAT", 3.0)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
    assert -z_hold == pytest.approx(2.5, abs=0.3)  # MIS_TAKEOFF_ALT
    assert c.latest["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_IN_AIR
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED  # in air

    # OFFBOARD needs a live setpoint stream.
    assert c.set_mode(OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED
    hold = lambda: c.setpoint(VEL_NE_POS_D, pos=(NAN, NAN, z_hold), vel=(0.0, 0.0, NAN))
    c.wait_vehicle_time(1.0, hold)
    assert c.set_mode(OFFBOARD) == M.MAV_RESULT_ACCEPTED
    c.wait_mode(OFFBOARD, 0, timeout=5.0)

    # 1 m/s north velocity step, Z held.
    step = lambda: c.setpoint(VEL_NE_POS_D, pos=(NAN, NAN, z_hold), vel=(1.0, 0.0, NAN))
    c.wait_vehicle_time(10.0, step)
    lp = c.latest["LOCAL_POSITION_NED"]
    assert lp.vx == pytest.approx(1.0, abs=0.1) and abs(lp.vy) < 0.1 and lp.z == pytest.approx(z_hold, abs=0.2)
    assert c.latest["POSITION_TARGET_LOCAL_NED"].vx == pytest.approx(1.0, abs=0.05)

    # N/E acceleration + D position: decelerate at 0.5 m/s^2 for 2 s.
    v0 = c.latest["LOCAL_POSITION_NED"].vx
    alts = []

    def brake():
        c.setpoint(ACC_NE_POS_D, pos=(NAN, NAN, z_hold), acc=(-0.5, 0.0, NAN))
        alts.append(c.latest["LOCAL_POSITION_NED"].z)
    c.wait_vehicle_time(2.0, brake)
    v1 = c.latest["LOCAL_POSITION_NED"].vx
    assert v1 - v0 == pytest.approx(-1.0, abs=0.3)  # a bit more than commanded: drag helps
    assert c.latest["POSITION_TARGET_LOCAL_NED"].afx == pytest.approx(-0.5, abs=1e-6)
    assert max(abs(z - z_hold) for z in alts) < 0.2

    # Offboard loss with COM_OBL_RC_ACT = 5: Hold.
    assert c.param_set("COM_OBL_RC_ACT", 5, is_int=True) == 5
    c.wait_vehicle_time(3.0, hold)
    t_last = c.time_s
    c.wait_mode(AUTO, LOITER, timeout=10.0)
    assert c.time_s - t_last - 1.0 == pytest.approx(0.0, abs=0.06)

    # Default COM_OBL_RC_ACT = 0 without RC: Return, which flies home, lands and disarms.
    assert c.param_set("COM_OBL_RC_ACT", 0, is_int=True) == 0
    c.wait_vehicle_time(1.0, hold)
    assert c.set_mode(OFFBOARD) == M.MAV_RESULT_ACCEPTED
    c.wait_vehicle_time(2.0, step)
    t_last = c.time_s
    c.wait_mode(AUTO, RTL, timeout=10.0)
    assert c.time_s - t_last - 1.0 == pytest.approx(0.0, abs=0.06)
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 60.0,
           "disarm after the return")
    lp = c.latest["LOCAL_POSITION_NED"]
    assert math.hypot(lp.x, lp.y) < 1.0 and abs(lp.z) < 0.2
    assert c.latest["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND


def measured_rate(c: MavClient, seconds: float) -> dict[str, float]:
    stamps = {"LOCAL_POSITION_NED": [], "POSITION_TARGET_LOCAL_NED": [], "DEBUG_VECT": []}
    c.keep_log = True
    c.log.clear()
    c.wait_vehicle_time(seconds)
    c.keep_log = False
    for _, msg in c.log:
        t = msg.get_type()
        if t in stamps:
            stamps[t].append(msg.time_usec * 1e-6 if t == "DEBUG_VECT" else msg.time_boot_ms * 1e-3)
    return {k: grid_rate(v) for k, v in stamps.items()}


def grid_rate(stamps: list[float]) -> float:
    """The rate (Hz of vehicle time) of the grid the stamps were sent on: the periods spanned,
    counting a gap (a datagram the loaded machine dropped) as the periods it covers, over the
    span. At least 80 % of the datagrams must have come."""
    dt = np.diff(stamps)
    periods = np.maximum(np.round(dt / np.median(dt)), 1.0)
    assert len(dt) >= 0.8 * periods.sum(), f"{periods.sum() - len(dt):.0f} of {periods.sum():.0f} lost"
    return periods.sum() / (stamps[-1] - stamps[0])


@pytest.mark.parametrize("speed", [1.0, 10.0])
def test_set_message_interval_gives_the_rate_in_vehicle_time(speed):
    c = MavClient()
    with SimProcess(c.port, speed=speed):
        c.wait(lambda m: m.get_type() == "HEARTBEAT", 10.0)
        default = measured_rate(c, 2.0)
        assert default["LOCAL_POSITION_NED"] == pytest.approx(30.0, rel=0.05)
        assert default["DEBUG_VECT"] == pytest.approx(10.0, rel=0.1)
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                    M.MAVLINK_MSG_ID_DEBUG_VECT):
            assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 20000) == M.MAV_RESULT_ACCEPTED
        rates = measured_rate(c, 4.0 if speed == 1.0 else 10.0)
        for name, hz in rates.items():
            assert hz == pytest.approx(50.0, rel=0.05), name
        assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 99999, 20000) == M.MAV_RESULT_FAILED  # PX4's answer
        dv = c.latest["DEBUG_VECT"]
        assert dv.name == "PAYLOAD" and abs(dv.x) < 0.05 and dv.z > 1.0  # angles (rad), tension (N)
    c.close()


def test_duplicate_commands_are_harmless(link):
    c, sim = link
    c.wait_vehicle_time(ARMABLE_S)
    c.keep_log = True
    for _ in range(3):  # a client retrying
        c.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    acks = []
    c.wait_vehicle_time(0.5)
    for _ in range(3):
        c.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, NAN, 0, 0, NAN, NAN, NAN, NAN))
    c.wait_mode(AUTO, LOITER, timeout=30.0)
    c.wait_vehicle_time(2.0)
    c.keep_log = False
    acks = [m for _, m in c.log if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks if a.command == M.MAV_CMD_COMPONENT_ARM_DISARM] == [0, 0, 0]
    assert [a.result for a in acks if a.command == M.MAV_CMD_NAV_TAKEOFF] == [0, 0, 0]
    texts = [m.text for _, m in c.log if m.get_type() == "STATUSTEXT"]
    assert texts.count("Armed by external command") == 1 and texts.count("Takeoff detected") == 1
    modes = [((m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF) for _, m in c.log
             if m.get_type() == "CURRENT_MODE"]
    assert modes.count((AUTO, TAKEOFF)) == 1
    assert -c.latest["LOCAL_POSITION_NED"].z == pytest.approx(2.5, abs=0.3)


def malformed(rng: random.Random, good: list[bytes], harmless: bytes) -> bytes:
    """A datagram no MAVLink parser should accept as a command: random bytes, or real frames
    truncated, bit-flipped or cut; a harmless valid frame may carry trailing garbage."""
    kind = rng.randrange(6)
    if kind == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
    frame = bytearray(rng.choice(good))
    if kind == 1:
        return bytes(frame[:rng.randrange(1, len(frame))])  # truncated
    if kind == 2:
        for i in rng.sample(range(len(frame)), rng.randrange(1, 4)):  # corrupted, distinct bytes
            frame[i] ^= 1 << rng.randrange(8)
        return bytes(frame)
    if kind == 3:
        return harmless + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
    if kind == 4:
        return b"\xfd" + bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
    return bytes(frame[rng.randrange(1, len(frame)):])  # tail of a frame


def hostile_messages(mav, rng: random.Random) -> list[bytes]:
    """Well-formed frames the plant must refuse: other systems, absurd setpoints, bad frames."""
    big = rng.choice([1e9, -1e9, NAN, math.inf])
    msgs = [
        M.MAVLink_command_long_message(42, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, NAN, NAN, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_NE_POS_D,
                                                        0, 0, big, big, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_BODY_NED, 0,
                                                        5, 5, -5, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_GLOBAL, VEL_NE_POS_D,
                                                        0, 0, -2, 3, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 7, 1, M.MAV_FRAME_LOCAL_NED, VEL_NE_POS_D,
                                                        0, 0, -2, -3, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_P_ACC", big, M.MAV_PARAM_TYPE_REAL32),
        M.MAVLink_param_set_message(1, 1, b"NOT_A_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32),
    ]
    return [m.pack(mav) for m in msgs]


def test_fuzz_while_flying(link):
    """10,000+ malformed datagrams during a flight: it completes and nothing else changes."""
    c, sim = link
    rng = random.Random(1234)
    z_hold = fly_to_hover(c)
    hold = lambda: c.setpoint(VEL_NE_POS_D, pos=(NAN, NAN, z_hold), vel=(0.0, 0.0, NAN))
    c.wait_vehicle_time(1.0, hold)
    assert c.set_mode(OFFBOARD) == M.MAV_RESULT_ACCEPTED
    step = lambda: c.setpoint(VEL_NE_POS_D, pos=(NAN, NAN, z_hold), vel=(1.0, 0.0, NAN))
    good = [M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, VEL_NE_POS_D, 0, 0, z_hold, 1.0, 0, 0,
                                                            0, 0, 0, 0, 0).pack(c.mav),
            M.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(c.mav),
            M.MAVLink_param_set_message(1, 1, b"MPC_XY_P", 0.1, 9).pack(c.mav)]
    harmless = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(c.mav)
    sent = 0
    params_before = c.param_set("MPC_XY_VEL_P_ACC", 1.8)

    def step_and_fuzz():
        nonlocal sent
        step()
        for _ in range(60):
            c.send_raw(malformed(rng, good, harmless))
            sent += 1
        for frame in hostile_messages(c.mav, rng):
            c.send_raw(frame)
            sent += 1
    c.wait_vehicle_time(25.0, step_and_fuzz, period_s=0.03, timeout=300)
    assert sent >= 10_000
    lp = c.latest["LOCAL_POSITION_NED"]
    assert lp.vx == pytest.approx(1.0, abs=0.15) and lp.z == pytest.approx(z_hold, abs=0.3)
    assert c.custom_mode() == (OFFBOARD, 0)
    assert c.latest["HEARTBEAT"].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # the forged force-disarms failed
    assert c.param_set("MPC_XY_VEL_P_ACC", 1.8) == pytest.approx(params_before)
    c.send(M.MAVLink_param_request_read_message(1, 1, b"MPC_XY_P", -1))
    assert c.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_XY_P").param_value == pytest.approx(0.95)
    assert c.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 60.0, "landed")
