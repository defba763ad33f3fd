"""A run folder read back from disk: the flight logs, the models and the summary a mission left
there, and every step's figures recomputed from the logs themselves.

The logs are the record: a run that was aborted, or whose process was killed before it wrote
``summary.json``, still has its logs, so the report of any run folder is built from them (the
mission's own figures are the same numbers, from the same function,
:func:`swingdamp.report.metrics.schedule_metrics`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swingdamp.frames import along, heading_label, heading_unit
from swingdamp.fit.model_set import ModelSet
from swingdamp.logs import FlightLog, LogFormatError, read_swingdamp_csv
from swingdamp.plan.flight_plan import CONTROLLERS, Step
from swingdamp.report.metrics import schedule_metrics
from swingdamp.plan.schedule import ScheduleClock, StepSchedule
from swingdamp.stage_names import LogStage, Stage

SUMMARY = "summary.json"


class RunFolderError(ValueError):
    """Not a run folder (or nothing in it can be read): one line for the user."""


@dataclass
class ControllerRecord:
    """One damping controller's flight as read back: its log, compute times and step figures."""

    name: str
    log: FlightLog
    t_rel: np.ndarray  # s from the first step's start (negative while settling)
    v: np.ndarray  # m/s along the damping steps' direction
    theta: np.ndarray  # rad along the damping steps' direction
    a: np.ndarray  # m/s^2: the controller's acceleration setpoint, or the autopilot's (PID)
    v_ref: np.ndarray  # m/s, the step schedule's reference
    compute_s: np.ndarray | None  # wall seconds per tick (acceleration controllers)
    steps: list[dict]
    status: str
    paused_steps: list[int] = field(default_factory=list)  # steps a pause interrupted (no figures)

    @property
    def flies_acceleration(self) -> bool:
        return self.compute_s is not None


@dataclass
class RunRecord:
    path: Path
    summary: dict = field(default_factory=dict)  # summary.json, {} when the run left none
    identification: FlightLog | None = None
    models: ModelSet = field(default_factory=ModelSet)  # the model-*.json in the folder
    model_files: dict = field(default_factory=dict)  # ModelSet.label -> file name
    controllers: list[ControllerRecord] = field(default_factory=list)
    plan: dict | None = None  # FlightPlan.as_dict() from the logs' sidecars
    meta: dict = field(default_factory=dict)  # the first log's sidecar
    schedule: StepSchedule | None = None
    axis: str = "N"  # the damping steps' direction as labels show it: N, E or a heading
    unit: tuple[float, float] = (1.0, 0.0)  # the damping steps' direction (N, E)
    swing_period_s: float | None = None
    # the physical limit of the (first controller's) steps (swingdamp.control.physical_limit.StepLimit),
    # None without a grey box or a plan in the logs
    limit: object | None = None

    @property
    def status(self) -> str:
        if self.summary.get("status"):
            return self.summary["status"]
        return "unknown: the run left no summary.json (it was stopped before its end)"


def load_run(path: str | Path) -> RunRecord:
    """Read a run folder (a demo, fly or campaign point's ``--out``); RunFolderError if it is none."""
    from swingdamp.design.factory import swing_period_of

    path = Path(path)
    if not path.is_dir():
        raise RunFolderError(f"{path}: not a folder")
    run = RunRecord(path)
    if (path / SUMMARY).is_file():
        try:
            run.summary = json.loads((path / SUMMARY).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise RunFolderError(f"{path / SUMMARY}: unreadable ({exc})") from None
    if (path / "identification.csv").is_file():
        run.identification = _read(path / "identification.csv")
        run.meta = run.identification.meta
    run.models = ModelSet.load_run_folder(path)
    run.model_files = run.models.files()
    run.swing_period_s = swing_period_of(run.models) if run.models else None
    logs = {p.stem[len("damping-"):]: p for p in path.glob("damping-*.csv") if not p.stem.endswith("-compute")}
    order = sorted(logs, key=lambda n: (CONTROLLERS.index(n) if n in CONTROLLERS else 99, n))  # the plan's order
    for name in order:
        log = _read(logs[name])
        if not run.meta:
            run.meta = log.meta
        if run.swing_period_s is None and log.meta.get("swing_period_s"):  # flown with given models
            run.swing_period_s = float(log.meta["swing_period_s"])
        run.controllers.append(_controller(run, name, log))
    if run.identification is None and not run.controllers and not run.summary:
        raise RunFolderError(f"{path}: no flight logs and no {SUMMARY}: not a swingdamp run folder")
    return run


def _read(p: Path) -> FlightLog:
    try:
        return read_swingdamp_csv(p)
    except (LogFormatError, OSError) as exc:
        raise RunFolderError(f"{p}: {exc}") from None


def _controller(run: RunRecord, name: str, log: FlightLog) -> ControllerRecord:
    plan = log.meta.get("plan") or {}
    run.plan = run.plan or plan
    d = plan.get("damping") or {}
    direction = float(d.get("direction_deg", 0.0 if d.get("axis", "N") == "N" else 90.0))
    run.axis, run.unit = heading_label(direction), heading_unit(direction)
    u = run.unit
    schedule = StepSchedule([Step(**s) for s in d.get("steps", [])], lead_s=float(d.get("settle_s", 0.0)))
    run.schedule = run.schedule or schedule
    t = log["t"]
    paused_text = str(LogStage(Stage.DAMPING, name, paused=True))
    paused = np.array([str(x) == paused_text for x in log["stage"]], dtype=bool)
    clock = ScheduleClock()  # the stage's own schedule time: it stood still while paused
    t_rel = np.array([clock.elapsed(x, p) for x, p in zip(t, paused)]) - schedule.lead_s
    sp_a = along(log["sp_a_n"], log["sp_a_e"], u)
    flies_acc = bool(np.isfinite(sp_a).any())
    a = np.where(np.isfinite(sp_a), sp_a, along(log["a_n_sp"], log["a_e_sp"], u))
    v = along(log["v_n"], log["v_e"], u)
    tn, te = log["theta_n"], log["theta_e"]  # what the controllers flew on: a sensor's, or an estimate
    if "sensor_theta_n" in log.data:  # flown on an estimate: the figures' swing is the sensor's where it has one
        has = np.isfinite(log["sensor_theta_n"]) & np.isfinite(log["sensor_theta_e"])  # (damping.figures_angles)
        tn, te = np.where(has, log["sensor_theta_n"], tn), np.where(has, log["sensor_theta_e"], te)
    theta = along(tn, te, u)
    theta_cross = along(tn, te, (-u[1], u[0]))
    compute = None
    if flies_acc:
        compute = np.full(len(t), np.nan)
        cpath = Path(log.meta.get("source", "")).with_name(f"damping-{name}-compute.csv")
        if cpath.is_file():
            c = np.loadtxt(cpath, delimiter=",", skiprows=1, ndmin=2)
            n = min(len(c), len(t))
            compute[:n] = c[:n, 1]
    v_ref = np.array([0.0 if p else along(*schedule.at(x + schedule.lead_s)[1], u) for x, p in zip(t_rel, paused)])
    keep = ~paused
    skip = {int(k) for k in log["step"][paused]}
    if log.meta.get("step_limit"):  # the limit the stage graded its steps against (its design's model)
        from swingdamp.control.physical_limit import StepLimit

        limit = StepLimit.from_dict(log.meta["step_limit"])
    else:  # a log from before it was recorded: the folder's models
        limit = step_limit_of(run.models, plan, u)
    run.limit = run.limit or limit
    steps = schedule_metrics(t_rel[keep], v[keep], theta[keep], a[keep], schedule.windows, schedule.lead_s, u,
                             run.swing_period_s, None if compute is None else compute[keep], skip=skip,
                             theta_cross=theta_cross[keep],
                             t_star_s=limit.t_star_s if limit is not None else None)
    return ControllerRecord(name, log, t_rel, v, theta, a, v_ref, compute, steps,
                            str(log.meta.get("status", "")), sorted(skip))


def step_limit_of(models: dict, plan: dict, unit: tuple[float, float]):
    """The steps' physical limit as :func:`swingdamp.design.factory.step_limit` gives it, from a
    run's models and its plan as the logs carry it (FlightPlan.as_dict()); None without either."""
    from swingdamp.control.physical_limit import StepLimit
    from swingdamp.fit.model import ModelKind

    try:
        a_max = float(plan["safety"]["max_acceleration_mps2"])
        slew = float(plan["damping"]["mpc"]["slew_mps3"])
    except (KeyError, TypeError, ValueError):
        return None
    m, _ = ModelSet.of(models).for_axis(ModelKind.PHYSICAL, "N" if abs(unit[0]) >= abs(unit[1]) else "E")
    return None if m is None else StepLimit.of(m, a_max, slew)
