"""The ``swingdamp`` command line: demo, fly, fit, sim. It parses arguments and prints; the run
itself is :mod:`swingdamp.mission`."""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import os
import signal
import sys
from pathlib import Path

from swingdamp.events import Console, Observers

REPO = Path(__file__).resolve().parents[2]  # src/swingdamp/cli.py: the checkout (its flightplans/)
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def find_plan(name: str) -> Path:
    """A plan path as given, or one of the shipped plans by file name."""
    p = Path(name)
    if p.exists():
        return p
    for base in (Path.cwd() / "flightplans", REPO / "flightplans"):
        if (base / name).exists():
            return base / name
    return p


async def fly(vehicle_factory, plan, out_dir: Path, meta: dict | None = None, quiet: bool = False,
              models: dict | None = None, report: bool = True):
    """Run the mission with Ctrl-C wired to a hold-then-land abort (twice: quit at once), the
    plan's MQTT bridge (if any) publishing it and taking its commands, and its Foxglove live view
    and ``run.mcap`` (:mod:`swingdamp.telemetry.live_view`, fed the flight logs' rows as they are written).
    ``vehicle_factory`` is a coroutine function returning the (not yet entered) vehicle. The live
    view is started before the factory is called (a client may connect in between)."""
    from swingdamp.telemetry.live_view import LiveView, LiveViewError
    from swingdamp.logs import ROW_SINK

    fox = plan.foxglove_settings()
    if not fox.serving and not fox.mcap:
        return await _fly(vehicle_factory, plan, out_dir, meta, quiet, models, None, report)
    live = LiveView(fox, out_dir, ts_s=plan.sample_time_s)
    try:
        await live.start()
    except LiveViewError as exc:
        raise BadInput(str(exc)) from None
    token = ROW_SINK.set(live)
    try:
        if live.url is not None and not quiet:
            print(f"swingdamp: Foxglove live view on {live.url} (Foxglove: Open connection -> Foxglove WebSocket; "
                  f"layout docs/foxglove-layout.json)", flush=True)
        result = await _fly(vehicle_factory, plan, out_dir, meta, quiet, models, live, report)
        result.live = live
        return result
    finally:
        ROW_SINK.reset(token)
        await live.stop()  # the last messages (the final status) reach the clients first


async def _fly(vehicle_factory, plan, out_dir: Path, meta, quiet, models, live, report=True):
    from swingdamp.mission import json_clean, run_mission
    from swingdamp.telemetry.mqtt import MqttBridge
    from swingdamp.flights.common import AbortRequest

    console = Console(quiet)
    local = Observers(console, live)  # the terminal and the live view; the MQTT bridge joins them below
    abort, pause = AbortRequest(), asyncio.Event()
    loop = asyncio.get_running_loop()
    main_task = asyncio.current_task()
    interrupts = 0

    def on_sigint():
        nonlocal interrupts
        interrupts += 1
        if interrupts == 1:
            print("\nswingdamp: Ctrl-C: holding, then landing (Ctrl-C again to quit at once)", flush=True)
            abort.request("stopped by the pilot (Ctrl-C)")
        else:
            main_task.cancel()
    loop.add_signal_handler(signal.SIGINT, on_sigint)
    loop.add_signal_handler(signal.SIGTERM, on_sigint)
    settings = plan.mqtt_settings()
    try:
        if settings is None:
            vehicle = await vehicle_factory()
            _clock_to(live, vehicle)
            return await run_mission(vehicle, plan, out_dir, models=models, meta=meta, events=local,
                                     abort=abort, pause=pause, report=report)
        local.say(f"publishing to MQTT {settings.redacted_url()} under {settings.prefix}/ (commands on "
                  f"{settings.prefix}/cmd)")
        async with MqttBridge(settings, abort=abort, pause=pause, warn=lambda m: print(f"swingdamp: {m}",
                                                                                       file=sys.stderr,
                                                                                       flush=True)) as bridge:
            vehicle = await vehicle_factory()
            _clock_to(live, vehicle)
            result = await run_mission(vehicle, plan, out_dir, models=models, meta=meta,
                                       events=Observers(local, bridge), abort=abort, pause=pause,
                                       report=report)
            bridge.result(json_clean({**result.summary(), "mqtt": {"published": bridge.published,
                                                                     "dropped": bridge.dropped,
                                                                     "connects": bridge.connects}}))
            result.mqtt = bridge
            return result
    finally:
        loop.remove_signal_handler(signal.SIGINT)
        loop.remove_signal_handler(signal.SIGTERM)


def _clock_to(live, vehicle) -> None:
    """The live view's events stamped with the vehicle's time (its latest telemetry), and its
    state's ``armed`` the session's."""
    if live is not None:
        live.clock = lambda: vehicle.telemetry.state.t_s
        live.armed = lambda: vehicle.telemetry.state.armed


def print_summary(result, as_json: bool) -> None:
    """A mission's result as the command line prints it (``fly``, ``demo``): the step figures'
    table, the run folder, the loop's figures; with ``as_json`` one JSON line last."""
    from swingdamp.mission import json_clean
    from swingdamp.report.metrics import format_table

    if result.controllers:
        print("\nfirst step, figures of merit (DESIGN.md section 8):")
        print(format_table(result.controllers), flush=True)
    print()
    print(f"status : {result.status_text}")
    if result.log:
        print(f"log    : {result.log} ({result.rows} rows)")
    if result.identification is not None:
        i = result.identification
        print(f"steps  : {i.steps}")
        print(f"flown_s: {i.flown_s:.1f}")
        print(f"peak swing: {i.peak_swing_deg:.1f} deg")
    for r in result.damping:
        print(f"{r.name:7}: {r.log} ({r.rows} rows)")
    if result.report:
        print(f"report : {result.report}")
    if result.loop:
        from swingdamp.loop_monitor import format_loop_line

        print(f"loop   : {format_loop_line(result.loop)}")
    bridge = getattr(result, "mqtt", None)
    if bridge is not None:
        print(f"mqtt   : {bridge.published} messages published, {bridge.dropped} dropped, "
              f"{bridge.connects} connection(s)")
    live = getattr(result, "live", None)
    if live is not None:
        where = f" on {live.url}" if live.url else ""
        mcap = f"; {live.mcap_path}" if live.mcap_path is not None else ""
        drops = f" ({live.dropped} dropped by the live queue)" if live.dropped else ""
        print(f"foxglove: {sum(live.published.values())} messages on {sum(1 for n in live.published.values() if n)} "
              f"channels{where}{mcap}"
              f"{drops}")
    if as_json:
        print(json.dumps(json_clean(result.summary()), default=str))


def load_plan_with_overrides(args):
    """The plan named by ``args.plan`` with the command line's overrides (connection, payload
    angles, autopilot, signing key, MQTT, Foxglove) applied and checked; PlanError in one line."""
    from swingdamp.link.transports import ConnectionStringError, parse_connection
    from swingdamp.plan.flight_plan import PayloadAngles, PlanError, load_plan, needs_models, not_flyable

    plan = load_plan(find_plan(args.plan))
    changes = {}
    if args.connect:
        try:
            parse_connection(args.connect)
        except ConnectionStringError as exc:
            raise PlanError(f"--connect: {exc}") from None
        changes["connection"] = args.connect
    if args.payload_angles:
        changes["payload_angles"] = PayloadAngles.parse(args.payload_angles, "--payload-angles")
    if getattr(args, "plan_autopilot", None):
        changes["autopilot"] = args.plan_autopilot
    if getattr(args, "signing_key_file", None):
        changes["signing_key_file"] = args.signing_key_file
    if getattr(args, "mqtt", None):
        from swingdamp.telemetry.mqtt import MqttUrlError, parse_mqtt_url
        try:
            parse_mqtt_url(args.mqtt, vehicle_id=plan.mqtt.vehicle_id)
        except MqttUrlError as exc:
            raise PlanError(f"--mqtt: {exc}") from None
        changes["mqtt"] = dataclasses.replace(plan.mqtt, url=args.mqtt)
    if getattr(args, "foxglove", None) is not None:
        from swingdamp.telemetry.live_view import LiveViewError, parse_listen
        try:
            parse_listen(args.foxglove)
        except LiveViewError as exc:
            raise PlanError(f"--foxglove: {exc}") from None
        changes["foxglove"] = dataclasses.replace(plan.foxglove, listen=args.foxglove)
    plan = dataclasses.replace(plan, **changes)
    reason = not_flyable(plan)
    if reason is not None:
        raise PlanError(f"{plan.source}: {reason}")
    if plan.damping is not None and plan.identification is None and not getattr(args, "model", None) \
            and needs_models(plan):
        raise PlanError(f"{plan.source}: a damping-only plan needs --model (fitted models to fly with)")
    return plan


def _load_models(paths):
    """``--model`` files as a :class:`swingdamp.fit.model_set.ModelSet` (at most one per kind and axis)."""
    from swingdamp.fit.model_set import DuplicateModel, ModelSet
    from swingdamp.plan.flight_plan import PlanError

    try:
        return ModelSet.load(paths or [])
    except DuplicateModel as exc:
        raise PlanError(str(exc)) from None


class BadInput(Exception):
    """Bad input found while starting (an address that cannot be opened): one line, exit 2."""


def link_vehicle(plan):
    """A coroutine function returning the (not yet entered) LinkVehicle on the plan's connection."""
    from swingdamp.link.transports import open_link
    from swingdamp.link.vehicle import LinkVehicle

    key = signing_key_of(plan)

    async def make():
        try:
            link = await open_link(plan.connection)
        except (ConnectionError, OSError) as exc:
            raise BadInput(f"--connect / connection.url: {exc}") from None
        return LinkVehicle(link, payload_vector=plan.payload_angles.vector, sample_time_s=plan.sample_time_s,
                           signing_key=key, provision_signing=plan.provision_signing,
                           imu_swing=plan.payload_angles.estimated)
    return make


def signing_key_of(plan) -> bytes | None:
    """The plan's MAVLink 2 signing key (read from its file), or None; PlanError if unreadable."""
    from swingdamp.plan.flight_plan import PlanError
    from swingdamp._mavsign import KeyFileError, read_key_file

    if not plan.signing_key_file:
        return None
    try:
        return read_key_file(plan.signing_key_file)
    except KeyFileError as exc:
        raise PlanError(str(exc)) from None


def output_folder(path: str | Path) -> Path:
    """The output folder, created if need be; refused (PlanError) when it cannot hold logs."""
    from swingdamp.plan.flight_plan import PlanError

    out = Path(path)
    if out.exists() and not out.is_dir():
        raise PlanError(f"--out {out}: is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".swingdamp-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise PlanError(f"--out {out}: cannot write there: {exc.strerror}") from None
    return out


def _cmd_fly(args: argparse.Namespace) -> int:
    from swingdamp.fit.model import ModelFileError
    from swingdamp.plan.flight_plan import PlanError

    try:
        plan = load_plan_with_overrides(args)
        models = _load_models(args.model)
        out = output_folder(args.out)
        factory = link_vehicle(plan)
    except (PlanError, ModelFileError) as exc:
        print(f"swingdamp fly: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    meta = {"connection": plan.connection}
    try:
        result = asyncio.run(fly(factory, plan, out, meta=meta, models=models))
    except BadInput as exc:
        print(f"swingdamp fly: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print_summary(result, args.json)
    return result.exit_code


def _cmd_fit(args: argparse.Namespace) -> int:
    from swingdamp.fit.model import ModelFileError
    from swingdamp.fit.physical import Airframe
    from swingdamp.fit.pipeline import fit_logs
    from swingdamp.fit.signals import IdentificationError
    from swingdamp.logs import LogFormatError, read_log
    from swingdamp.plan.flight_plan import DEFAULT_SAMPLE_TIME_S
    from swingdamp.mission import json_clean

    try:
        logs = [read_log(p, ts=DEFAULT_SAMPLE_TIME_S) for p in args.logs]  # a ULog on the plan default's grid
        print(f"swingdamp fit: {args.method} on {len(logs)} log(s), axis {args.axis}, "
              f"{sum(len(x) for x in logs)} rows, protocol {args.protocol}", flush=True)
        kw = dict(q=args.q, p=args.p, payload_mass_kg=args.payload_mass, airframe=Airframe(mass_kg=args.vehicle_mass),
                  max_points=args.search_points, stabilise=args.stabilise, protocol=args.protocol,
                  disturbance=args.disturbance)
        if args.axis == "both":
            return _fit_both(args, logs, kw)
        model, summary = fit_logs(logs, args.method, args.axis, **kw)
    except (LogFormatError, IdentificationError, ModelFileError, ValueError) as exc:
        print(f"swingdamp fit: {exc}", file=sys.stderr)
        if args.json:
            print(json.dumps({"status": f"failed: {exc}", "method": args.method, "axis": args.axis}))
        return EXIT_BAD_INPUT
    if args.out:
        try:
            model.save(args.out)
        except OSError as exc:
            print(f"swingdamp fit: --out {args.out}: cannot write the model: {exc.strerror}", file=sys.stderr)
            return EXIT_BAD_INPUT
    path = str(args.out) if args.out else None
    _print_fit(summary, path)
    if args.json:
        print(json.dumps(json_clean({**_fit_json(summary, path, args.table), "status": "ok"}), default=float))
    return EXIT_OK


def _fit_both(args: argparse.Namespace, logs: list, kw: dict) -> int:
    """``fit --axis both``: a model per axis (``--out FILE`` writes FILE_N.json and FILE_E.json)
    and the two axes compared (swing frequency, NMAE)."""
    from swingdamp.fit.pipeline import fit_both_axes
    from swingdamp.mission import json_clean

    models, summary = fit_both_axes(logs, args.method, **kw)
    paths = {}
    for axis, model in models.items():
        s = summary.axes[axis]
        if args.out:
            out = Path(args.out)
            path = out.with_name(f"{out.stem}_{axis}{out.suffix or '.json'}")
            try:
                model.save(path)
            except OSError as exc:
                print(f"swingdamp fit: --out {path}: cannot write the model: {exc.strerror}", file=sys.stderr)
                return EXIT_BAD_INPUT
            paths[axis] = str(path)
        _print_fit(s, paths.get(axis))
        print(f"swing mode   : {s.swing_frequency_hz:.3f} Hz, damping ratio {s.swing_damping_ratio:.3f}")
        print()
    c = summary.comparison
    print(f"both axes    : swing frequencies {c['swing_frequency_difference']:.1%} apart (target <= "
          f"{c['targets']['swing_frequency_difference']:.0%}); NMAE {c['worse_axis']} / other "
          f"{c['nmae_ratio']:.2f} (target <= {c['targets']['nmae_ratio']:g})")
    if args.json:
        axes = {a: _fit_json(s, paths.get(a), args.table) for a, s in summary.axes.items()}
        out = {**summary.as_dict(), "axes": axes, "status": "ok"}
        print(json.dumps(json_clean(out), default=float))
    return EXIT_OK


def _fit_json(s, model: str | None, table: bool) -> dict:
    """A fit's summary in ``fit --json``: with the model file written, the search's table only with ``--table``."""
    out = (s if table else dataclasses.replace(s, search=None)).as_dict()
    if model is not None:
        out["model"] = model
    return out


def _print_fit(s, model: str | None = None) -> None:
    """A :class:`swingdamp.fit.summary.FitSummary` as ``swingdamp fit`` prints it, and the model file written."""
    print(f"method       : {s.method} (axis {s.axis})")
    if s.filled_samples:
        print(f"gaps         : {s.filled_samples} missing samples interpolated")
    if s.truncated_rows:
        print(f"truncated    : {s.truncated_rows} row cut mid-way (the log was not closed) was dropped")
    for imu in s.sensorless or []:
        print(f"no angles    : swing angles estimated from the accelerometer: cable {imu['cable_length']:.3f} m "
              f"(swing {imu['swing_frequency_hz']:.3f} Hz), m_p/m_Q {imu['mass_ratio']:.3f}")
    if s.log_swing_hz:
        print("logs' swing  : " + ", ".join(f"{f:.3f} Hz" for f in s.log_swing_hz) + " (one payload)")
    if s.q is not None:
        print(f"delays q     : {s.q}, rank p: {s.p}")
    if s.search is not None:
        srch = s.search
        note = "" if srch["complete"] else " (stopped by --search-points)"
        print(f"search       : {len(srch['table'])} (q, p) pairs in {srch['seconds']:.1f} s{note}; best validation "
              f"NMAE {srch['validation_nmae']:.4f}")
    if s.physical:
        ratio = (f", m_p/m_Q {s.mass_ratio:.3f} from {s.mass_ratio_source or 'the swing'}"
                 if s.mass_ratio is not None else "")
        print(f"vehicle mass : {s.vehicle_mass:.3f} kg (configured {s.configured_vehicle_mass:g}{ratio})")
        print(f"payload mass : {s.payload_mass:.3f} kg")
        for warning in (s.mass_warning, s.mode_warning):
            if warning is not None:
                print(f"warning      : {warning}")
        print(f"cable length : {s.cable_length:.3f} m (swing {s.swing_frequency_hz:.3f} Hz)")
    per = ", ".join(f"{v:.4f}" for v in s.nmae_outputs)
    where = ("in sample: the first 50 s of the training data (the thesis author's protocol and error)"
             if s.protocol == "thesis" else "held out: the last 40 % of each log")
    if s.protocol_options is not None:
        o = s.protocol_options
        print(f"protocol     : thesis (its author's code): angle {o['angle_unit']}; smoothing {o['smoothing']}; "
              f"train {o['training']}; test {o['test']}; input offset {o['input_offset']}; output offset "
              f"{o['output_offset']}; normaliser {o['normaliser']}; {o['regressor']}; error {o['error']}; "
              f"{o['selection']}")
    if s.disturbance_fit is not None:
        print(f"disturbance  : {s.disturbance_fit}")
    print(f"test NMAE    : {s.nmae:.4f} (per output: {per}; {where})")
    if s.horizon_nmae is not None:
        per = ", ".join(f"{v:.4f}" for v in s.horizon_nmae_outputs)
        print(f"MPC-horizon  : {s.horizon_nmae:.4f} (per output: {per}; predictions over the MPC's horizon "
              f"from its Kalman filter's estimate of state and disturbance)")
    print(f"free-run MAE : {', '.join(f'{v:.4f}' for v in s.freerun_mae)} (v m/s, theta rad)")
    rho = s.spectral_radius
    print(f"spectral rad.: {rho:.4f}" + ("  (above 1: the model is unstable; the MPC refuses it: fit with "
                                         "--stabilise)" if rho > 1.0 else ""))
    if s.stabilised is not None:
        st = s.stabilised
        print(f"stabilised   : spectral radius {st.spectral_radius_before:.4f} -> {rho:.4f}, test NMAE "
              f"{st.nmae_before:.4f} -> {st.nmae_after:.4f} ({st.how})")
    if model is not None:
        print(f"model        : {model}")


def _cmd_report(args: argparse.Namespace) -> int:
    from swingdamp.report.html import write_report
    from swingdamp.report.run import RunFolderError

    try:
        path = write_report(args.run_dir, say=(lambda m: None) if args.quiet else (lambda m: print(m, flush=True)))
    except RunFolderError as exc:
        print(f"swingdamp report: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"report : {path}")
    return EXIT_OK


def _cmd_export(args: argparse.Namespace) -> int:
    from swingdamp.telemetry.mcap_export import ExportError, export_run

    try:
        path, counts = export_run(args.run_dir, out=args.out, force=args.force)
    except ExportError as exc:
        print(f"swingdamp export: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"mcap   : {path} ({', '.join(f'{t} {n}' for t, n in counts.items())})")
    return EXIT_OK


def _plant_command(name: str):
    """A command that flies or serves the built-in plant (demo, campaign, sim): it lives on the
    plant's side, :mod:`swingdamp.sim.commands`, imported only when that command runs (the one
    import of the plant from the product's entry point; docs/architecture.md)."""
    def run(args: argparse.Namespace) -> int:
        from swingdamp.sim import commands

        return getattr(commands, name)(args)
    return run


def _add_side_channel_options(parser: argparse.ArgumentParser) -> None:
    """``--mqtt`` and ``--foxglove``, the same on every command that flies."""
    parser.add_argument("--mqtt", metavar="URL", help="publish telemetry/status/events/result and take commands "
                        "(abort, pause, resume) over MQTT: mqtt://[user:pass@]host[:port] or mqtts://... "
                        "(overrides the plan's [mqtt] url)")
    parser.add_argument("--foxglove", metavar="[HOST:]PORT", help="serve the flight live to Foxglove over WebSocket on "
                        "[HOST:]PORT (host default 127.0.0.1, port 0: any free port; overrides the plan's [foxglove] "
                        "listen); every run is also recorded as run.mcap beside the CSVs")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swingdamp", description="Identify and damp a suspended payload's "
                                                                   "swing on a PX4 multirotor.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="fly identification, fit and damping against the built-in plant")
    demo.add_argument("--plan", default="id_then_damp.toml",
                      help="flight plan (default: flightplans/id_then_damp.toml)")
    demo.add_argument("--scenario", help="plant scenario TOML (default: Honeybee, 0.2 kg on 1 m)")
    demo.add_argument("--payload-mass", type=float, help="payload mass override (kg)")
    demo.add_argument("--cable-length", type=float, help="cable length override (m)")
    demo.add_argument("--speed", type=float, default=None,
                      help="plant speed factor over UDP (default: what this machine sustains, measured first; "
                           "at most 10)")
    demo.add_argument("--plant", choices=["udp", "inprocess"], default="udp",
                      help="udp: the plant as its own process over MAVLink/UDP (default); inprocess: in this "
                           "process in lockstep (deterministic, as fast as the machine allows)")
    demo.add_argument("--seed", type=int, help="the plant's random seed (noise, wind)")
    demo.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4",
                      help="the autopilot the plant speaks as (ardupilot: Copter's modes and GUIDED, its payload as "
                           "MAVLink system 2; the plan's autopilot 'auto' follows the HEARTBEAT)")
    demo.add_argument("--out", help="output folder (default runs/demo-<time>)")
    demo.add_argument("--payload-angles", help="override the plan's payload-angle source")
    demo.add_argument("--json", action="store_true", help="print one JSON summary as the last line")
    demo.add_argument("--signing-key-file", metavar="FILE", help="fly with MAVLink 2 signing: the plant and the "
                      "companion both hold this key (64 hex digits or a passphrase)")
    _add_side_channel_options(demo)
    demo.set_defaults(func=_plant_command("cmd_demo"))

    fl = sub.add_parser("fly", help="fly a plan against a PX4 autopilot (or `swingdamp sim`)")
    fl.add_argument("--plan", required=True, help="flight plan TOML (or a name in flightplans/)")
    fl.add_argument("--connect", help="connection string, e.g. udpin://0.0.0.0:14540, tcpout://HOST:PORT or "
                                      "serial:///dev/ttyAMA0:921600 (default: the plan's)")
    fl.add_argument("--out", required=True, help="folder for the flight log")
    fl.add_argument("--payload-angles", help="none | debug_vect:NAME | estimated | estimated+debug_vect:NAME "
                                             "| position:SYSID (overrides the plan)")
    fl.add_argument("--autopilot", dest="plan_autopilot", choices=["auto", "px4", "ardupilot"],
                    help="the autopilot's dialect (overrides the plan's flight.autopilot; auto: from its HEARTBEAT)")
    fl.add_argument("--model", action="append", help="fitted model JSON for the damping flights (repeatable: "
                                                     "a delay model for the MPC, a physical one for the LQR; one "
                                                     "per axis to fly each axis on its own)")
    fl.add_argument("--json", action="store_true", help="print one JSON summary as the last line")
    fl.add_argument("--signing-key-file", metavar="FILE", help="MAVLink 2 signing key file (64 hex digits or a "
                    "passphrase); overrides the plan's connection.signing_key_file. Never the key itself")
    _add_side_channel_options(fl)
    fl.set_defaults(func=_cmd_fly)

    fit = sub.add_parser("fit", help="fit a model to flight logs (ours, the real-flight CSV format, or ULog)")
    fit.add_argument("logs", nargs="+", help="flight logs")
    fit.add_argument("--method", choices=["dmdc", "havok", "whitebox", "greybox"], default="dmdc")
    fit.add_argument("--axis", choices=["N", "E", "both"], default="N",
                     help="the axis to fit; both: a model per axis (--out FILE writes FILE_N.json, FILE_E.json) "
                          "and the axes' swing frequency and NMAE compared")
    fit.add_argument("--q", type=int, help="delays (default: searched on validation data)")
    fit.add_argument("--p", type=int, help="SVD rank (default: searched on validation data)")
    fit.add_argument("--search-points", type=int, help="try at most this many (q, p) pairs (default: the whole "
                                                        "grid; a count, never a time, so fits are reproducible)")
    fit.add_argument("--stabilise", action="store_true", help="contract an unstable DMDc/HAVOK model's "
                     "eigenvalues onto the unit circle (the MPC refuses unstable models); reports the NMAE cost")
    fit.add_argument("--protocol", choices=["split", "thesis"], default="split",
                     help="split (default): train on each log's first 60 %%, test on the rest (held out); "
                          "thesis: the thesis author's in-sample protocol as his code runs it, on one log (angle "
                          "in degrees, the whole record smoothed, train the first 120 s, test the first 50 s, "
                          "his error and (q, p) sweep q 50-120, p 2..q), to compare with his figures")
    fit.add_argument("--disturbance", action="store_true",
                     help="the fit for flights in wind: an unknown input offset per few-second window (DMDc, the grey "
                          "box) and (q, p) chosen by the MPC's horizon NMAE (DMDc, HAVOK); split protocol only")
    fit.add_argument("--payload-mass", type=float, help="known payload mass (kg), for logs without thrust")
    fit.add_argument("--vehicle-mass", type=float, default=0.796, help="the configured m_Q (kg): used when the log "
                     "has no attitude; otherwise both masses come from the flight and a disagreement is reported")
    fit.add_argument("--out", help="write the model JSON here")
    fit.add_argument("--table", action="store_true", help="include the (q, p) search table in --json output")
    fit.add_argument("--json", action="store_true", help="print one JSON summary as the last line")
    fit.set_defaults(func=_cmd_fit)

    camp = sub.add_parser("campaign", help="the whole mission in lockstep for every point of a grid of payloads "
                                           "(local process pool or a Dask cluster); resumable")
    camp.add_argument("--grid", action="append", metavar="NAME=V1,V2,...",
                      help="a scenario setting and its values (repeatable): payload_mass, cable_length, "
                           "vehicle_mass, cable_damping, payload_drag, or any numeric dotted scenario key "
                           "(payload.mass2_kg)")
    camp.add_argument("--plan", default="id_then_damp.toml", help="flight plan (default: id_then_damp.toml)")
    camp.add_argument("--scenario", help="the base scenario TOML (default: the built-in plant's)")
    camp.add_argument("--seeds", type=int, default=1, help="plant seeds per point: the base scenario's seed "
                                                          "and the next ones (default 1)")
    camp.add_argument("--workers", type=int, default=max(1, (os.cpu_count() or 1)),
                      help="local worker processes (default: one per core)")
    camp.add_argument("--dask", metavar="ADDRESS", help="run the points on this Dask scheduler "
                                                        "(tcp://host:8786) instead of a local pool")
    camp.add_argument("--out", help="campaign folder (default runs/campaign-<time>); run again on the same "
                                    "folder to resume: finished points are kept")
    camp.add_argument("--no-point-reports", action="store_true", help="skip each point's own report.html")
    camp.add_argument("--json", action="store_true", help="print one JSON summary as the last line")
    camp.set_defaults(func=_plant_command("cmd_campaign"))

    rep = sub.add_parser("report", help="write report.html and its figures for a run folder (also an aborted one)")
    rep.add_argument("run_dir", help="a run folder (the --out of demo or fly)")
    rep.add_argument("--quiet", action="store_true", help="print only the report's path")
    rep.set_defaults(func=_cmd_report)

    exp = sub.add_parser("export", help="convert a run folder's flight logs (CSV) to one MCAP file for Foxglove "
                                        "and PlotJuggler")
    exp.add_argument("run_dir", help="a run folder (the --out of demo or fly)")
    exp.add_argument("--mcap", action="store_true", required=True, help="write RUN_DIR/run.mcap (the row channels "
                     "and the 3D scene of the live view, from the CSVs)")
    exp.add_argument("--out", help="write the MCAP here instead of RUN_DIR/run.mcap")
    exp.add_argument("--force", action="store_true", help="replace an existing MCAP file")
    exp.set_defaults(func=_cmd_export)

    sim = sub.add_parser("sim", help="serve the built-in plant over MAVLink/UDP like PX4 SITL",
                         add_help=False, prefix_chars="\0")
    sim.add_argument("sim_args", nargs=argparse.REMAINDER, help="see `swingdamp sim --help`")
    sim.set_defaults(func=_plant_command("cmd_sim"))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
