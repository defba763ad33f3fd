"""The ``swingdamp`` command line: demo, fly, sim."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


def find_plan(name: str) -> Path:
    """A plan path as given, or one of the shipped plans by file name."""
    p = Path(name)
    if p.exists():
        return p
    for base in (Path.cwd() / "flightplans", REPO / "flightplans"):
        if (base / name).exists():
            return base / name
    return p


class ProgressPrinter:
    """Prints a line when the step changes and every ``every_s`` of vehicle time."""

    def __init__(self, out=sys.stdout, every_s: float = 5.0):
        self.out = out
        self.every = every_s
        self.last_step = None
        self.last_t = -math.inf

    def __call__(self, p) -> None:
        if p.step == self.last_step and p.t_s - self.last_t < self.every:
            return
        self.last_step, self.last_t = p.step, p.t_s
        step = f"step {p.step:>2}/{p.steps}" if p.step else "settling  "
        print(f"[{p.stage}] t={p.t_s:6.1f} s  {step}  v_sp N {p.v_sp[0]:+5.2f} E {p.v_sp[1]:+5.2f} m/s  "
              f"v N {p.velocity[0]:+5.2f} E {p.velocity[1]:+5.2f}  swing N {p.swing_deg[0]:+5.1f} "
              f"E {p.swing_deg[1]:+5.1f} deg", file=self.out, flush=True)


def fit_for_damping(plan, id_log_path: Path, out_dir: Path, say) -> dict:
    """Fit the models the plan's controllers need from the identification log."""
    from companion.ident.pipeline import fit_logs
    from companion.logs import read_log

    log = read_log(id_log_path)
    d = plan.damping
    models = {}
    if "MPC" in d.controllers:
        m, s = fit_logs([log], d.mpc.model, d.axis)
        models["delay"] = m
        m.save(out_dir / f"model-{d.mpc.model}.json")
        say(f"fitted {d.mpc.model}: q = {s['q']}, p = {s['p']}, test NMAE {s['nmae']:.4f}")
    if "LQR" in d.controllers:
        m, s = fit_logs([log], d.lqr.model, d.axis)
        models["physical"] = m
        m.save(out_dir / f"model-{d.lqr.model}.json")
        say(f"fitted {d.lqr.model}: m_p = {s['payload_mass']:.3f} kg, l = {s['cable_length']:.3f} m, "
            f"test NMAE {s['nmae']:.4f}")
    return models


async def fly(plan, out_dir: Path, scenario: dict | None = None, quiet: bool = False,
              models: dict | None = None) -> dict:
    """Connect and fly the plan's stages (identification, fit, damping); returns the summary
    (``status`` "ok" or the failure)."""
    from companion.control.factory import ModelMissing, build_controller, swing_period_of
    from companion.ident.signals import IdentificationError
    from companion.link import open_link
    from companion.logs import FlightLogWriter
    from companion.report.metrics import format_table
    from companion.stages.common import SafetyAbort, UserAbort
    from companion.stages.damping import fly_damping
    from companion.stages.identification import fly_identification
    from companion.vehicle import LinkLost, MavlinkVehicle, NoHeartbeat, VehicleError

    say = (lambda m: None) if quiet else (lambda m: print(f"swingdamp: {m}", flush=True))
    printer = (lambda p: None) if quiet else ProgressPrinter()
    abort = asyncio.Event()
    loop = asyncio.get_running_loop()
    interrupts = 0

    def on_sigint():
        nonlocal interrupts
        interrupts += 1
        if interrupts == 1:
            print("\nswingdamp: Ctrl-C: holding, then landing (Ctrl-C again to quit at once)", flush=True)
            abort.set()
        else:
            main_task.cancel()
    main_task = asyncio.current_task()
    loop.add_signal_handler(signal.SIGINT, on_sigint)
    loop.add_signal_handler(signal.SIGTERM, on_sigint)
    summary = {"status": "ok", "log": None, "rows": 0, "plan": plan.name}
    writer = None
    models = dict(models or {})
    out_dir.mkdir(parents=True, exist_ok=True)
    link = await open_link(plan.connection)
    vehicle = MavlinkVehicle(link, payload_vector=plan.payload_vector, sample_time_s=plan.sample_time_s)
    vehicle.on_link_lost = lambda reason: print(f"swingdamp: LINK LOST: {reason}; stopped commanding, asked for "
                                                f"Hold", file=sys.stderr, flush=True)
    meta = {"ts": plan.sample_time_s, "plan": plan.as_dict(), "scenario": scenario, "connection": plan.connection}
    try:
        async with vehicle:
            say(f"waiting for the autopilot on {link.description}")
            await vehicle.connect(plan.heartbeat_timeout_s)
            say(f"connected to system {vehicle.state.sysid} in {vehicle.state.mode_name}, "
                f"vehicle time {vehicle.state.t_s:.1f} s")
            if plan.identification is not None and not (plan.damping is not None and models):
                path = out_dir / "identification.csv"
                writer = FlightLogWriter(path, {**meta, "stage": "identification"})
                summary["log"] = str(path)
                result = await fly_identification(vehicle, plan, writer, progress=printer, report=say, abort=abort)
                summary["rows"] = writer.rows
                writer.close(status="ok")
                writer = None
                summary.update(result)
            if plan.damping is not None:
                if not models:
                    say("fitting the models from the identification flight")
                    # in a worker thread: the event loop keeps reading telemetry meanwhile (the
                    # watchdog would otherwise see a stale link)
                    models = await loop.run_in_executor(None, fit_for_damping, plan, Path(summary["log"]),
                                                        out_dir, say)
                controllers = [(name, build_controller(name, models, plan)) for name in plan.damping.controllers]
                results = await fly_damping(vehicle, plan, controllers, out_dir, meta, progress=printer, report=say,
                                            abort=abort, swing_period_s=swing_period_of(models))
                summary["damping"] = results
                first = {name: (r["steps"][0] if r["steps"] else {}) for name, r in results.items()}
                summary["controllers"] = first
                if not quiet:
                    print("\nfirst step, figures of merit (DESIGN.md section 8):")
                    print(format_table(first), flush=True)
    except UserAbort as exc:
        summary["status"] = f"interrupted: {exc}"
    except (SafetyAbort, LinkLost, NoHeartbeat, VehicleError, ConnectionError, ModelMissing,
            IdentificationError) as exc:
        summary["status"] = f"failed: {exc}"
    finally:
        loop.remove_signal_handler(signal.SIGINT)
        loop.remove_signal_handler(signal.SIGTERM)
        if writer is not None:
            summary["rows"] = writer.rows
            writer.close(status=summary["status"])
    return summary


def _print_summary(summary: dict, as_json: bool) -> None:
    print()
    print(f"status : {summary['status']}")
    if summary.get("log"):
        print(f"log    : {summary['log']} ({summary['rows']} rows)")
    for key in ("steps", "flown_s", "peak_swing_deg"):
        if key in summary:
            v = summary[key]
            print(f"{key:7}: {v:.1f}" if isinstance(v, float) else f"{key:7}: {v}")
    for name, r in summary.get("damping", {}).items():
        print(f"{name:7}: {r['log']} ({r['rows']} rows)")
    if as_json:
        print(json.dumps(json_clean(summary), default=str))


def json_clean(o):
    """Strict JSON: non-finite floats become null (for swing settling, null means "never")."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: json_clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_clean(v) for v in o]
    return o


def _exit_code(status: str) -> int:
    if status == "ok":
        return EXIT_OK
    return EXIT_INTERRUPTED if status.startswith("interrupted") else EXIT_FAILED


def _load_plan_with_overrides(args):
    from companion.link import ConnectionStringError, parse_connection
    from companion.plans import PlanError, load_plan, parse_payload_source

    plan = load_plan(find_plan(args.plan))
    changes = {}
    if args.connect:
        try:
            parse_connection(args.connect)
        except ConnectionStringError as exc:
            raise PlanError(f"--connect: {exc}") from None
        changes["connection"] = args.connect
    if args.payload_angles:
        changes["payload_angles"] = parse_payload_source(args.payload_angles, "--payload-angles")
    if plan.identification is None and plan.damping is None:
        raise PlanError(f"{plan.source}: the plan has neither [identification] nor [damping]; nothing to fly")
    if plan.damping is not None and plan.identification is None and not getattr(args, "model", None):
        raise PlanError(f"{plan.source}: a damping-only plan needs --model (fitted models to fly with)")
    return dataclasses.replace(plan, **changes)


def _load_models(paths) -> dict:
    from companion.ident.model import LinearModel

    models = {}
    for p in paths or []:
        m = LinearModel.load(p)
        models[m.kind] = m
    return models


def _cmd_fly(args: argparse.Namespace) -> int:
    from companion.ident.model import ModelFileError
    from companion.plans import PlanError

    try:
        plan = _load_plan_with_overrides(args)
        models = _load_models(args.model)
    except (PlanError, ModelFileError) as exc:
        print(f"swingdamp fly: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    summary = asyncio.run(fly(plan, Path(args.out), models=models))
    _print_summary(summary, args.json)
    return _exit_code(summary["status"])


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cmd_demo(args: argparse.Namespace) -> int:
    """Start the built-in plant as a process and fly the identification plan against it."""
    from companion.plans import PlanError

    args.connect = None
    args.model = None
    try:
        plan = _load_plan_with_overrides(args)
    except PlanError as exc:
        print(f"swingdamp demo: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    client_port, sim_port = free_udp_port(), free_udp_port()
    plan = dataclasses.replace(plan, connection=f"udpin://127.0.0.1:{client_port}")
    sim_cmd = [sys.executable, "-m", "sim", "--speed", str(args.speed), "--bind", f"127.0.0.1:{sim_port}",
               "--target", f"127.0.0.1:{client_port}"]
    if args.scenario:
        sim_cmd += ["--scenario", args.scenario]
    if args.payload_mass is not None:
        sim_cmd += ["--payload-mass", str(args.payload_mass)]
    if args.cable_length is not None:
        sim_cmd += ["--cable-length", str(args.cable_length)]
    out = Path(args.out or f"runs/demo-{time.strftime('%Y%m%d-%H%M%S')}")
    print(f"swingdamp demo: starting the built-in plant at {args.speed:g}x real time, then flying "
          f"{plan.source} against it over MAVLink/UDP; logs go to {out}/", flush=True)
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    sim = subprocess.Popen(sim_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        banner = sim.stdout.readline().strip()
        if "listening" not in banner:
            print(f"swingdamp demo: the plant did not start: {banner} {sim.stderr.read()}", file=sys.stderr)
            return EXIT_FAILED
        print(banner, flush=True)
        summary = asyncio.run(fly(plan, out, scenario={"command": sim_cmd[2:], "banner": banner}))
    finally:
        if sim.poll() is None:
            sim.send_signal(signal.SIGTERM)
        try:
            sim.wait(10)
        except subprocess.TimeoutExpired:
            sim.kill()
    _print_summary(summary, args.json)
    return _exit_code(summary["status"])


def _cmd_fit(args: argparse.Namespace) -> int:
    from companion.ident.model import ModelFileError
    from companion.ident.physical import Airframe
    from companion.ident.pipeline import fit_logs
    from companion.ident.signals import IdentificationError
    from companion.logs import LogFormatError, read_log

    try:
        logs = [read_log(p) for p in args.logs]
        print(f"swingdamp fit: {args.method} on {len(logs)} log(s), axis {args.axis}, "
              f"{sum(len(x) for x in logs)} rows", flush=True)
        model, summary = fit_logs(logs, args.method, args.axis, q=args.q, p=args.p,
                                  payload_mass_kg=args.payload_mass, airframe=Airframe(mass_kg=args.vehicle_mass),
                                  budget_s=args.budget)
    except (LogFormatError, IdentificationError, ModelFileError, ValueError) as exc:
        print(f"swingdamp fit: {exc}", file=sys.stderr)
        if args.json:
            print(json.dumps({"status": f"failed: {exc}", "method": args.method, "axis": args.axis}))
        return EXIT_BAD_INPUT
    if args.out:
        model.save(args.out)
        summary["model"] = str(args.out)
    _print_fit(summary)
    if args.json:
        summary["status"] = "ok"
        if not args.table:
            summary.pop("search", None)
        print(json.dumps(json_clean(summary), default=float))
    return EXIT_OK


def _print_fit(s: dict) -> None:
    print(f"method       : {s['method']} (axis {s['axis']})")
    if "q" in s:
        print(f"delays q     : {s['q']}, rank p: {s['p']}")
    if "search" in s:
        srch = s["search"]
        note = "" if srch["complete"] else " (stopped by the time budget)"
        print(f"search       : {len(srch['table'])} (q, p) pairs in {srch['seconds']:.1f} s{note}; best validation "
              f"NMAE {srch['validation_nmae']:.4f}")
    if "cable_length" in s:
        print(f"payload mass : {s['payload_mass']:.3f} kg")
        print(f"cable length : {s['cable_length']:.3f} m (swing {s['swing_frequency_hz']:.3f} Hz)")
    per = ", ".join(f"{v:.4f}" for v in s["nmae_outputs"])
    print(f"test NMAE    : {s['nmae']:.4f} (per output: {per})")
    print(f"free-run MAE : {', '.join(f'{v:.4f}' for v in s['freerun_mae'])} (v m/s, theta rad)")
    if "model" in s:
        print(f"model        : {s['model']}")


def _cmd_sim(args: argparse.Namespace) -> int:
    from sim.serve import main as serve

    return serve(args.sim_args, prog="swingdamp sim")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swingdamp", description="Identify and damp a suspended payload's "
                                                                   "swing on a PX4 multirotor.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="start the built-in plant and fly the identification plan against it")
    demo.add_argument("--plan", default="id_then_damp.toml",
                      help="flight plan (default: flightplans/id_then_damp.toml)")
    demo.add_argument("--scenario", help="plant scenario TOML (default: Honeybee, 0.2 kg on 1 m)")
    demo.add_argument("--payload-mass", type=float, help="payload mass override (kg)")
    demo.add_argument("--cable-length", type=float, help="cable length override (m)")
    demo.add_argument("--speed", type=float, default=10.0, help="plant speed factor (default 10)")
    demo.add_argument("--out", help="output folder (default runs/demo-<time>)")
    demo.add_argument("--payload-angles", help="override the plan's payload-angle source")
    demo.add_argument("--json", action="store_true", help="print one JSON summary as the last line")
    demo.set_defaults(func=_cmd_demo)

    fl = sub.add_parser("fly", help="fly a plan against a PX4 autopilot (or `swingdamp sim`)")
    fl.add_argument("--plan", required=True, help="flight plan TOML (or a name in flightplans/)")
    fl.add_argument("--connect", help="connection string, e.g. udpin://0.0.0.0:14540 (default: the plan's)")
    fl.add_argument("--out", required=True, help="folder for the flight log")
    fl.add_argument("--payload-angles", help="none | debug_vect:NAME (overrides the plan)")
    fl.add_argument("--model", action="append", help="fitted model JSON for the damping flights (repeatable: "
                                                     "a delay model for the MPC, a physical one for the LQR)")
    fl.add_argument("--json", action="store_true", help="print one JSON summary as the last line")
    fl.set_defaults(func=_cmd_fly)

    fit = sub.add_parser("fit", help="fit a model to flight logs (ours, the real-flight CSV format, or ULog)")
    fit.add_argument("logs", nargs="+", help="flight logs")
    fit.add_argument("--method", choices=["dmdc", "havok", "whitebox", "greybox"], default="dmdc")
    fit.add_argument("--axis", choices=["N", "E"], default="N")
    fit.add_argument("--q", type=int, help="delays (default: searched on validation data)")
    fit.add_argument("--p", type=int, help="SVD rank (default: searched on validation data)")
    fit.add_argument("--budget", type=float, default=10.0, help="time budget of the (q, p) search in s")
    fit.add_argument("--payload-mass", type=float, help="known payload mass (kg), for logs without thrust")
    fit.add_argument("--vehicle-mass", type=float, default=0.796, help="m_Q the white box assumes (kg)")
    fit.add_argument("--out", help="write the model JSON here")
    fit.add_argument("--table", action="store_true", help="include the (q, p) search table in --json output")
    fit.add_argument("--json", action="store_true", help="print one JSON summary as the last line")
    fit.set_defaults(func=_cmd_fit)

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
