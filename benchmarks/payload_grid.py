"""Swing settling over the payload grid and the hard payloads (issue 13 target: worst <= 2 swing
periods for LQR and MPC, S4 counted against its 3).

The whole id_then_damp mission in lockstep (identification, fits, PID / LQR / MPC damping, four
steps each) for m_p in {0.1, 0.2, 0.3} kg x l in {0.5, 1, 2} m, plus S4 (double pendulum) and
S5 (the vehicle 0.25 kg lighter than configured), through the campaign runner on 2 workers.
Swing settling is counted in periods of the first swing mode, on each controller's first step
(the table the demo prints) and on its worst step. Prints the table and, as the last line,
``worst swing periods LQR/MPC: X``: the largest first-step figure of LQR and MPC over the
points, S4's divided by 3/2 (its target is 3 periods, the others' 2).
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.sim.campaign import parse_grid, run_campaign  # noqa: E402
from swingdamp.plan.flight_plan import load_plan  # noqa: E402
from swingdamp.report.campaign import settling_periods  # noqa: E402
from swingdamp.sim.params import Scenario  # noqa: E402
from swingdamp.sim.scenario import load_scenario  # noqa: E402


def first(steps, key="swing_periods"):
    if not steps:
        return math.nan
    v = steps[0].get(key)
    return math.inf if v is None else float(v)


def worst(steps):
    vals = [math.inf if s.get("swing_periods") is None else s["swing_periods"] for s in steps or []]
    return max(vals) if vals else math.nan


def main() -> None:
    plan = load_plan(ROOT / "flightplans" / "id_then_damp.toml")
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as out:
        grid = run_campaign(plan, Scenario(), [parse_grid("payload_mass=0.1,0.2,0.3"),
                                               parse_grid("cable_length=0.5,1,2")], [0], Path(out) / "grid",
                            workers=2, point_reports=False)
        rows += [(p["id"].rsplit(",seed", 1)[0], p, 2.0) for p in grid.points]
        for name in ("s4_double_pendulum", "s5_light_vehicle"):
            base = load_scenario(ROOT / "scenarios" / f"{name}.toml")
            res = run_campaign(plan, base, [parse_grid(f"vehicle_mass={base.vehicle.mass_kg:g}")], [base.seed],
                               Path(out) / name, workers=1, point_reports=False)
            rows.append((name.split("_")[0].upper(), res.points[0], 3.0 if name.startswith("s4") else 2.0))
    wall = time.perf_counter() - t0
    print(f"{'point':32} {'status':10} " + " ".join(f"{c + ' 1st/worst':>16}" for c in ("PID", "LQR", "MPC"))
          + f" {'overshoot LQR/MPC':>18}")
    score = 0.0
    for name, p, target in rows:
        c = p["controllers"]
        cells = [f"{first(c.get(n)):7.1f} /{worst(c.get(n)):6.1f}  " for n in ("PID", "LQR", "MPC")]
        ov = f"{first(c.get('LQR'), 'overshoot'):7.0%} /{first(c.get('MPC'), 'overshoot'):5.0%}"
        print(f"{name:32} {p['status'].split(':')[0]:10} " + " ".join(f"{x:>16}" for x in cells) + f" {ov:>18}")
        for n in ("LQR", "MPC"):
            score = max(score, first(c.get(n)) * 2.0 / target)
    print(f"{len(rows)} missions in {wall:.0f} s (median over steps, PID/LQR/MPC: "
          + ", ".join(f"{n} {settling_periods([s for _, p, _ in rows for s in p['controllers'].get(n, [])]):.1f}"
                      for n in ("PID", "LQR", "MPC")) + ")")
    print(f"worst swing periods LQR/MPC: {score:.2f}")


if __name__ == "__main__":
    main()
