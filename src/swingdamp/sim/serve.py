"""``python -m swingdamp.sim`` / ``swingdamp sim``: serve the plant over MAVLink like PX4 SITL: UDP 14580 for
the companion (sending to 14540), a ground-station link on UDP 18570 (sending to 14550), and on
request a TCP server (--tcp) and a serial port (--serial) for the companion."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import sys

from swingdamp.sim.endpoint import (DEFAULT_BIND, DEFAULT_GCS_BIND, DEFAULT_GCS_TARGET, DEFAULT_TARGET, SimEndpoint,
                          parse_hostport)
from swingdamp.sim.params import Scenario
from swingdamp.sim.plant import Plant
from swingdamp._mavsign import read_key_file
from swingdamp.sim.scenario import ScenarioError, load_scenario, with_overrides


def build_parser(prog: str = "python -m swingdamp.sim") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__)
    ap.add_argument("--scenario", help="scenario TOML file (default: built-in defaults)")
    ap.add_argument("--payload-mass", type=float, metavar="KG", help="override the payload mass")
    ap.add_argument("--cable-length", type=float, metavar="M", help="override the cable length")
    ap.add_argument("--wind", metavar="N,E,D", help="constant wind (m/s, NED), e.g. 2,0,0")
    ap.add_argument("--seed", type=int, help="override the scenario's seed")
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4",
                    help="the autopilot the plant speaks as (default px4; ardupilot: ArduPilot Copter's modes, GUIDED "
                         "and its slung payload as MAVLink system 2, src/swingdamp/sim/ardupilot.py)")
    ap.add_argument("--speed", type=float, default=1.0, help="vehicle time per wall time (default 1)")
    ap.add_argument("--bind", default=f"{DEFAULT_BIND[0]}:{DEFAULT_BIND[1]}", help="UDP address to listen on")
    ap.add_argument("--target", default=f"{DEFAULT_TARGET[0]}:{DEFAULT_TARGET[1]}",
                    help="where to send until a peer talks to us")
    ap.add_argument("--no-udp", action="store_true",
                    help="no UDP link for the companion (serve --tcp or --serial only)")
    ap.add_argument("--tcp", metavar="HOST:PORT",
                    help="also serve a TCP server there for the companion (tcpout://HOST:PORT; one client at a "
                         "time, a new one replaces it)")
    ap.add_argument("--serial", metavar="PATH[:BAUD]",
                    help="also serve a serial port, e.g. /dev/ttyUSB0:921600 or one end of a socat pair; pty[:BAUD] "
                         "makes a pseudo-terminal and names its path (default baud 921600, PX4's TELEM2). The plant "
                         "sends at most baud/10 bytes per second of vehicle time, and scales its streams to PX4's "
                         "data rate on it (baud/20 unless --serial-rate) as PX4 does")
    ap.add_argument("--serial-rate", type=float, metavar="B/S", help="PX4's MAV_<n>_RATE for the serial port "
                                                                     "(default 0: baud/20)")
    ap.add_argument("--gcs-port", type=int, metavar="PORT",
                    help=f"the ground-station link's UDP port (default {DEFAULT_GCS_BIND[1]}, as PX4 SITL); it sends "
                         f"to --gcs-target")
    ap.add_argument("--gcs-target", default=f"{DEFAULT_GCS_TARGET[0]}:{DEFAULT_GCS_TARGET[1]}", metavar="HOST:PORT",
                    help="where the ground-station link sends until a GCS talks to it")
    ap.add_argument("--no-gcs", action="store_true", help="no ground-station link")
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


def main(argv: list[str] | None = None, prog: str = "python -m swingdamp.sim") -> int:
    args = build_parser(prog).parse_args(argv)
    logging.basicConfig(level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s", stream=sys.stderr)
    try:
        scenario = _scenario(args)
        bind = parse_hostport(args.bind, "--bind")
        target = parse_hostport(args.target, "--target")
        tcp = parse_hostport(args.tcp, "--tcp") if args.tcp else None
        gcs_target = parse_hostport(args.gcs_target, "--gcs-target")
        if args.serial is not None:
            from swingdamp.sim.stream_endpoint import parse_serial

            parse_serial(args.serial)
        if args.gcs_port is not None and not 0 <= args.gcs_port <= 65535:
            raise ValueError(f"--gcs-port: expected a port, got {args.gcs_port}")
        if args.serial_rate is not None and not args.serial_rate > 0:
            raise ValueError(f"--serial-rate: must be > 0 B/s, got {args.serial_rate:g}")
        if args.no_udp and tcp is None and args.serial is None:
            raise ValueError("--no-udp: give --tcp or --serial (the companion needs a link)")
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
    plant = Plant(scenario, autopilot=args.autopilot)
    plant.warm_up()
    links = dict(udp=not args.no_udp, tcp=tcp, serial=args.serial, serial_data_rate=args.serial_rate)
    gcs = None if args.no_gcs else ((DEFAULT_GCS_BIND[0], args.gcs_port if args.gcs_port is not None
                                     else DEFAULT_GCS_BIND[1]), gcs_target)
    try:
        try:
            endpoint = SimEndpoint(plant, bind=bind, target=target, speed=args.speed, signing_key=key, gcs=gcs,
                                   **links)
        except OSError:
            if gcs is None or args.gcs_port is not None or not _busy(gcs[0]):
                raise
            # PX4 SITL's GCS port is taken (another plant or a PX4 SITL): go on without it
            print(f"{prog}: ground-station port {gcs[0][1]} is in use (another swingdamp sim or PX4 SITL?): serving "
                  f"without a ground-station link (--gcs-port PORT for another, --no-gcs to silence this)",
                  file=sys.stderr, flush=True)
            endpoint = SimEndpoint(plant, bind=bind, target=target, speed=args.speed, signing_key=key, **links)
    except ConnectionError as exc:  # a serial port that cannot be opened: its own line
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"{prog}: {_which(exc, args, bind, tcp, gcs)}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(endpoint.banner(), flush=True)
    try:
        asyncio.run(_serve(endpoint, args.duration))
    finally:
        endpoint.close()
    st = endpoint.stats
    extra = "".join(f"; {name}: {_link_stats(name, ls)}" for name, ls in st.links.items() if name != "udp")
    print(f"swingdamp sim: stopped at vehicle time {endpoint.plant.time_s:.2f} s "
          f"({st.datagrams_in} datagrams in, {st.datagrams_out} out, max lag {st.max_lag_s:.3f} s{extra})", flush=True)
    tk = endpoint.plant.autopilot.takeover
    if tk is not None:  # what the companion still sent once the takeover was visible to it (commands, setpoints)
        proto = endpoint.protocol
        sent = dict(proto.after_takeover_notice)
        late = f" (the latest {proto.after_notice_latest_s:.3f} s after it)" if sent else ""
        print(f"swingdamp sim: taken over at vehicle time {tk.t_s:.2f} s ({tk.kind.value}, now {tk.mode.name}); after the "
              f"takeover was shown the companion sent: {sent or 'nothing'}{late}", flush=True)
    return 0


def _busy(addr) -> bool:
    """True when UDP ``addr`` cannot be bound (in use)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(addr)
        except OSError:
            return True
    return False


def _which(exc: OSError, args, bind, tcp, gcs) -> str:
    """Which address an OSError while opening the links was about (probed again, cheaply)."""
    import socket

    probes = [(f"cannot listen on udp {args.bind}", socket.SOCK_DGRAM, bind)] if not args.no_udp else []
    if tcp is not None:
        probes.append((f"cannot listen on tcp {args.tcp}", socket.SOCK_STREAM, tcp))
    if gcs is not None:
        probes.append((f"cannot listen on the ground-station port udp {gcs[0][0]}:{gcs[0][1]}", socket.SOCK_DGRAM,
                       gcs[0]))
    for what, kind, addr in probes:
        with socket.socket(socket.AF_INET, kind) as s:
            if kind == socket.SOCK_STREAM:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(addr)
            except OSError:
                return what
    return "cannot open the links"


def _link_stats(name: str, s) -> str:
    out = f"{s.frames_out} frames out"
    if name == "serial":
        out += (f", {s.dropped} dropped (TX buffer full), {s.thinned} thinned (rate multiplier >= "
                f"{s.min_rate_mult:.2f}), "
                f"{s.overrun_bytes} bytes not read by the other end")
    elif name == "tcp":
        out += f", {s.clients} client(s)"
    return out


async def _fly_companion(plan: str, out: str | None, say) -> int:
    """The companion's mission against the PX4 SITL just started (its output passes through)."""
    import time as _time

    out = out or f"runs/px4-sitl-{_time.strftime('%Y%m%d-%H%M%S')}"
    say(f"flying {plan} with the companion; run folder {out}")
    proc = await asyncio.create_subprocess_exec(sys.executable, "-m", "swingdamp.cli", "fly", "--plan", plan,
                                                "--connect", "udpin://0.0.0.0:14540", "--out", out)
    return await proc.wait()


def _serve_px4_sitl(scenario: Scenario, args, prog: str) -> int:
    """The plant as PX4 SITL's simulator; with --px4-dir PX4 itself is started (and stopped) too."""
    import tempfile

    from swingdamp.sim.px4_sitl import LockstepStats, Px4SitlError, serve_px4, start_px4, stop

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
