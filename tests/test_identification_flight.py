"""The identification flight end to end: `swingdamp fly` against `python -m swingdamp.sim --speed 10` (or
the speed the machine sustains, tests.sim_process.flight_speed) over real UDP, and the companion
surviving the plant being killed mid-flight."""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from swingdamp.logs import read_log
from swingdamp.plan.flight_plan import load_plan
from tests.sim_process import M, MavClient, flight_speed
from swingdamp.sim.process import ROOT, SimProcess, free_udp_port

PLAN = ROOT / "flightplans" / "id_only.toml"


def swingdamp(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "swingdamp.cli", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT / "src")}, **kw)


def test_identification_flight_over_udp(tmp_path):
    """flightplans/id_only.toml cut to 9 of its 30 steps (three returns to the start): the
    mechanism over UDP is the same for every step; the whole 30-step flight over UDP is flown by
    test_demo.py (inside the demo's mission) and in lockstep by tests/id_flights.py."""
    short = tmp_path / "id_only.toml"
    short.write_text(PLAN.read_text().replace("count = 30", "count = 9"))
    plan = load_plan(short)
    assert len(plan.identification.steps) == 9
    port = free_udp_port()
    with SimProcess(port, speed=flight_speed(10.0)) as sim:
        fly = swingdamp("fly", "--plan", str(short), "--connect", f"udpin://127.0.0.1:{port}", "--out",
                        str(tmp_path / "out"), "--json")
        out, err = fly.communicate(timeout=240)
        assert fly.returncode == 0, out + err
        summary = json.loads(out.strip().splitlines()[-1])
        flown_s = plan.identification.settle_s + sum(step.dwell_s for step in plan.identification.steps)
        assert summary["status"] == "ok" and summary["rows"] >= 0.95 * flown_s / 0.03
        # PX4 gains are back to their old values
        c = MavClient()
        c.peer = ("127.0.0.1", sim.port)
        assert c.param_set("MPC_XY_VEL_P_ACC", 1.8) == pytest.approx(1.8)  # echo of the value in force...

        c.send(M.MAVLink_param_request_read_message(1, 1, b"MPC_XY_VEL_I_ACC", -1))
        pv = c.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_XY_VEL_I_ACC")
        assert pv.param_value == pytest.approx(0.4)
        c.close()
    assert "restored MPC_XY_VEL_P_ACC = 1.8" in out and "restored MPC_XY_VEL_I_ACC = 0.4" in out
    log = read_log(summary["log"])
    assert len(log) == summary["rows"]
    dt = np.diff(log["t"])
    assert dt.max() <= 2 * 0.03 + 1e-9 and np.median(dt) == pytest.approx(0.03)
    assert log.meta["plan"]["name"] == "id_only" and log.meta["status"] == "ok"
    # the velocity follows each step (last second of each step within 0.2 m/s: the PID is lightly
    # damped with a payload), and overall
    steps = log["step"]
    for k, step in enumerate(plan.identification.steps, 1):
        sel = np.where(steps == k)[0]
        assert len(sel) > 0
        tail = sel[log["t"][sel] > log["t"][sel[-1]] - 1.0]
        assert np.abs(log["v_n"][tail] - step.v_n_mps).mean() < 0.2, k
    assert np.corrcoef(log["v_n"], log["sp_v_n"])[0, 1] > 0.9
    assert np.nanstd(log["a_n_sp"]) > 0.2  # the autopilot's acceleration setpoint moves
    assert np.nanmax(np.abs(np.degrees(log["theta_n"]))) > 5.0  # the payload swings
    assert set(log["mode"]) == {"OFFBOARD"}


def test_companion_survives_the_plant_being_killed(tmp_path):
    port = free_udp_port()
    sim = SimProcess(port, speed=flight_speed(10.0))
    fly = swingdamp("fly", "--plan", str(PLAN), "--connect", f"udpin://127.0.0.1:{port}", "--out", str(tmp_path),
                    "--json")
    err_lines = []  # (wall time, line) read by a thread
    reader = threading.Thread(target=lambda: [err_lines.append((time.monotonic(), ln)) for ln in fly.stderr],
                              daemon=True)
    reader.start()
    # wait until the steps are under way
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = fly.stdout.readline()
        if "step  3/" in line:
            break
    else:
        pytest.fail("the flight did not reach step 3")
    sim.proc.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    while time.monotonic() < killed + 5 and not any("LINK LOST" in ln for _, ln in err_lines):
        time.sleep(0.01)
    lost = [t for t, ln in err_lines if "LINK LOST" in ln]
    assert lost and lost[0] - killed < 1.0, err_lines
    fly.wait(timeout=60)
    out = fly.stdout.read()
    assert fly.returncode != 0
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["status"].startswith("failed: link lost")
    log = read_log(summary["log"])
    assert len(log) > 300 and log.meta["status"].startswith("failed: link lost")
    assert np.all(np.diff(log["t"]) <= 0.06 + 1e-9)
    sim.stop()


def test_kill_9_of_the_companion_keeps_the_log_and_the_plant_failsafes(tmp_path):
    """The companion killed mid-flight: the log on disk is readable up to the last second, its
    sidecar says it is incomplete, and the plant leaves OFFBOARD as PX4 would (Return, since
    COM_OBL_RC_ACT falls through to NAV_RCL_ACT without RC)."""
    port = free_udp_port()
    with SimProcess(port, speed=flight_speed(5.0)) as sim:
        fly = swingdamp("fly", "--plan", str(PLAN), "--connect", f"udpin://127.0.0.1:{port}", "--out",
                        str(tmp_path))
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if "step  3/" in fly.stdout.readline():
                break
        else:
            pytest.fail("the flight did not reach step 3")
        time.sleep(1.5)
        fly.send_signal(signal.SIGKILL)
        fly.wait(10)
        log = read_log(tmp_path / "identification.csv")
        assert log.meta["status"].startswith("incomplete") and len(log) > 100
        assert np.all(np.diff(log["t"]) <= 0.06 + 1e-9) and log["step"].max() >= 3  # up to the last second
        c = MavClient()
        c.peer = ("127.0.0.1", sim.port)
        c.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        c.wait_mode(4, 5, timeout=10.0)  # AUTO.RTL: the offboard-loss failsafe
        c.close()


def test_a_companion_started_before_the_plant_waits_for_its_heartbeat(tmp_path):
    plan = tmp_path / "short.toml"
    plan.write_text('name = "short"\n[identification]\nsettle_s = 1.0\nsteps = [[1.0, 3.0], [0.0, 3.0]]\n')
    port = free_udp_port()
    fly = swingdamp("fly", "--plan", str(plan), "--connect", f"udpin://127.0.0.1:{port}", "--out", str(tmp_path),
                    "--json")
    time.sleep(3.0)  # nothing is there yet
    assert fly.poll() is None
    with SimProcess(port, speed=flight_speed(10.0)):
        out, err = fly.communicate(timeout=120)
    assert fly.returncode == 0, out + err
    assert json.loads(out.strip().splitlines()[-1])["status"] == "ok"
