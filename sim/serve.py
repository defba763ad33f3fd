"""``python -m sim`` / ``swingdamp sim``: serve the plant over MAVLink/UDP like PX4 SITL."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import sys

from sim.endpoint import DEFAULT_BIND, DEFAULT_TARGET, SimEndpoint, parse_hostport
from sim.params import Scenario
from sim.plant import Plant
from mavsign import read_key_file
from sim.scenario import ScenarioError, load_scenario, with_overrides


def build_parser(prog: str = "python -m sim") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__)
    ap.add_argument("--scenario", help="scenario TOML file (default: built-in defaults)")
    ap.add_argument("--payload-mass", type=float, metavar="KG", help="override the payload mass")
    ap.add_argument("--cable-length", type=float, metavar="M", help="override the cable length")
    ap.add_argument("--wind", metavar="N,E,D", help="constant wind (m/s, NED), e.g. 2,0,0")
    ap.add_argument("--seed", type=int, help="override the scenario's seed")
    ap.add_argument("--speed", type=float, default=1.0, help="vehicle time per wall time (default 1)")
    ap.add_argument("--bind", default=f"{DEFAULT_BIND[0]}:{DEFAULT_BIND[1]}", help="UDP address to listen on")
    ap.add_argument("--target", default=f"{DEFAULT_TARGET[0]}:{DEFAULT_TARGET[1]}",
                    help="where to send until a peer talks to us")
    ap.add_argument("--duration", type=float, metavar="S", help="stop after this much vehicle time")
    ap.add_argument("--signing-key-file", metavar="FILE",
                    help="MAVLink 2 signing key (64 hex digits, or a passphrase hashed with SHA-256), as PX4 "
                         "keeps it on its SD card: every frame is signed and unsigned ones are ignored")
    ap.add_argument("--px4-sitl", action="store_true",
                    help="be real PX4 SITL's external simulator instead of our own autopilot: listen on TCP 4560 "
                         "for PX4's simulator_mavlink (airframe none_iris), in lockstep")
    ap.add_argument("--px4-dir", metavar="DIR", default=os.environ.get("PX4_SITL_DIR"),
                    help="with --px4-sitl: start PX4 SITL from this PX4 tree (build/px4_sitl_default; default "
                         "$PX4_SITL_DIR) and stop it at the end")
    ap.add_argument("--fly", metavar="PLAN", help="with --px4-sitl: also fly this plan with the companion "
                                                  "(swingdamp fly, udpin://0.0.0.0:14540), then stop everything")
    ap.add_argument("--out", metavar="DIR", help="with --fly: the mission's run folder (default runs/px4-sitl-<time>)")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="log more (-v info, -vv debug)")
    return ap


def _scenario(args) -> Scenario:
    s = load_scenario(args.scenario) if args.scenario else Scenario()
    wind = None
    if args.wind:
        parts = args.wind.split(",")
        if len(parts) != 3:
            raise ScenarioError(f"--wind: expected N,E,D in m/s, got {args.wind!r}")
        try:
            wind = tuple(float(v) for v in parts)
        except ValueError:
            raise ScenarioError(f"--wind: expected three numbers, got {args.wind!r}") from None
    return with_overrides(s, payload_mass_kg=args.payload_mass, cable_length_m=args.cable_length,
                          wind_mps=wind, seed=args.seed)


async def _serve(endpoint: SimEndpoint, duration: float | None) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, endpoint.stop)
    await endpoint.run(duration)


def main(argv: list[str] | None = None, prog: str = "python -m sim") -> int:
    args = build_parser(prog).parse_args(argv)
    logging.basicConfig(level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s", stream=sys.stderr)
    try:
        scenario = _scenario(args)
        bind = parse_hostport(args.bind, "--bind")
        target = parse_hostport(args.target, "--target")
        if not args.speed > 0:
            raise ValueError(f"--speed: must be > 0, got {args.speed}")
        key = read_key_file(args.signing_key_file) if args.signing_key_file else None
    except (ScenarioError, ValueError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    if args.px4_sitl:
        return _serve_px4_sitl(scenario, args, prog)
    if args.fly or args.out:
        print(f"{prog}: --fly and --out go with --px4-sitl", file=sys.stderr)
        return 2
    try:
        plant = Plant(scenario)
        plant.warm_up()
        endpoint = SimEndpoint(plant, bind=bind, target=target, speed=args.speed, signing_key=key)
    except OSError as exc:
        print(f"{prog}: cannot listen on {args.bind}: {exc.strerror}", file=sys.stderr)
        return 1
    print(endpoint.banner(), flush=True)
    try:
        asyncio.run(_serve(endpoint, args.duration))
    finally:
        endpoint.close()
    st = endpoint.stats
    print(f"swingdamp sim: stopped at vehicle time {endpoint.plant.time_s:.2f} s "
          f"({st.datagrams_in} datagrams in, {st.datagrams_out} out, max lag {st.max_lag_s:.3f} s)", flush=True)
    return 0


async def _fly_companion(plan: str, out: str | None, say) -> int:
    """The companion's mission against the PX4 SITL just started (its output passes through)."""
    import time as _time

    out = out or f"runs/px4-sitl-{_time.strftime('%Y%m%d-%H%M%S')}"
    say(f"flying {plan} with the companion; run folder {out}")
    proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "companion.cli", "fly", "--plan", plan,
                                                "--connect", "udpin://0.0.0.0:14540", "--out", out)
    return await proc.wait()


def _serve_px4_sitl(scenario: Scenario, args, prog: str) -> int:
    """The plant as PX4 SITL's simulator; with --px4-dir PX4 itself is started (and stopped) too."""
    import tempfile

    from sim.px4_sitl import LockstepStats, Px4SitlError, serve_px4, start_px4, stop

    proc = None
    stats = LockstepStats()
    say = lambda m: print(f"{prog}: {m}", flush=True)  # noqa: E731
    try:
        if args.px4_dir:
            work = tempfile.mkdtemp(prefix="swingdamp-px4-")
            proc = start_px4(args.px4_dir, work, scenario, speed=args.speed)
            say(f"started PX4 SITL (pid {proc.pid}) in {work}; its log: {work}/px4.log")

        async def run():
            ev = asyncio.Event()
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, ev.set)
            serve = asyncio.create_task(serve_px4(scenario, say=say, stop=ev, stats=stats, speed=args.speed))
            if args.duration:
                loop.call_later(args.duration, ev.set)
            if args.fly:
                rc = await _fly_companion(args.fly, args.out, say)
                say(f"the mission ended with exit code {rc}")
                ev.set()
            await serve
        asyncio.run(run())
    except (Px4SitlError, ConnectionError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"{prog}: cannot serve PX4 SITL: {exc.strerror or exc}", file=sys.stderr)
        return 1
    finally:
        if proc is not None:
            stop(proc)
    say(f"stopped after {stats.steps} lockstep steps ({stats.answered} answered by PX4)")
    return 0
