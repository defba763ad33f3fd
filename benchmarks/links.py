"""The identification flight over each link the companion can use (issue 25, item 4): UDP, TCP,
a pseudo-terminal at 921600 baud and one at 57600 baud, against ``python -m swingdamp.sim`` at SPEED x.

The flight is flightplans/id_only.toml cut to STEPS steps (as benchmarks/tick_cpu.py cuts it),
flown in this process (:func:`tests.link_plant.fly`). Over a serial link the plant keeps to the
baud rate's byte budget (baud/10 bytes per vehicle second, a 3000-byte TX buffer) and scales its
streams to PX4's data rate (baud/20) as PX4 does; the companion asks only for what
:mod:`swingdamp.link.budget` says fits. At 57600 baud the plan's payload sensor does not fit
(the run is refused before takeoff: its line is printed) and the flight is flown again without
it (``payload_angles = "none"``).

For each link: the loop latency p99 (wall ms from a LOCAL_POSITION_NED's arrival to the setpoint
sent for it: ``LinkVehicle.latencies_s``) and the missed ticks (the identification log's
``filled`` rows, ticks the companion missed) as a % of the rows. Last line:
``worst link missed ticks %: X``.
"""

from __future__ import annotations

import asyncio
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.link.transports import open_link  # noqa: E402
from swingdamp.link.budget import fit_streams  # noqa: E402
from swingdamp.link.session import stream_requests  # noqa: E402
from swingdamp.sim.process import free_udp_port  # noqa: E402
from tests.link_plant import LinkPlant, fly, short_plan  # noqa: E402

SPEED = 2.0
STEPS = 5


async def _flight(connection: str, plan, out: Path):
    """(the flight's figures, what the link budget said)"""
    link = await open_link(connection)  # its byte budget, for the stream requests
    link.close()
    budget = fit_streams(stream_requests(plan.sample_time_s, plan.payload_vector), link.bytes_per_s,
                         plan.sample_time_s)
    return await fly(connection, plan, out), budget


def run(plant_args: list[str], connection_of, plan, out: Path):
    with LinkPlant(*plant_args, speed=SPEED) as plant:
        f, budget = asyncio.run(_flight(connection_of(plant), plan, out))
        _, said = plant.stop()
    stopped = next((ln for ln in said.splitlines() if "stopped at vehicle time" in ln), "")
    return f, budget, stopped


def main() -> None:
    import swingdamp.link.vehicle as vehicle_mod

    original = vehicle_mod.stream_requests
    plan = short_plan(STEPS)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        client = free_udp_port()
        runs = [
            ("udp", ["--bind", "127.0.0.1:0", "--target", f"127.0.0.1:{client}"],
             lambda p: f"udpin://127.0.0.1:{client}", plan),
            ("tcp", ["--no-udp", "--tcp", "127.0.0.1:0"], lambda p: f"tcpout://127.0.0.1:{p.tcp_port}", plan),
            ("pty 921600", ["--no-udp", "--serial", "pty:921600"], lambda p: f"serial://{p.serial_path}:921600",
             plan),
            ("pty 57600", ["--no-udp", "--serial", "pty:57600"], lambda p: f"serial://{p.serial_path}:57600", plan),
            ("pty 57600, payload_angles none", ["--no-udp", "--serial", "pty:57600"],
             lambda p: f"serial://{p.serial_path}:57600", short_plan(STEPS, payload_angles="none")),
        ]
        print(f"identification flight: {plan.name} cut to {STEPS} steps, plant at {SPEED:g}x", flush=True)
        for k, (name, args, conn, p) in enumerate(runs):
            try:
                f, budget, stopped = run(args, conn, p, tmp / str(k))
            finally:
                vehicle_mod.stream_requests = original
            if not f.status.startswith("ok"):
                print(f"{name}: {f.status}", flush=True)
                continue
            rows.append((name, f))
            print(f"{name}: {f.status}, {f.rows} ticks, missed ticks {f.missed_pct:.2f} %, loop latency p99 "
                  f"{f.latency_p99_ms:.2f} ms (median {f.latency_median_ms:.2f} ms)", flush=True)
            if budget.line_bytes_per_s is not None:
                print(f"  link budget: {budget.explanation}", flush=True)
            if "serial" in stopped:
                print(f"  plant: {stopped.split('; ', 1)[-1].rstrip(')')}", flush=True)
    worst = max(f.missed_pct for _, f in rows) if rows else float("nan")
    print(f"worst link missed ticks %: {worst:.2f}")


if __name__ == "__main__":
    main()
