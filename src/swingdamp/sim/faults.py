"""A faulty link between an autopilot and its companion: latency, jitter, i.i.d. and bursty loss,
duplication, reordering, corrupted bytes and blackouts, seeded.

* :class:`LinkFaults` says what the link does (plain data; times in the caller's clock, which
  is vehicle time both in lockstep and for the proxy, so results do not depend on a speed
  factor).
* :class:`DelayLine` is one direction of it, sans-I/O: ``push(datagram, now)`` and
  ``due(now) -> [datagrams]``. The lockstep vehicle (``swingdamp.link.vehicle``) runs two of them.
* ``python -m swingdamp.sim.faults`` is a UDP proxy with the same faults that any client (swingdamp,
  MAVSDK, QGroundControl) and any autopilot (the plant, PX4 SITL) can be run through::

      python -m swingdamp.sim.faults --autopilot-port 14540 --client 127.0.0.1:14541 --speed 10 \\
          --latency-ms 25 --jitter-ms 10 --loss 0.2

  It binds where the autopilot sends (PX4 SITL: UDP 14540), relays to the companion listening
  at ``--client`` and relays the companion's replies back to the autopilot.
"""

from __future__ import annotations

import argparse
import asyncio
import heapq
import math
import signal
import socket
import sys
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class LinkFaults:
    """What one direction of the link does to each datagram (times in s of the caller's clock).

    The latency of a datagram is ``latency_s`` plus uniform noise in [-jitter_s, +jitter_s]
    (never below 0); datagrams overtake each other when their latencies differ, unless
    ``keep_order``. Loss follows a two-state (Gilbert) chain whose lost fraction is ``loss``
    and whose losses come in bursts of ``burst`` datagrams on average (1: independent).
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    burst: float = 1.0
    duplicate: float = 0.0  # probability a datagram arrives twice
    corrupt: float = 0.0  # probability one bit of a datagram is flipped
    keep_order: bool = False
    blackouts: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s): everything is lost
    seed: int = 0

    def __post_init__(self):
        for name in ("latency_s", "jitter_s"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("loss", "duplicate", "corrupt"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")
        if not self.burst >= 1:
            raise ValueError(f"burst must be >= 1 datagram, got {self.burst}")


@dataclass
class LineStats:
    pushed: int = 0
    delivered: int = 0
    lost: int = 0
    duplicated: int = 0
    corrupted: int = 0
    latencies_s: list = field(default_factory=list)  # of delivered datagrams


class DelayLine:
    """One direction of a faulty link. Deterministic for a seed and the same pushes."""

    def __init__(self, faults: LinkFaults, stream: int = 0):
        self.faults = faults
        self.rng = np.random.default_rng([faults.seed, stream])
        self.stats = LineStats()
        self._heap: list[tuple[float, int, bytes, float]] = []
        self._seq = 0
        self._bad = False  # the loss chain's state
        self._last_due = -math.inf
        f = faults
        self._p_enter = 0.0 if f.loss == 0 else f.loss / (f.burst * (1.0 - f.loss))  # good -> bad
        self._p_leave = 1.0 / f.burst  # bad -> good

    def _lost(self, now: float) -> bool:
        if any(t0 <= now < t0 + d for t0, d in self.faults.blackouts):
            return True
        if self.faults.loss == 0:
            return False
        r = self.rng.random()
        self._bad = (r >= self._p_leave) if self._bad else (r < self._p_enter)
        return self._bad

    def push(self, data: bytes, now: float) -> None:
        f, rng = self.faults, self.rng
        self.stats.pushed += 1
        if self._lost(now):
            self.stats.lost += 1
            return
        copies = 2 if f.duplicate and rng.random() < f.duplicate else 1
        self.stats.duplicated += copies - 1
        for _ in range(copies):
            out = data
            if f.corrupt and rng.random() < f.corrupt and data:
                b = bytearray(data)
                b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
                out = bytes(b)
                self.stats.corrupted += 1
            delay = max(0.0, f.latency_s + (f.jitter_s * (2 * rng.random() - 1) if f.jitter_s else 0.0))
            due = now + delay
            if f.keep_order:
                due = max(due, self._last_due)
                self._last_due = due
            heapq.heappush(self._heap, (due, self._seq, out, now))
            self._seq += 1

    def due(self, now: float) -> list[bytes]:
        """Datagrams whose time has come, in arrival order."""
        out = []
        heap = self._heap
        while heap and heap[0][0] <= now + 1e-12:
            due, _, data, sent = heapq.heappop(heap)
            out.append(data)
            self.stats.delivered += 1
            self.stats.latencies_s.append(now - sent)
        return out

    def next_due(self) -> float:
        return self._heap[0][0] if self._heap else math.inf


# ---------------------------------------------------------------------- the UDP proxy

class FaultProxy:
    """Relays datagrams between an autopilot and a companion through two DelayLines.

    ``autopilot_bind``: where the autopilot sends (PX4 SITL: 127.0.0.1:14540); ``client``: where
    the companion listens. Latencies are vehicle time; wall time = vehicle time / ``speed``.
    """

    def __init__(self, down: LinkFaults, up: LinkFaults, autopilot_bind: tuple[str, int],
                 client: tuple[str, int], speed: float = 1.0):
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.speed = speed
        self.down, self.up = DelayLine(down, 0), DelayLine(up, 1)
        self.client = client
        self.autopilot_addr = None
        self._v = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._v.bind(autopilot_bind)
        self._v.setblocking(False)
        self._c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._c.bind((client[0], 0))
        self._c.setblocking(False)
        self._stop = asyncio.Event()
        self.bound = self._v.getsockname()

    def _now(self) -> float:
        return asyncio.get_running_loop().time() * self.speed  # vehicle seconds

    def _read(self, sock, line: DelayLine, from_autopilot: bool) -> None:
        while True:
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            if from_autopilot:
                self.autopilot_addr = addr
            line.push(data, self._now())

    def stop(self) -> None:
        self._stop.set()

    async def run(self, duration_s: float | None = None) -> None:
        loop = asyncio.get_running_loop()
        loop.add_reader(self._v.fileno(), self._read, self._v, self.down, True)
        loop.add_reader(self._c.fileno(), self._read, self._c, self.up, False)
        end = None if duration_s is None else loop.time() + duration_s
        try:
            while not self._stop.is_set() and (end is None or loop.time() < end):
                now = self._now()
                for data in self.down.due(now):
                    self._send(self._c, data, self.client)
                if self.autopilot_addr is not None:
                    for data in self.up.due(now):
                        self._send(self._v, data, self.autopilot_addr)
                nxt = min(self.down.next_due(), self.up.next_due())
                wait = 0.001 if not math.isfinite(nxt) else max(0.0, min((nxt - now) / self.speed, 0.001))
                await asyncio.sleep(wait)
        finally:
            loop.remove_reader(self._v.fileno())
            loop.remove_reader(self._c.fileno())

    @staticmethod
    def _send(sock, data, addr) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            pass

    def close(self) -> None:
        self._v.close()
        self._c.close()


def _hostport(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{what}: expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m swingdamp.sim.faults", description=__doc__.split("\n\n")[0])
    ap.add_argument("--autopilot-port", default="127.0.0.1:14540", help="HOST:PORT the autopilot sends to")
    ap.add_argument("--client", required=True, help="HOST:PORT where the companion (or GCS) listens")
    ap.add_argument("--speed", type=float, default=1.0, help="the autopilot's speed factor (latencies are "
                                                             "vehicle time)")
    ap.add_argument("--latency-ms", type=float, default=0.0, help="one-way latency, each direction")
    ap.add_argument("--jitter-ms", type=float, default=0.0, help="uniform +- jitter on each datagram")
    ap.add_argument("--loss", type=float, default=0.0, help="fraction of datagrams lost, each direction")
    ap.add_argument("--burst", type=float, default=1.0, help="mean length of a loss burst (datagrams)")
    ap.add_argument("--duplicate", type=float, default=0.0, help="fraction of datagrams that arrive twice")
    ap.add_argument("--corrupt", type=float, default=0.0, help="fraction with one bit flipped")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, help="stop after this many wall seconds")
    args = ap.parse_args(argv)
    try:
        faults = dict(latency_s=args.latency_ms / 1e3, jitter_s=args.jitter_ms / 1e3, loss=args.loss,
                      burst=args.burst, duplicate=args.duplicate, corrupt=args.corrupt)
        proxy = FaultProxy(LinkFaults(**faults, seed=args.seed), LinkFaults(**faults, seed=args.seed + 1),
                           _hostport(args.autopilot_port, "--autopilot-port"), _hostport(args.client, "--client"),
                           args.speed)
    except (ValueError, OSError) as exc:
        print(f"python -m swingdamp.sim.faults: {exc}", file=sys.stderr)
        return 2
    print(f"swingdamp.sim.faults: relaying autopilot {proxy.bound[0]}:{proxy.bound[1]} <-> client {args.client} with "
          f"{args.latency_ms:g} +- {args.jitter_ms:g} ms, loss {args.loss:g} (vehicle time, speed {args.speed:g})",
          flush=True)

    async def serve():
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, proxy.stop)
        await proxy.run(args.duration)
    try:
        asyncio.run(serve())
    finally:
        proxy.close()
    print(f"swingdamp.sim.faults: down {proxy.down.stats.delivered}/{proxy.down.stats.pushed}, up "
          f"{proxy.up.stats.delivered}/{proxy.up.stats.pushed} datagrams delivered", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
