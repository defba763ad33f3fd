"""The live Foxglove view's cost on the tick (issue 28): the same lockstep mission (the
identification of ``flightplans/id_only.toml`` cut to STEPS steps, as benchmarks/tick_cpu.py
flies it) without any live view, with only run.mcap recorded, and with the WebSocket server and
one client subscribed to every channel (the client in a process of its own, so that its reading
is not counted as the companion's CPU). Per repeat, one after the other; medians over REPEATS.

Prints the messages per channel the client received against those published, its drops, the CPU
per 30 ms tick of each variant and of the plant alone (tick_cpu.plant_run), and the companion's
share (lockstep - plant). On this shared machine whole-run CPU varies by tens of percent between
identical runs, more than the live view costs, so the live view's cost is also measured where it
is spent: the main thread's CPU inside every call the flight makes into it (the rows, the
progress, the events: the tick path; and the pump handing the queue to the server;
``time.thread_time``), and the CPU of the process's other
threads (the SDK's WebSocket server sending, in the background). Every run of ``fly`` records
run.mcap, so the live view's cost is the server-and-client run's (hooks + other threads) above the
run.mcap-only run's, per tick, over the companion's CPU per tick without any live view; the
recording's own cost (everything in the hooks of the run.mcap-only run: the encoding, the 3D scene,
the MCAP writer) is printed above it, and so is the two together. Last line:
``live view tick overhead %: X`` (target <= 5).
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package
sys.path.insert(0, str(ROOT / "benchmarks"))

from swingdamp.cli import fly  # noqa: E402
from swingdamp.telemetry import live_view  # noqa: E402
from swingdamp.telemetry.live_view import channel_specs  # noqa: E402
from swingdamp.sim.lockstep import lockstep_vehicle  # noqa: E402
from swingdamp.plan.flight_plan import load_plan  # noqa: E402
from swingdamp.sim.params import Scenario  # noqa: E402
from tick_cpu import STEPS, plant_run  # noqa: E402

REPEATS = 3
CLIENT = """
import json, sys
sys.path.insert(0, {root!r})
from tests.foxglove_client import FoxgloveClient
c = FoxgloveClient(sys.argv[1], set(json.loads(sys.argv[2]))).start()
print("subscribed", flush=True)
sys.stdin.readline()
c.stop(quiet_s=0.5)
counts = {{}}
for topic, _, _ in c.messages:
    counts[topic] = counts.get(topic, 0) + 1
print(json.dumps(counts), flush=True)
"""


SPENT = {"ns": 0}  # main-thread CPU inside the live view's hooks, this run


def _timed(fn):
    def hook(*a, **kw):
        t0 = time.thread_time_ns()
        try:
            return fn(*a, **kw)
        finally:
            SPENT["ns"] += time.thread_time_ns() - t0
    return hook


for _name in ("opened", "row", "closed", "progress", "stage", "say", "pump"):  # instrumented, not replaced
    setattr(live_view.LiveView, _name, _timed(getattr(live_view.LiveView, _name)))


def free_tcp_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(plan, variant: str):
    """(vehicle s, CPU s, published per topic, received per topic or None, CPU s in the hooks, CPU s
    of the other threads) of one lockstep flight."""
    client = None
    if variant == "none":
        plan = dataclasses.replace(plan, foxglove=dataclasses.replace(plan.foxglove, mcap=False, listen=""))
    elif variant == "mcap":
        plan = dataclasses.replace(plan, foxglove=dataclasses.replace(plan.foxglove, mcap=True, listen=""))
    else:
        port = free_tcp_port()
        plan = dataclasses.replace(plan, foxglove=dataclasses.replace(plan.foxglove, mcap=True,
                                                                      listen=f"127.0.0.1:{port}"))
    vehicle = lockstep_vehicle(plan, Scenario(seed=1))

    async def make():  # called once the live view listens
        nonlocal client
        if variant == "server":
            client = subprocess.Popen([sys.executable, "-c", CLIENT.format(root=str(ROOT)),
                                       f"ws://127.0.0.1:{port}", json.dumps(sorted(channel_specs(plan.sample_time_s)))],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            line = await asyncio.to_thread(client.stdout.readline)
            if line.strip() != "subscribed":
                raise SystemExit(f"the client did not subscribe: {line!r}")
        return vehicle
    with tempfile.TemporaryDirectory() as out:
        SPENT["ns"] = 0
        c0, m0 = time.process_time(), time.thread_time()
        result = asyncio.run(fly(make, plan, Path(out), quiet=True, report=False))
        cpu, main_cpu = time.process_time() - c0, time.thread_time() - m0
    if result.status.value not in ("ok", "degraded"):
        raise SystemExit(f"the flight failed: {result.status_text}")
    published = dict(result.live.published) if result.live is not None else {}
    received = None
    if client is not None:
        out, _ = client.communicate("\n", timeout=60)
        received = json.loads(out.strip().splitlines()[-1])
    return vehicle.plant.time_s, cpu, published, received, SPENT["ns"] * 1e-9, cpu - main_cpu


def main() -> None:
    plan = load_plan(ROOT / "flightplans" / "id_only.toml")
    ident = plan.identification
    plan = dataclasses.replace(plan, identification=dataclasses.replace(ident, steps=ident.steps[:STEPS]))
    ticks_per_s = 1.0 / plan.sample_time_s
    run(dataclasses.replace(plan, identification=dataclasses.replace(ident, steps=ident.steps[:1])), "server")
    per_tick = {"none": [], "mcap": [], "server": [], "plant": []}
    hooks = {"mcap": [], "server": []}
    others = {"none": [], "mcap": [], "server": []}
    published = received = None
    for i in range(REPEATS):
        for variant in ("none", "mcap", "server"):
            vs, cpu, pub, rec, hook_s, other_s = run(plan, variant)
            ticks = vs * ticks_per_s
            per_tick[variant].append(cpu / ticks)
            others[variant].append(other_s / ticks)
            if variant in hooks:
                hooks[variant].append(hook_s / ticks)
            if rec is not None:
                published, received = pub, rec
        pv, _, pc = plant_run(vs)
        per_tick["plant"].append(pc / (pv * ticks_per_s))
        print(f"repeat {i + 1}: CPU per tick " + ", ".join(f"{k} {v[-1] * 1e6:.0f} us" for k, v in per_tick.items()),
              flush=True)
    print("messages per channel (the subscribed client / published):")
    drops = 0
    for topic in sorted(published):
        got = received.get(topic, 0)
        drops += published[topic] - got
        print(f"  {topic:16s} {got:6d} / {published[topic]:6d}")
    print(f"drops: {drops}")
    med = {k: statistics.median(v) for k, v in per_tick.items()}
    companion = med["none"] - med["plant"]
    for k in ("none", "mcap", "server"):
        print(f"lockstep CPU per tick, {k:6s}: {med[k] * 1e6:7.1f} us (companion {(med[k] - med['plant']) * 1e6:7.1f} us)")
    print(f"plant alone: {med['plant'] * 1e6:.1f} us per tick")
    print(f"whole-run difference, server + client - none: {(med['server'] - med['none']) * 1e6:+.1f} us per tick "
          f"(noise: the none runs spread {(max(per_tick['none']) - min(per_tick['none'])) * 1e6:.0f} us)")
    hook = {k: statistics.median(v) for k, v in hooks.items()}
    other = {k: statistics.median(v) for k, v in others.items()}
    print(f"main thread in the live view's hooks: run.mcap only {hook['mcap'] * 1e6:.1f} us per tick, server + "
          f"client {hook['server'] * 1e6:.1f} us per tick")
    print(f"other threads: none {other['none'] * 1e6:.1f}, run.mcap only {other['mcap'] * 1e6:.1f}, server + client "
          f"{other['server'] * 1e6:.1f} us per tick")
    recording = hook["mcap"] + max(0.0, other["mcap"] - other["none"])
    both = hook["server"] + max(0.0, other["server"] - other["none"])
    print(f"run.mcap recording tick overhead % (every run): {100 * recording / companion:.1f}")
    print(f"recording + server + client tick overhead %: {100 * both / companion:.1f}")
    print(f"live view tick overhead %: {100 * (both - recording) / companion:.1f}")


if __name__ == "__main__":
    main()
