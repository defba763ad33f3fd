"""Against the physical limit (issue 26): each controller's transfer time over the payload grid
against the minimum transfer time T* that the identified model allows under the plan's limits.

The whole id_then_damp mission in lockstep on every point (as benchmarks/payload_grid.py: m_p in
{0.1, 0.2, 0.3} kg x l in {0.5, 1, 2} m, plus S4 and S5), flown with PID, PID+ZV, PID+ZVD, LQR,
MPC and MinTime (swingdamp.control.min_time: the time-optimal transfer flown with the LQR around
it), through the campaign runner on 2 workers; ``--noise-free`` flies every mission (the
identification too) with the plant's sensor noise off. On each controller's first step (0 -> 1 m/s):
its transfer time (the later of 2 % velocity settling and 1-degree swing settling, the step
figures of swingdamp.report.metrics: the velocity read on its 0.3 s average, an excursion from the
2 % band counting only past 3 sigma of that average's noise, sigma estimated from the log at rest
before the step, so that the figure measures the controller and not the sensor; noise-free it is
the plain 2 % band), its overshoot (on the same average), its peak swing, and T* of the point's
grey-box model
(model-greybox.json, with its attitude-loop lag) for that step, |a| <= safety.max_acceleration_mps2,
slew <= damping.mpc.slew_mps3, and the controller's own peak swing as the swing bound
(swingdamp.control.physical_limit); the ratio transfer / T*. S4's T* is that of the double
pendulum the identification fits to it (swingdamp.fit.double_pendulum, both modes and the
attitude loop's lag from the flight: physical_limit.transfer_model), both links left still; the
table is followed by S4's T* on the yardstick before that fit (the single pendulum fitted to the
first mode with the second, 1.12 Hz, appended: physical_limit.with_modes) for comparison. On
December 18's S4 fit: T* 1.53 s with no swing bound (1.38 on the one-mode yardstick), 1.65 s at
MinTime's 5.6 deg (1.83).

The line before the last: the largest over the points of the better of LQR and MPC (the issue's
target for them: 1.3); last line: ``worst ratio to the physical limit: X``, the largest over the
points of MinTime's (target 1.15, with overshoot <= 10 %).

Measured (December 18, this machine, noise on, 348 s for the 11 missions, the MPC previewing the
time-optimal transfer over its horizon, swingdamp.control.mpc ``preview``, at 0.9 of |a| and of the
slew bound): the MPC 1.08-1.13 on all 11 points (S4 1.08, S5 1.11, 0.3 kg on 2 m 1.13), best of
LQR/MPC 1.13, MinTime 1.04-1.12 (last line 1.12), overshoot <= 2.7 %; the LQR as below (with the
preview on the full slew bound: the MPC 1.06-1.21, S5 1.21). Before that preview
(December 18, this machine, noise on, 287 s for the 11 missions, on b400404: MinTime on
S4's double-pendulum fit with a gentler feedback): MinTime 1.04-1.12 on all 11 points (last line
1.12, 0.3 kg on 1 m; S4 1.04, 0.1 kg on 2 m 1.04; overshoot <= 2.6 %); the LQR 1.13-1.46 on the
grid, 2.04 on S5, 2.46 on S4; the MPC 1.56-2.51 (velocity slow: 2.6-5.8 s); best of LQR/MPC
2.26 (S4, the MPC), 1.13-1.46 on the grid. December 17 (5dc54c3, the one-mode S4 yardstick and
MinTime at the LQR's full gain): MinTime 1.10-1.13 on 9 points, 1.19 on 0.1 kg on 2 m, 2.94 on
S4. MPC weights tried (not the plan's; MPC and MinTime flown, seed 0, 0.3 kg on 0.5 m / 0.2 kg on
1 m / 0.2 kg on 2 m): the plan's 2.09 / 2.34 / 2.35; w_du 3: 2.12 / 2.33 / 2.53; w_du 1: 2.12 /
2.27 / 2.50; w_y (6, 0, 10): 2.61 / 2.16 / 2.42 (overshoot 9-14 %); (4, 0, 5) and heavier
velocity weights: 2.25-6.39 (the swing rings).

    .venv/bin/python benchmarks/physical_limit.py                 # the whole grid (5-15 min on this shared host)
    .venv/bin/python benchmarks/physical_limit.py --points 2      # the first two points only
    .venv/bin/python benchmarks/physical_limit.py --points 0.3/2,S4   # these points only
    .venv/bin/python benchmarks/physical_limit.py --points S4 --controllers LQR,MinTime --noise-free
    .venv/bin/python benchmarks/physical_limit.py --out DIR --figures DIR   # keep flights, draw
    .venv/bin/python benchmarks/physical_limit.py --noise-free              # sensor noise off
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.sim.campaign import parse_grid, run_campaign  # noqa: E402
from swingdamp.control.physical_limit import minimum_transfer, model_modes, transfer_model, with_modes  # noqa: E402
from swingdamp.fit.model import LinearModel  # noqa: E402
from swingdamp.plan.flight_plan import load_plan  # noqa: E402
from swingdamp.report.metrics import transfer_figures  # noqa: E402
from swingdamp.sim.params import Scenario  # noqa: E402
from swingdamp.sim.scenario import load_scenario  # noqa: E402

CONTROLLERS = ("PID", "PID+ZV", "PID+ZVD", "LQR", "MPC", "MinTime")
SCORED = ("LQR", "MPC")  # the line before the last: the better of these per point
NEW = "MinTime"  # the last line: issue 26's controller of item 3
GRID = [(m, l) for m in (0.1, 0.2, 0.3) for l in (0.5, 1.0, 2.0)]


POINT_NAMES = [f"payload_mass={m:g},cable_length={l:g}" for m, l in GRID] + ["S4", "S5"]


def chosen_points(spec: str | None) -> list[str]:
    """The point names ``--points`` asks for: all without it; N, the first N; or a comma list
    of S4, S5 and grid points as MASS/LENGTH (kg/m, e.g. ``0.3/2,S4``). ValueError otherwise."""
    if not spec:
        return list(POINT_NAMES)
    if spec.strip().isdigit():
        n = int(spec)
        if n < 1:
            raise ValueError(f"--points N needs N >= 1, got {n}")
        return POINT_NAMES[:n]
    keep = []
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        if item.upper() in ("S4", "S5"):
            keep.append(item.upper())
            continue
        try:
            m, l = (float(x) for x in item.split("/"))
        except ValueError:
            raise ValueError(f"--points: {item!r} is neither S4, S5 nor MASS/LENGTH (e.g. 0.3/2)") from None
        if (m, l) not in GRID:
            raise ValueError(f"--points: {item!r} is not a grid point (masses 0.1, 0.2, 0.3 kg; lengths 0.5, 1, 2 m)")
        keep.append(f"payload_mass={m:g},cable_length={l:g}")
    return [n for n in POINT_NAMES if n in keep]


def fly(plan, out: Path, keep: list[str], noise_free: bool = False):
    """[(name, point record, folder)] of the points named in ``keep`` (:func:`chosen_points`)."""
    names = POINT_NAMES
    rows = []
    grid = [(m, l) for (m, l), n in zip(GRID, names) if n in keep]
    if grid:  # one campaign on both workers: the masses x lengths asked for, then only those kept
        masses, lengths = sorted({m for m, _ in grid}), sorted({l for _, l in grid})
        res = run_campaign(plan, quiet(Scenario(), noise_free), [parse_grid("payload_mass=" + ",".join(f"{m:g}" for m in masses)),
                                              parse_grid("cable_length=" + ",".join(f"{l:g}" for l in lengths))],
                           [0], out / "grid", workers=2, point_reports=False)
        rows += [(p["id"].rsplit(",seed", 1)[0], p, out / "grid" / p["folder"]) for p in res.points
                 if (p["params"]["payload_mass"], p["params"]["cable_length"]) in grid]
    for tag, name in (("S4", "s4_double_pendulum"), ("S5", "s5_light_vehicle")):
        if tag not in keep:
            continue
        base = quiet(load_scenario(ROOT / "scenarios" / f"{name}.toml"), noise_free)
        res = run_campaign(plan, base, [parse_grid(f"vehicle_mass={base.vehicle.mass_kg:g}")], [base.seed],
                           out / name, workers=1, point_reports=False)
        p = res.points[0]
        rows.append((tag, p, out / name / p["folder"]))
    return rows


def quiet(scenario: Scenario, noise_free: bool) -> Scenario:
    """The scenario, with its sensor noise off when ``noise_free``."""
    if not noise_free:
        return scenario
    return dataclasses.replace(scenario, noise=dataclasses.replace(scenario.noise, enabled=False))


def evaluate(plan, record: dict, folder: Path) -> dict:
    """{controller: figures of its first step, with t_star_s, transfer_time_s, transfer_ratio},
    and "_free" the T* with no swing bound, "_model" the grey box."""
    grey = LinearModel.load(folder / "model-greybox.json")
    model = transfer_model(grey)  # a double pendulum's own fit, or its further modes appended
    a_max, slew = plan.safety.max_acceleration_mps2, plan.damping.mpc.slew_mps3
    out = {}
    try:
        out["_free"] = minimum_transfer(model, 1.0, a_max, slew)
    except ValueError as exc:
        out["_free"] = exc
    for name in CONTROLLERS:
        steps = (record.get("controllers") or {}).get(name) or []
        if not steps:
            continue
        s = dict(steps[0])
        v0, v1 = 0.0, 1.0  # the plan's first step
        peak = s.get("peak_theta_deg")
        try:
            s["t_star_s"] = minimum_transfer(model, v1 - v0, a_max, slew,
                                             math.radians(peak) if peak else None, v0=v0).t_star_s
        except ValueError:
            s["t_star_s"] = math.nan  # no transfer within that swing
        for k in ("settling_s", "swing_settling_s"):
            s[k] = math.inf if s.get(k) is None else float(s[k])  # never settled: None in point.json
        s.update(transfer_figures(s["settling_s"], s["swing_settling_s"], s["t_star_s"]))
        s["swing_ratio"] = s["swing_settling_s"] / s["t_star_s"] if s["t_star_s"] > 0 else math.nan
        out[name] = s
    out["_model"] = model
    if "double_pendulum" in grey.params:  # the yardstick before the double pendulum's own fit, for comparison
        one = with_modes(grey, model_modes(grey))
        peak = (out.get(NEW) or {}).get("peak_theta_deg")
        try:
            out["_one_mode"] = (minimum_transfer(one, 1.0, a_max, slew).t_star_s,
                                minimum_transfer(one, 1.0, a_max, slew, math.radians(peak)).t_star_s if peak else math.nan)
        except ValueError:
            out["_one_mode"] = (math.nan, math.nan)
    return out


def draw(name: str, ev: dict, plan, path: Path) -> None:
    from swingdamp.control.physical_limit import limit_curve
    from swingdamp.report.figures import transfer_limit

    bounds = [math.radians(d) for d in (1.5, 2, 2.5, 3, 4, 5, 6, 8, 10, 12, 15, 20)] + [None]
    curve = limit_curve(ev["_model"], 1.0, plan.safety.max_acceleration_mps2, plan.damping.mpc.slew_mps3, bounds)
    pts = {n: [(ev[n]["peak_theta_deg"], ev[n]["transfer_time_s"])] for n in CONTROLLERS if n in ev}
    swing = {n: [(ev[n]["peak_theta_deg"], ev[n]["swing_settling_s"])] for n in CONTROLLERS if n in ev}
    fig = transfer_limit(pts, [(math.degrees(t) if math.isfinite(t) else math.inf, s) for t, s in curve],
                         title=f"{name}, first step", swing_points=swing)
    if fig is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)


def cell(x, fmt):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else (
        "never" if isinstance(x, float) and math.isinf(x) else fmt.format(x))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", help="fly only these points: N (the first N of the 9 grid points, S4, S5) "
                    "or a comma list of S4, S5, MASS/LENGTH (e.g. 0.3/2,S4)")
    ap.add_argument("--out", type=Path, help="keep the flights here (and reuse those already flown)")
    ap.add_argument("--figures", type=Path, help="draw transfer time against peak swing, one PNG per point")
    ap.add_argument("--controllers", help=f"fly only these (comma list of {', '.join(CONTROLLERS)})")
    ap.add_argument("--noise-free", action="store_true", help="the plant's sensor noise off (identification too)")
    args = ap.parse_args()
    try:
        keep = chosen_points(args.points)
    except ValueError as exc:
        ap.error(str(exc))
    plan = load_plan(ROOT / "flightplans" / "id_then_damp.toml")
    flown = CONTROLLERS
    if args.controllers:
        flown = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
        if not flown or set(flown) - set(CONTROLLERS):
            ap.error(f"--controllers: {args.controllers!r}: each must be one of {', '.join(CONTROLLERS)}")
    plan = dataclasses.replace(plan, damping=dataclasses.replace(plan.damping, controllers=flown))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        rows = fly(plan, out, keep, args.noise_free)
        wall = time.perf_counter() - t0
        print(f"limits: |a| <= {plan.safety.max_acceleration_mps2:g} m/s^2, slew <= {plan.damping.mpc.slew_mps3:g} "
              f"m/s^3; first step 0 -> 1 m/s; per controller: transfer time (s) / peak swing (deg) / "
              f"T* at that swing (s) / ratio [swing settling alone / T*]")
        print(f"{'point':32} {'T* free':>8}  " + "  ".join(f"{n:>31}" for n in CONTROLLERS))
        worst = worst_swing = worst_new = worst_new_overshoot = 0.0
        notes = []
        for name, rec, folder in rows:
            if not str(rec.get("status", "")).startswith("ok") or not (folder / "model-greybox.json").is_file():
                print(f"{name:32} {rec.get('status')}")
                worst = worst_new = math.inf
                continue
            ev = evaluate(plan, rec, folder)
            free = ev["_free"]
            cells = []
            for n in CONTROLLERS:
                s = ev.get(n)
                cells.append("-" if s is None else
                             f"{cell(s['transfer_time_s'], '{:.2f}')}/{s['peak_theta_deg']:.1f}/"
                             f"{cell(s['t_star_s'], '{:.2f}')}/{cell(s['transfer_ratio'], '{:.2f}')} "
                             f"[{cell(s['swing_ratio'], '{:.2f}')}]")
            print(f"{name:32} {cell(getattr(free, 't_star_s', math.nan), '{:.2f}'):>8}  "
                  + "  ".join(f"{c:>31}" for c in cells))
            if "_one_mode" in ev:
                notes.append(f"{name}: T* on the first mode's grey box with the further modes appended (not the double "
                             f"pendulum's fit): {cell(ev['_one_mode'][0], '{:.2f}')} s free, "
                             f"{cell(ev['_one_mode'][1], '{:.2f}')} s at {NEW}'s swing")
            ratios = [ev[n]["transfer_ratio"] for n in SCORED if n in ev and not math.isnan(ev[n]["transfer_ratio"])]
            worst = max(worst, min(ratios) if ratios else math.inf)
            new = ev.get(NEW)
            worst_new = max(worst_new, new["transfer_ratio"] if new and not math.isnan(new["transfer_ratio"])
                            else math.inf)
            worst_new_overshoot = max(worst_new_overshoot, new["overshoot"] if new else math.inf)
            sw = [ev[n]["swing_ratio"] for n in SCORED if n in ev and not math.isnan(ev[n]["swing_ratio"])]
            worst_swing = max(worst_swing, min(sw) if sw else math.inf)
            if args.figures:
                draw(name, ev, plan, args.figures / (name.replace("=", "-").replace(",", "_") + ".png"))
        for note in notes:
            print(note)
        print(f"{len(rows)} missions in {wall:.0f} s; worst swing settling alone to T* (best of LQR/MPC per point): "
              f"{worst_swing:.2f}")
        print(f"{NEW}: worst overshoot {worst_new_overshoot:.1%}")
        print(f"best of {'/'.join(SCORED)}, worst ratio to the physical limit: {worst:.2f}")
        print(f"worst ratio to the physical limit: {worst_new:.2f}")


if __name__ == "__main__":
    main()
