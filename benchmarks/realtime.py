"""Real time on a companion computer (issue targets: longest event-loop stall over the whole
mission <= 50 ms, tick lateness p99.9 <= 10 ms, companion CPU during damping <= 15 % of one core,
the MPC's in-flight compute p99 <= 1 ms, lockstep mission speed >= half the plant's own).

1. The mission at 1x over real UDP: the built-in plant (``python -m swingdamp.sim --speed 1``, not
   confined) and ``swingdamp fly`` confined by ``../shared/tools/slow-cpu`` to the share of one
   core that makes it as slow as a machine whose reference loop takes ``--like`` s (default 3.0,
   the companion-class computer of the issue), with ``--busy`` busy-loop processes (default 1)
   competing at the same priority. Prints the loop monitor's figures per stage (longest stall,
   tick lateness p99.9, CPU per tick and % of a core at 1x) and the controllers' compute.
2. In the same run: the lockstep mission's speed against the plant's own (benchmarks/tick_cpu.py's
   flights, three pairs taking turns, each in CPU time), unconfined.

This host's speed is its reference loop in CPU time (the least of three, before and after the
flight): slow-cpu's own figure is wall time, which other work on the host stretches by up to 2x
here, and a share taken from it gives the companion more than the emulated machine has. The
share is taken from the CPU figure, and the % of the emulated core is the CPU per tick scaled by
the two machines' reference loops. ``--plan`` (default flightplans/id_then_damp.toml, about 9 minutes at 1x;
quick_id_then_damp.toml about 4). Last line: ``loop stall max ms: X`` (the whole mission, confined).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package
sys.path.insert(0, str(ROOT / "benchmarks"))

from swingdamp.plan.flight_plan import load_plan  # noqa: E402
from tests.slow_machine import fly_confined, reference_loop_s, slow_cpu_unavailable  # noqa: E402


def fmt(x, digits: int = 1) -> str:
    return "  n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def compute_cpu_us(out: Path) -> dict[str, "np.ndarray"]:
    """Each controller's CPU time per step (us, this host: ``time.thread_time``), from the
    compute logs (third column) beside its flight log."""
    got = {}
    for path in sorted(out.rglob("damping-*-compute.csv")):
        c = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        if c.shape[1] >= 3:
            us = c[:, 2] * 1e6
            us = us[np.isfinite(us) & (us > 0)]
            if len(us):
                got[path.stem[len("damping-"):-len("-compute")]] = us
    return got


def lockstep_ratio(repeats: int = 3) -> tuple[float, float, float]:
    """(lockstep mission real-time factor, plant's, their ratio): ``repeats`` pairs of flights
    (tick_cpu's), the two kinds taking turns so that the host's speed moves both alike; each
    factor is vehicle time over the process's CPU time (what it is on an idle machine: other
    work on the host stretches the wall clock, not the CPU a run takes), the median of the
    pairs' ratios."""
    import statistics

    import tick_cpu

    plan = load_plan(ROOT / "flightplans" / "id_only.toml")
    ident = plan.identification
    plan = dataclasses.replace(plan, identification=dataclasses.replace(ident, steps=ident.steps[:tick_cpu.STEPS]))
    tick_cpu.lockstep_run(dataclasses.replace(plan, identification=dataclasses.replace(ident, steps=ident.steps[:1])))
    pairs = []
    for _ in range(repeats):
        lv, _, lc = tick_cpu.lockstep_run(plan)
        pv, _, pc = tick_cpu.plant_run(lv)
        pairs.append((lv / lc, pv / pc))
    ratios = [a / b for a, b in pairs]
    i = ratios.index(statistics.median_low(ratios))
    return pairs[i][0], pairs[i][1], statistics.median(ratios)


def reference_loop_cpu_s(repeats: int = 3) -> float:
    """slow-cpu's reference loop in this process's CPU time (the least of ``repeats``): this
    host's own speed, which the CPU per tick is measured in. slow-cpu's figure is wall time,
    which other work on the host stretches (a busy host reads as a slow one, up to 2x here)."""
    best = math.inf
    for _ in range(repeats):
        c = time.process_time()
        exec(_REFERENCE_LOOP, {})  # noqa: S102 - the loop at module level, as slow-cpu runs it
        best = min(best, time.process_time() - c)
    return best


_REFERENCE_LOOP = compile("s = 0\nfor i in range(10_000_000):\n    s += i\n", "<reference loop>", "exec")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", default=str(ROOT / "flightplans" / "id_then_damp.toml"))
    ap.add_argument("--like", type=float, default=3.0, help="slow-cpu reference-loop seconds to emulate")
    ap.add_argument("--busy", type=int, default=1, help="busy-loop processes competing (default 1)")
    ap.add_argument("--speed", type=float, default=1.0, help="the plant's speed factor (default 1)")
    args = ap.parse_args()
    why = slow_cpu_unavailable()
    if why is not None:
        raise SystemExit(f"realtime: {why}")
    ls, pl, ratio = lockstep_ratio()
    print(f"lockstep mission {ls:.1f}x real time, plant alone {pl:.1f}x: lockstep/plant ratio {ratio:.3f}", flush=True)
    ref_wall = reference_loop_s()
    ref_cpu = reference_loop_cpu_s()
    print(f"this host's reference loop: {ref_cpu:.2f} s of CPU (slow-cpu's wall-clock figure now {ref_wall:.2f} s)",
          flush=True)
    with tempfile.TemporaryDirectory() as out:
        print(f"flying {Path(args.plan).name} at {args.speed:g}x over UDP, the companion as slow as a machine whose "
              f"reference loop takes {args.like:g} s, {args.busy} busy loop(s) competing ...", flush=True)
        r = fly_confined(Path(args.plan), Path(out), like_s=args.like, speed=args.speed, busy=args.busy,
                         reference_s=ref_cpu)
        compute_cpu = compute_cpu_us(Path(out))
    ref_after = reference_loop_cpu_s()
    print(f"companion confined to {r.share:.3f} of one core; exit code {r.returncode}; this host's reference loop "
          f"{ref_after:.2f} s of CPU after the flight")
    s = r.summary
    if s is None:
        print(r.said()[-3000:] + r.stderr[-2000:])
        raise SystemExit("realtime: the companion printed no summary")
    print(f"status: {s['status']}")
    scale = args.like / min(ref_cpu, ref_after)  # this host's CPU seconds -> the emulated machine's
    print(f"{'stage':16s} {'stall max ms':>12s} {'late p99.9 ms':>13s} {'late max ms':>11s} {'CPU us/tick':>11s} "
          f"{'% core 1x':>9s} {'ticks':>6s}")
    loop = s.get("loop", {})
    for stage, f in loop.items():
        print(f"{stage:16s} {fmt(f['stall_max_ms']):>12s} {fmt(f['lateness_p999_ms'], 2):>13s} "
              f"{fmt(f['lateness_max_ms'], 2):>11s} {fmt(f['cpu_us_per_tick'], 0):>11s} {fmt(f['cpu_pct_1x']):>9s} "
              f"{f['ticks']:>6d}")
    o = loop.get("overall", {})
    print(f"stalls > 20 ms: {o.get('stalls')}, round trips dropped across them: {o.get('rtt_dropped')}")
    if o.get("reader_wakeups"):
        print(f"link: {o['datagrams']} datagrams in {o['reader_wakeups']} wake-ups "
              f"({o['datagrams'] / o['reader_wakeups']:.2f} per wake-up), {o['held_reads']} read after a hold, "
              f"{o['early_positions']} tick positions read with them (the rest woke the loop themselves)")
    for w in o.get("worst_stalls") or []:
        when = "before any telemetry" if w.get("t_s") is None else f"at vehicle time {w['t_s']:.2f} s"
        cpu = w.get("cpu_ms")
        ran = "" if cpu is None else f": the loop's own CPU in it {cpu:.1f} ms ({cpu * scale:.0f} ms on the emulated machine)"
        print(f"  stall {w['ms']:.1f} ms in {w['stage'] or 'start'} {when}{ran}")
    for name, c in (s.get("controllers") or {}).items():
        if c.get("compute_p99_us") is not None:
            print(f"{name}: compute median {fmt(c.get('compute_median_us'), 0)} us, p99 {fmt(c['compute_p99_us'], 0)} us "
                  f"(wall, confined)")
    for name, us in compute_cpu.items():
        print(f"{name}: compute CPU median {fmt(float(np.median(us)), 0)} us, p99 {fmt(float(np.percentile(us, 99)), 0)} us "
              f"here: p99 {fmt(float(np.percentile(us, 99)) * scale, 0)} us on the emulated machine (CPU time scaled; the "
              f"wall figure above adds the quota's throttling, which a slower clock does not have)")
    for name, d in (s.get("designs") or {}).items():
        if "designed_for_s" in d:
            print(f"{name}: designed for {d['designed_for_s'] * 1e3:.0f} ms, tolerates {d['tolerates_s'] * 1e3:.0f} ms")
    damping = loop.get("damping", {})
    pct = damping.get("cpu_pct_1x") or math.nan
    print(f"damping CPU: {fmt(damping.get('cpu_us_per_tick'), 0)} us/tick, {fmt(pct)} % of one core of this machine "
          f"at 1x: {fmt(pct * args.like / min(ref_cpu, ref_after))} % of one core of the emulated machine "
          f"(CPU time scaled by the reference loop's, {args.like:g} s there and {min(ref_cpu, ref_after):.2f} s here)")
    print(f"lockstep/plant ratio: {ratio:.3f}")
    print(f"loop stall max ms: {fmt(o.get('stall_max_ms'))}")


if __name__ == "__main__":
    main()
