"""Damping over a faulty link (issue 11 target: LQR and MPC settle the swing within 2 periods at
25 ms / 20 % loss).

Lockstep missions (the companion's stages against the plant's PX4 protocol in this process,
through :class:`swingdamp.sim.faults.DelayLine` each way, sensor noise on), default payload (0.2 kg on 1 m),
models fitted once on a clean identification flight. Grid: one-way latency 0, 10, 25, 50 ms with
jitter of half of it, x loss 0, 10, 20, 30 % each way; PID, LQR and MPC fly +-1 m/s steps. Prints,
per point and controller, the swing settling in swing periods (worst step) and the overshoot, the
latency the companion measured, and as the last line ``worst swing periods at 25 ms / 20% loss:
X`` (the worse of LQR and MPC).
"""

from __future__ import annotations

import asyncio
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.fit.model import ModelKind  # noqa: E402
from swingdamp.fit.pipeline import fit_logs  # noqa: E402
from swingdamp.mission import run_mission  # noqa: E402
from swingdamp.plan.flight_plan import plan_from_mapping  # noqa: E402
from swingdamp.sim.lockstep import LockstepVehicle  # noqa: E402
from swingdamp.sim.faults import LinkFaults  # noqa: E402
from swingdamp.sim.params import Scenario  # noqa: E402
from swingdamp.sim.plant import Plant  # noqa: E402
from tests.id_flights import id_flight  # noqa: E402
from swingdamp.plan.flight_plan import DEFAULT_SAMPLE_TIME_S

PLAN = plan_from_mapping({"name": "fault_tolerance", "safety": {"max_horizontal_speed_mps": 2.5,
                                                                "geofence_radius_m": 60.0},
                          "damping": {"controllers": ["PID", "LQR", "MPC"], "settle_s": 5.0,
                                      "steps": [[1.0, 15.0], [0.0, 10.0], [-1.0, 15.0], [0.0, 10.0]]}})
PERIOD_S = 2 * math.pi / math.sqrt(9.80665 * (0.796 + 0.2) / (0.796 * 1.0))


def one(models, latency_s: float, loss: float, seed: int):
    faults = LinkFaults(latency_s=latency_s, jitter_s=latency_s / 2, loss=loss, seed=seed) \
        if latency_s or loss else None
    vehicle = LockstepVehicle(Plant(Scenario(seed=seed)), faults=faults, sample_time_s=DEFAULT_SAMPLE_TIME_S)
    with tempfile.TemporaryDirectory() as out:
        result = asyncio.run(run_mission(vehicle, PLAN, Path(out), models=models))
    figures = {}
    for run in result.damping:
        periods = max((s["swing_settling_s"] for s in run.steps), default=math.inf) / PERIOD_S
        overshoot = max((s["overshoot"] for s in run.steps), default=math.nan)
        figures[run.name] = (periods, overshoot, run.handed_back != "")
    return result, figures


def main() -> None:
    log = id_flight(0.2, 1.0)
    models = {ModelKind.DELAY: fit_logs([log], "dmdc")[0], ModelKind.PHYSICAL: fit_logs([log], "greybox")[0]}
    print(f"{'latency':>8} {'loss':>5} {'measured':>9}  " + "  ".join(f"{n:>16}" for n in ("PID", "LQR", "MPC"))
          + "  status", flush=True)
    worst_target = math.nan
    t0 = time.perf_counter()
    for latency_ms in (0, 10, 25, 50):
        for loss in (0.0, 0.1, 0.2, 0.3):
            result, fig = one(models, latency_ms / 1e3, loss, seed=latency_ms + int(loss * 100))
            cells = []
            for name in ("PID", "LQR", "MPC"):
                periods, over, handed = fig.get(name, (math.inf, math.nan, False))
                cells.append(f"{periods:6.2f} per {over:5.1%}" + ("*" if handed else " "))
            measured = result.loop_latency_s * 1e3
            print(f"{latency_ms:6d}ms {loss:5.0%} {measured:7.1f}ms  " + "  ".join(f"{c:>16}" for c in cells)
                  + f"  {result.status_text[:60]}", flush=True)
            if latency_ms == 25 and loss == 0.2:
                worst_target = max(fig.get("LQR", (math.inf,))[0], fig.get("MPC", (math.inf,))[0])
    print(f"(swing periods: the worst of the four steps; * = handed back; {time.perf_counter() - t0:.0f} s)")
    print(f"worst swing periods at 25 ms / 20% loss: {worst_target:.2f}")


if __name__ == "__main__":
    main()
