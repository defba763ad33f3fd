"""The plant over TCP and serial links for the link tests and benchmarks/links.py: ``python -m
sim`` as a child process with --tcp / --serial pty:BAUD (its banner parsed for the port and the
pty's path), a TCP proxy that can drop its connections, and a short identification flight flown
in this process over any connection string."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import re
from pathlib import Path

import numpy as np

from swingdamp.sim.process import ROOT, PlantProcess

PLAN = ROOT / "flightplans" / "id_only.toml"


class LinkPlant(PlantProcess):
    """``python -m swingdamp.sim --no-gcs`` with ``args`` (e.g. ``--tcp 127.0.0.1:0``, ``--serial
    pty:921600``, ``--no-udp``); ``tcp_port``, ``serial_path`` and ``udp_port`` from its banner."""

    def __init__(self, *args: str, speed: float = 5.0):
        super().__init__("--no-gcs", *args, speed=speed)
        m = re.search(r"tcp server on [\d.]+:(\d+)", self.banner)
        self.tcp_port = int(m.group(1)) if m else None
        m = re.search(r"serial (\S+) at (\d+) baud", self.banner)
        self.serial_path, self.baud = (m.group(1), int(m.group(2))) if m else (None, None)
        m = re.search(r"listening on udp [\d.]+:(\d+)", self.banner)
        self.udp_port = int(m.group(1)) if m else None


class TcpProxy:
    """A TCP proxy on 127.0.0.1 to ``port``: :meth:`drop` closes both sides of every
    connection (as a link that went down), later connections are proxied again."""

    def __init__(self, port: int):
        self.port = port
        self.listen_port: int | None = None
        self._server: asyncio.AbstractServer | None = None
        self._writers: list[asyncio.StreamWriter] = []

    async def start(self) -> "TcpProxy":
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        self.listen_port = self._server.sockets[0].getsockname()[1]
        return self

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.port)
        except OSError:
            writer.close()
            return
        self._writers += [writer, up_writer]

        async def pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            try:
                while data := await src.read(65536):
                    dst.write(data)
            except (ConnectionError, OSError):
                pass
            finally:
                dst.close()

        await asyncio.gather(pipe(reader, up_writer), pipe(up_reader, writer))

    def drop(self) -> None:
        """Close both sides of every connection now."""
        for w in self._writers:
            w.close()
        self._writers = []

    def close(self) -> None:
        self.drop()
        if self._server is not None:
            self._server.close()
            self._server = None


def short_plan(steps: int = 3, payload_angles: str | None = None):
    """flightplans/id_only.toml cut to its first ``steps`` steps (as benchmarks/tick_cpu.py)."""
    from swingdamp.plan.flight_plan import load_plan

    plan = load_plan(PLAN)
    ident = plan.identification
    plan = dataclasses.replace(plan, identification=dataclasses.replace(ident, steps=ident.steps[:steps]))
    if payload_angles is not None:
        plan = dataclasses.replace(plan, payload_angles=payload_angles)
    return plan


@dataclasses.dataclass
class FlightFigures:
    status: str
    rows: int
    filled: int
    missed_pct: float
    latency_p99_ms: float
    latency_median_ms: float
    link: object = None
    result: object = None
    log: object = None


async def fly(connection: str, plan, out: Path, during=None) -> FlightFigures:
    """The plan's mission over ``connection``, in this process; ``during(vehicle, link)`` runs
    beside it (a coroutine, e.g. dropping the link mid-flight)."""
    from swingdamp.link.transports import open_link
    from swingdamp.logs import read_log
    from swingdamp.mission import run_mission
    from swingdamp.link.vehicle import LinkVehicle

    link = await open_link(connection)
    vehicle = LinkVehicle(link, payload_vector=plan.payload_vector, sample_time_s=plan.sample_time_s)
    side = asyncio.ensure_future(during(vehicle, link)) if during is not None else None
    try:
        result = await run_mission(vehicle, plan, out, report=False)
    finally:
        if side is not None:
            side.cancel()
    log = read_log(result.log) if result.log and Path(result.log).exists() and result.rows else None
    filled = int(np.sum(log["filled"])) if log is not None else 0
    lat = np.array(vehicle.latencies_s) * 1e3
    return FlightFigures(status=result.status_text, rows=result.rows, filled=filled,
                         missed_pct=100.0 * filled / result.rows if result.rows else math.nan,
                         latency_p99_ms=float(np.percentile(lat, 99)) if len(lat) else math.nan,
                         latency_median_ms=float(np.median(lat)) if len(lat) else math.nan,
                         link=link, result=result, log=log)
