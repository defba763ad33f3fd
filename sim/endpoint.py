"""The plant's MAVLink endpoint over UDP, paced against the wall clock.

Like PX4 SITL's offboard link: binds UDP 14580, sends to 127.0.0.1:14540 until someone talks to
it, then replies to the latest sender. Vehicle time runs ``speed`` times faster than wall time;
telemetry carries vehicle time. Datagrams are drained every 2 ms plant tick (so a setpoint waits
at most one tick) and also by the event loop while the plant waits for the wall clock.

The protocol logic is :class:`sim.px4_protocol.Px4Protocol`; this module only moves bytes and
keeps time.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from dataclasses import dataclass, field

from sim.plant import Plant
from sim.px4_protocol import Px4Protocol

log = logging.getLogger("sim.endpoint")

DEFAULT_BIND = ("0.0.0.0", 14580)
DEFAULT_TARGET = ("127.0.0.1", 14540)
MAX_DATAGRAM = 2048


@dataclass
class PaceStats:
    """How well the plant kept up with the requested speed."""

    max_lag_s: float = 0.0  # largest vehicle-time lag behind the schedule
    lag_events: int = 0  # times the lag exceeded LAG_LIMIT_S
    datagrams_in: int = 0
    datagrams_out: int = 0
    send_errors: int = 0
    peers: list = field(default_factory=list)


LAG_LIMIT_S = 0.1


def parse_hostport(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{what}: expected HOST:PORT, got {text!r}")
    return host or "0.0.0.0", int(port)


class SimEndpoint:
    """Serve one plant over UDP until :meth:`stop` or ``duration_s`` of vehicle time."""

    def __init__(self, plant: Plant, bind: tuple[str, int] = DEFAULT_BIND,
                 target: tuple[str, int] = DEFAULT_TARGET, speed: float = 1.0, signing_key: bytes | None = None):
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.plant = plant
        self.protocol = Px4Protocol(plant, signing_key=signing_key)
        self.speed = float(speed)
        self.target = target
        self.stats = PaceStats()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._sock.bind(bind)
        self._sock.setblocking(False)
        self.bound = self._sock.getsockname()
        self._stop: asyncio.Event | None = None

    def banner(self) -> str:
        s = self.plant.scenario
        p = s.payload
        return (f"swingdamp sim: listening on udp {self.bound[0]}:{self.bound[1]}, sending to "
                f"{self.target[0]}:{self.target[1]} (replies go to whoever talks to it); speed {self.speed:g}x; "
                f"scenario {s.name!r}: payload {p.kind.name.lower()} {p.mass_kg} kg on {p.cable_length_m} m"
                + ("; MAVLink 2 signing required" if self.protocol.signing_key is not None else ""))

    def stop(self) -> None:
        if self._stop is not None:
            self._stop.set()

    def _send(self, frames: list[bytes], addr) -> None:
        for f in frames:
            try:
                self._sock.sendto(f, addr)
                self.stats.datagrams_out += 1
            except OSError as exc:
                self.stats.send_errors += 1
                if self.stats.send_errors <= 3:
                    log.warning("send to %s failed: %s", addr, exc)

    def _drain(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ICMP port unreachable reported on the socket
                log.debug("recv error: %s", exc)
                continue
            self.stats.datagrams_in += 1
            # any whole MAVLink frame makes its sender the peer, as PX4's receiver does (frames the
            # plant skips unread count too)
            before = self.protocol.stats["received"] + self.protocol.stats["skipped"]
            replies = self.protocol.receive_datagram(data)
            if self.protocol.stats["received"] + self.protocol.stats["skipped"] > before and addr != self.target:
                self.target = addr  # PX4 replies to whoever talks to it
                self.stats.peers.append(addr)
                log.info("peer is now %s:%d", *addr)
            self._send(replies, addr)

    async def run(self, duration_s: float | None = None) -> PaceStats:
        loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        loop.add_reader(self._sock.fileno(), self._drain)
        plant, proto = self.plant, self.protocol
        end_s = None if duration_s is None else plant.time_s + duration_s
        wall0, veh0 = time.monotonic(), plant.time_s
        last_yield = wall0
        try:
            self._send(proto.poll(), self.target)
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
                self._drain()
                if proto.pending():
                    self._send(proto.poll(), self.target)
                if now - last_yield > 0.005:
                    await asyncio.sleep(0)
                    last_yield = time.monotonic()
        finally:
            loop.remove_reader(self._sock.fileno())
        return self.stats

    def close(self) -> None:
        self._sock.close()
