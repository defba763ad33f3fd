"""The plant's MAVLink endpoints, paced against the wall clock.

Like PX4 SITL's offboard link: binds UDP 14580, sends to 127.0.0.1:14540 until someone talks to
it, then replies to the latest sender. Vehicle time runs ``speed`` times faster than wall time;
telemetry carries vehicle time. Input is drained every 2 ms plant tick (so a setpoint waits at
most one tick) and also by the event loop while the plant waits for the wall clock.

Besides (or instead of) that UDP link the plant can serve a TCP server and a serial port
(:mod:`swingdamp.sim.stream_endpoint`), and, like PX4 SITL, a ground-station link: UDP 18570, sending to
127.0.0.1:14550 (ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink, "GCS link": ``mavlink start -x
-u 18570 -r 4000000`` in Normal mode, and 50 Hz position/attitude streams), where a GCS's
DO_SET_MODE, ARM_DISARM and other COMMAND_LONGs work as on the companion's link. Every link has
its own :class:`swingdamp.sim.px4_protocol.Px4Protocol` on the one plant, as every PX4 MAVLink instance
has its own streams and answers its own commands; the autopilot behind them is one.

The protocol logic is :class:`swingdamp.sim.px4_protocol.Px4Protocol`; this module only moves bytes and
keeps time.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import development as mavlink

from swingdamp.sim.plant import Plant
from swingdamp.sim.px4_protocol import Px4Protocol
from swingdamp.sim.stream_endpoint import Channel, ChannelStats, SerialChannel, TcpServerChannel

log = logging.getLogger("swingdamp.sim.endpoint")

M = mavlink
DEFAULT_BIND = ("0.0.0.0", 14580)
DEFAULT_TARGET = ("127.0.0.1", 14540)
DEFAULT_GCS_BIND = ("0.0.0.0", 18570)
DEFAULT_GCS_TARGET = ("127.0.0.1", 14550)
MAX_DATAGRAM = 2048

# The GCS link's streams (Hz; -1 off): PX4's Normal mode (mavlink_main.cpp,
# configure_streams_to_default, MAVLINK_MODE_NORMAL) with px4-rc.mavlink's `mavlink stream -r 50`
# for the GCS port, for the streams the plant has.
GCS_RATES_HZ = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 50.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 50.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_DEBUG_VECT: 1.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: -1,
    M.MAVLINK_MSG_ID_TIMESYNC: -1,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: -1,
}


@dataclass
class PaceStats:
    """How well the plant kept up with the requested speed, and each link's counters
    (``links``: by name, "udp", "tcp", "serial", "gcs")."""

    max_lag_s: float = 0.0  # largest vehicle-time lag behind the schedule
    lag_events: int = 0  # times the lag exceeded LAG_LIMIT_S
    links: dict = field(default_factory=dict)
    peers: list = field(default_factory=list)  # the UDP offboard link's peers, in order

    def _udp(self) -> ChannelStats:
        return self.links.get("udp") or ChannelStats()

    @property
    def datagrams_in(self) -> int:
        return self._udp().chunks_in

    @property
    def datagrams_out(self) -> int:
        return self._udp().frames_out

    @property
    def send_errors(self) -> int:
        return sum(s.send_errors for s in self.links.values())


LAG_LIMIT_S = 0.1


def parse_hostport(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{what}: expected HOST:PORT, got {text!r}")
    return host or "0.0.0.0", int(port)


class UdpChannel(Channel):
    """A UDP link as PX4's: sends to ``target`` until a peer talks to it, then to the latest
    sender (any whole MAVLink frame makes its sender the peer, as PX4's receiver does)."""

    kind = "udp"

    def __init__(self, protocol: Px4Protocol, bind: tuple[str, int], target: tuple[str, int],
                 peers: list | None = None):
        super().__init__(protocol)
        self.target = target
        self.peers = peers if peers is not None else []
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._sock.bind(bind)
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        self.bound = self._sock.getsockname()

    def describe(self) -> str:
        return f"udp {self.bound[0]}:{self.bound[1]}, sending to {self.target[0]}:{self.target[1]}"

    def attach(self, loop) -> None:
        super().attach(loop)
        loop.add_reader(self._sock.fileno(), self.drain)

    def detach(self) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self._sock.fileno())
        super().detach()

    def send(self, frames: list[bytes], addr=None) -> None:
        addr = addr or self.target
        st = self.stats
        for f in frames:
            try:
                self._sock.sendto(f, addr)
                st.frames_out += 1
                st.bytes_out += len(f)
            except OSError as exc:
                st.send_errors += 1
                if st.send_errors <= 3:
                    log.warning("send to %s failed: %s", addr, exc)

    def drain(self) -> None:
        proto, st = self.protocol, self.stats
        while True:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ICMP port unreachable reported on the socket
                log.debug("recv error: %s", exc)
                continue
            st.chunks_in += 1
            st.bytes_in += len(data)
            before = proto.stats["received"] + proto.stats["skipped"]
            replies = proto.receive_datagram(data)
            if proto.stats["received"] + proto.stats["skipped"] > before and addr != self.target:
                self.target = addr  # PX4 replies to whoever talks to it
                self.peers.append(addr)
                log.info("%s peer is now %s:%d", self.kind, *addr)
            self.send(replies, addr)

    def close(self) -> None:
        self._sock.close()


class GcsChannel(UdpChannel):
    """PX4 SITL's ground-station link: UDP, PX4's GCS stream rates (GCS_RATES_HZ); its input is
    read by the event loop (a GCS's commands wait at most one yield of the plant's loop)."""

    kind = "gcs"
    drain_every_step = False

    def __init__(self, protocol: Px4Protocol, bind: tuple[str, int], target: tuple[str, int],
                 signing_key: bytes | None = None):
        super().__init__(protocol, bind, target)
        configure_streams(protocol, GCS_RATES_HZ, signing_key)

    def describe(self) -> str:
        return f"ground station udp {self.bound[0]}:{self.bound[1]}, sending to {self.target[0]}:{self.target[1]}"


def configure_streams(protocol: Px4Protocol, rates_hz: dict[int, float], signing_key: bytes | None = None) -> None:
    """Set a protocol's stream rates as `mavlink stream -r` does in PX4's startup script: here
    through its own SET_MESSAGE_INTERVAL (signed with the protocol's key, if it has one; the
    ACKs are dropped; -1 Hz turns a stream off)."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    if signing_key is not None:
        from swingdamp import _mavsign as mavsign

        mav.signing.secret_key = signing_key
        mav.signing.link_id = 0
        mav.signing.timestamp = mavsign.timestamp_now()
        mav.signing.sign_outgoing = True
    for mid, hz in rates_hz.items():
        interval = -1 if hz <= 0 else int(round(1e6 / hz))
        msg = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, interval, 0, 0, 0, 0, 0)
        protocol.receive_datagram(msg.pack(mav))


class SimEndpoint:
    """Serve one plant until :meth:`stop` or ``duration_s`` of vehicle time.

    Parameters
    ----------
    bind, target : the UDP offboard link (``udp=False``: none).
    tcp : (host, port) of a TCP server for the companion (``tcpout://``), or None.
    serial : ``PATH[:BAUD]`` or ``pty[:BAUD]`` (:func:`swingdamp.sim.stream_endpoint.parse_serial`), or a
        (path, baud) pair, or None; ``serial_data_rate`` overrides PX4's MAV_<n>_RATE default
        (baud/20 B/s).
    gcs : (bind, target) of the ground-station link, e.g. (DEFAULT_GCS_BIND, DEFAULT_GCS_TARGET);
        None (the default here, so parallel tests need no fixed port): no GCS link.
    """

    def __init__(self, plant: Plant, bind: tuple[str, int] = DEFAULT_BIND,
                 target: tuple[str, int] = DEFAULT_TARGET, speed: float = 1.0, signing_key: bytes | None = None,
                 *, udp: bool = True, tcp: tuple[str, int] | None = None, serial=None,
                 serial_data_rate: float | None = None, gcs: tuple[tuple[str, int], tuple[str, int]] | None = None):
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        from swingdamp.sim.stream_endpoint import parse_serial

        self.plant = plant
        self.speed = float(speed)
        self.stats = PaceStats()
        self.channels: dict[str, Channel] = {}
        self._stop: asyncio.Event | None = None
        self.signing_key = signing_key
        try:
            if udp:
                self._add("udp", UdpChannel(self._protocol(), bind, target, peers=self.stats.peers))
            if tcp is not None:
                self._add("tcp", TcpServerChannel(self._protocol(), tcp))
            if serial is not None:
                path, baud = parse_serial(serial) if isinstance(serial, str) else serial
                self._add("serial", SerialChannel(self._protocol(), path, baud, data_rate=serial_data_rate))
            if gcs is not None:
                self._add("gcs", GcsChannel(self._protocol(), *gcs, signing_key=signing_key))
        except BaseException:
            self.close()
            raise
        if not any(k != "gcs" for k in self.channels):
            self.close()
            raise ValueError("no link to serve: give UDP, TCP or a serial port")
        first = next(ch for k, ch in self.channels.items() if k != "gcs")
        self.protocol = first.protocol  # the companion's link (the first one)

    def _protocol(self) -> Px4Protocol:
        """PX4's protocol, or ArduPilot's for a plant built as ArduPilot (swingdamp.sim.protocols)."""
        from swingdamp.sim.protocols import protocol_for
        return protocol_for(self.plant, signing_key=self.signing_key)

    def _add(self, name: str, ch: Channel) -> None:
        self.channels[name] = ch
        self.stats.links[name] = ch.stats

    # the UDP offboard link, as before
    @property
    def bound(self):
        ch = self.channels.get("udp")
        return ch.bound if ch is not None else None

    @property
    def target(self):
        ch = self.channels.get("udp")
        return ch.target if ch is not None else None

    @property
    def gcs(self) -> GcsChannel | None:
        return self.channels.get("gcs")

    def banner(self) -> str:
        s = self.plant.scenario
        p = s.payload
        links = []
        for name, ch in self.channels.items():
            if name == "udp":
                links.append(f"listening on udp {ch.bound[0]}:{ch.bound[1]}, sending to {ch.target[0]}:"
                             f"{ch.target[1]} (replies go to whoever talks to it)")
            else:
                links.append(ch.describe())
        head = "; ".join(links) if "udp" in self.channels else "serving " + "; ".join(links)
        return (f"swingdamp sim: {head}; speed {self.speed:g}x; "
                f"scenario {s.name!r}: payload {p.kind.name.lower()} {p.mass_kg} kg on {p.cable_length_m} m"
                + ("; MAVLink 2 signing required" if self.signing_key is not None else ""))

    def stop(self) -> None:
        if self._stop is not None:
            self._stop.set()

    async def run(self, duration_s: float | None = None) -> PaceStats:
        loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        channels = list(self.channels.values())
        stepped = [ch for ch in channels if ch.drain_every_step]
        for ch in channels:
            ch.attach(loop)
        plant = self.plant
        end_s = None if duration_s is None else plant.time_s + duration_s
        wall0, veh0 = time.monotonic(), plant.time_s
        last_yield = wall0
        try:
            for ch in channels:
                ch.send(ch.protocol.poll())
                ch.tick()
            while not self._stop.is_set():
                if end_s is not None and plant.time_s >= end_s:
                    break
                now = time.monotonic()
                schedule = veh0 + self.speed * (now - wall0)
                lag = schedule - plant.time_s
                if lag > self.stats.max_lag_s:
                    self.stats.max_lag_s = lag
                if lag > LAG_LIMIT_S:
                    self.stats.lag_events += 1
                    if self.stats.lag_events == 1:
                        log.warning("plant is %.2f s of vehicle time behind the %gx schedule", lag, self.speed)
                    # do not try to catch up a backlog in one burst; slip the schedule
                    wall0 += (lag - LAG_LIMIT_S) / self.speed
                if lag <= 0:
                    await asyncio.sleep(-lag / self.speed)
                    last_yield = time.monotonic()
                    continue
                plant.step()
                for ch in stepped:
                    ch.drain()
                for ch in channels:
                    proto = ch.protocol
                    if proto.pending():
                        ch.send(proto.poll())
                    ch.tick()
                if now - last_yield > 0.005:
                    await asyncio.sleep(0)
                    last_yield = time.monotonic()
        finally:
            for ch in channels:
                ch.detach()
        return self.stats

    def close(self) -> None:
        for ch in self.channels.values():
            ch.close()
