"""A whole run of a plan against one vehicle: connect, identification flight, fit (off the event
loop), controllers, damping flights -> :class:`MissionResult`.

The vehicle is any :class:`swingdamp.link.vehicle.Vehicle` adapter (UDP to PX4 or the plant, or the
lockstep plant); the caller owns signals and printing (``src/swingdamp/cli.py``).
"""

from __future__ import annotations

import asyncio
import dataclasses
import enum
import json
import math
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from swingdamp.control.kinds import models_needed, refit_name, spec_of
from swingdamp.events import MissionObserver, Observers
from swingdamp.fit.model_set import ModelSet
from swingdamp.fit.summary import FitSummary
from swingdamp.plan.flight_plan import FlightPlan, needs_models as plan_needs_models, not_flyable
from swingdamp.flights.common import ControllerFailure, SafetyAbort, UserAbort
from swingdamp.flights.damping import ControllerRun, fly_damping
from swingdamp.flights.identification import IdentificationResult, fly_identification
from swingdamp.stage_names import Stage
from swingdamp.report.run import SUMMARY
from swingdamp.link.session import LinkLost, TakenOver, VehicleError
from swingdamp.loop_monitor import yield_to_loop


class MissionStatus(enum.Enum):
    OK = "ok"
    DEGRADED = "degraded"  # flown to the end, but a damping controller did not damp (or was handed back)
    FAILED = "failed"
    INTERRUPTED = "interrupted"

    @property
    def exit_code(self) -> int:
        return {MissionStatus.OK: 0, MissionStatus.FAILED: 1, MissionStatus.DEGRADED: 3,
                MissionStatus.INTERRUPTED: 130}[self]


TAKEN_OVER_EXIT_CODE = 4


@dataclass
class MissionResult:
    plan: str
    out_dir: str
    status: MissionStatus = MissionStatus.OK
    reason: str = ""
    log: str | None = None  # the identification log
    rows: int = 0
    identification: IdentificationResult | None = None
    fits: dict[str, FitSummary] = field(default_factory=dict)  # ModelSet label -> its fit
    damping: list[ControllerRun] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    loop_latency_s: float = math.nan  # measured one way, vehicle time
    designs: dict[str, dict] = field(default_factory=dict)  # per controller: gain, delay designed for/tolerated
    report: str | None = None  # report.html, written at the end
    scenario: dict | None = None  # the plant's scenario, when the run flew the built-in plant
    mqtt: object | None = None  # the MQTT bridge's counters, when the run published over MQTT
    live: object | None = None  # the Foxglove live view / run.mcap (swingdamp.telemetry.live_view.LiveView), when there was one
    reidentifications: list[dict] = field(default_factory=list)  # payload changes seen in flight and their re-fits
    loop: dict = field(default_factory=dict)  # the loop monitor's figures per stage (swingdamp.loop_monitor)
    taken_over: dict | None = None  # when someone else took the vehicle: when, PX4's mode, by whom

    @property
    def exit_code(self) -> int:
        """The status's exit code; 4 when the vehicle was taken over (a status of its own)."""
        return TAKEN_OVER_EXIT_CODE if self.taken_over is not None else self.status.exit_code

    @property
    def status_text(self) -> str:
        return self.status.value if not self.reason else f"{self.status.value}: {self.reason}"

    @property
    def controllers(self) -> dict[str, dict]:
        """Each controller's figures on its first step (DESIGN.md section 8)."""
        return {r.name: (r.steps[0] if r.steps else {}) for r in self.damping}

    def summary(self) -> dict:
        """The JSON summary: ``status``, ``log``, ``rows``, identification figures, ``damping``
        (per controller: log, rows, every step's figures) and ``controllers`` (first step)."""
        out = {"status": self.status_text, "log": self.log, "rows": self.rows, "plan": self.plan,
               "out_dir": self.out_dir, "warnings": self.warnings, "loop_latency_ms": self.loop_latency_s * 1e3,
               "designs": self.designs}
        if self.report:
            out["report"] = self.report
        if self.taken_over is not None:
            out["taken_over"] = self.taken_over
        if self.scenario:
            out["scenario"] = self.scenario
        if self.identification is not None:
            i = self.identification
            out.update(steps=i.steps, planned_s=i.planned_s, flown_s=i.flown_s, peak_swing_deg=i.peak_swing_deg)
        if self.fits:
            out["fits"] = {label: fit.as_dict() for label, fit in self.fits.items()}
        if self.reidentifications:
            out["reidentifications"] = self.reidentifications
        if self.loop:
            out["loop"] = self.loop
        if self.damping:
            out["damping"] = {r.name: {"log": r.log, "rows": r.rows, "steps": r.steps, "completed": r.completed,
                                       "settled": r.settled, "handed_back": r.handed_back, "filled": r.filled,
                                       "payload_change": r.payload_change}
                              for r in self.damping}
            out["controllers"] = self.controllers
        return out


def identified_axes(plan: FlightPlan) -> tuple[str, ...]:
    """The axes the plan's identification flight excites: its models are fitted on these."""
    axis = plan.identification.axis if plan.identification is not None else "N"
    return ("N", "E") if axis == "both" else (axis,)


def fit_for_damping(plan: FlightPlan, id_log_path: Path, out_dir: Path,
                    say) -> tuple[ModelSet, dict[str, FitSummary]]:
    """Fit the models the plan's controllers need from the identification log, on every axis it
    excited; returns (a :class:`swingdamp.fit.model_set.ModelSet`, the fit summaries by
    :meth:`ModelSet.label <swingdamp.fit.model_set.ModelSet.label>`). A re-identification segment is
    fitted the same way: (q, p) searched again, on its own validation part (a minute of data
    wants a smaller rank than the first flight's three)."""
    from swingdamp.fit.model import ModelKind
    from swingdamp.fit.pipeline import fit_logs
    from swingdamp.logs import read_log

    log = read_log(id_log_path)
    d = plan.damping
    models, fits = ModelSet(), {}
    kinds = models_needed(d.controllers, plan.payload_angles.estimated)
    wanted = [(kind, method, stabilise) for kind, method, stabilise in
              ((ModelKind.DELAY, d.mpc.model, True), (ModelKind.PHYSICAL, d.lqr.model, False)) if kind in kinds]
    out_dir.mkdir(parents=True, exist_ok=True)
    axes = identified_axes(plan)
    for i, axis in enumerate(axes):
        for kind, method, stabilise in wanted:
            m, s = fit_logs([log], method, axis, stabilise=stabilise)
            models.add(m, first=i == 0)
            fits[models.label(kind, axis)] = dataclasses.replace(s, search=None)  # no search table in summary.json
            m.save(out_dir / (f"model-{method}.json" if i == 0 else f"model-{method}-{axis}.json"))
            on = f" ({axis})" if len(axes) > 1 else ""
            if s.stabilised is not None:
                st = s.stabilised
                say(f"the {method} model{on} was unstable (spectral radius {st.spectral_radius_before:.4f}); "
                    f"contracted onto the unit circle for the MPC: test NMAE {st.nmae_before:.4f} -> "
                    f"{st.nmae_after:.4f}")
            if kind is ModelKind.DELAY:
                say(f"fitted {method}{on}: q = {s.q}, p = {s.p}, test NMAE {s.nmae:.4f}, "
                    f"spectral radius {s.spectral_radius:.4f}")
            else:
                say(f"fitted {method}{on}: m_Q = {s.vehicle_mass:.3f} kg, m_p = {s.payload_mass:.3f} kg, "
                    f"l = {s.cable_length:.3f} m, test NMAE {s.nmae:.4f}")
                for w in (s.mass_warning, s.mode_warning):
                    if w is not None:
                        say(f"warning: {w}")
    return models, fits


def fit_collecting(plan: FlightPlan, log_path: Path,
                   out_dir: Path) -> tuple[ModelSet, dict[str, FitSummary], list[str]]:
    """:func:`fit_for_damping` with what it says collected (for a worker process)."""
    said: list[str] = []
    models, fits = fit_for_damping(plan, log_path, out_dir, said.append)
    return models, fits, said


def design_with_reference(plan: FlightPlan, models: dict, median_rtt_s: float, id_log: str | None,
                          setpoint_lag_s: float = 0.0):
    """The damping design (:func:`swingdamp.design.factory.design_damping`) and the vertical
    thrust of the identification flight (the payload monitor's reference), for a worker."""
    from swingdamp.design.factory import design_damping
    from swingdamp.fit.online import hover_thrust_of
    from swingdamp.logs import read_log

    design = design_damping(plan, models, median_rtt_s, setpoint_lag_s=setpoint_lag_s)
    return design, (hover_thrust_of(read_log(id_log)) if id_log is not None else None)


def refit_and_design(plan: FlightPlan, log_path: Path, out_dir: Path, median_rtt_s: float, names: list[str],
                     setpoint_lag_s: float = 0.0):
    """A re-identification's fit and the design of the controllers still to fly, for a worker."""
    from swingdamp.design.factory import design_damping

    models, fits, said = fit_collecting(plan, log_path, out_dir)
    return models, fits, said, design_damping(plan, models, median_rtt_s, names, setpoint_lag_s)


def report_in_worker(out_dir: str) -> str:
    """The run's report.html from its logs on disk (for a worker)."""
    from swingdamp.report.html import write_report

    return str(write_report(out_dir))


def reidentification_summary(change, n: int, log_path: Path, fits: dict[str, FitSummary]) -> dict:
    """What a re-identification saw and fitted, for the summary."""
    out = {"n": n, "t_s": change.t_s, "mass_ratio": change.ratio, "reason": change.describe(),
           "log": str(log_path), "fits": {label: fit.as_dict() for label, fit in fits.items()}}
    phys = fits.get("physical")
    if phys is not None:
        out.update(payload_mass=phys.payload_mass, cable_length=phys.cable_length)
    return out


async def run_mission(vehicle, plan: FlightPlan, out_dir: Path, *, models: ModelSet | dict | None = None,
                      meta: dict | None = None, events: MissionObserver | None = None,
                      abort: asyncio.Event | None = None, pause: asyncio.Event | None = None,
                      report: bool = True) -> MissionResult:
    """Fly ``plan`` with ``vehicle`` (entered here with ``async with``). Never raises for a
    flight that went wrong: the result's status and reason say what happened. ``summary.json``
    is kept up to date in ``out_dir`` as the stages end, and with ``report`` the run's
    ``report.html`` is written at the end. ``pause`` (set/cleared by a ground station) holds the
    step schedules. ``events`` (:mod:`swingdamp.events`: any of say, progress, stage, link_lost)
    hears the mission: its lines, every tick's progress, each stage as it starts ("connecting",
    "identification", "fitting", "damping", "report") and the final status, a lost link.

    Nothing heavy runs on the event loop: over a real link (``vehicle.realtime``) the fits, the
    designs and the report run in a worker process (:mod:`swingdamp.offload`), started before the
    link opens; a :class:`swingdamp.loop_monitor.LoopMonitor` measures the loop's stalls, the
    ticks' lateness and the CPU per tick of every stage (``result.loop``)."""
    mission = _Mission(vehicle, plan, Path(out_dir), models, meta, Observers(events), abort or asyncio.Event(), pause)
    reason = not_flyable(plan)
    if reason is not None:
        mission.result.status, mission.result.reason = MissionStatus.FAILED, reason
        return mission.result
    return await mission.run(report)


class _Mission:
    """One run of :func:`run_mission`, its steps as methods: connect, the identification flight,
    the fit, the design, the damping flights (with their re-fits), the report. It holds what
    passes between them: the models, the round trip and setpoint lag designed for, the worker
    process (:mod:`swingdamp.offload`), the loop monitor and the result as it grows."""

    def __init__(self, vehicle, plan: FlightPlan, out_dir: Path, models, meta: dict | None, events: Observers,
                 abort: asyncio.Event, pause: asyncio.Event | None):
        self.vehicle, self.plan, self.out_dir, self.events = vehicle, plan, out_dir, events
        self.say, self.abort, self.pause = events.say, abort, pause
        vehicle.on_link_lost = events.link_lost
        out_dir.mkdir(parents=True, exist_ok=True)
        self.result = MissionResult(plan=plan.name, out_dir=str(out_dir))
        self.models = ModelSet.of(models)
        self.meta = {"ts": plan.sample_time_s, "plan": plan.as_dict(), **(meta or {})}
        scen = self.meta.get("scenario")
        self.result.scenario = dataclasses.asdict(scen) if dataclasses.is_dataclass(scen) else scen
        self.session = vehicle.session
        self.needs_models = plan_needs_models(plan)
        self.writer = None  # the identification log while it is written
        self.offload = self.monitor = None  # started by run()
        self.rtt_s = 0.0  # the round trip the controllers are designed for (vehicle s)
        self.lag_s = 0.0  # the autopilot's setpoint lag they are designed behind (s)

    def stage(self, name: str) -> None:
        self.monitor.stage(name)
        self.events.stage(name)

    async def run(self, report: bool) -> MissionResult:
        """The whole run; never raises for a flight that went wrong (the result says it)."""
        import gc

        from swingdamp.design.factory import ModelMissing
        from swingdamp.fit.signals import IdentificationError
        from swingdamp.logs import versions
        from swingdamp.loop_monitor import LoopMonitor
        from swingdamp.offload import Offloader

        vehicle, session, result, plan = self.vehicle, self.session, self.result, self.plan
        realtime = getattr(vehicle, "realtime", False)
        self.offload = Offloader(process=realtime).start()
        session.configure(plan.autopilot, plan.payload_angles.sysid, plan.payload_position_offset_s)  # the dialect and the payload's system
        self.monitor = LoopMonitor(plan.sample_time_s, vehicle_time=lambda: session.state.t_s,
                                   lateness=vehicle.latencies_s, sample_lag=realtime,
                                   on_stall=lambda lag: session.note_stall(vehicle._now()))
        vehicle.loop_monitor = self.monitor
        versions()  # the package metadata scan, once, before any flight (every log's sidecar names them)
        gc.collect()
        gc.freeze()  # what was imported and built so far is never scanned again: shorter collections in flight
        try:
            await self.offload.ready()  # the worker's imports done before the link is listened to
            async with self.monitor, vehicle:
                try:
                    await self._connect()
                    if plan.identification is not None and not (self.needs_models and self.models):
                        await self._identify()
                    if plan.damping is not None:
                        await self._damp()
                except LinkLost as exc:  # what did the autopilot do? (its failsafe, if the link comes back)
                    raise LinkLost(f"{exc}; {await _after_link_loss(vehicle)}") from None
        except UserAbort as exc:
            result.status, result.reason = MissionStatus.INTERRUPTED, str(exc)
        except TakenOver:  # described now: PX4's STATUSTEXTs that came just after the mode change say who
            tk, texts = session.takeover, session.state.statustexts
            result.status, result.reason = MissionStatus.INTERRUPTED, tk.describe(texts)
            result.taken_over = {"t_s": tk.t_s, "mode": tk.mode, "was": tk.was, "disarmed": tk.disarmed,
                                 "by": tk.by(texts)}
            result.warnings = list(dict.fromkeys(result.warnings + vehicle.warnings))
        except (SafetyAbort, VehicleError, ConnectionError, ModelMissing, IdentificationError) as exc:
            result.status, result.reason = MissionStatus.FAILED, str(exc)
        except Exception as exc:  # a crash anywhere (a background task's too) ends the run with its message
            result.status, result.reason = MissionStatus.FAILED, f"{type(exc).__name__}: {exc}"
            (self.out_dir / "traceback.txt").write_text("".join(traceback.format_exception(exc)))
        finally:
            gc.unfreeze()
            if self.writer is not None:
                result.rows = self.writer.rows
                self.writer.close(status=result.status_text)
            result.loop = _loop_figures(self.monitor, session, vehicle)
            write_summary(result)
        try:
            if report:
                await self._report()
        finally:
            self.offload.close()
        self.events.stage(result.status_text)
        return result

    async def _connect(self) -> None:
        vehicle, say = self.vehicle, self.say
        self.stage(Stage.CONNECTING)
        say(f"waiting for the autopilot on {vehicle.description}")
        await vehicle.connect(self.plan.heartbeat_timeout_s)
        st = vehicle.telemetry.state
        say(f"connected to system {st.sysid} in {st.mode_name}, vehicle time {st.t_s:.1f} s")
        for w in vehicle.warnings:
            say(f"warning: {w}")
        self.result.warnings = list(vehicle.warnings)

    async def _identify(self) -> None:
        """The identification flight, logged to ``identification.csv``."""
        from swingdamp.logs import FlightLogWriter

        result, path = self.result, self.out_dir / "identification.csv"
        self.writer = FlightLogWriter(path, {**self.meta, "stage": Stage.IDENTIFICATION.value})
        result.log = str(path)
        self.stage(Stage.IDENTIFICATION)
        result.identification = await fly_identification(self.vehicle, self.plan, self.writer,
                                                          progress=self.events.progress, report=self.say,
                                                          abort=self.abort, pause=self.pause)
        result.rows = self.writer.rows
        self.writer.close(status="ok")
        self.writer = None
        await _write_summary_apart(result)

    async def _damp(self) -> None:
        """The fit (unless the models were given), the design, then every controller's damping
        flight; the status says which did not damp."""
        rtt_rest = await _round_trip_at_rest(self.vehicle, self.session, self.say)  # before any heavy work of ours
        if self.needs_models and not self.models:
            await self._fit()
        design, reference = await self._design(rtt_rest)
        self.stage(Stage.DAMPING)
        plan, result = self.plan, self.result
        await fly_damping(self.vehicle, plan, design.controllers, self.out_dir, self.meta, result.damping,
                          progress=self.events.progress, report=self.say, abort=self.abort,
                          swing_period_s=design.swing_period_s, pause=self.pause,
                          refit=self._refit if plan.damping.reidentify and self.needs_models else None,
                          payload_reference=reference, estimator=design.estimator, offload=self.offload.run)
        undamped = [r for r in result.damping if spec_of(r.name).needs_angles and not r.settled
                    and not r.payload_change]
        if undamped or design.refused:
            result.status = MissionStatus.DEGRADED
            result.reason = "; ".join(design.refused + [
                r.handed_back or f"{r.name} did not settle the swing within its steps" for r in undamped])

    async def _fit(self) -> None:
        """The models from the identification log, in the worker."""
        from swingdamp.design.factory import ModelMissing

        result = self.result
        if result.log is None:
            raise ModelMissing("the damping controllers need models: fly an identification first "
                               "or give fitted models")
        self.stage(Stage.FITTING)
        self.say("fitting the models from the identification flight")
        self.models, result.fits, said = await self.offload.run(fit_collecting, self.plan, Path(result.log),
                                                                self.out_dir)
        for line in said:
            self.say(line)
        result.warnings += [w for f in result.fits.values() for w in (f.mass_warning, f.mode_warning) if w is not None]
        await _write_summary_apart(result)

    async def _design(self, rtt_rest: float):
        """The controllers for the link's round trip and the autopilot's setpoint lag, in the
        worker: (:class:`swingdamp.design.design.Design`, the payload monitor's reference)."""
        result, say = self.result, self.say
        rtt = _design_rtt(self.session, rtt_rest, say)
        result.loop_latency_s = rtt / 2.0  # NaN (null in the summary) when none was measured
        self.rtt_s = rtt if math.isfinite(rtt) else 0.0
        self.stage(Stage.DESIGNING)
        self.lag_s = await _setpoint_lag_s(self.vehicle, self.session, say)
        design, reference = await self.offload.run(design_with_reference, self.plan, self.models, self.rtt_s,
                                                   result.log, self.lag_s)
        result.designs = design.summary()
        for line in design.said:
            say(line)
        result.warnings += design.refused
        for dsg in design.designs.values():
            say(dsg.describe())
        await yield_to_loop()
        return design, reference

    async def _refit(self, log_path: Path, change, n: int, names: list[str]):
        """A re-identification (the damping flight's ``refit``): the models re-fitted from
        ``log_path`` and the controllers still to fly designed again, in the worker."""
        from swingdamp.design.factory import ModelMissing
        from swingdamp.fit.signals import IdentificationError

        self.stage(Stage.refitting(n))
        self.say(f"re-fitting the models from {log_path.name}")
        try:
            self.models, fits, said, dsg = await self.offload.run(refit_and_design, self.plan, log_path,
                                                                  self.out_dir / f"refit-{n}", self.rtt_s, names,
                                                                  self.lag_s)
        except (IdentificationError, ModelMissing) as exc:
            raise ControllerFailure(f"re-identification {n} failed: {exc}") from None
        for line in said + dsg.said:
            self.say(line)
        for c in dsg.controllers:
            c.name = refit_name(c.name, n)
        self.result.reidentifications.append(reidentification_summary(change, n, log_path, fits))
        await _write_summary_apart(self.result)
        self.stage(Stage.DAMPING)
        return dsg.controllers, dsg.swing_period_s, dsg.estimator

    async def _report(self) -> None:
        """``report.html``, in the worker; a report that fails is a warning (the flight is over)."""
        result = self.result
        self.events.stage(Stage.REPORT)
        try:
            result.report = await self.offload.run(report_in_worker, result.out_dir)
            write_summary(result)
        except Exception as exc:  # noqa: BLE001 - the flight is over; say why and keep its result
            result.warnings.append(f"the report could not be written: {type(exc).__name__}: {exc}")
            self.say(result.warnings[-1])


async def _setpoint_lag_s(vehicle, session, say) -> float:
    """The autopilot's lag between the damping setpoint and the identification's input
    (:meth:`swingdamp.link.dialect.Dialect.setpoint_lag_s`; 0 on PX4), its parameters read from it."""
    dialect = getattr(session, "dialect", None)
    if dialect is None or not dialect.setpoint_lag_params:
        return 0.0
    values = {}
    for name in dialect.setpoint_lag_params:
        try:
            values[name] = await vehicle.param.get(name)
        except VehicleError as exc:
            say(f"could not read {name} ({exc}): the autopilot's default assumed")
    lag = dialect.setpoint_lag_s(values)
    if lag > 0.0:
        say(f"the setpoints reach the identification's input through {lag * 1e3:.0f} ms of the autopilot's "
            f"attitude input shaping: the controllers are designed behind it")
    return lag


# TIMESYNC round trips the design waits for, and for how long (the vehicle's clock: wall time on
# a link, vehicle time in lockstep). A plan with no identification designs about a second after
# connecting, when a lossy or slow link may have answered none of the session's 5 Hz requests.
RTT_SAMPLES_MIN = 3
RTT_WAIT_S = 5.0


async def _round_trip_at_rest(vehicle, session, say) -> float:
    """The link's median round trip (vehicle s) before the fit and the design, once
    :data:`RTT_SAMPLES_MIN` TIMESYNC round trips are in (waited for up to :data:`RTT_WAIT_S`);
    NaN, said, when none came back."""
    if len(session.rtt_samples) < RTT_SAMPLES_MIN:
        got = await vehicle.await_round_trips(RTT_SAMPLES_MIN, RTT_WAIT_S)
        if got < RTT_SAMPLES_MIN:
            say(f"{got} TIMESYNC round trip(s) measured in {RTT_WAIT_S:g} s "
                f"({session.rtt_dropped} dropped across stalls of the companion's own loop)")
    return session.rtt_s * session.state.time_rate


def _design_rtt(session, rtt_rest: float, say) -> float:
    """The round trip (vehicle s) the controllers are designed for: the link's median now, never
    more than it was at rest (before the fit), with what was dropped said; NaN when the link
    answered no TIMESYNC at all (said: the controllers are then designed for none)."""
    now = session.rtt_s * session.state.time_rate
    finite = [x for x in (now, rtt_rest) if math.isfinite(x)]
    dropped = (f"; {session.rtt_dropped} round trip(s) across a stall of the companion's own loop dropped"
               if session.rtt_dropped else "")
    if not finite:
        say(f"warning: no TIMESYNC round trip measured{dropped}: the link's latency is unknown and the "
            f"controllers are designed for none")
        return math.nan
    rtt = min(finite)
    say(f"measured link latency {rtt / 2 * 1e3:.1f} ms each way, round trip {rtt * 1e3:.1f} ms "
        f"(median, p90 {session.rtt_p90_s * 1e3:.1f} ms; TIMESYNC{dropped}); the controllers are designed for it")
    return rtt


def _loop_figures(monitor, session, vehicle) -> dict:
    """The loop monitor's per-stage figures with the session's dropped-RTT count and, over a UDP
    link, what its reader did: datagrams, wake-ups that read any, holds between ticks that ended
    with datagrams waiting, and ticks whose position arrived during a hold."""
    out = monitor.summary()
    out["overall"].update(rtt_dropped=session.rtt_dropped)
    link = getattr(vehicle, "link", None)
    if hasattr(link, "wakeups"):
        out["overall"].update(datagrams=link.datagrams, reader_wakeups=link.wakeups, held_reads=link.held,
                              early_positions=getattr(vehicle, "early_positions", 0))
    return out


async def _write_summary_apart(result: "MissionResult") -> None:
    """:func:`write_summary` in a coroutine step of its own (the loop's other callbacks run before
    and after it), at a stage hand-over: see :func:`swingdamp.loop_monitor.yield_to_loop`."""
    await yield_to_loop()
    write_summary(result)
    await yield_to_loop()


def write_summary(result: MissionResult) -> Path:
    """``summary.json`` in the run folder (atomically): the mission's figures so far."""
    from swingdamp.logs import versions

    path = Path(result.out_dir) / SUMMARY
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(json_clean({**result.summary(), "versions": versions()}), default=str, indent=1))
    tmp.replace(path)
    return path


async def _after_link_loss(vehicle, wait_s: float = 5.0) -> str:
    """What the autopilot was doing once it was heard from again after the link was lost."""
    st = vehicle.telemetry.state
    if not await vehicle.heard_from_again(wait_s):
        return f"the autopilot was not heard from again within {wait_s:g} s"
    return (f"the link came back: the autopilot was in {st.mode_name}"
            + (" (its offboard-loss failsafe)" if st.mode_name in ("RTL", "HOLD", "LAND") else ""))


def json_clean(o):
    """Strict JSON: non-finite floats become null (for swing settling, null means "never")."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: json_clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_clean(v) for v in o]
    return o
