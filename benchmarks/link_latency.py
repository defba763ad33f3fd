"""The companion's latency from receiving a LOCAL_POSITION_NED to having sent the next setpoint,
over UDP loopback against the plant (issue 4 targets: median <= 1 ms, p99 <= 5 ms).

Starts ``python -m swingdamp.sim --speed 5`` and flies, in this process, the damping stage with the PID
baseline: takeoff and 80 s of vehicle time of +-1 m/s velocity steps in OFFBOARD at Ts = 0.03 s
(about 2,700 ticks). The latency is measured inside the companion (``LinkVehicle.latencies_s``:
from the datagram's arrival in the transport to the setpoint's hand-off to the socket). Last
line: ``latency p99 ms: X``.
"""

from __future__ import annotations

import asyncio
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.link.transports import open_link  # noqa: E402
from swingdamp.mission import run_mission  # noqa: E402
from swingdamp.plan.flight_plan import plan_from_mapping  # noqa: E402
from swingdamp.link.vehicle import LinkVehicle  # noqa: E402
from swingdamp.sim.process import SimProcess, free_udp_port  # noqa: E402

PLAN = plan_from_mapping({"name": "link_latency", "damping": {
    "controllers": ["PID"], "settle_s": 0.5, "steps": [[1.0, 10.0], [0.0, 10.0], [-1.0, 10.0], [0.0, 10.0]] * 2}})


async def flight(port: int, out: Path) -> np.ndarray:
    vehicle = LinkVehicle(await open_link(f"udpin://127.0.0.1:{port}"), sample_time_s=PLAN.sample_time_s)
    result = await run_mission(vehicle, PLAN, out)
    if result.status.value != "ok":
        raise SystemExit(f"the flight failed: {result.status_text}")
    return np.array(vehicle.latencies_s)


def main() -> None:
    client = free_udp_port()
    with SimProcess(client, speed=5.0), tempfile.TemporaryDirectory() as out:
        lat = asyncio.run(flight(client, Path(out))) * 1e3
    print(f"setpoints measured: {len(lat)} (one per control tick)")
    print(f"latency median ms: {np.median(lat):.3f}")
    print(f"latency p90 ms: {np.percentile(lat, 90):.3f}")
    print(f"latency max ms: {lat.max():.3f}")
    print(f"latency p99 ms: {np.percentile(lat, 99):.3f}")


if __name__ == "__main__":
    main()
