"""Campaigns: every grid point's whole mission in lockstep, on a local process pool (via the
CLI, with --json) and on a Dask LocalCluster; the same figures either way; resumable; a worker
killed under a point has the point flown again."""

import json
import os
import subprocess
import sys
import threading
import time

import pytest

from swingdamp.sim.campaign import CampaignError, parse_grid, run_campaign
from swingdamp.plan.flight_plan import load_plan
from swingdamp.sim.params import Scenario
from swingdamp.sim.process import ROOT
from tests.plant_helpers import short_plan_file

GRID = "payload_mass=0.2,0.3"


def figures_of(points):
    """Every point's figures without the machine-dependent compute times."""
    return {p["id"]: {c: [{k: v for k, v in s.items() if not k.startswith("compute_")} for s in steps]
                      for c, steps in p["controllers"].items()} for p in points}


@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("campaign")
    plan = short_plan_file(tmp)
    out = tmp / "out"
    cmd = [sys.executable, "-m", "swingdamp.cli", "campaign", "--grid", GRID, "--plan", str(plan), "--workers", "2",
           "--out", str(out), "--json", "--no-point-reports"]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode in (0, 3), proc.stdout[-3000:] + proc.stderr[-3000:]
    return plan, out, cmd, env, proc, json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_campaign_flies_every_point_with_every_controllers_figures(local_campaign):
    _, out, _, _, proc, summary = local_campaign
    assert summary["flown"] == 2 and summary["reused"] == 0
    assert [p["params"] for p in summary["points"]] == [{"payload_mass": 0.2, "seed": 0},
                                                        {"payload_mass": 0.3, "seed": 0}]
    for p in summary["points"]:
        assert p["status"].startswith(("ok", "degraded")), p["status"]
        assert set(p["controllers"]) == {"PID", "LQR", "MPC"}
        assert all(len(steps) == 2 for steps in p["controllers"].values())
    assert "2/2 points done" in proc.stdout and "ETA" in proc.stdout
    rows = (out / "campaign.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2 * 3 * 2  # header + point x controller x step
    html = (out / "report.html").read_text()
    assert 'id="fig-settling-heatmaps"' in html and 'id="points"' in html
    assert (out / "settling-heatmaps.png").stat().st_size > 10_000


def test_a_campaign_run_again_keeps_its_finished_points(local_campaign):
    _, out, cmd, env, _, first = local_campaign
    before = {p["folder"]: (out / p["folder"] / "point.json").stat().st_mtime_ns for p in first["points"]}
    t0 = time.monotonic()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    again = json.loads(proc.stdout.strip().splitlines()[-1])
    assert again["flown"] == 0 and again["reused"] == 2 and time.monotonic() - t0 < 30
    assert figures_of(again["points"]) == figures_of(first["points"])
    assert before == {f: (out / f / "point.json").stat().st_mtime_ns for f in before}


def test_the_same_campaign_on_a_dask_cluster_gives_the_same_figures(local_campaign, tmp_path):
    from distributed import LocalCluster

    plan_path, _, _, _, _, first = local_campaign
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      env={"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}) as cluster:
        result = run_campaign(load_plan(plan_path), Scenario(), [parse_grid(GRID)], [0], tmp_path / "dask",
                              dask=cluster.scheduler_address, point_reports=False)
    assert result.flown == 2
    assert figures_of(result.summary()["points"]) == figures_of(first["points"])


def test_a_worker_killed_under_a_point_has_the_point_flown_again(local_campaign, tmp_path):
    import multiprocessing
    import signal

    plan_path, _, _, _, _, first = local_campaign
    said, killed = [], []

    def killer():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            kids = [p for p in multiprocessing.active_children() if p.pid]
            if len(kids) >= 2:
                time.sleep(3.0)  # both points under way
                os.kill(kids[0].pid, signal.SIGKILL)
                killed.append(kids[0].pid)
                return
            time.sleep(0.1)
    t = threading.Thread(target=killer, daemon=True)
    t.start()
    result = run_campaign(load_plan(plan_path), Scenario(), [parse_grid(GRID)], [0], tmp_path / "killed",
                          workers=2, point_reports=False, say=said.append)
    t.join(5)
    assert killed, "no worker to kill"
    assert any("died" in m and "flying it again" in m for m in said), said
    assert figures_of(result.summary()["points"]) == figures_of(first["points"])


def test_bad_grids_are_one_line(tmp_path):
    for bad in ("payload_mass", "payload_mass=", "payload_mass=a,b", "payload_mass=0.1,0.1"):
        with pytest.raises(CampaignError):
            parse_grid(bad)
    proc = subprocess.run([sys.executable, "-m", "swingdamp.cli", "campaign", "--grid", "payload.nope=1,2",
                           "--out", str(tmp_path / "bad")], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "payload.nope" in proc.stderr, proc.stderr
