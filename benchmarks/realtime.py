"""Real time on a companion computer (issue targets: longest event-loop stall over the whole
mission <= 50 ms, tick lateness p99.9 <= 10 ms, companion CPU during damping <= 15 % of one core,
the MPC's in-flight compute p99 <= 1 ms, lockstep mission speed >= half the plant's own).

1. The mission at 1x over real UDP: the built-in plant (``python -m sim --speed 1``, not
   confined) and ``swingdamp fly`` confined by ``../shared/tools/slow-cpu`` to the share of one
   core that makes it as slow as a machine whose reference loop takes ``--like`` s (default 3.0,
   the companion-class computer of the issue), with ``--busy`` busy-loop processes (default 1)
   competing at the same priority. Prints the loop monitor's figures per stage (longest stall,
   tick lateness p99.9, CPU per tick and % of a core at 1x) and the controllers' compute.
2. In the same run: the lockstep mission's speed against the plant's own (benchmarks/tick_cpu.py's
   flights, one repeat each), unconfined.

The % of the emulated core is given by slow-cpu's share (its reference loop at the start) and by
the median of three reference loops around the flight (this host's moves by up to 2x within
minutes). ``--plan`` (default flightplans/id_then_damp.toml, about 9 minutes at 1x;
quick_id_then_damp.toml about 4). Last line: ``loop stall max ms: X`` (the whole mission, confined).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from companion.plans import load_plan  # noqa: E402
from tests.slow_machine import fly_confined, reference_loop_s, slow_cpu_unavailable  # noqa: E402


def fmt(x, digits: int = 1) -> str:
    return "  n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def lockstep_ratio() -> tuple[float, float, float]:
    """(lockstep mission real-time factor, plant's, their ratio), one flight each (tick_cpu)."""
    import tick_cpu

    plan = load_plan(ROOT / "flightplans" / "id_only.toml")
    ident = plan.identification
    plan = dataclasses.replace(plan, identification=dataclasses.replace(ident, steps=ident.steps[:tick_cpu.STEPS]))
    tick_cpu.lockstep_run(dataclasses.replace(plan, identification=dataclasses.replace(ident, steps=ident.steps[:1])))
    lv, lw, _ = tick_cpu.lockstep_run(plan)
    pv, pw, _ = tick_cpu.plant_run(lv)
    return lv / lw, pv / pw, (lv / lw) / (pv / pw)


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
    ref_before = reference_loop_s()
    with tempfile.TemporaryDirectory() as out:
        print(f"flying {Path(args.plan).name} at {args.speed:g}x over UDP, the companion as slow as a machine whose "
              f"reference loop takes {args.like:g} s, {args.busy} busy loop(s) competing ...", flush=True)
        r = fly_confined(Path(args.plan), Path(out), like_s=args.like, speed=args.speed, busy=args.busy)
    refs = sorted([ref_before, r.share * args.like, reference_loop_s()])  # before, at the start, after
    print(f"companion confined to {r.share:.3f} of one core; exit code {r.returncode}; this host's reference loop "
          f"{refs[0]:.2f}-{refs[-1]:.2f} s around the flight (median {refs[1]:.2f} s)")
    s = r.summary
    if s is None:
        print(r.said()[-3000:] + r.stderr[-2000:])
        raise SystemExit("realtime: the companion printed no summary")
    print(f"status: {s['status']}")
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
              f"{o['early_positions']} tick positions arrived during a hold")
    for w in o.get("worst_stalls") or []:
        print(f"  stall {w['ms']:.1f} ms in {w['stage'] or 'start'} at vehicle time {w['t_s']:.2f} s")
    for name, c in (s.get("controllers") or {}).items():
        if c.get("compute_p99_us") is not None:
            print(f"{name}: compute median {fmt(c.get('compute_median_us'), 0)} us, p99 {fmt(c['compute_p99_us'], 0)} us "
                  f"(wall, confined)")
    for name, d in (s.get("designs") or {}).items():
        if "designed_for_s" in d:
            print(f"{name}: designed for {d['designed_for_s'] * 1e3:.0f} ms, tolerates {d['tolerates_s'] * 1e3:.0f} ms")
    damping = loop.get("damping", {})
    print(f"damping CPU: {fmt(damping.get('cpu_pct_1x'))} % of one core of this machine at 1x, "
          f"{fmt((damping.get('cpu_pct_1x') or math.nan) / r.share)} % of one core of the emulated machine; "
          f"{fmt((damping.get('cpu_pct_1x') or math.nan) * args.like / refs[1])} % by the median reference loop")
    print(f"lockstep/plant ratio: {ratio:.3f}")
    print(f"loop stall max ms: {fmt(o.get('stall_max_ms'))}")


if __name__ == "__main__":
    main()
