"""Serial and TCP links (issue 25, item 4) and the plant's ground-station link (item 2):
connection strings, the link budget, the transports against scripted peers, the plant serving
TCP / a pty / a GCS, and the identification flight over TCP (with a dropped connection) and over
a pseudo-terminal at 921600 and 57600 baud."""

from __future__ import annotations

import asyncio
import errno
import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, strategies as st

from swingdamp.link import budget as lb
from swingdamp.link.transports import (ACCEPTED, ConnectionStringError, Endpoint, SerialLink, TcpLink, _serial_error, open_link,
                            parse_connection)
from swingdamp.link.session import StreamRequest, stream_requests
from swingdamp.sim.endpoint import SimEndpoint
from swingdamp.sim.params import Scenario
from swingdamp.sim.process import free_udp_port
from swingdamp.sim.plant import Plant
from swingdamp.sim.stream_endpoint import Framer, Px4RateLimit, Uart
from tests.link_plant import LinkPlant, TcpProxy, fly, short_plan
from tests.sim_process import M, NAN, MavClient

ROOT = Path(__file__).resolve().parent.parent
TS = 0.03


# ---------------------------------------------------------------------- connection strings

@pytest.mark.parametrize("text,expected", [
    ("udpin://0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
    ("udpin:0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
    ("udpout://127.0.0.1:14580", Endpoint("udpout", "127.0.0.1", 14580)),
    ("udp://:14540", Endpoint("udpin", "0.0.0.0", 14540)),
    ("tcpout://127.0.0.1:5760", Endpoint("tcpout", "127.0.0.1", 5760)),
    ("tcp://10.0.0.2:5760", Endpoint("tcpout", "10.0.0.2", 5760)),  # MAVSDK's older spelling
    ("tcp:10.0.0.2:5760", Endpoint("tcpout", "10.0.0.2", 5760)),  # pymavlink's
    ("tcpin://0.0.0.0:5760", Endpoint("tcpin", "0.0.0.0", 5760)),
    ("tcpin://:5760", Endpoint("tcpin", "0.0.0.0", 5760)),
    ("tcpin:127.0.0.1:5760", Endpoint("tcpin", "127.0.0.1", 5760)),
    ("serial:///dev/ttyUSB0:921600", Endpoint("serial", path="/dev/ttyUSB0", baud=921600)),
    ("serial:///dev/ttyUSB0", Endpoint("serial", path="/dev/ttyUSB0", baud=57600)),  # MAVSDK's default
    ("serial:/dev/ttyAMA0:115200", Endpoint("serial", path="/dev/ttyAMA0", baud=115200)),
    ("serial_flowcontrol:///dev/ttyS1:921600", Endpoint("serial", path="/dev/ttyS1", baud=921600,
                                                        flow_control=True)),
    ("serial:///dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0",
     Endpoint("serial", path="/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0", baud=57600)),
])
def test_every_connection_form(text, expected):
    ep = parse_connection(text)
    assert ep == expected
    assert parse_connection(str(ep)) == ep  # its own spelling reads back


@pytest.mark.parametrize("text,fragment", [
    ("ftp://1.2.3.4:5760", "unknown scheme 'ftp'"),
    ("udpin://0.0.0.0", "missing or bad port"),
    ("udpin://0.0.0.0:99999", "missing or bad port"),
    ("tcpin://0.0.0.0:99999", "missing or bad port"),
    ("tcpout://:5760", "tcpout needs a destination host"),
    ("tcpout://0.0.0.0:5760", "tcpout needs a destination host"),
    ("udpout://:14580", "udpout needs a destination host"),
    ("serial://", "serial needs a device path"),
    ("serial://:57600", "serial needs a device path"),
    ("serial:///dev/ttyUSB0:0", "bad baud rate '0'"),
    ("serial:///dev/ttyUSB0:9216OO", "bad baud rate '9216OO'"),
    ("14540", "cannot parse"),
])
def test_bad_connection_strings_say_what_is_accepted(text, fragment):
    with pytest.raises(ConnectionStringError) as exc:
        parse_connection(text)
    msg = str(exc.value)
    assert fragment in msg and ACCEPTED in msg and "\n" not in msg


PREFIXES = ["serial:", "serial://", "tcpin:", "tcpout://", "tcp:", "udpin://", "serial_flowcontrol://"]


@given(st.one_of(st.text(max_size=40), st.builds(lambda s, r: s + r, st.sampled_from(PREFIXES), st.text(max_size=30))))
def test_connection_parser_never_crashes(text):
    try:
        ep = parse_connection(text)
    except ConnectionStringError:
        return
    if ep.mode == "serial":
        assert ep.path and 0 < ep.baud <= 20_000_000
    else:
        assert ep.mode in ("udpin", "udpout", "tcpin", "tcpout") and 0 < ep.port < 65536


# ---------------------------------------------------------------------- the link budget

KNOWN_IDS = sorted(lb.PX4_ONBOARD_DEFAULT_HZ)
requests_st = st.lists(
    st.tuples(st.sampled_from(KNOWN_IDS), st.one_of(st.just(-1), st.just(0), st.integers(1000, 2_000_000)),
              st.booleans()),
    max_size=10, unique_by=lambda t: t[0]).map(lambda xs: [StreamRequest(*x) for x in xs])


def test_frame_arithmetic():
    assert lb.frame_bytes(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == 12 + 28
    assert lb.frame_bytes(M.MAVLINK_MSG_ID_HEARTBEAT, signed=True) == 12 + 9 + 13
    assert lb.stream_cost(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0) == pytest.approx(2000.0)
    assert lb.px4_data_rate(5760.0) == 2880.0 and lb.px4_data_rate(5760.0, 5000) == 5000.0
    # a real frame is never longer than the budget's frame (trailing zeros are cut on the wire)
    from pymavlink.dialects.v20 import development as mavlink
    mav = mavlink.MAVLink(None, 1, 1)
    full = M.MAVLink_local_position_ned_message(123456, 1.5, -2.5, -3.0, 0.1, 0.2, 0.3).pack(mav)
    zeros = M.MAVLink_local_position_ned_message(0, 0, 0, 0, 0, 0, 0).pack(mav)
    assert len(zeros) < len(full) <= lb.frame_bytes(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)


@given(requests_st, st.floats(50.0, 2e5), st.sampled_from([0.01, 0.02, 0.03, 0.05]), st.booleans())
def test_budget_arithmetic(reqs, line, ts, signed):
    b = lb.fit_streams(reqs, line, ts, signed=signed)
    assert len(b.requests) == len(reqs)
    budget = lb.SHARE * lb.px4_data_rate(line)
    assert b.budget_bytes_per_s == pytest.approx(budget)
    hz = [lb.requested_hz(r) for r in b.requests]
    asked = [lb.requested_hz(r) for r in reqs]
    cost = sum(lb.stream_cost(r.msg_id, h, signed) for r, h in zip(b.requests, hz)) + sum(
        lb.stream_cost(mid, h, signed) for mid, h in lb.PX4_ONBOARD_DEFAULT_HZ.items()
        if mid not in {r.msg_id for r in reqs})
    if not b.fits:
        assert b.requests == tuple(reqs) and b.explanation and "\n" not in b.explanation
        # even the essential streams at the control rate (and what must be kept) do not fit
        least = sum(lb.stream_cost(r.msg_id, a if r.interval_us <= 0 else min(a, 1 / ts) if r.essential else
                                   min(lb.KEEP_HZ.get(r.msg_id, 0.0), a, 1 / ts), signed)
                    for r, a in zip(reqs, asked)) + sum(
            lb.stream_cost(mid, h, signed) for mid, h in lb.PX4_ONBOARD_DEFAULT_HZ.items()
            if mid not in {r.msg_id for r in reqs})
        up = b.uplink_bytes_per_s > lb.SHARE * line
        assert up or (least > budget and b.cost_bytes_per_s == pytest.approx(least, rel=1e-6))
        assert not lb.fit_streams(reqs, line / 2, ts, signed=signed).fits  # a slower link is no better
        return
    assert b.cost_bytes_per_s == pytest.approx(cost, rel=1e-3, abs=0.5)  # intervals are rounded to 1 us
    assert b.cost_bytes_per_s <= budget * (1 + 1e-3) + 0.5
    for r, a, h, new in zip(reqs, asked, hz, b.requests):
        assert new.msg_id == r.msg_id and new.essential == r.essential
        assert h <= a * (1 + 1e-6)  # never more than asked
        if r.interval_us <= 0:
            assert new == r  # default and off are left alone
        elif r.essential:
            assert h >= min(a, 1 / ts) * (1 - 1e-4)  # lowered at most to the control rate
        elif h > 0:
            assert h >= min(a, 1 / ts, lb.KEEP_HZ.get(r.msg_id, math.inf)) * (1 - 1e-4)
        else:
            assert r.msg_id not in lb.KEEP_HZ  # only what the flights can do without goes off
    assert lb.fit_streams(b.requests, line, ts, signed=signed).requests == b.requests  # a fit fits
    assert lb.fit_streams(reqs, line * 4, ts, signed=signed).fits


def test_budget_unlimited_link_leaves_everything():
    reqs = stream_requests(TS, "PAYLOAD")
    b = lb.fit_streams(reqs, None, TS)
    assert b.fits and b.requests == tuple(reqs) and not b.changed


def test_budget_at_921600_fits_as_requested():
    reqs = stream_requests(TS, "PAYLOAD")
    b = lb.fit_streams(reqs, 921600 / 10, TS)
    assert b.fits and not b.changed and b.requests == tuple(reqs)
    assert b.cost_bytes_per_s < 0.35 * b.budget_bytes_per_s  # 11.1 kB/s of 36.9


def test_budget_at_57600():
    """At 57600 baud PX4 sends at most 2880 B/s (MAV_1_RATE 0: baud/20): with the payload sensor the
    essential LOCAL_POSITION_NED and DEBUG_VECT at 1/Ts alone need 2733 B/s: refused, saying so;
    without it the flight goes with LOCAL_POSITION_NED at 1/Ts and the optional streams off or slow."""
    refused = lb.fit_streams(stream_requests(TS, "PAYLOAD"), 5760.0, TS)
    assert not refused.fits
    text = refused.explanation
    assert "57600-baud link" in text and "2880 B/s" in text and "2304 B/s" in text
    assert "LOCAL_POSITION_NED 33.3 Hz 1333 B/s" in text and "DEBUG_VECT 33.3 Hz 1400 B/s" in text
    assert "--payload-angles none" in text

    b = lb.fit_streams(stream_requests(TS, None), 5760.0, TS)
    assert b.fits and b.changed and b.cost_bytes_per_s <= 2304
    rates = {r.msg_id: lb.requested_hz(r) for r in b.requests}
    assert rates[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(1 / TS)
    assert rates[M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE] >= 1.0  # in_air: never off
    assert rates[M.MAVLINK_MSG_ID_ATTITUDE] >= 1.0  # the yaw the stages hold
    for mid in (M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_HIGHRES_IMU,
                M.MAVLINK_MSG_ID_DEBUG_VECT, M.MAVLINK_MSG_ID_ATTITUDE_TARGET):
        assert rates[mid] == 0.0
    assert "POSITION_TARGET_LOCAL_NED 33.3 Hz -> off (no autopilot velocity/acceleration setpoint" in b.explanation
    assert "LOCAL_POSITION_NED" not in b.explanation.partition("flying with")[2]  # asked at 1/Ts: left as it is
    assert b.uplink_bytes_per_s < 0.8 * 5760  # the companion's own setpoints fit the other way
    # with PX4 told the whole line (MAV_1_RATE = 5760) the payload sensor fits too
    assert lb.fit_streams(stream_requests(TS, "PAYLOAD"), 5760.0, TS, autopilot_bytes_per_s=5760).fits


# ---------------------------------------------------------------------- the plant's UART model

@given(st.lists(st.tuples(st.integers(20, 280), st.integers(0, 5000)), max_size=60), st.sampled_from([57600, 921600]))
def test_uart_never_exceeds_the_line(frames, baud):
    uart = Uart(baud, buffer_bytes=3000)
    t, sent, offered, accepted = 0, 0, 0, []
    for size, dt in frames:
        t += dt
        sent += len(uart.transmit(t))
        f = bytes([0xFD]) + bytes(size - 1)
        offered += 1
        if uart.offer(f):
            accepted.append(size)
        assert uart.queued <= 3000
        assert sent <= baud / 10 * t * 1e-6 + 1e-6
    out = uart.transmit(t + 10_000_000)
    assert sent + len(out) == sum(accepted)  # all accepted frames go out, whole and in order


def test_rate_limit_is_px4s_rate_multiplier():
    plant = Plant(Scenario(seed=1))
    from swingdamp.sim.px4_protocol import Px4Protocol
    proto = Px4Protocol(plant)
    rl = Px4RateLimit(proto, 2880.0)  # 57600 baud, MAV_1_RATE 0
    # the onboard defaults need far more than 2880 B/s: every stream but HEARTBEAT scaled alike
    assert 0.05 <= rl.mult < 0.25
    frame = bytes([0xFD, 28, 0, 0, 0, 1, 1, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0, 0]) + bytes(30)
    hb = bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0]) + bytes(11)
    passed = sum(rl.passes(frame) for _ in range(1000))
    assert passed == pytest.approx(1000 * rl.mult, abs=1)
    assert all(rl.passes(hb) for _ in range(10))
    assert Px4RateLimit(proto, 1e7).mult == 1.0  # never above 1 (no flow control)


def test_framer_carries_a_cut_frame_over():
    from pymavlink.dialects.v20 import development as mavlink
    mav = mavlink.MAVLink(None, 1, 1)
    a = M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
    b = M.MAVLink_system_time_message(1, 2).pack(mav)
    fr = Framer()
    assert fr.feed(a + b[:5]) == a
    assert fr.feed(b[5:]) == b


# ---------------------------------------------------------------------- companion transports

def test_missing_busy_and_forbidden_serial_devices_say_so_in_one_line():
    async def go():
        with pytest.raises(ConnectionError) as exc:
            await open_link("serial:///dev/ttyUSB97:921600")
        assert str(exc.value) == "serial device /dev/ttyUSB97: no such device (is the flight controller plugged in?)"
        with pytest.raises(ConnectionError) as exc:
            await open_link("serial:///dev/null")
        assert str(exc.value) == "serial device /dev/null: not a serial port"
        master, slave = os.openpty()
        path = os.ttyname(slave)
        try:
            first = await open_link(f"serial://{path}:921600")
            assert isinstance(first, SerialLink) and first.bytes_per_s == 92160.0
            with pytest.raises(ConnectionError) as exc:  # opened exclusively
                await open_link(f"serial://{path}:921600")
            assert "in use by another program?" in str(exc.value)
            first.close()
        finally:
            os.close(master)
            os.close(slave)
    asyncio.run(go())
    denied = _serial_error("/dev/ttyAMA0", OSError(errno.EACCES, "Permission denied"))
    assert denied == ("serial device /dev/ttyAMA0: permission denied: add yourself to the dialout group "
                      "(sudo usermod -aG dialout $USER, then log in again)")
    assert "in use by another program?" in _serial_error("/dev/ttyS1", OSError(errno.EBUSY, "Device or resource busy"))


def test_a_held_udp_link_reads_at_the_hold_end_each_message_timed_at_its_arrival():
    """Datagrams that arrive while the reads are held wait in the socket and come in one batch at
    the hold's end, each with its kernel arrival time as rx_time (what tick latencies are
    measured from), not the read's; resume_reads ends a hold at once."""
    async def go():
        from swingdamp.link.transports import MavlinkCodec, UdpLink
        link = await UdpLink.open(f"udpin://127.0.0.1:{free_udp_port()}")
        if not link._timestamps:
            link.close()
            pytest.skip("this kernel does not time-stamp datagrams (SO_TIMESTAMPNS): links do not hold")
        port = link.sock.getsockname()[1]
        batches: list[tuple[float, list]] = []
        link.on_messages = lambda msgs: batches.append((time.perf_counter(), msgs))
        codec = MavlinkCodec(1, 1)
        loop = asyncio.get_running_loop()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            def send(k):  # (before, after) the datagram was sent: under load the two can be ms apart
                frame = codec.encode(M.MAVLink_heartbeat_message(2, 12, 0, k, 4, 3))
                t0 = time.perf_counter()
                tx.sendto(frame, ("127.0.0.1", port))
                return t0, time.perf_counter()
            # Linux turns arrival stamping on from a work queue (net_enable_timestamp, deferred when
            # no other socket has it on, as on a fresh machine): until that has run, a datagram is
            # stamped when read. Wait for held probes to show their wait.
            deadline = time.perf_counter() + 3.0
            while True:
                link.hold_reads(loop.time() + 0.03)
                send(99)
                await asyncio.sleep(0.05)
                if batches and batches[-1][1][-1].held_s > 0.01:
                    break
                assert time.perf_counter() < deadline, "the kernel never stamped a datagram at its arrival"
            batches.clear()
            link.held = 0
            link.hold_reads(loop.time() + 0.15)
            sent = []
            for k in range(3):
                sent.append(send(k))
                await asyncio.sleep(0.03)
            await asyncio.sleep(0.15)
            assert len(batches) == 1 and [m.custom_mode for m in batches[0][1]] == [0, 1, 2]
            read_at, msgs = batches[0]
            for m, (t0, t1) in zip(msgs, sent):  # the kernel's arrival time, between the two
                assert t0 - 0.001 < m.rx_time < t1 + 0.001
                assert m.held_s == pytest.approx(read_at - m.rx_time, abs=0.005)
            assert msgs[0].held_s > 0.1 and link.held == 1
            link.hold_reads(loop.time() + 10.0)
            send(3)
            await asyncio.sleep(0.05)
            assert len(batches) == 1
            link.resume_reads()
            assert len(batches) == 2 and batches[1][1][0].custom_mode == 3
            send(4)  # reading as before
            await asyncio.sleep(0.05)
            assert len(batches) == 3 and not hasattr(batches[2][1][0], "held_s")
        link.close()
    asyncio.run(go())


def test_tcp_that_cannot_connect_or_listen_says_so():
    async def go():
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]  # bound, not listening: refused
            with pytest.raises(ConnectionError) as exc:
                await open_link(f"tcpout://127.0.0.1:{port}")
            assert str(exc.value).startswith(f"cannot connect to tcpout://127.0.0.1:{port}: Connection refused")
            s.listen()
            with pytest.raises(ConnectionError) as exc:
                await open_link(f"tcpin://127.0.0.1:{port}")
            assert str(exc.value) == f"cannot listen on tcpin://127.0.0.1:{port}: Address already in use"
    asyncio.run(go())


def _heartbeat(sysid=1):
    from pymavlink.dialects.v20 import development as mavlink
    return M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mavlink.MAVLink(None, sysid, 1))


def test_tcpout_reconnects_and_counts_what_it_dropped():
    async def go():
        conns = []

        async def serve(r, w):
            conns.append(w)
            w.write(_heartbeat() * 3 + _heartbeat()[:7])  # a frame cut by the connection's end
            await w.drain()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        link = await TcpLink.open(f"tcpout://127.0.0.1:{port}")
        msgs = [await asyncio.wait_for(link.recv(), 2.0) for _ in range(3)]
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * 3
        server.close()
        await server.wait_closed()
        conns[-1].transport.abort()  # the server drops us and is gone for a while
        for _ in range(100):
            await asyncio.sleep(0.005)
            if not link.connected:
                break
        assert not link.connected
        link.send(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))  # while down: dropped, counted
        assert link.dropped_sends == 1
        await asyncio.sleep(0.3)  # attempts at once, after 0.1 s and 0.2 s: refused
        assert link.errors >= 2 and "refused" in link.last_error.lower() and not link.connected
        server = await asyncio.start_server(serve, "127.0.0.1", port, reuse_address=True)
        t0 = time.monotonic()
        while not link.connected and time.monotonic() - t0 < 3.0:
            await asyncio.sleep(0.01)
        assert link.connected and link.reconnects == 1 and len(conns) == 2
        assert time.monotonic() - t0 < 1.0  # the backoff is short (at most 1 s)
        m = await asyncio.wait_for(link.recv(), 2.0)
        assert m.get_type() == "HEARTBEAT" and link.codec.bad == 0  # the cut frame did not poison the new stream
        link.close()
        server.close()
    asyncio.run(go())


def test_tcpin_serves_one_client_a_new_one_replaces_it():
    async def go():
        link = await TcpLink.open(Endpoint("tcpin", "127.0.0.1", 0))  # an ephemeral port (not in a string)
        port = link.bound[1]
        r1, w1 = await asyncio.open_connection("127.0.0.1", port)
        w1.write(_heartbeat(1))
        assert (await asyncio.wait_for(link.recv(), 2.0)).get_srcSystem() == 1
        link.send(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        assert len(await asyncio.wait_for(r1.read(100), 2.0)) > 0
        r2, w2 = await asyncio.open_connection("127.0.0.1", port)
        w2.write(_heartbeat(2))
        assert (await asyncio.wait_for(link.recv(), 2.0)).get_srcSystem() == 2
        assert await asyncio.wait_for(r1.read(100), 2.0) == b""  # the old client was closed
        assert link.reconnects == 1
        w2.close()
        for _ in range(100):
            await asyncio.sleep(0.005)
            if not link.connected:
                break
        link.send(M.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        assert not link.connected and link.dropped_sends == 1  # waiting for the next client
        link.close()
    asyncio.run(go())


# ---------------------------------------------------------------------- the plant's links, in process

class PlantThread:
    """A SimEndpoint running in a thread of its own (its own event loop)."""

    def __init__(self, endpoint: SimEndpoint):
        self.endpoint = endpoint
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=lambda: self.loop.run_until_complete(endpoint.run()), daemon=True)
        self.thread.start()

    def stop(self):
        for _ in range(200):
            if self.endpoint._stop is not None:
                break
            time.sleep(0.01)
        self.loop.call_soon_threadsafe(self.endpoint.stop)
        self.thread.join(10)
        self.loop.close()
        self.endpoint.close()


def _plant():
    p = Plant(Scenario(seed=3))
    p.warm_up()
    return p


def test_plant_tcp_server_one_client_at_a_time():
    ep = SimEndpoint(_plant(), udp=False, tcp=("127.0.0.1", 0), speed=5.0)
    pt = PlantThread(ep)
    try:
        port = ep.channels["tcp"].bound[1]
        a = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        assert len(a.recv(4096)) > 0
        b = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        got = b.recv(4096)
        assert len(got) > 0
        a.settimeout(2.0)
        rest = b""
        while chunk := a.recv(65536):  # the old client gets what was in flight, then the end
            rest += chunk
        assert ep.channels["tcp"].stats.clients == 2
        a.close()
        b.close()
    finally:
        pt.stop()


class PtyReader:
    """The companion's end of the plant's pty, read raw (and parsed) by the test."""

    def __init__(self, path: str):
        from pymavlink.dialects.v20 import development as mavlink
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True

    def read(self, seconds: float, send: bytes = b"") -> tuple[list, bytes]:
        """(messages, raw bytes) read for ``seconds`` of wall time, after writing ``send``."""
        raw, msgs = b"", []
        if send:
            os.write(self.fd, send)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = os.read(self.fd, 65536)
            except BlockingIOError:
                time.sleep(0.002)
                continue
            raw += data
            msgs += self.mav.parse_buffer(data) or []
        return msgs, raw

    def close(self):
        os.close(self.fd)


def test_plant_serial_keeps_to_the_baud_rate_and_scales_streams_as_px4():
    """At 57600 baud PX4's onboard defaults need ~16 kB/s against its 2880 B/s data rate: every
    stream (but HEARTBEAT) is thinned by the same multiplier and the line never carries more than
    baud/10 per second of vehicle time; a burst larger than the 3000-byte TX buffer loses whole
    frames (counted)."""
    ep = SimEndpoint(_plant(), udp=False, serial="pty:57600", speed=5.0)
    ch = ep.channels["serial"]
    pty = PtyReader(ch.path)
    pt = PlantThread(ep)
    try:
        pty.read(0.3)  # what waited before the plant's loop ran
        msgs, raw = pty.read(1.5)
        times = [m.time_boot_ms / 1000 for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
        span = times[-1] - times[0]
        assert span > 4.0
        assert len(raw) / span <= 5760 * 1.05  # the line's bytes per vehicle second
        assert len(raw) / span > 0.5 * 2880  # and PX4's data rate is used
        lpn_hz = (len(times) - 1) / span
        assert lpn_hz == pytest.approx(30 * ch.rate_limit.mult, rel=0.25)  # 30 Hz default, scaled
        assert ch.stats.thinned > 0 and ch.stats.min_rate_mult < 0.3 and ch.stats.dropped == 0
        assert all(m.get_srcSystem() == 1 for m in msgs)
        # two PARAM_REQUEST_LISTs at once: 2 x 63 PARAM_VALUEs = 4662 bytes > the 3000-byte TX buffer
        req = M.MAVLink_param_request_list_message(1, 1).pack(pty.mav)
        msgs, _ = pty.read(1.5, send=req * 2)
        assert ch.stats.dropped > 0
        values = [m for m in msgs if m.get_type() == "PARAM_VALUE"]
        assert 63 <= len(values) < 2 * 63
    finally:
        pt.stop()
        pty.close()


def test_plant_serves_a_serial_device_path():
    """``--serial PATH``: a device (here the slave of a pty this test holds the master of, as one
    end of a socat pair would be), opened exclusively."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)
    try:
        ep = SimEndpoint(_plant(), udp=False, serial=f"{path}:921600", speed=5.0)
        with pytest.raises(ConnectionError) as exc:
            SimEndpoint(_plant(), udp=False, serial=(path, 921600))
        assert str(exc.value) == f"serial device {path}: in use by another program?"
        pt = PlantThread(ep)
        try:
            from pymavlink.dialects.v20 import development as mavlink
            mav = mavlink.MAVLink(None, 255, 190)
            os.set_blocking(master, False)
            end, types = time.monotonic() + 5.0, set()
            while time.monotonic() < end and "HEARTBEAT" not in types:
                try:
                    types |= {m.get_type() for m in mav.parse_buffer(os.read(master, 65536)) or []}
                except BlockingIOError:
                    time.sleep(0.01)
            assert "HEARTBEAT" in types and "LOCAL_POSITION_NED" in types
        finally:
            pt.stop()
    finally:
        os.close(master)


def test_ground_station_link_commands_the_same_vehicle():
    """Like PX4 SITL's GCS link (UDP 18570 -> 14550): a second MAVLink client there arms, is
    refused what the companion's link would be refused, and switches the vehicle to Hold while
    the companion streams OFFBOARD setpoints; the companion's link shows the new mode."""
    comp, gcs = MavClient(), MavClient()
    # the GCS link streams ~300 messages per vehicle second (PX4 SITL's rates): a client that only
    # reads while it waits for an answer must not lose the answer behind a full socket buffer
    gcs.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    gcs_command = gcs.command

    def command(*a, **kw):
        gcs.sock.setblocking(False)
        try:
            while True:
                gcs.sock.recv(4096)
        except BlockingIOError:
            pass
        finally:
            gcs.sock.settimeout(0.05)
        return gcs_command(*a, **kw)
    gcs.command = command
    plant = Plant(Scenario(seed=3, has_rc=True))  # Position needs manual control on PX4: a pilot's RC is there
    plant.warm_up()
    ep = SimEndpoint(plant, bind=("127.0.0.1", 0), target=("127.0.0.1", comp.port), speed=10.0,
                     gcs=(("127.0.0.1", 0), ("127.0.0.1", gcs.port)))
    pt = PlantThread(ep)
    try:
        assert ep.gcs is not None and "ground station udp 127.0.0.1:" in ep.banner()
        comp.wait(lambda m: m.get_type() == "HEARTBEAT", 10.0, "the companion link's heartbeat")
        gcs.wait(lambda m: m.get_type() == "HEARTBEAT", 10.0, "the GCS link's heartbeat")
        comp.wait_vehicle_time(2.2 - comp.time_s if comp.time_s < 2.2 else 0.0)
        assert gcs.set_mode(3, 0) == M.MAV_RESULT_ACCEPTED  # POSCTL from the GCS
        comp.wait_mode(3, 0, timeout=5.0)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        comp.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 5.0, "armed")
        assert comp.command(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
        comp.wait_mode(4, 3, timeout=30.0)
        comp.wait_vehicle_time(2.0)
        z = comp.latest["LOCAL_POSITION_NED"].z
        hold = lambda: comp.setpoint(2531, pos=(NAN, NAN, z), vel=(0.5, 0.0, NAN))  # noqa: E731
        comp.wait_vehicle_time(1.2, hold)
        assert comp.set_mode(6, 0) == M.MAV_RESULT_ACCEPTED
        comp.wait_vehicle_time(1.0, hold)
        assert comp.custom_mode() == (6, 0)
        # the GCS takes over: DO_SET_MODE AUTO.LOITER (main 4, sub 3, CUSTOM_MODE_ENABLED)
        assert command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3) == M.MAV_RESULT_ACCEPTED
        ack = gcs.latest["COMMAND_ACK"]
        assert ack.get_srcSystem() == 1 and ack.get_srcComponent() == 1
        seen = []
        # custom_mode() reads the 1 Hz HEARTBEAT: 2 s of vehicle time hold at least one after the change
        comp.wait_vehicle_time(2.0, lambda: (hold(), seen.append(comp.custom_mode())))
        assert comp.custom_mode() == (4, 3)  # the companion's link shows Hold; its setpoints are ignored
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED  # in air
        assert gcs.command(12345) == M.MAV_RESULT_UNSUPPORTED
    finally:
        pt.stop()
        comp.close()
        gcs.close()


# ---------------------------------------------------------------------- python -m swingdamp.sim

def _sim(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "swingdamp.sim", *args], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT / "src")}, timeout=timeout)


def test_sim_cli_links_and_their_errors():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("0.0.0.0", 0))
        port = busy.getsockname()[1]
        r = _sim("--bind", "127.0.0.1:0", "--gcs-port", str(port), "--duration", "0.1")
        assert r.returncode == 1 and "Traceback" not in r.stderr
        assert r.stderr.strip() == (f"python -m swingdamp.sim: cannot listen on the ground-station port udp 0.0.0.0:{port}: "
                                    f"Address already in use")
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        try:
            held.bind(("0.0.0.0", 18570))  # PX4 SITL's GCS port, unless someone has it already
        except OSError:
            pass
        r = _sim("--bind", "127.0.0.1:0", "--speed", "20", "--duration", "0.2")
        assert r.returncode == 0 and "ground-station port 18570 is in use" in r.stderr
        assert "listening on udp 127.0.0.1:" in r.stdout and "ground station" not in r.stdout.splitlines()[0]
    finally:
        held.close()
    r = _sim("--no-udp", "--no-gcs", "--serial", "/dev/ttyUSB97:921600", "--duration", "0.1")
    assert r.returncode == 1 and r.stderr.strip() == "python -m swingdamp.sim: serial device /dev/ttyUSB97: no such device"
    r = _sim("--no-udp", "--no-gcs")
    assert r.returncode == 2 and "--no-udp: give --tcp or --serial" in r.stderr
    r = _sim("--no-udp", "--no-gcs", "--tcp", "127.0.0.1:0", "--serial", "pty:57600", "--speed", "20",
             "--duration", "0.2")
    assert r.returncode == 0, r.stderr
    head = r.stdout.splitlines()[0]
    assert head.startswith("swingdamp sim: serving tcp server on 127.0.0.1:") and "serial /dev/pts/" in head
    assert "at 57600 baud (PX4 data rate 2880 B/s, line 5760 B/s)" in head
    assert "serial:" in r.stdout.splitlines()[-1] and "thinned" in r.stdout.splitlines()[-1]


# ---------------------------------------------------------------------- identification flights

STEPS = 3


def _check_flight(f, tag):
    assert f.status == "ok", f"{tag}: {f.status}"
    assert f.rows > 600, tag
    log = f.log
    assert set(log["mode"]) == {"OFFBOARD"}
    assert max(abs(v) for v in log["v_n"]) > 1.0  # the steps were flown


def test_identification_over_tcp_survives_a_dropped_connection(tmp_path):
    async def go(plant):
        proxy = await TcpProxy(plant.tcp_port).start()

        async def drop(vehicle, link):
            st_ = vehicle.session.state
            while st_.mode_name != "OFFBOARD":
                await asyncio.sleep(0.05)
            await asyncio.sleep(1.5)
            proxy.drop()  # both sides closed, as a link going down; the companion reconnects
        try:
            return await fly(f"tcpout://127.0.0.1:{proxy.listen_port}", short_plan(STEPS), tmp_path, drop)
        finally:
            proxy.close()

    with LinkPlant("--no-udp", "--tcp", "127.0.0.1:0", speed=5.0) as plant:
        f = asyncio.run(go(plant))
        rc, out = plant.stop()
    _check_flight(f, "tcp")
    assert f.link.reconnects == 1 and f.link.connections == 2
    assert "tcp: " in out and "2 client(s)" in out
    assert f.missed_pct < 5.0  # the drop costs a few ticks at most


def test_identification_over_a_pty_at_921600_baud(tmp_path):
    # at 2x: at 5x the streams (about 66 kB/s) pass the half of 921600 baud that PX4 sends at most,
    # and the serial pacing's queue missed 1.8-3.0 % of the ticks in 3 of 8 runs (at 2x: 3 of 3 passed)
    with LinkPlant("--no-udp", "--serial", "pty:921600", speed=2.0) as plant:
        f = asyncio.run(fly(f"serial://{plant.serial_path}:921600", short_plan(STEPS), tmp_path))
        rc, out = plant.stop()
    _check_flight(f, "921600")
    assert f.link.bytes_per_s == 92160.0
    assert f.missed_pct < 1.0
    last = [ln for ln in out.splitlines() if "stopped at vehicle time" in ln][0]
    assert "serial: " in last and " 0 dropped" in last


def test_identification_over_a_pty_at_57600_baud_flies_what_fits_or_refuses(tmp_path):
    # at 2x, as the 921600-baud flight: at 5x a wall-clock hiccup of either process costs five
    # times the vehicle time on the serial pacing's queue (make test, 2026-12-18: 6.3 % of the
    # ticks missed against the 5 % bound, with the lockstep tier busy on the other core)
    with LinkPlant("--no-udp", "--serial", "pty:57600", speed=2.0) as plant:
        conn = f"serial://{plant.serial_path}:57600"

        async def go(plan, out):
            return await fly(conn, plan, out)  # the vehicle fits its stream requests to the link's budget

        refused = asyncio.run(go(short_plan(STEPS), tmp_path / "refused"))
        assert refused.status.startswith("failed: 57600-baud link") and "DEBUG_VECT 33.3 Hz" in refused.status
        assert refused.rows == 0  # refused before takeoff
        f = asyncio.run(go(short_plan(STEPS, payload_angles="none"), tmp_path / "flown"))
        rc, out = plant.stop()
    _check_flight(f, "57600")
    assert f.missed_pct < 5.0  # positions at exactly 1/Ts: a frame late on the UART is a filled tick
    # what the budget dropped: POSITION_TARGET_LOCAL_NED, so the log's acceleration setpoint never
    # moves: never heard (what the link queued before the vehicle started is dropped as stale), or
    # held at what came before the streams were set; over UDP its spread is > 0.2 m/s^2
    a = f.log["a_n_sp"][np.isfinite(f.log["a_n_sp"])]
    assert a.size == 0 or np.ptp(a) == 0.0
