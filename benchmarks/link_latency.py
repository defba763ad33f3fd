"""The companion's latency from receiving a LOCAL_POSITION_NED to having sent the next setpoint,
over UDP loopback against the plant (issue 4 targets: median <= 1 ms, p99 <= 5 ms).

Starts ``python -m sim --speed 5`` and flies, in this process, takeoff and 80 s of vehicle time
of +-1 m/s velocity steps in OFFBOARD at Ts = 0.03 s (about 2,700 ticks). The latency is
measured inside the companion (``MavlinkVehicle.latencies_s``: from the datagram's arrival in
the transport to the setpoint's hand-off to the socket). Last line: ``latency p99 ms: X``.
"""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from companion.cli import free_udp_port  # noqa: E402
from companion.link import open_link  # noqa: E402
from companion.session import Setpoint  # noqa: E402
from companion.vehicle import MavlinkVehicle  # noqa: E402


async def flight(port: int) -> np.ndarray:
    link = await open_link(f"udpin://127.0.0.1:{port}")
    async with MavlinkVehicle(link) as v:
        await v.connect(15.0)
        await v.arm()
        await v.takeoff(2.5)
        p_d = v.state.position_ned[2]
        yaw = v.capture_yaw()
        v.latencies_s.clear()
        async with v.offboard(Setpoint.velocity_ne(0, 0, p_d, yaw)):
            t0 = None
            async for s in v.ticks():
                t0 = s.t_s if t0 is None else t0
                k = int((s.t_s - t0) // 10)
                v.send_setpoint(Setpoint.velocity_ne((0.0, 1.0, 0.0, -1.0)[k % 4], 0.0, p_d, yaw))
                if s.t_s - t0 > 80.0:
                    break
        lat = np.array(v.latencies_s)
        await v.land()
    return lat


def main() -> None:
    client, server = free_udp_port(), free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "sim", "--speed", "5", "--bind", f"127.0.0.1:{server}",
                            "--target", f"127.0.0.1:{client}"], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        sim.stdout.readline()
        lat = asyncio.run(flight(client)) * 1e3
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(10)
    print(f"ticks measured: {len(lat)}")
    print(f"latency median ms: {np.median(lat):.3f}")
    print(f"latency p90 ms: {np.percentile(lat, 90):.3f}")
    print(f"latency max ms: {lat.max():.3f}")
    print(f"latency p99 ms: {np.percentile(lat, 99):.3f}")


if __name__ == "__main__":
    main()
