"""Input shaping against the LQR and the MPC (issue 15): are the model-based controllers worth
their complexity over the practitioner's first try?

In lockstep with sensor noise on:
1. S1 (0.3 kg on 2 m): the whole id_then_damp mission with PID, PID+ZV, PID+ZVD, LQR and MPC.
2. The shapers tuned 20 % low and 20 % high (``damping.shaper_frequency_scale`` 0.8, 1.2), flown
   with the models of run 1.
3. S3 (a 2 m/s wind step 8 s into the first step): each controller in a damping-only flight of
   its own (so that each meets the gust), with the models of run 1.
Swing settling in periods of the identified swing, residual swing RMS and velocity rise time
on the first step. Last line: ``LQR/MPC beat both shapers: yes|no`` (on S3 and at +-20 %).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]  # the checkout's swingdamp first, and tests/ as a package

from swingdamp.fit.model import LinearModel  # noqa: E402
from swingdamp.sim.lockstep import run_lockstep  # noqa: E402
from swingdamp.plan.flight_plan import load_plan  # noqa: E402
from swingdamp.sim.scenario import load_scenario  # noqa: E402

ALL = ("PID", "PID+ZV", "PID+ZVD", "LQR", "MPC")
SHAPERS = ("PID+ZV", "PID+ZVD")


def plan(controllers, scale=1.0, identify=True):
    p = load_plan(ROOT / "flightplans" / "id_then_damp.toml")
    d = dataclasses.replace(p.damping, controllers=tuple(controllers), shaper_frequency_scale=scale,
                            steps=(p.damping.steps[0], p.damping.steps[2]))
    return dataclasses.replace(p, damping=d, identification=p.identification if identify else None)


def first(result, name, key):
    steps = next((r.steps for r in result.damping if r.name == name), [])
    if not steps:
        return math.nan
    v = steps[0].get(key)
    return math.inf if v is None else v


def row(label, values):
    print(f"{label:34}" + "".join(f"{v:>10.2f}" if math.isfinite(v) else f"{'never':>10}" for v in values),
          flush=True)


def main() -> None:
    s1 = load_scenario(ROOT / "scenarios" / "s1_simple_payload.toml")
    s3 = load_scenario(ROOT / "scenarios" / "s3_wind_step.toml")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = run_lockstep(plan(ALL), s1, tmp / "s1", report=False)
        print(f"S1 mission: {base.status_text}; shapers tuned to "
              + ", ".join(f"{n} f_d {base.designs[n]['f_d_hz']:.3f} Hz, zeta {base.designs[n]['zeta']:.3f}"
                          for n in SHAPERS), flush=True)
        models = {m.kind: m for m in (LinearModel.load(f) for f in sorted((tmp / "s1").glob("model-*.json")))}
        print(f"{'first step, S1':34}" + "".join(f"{n:>10}" for n in ALL))
        row("  swing settling (periods)", [first(base, n, "swing_periods") for n in ALL])
        row("  residual swing RMS (deg)", [first(base, n, "residual_swing_rms_deg") for n in ALL])
        row("  peak swing (deg)", [first(base, n, "peak_theta_deg") for n in ALL])
        row("  velocity rise 10-90 % (s)", [first(base, n, "rise_time_s") for n in ALL])
        row("  velocity 2 % settling (s)", [first(base, n, "settling_s") for n in ALL])
        shaped = []  # the shapers' swing settling where LQR and MPC must beat them
        for scale in (0.8, 1.2):
            r = run_lockstep(plan(SHAPERS, scale, identify=False), s1, tmp / f"s1-{scale}", models=models,
                             report=False)
            vals = [first(r, n, "swing_periods") for n in SHAPERS]
            row(f"  shapers at {scale:g} x f (periods)", vals)
            shaped.append(("S1 at %g x f" % scale, min(vals), {n: first(base, n, "swing_periods") for n in
                                                              ("LQR", "MPC")}))
        s3_vals = []
        for name in ALL:
            r = run_lockstep(plan([name], identify=False), s3, tmp / f"s3-{name}", models=models, report=False)
            s3_vals.append(first(r, name, "swing_periods"))
        print(f"{'first step, S3 (wind step)':34}" + "".join(f"{n:>10}" for n in ALL))
        row("  swing settling (periods)", s3_vals)
        shaped.append(("S3", min(s3_vals[1:3]), {"LQR": s3_vals[3], "MPC": s3_vals[4]}))
        for name in ("LQR", "MPC"):
            lost = [f"{where} ({own[name]:.2f} vs {best:.2f})" for where, best, own in shaped if not own[name] < best]
            print(f"{name} beats both shapers: " + ("yes" if not lost else "no, not on " + ", ".join(lost)))
        beaten = all(own[n] < best for _, best, own in shaped for n in ("LQR", "MPC"))
        print(f"LQR/MPC beat both shapers: {'yes' if beaten else 'no'}")


if __name__ == "__main__":
    main()
