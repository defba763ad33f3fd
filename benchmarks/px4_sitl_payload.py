"""Real PX4 firmware flies our payload physics (issue 17): the whole id_then_damp mission against
PX4 SITL (airframe none_iris) whose simulator is our plant (``python -m sim --px4-sitl``), in
lockstep at 5x real time, on scenarios/px4_iris.toml (an Iris-sized vehicle, S1's 0.3 kg on 2 m,
sensor noise on); then the same plan on our own autopilot in lockstep, for comparison.

Needs a PX4 build: ``PX4_SITL_DIR`` names the PX4 tree holding build/px4_sitl_default
(../shared/PX4-SITL.md); without it the benchmark says so and stops. Last line:
``px4 sitl swing periods LQR/MPC: X`` (the worse of the two, first step).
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
sys.path.insert(0, str(ROOT))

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
    px4 = os.environ.get("PX4_SITL_DIR")
    if not px4 or not (Path(px4) / "build" / "px4_sitl_default" / "bin" / "px4").is_file():
        print("PX4 SITL is not built here: set PX4_SITL_DIR to a PX4 tree with build/px4_sitl_default "
              "(../shared/PX4-SITL.md); nothing measured")
        return 0
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sim = subprocess.Popen([py, "-m", "sim", "--px4-sitl", "--px4-dir", px4, "--scenario", str(SCENARIO),
                                "--speed", str(SPEED)], cwd=ROOT, stdout=open(tmp / "sim.log", "w"),
                               stderr=subprocess.STDOUT, start_new_session=True)
        t0 = time.monotonic()
        try:
            time.sleep(5.0)
            fly = subprocess.run([py, "-m", "companion.cli", "fly", "--plan", str(PLAN), "--connect",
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
        own = subprocess.run([py, "-m", "companion.cli", "demo", "--plant", "inprocess", "--scenario", str(SCENARIO),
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
