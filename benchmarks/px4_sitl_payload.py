"""Real PX4 firmware flies our payload physics (issue 17): the whole id_then_damp mission against
PX4 SITL (airframe none_iris) whose simulator is our plant (``python -m swingdamp.sim --px4-sitl``), in
lockstep at 5x real time, on scenarios/px4_iris.toml (an Iris-sized vehicle, S1's 0.3 kg on 2 m,
sensor noise on); then the same plan on our own autopilot in lockstep, for comparison.

Needs a PX4 build: ``PX4_SITL_DIR`` names the PX4 tree holding build/px4_sitl_default
(../shared/PX4-SITL.md); without it the benchmark says so and stops. ``--like S`` confines the
companion alone (not PX4, not the plant) with ../shared/tools/slow-cpu to the share of one core
of a machine whose reference loop takes S s (3.0: a companion-class computer), ``--busy N``
runs N busy loops beside it. Last line: ``px4 sitl swing periods LQR/MPC: X`` (the worse of the
two, first step).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

SPEED = 5.0
SCENARIO = ROOT / "scenarios" / "px4_iris.toml"
PLAN = ROOT / "flightplans" / "id_then_damp.toml"
KEYS = (("swing_periods", "swing periods"), ("overshoot", "overshoot"), ("peak_theta_deg", "peak swing (deg)"),
        ("rise_time_s", "rise 10-90 % (s)"))


def table(label: str, summary: dict) -> None:
    ctl = summary.get("controllers", {})
    print(f"{label}: {summary.get('status')}")
    for key, name in KEYS:
        cells = "".join(f"{(ctl.get(c, {}).get(key) or float('nan')):>10.2f}" for c in ("PID", "LQR", "MPC"))
        print(f"  {name:22}{cells}")


def main() -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--like", type=float, help="confine the companion as on a machine whose slow-cpu reference "
                                               "loop takes this many seconds")
    ap.add_argument("--busy", type=int, default=0, help="busy-loop processes competing meanwhile")
    args = ap.parse_args()
    px4 = os.environ.get("PX4_SITL_DIR")
    if not px4 or not (Path(px4) / "build" / "px4_sitl_default" / "bin" / "px4").is_file():
        print("PX4 SITL is not built here: set PX4_SITL_DIR to a PX4 tree with build/px4_sitl_default "
              "(../shared/PX4-SITL.md); nothing measured")
        return 0
    py = sys.executable
    confine, busy = [], []
    if args.like:
        from tests.slow_machine import confine_prefix, reference_loop_s, slow_cpu_unavailable

        why = slow_cpu_unavailable()
        if why is not None:
            raise SystemExit(f"px4_sitl_payload: --like: {why}")
        share = min(1.0, reference_loop_s() / args.like)
        confine = confine_prefix(share)
        print(f"the companion confined to {share:.3f} of one core (as slow as a machine whose reference loop takes "
              f"{args.like:g} s); {args.busy} busy loop(s) beside it")
    busy = [subprocess.Popen([py, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        return _run(py, px4, confine)
    finally:
        for b in busy:
            b.kill()
            b.wait()


def _run(py: str, px4: str, confine: list[str]) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sim = subprocess.Popen([py, "-m", "swingdamp.sim", "--px4-sitl", "--px4-dir", px4, "--scenario", str(SCENARIO),
                                "--speed", str(SPEED)], cwd=ROOT, stdout=open(tmp / "sim.log", "w"),
                               stderr=subprocess.STDOUT, start_new_session=True)
        t0 = time.monotonic()
        try:
            time.sleep(5.0)
            fly = subprocess.run([*confine, py, "-m", "swingdamp.cli", "fly", "--plan", str(PLAN), "--connect",
                                  "udpin://0.0.0.0:14540", "--out", str(tmp / "px4"), "--json"], cwd=ROOT,
                                 capture_output=True, text=True, timeout=1800)
        finally:
            sim.send_signal(2)
            try:
                sim.wait(30)
            except subprocess.TimeoutExpired:
                sim.kill()
        wall = time.monotonic() - t0
        lines = [ln for ln in fly.stdout.splitlines() if ln.startswith("{")]
        if not lines:
            print(f"the mission against PX4 SITL printed no summary: {fly.stderr.strip()[-400:]}")
            return 1
        real = json.loads(lines[-1])
        table(f"real PX4 SITL at {SPEED:g}x (lockstep; mission {wall:.0f} s wall)", real)
        print(f"  fitted: {real.get('fits', {}).get('physical', {}).get('payload_mass', float('nan')):.3f} kg on "
              f"{real.get('fits', {}).get('physical', {}).get('cable_length', float('nan')):.3f} m; warnings: "
              f"{'; '.join(real.get('warnings', [])) or 'none'}")
        loop = real.get("loop", {})
        for stage in ("identification", "fitting", "designing", "damping", "overall"):
            f = loop.get(stage)
            if f:
                print(f"  loop {stage:15s} stall max {f['stall_max_ms'] or float('nan'):7.1f} ms, tick lateness p99.9 "
                      f"{f['lateness_p999_ms'] or float('nan'):6.2f} ms, CPU {f['cpu_us_per_tick'] or float('nan'):6.0f} "
                      f"us/tick")
        own = subprocess.run([py, "-m", "swingdamp.cli", "demo", "--plant", "inprocess", "--scenario", str(SCENARIO),
                              "--out", str(tmp / "own"), "--json"], cwd=ROOT, capture_output=True, text=True,
                             timeout=1800)
        own_lines = [ln for ln in own.stdout.splitlines() if ln.startswith("{")]
        if own_lines:
            table("our own autopilot, the same plan and scenario (lockstep)", json.loads(own_lines[-1]))
    worst = max((real.get("controllers", {}).get(c, {}).get("swing_periods") or float("inf")) for c in ("LQR", "MPC"))
    print(f"px4 sitl swing periods LQR/MPC: {worst:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
