"""Asyncio MAVLink 2 transports on pymavlink's codec: UDP (udpin, udpout), TCP (tcpout, tcpin),
serial ports (pyserial-asyncio-fast) and an in-memory pair.

Only bytes move here; what the messages mean is :mod:`swingdamp.link.session`'s business.

Connection strings (DESIGN.md section 3), MAVSDK or pymavlink style:

=====================================  =======================================================
``udpin://0.0.0.0:14540``              listen on 0.0.0.0:14540, reply to whoever sends (PX4 SITL)
``udpin:0.0.0.0:14540``                same, pymavlink style
``udpout://127.0.0.1:14580``           send to 127.0.0.1:14580 from an ephemeral port
``udp://:14540``                       MAVSDK's older spelling of udpin
``tcpout://127.0.0.1:5760``            connect to a TCP server (mavlink-router, ``swingdamp sim
                                       --tcp``); reconnects when the connection drops
``tcp://HOST:PORT``, ``tcp:HOST:PORT``  MAVSDK's older and pymavlink's spelling of tcpout
``tcpin://0.0.0.0:5760``               listen for one TCP client at a time (a new one replaces it)
``serial:///dev/ttyUSB0:921600``       a serial port at a baud rate (default 57600, as MAVSDK);
                                       ``serial:/dev/ttyAMA0:921600`` too
``serial_flowcontrol:///dev/ttyS1``    the same with RTS/CTS hardware flow control
=====================================  =======================================================

Every link says what it carries at most, :attr:`Link.bytes_per_s` (None: not limited; a serial
port baud/10), so the session can fit the stream rates it asks for (:mod:`swingdamp.link.budget`).
"""

from __future__ import annotations

import asyncio
import errno
import math
import os
import re
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass

from swingdamp import _mavsign as mavsign
from swingdamp._mavsign.wire import JUNK, FramePacker, decode_frame, split, verify_skipped

from pymavlink.dialects.v20 import development as mavlink

COMPANION_SYSID = 245
COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

DEFAULT_BAUD = 57600  # MAVSDK's default for serial:// without a baud rate
MAX_BAUD = 20_000_000

ACCEPTED = ("udpin://HOST:PORT, udpout://HOST:PORT, udp://HOST:PORT (= udpin), tcpout://HOST:PORT (connect), "
            "tcpin://HOST:PORT (listen), serial:///dev/DEVICE[:BAUD] (default 57600 baud), or the pymavlink forms "
            "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT (= tcpout), tcpin:HOST:PORT")


class ConnectionStringError(ValueError):
    """A connection string we cannot use; the message says what is accepted."""


@dataclass(frozen=True)
class Endpoint:
    mode: str  # "udpin", "udpout", "tcpin", "tcpout" or "serial"
    host: str = ""  # network modes
    port: int = 0
    path: str = ""  # serial: the device
    baud: int = 0
    flow_control: bool = False  # serial: RTS/CTS

    def __str__(self) -> str:
        if self.mode == "serial":
            return f"{'serial_flowcontrol' if self.flow_control else 'serial'}://{self.path}:{self.baud}"
        return f"{self.mode}://{self.host}:{self.port}"


_RE = re.compile(r"^(?P<scheme>[a-z_]+):(?://)?(?P<rest>.*)$", re.DOTALL)
_SCHEMES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcpin": "tcpin", "tcpout": "tcpout",
            "tcp": "tcpout", "serial": "serial", "serial_flowcontrol": "serial"}


def parse_connection(text: str) -> Endpoint:
    """Parse a MAVSDK- or pymavlink-style connection string (see the module's table)."""
    m = _RE.match(text.strip())
    if not m:
        raise ConnectionStringError(f"cannot parse connection {text!r}; accepted: {ACCEPTED}")
    scheme, rest = m.group("scheme"), m.group("rest")
    mode = _SCHEMES.get(scheme)
    if mode is None:
        raise ConnectionStringError(f"unknown scheme {scheme!r} in {text!r}; accepted: {ACCEPTED}")
    if mode == "serial":
        return _parse_serial(text, rest, scheme == "serial_flowcontrol")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isascii() or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConnectionStringError(f"missing or bad port in {text!r}; accepted: {ACCEPTED}")
    if not host.isascii() or any(c.isspace() or c in "/?#@" for c in host):
        raise ConnectionStringError(f"bad host {host!r} in {text!r}; accepted: {ACCEPTED}")
    if mode in ("udpout", "tcpout") and host in ("", "0.0.0.0"):
        raise ConnectionStringError(f"{mode} needs a destination host in {text!r}; accepted: {ACCEPTED}")
    return Endpoint(mode, host or "0.0.0.0", int(port))


def endpoint_of(connection: str | Endpoint, modes: tuple[str, ...], kind: str) -> Endpoint:
    """``connection`` parsed (or as given), checked to be one of ``modes`` (a ``kind`` link)."""
    ep = parse_connection(connection) if isinstance(connection, str) else connection
    if ep.mode not in modes:
        raise ConnectionStringError(f"{ep} is not a {kind} connection")
    return ep


def _parse_serial(text: str, rest: str, flow: bool) -> Endpoint:
    path, baud = rest, DEFAULT_BAUD
    head, sep, tail = rest.rpartition(":")
    # a baud rate, or a mistyped one (a device path's own colons, as in /dev/serial/by-path names,
    # are followed by other text)
    if sep and re.fullmatch(r"[0-9][0-9A-Za-z]*", tail):
        if not tail.isdigit() or not 0 < int(tail) <= MAX_BAUD:
            raise ConnectionStringError(f"bad baud rate {tail!r} in {text!r}; accepted: {ACCEPTED}")
        path, baud = head, int(tail)
    if not path or not path.isprintable() or path != path.strip():
        raise ConnectionStringError(f"serial needs a device path, e.g. serial:///dev/ttyUSB0:921600, in {text!r}; "
                                    f"accepted: {ACCEPTED}")
    return Endpoint("serial", path=path, baud=baud, flow_control=flow)


class LinkClosed(ConnectionError):
    pass


# What swingdamp.link.session reads (VehicleState.apply, Px4Session.on_message): the companion's
# codec decodes only these (MavlinkCodec.decode_only); PX4's other streams are skipped unread.
SESSION_MSG_IDS = frozenset(c.id for c in (
    mavlink.MAVLink_heartbeat_message, mavlink.MAVLink_local_position_ned_message,
    mavlink.MAVLink_current_mode_message, mavlink.MAVLink_extended_sys_state_message,
    mavlink.MAVLink_attitude_message, mavlink.MAVLink_attitude_target_message,
    mavlink.MAVLink_position_target_local_ned_message, mavlink.MAVLink_debug_vect_message,
    mavlink.MAVLink_highres_imu_message, mavlink.MAVLink_statustext_message, mavlink.MAVLink_param_value_message,
    mavlink.MAVLink_sys_status_message, mavlink.MAVLink_home_position_message,
    mavlink.MAVLink_command_ack_message, mavlink.MAVLink_timesync_message,
    mavlink.MAVLink_global_position_int_message))  # a payload's own position (payload_angles = "position:SYSID")


# What the companion sends (swingdamp.link.session, swingdamp.link.dialect): their packers are made when a
# codec is (FramePacker.warm), before the link opens, not at the first frame of each in flight.
COMPANION_SENDS = (mavlink.MAVLink_heartbeat_message, mavlink.MAVLink_timesync_message,
                   mavlink.MAVLink_command_long_message, mavlink.MAVLink_param_request_read_message,
                   mavlink.MAVLink_param_request_list_message, mavlink.MAVLink_param_set_message,
                   mavlink.MAVLink_set_position_target_local_ned_message, mavlink.MAVLink_setup_signing_message)


class MavlinkCodec:
    """pymavlink encoder and robust parser for one side (sysid, compid) of a link; with a
    signing key it signs what it sends and drops frames whose signature is missing or wrong
    (unless ``accept_unsigned`` is on, for the moment of provisioning a key).

    Frames are split by their headers (:func:`swingdamp._mavsign.wire.split`, as pymavlink's robust parser
    frames them, carrying an incomplete frame over to the next ``decode``) and decoded by
    pymavlink. With :meth:`decode_only`, frames of other ids are counted in ``skipped`` and
    dropped from their header (no CRC, no fields, never in ``bad``) and never handed on; a
    skipped signed frame only has its signature checked (a SHA-256, with a key set), so that
    replay protection and ``signed_received`` stay what they would be without skipping.
    """

    def __init__(self, sysid: int, compid: int, wanted=None):
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.parser = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.parser.robust_parsing = True
        mavsign.harden(self.parser)
        self._packer = FramePacker(self.mav)
        self._packer.warm(COMPANION_SENDS)
        self._rest = b""  # an incomplete frame at the end of the last datagram
        self.wanted: frozenset | None = None
        self.bad = 0
        self.skipped = 0  # frames of ids not in ``wanted``, dropped unread
        self.signed_received = 0  # frames with a valid signature
        self.decode_only(wanted)

    def decode_only(self, ids) -> None:
        """Decode only frames whose message id is in ``ids`` (None: all of them)."""
        self.wanted = None if ids is None else frozenset(ids)

    def sign(self, key: bytes, link_id: int = 0) -> None:
        for m in (self.mav, self.parser):
            m.signing.secret_key = key
            m.signing.link_id = link_id
            m.signing.timestamp = mavsign.timestamp_now()
        self.mav.signing.sign_outgoing = True

    def accept_unsigned(self, allow: bool) -> None:
        self.parser.signing.allow_unsigned_callback = (lambda mav, msg_id: True) if allow else None

    def encode(self, msg) -> bytes:
        """``msg.pack(self.mav)``, byte for byte (:class:`swingdamp._mavsign.wire.FramePacker`)."""
        return self._packer.pack_message(msg)

    def decode(self, data: bytes) -> list:
        if self._rest:
            data, self._rest = self._rest + data, b""
        frames, end = split(data)
        if end < len(data):
            self._rest = data[end:]
        wanted, parser, good = self.wanted, self.parser, []
        for mid, i, j in frames:
            if mid == JUNK:
                self.bad += 1
            elif wanted is not None and mid not in wanted:
                self.skipped += 1
                if data[i + 2] & 1 and verify_skipped(parser, mid, data[i:j]):
                    self.signed_received += 1
            else:
                try:
                    m = decode_frame(parser, bytearray(data[i:j]))
                except Exception:  # pymavlink can raise on malformed input even when robust
                    self.bad += 1
                    continue
                if m._type == "BAD_DATA":
                    self.bad += 1
                    continue
                if m._signed:
                    self.signed_received += 1
                good.append(m)
        return good


class Link:
    """Base of the transports: ``send(msg)``, ``await recv()``, ``close()``.

    Received messages are queued in arrival order; ``recv`` raises :class:`LinkClosed` once the
    link is closed and drained.
    """

    description = "link"
    bytes_per_s: float | None = None  # what the link carries at most each way (None: not limited)

    def __init__(self, sysid: int = COMPANION_SYSID, compid: int = COMPANION_COMPID):
        self._codec = MavlinkCodec(sysid, compid)
        self._queue: asyncio.Queue = asyncio.Queue()
        self._closed = False
        self.received = 0
        self.sent = 0
        # when set, each batch of messages (what one read brought) goes to it instead of the queue
        # (one callback, no task switch per datagram); recv() then only reports the close
        self.on_messages = None

    @property
    def mav(self):
        """The pymavlink codec object (for building messages with our ids)."""
        return self._codec.mav

    @property
    def codec(self) -> MavlinkCodec:
        return self._codec

    def _deliver(self, data: bytes) -> bool:
        """Decode ``data`` (one datagram or a chunk of a byte stream) and hand its messages on."""
        msgs = self._codec.decode(data)
        if msgs:
            self._hand_on(msgs, time.perf_counter())
        return bool(msgs)

    def _hand_on(self, msgs: list, rx: float | None) -> None:
        if rx is not None:  # None: each message has its own rx_time already
            for m in msgs:
                m.rx_time = rx  # when read (perf_counter s), for latency measurements
        self.received += len(msgs)
        if self.on_messages is not None:
            self.on_messages(msgs)
        else:
            for m in msgs:
                self._queue.put_nowait(m)

    def hold_reads(self, until: float) -> None:
        """Leave what arrives unread until loop time ``until`` (s), then read it in one batch with
        each message's ``rx_time`` its arrival (the kernel's time stamp). A link that cannot time
        its arrivals (a byte stream) reads on as before."""

    def resume_reads(self) -> None:
        """End a :meth:`hold_reads` now."""

    def send(self, msg) -> None:
        if self._closed:
            raise LinkClosed(f"{self.description} is closed")
        self._send_bytes(self._codec.encode(msg))
        self.sent += 1

    def _send_bytes(self, data: bytes) -> None:
        raise NotImplementedError

    def discard_queued(self) -> int:
        """Drop what was queued while nobody read the link (e.g. the seconds between its opening
        and the vehicle's start): stale telemetry, to be heard again. Returns how many; a close
        already queued stays."""
        n, closed = 0, False
        while True:
            try:
                msg = self._queue.get_nowait()
            except asyncio.QueueEmpty:
                break
            if msg is None:
                closed = True
            else:
                n += 1
        if closed:
            self._queue.put_nowait(None)
        return n

    async def recv(self):
        if self._closed and self._queue.empty():
            raise LinkClosed(f"{self.description} is closed")
        msg = await self._queue.get()
        if msg is None:
            raise LinkClosed(f"{self.description} is closed")
        return msg

    def recv_nowait(self):
        """The next queued message or None."""
        try:
            msg = self._queue.get_nowait()
        except asyncio.QueueEmpty:
            return None
        return msg

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._queue.put_nowait(None)


MAX_DATAGRAM = 65535
MAX_DATAGRAMS_PER_WAKE = 64  # then the loop runs its other callbacks before reading on
# Linux's SO_TIMESTAMPNS (asm-generic/socket.h; Python's socket module does not name it): every
# datagram carries its arrival (CLOCK_REALTIME, a struct timespec of two C longs) as SCM_TIMESTAMPNS
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@ll")


def _loop_epoll(loop):
    """The epoll object under an asyncio selector loop (through a wrapper such as the loop
    monitor's, which hands on what it does not define), or None (another loop or platform). A
    hold masks the socket's events there and unmasks them after (two epoll_ctl calls, 2.4 us
    here) instead of asyncio's remove_reader/add_reader (a handle, a KeyError and the selector's
    bookkeeping: 20 us here, about 60 us inside a flight on a small computer). The key stays
    registered, so closing the link removes it as usual."""
    ep = getattr(getattr(loop, "_selector", None), "_selector", None)
    return ep if hasattr(select, "epoll") and isinstance(ep, select.epoll) else None


class UdpLink(Link):
    """MAVLink over UDP. udpin listens and replies to the last sender; udpout sends to a host.

    The socket is read by the event loop's reader callback, which drains every datagram waiting
    (up to MAX_DATAGRAMS_PER_WAKE) and hands their messages on in one batch: PX4 sends one
    datagram per message, and on a slow computer several wait by the time the loop wakes, so one
    wake-up (and one pass of the session's timers) serves them all.

    :meth:`hold_reads` (Linux, where the kernel time-stamps each datagram) takes the socket off
    the loop until a given time: the vehicle holds between control ticks, when nothing read would
    change what it does before the next tick's position, so that one wake-up reads the messages a
    tick's worth of streams sends (about ten at 33 Hz), each timed at its arrival, not at its read.
    """

    def __init__(self, endpoint: Endpoint, **ids):
        super().__init__(**ids)
        self.endpoint = endpoint
        self.mode = endpoint.mode
        self.peer = None if endpoint.mode == "udpin" else (endpoint.host, endpoint.port)
        self.sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.errors = 0  # receive errors (e.g. ICMP port unreachable: the peer went away) and failed sends
        self.datagrams = 0
        self.wakeups = 0  # reader callbacks that read at least one datagram
        self.held = 0  # holds (hold_reads) that ended with datagrams waiting
        self.description = f"{endpoint}"
        self._timestamps = False  # the kernel time-stamps arrivals (SO_TIMESTAMPNS): holds are possible
        self._hold: asyncio.TimerHandle | None = None
        self._epoll = None  # the loop's epoll, when it has one: a hold masks the socket in it (_loop_epoll)

    @classmethod
    async def open(cls, connection: str | Endpoint, **ids) -> "UdpLink":
        ep = endpoint_of(connection, ("udpin", "udpout"), "UDP")
        link = cls(ep, **ids)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind((ep.host, ep.port) if ep.mode == "udpin" else ("0.0.0.0", 0))
        except OSError as exc:
            sock.close()
            raise ConnectionError(f"cannot open {ep}: {exc.strerror}") from None
        sock.setblocking(False)
        if sys.platform.startswith("linux"):
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                link._timestamps = True
            except OSError:
                pass
        link.sock, link._loop = sock, asyncio.get_running_loop()
        link._loop.add_reader(sock.fileno(), link._read_ready)
        link._epoll = _loop_epoll(link._loop)
        return link

    def hold_reads(self, until: float) -> None:
        if not self._timestamps or self.sock is None or self._closed:
            return
        if self._hold is not None:
            self._hold.cancel()
        elif self._epoll is not None:
            self._epoll.modify(self.sock.fileno(), 0)  # registered still, but not reported
        else:
            self._loop.remove_reader(self.sock.fileno())
        self._hold = self._loop.call_at(until, self._end_hold)

    def resume_reads(self) -> None:
        if self._hold is not None:
            self._hold.cancel()
            self._end_hold()

    def _end_hold(self) -> None:
        self._hold = None
        if self.sock is None:
            return
        if self._epoll is not None:
            self._epoll.modify(self.sock.fileno(), select.EPOLLIN)
        else:
            self._loop.add_reader(self.sock.fileno(), self._read_ready)
        self._read_held()

    def _read_ready(self) -> None:
        self._read(held=False)

    def _read_held(self) -> None:
        self._read(held=True)

    def _read(self, held: bool) -> None:
        """Every datagram waiting (up to MAX_DATAGRAMS_PER_WAKE), handed on in one batch. After a
        hold (``held``) each message is timed at its datagram's arrival (perf_counter s, from the
        kernel's CLOCK_REALTIME stamp) and marked with ``held_s``, how long it waited; otherwise
        the batch is timed at its read."""
        sock, msgs, n = self.sock, [], 0
        codec, space = self._codec, socket.CMSG_SPACE(_TIMESPEC.size)
        now, wall = time.perf_counter(), time.time()
        while n < MAX_DATAGRAMS_PER_WAKE:
            try:
                if held:
                    data, anc, _flags, addr = sock.recvmsg(MAX_DATAGRAM, space)
                else:
                    data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                self.errors += 1
                continue
            n += 1
            got = codec.decode(data)
            if not got:
                continue
            if self.mode == "udpin":
                self.peer = addr
            if held:
                wait = 0.0
                for level, kind, cdata in anc:
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(cdata) >= _TIMESPEC.size:
                        sec, nsec = _TIMESPEC.unpack_from(cdata)
                        wait = min(max(wall - (sec + nsec * 1e-9), 0.0), 1.0)  # a clock step cannot make it more
                for m in got:
                    m.rx_time, m.held_s = now - wait, wait
            msgs += got
        if n:
            self.datagrams += n
            self.wakeups += 1
            self.held += held
        if msgs:
            self._hand_on(msgs, None if held else time.perf_counter())

    def _send_bytes(self, data: bytes) -> None:
        if self.peer is None:
            return  # udpin before anyone has talked to us: nowhere to send yet
        try:
            self.sock.sendto(data, self.peer)
        except (BlockingIOError, InterruptedError):
            self.errors += 1  # the socket's buffer is full: UDP drops it, as the network would
        except OSError:
            self.errors += 1

    def close(self) -> None:
        if self._hold is not None:
            self._hold.cancel()
            self._hold = None
        if self.sock is not None:
            if self._loop is not None and not self._loop.is_closed():
                self._loop.remove_reader(self.sock.fileno())
            self.sock.close()
            self.sock = None
        super().close()


class MemoryLink(Link):
    """One end of an in-memory pair; bytes still go through the MAVLink codec."""

    def __init__(self, **ids):
        super().__init__(**ids)
        self.other: MemoryLink | None = None
        self.description = "memory link"

    @classmethod
    def pair(cls, a_ids: dict | None = None, b_ids: dict | None = None) -> tuple["MemoryLink", "MemoryLink"]:
        a = cls(**(a_ids or {}))
        b = cls(**(b_ids or {"sysid": 1, "compid": 1}))
        a.other, b.other = b, a
        return a, b

    def _send_bytes(self, data: bytes) -> None:
        """Hand the encoded bytes to the peer: another MemoryLink or any object with
        ``_deliver(bytes)`` (an in-process autopilot)."""
        if self.other is not None and not getattr(self.other, "_closed", False):
            self.other._deliver(data)


def _why(exc: BaseException) -> str:
    """An OSError's reason in words ("Connection refused"), not asyncio's "Connect call failed"."""
    code = getattr(exc, "errno", None)
    return os.strerror(code) if isinstance(code, int) and code > 0 else str(exc)


RECONNECT_DELAYS_S = (0.0, 0.1, 0.2, 0.4, 0.8, 1.0)  # then 1 s, until the link is closed
STABLE_S = 2.0  # a connection up this long starts the next reconnection from the first delay
MAX_WRITE_BUFFER = 64 * 1024  # bytes waiting in the transport beyond which sends are dropped


class _StreamProtocol(asyncio.Protocol):
    """Hands one connection's bytes to its :class:`StreamLink`."""

    def __init__(self, link: "StreamLink"):
        self.link = link
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport
        self.link._attach(self)

    def data_received(self, data: bytes) -> None:
        self.link.bytes_in += len(data)
        self.link._deliver(data)

    def eof_received(self):
        return False  # close our side too: connection_lost follows

    def connection_lost(self, exc) -> None:
        self.link._detach(self, exc)


class StreamLink(Link):
    """MAVLink over a byte stream (TCP, a serial port): chunks go to the codec, which carries an
    incomplete frame over to the next one. While there is no connection (it dropped, and the
    link is reconnecting or waiting for a client) sends are dropped and counted in
    ``dropped_sends``, as are sends while ``MAX_WRITE_BUFFER`` bytes wait for a peer that does
    not read; ``reconnects`` counts the connections after the first."""

    def __init__(self, endpoint: Endpoint, **ids):
        super().__init__(**ids)
        self.endpoint = endpoint
        self.mode = endpoint.mode
        self.description = f"{endpoint}"
        self._conn: _StreamProtocol | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None  # the reconnection, while one runs
        self.connections = 0
        self.dropped_sends = 0
        self.bytes_in = 0
        self.bytes_out = 0
        self.errors = 0  # failed connection attempts and transport errors
        self.last_error = ""
        self._backoff = 0  # where the next reconnection starts in RECONNECT_DELAYS_S
        self._connected_at = -math.inf

    @property
    def connected(self) -> bool:
        return self._conn is not None

    @property
    def reconnects(self) -> int:
        return max(self.connections - 1, 0)

    def _attach(self, conn: _StreamProtocol) -> None:
        if self._closed:
            conn.transport.close()
            return
        old, self._conn = self._conn, conn
        self.connections += 1
        self._connected_at = time.monotonic()
        self._codec._rest = b""  # a frame cut by the old connection's end is gone
        if old is not None and old.transport is not None:
            old.transport.close()  # a new client replaces the old one

    def _detach(self, conn: _StreamProtocol, exc) -> None:
        if exc is not None:
            self.errors += 1
            self.last_error = _why(exc)
        if self._conn is conn:
            self._conn = None
            if time.monotonic() - self._connected_at > STABLE_S:
                self._backoff = 0  # it had been up a while: try again at once
            if not self._closed:
                self._lost()

    def _lost(self) -> None:
        """The connection dropped (and the link is still open)."""

    def _send_bytes(self, data: bytes) -> None:
        conn = self._conn
        t = conn.transport if conn is not None else None
        if t is None or t.is_closing() or t.get_write_buffer_size() > MAX_WRITE_BUFFER:
            self.dropped_sends += 1
            return
        t.write(data)
        self.bytes_out += len(data)

    def _reconnect(self, connect) -> None:
        """Call ``await connect()`` with backoff (RECONNECT_DELAYS_S) until it succeeds or the
        link is closed."""
        if self._task is not None and not self._task.done():
            return

        async def run():
            while True:
                k = self._backoff
                await asyncio.sleep(RECONNECT_DELAYS_S[min(k, len(RECONNECT_DELAYS_S) - 1)])
                self._backoff = k + 1  # a connection that drops again soon waits longer next time
                if self._closed or self._conn is not None:
                    return
                try:
                    await connect()
                    return
                except (OSError, ConnectionError) as exc:
                    self.errors += 1
                    self.last_error = _why(exc)

        self._task = self._loop.create_task(run())

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None
        conn, self._conn = self._conn, None
        if conn is not None and conn.transport is not None:
            conn.transport.close()
        super().close()


class TcpLink(StreamLink):
    """MAVLink over TCP. ``tcpout`` connects (the first time it must succeed, then it reconnects
    for as long as the link is open); ``tcpin`` listens and serves one client at a time, a new
    client replacing the old, and waits for the next one when its client leaves."""

    def __init__(self, endpoint: Endpoint, **ids):
        super().__init__(endpoint, **ids)
        self._server: asyncio.AbstractServer | None = None
        self.bound: tuple | None = None  # tcpin: the address listened on

    @classmethod
    async def open(cls, connection: str | Endpoint, **ids) -> "TcpLink":
        ep = endpoint_of(connection, ("tcpin", "tcpout"), "TCP")
        link = cls(ep, **ids)
        link._loop = asyncio.get_running_loop()
        try:
            if ep.mode == "tcpout":
                await link._connect()
            else:
                link._server = await link._loop.create_server(lambda: _StreamProtocol(link), ep.host, ep.port,
                                                              reuse_address=True)
                link.bound = link._server.sockets[0].getsockname()[:2]
        except OSError as exc:
            link.close()
            hint = " (is the autopilot, mavlink-router or `swingdamp sim --tcp` listening there?)" \
                if ep.mode == "tcpout" else ""
            why = _why(exc)
            raise ConnectionError(f"cannot {'connect to' if ep.mode == 'tcpout' else 'listen on'} {ep}: "
                                  f"{why}{hint}") from None
        return link

    async def _connect(self) -> None:
        await self._loop.create_connection(lambda: _StreamProtocol(self), self.endpoint.host, self.endpoint.port)

    def _lost(self) -> None:
        if self.mode == "tcpout":
            self._reconnect(self._connect)
        # tcpin: the server goes on listening for the next client

    def close(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None
        super().close()


def _serial_error(path: str, exc: BaseException) -> str:
    """One line for a serial port that cannot be opened."""
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text:
        return f"serial device {path}: no such device (is the flight controller plugged in?)"
    if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in text or "busy" in text:
        return f"serial device {path}: in use by another program? (device or resource busy)"
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return (f"serial device {path}: permission denied: add yourself to the dialout group "
                f"(sudo usermod -aG dialout $USER, then log in again)")
    if code == errno.ENOTTY or "Inappropriate ioctl" in text:
        return f"serial device {path}: not a serial port"
    return f"serial device {path}: {getattr(exc, 'strerror', None) or text}"


class SerialLink(StreamLink):
    """MAVLink over a serial port (pyserial-asyncio-fast), opened exclusively at the endpoint's
    baud rate (8N1: ``bytes_per_s`` = baud/10). A device that goes away (a USB adapter
    unplugged) is reopened with backoff for as long as the link is open."""

    def __init__(self, endpoint: Endpoint, **ids):
        super().__init__(endpoint, **ids)
        self.bytes_per_s = endpoint.baud / 10.0
        self._transport = None  # the latest serial transport opened

    @classmethod
    async def open(cls, connection: str | Endpoint, **ids) -> "SerialLink":
        ep = endpoint_of(connection, ("serial",), "serial")
        link = cls(ep, **ids)
        link._loop = asyncio.get_running_loop()
        try:
            await link._connect()
        except (OSError, ValueError) as exc:  # serial.SerialException is an OSError
            link.close()
            raise ConnectionError(_serial_error(ep.path, exc)) from None
        return link

    async def _connect(self) -> None:
        import serial_asyncio_fast

        ep = self.endpoint
        transport, _ = await serial_asyncio_fast.create_serial_connection(
            self._loop, lambda: _StreamProtocol(self), ep.path, baudrate=ep.baud, rtscts=ep.flow_control,
            exclusive=True)
        self._transport = transport  # connection_made comes later, from the loop
        try:  # what the port held from before it was opened is not for us (a pty keeps it)
            transport.serial.reset_input_buffer()
        except (OSError, AttributeError):
            pass

    def _lost(self) -> None:
        self._reconnect(self._connect)

    def close(self) -> None:
        """Release the port at once (pyserial-asyncio closes it later, in a task of the loop: a
        port reopened right after, or by the next ``asyncio.run``, would still be locked)."""
        t, self._transport = self._transport, None
        ser = getattr(t, "serial", None)
        if t is not None and ser is not None:
            t.abort()
            ser.close()  # pyserial's close is idempotent: the transport's own later close is a no-op
        super().close()


async def open_link(connection: str | Endpoint, **ids) -> Link:
    """Open a link from a connection string (ConnectionStringError for a bad one, ConnectionError
    with one line for one that cannot be opened)."""
    ep = parse_connection(connection) if isinstance(connection, str) else connection
    if ep.mode in ("tcpin", "tcpout"):
        return await TcpLink.open(ep, **ids)
    if ep.mode == "serial":
        return await SerialLink.open(ep, **ids)
    return await UdpLink.open(ep, **ids)
