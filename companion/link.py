"""Asyncio MAVLink 2 transports on pymavlink's codec: UDP (udpin, udpout) and an in-memory pair.

Only bytes move here; what the messages mean is :mod:`companion.session`'s business.

Connection strings (DESIGN.md section 3), MAVSDK or pymavlink style:

=================================  ===========================================================
``udpin://0.0.0.0:14540``          listen on 0.0.0.0:14540, reply to whoever sends (PX4 SITL)
``udpin:0.0.0.0:14540``            same, pymavlink style
``udpout://127.0.0.1:14580``       send to 127.0.0.1:14580 from an ephemeral port
``udp://:14540``                   MAVSDK's older spelling of udpin
``serial:///dev/ttyUSB0:921600``   not supported in this build (see :func:`parse_connection`)
=================================  ===========================================================
"""

from __future__ import annotations

import asyncio
import re
import time
from dataclasses import dataclass

import mavsign
from mavsign.wire import JUNK, FramePacker, decode_frame, split, verify_skipped

from pymavlink.dialects.v20 import development as mavlink

COMPANION_SYSID = 245
COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

ACCEPTED = ("udpin://HOST:PORT, udpout://HOST:PORT, udp://HOST:PORT (= udpin), or the pymavlink "
            "forms udpin:HOST:PORT and udpout:HOST:PORT")


class ConnectionStringError(ValueError):
    """A connection string we cannot use; the message says what is accepted."""


@dataclass(frozen=True)
class Endpoint:
    mode: str  # "udpin" or "udpout"
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}://{self.host}:{self.port}"


_RE = re.compile(r"^(?P<scheme>[a-z]+):(?://)?(?P<rest>.*)$")


def parse_connection(text: str) -> Endpoint:
    """Parse a MAVSDK- or pymavlink-style connection string."""
    m = _RE.match(text.strip())
    if not m:
        raise ConnectionStringError(f"cannot parse connection {text!r}; accepted: {ACCEPTED}")
    scheme, rest = m.group("scheme"), m.group("rest")
    if scheme == "serial":
        raise ConnectionStringError(
            f"serial links ({text!r}) are not supported by this build of swingdamp: connect the "
            f"flight controller's telemetry port through mavlink-router or MAVProxy and use {ACCEPTED}")
    if scheme not in ("udpin", "udpout", "udp"):
        raise ConnectionStringError(f"unknown scheme {scheme!r} in {text!r}; accepted: {ACCEPTED}")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConnectionStringError(f"missing or bad port in {text!r}; accepted: {ACCEPTED}")
    mode = "udpin" if scheme in ("udpin", "udp") else "udpout"
    if mode == "udpout" and host in ("", "0.0.0.0"):
        raise ConnectionStringError(f"udpout needs a destination host in {text!r}; accepted: {ACCEPTED}")
    return Endpoint(mode, host or "0.0.0.0", int(port))


class LinkClosed(ConnectionError):
    pass


# What companion.session reads (VehicleState.apply, Px4Session.on_message): the companion's
# codec decodes only these (MavlinkCodec.decode_only); PX4's other streams are skipped unread.
SESSION_MSG_IDS = frozenset(c.id for c in (
    mavlink.MAVLink_heartbeat_message, mavlink.MAVLink_local_position_ned_message,
    mavlink.MAVLink_current_mode_message, mavlink.MAVLink_extended_sys_state_message,
    mavlink.MAVLink_attitude_message, mavlink.MAVLink_attitude_target_message,
    mavlink.MAVLink_position_target_local_ned_message, mavlink.MAVLink_debug_vect_message,
    mavlink.MAVLink_highres_imu_message, mavlink.MAVLink_statustext_message, mavlink.MAVLink_param_value_message,
    mavlink.MAVLink_sys_status_message, mavlink.MAVLink_home_position_message,
    mavlink.MAVLink_command_ack_message, mavlink.MAVLink_timesync_message))


class MavlinkCodec:
    """pymavlink encoder and robust parser for one side (sysid, compid) of a link; with a
    signing key it signs what it sends and drops frames whose signature is missing or wrong
    (unless ``accept_unsigned`` is on, for the moment of provisioning a key).

    Frames are split by their headers (:func:`mavsign.wire.split`, as pymavlink's robust parser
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
        """``msg.pack(self.mav)``, byte for byte (:class:`mavsign.wire.FramePacker`)."""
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

    def __init__(self, sysid: int = COMPANION_SYSID, compid: int = COMPANION_COMPID):
        self._codec = MavlinkCodec(sysid, compid)
        self._queue: asyncio.Queue = asyncio.Queue()
        self._closed = False
        self.received = 0
        self.sent = 0
        # when set, each datagram's messages go to it as they are decoded instead of the queue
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
        rx = time.perf_counter()
        msgs = self._codec.decode(data)
        for m in msgs:
            m.rx_time = rx  # arrival (perf_counter s), for latency measurements
        self.received += len(msgs)
        if self.on_messages is not None:
            if msgs:
                self.on_messages(msgs)
        else:
            for m in msgs:
                self._queue.put_nowait(m)
        return bool(msgs)

    def send(self, msg) -> None:
        if self._closed:
            raise LinkClosed(f"{self.description} is closed")
        self._send_bytes(self._codec.encode(msg))
        self.sent += 1

    def _send_bytes(self, data: bytes) -> None:
        raise NotImplementedError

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


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: "UdpLink"):
        self.link = link

    def datagram_received(self, data: bytes, addr) -> None:
        if self.link._deliver(data) and self.link.mode == "udpin":
            self.link.peer = addr

    def error_received(self, exc) -> None:  # e.g. ICMP port unreachable: the peer went away
        self.link.errors += 1


class UdpLink(Link):
    """MAVLink over UDP. udpin listens and replies to the last sender; udpout sends to a host."""

    def __init__(self, endpoint: Endpoint, **ids):
        super().__init__(**ids)
        self.endpoint = endpoint
        self.mode = endpoint.mode
        self.peer = None if endpoint.mode == "udpin" else (endpoint.host, endpoint.port)
        self.transport = None
        self.errors = 0
        self.description = f"{endpoint}"

    @classmethod
    async def open(cls, connection: str | Endpoint, **ids) -> "UdpLink":
        ep = parse_connection(connection) if isinstance(connection, str) else connection
        link = cls(ep, **ids)
        loop = asyncio.get_running_loop()
        try:
            if ep.mode == "udpin":
                link.transport, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(link),
                                                                        local_addr=(ep.host, ep.port))
            else:
                link.transport, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(link),
                                                                        local_addr=("0.0.0.0", 0))
        except OSError as exc:
            raise ConnectionError(f"cannot open {ep}: {exc.strerror}") from None
        return link

    def _send_bytes(self, data: bytes) -> None:
        if self.peer is None:
            return  # udpin before anyone has talked to us: nowhere to send yet
        self.transport.sendto(data, self.peer)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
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


async def open_link(connection: str, **ids) -> Link:
    """Open a link from a connection string."""
    return await UdpLink.open(connection, **ids)
