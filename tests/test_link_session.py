"""Connection strings, the pure session pieces, and the vehicle session against scripted peers
on the in-memory link (PX4 behaviours that our plant does not show, such as the double ACK)."""

import asyncio
import math

import pytest
from hypothesis import given, strategies as st

from swingdamp.link.transports import ConnectionStringError, MemoryLink, parse_connection
from swingdamp.link.px4 import (M, Mode, Setpoint, custom_mode, decode_custom_mode, param_from_wire, param_to_wire)
from swingdamp.link.session import CommandTracker, VehicleState, prestream_ok
from swingdamp.link.vehicle import CommandRefused, LinkVehicle, NoHeartbeat
from swingdamp.plan.flight_plan import DEFAULT_SAMPLE_TIME_S


@pytest.mark.parametrize("text,mode,host,port", [
    ("udpin://0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
    ("udpin:0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
    ("udpout://127.0.0.1:14580", "udpout", "127.0.0.1", 14580),
    ("udpout:127.0.0.1:14580", "udpout", "127.0.0.1", 14580),
    ("udp://:14540", "udpin", "0.0.0.0", 14540),
])
def test_connection_strings(text, mode, host, port):
    ep = parse_connection(text)
    assert (ep.mode, ep.host, ep.port) == (mode, host, port)


@given(st.text(max_size=40))
def test_connection_parser_never_crashes(text):
    try:
        ep = parse_connection(text)
    except ConnectionStringError:
        return
    assert (ep.mode == "serial" and ep.baud > 0) or (ep.mode in ("udpin", "udpout", "tcpin", "tcpout")
                                                     and 0 < ep.port < 65536)


@given(st.integers(0, 255), st.integers(0, 255))
def test_custom_mode_round_trip(main, sub):
    assert decode_custom_mode(custom_mode(main, sub)) == (main, sub)


@given(st.integers(-2 ** 31, 2 ** 31 - 1))
def test_int32_parameters_travel_bytewise(v):
    try:
        raw, ptype = param_to_wire(v, True)
    except ValueError:  # a signalling-NaN bit pattern
        assert -8388607 <= v <= -4194305 or 2139095041 <= v <= 2143289343
        return
    wire = M.MAVLink_param_set_message(1, 1, b"X", raw, ptype).pack(M.MAVLink(None, 1, 1))
    (back,) = M.MAVLink(None, 2, 2).parse_buffer(wire)
    assert ptype == M.MAV_PARAM_TYPE_INT32 and param_from_wire(back.param_value, back.param_type) == v


def test_prestream_rule():
    ts = [i * 0.03 for i in range(40)]  # 33 Hz for 1.17 s
    assert prestream_ok(ts, ts[-1])
    assert not prestream_ok(ts[:20], ts[19])  # only 0.57 s
    gappy = [t for t in ts if not 0.5 < t < 0.6]
    assert not prestream_ok(gappy, gappy[-1])
    assert not prestream_ok(ts, ts[-1] + 0.2)  # the stream stopped
    # a steady 33 Hz on the sender's clock, timed by a vehicle-time estimate that snaps to each
    # position as it arrives over a queued link (57600 baud): 58 ms and 2 ms in turn
    snapped = [i * 0.03 + (0.014 if i % 2 else -0.014) for i in range(40)]
    steady = [i * 0.03 for i in range(40)]
    assert not prestream_ok(snapped, snapped[-1]) and prestream_ok(snapped, snapped[-1], steady)
    paused = snapped[:20] + [t + 0.09 for t in snapped[20:]]  # a real pause of the sender: on both clocks
    assert not prestream_ok(paused, paused[-1], steady[:20] + [t + 0.09 for t in steady[20:]])
    assert prestream_ok(snapped, snapped[-1], [t / 2 for t in steady], rate=2.0)  # a SITL at 2x
    assert not prestream_ok(snapped, snapped[-1] + 0.2, steady)  # the stream stopped


def test_command_tracker_retries_then_gives_up():
    tr = CommandTracker(retry_s=0.5, attempts=3)
    pc, msg = tr.start(400, (1,), now=0.0)
    assert msg.confirmation == 0
    assert tr.poll(0.2) == []
    (retry,) = tr.poll(0.5)
    assert retry.confirmation == 1 and retry.command == 400
    (retry,) = tr.poll(1.0)
    assert retry.confirmation == 2
    assert tr.poll(1.5) == [] and pc.timed_out and pc.done


def test_command_tracker_matches_acks_and_waits_on_in_progress():
    tr = CommandTracker(own=(245, 191))
    pc, _ = tr.start(22, (), now=0.0)
    assert tr.on_ack(M.MAVLink_command_ack_message(22, 0, 0, 0, 7, 7), 0.1) is None  # for someone else
    tr.on_ack(M.MAVLink_command_ack_message(22, M.MAV_RESULT_IN_PROGRESS, 50, 0, 245, 191), 0.1)
    assert not pc.done and tr.poll(5.0) == []  # no retry while in progress
    tr.on_ack(M.MAVLink_command_ack_message(22, 0, 100, 0, 245, 191), 5.1)
    assert pc.done and pc.result == 0


def test_vehicle_state_mirror_ignores_other_systems_and_non_autopilots():
    st_ = VehicleState()
    mav = M.MAVLink(None, 1, 1)
    gcs = M.MAVLink(None, 255, 190)

    def feed(msg, src):
        buf = msg.pack(src)
        (decoded,) = M.MAVLink(None, 9, 9).parse_buffer(buf)
        st_.apply(decoded, 0.0)
    feed(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3), gcs)
    assert st_.sysid is None
    feed(M.MAVLink_heartbeat_message(2, 12, 129, custom_mode(4, 3), 4, 3), mav)
    assert st_.sysid == 1 and st_.armed and st_.mode_name == "HOLD"
    feed(M.MAVLink_local_position_ned_message(1500, 1, 2, -3, 0.1, 0.2, 0.3), gcs)
    assert st_.n_positions == 0
    feed(M.MAVLink_local_position_ned_message(1500, 1, 2, -3, 0.1, 0.2, 0.3), mav)
    assert st_.t_s == 1.5 and st_.velocity_ned == pytest.approx((0.1, 0.2, 0.3))
    feed(M.MAVLink_debug_vect_message(b"PAYLOAD", 1500000, 0.1, -0.2, 3.0), mav)
    assert st_.payload_angles == pytest.approx((0.1, -0.2))


def test_setpoint_messages_carry_the_documented_type_masks():
    sp = Setpoint.velocity_ne(1.0, 0.0, -2.5, 0.0)
    msg = sp.message((1, 1), 1000)
    assert msg.type_mask == 2531 and msg.vx == 1.0 and msg.z == -2.5 and math.isnan(sp.acc[0])
    assert Setpoint.acceleration_ne(0.5, -0.5, -2.5, 0.0).message((1, 1), 0).type_mask == 2363


class ScriptedPx4:
    """A MAVLink peer on the memory link that answers like PX4 *versions we do not simulate*:
    an early ACCEPTED for DO_SET_MODE and then the commander's DENIED, mode unchanged."""

    def __init__(self, double_ack: bool):
        self.mav = M.MAVLink(None, 1, 1)
        self.parser = M.MAVLink(None, 1, 1)
        self.double_ack = double_ack
        self.peer = None
        self.mode = custom_mode(4, 3)

    def _deliver(self, data: bytes) -> bool:
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_DO_SET_MODE:
                self.send(M.MAVLink_command_ack_message(176, 0, 0, 0, 245, 191))
                if self.double_ack:
                    self.send(M.MAVLink_command_ack_message(176, M.MAV_RESULT_DENIED, 0, 0, 245, 191))
                else:
                    self.mode = custom_mode(int(msg.param2), int(msg.param3))
                self.heartbeat()
            elif msg.get_type() == "COMMAND_LONG":
                self.send(M.MAVLink_command_ack_message(msg.command, 0, 0, 0, 245, 191))
        return True

    def send(self, msg):
        self.peer._deliver(msg.pack(self.mav))

    def heartbeat(self):
        self.send(M.MAVLink_heartbeat_message(2, 12, 1, self.mode, 3, 3))
        self.send(M.MAVLink_local_position_ned_message(1000, 0, 0, 0, 0, 0, 0))


async def _mode_change(double_ack: bool):
    link, _ = MemoryLink.pair()
    px4 = ScriptedPx4(double_ack)
    link.other, px4.peer = px4, link
    async with LinkVehicle(link, sample_time_s=DEFAULT_SAMPLE_TIME_S) as v:
        px4.heartbeat()
        await v._wait_until(lambda: v.state.sysid == 1, 2.0, "heartbeat")
        await v.action.set_mode(Mode.LAND, timeout_s=2.0)
        return v.state.mode_name


def test_mode_change_is_confirmed_from_the_heartbeat_not_the_first_ack():
    assert asyncio.run(_mode_change(double_ack=False)) == "LAND"
    with pytest.raises(CommandRefused, match="switch to LAND: MAV_RESULT_DENIED"):
        asyncio.run(_mode_change(double_ack=True))


async def _no_heartbeat():
    link, _ = MemoryLink.pair()
    async with LinkVehicle(link, sample_time_s=DEFAULT_SAMPLE_TIME_S) as v:
        await v.connect(timeout_s=0.3)


def test_no_heartbeat_names_the_address():
    with pytest.raises(NoHeartbeat, match="no autopilot heartbeat on memory link within 0.3 s"):
        asyncio.run(_no_heartbeat())


class RefusingPx4:
    """A peer that refuses some SET_MESSAGE_INTERVAL requests (as PX4 does for HEARTBEAT) and
    otherwise streams a heartbeat and positions."""

    def __init__(self, refuse: set[int]):
        self.mav, self.parser, self.refuse, self.peer = M.MAVLink(None, 1, 1), M.MAVLink(None, 1, 1), refuse, None
        self.requested = []

    def _deliver(self, data: bytes) -> bool:
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.requested.append(int(msg.param1))
                result = M.MAV_RESULT_FAILED if int(msg.param1) in self.refuse else M.MAV_RESULT_ACCEPTED
                self.send(M.MAVLink_command_ack_message(msg.command, result, 0, 0, 245, 191))
        return True

    def send(self, msg):
        self.peer._deliver(msg.pack(self.mav))

    async def stream(self):
        t = 0
        while True:
            self.send(M.MAVLink_heartbeat_message(2, 12, 1, custom_mode(4, 3), 3, 3))
            self.send(M.MAVLink_local_position_ned_message(t, 0, 0, 0, 0, 0, 0))
            self.send(M.MAVLink_debug_vect_message(b"PAYLOAD", t * 1000, 0.0, 0.0, 2.0))
            t += 15
            await asyncio.sleep(0.01)


async def _connect(refuse):
    link, _ = MemoryLink.pair()
    px4 = RefusingPx4(refuse)
    link.other, px4.peer = px4, link
    task = asyncio.create_task(px4.stream())
    try:
        async with LinkVehicle(link, sample_time_s=DEFAULT_SAMPLE_TIME_S) as v:
            await v.connect(timeout_s=2.0)
            return v.warnings, px4.requested
    finally:
        task.cancel()


def test_a_refused_stream_is_a_warning_unless_the_flights_need_it():
    warnings, requested = asyncio.run(_connect({M.MAVLINK_MSG_ID_ATTITUDE}))
    assert M.MAVLINK_MSG_ID_HEARTBEAT not in requested  # PX4 answers that one with FAILED
    assert len(warnings) == 1 and "stream ATTITUDE at 33.3333 Hz: MAV_RESULT_FAILED" in warnings[0]  # once per tick (a payload sensor)
    with pytest.raises(CommandRefused, match="stream LOCAL_POSITION_NED at 33.3333 Hz: MAV_RESULT_FAILED"):
        asyncio.run(_connect({M.MAVLINK_MSG_ID_LOCAL_POSITION_NED}))
    with pytest.raises(CommandRefused, match="stream DEBUG_VECT"):  # the payload sensor the plan needs
        asyncio.run(_connect({M.MAVLINK_MSG_ID_DEBUG_VECT}))


@given(st.floats(0.0, 1.0), st.sampled_from([1, 2]), st.floats(10.0, 500.0),
       st.lists(st.floats(-0.002, 0.002), min_size=9, max_size=9))
def test_the_tick_grid_lies_halfway_between_positions(frac, per_tick, t0, jitter):
    """Positions at 1/Ts or 2/Ts with any phase and PX4's few ms of jitter: every grid point
    k Ts + phase is at least half their interval (less the jitter) from each of them, so none
    falls on the wrong side of its tick's boundary."""
    from swingdamp.link.vehicle import grid_phase
    ts = 0.03
    interval = ts / per_tick
    t = [t0 + frac * interval + n * interval + j for n, j in enumerate(jitter)]
    phase = grid_phase(t, ts)
    assert 0.0 <= phase < ts
    for x in t:
        d = (x - phase) % ts
        assert min(d, ts - d) >= interval / 2 - 0.0045


def test_the_tick_grid_without_two_positions_starts_on_a_multiple_of_ts():
    from swingdamp.link.vehicle import grid_phase
    assert grid_phase([], 0.03) == grid_phase([12.345], 0.03) == 0.0


def test_what_the_link_queued_before_the_vehicle_listened_is_dropped_as_stale():
    """A link opened seconds before the vehicle starts (the CLI opens it while the worker starts)
    queues every message of those seconds; the vehicle drops them at its start (one batch of
    thousands stalled the loop) and hears the autopilot afresh. A close already queued stays."""
    async def go():
        link, _ = MemoryLink.pair()
        px4 = ScriptedPx4(False)
        link.other, px4.peer = px4, link
        for _ in range(500):  # stale: a heartbeat in AUTO.LOITER and a position, 500 times
            px4.heartbeat()
        assert link._queue.qsize() == 1000
        async with LinkVehicle(link, sample_time_s=DEFAULT_SAMPLE_TIME_S) as v:
            assert v.stale_dropped == 1000 and link._queue.empty()
            await asyncio.sleep(0.05)
            assert v.state.sysid != 1  # nothing of the stale batch reached the session
            px4.heartbeat()
            await v._wait_until(lambda: v.state.sysid == 1, 2.0, "heartbeat")
        closed, _ = MemoryLink.pair()
        closed.close()
        assert closed.discard_queued() == 0 and closed._queue.get_nowait() is None
    asyncio.run(go())
