"""Campaigns: the whole mission, in lockstep with the plant, for every point of a grid of
scenario settings (and seeds), on a local process pool or a Dask cluster.

A point is one mission (:func:`swingdamp.sim.lockstep.run_lockstep`) in its own folder under the
campaign's; ``point.json`` there says it finished (status, figures, and the hash of the plan and
scenario it was flown with). A campaign run again on the same folder keeps every finished point
whose hash matches and flies only the rest; a point whose worker died is flown again (at most
``retries`` times). Results: ``campaign.csv`` (one row per point, controller and step),
``campaign.json`` (the points with their parameters, status and every controller's figures) and
the campaign report with the heat maps (:mod:`swingdamp.report.campaign`).

Lockstep points are deterministic: the same grid, plan and seeds give the same figures on one
worker or many, here or on a cluster.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from swingdamp.report.metrics import FIELDS

POINT = "point.json"
RESULTS_CSV, RESULTS_JSON = "campaign.csv", "campaign.json"
# short names for the scenario keys a campaign usually varies (any numeric dotted key works)
ALIASES = {"payload_mass": "payload.mass_kg", "cable_length": "payload.cable_length_m",
           "vehicle_mass": "vehicle.mass_kg", "cable_damping": "payload.cable_damping_nms",
           "payload_drag": "payload.drag_area_m2"}
# one BLAS/numba thread per worker: two workers on two cores, not four threads fighting
SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                     "NUMBA_NUM_THREADS": "1"}


class CampaignError(ValueError):
    """A grid, seed count or cluster address that cannot be used: one line for the user."""


@dataclass(frozen=True)
class GridAxis:
    name: str  # as the user wrote it (payload_mass)
    key: str  # the scenario's dotted key (payload.mass_kg)
    values: tuple[float, ...]


def parse_grid(spec: str) -> GridAxis:
    """``payload_mass=0.1,0.2,0.3`` -> GridAxis; the key is an alias or a dotted scenario key."""
    name, sep, values = spec.partition("=")
    name = name.strip()
    if not sep or not name or not values.strip():
        raise CampaignError(f"--grid {spec!r}: expected NAME=V1,V2,... (e.g. payload_mass=0.1,0.2,0.3)")
    try:
        vals = tuple(float(v) for v in values.split(","))
    except ValueError:
        raise CampaignError(f"--grid {spec!r}: the values must be numbers separated by commas") from None
    if len(set(vals)) != len(vals):
        raise CampaignError(f"--grid {spec!r}: a value appears twice")
    return GridAxis(name, ALIASES.get(name, name), vals)


@dataclass(frozen=True)
class Point:
    """One mission of the campaign: its settings (grid name -> value) and plant seed."""

    settings: tuple[tuple[str, float], ...]
    seed: int

    @property
    def id(self) -> str:
        parts = [f"{n}={v:g}" for n, v in self.settings] + [f"seed={self.seed}"]
        return ",".join(parts)

    @property
    def folder(self) -> str:
        return "_".join([f"{n}-{v:g}" for n, v in self.settings] + [f"seed-{self.seed}"])

    def params(self) -> dict:
        return {**dict(self.settings), "seed": self.seed}


def grid_points(axes: list[GridAxis], seeds: Iterable[int]) -> list[Point]:
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise CampaignError("a --grid key is given twice")
    seeds = list(seeds)
    return [Point(tuple(zip(names, combo)), seed)
            for combo in itertools.product(*(a.values for a in axes)) for seed in seeds]


def point_scenario(base, axes: list[GridAxis], point: Point):
    """The base scenario with the point's settings and seed (ScenarioError names a bad key)."""
    from swingdamp.sim.scenario import with_setting

    s = base
    for ax, (_, value) in zip(axes, point.settings):
        s = with_setting(s, ax.key, value)
    return dataclasses.replace(s, seed=point.seed)


def flight_hash(plan, scenario) -> str:
    """What a point's figures depend on: the plan and the point's scenario."""
    blob = json.dumps({"plan": plan.as_dict(), "scenario": dataclasses.asdict(scenario)}, sort_keys=True,
                      default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def run_point(plan, scenario, out_dir: str, point_id: str, params: dict, digest: str, report: bool = True) -> dict:
    """Fly one point (in a worker process): the mission in lockstep; writes and returns its
    ``point.json`` record. Never raises for a flight that went wrong."""
    from swingdamp.mission import json_clean

    out = Path(out_dir)
    if out.exists():  # a point stopped mid-way (its worker died): from the start
        shutil.rmtree(out)
    t0 = time.monotonic()
    result = _fly_recorded(plan, scenario, out, report)
    summary = result.summary()
    record = json_clean({"id": point_id, "params": params, "hash": digest, "folder": out.name,
                         "status": result.status_text, "seconds": time.monotonic() - t0,
                         "controllers": {name: d["steps"] for name, d in summary.get("damping", {}).items()},
                         "fits": summary.get("fits", {}), "report": summary.get("report"),
                         "reidentifications": summary.get("reidentifications", [])})
    tmp = out / (POINT + ".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(out / POINT)
    return record


def _fly_recorded(plan, scenario, out: Path, report: bool):
    """The point's mission in lockstep (as :func:`swingdamp.sim.lockstep.run_lockstep` flies it) with
    its ``run.mcap`` recorded as ``swingdamp fly`` records it (the plan's ``[foxglove] mcap``; no
    server in a campaign): the live view as the flight logs' row sink, told the stages, the events
    and the references, its events on the vehicle's clock and /vehicle/state's ``armed`` from the
    session."""
    import asyncio

    from swingdamp.telemetry.live_view import FoxgloveSettings, LiveView
    from swingdamp.logs import ROW_SINK
    from swingdamp.mission import run_mission
    from swingdamp.sim.lockstep import lockstep_vehicle, run_lockstep

    if not plan.foxglove_settings().mcap:
        return run_lockstep(plan, scenario, out, report=report)
    vehicle = lockstep_vehicle(plan, scenario)
    with LiveView(FoxgloveSettings(mcap=True), out, ts_s=plan.sample_time_s) as live:
        live.clock = lambda: vehicle.telemetry.state.t_s
        live.armed = lambda: vehicle.telemetry.state.armed
        token = ROW_SINK.set(live)
        try:
            return asyncio.run(run_mission(vehicle, plan, out, meta={"plant": "lockstep", "scenario": scenario},
                                           events=live, report=report))
        finally:
            ROW_SINK.reset(token)


@dataclass
class CampaignResult:
    out_dir: Path
    axes: list[GridAxis]
    points: list[dict] = field(default_factory=list)  # point.json records, in grid order
    reused: int = 0  # points already finished in the folder
    flown: int = 0
    seconds: float = 0.0
    report: str | None = None

    @property
    def status(self) -> str:
        bad = [p for p in self.points if not p["status"].startswith("ok")]
        if not bad:
            return "ok"
        if len(bad) == len(self.points):
            return f"failed: all {len(bad)} points failed"
        return f"degraded: {len(bad)} of {len(self.points)} points not ok"

    @property
    def exit_code(self) -> int:
        return 0 if self.status == "ok" else 1 if self.status.startswith("failed") else 3

    def summary(self) -> dict:
        return {"status": self.status, "out_dir": str(self.out_dir), "grid": {a.name: list(a.values) for a in self.axes},
                "reused": self.reused, "flown": self.flown, "seconds": self.seconds, "report": self.report,
                "points": self.points}


class LocalPool:
    """Points on a local process pool (spawned workers, one thread each); a worker that dies
    breaks the pool: it is rebuilt and the unfinished points go again."""

    def __init__(self, workers: int):
        self.workers = workers
        self.pool: cf.ProcessPoolExecutor | None = None

    def __enter__(self):
        self._env = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
        os.environ.update(SINGLE_THREAD_ENV)  # inherited by the spawned workers
        self._start()
        return self

    def _start(self):
        self.pool = cf.ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"))

    def __exit__(self, *exc):
        self.pool.shutdown(wait=True, cancel_futures=True)
        for k, v in self._env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v

    def submit(self, *args):
        return self.pool.submit(run_point, *args)

    def wait(self, futures) -> tuple[set, set]:
        return cf.wait(futures, return_when=cf.FIRST_COMPLETED)

    @staticmethod
    def outcome(future):
        """(record, None), or (None, why) when the worker died under the point."""
        try:
            return future.result(), None
        except cf.process.BrokenProcessPool as exc:
            return None, f"its worker died ({exc})"

    def again(self, failed: list[str], running: dict, jobs: dict) -> dict:
        """A dead worker broke the pool under every running point: rebuild it and resubmit the
        failed and the running points. Returns what runs now (future -> point id)."""
        self.pool.shutdown(wait=False, cancel_futures=True)
        self._start()
        return {self.submit(*jobs[pid]): pid for pid in [*failed, *running.values()]}


class DaskPool:
    """Points on a Dask cluster (``dask.distributed``): the scheduler re-runs a task whose
    worker died, and a task that fails for good comes back here as a failed point."""

    def __init__(self, address: str):
        self.address = address

    def __enter__(self):
        try:
            from distributed import Client
        except ImportError:
            raise CampaignError("--dask needs dask.distributed: pip install 'distributed'") from None
        try:
            self.client = Client(self.address, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise CampaignError(f"--dask {self.address}: no Dask scheduler there ({exc})") from None
        return self

    def __exit__(self, *exc):
        self.client.close()

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def submit(self, *args):
        return self.client.submit(run_point, *args, pure=False, retries=2, key=f"swingdamp-point-{args[3]}")

    def wait(self, futures):
        from distributed import wait
        res = wait(list(futures), return_when="FIRST_COMPLETED")
        return set(res.done), set(res.not_done)

    @staticmethod
    def outcome(future):
        try:
            return future.result(), None
        except Exception as exc:  # noqa: BLE001 - the cluster's account of a lost or failed task
            return None, f"{type(exc).__name__}: {exc}"

    def again(self, failed: list[str], running: dict, jobs: dict) -> dict:
        """Only the failed points go again; the others run on."""
        return {**running, **{self.submit(*jobs[pid]): pid for pid in failed}}


def run_campaign(plan, base_scenario, axes: list[GridAxis], seeds: Iterable[int], out_dir: Path, *,
                 workers: int = 1, dask: str | None = None, retries: int = 2, point_reports: bool = True,
                 say: Callable[[str], None] = lambda m: None) -> CampaignResult:
    """Fly every point not yet finished in ``out_dir``; write the results table and report."""
    from swingdamp.sim.scenario import ScenarioError

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    points = grid_points(axes, seeds)
    jobs, records = {}, {}
    for pt in points:
        try:
            scen = point_scenario(base_scenario, axes, pt)
        except ScenarioError as exc:
            raise CampaignError(f"grid point {pt.id}: {exc}") from None
        digest = flight_hash(plan, scen)
        done = out_dir / pt.folder / POINT
        if done.is_file():
            try:
                rec = json.loads(done.read_text())
            except json.JSONDecodeError:
                rec = {}
            if rec.get("hash") == digest:
                records[pt.id] = rec
                continue
        jobs[pt.id] = (plan, scen, str(out_dir / pt.folder), pt.id, pt.params(), digest, point_reports)
    result = CampaignResult(out_dir, axes, reused=len(records))
    (out_dir / "campaign-spec.json").write_text(json.dumps(
        {"grid": {a.name: {"key": a.key, "values": list(a.values)} for a in axes}, "seeds": sorted({p.seed for p in points}),
         "plan": plan.as_dict(), "base_scenario": dataclasses.asdict(base_scenario)}, indent=1, default=str))
    total = len(points)
    say(f"campaign: {total} points ({len(records)} already done in {out_dir}), {len(jobs)} to fly on "
        f"{'the Dask cluster at ' + dask if dask else f'{workers} local worker(s)'}")
    t0 = time.monotonic()
    if jobs:
        pool = DaskPool(dask) if dask else LocalPool(workers)
        with pool:
            _drive(pool, jobs, records, total, retries, t0, say)
    result.flown = len(jobs)
    result.seconds = time.monotonic() - t0
    result.points = [records[p.id] for p in points]
    write_results(result)
    from swingdamp.report.campaign import write_campaign_report

    result.report = str(write_campaign_report(out_dir, result.summary()))
    write_results(result)
    return result


def _drive(pool, jobs: dict, records: dict, total: int, retries: int, t0: float, say) -> None:
    attempts = {pid: 0 for pid in jobs}
    running = {pool.submit(*args): pid for pid, args in jobs.items()}
    flown = 0
    while running:
        done, _ = pool.wait(set(running))
        failed = []
        for fut in done:
            pid = running.pop(fut)
            rec, why = pool.outcome(fut)
            if rec is None:
                attempts[pid] += 1
                if attempts[pid] <= retries:
                    say(f"campaign: point {pid}: {why}; flying it again (attempt {attempts[pid] + 1})")
                    failed.append(pid)
                    continue
                rec = {"id": pid, "params": jobs[pid][4], "hash": jobs[pid][5], "folder": Path(jobs[pid][2]).name,
                       "status": f"failed: {why}, {attempts[pid]} times", "controllers": {}, "fits": {}}
            records[pid] = rec
            flown += 1
            elapsed = time.monotonic() - t0
            eta = elapsed / flown * (total - len(records))
            say(f"campaign: {len(records)}/{total} points done ({pid}: {rec['status']}), "
                f"{elapsed:.0f} s so far, ETA {eta:.0f} s")
        if failed:
            running = pool.again(failed, running, jobs)


def write_results(result: CampaignResult) -> None:
    """``campaign.csv`` (point x controller x step, every figure of merit) and ``campaign.json``."""
    import csv

    from swingdamp.mission import json_clean

    names = [a.name for a in result.axes]
    keys = [k for k, _, _ in FIELDS]
    path = result.out_dir / RESULTS_CSV
    with open(path.with_suffix(".csv.tmp"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point", *names, "seed", "status", "controller", "step", *keys])
        for p in result.points:
            params = [p["params"].get(n, "") for n in names] + [p["params"].get("seed", "")]
            ctls = p.get("controllers") or {}
            if not ctls:
                w.writerow([p["id"], *params, p["status"], "", "", *[""] * len(keys)])
            for ctl, steps in ctls.items():
                for s in steps or [{}]:
                    w.writerow([p["id"], *params, p["status"], ctl, s.get("step", ""),
                                *[_cell(s.get(k)) for k in keys]])
    path.with_suffix(".csv.tmp").replace(path)
    tmp = result.out_dir / (RESULTS_JSON + ".tmp")
    tmp.write_text(json.dumps(json_clean(result.summary()), indent=1, default=str))
    tmp.replace(result.out_dir / RESULTS_JSON)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "nan")
    return str(v)
