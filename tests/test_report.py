"""The run report: a short lockstep mission writes report.html and its PNGs; the figures the
report recomputes from the logs are the mission's own; an aborted run and a run that left no
summary still get a report; the page renders in headless Chromium with every image and table."""

import json
import math
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from types import SimpleNamespace

import pytest

from swingdamp.mission import MissionStatus
from swingdamp.sim.lockstep import run_lockstep
from swingdamp.plan.flight_plan import plan_from_mapping
from swingdamp.report.html import write_report
from swingdamp.report.metrics import FIELDS
from swingdamp.report.run import load_run
from swingdamp.sim.params import Scenario
from swingdamp.sim.process import ROOT

ARTEFACTS = Path(os.environ.get("SWINGDAMP_TEST_ARTEFACTS", ROOT / "test-artefacts"))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PNGS = ("step-responses", "acceleration-setpoints", "identification-fit", "swing-spectrum", "compute-time",
        "transfer-limit")


def short_plan(**damping):
    """id_then_damp with a shorter identification (14 steps) and two damping steps (+1, then -1 m/s: back to the start)."""
    data = tomllib.loads((ROOT / "flightplans" / "id_then_damp.toml").read_text())
    data["identification"]["generated"]["count"] = 14
    data["damping"]["steps"] = [[1.0, 12.0], [-1.0, 12.0]]
    data["damping"].update(damping)
    return plan_from_mapping(data, "short")


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "run"
    result = run_lockstep(short_plan(), Scenario(seed=3), out)
    assert result.status is MissionStatus.OK, result.status_text
    return result, out


def test_every_mission_ends_with_its_report_and_figures(mission):
    result, out = mission
    assert result.report == str(out / "report.html")
    for name in PNGS:
        png = (out / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["report"] == result.report
    assert summary["scenario"]["seed"] == 3 and "matplotlib" in summary["versions"]


def test_the_report_recomputes_the_missions_own_figures_from_the_logs(mission):
    result, out = mission
    run = load_run(out)
    assert [c.name for c in run.controllers] == ["PID", "LQR", "MPC"]
    for r, c in zip(result.damping, run.controllers):
        assert len(c.steps) == len(r.steps) == 2
        for a, b in zip(r.steps, c.steps):
            for key, va in a.items():
                vb = b[key]
                if key.startswith("compute_"):  # the compute log keeps 9 significant digits
                    assert va == pytest.approx(vb, rel=1e-8, nan_ok=True), (r.name, key)
                else:
                    assert (va == vb) or (math.isnan(va) and math.isnan(vb)), (r.name, key, va, vb)


def test_an_aborted_run_keeps_the_finished_controllers_figures(mission, tmp_path):
    """The pilot aborts during the LQR: the report still has the PID's steps, and a folder
    whose summary.json is gone (the process was killed) is reported from its logs."""
    import asyncio

    _, done = mission
    out = tmp_path / "aborted"
    holder = {}

    def progress(p):
        if p.stage == "damping LQR" and p.step == 1:
            holder["abort"].set()

    async def fly():
        from swingdamp.mission import run_mission
        from swingdamp.sim.lockstep import lockstep_vehicle
        holder["abort"] = asyncio.Event()
        plan = short_plan()
        for name in ("model-dmdc.json", "model-greybox.json"):
            shutil.copy(done / name, tmp_path / name)
        from swingdamp.cli import _load_models
        models = _load_models([tmp_path / "model-dmdc.json", tmp_path / "model-greybox.json"])
        return await run_mission(lockstep_vehicle(plan, Scenario(seed=3)), plan, out, models=models,
                                 events=SimpleNamespace(progress=progress), abort=holder["abort"])
    result = asyncio.run(fly())
    assert result.status is MissionStatus.INTERRUPTED
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["damping"]["PID"]["steps"]) == 2 and summary["damping"]["LQR"]["steps"] == []
    html = (out / "report.html").read_text()
    assert 'id="metrics-step-1"' in html and "interrupted" in html
    (out / "summary.json").unlink()
    proc = subprocess.run([sys.executable, "-m", "swingdamp.cli", "report", str(out), "--quiet"], cwd=ROOT,
                          capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert proc.returncode == 0, proc.stderr
    html = (out / "report.html").read_text()
    assert "left no summary.json" in html and 'id="metrics-step-2"' in html


def test_report_of_a_folder_that_is_no_run_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "swingdamp.cli", "report", str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "not a swingdamp run folder" in proc.stderr


@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed (Debian package chromium; "
                                             ".ci/run installs it)")
def test_the_report_renders_in_headless_chromium(mission):
    from playwright.sync_api import sync_playwright

    _, out = mission
    ARTEFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--no-first-run"])
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            requests = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto((out / "report.html").resolve().as_uri(), wait_until="load")
            images = page.evaluate("Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth])")
            tables = page.evaluate("Array.from(document.querySelectorAll('table')).map(t => t.id)")
            rows = page.evaluate("document.querySelectorAll('#metrics-step-1 tbody tr').length")
            page.screenshot(path=str(ARTEFACTS / "report-page.png"), full_page=True)
        finally:
            browser.close()
    assert len(images) == len(PNGS)
    assert all(complete and width > 0 for _, complete, width in images), images
    assert {"overview", "metrics-step-1", "metrics-step-2", "models", "provenance"} <= set(tables)
    assert rows == len(FIELDS)  # every figure of merit (DESIGN.md section 8, and the swing across the step)
    assert all(u.startswith(("file:", "data:")) for u in requests), requests  # no network at view time
    assert (ARTEFACTS / "report-page.png").stat().st_size > 50_000


def test_a_paused_step_is_left_out_and_the_report_replays_the_pause(mission, tmp_path):
    """A pause (as a ground station's MQTT ``pause``) during the LQR's first step: the schedule
    stands still for 4 s of hover, resumes, and that step's figures are left out, by the
    mission and by the report (which replays the schedule clock over the log)."""
    import asyncio

    from swingdamp.cli import _load_models
    from swingdamp.mission import run_mission
    from swingdamp.sim.lockstep import lockstep_vehicle

    _, done = mission
    out = tmp_path / "paused"
    models = _load_models([done / "model-dmdc.json", done / "model-greybox.json"])
    pause = asyncio.Event()
    marks = {}

    def progress(p):
        if p.stage == "damping LQR" and p.step == 1 and "on" not in marks and p.t_s > marks.setdefault("t1", p.t_s) + 3:
            marks["on"] = p.t_s
            pause.set()
        if pause.is_set() and p.t_s >= marks["on"] + 4.0:
            pause.clear()

    async def fly():
        plan = short_plan(controllers=["PID", "LQR"])
        return await run_mission(lockstep_vehicle(plan, Scenario(seed=3)), plan, out, models=models,
                                 events=SimpleNamespace(progress=progress), pause=pause)
    result = asyncio.run(fly())
    assert result.status is MissionStatus.OK, result.status_text
    lqr = next(r for r in result.damping if r.name == "LQR")
    assert [s["step"] for s in lqr.steps] == [2]
    run = load_run(out)
    c = next(c for c in run.controllers if c.name == "LQR")
    assert c.paused_steps == [1]
    for x, y in zip(c.steps, lqr.steps):
        for k in x:
            assert x[k] == pytest.approx(y[k], rel=1e-8, nan_ok=True), (k, x[k], y[k])
    assert len(c.steps) == len(lqr.steps)
    assert 130 <= sum(1 for x in c.log["stage"] if x.endswith("paused")) <= 136  # 4 s at Ts = 0.03 s


def _same(a, b):
    return all(x.keys() == y.keys() and all(x[k] == pytest.approx(y[k], rel=1e-8, nan_ok=True) for k in x)
               for x, y in zip(a, b)) and len(a) == len(b)
