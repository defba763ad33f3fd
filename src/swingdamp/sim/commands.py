"""The command line's commands that fly or serve the built-in plant: ``swingdamp demo`` (the
plant as its own process over MAVLink/UDP, or in this process in lockstep), ``swingdamp campaign``
(the mission in lockstep over a grid of scenarios) and ``swingdamp sim`` (the plant served alone).
They sit on the plant's side so that the product never imports it; :mod:`swingdamp.cli` parses
their arguments and calls them."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import sys
import time
from pathlib import Path

from swingdamp.cli import (EXIT_BAD_INPUT, EXIT_FAILED, BadInput, link_vehicle, load_plan_with_overrides,
                           print_summary, find_plan, fly, output_folder, signing_key_of)


def _demo_scenario(args):
    from swingdamp.sim.params import Scenario
    from swingdamp.sim.scenario import load_scenario, with_overrides

    s = load_scenario(args.scenario) if args.scenario else Scenario()
    return with_overrides(s, payload_mass_kg=args.payload_mass, cable_length_m=args.cable_length, seed=args.seed)


def _demo_autopilot(plan, args):
    """The plan for a plant speaking ``--autopilot``: an ArduPilot plant has no DEBUG_VECT, so a
    plan reading one takes its payload's own position (system 2, as ArduPilot SITL's payload)."""
    if args.autopilot == "ardupilot" and plan.payload_angles.vector is not None and not args.payload_angles:
        print("swingdamp demo: the ArduPilot plant has no DEBUG_VECT: the swing comes from its payload's own "
              "position (--payload-angles position:2)", flush=True)
        from swingdamp.plan.flight_plan import PayloadAngles
        plan = dataclasses.replace(plan, payload_angles=PayloadAngles(sysid=2))
    return plan


def cmd_demo(args: argparse.Namespace) -> int:
    """Fly the demo plan against the built-in plant: as its own process over MAVLink/UDP (the
    product's real path), or in this process in lockstep (deterministic, no sockets)."""
    from swingdamp.plan.flight_plan import PlanError
    from swingdamp.sim.scenario import ScenarioError

    args.connect = None
    args.model = None
    try:
        plan = _demo_autopilot(load_plan_with_overrides(args), args)
        scenario = _demo_scenario(args)
        out = output_folder(args.out or f"runs/demo-{time.strftime('%Y%m%d-%H%M%S')}")
        key = signing_key_of(plan)
        if args.speed is not None and not 0 < args.speed <= 1000:
            raise PlanError(f"--speed {args.speed:g}: the plant's speed factor must be above 0 (1 = real time)")
    except (PlanError, ScenarioError) as exc:
        print(f"swingdamp demo: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    meta = {"scenario": dataclasses.asdict(scenario)}
    if args.plant == "inprocess":
        print(f"swingdamp demo: flying {plan.source} against the built-in plant in this process, in lockstep; "
              f"logs go to {out}/", flush=True)
        from swingdamp.sim.lockstep import lockstep_vehicle

        async def make():
            return lockstep_vehicle(plan, scenario, signing_key=key, autopilot=args.autopilot)
        try:
            result = asyncio.run(fly(make, plan, out, meta={**meta, "plant": "lockstep"}))
        except BadInput as exc:
            print(f"swingdamp demo: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
    else:
        try:
            result = _demo_over_udp(args, plan, out, meta)
        except BadInput as exc:
            print(f"swingdamp demo: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        if result is None:
            return EXIT_FAILED
    print_summary(result, args.json)
    return result.exit_code


def _demo_speed(args) -> float | None:
    """``--speed`` if given, else what this machine sustains (:mod:`swingdamp.sim.demo_speed`),
    said with the reason; None (and said why) when it cannot keep up even at 1x."""
    from swingdamp.sim.demo_speed import measure_cost, measure_lateness, pick_speed

    if args.speed is not None:
        return args.speed
    print("swingdamp demo: measuring what this machine sustains (the plant and the companion in lockstep for a "
          "few seconds of vehicle time)", flush=True)
    choice = pick_speed(measure_cost(args.seed), measure_lateness())
    if not choice.feasible:
        print(f"swingdamp demo: {choice.reason}; not flying (--plant inprocess flies it in lockstep, or force a "
              f"speed with --speed)", file=sys.stderr)
        return None
    print(f"swingdamp demo: {choice.reason} (--speed overrides)", flush=True)
    return choice.speed


def _demo_over_udp(args, plan, out: Path, meta: dict):
    from swingdamp.sim.process import SimProcess, free_udp_port

    speed = _demo_speed(args)
    if speed is None:
        return None
    args.speed = speed

    client_port = free_udp_port()
    plan = dataclasses.replace(plan, connection=f"udpin://127.0.0.1:{client_port}")
    sim_args = ["--seed", str(args.seed)] if args.seed is not None else []
    sim_args += ["--autopilot", args.autopilot]
    if plan.signing_key_file:  # the plant holds the same key, as a PX4 with it on its SD card
        sim_args += ["--signing-key-file", plan.signing_key_file]
    if args.scenario:
        sim_args += ["--scenario", args.scenario]
    if args.payload_mass is not None:
        sim_args += ["--payload-mass", str(args.payload_mass)]
    if args.cable_length is not None:
        sim_args += ["--cable-length", str(args.cable_length)]
    print(f"swingdamp demo: starting the built-in plant at {args.speed:g}x real time, then flying "
          f"{plan.source} against it over MAVLink/UDP; logs go to {out}/", flush=True)
    try:
        sim = SimProcess(client_port, *sim_args, speed=args.speed)
    except RuntimeError as exc:
        print(f"swingdamp demo: {exc}", file=sys.stderr)
        return None
    with sim:
        print(sim.banner, flush=True)
        return asyncio.run(fly(link_vehicle(plan), plan, out, meta={**meta, "plant": "udp", "speed": args.speed,
                                                                     "command": sim.command[2:],
                                                                     "banner": sim.banner}))


def cmd_campaign(args: argparse.Namespace) -> int:
    """The whole mission in lockstep for every grid point (and seed), locally or on Dask."""
    from swingdamp.sim.campaign import CampaignError, parse_grid, run_campaign
    from swingdamp.mission import json_clean
    from swingdamp.plan.flight_plan import PlanError, load_plan
    from swingdamp.sim.params import Scenario
    from swingdamp.sim.scenario import ScenarioError, load_scenario

    try:
        plan = load_plan(find_plan(args.plan))
        base = load_scenario(args.scenario) if args.scenario else Scenario()
        axes = [parse_grid(g) for g in args.grid or []]
        if not axes:
            raise CampaignError("give at least one --grid NAME=V1,V2,... (e.g. --grid payload_mass=0.1,0.2,0.3)")
        if args.seeds < 1:
            raise CampaignError(f"--seeds {args.seeds}: at least 1")
        if args.workers < 1:
            raise CampaignError(f"--workers {args.workers}: at least 1")
        out = output_folder(args.out or f"runs/campaign-{time.strftime('%Y%m%d-%H%M%S')}")
        seeds = range(base.seed, base.seed + args.seeds)
        result = run_campaign(plan, base, axes, seeds, out, workers=args.workers, dask=args.dask,
                              point_reports=not args.no_point_reports,
                              say=lambda m: print(f"swingdamp {m}", flush=True))
    except (PlanError, ScenarioError, CampaignError) as exc:
        print(f"swingdamp campaign: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print()
    print(f"status : {result.status}")
    print(f"points : {len(result.points)} ({result.flown} flown in {result.seconds:.0f} s, {result.reused} resumed)")
    print(f"results: {out / 'campaign.csv'}, {out / 'campaign.json'}")
    print(f"report : {result.report}")
    if args.json:
        print(json.dumps(json_clean(result.summary()), default=str))
    return result.exit_code


def cmd_sim(args: argparse.Namespace) -> int:
    from swingdamp.sim.serve import main as serve

    return serve(args.sim_args, prog="swingdamp sim")
