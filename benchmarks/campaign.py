"""Campaign throughput: missions per minute on 1 and 2 local workers (issue 12 target: speed-up
>= 1.7 on this 2-core machine).

Each run is ``swingdamp campaign`` in process (:func:`swingdamp.sim.campaign.run_campaign`) over the
grid payload_mass = 0.2, 0.3 x cable_length = 1, 2 (4 whole id_then_damp missions in lockstep,
each with its fits and its own report, then the campaign's table and heat-map report), in a
fresh folder. The 1- and 2-worker runs alternate, three times each; the wall time includes starting
the spawned workers. Prints each run, the medians, and as the last line
``campaign speed-up 2 workers: X``: the ratio of the median wall times (1 worker / 2 workers).
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.sim.campaign import parse_grid, run_campaign  # noqa: E402
from swingdamp.plan.flight_plan import load_plan  # noqa: E402
from swingdamp.sim.params import Scenario  # noqa: E402

GRID = [parse_grid("payload_mass=0.2,0.3"), parse_grid("cable_length=1,2")]


def one_run(plan, workers: int) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        result = run_campaign(plan, Scenario(), GRID, [0], Path(out), workers=workers)
        wall = time.perf_counter() - t0
    bad = [p["status"] for p in result.points if not p["status"].startswith(("ok", "degraded"))]
    if bad:
        raise SystemExit(f"a point failed: {bad[0]}")
    return wall, len(result.points)


def main() -> None:
    plan = load_plan(ROOT / "flightplans" / "id_then_damp.toml")
    walls = {1: [], 2: []}
    ratios = []
    for rep in range(3):
        for workers in (1, 2):
            wall, n = one_run(plan, workers)
            walls[workers].append(wall)
            print(f"pass {rep + 1}, {workers} worker(s): {n} missions in {wall:.1f} s = "
                  f"{n / wall * 60:.2f} missions/min", flush=True)
        ratios.append(walls[1][-1] / walls[2][-1])
    for w in (1, 2):
        m = statistics.median(walls[w])
        print(f"{w} worker(s): median {m:.1f} s for 4 missions = {4 / m * 60:.2f} missions/min")
    print(f"ratios per pass: {', '.join(f'{r:.2f}' for r in ratios)}")
    print(f"campaign speed-up 2 workers: {statistics.median(walls[1]) / statistics.median(walls[2]):.2f}")


if __name__ == "__main__":
    main()
