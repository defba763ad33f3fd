"""The ``swingdamp`` command line."""

from __future__ import annotations

import argparse
import json
import math
import sys


def _cmd_demo(args: argparse.Namespace) -> int:
    from sim.plant import Plant
    from sim.scenario import ScenarioError, load_scenario, with_overrides
    from sim.scripted import fly_velocity_steps, swing_settling_time
    from sim.params import Scenario

    try:
        scenario = load_scenario(args.scenario) if args.scenario else Scenario()
        scenario = with_overrides(scenario, payload_mass_kg=args.payload_mass, cable_length_m=args.cable_length)
    except ScenarioError as exc:
        print(f"swingdamp demo: {exc}", file=sys.stderr)
        return 2
    p = scenario.payload
    print("swingdamp demo: the companion's MAVLink flight is not built yet, so this runs a scripted")
    print("flight of the built-in plant in-process: takeoff, 1 m/s North velocity steps under the")
    print(f"autopilot's own PID, land. Payload {p.kind.name.lower()}, m_p = {p.mass_kg} kg, l = {p.cable_length_m} m.")
    plant = Plant(scenario)
    steps = [(1.0, 15.0), (0.0, 15.0), (-1.0, 15.0), (0.0, 15.0)]
    rec = fly_velocity_steps(plant, steps, progress=print)
    rows = []
    t_step = rec.t[0]
    for v_n, dwell in steps:
        seg = [(t, v, th) for t, v, th in zip(rec.t, rec.v_n, rec.theta_n) if t_step <= t < t_step + dwell]
        ts_, vs, ths = zip(*seg)
        peak = max(abs(th - ths[-1]) for th in ths)
        settle = swing_settling_time(list(ts_), list(ths), t_step, math.radians(1.0))
        rows.append({"v_sp": v_n, "peak_swing_deg": math.degrees(peak), "swing_settling_s": settle,
                     "v_end": vs[-1]})
        t_step += dwell
    print()
    print(f"{'step v_N':>9} {'peak swing':>11} {'swing < 1 deg after':>20} {'v at end':>9}")
    for r in rows:
        settle = "never" if math.isinf(r["swing_settling_s"]) else f"{r['swing_settling_s']:.1f} s"
        print(f"{r['v_sp']:>+7.1f} m/s {r['peak_swing_deg']:>8.1f} deg {settle:>20} {r['v_end']:>7.2f} m/s")
    if args.json:
        print(json.dumps({"status": "ok", "steps": rows, "vehicle_time_s": plant.time_s},
                         default=lambda o: None if isinstance(o, float) and math.isinf(o) else o))
    return 0


def _cmd_sim(args: argparse.Namespace) -> int:
    from sim.serve import main as serve

    return serve(args.sim_args, prog="swingdamp sim")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swingdamp", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="fly the built-in plant end to end")
    demo.add_argument("--scenario", help="scenario TOML file (defaults: Honeybee, 0.2 kg on 1 m)")
    demo.add_argument("--payload-mass", type=float, help="payload mass override (kg)")
    demo.add_argument("--cable-length", type=float, help="cable length override (m)")
    demo.add_argument("--json", action="store_true", help="print one JSON summary as the last line")
    demo.set_defaults(func=_cmd_demo)
    sim = sub.add_parser("sim", help="serve the built-in plant over MAVLink/UDP like PX4 SITL",
                         add_help=False, prefix_chars="\0")
    sim.add_argument("sim_args", nargs=argparse.REMAINDER, help="see `swingdamp sim --help`")
    sim.set_defaults(func=_cmd_sim)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
