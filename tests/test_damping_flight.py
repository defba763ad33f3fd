"""Damping flights over real UDP against `python -m sim --speed 10`, sensor noise on, models
fitted to an identification flight of the same plant (DESIGN.md S1 and S3)."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from companion.ident.pipeline import fit_logs
from companion.logs import read_log
from tests.id_flights import id_flight
from tests.sim_process import ROOT, SimProcess, free_udp_port

MQ, MP, L = 0.796, 0.3, 2.0
SWING_PERIOD = 2 * math.pi / math.sqrt(9.80665 * (MQ + MP) / (MQ * L))

PLAN = """
name = "test_damping"
[flight]
takeoff_altitude_m = 2.5
[safety]
max_horizontal_speed_mps = 2.5
max_acceleration_mps2 = 4.0
geofence_radius_m = 60.0
[damping]
controllers = {controllers}
settle_s = 5.0
steps = [[1.0, {dwell}], [0.0, 10.0], [-1.0, {dwell}], [0.0, 10.0]]
"""


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    log = id_flight(MP, L)
    dm, _ = fit_logs([log], "dmdc")
    gm, _ = fit_logs([log], "greybox")
    return [str(dm.save(d / "dmdc.json")), str(gm.save(d / "greybox.json"))]


def fly(tmp_path, models, controllers, dwell, scenario_text=None):
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN.format(controllers=json.dumps(controllers), dwell=dwell))
    args = []
    if scenario_text:
        sc = tmp_path / "scenario.toml"
        sc.write_text(scenario_text)
        args = ["--scenario", str(sc)]
    else:
        args = ["--payload-mass", str(MP), "--cable-length", str(L)]
    port = free_udp_port()
    cmd = [sys.executable, "-m", "companion.cli", "fly", "--plan", str(plan), "--connect",
           f"udpin://127.0.0.1:{port}", "--out", str(tmp_path / "out"), "--json"]
    for m in models:
        cmd += ["--model", m]
    # the companion first, so that the plant's clock starts when the companion is listening: the
    # flight's timeline in vehicle time is then the same from run to run
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "waiting for the autopilot" in line:
            break
    with SimProcess(port, *args, speed=10.0):
        out, err = proc.communicate(timeout=300)
    r = subprocess.CompletedProcess(cmd, proc.returncode, "".join(lines) + out, err)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1]), r.stdout


def test_s1_lqr_and_mpc_stop_the_swing_the_pid_does_not(tmp_path, models):
    summary, out = fly(tmp_path, models, ["PID", "LQR", "MPC"], 22.0)
    print(out[out.find("first step"):])
    c = summary["controllers"]
    for figures in c.values():  # null in the JSON means "never"
        figures.update({k: math.inf for k, v in figures.items() if v is None and k.startswith("swing")})
    for name in ("LQR", "MPC"):
        assert c[name]["swing_settling_s"] <= 2 * SWING_PERIOD, (name, c[name])
        assert c[name]["overshoot"] <= 0.15, (name, c[name])
        assert c[name]["steady_state_error"] <= 0.02, (name, c[name])
        assert c[name]["compute_p99_us"] > 0
    slowest = max(c["LQR"]["swing_settling_s"], c["MPC"]["swing_settling_s"])
    assert c["PID"]["swing_settling_s"] >= 2 * slowest, c
    # the logs carry the controller's state and compute time, and the setpoints sent
    log = read_log(summary["damping"]["MPC"]["log"])
    steps = log["step"] == 1
    assert np.isfinite(log["compute_s"][steps]).all() and np.isfinite(log["n_d_hat"][steps]).all()
    assert np.isfinite(log["sp_a_n"][steps]).all() and np.isnan(log["sp_v_n"][steps]).all()
    pid = read_log(summary["damping"]["PID"]["log"])
    assert np.isfinite(pid["sp_v_n"]).all()


S3 = """
name = "S3"
seed = 3
[payload]
mass_kg = 0.3
cable_length_m = 2.0
[[wind.steps]]
t_s = {t_gust}
velocity_mps = [2.0, 0.0, 0.0]
"""


def test_s3_mpc_rejects_a_wind_step(tmp_path, models):
    t_gust = 19.0  # vehicle time: about 8 s into the first step of this plan (which starts near 11 s)
    summary, _ = fly(tmp_path, models, ["MPC"], 24.0, S3.format(t_gust=t_gust))
    log = read_log(summary["damping"]["MPC"]["log"])
    t, v, step = log["t"], log["v_n"], log["step"]
    t_step = t[step == 1][0]
    print(f"step at t = {t_step:.2f} s, gust at {t_gust} s ({t_gust - t_step:.1f} s into the step)")
    assert 5.0 <= t_gust - t_step <= 11.0, (t_step, t_gust)  # the gust comes well into the step
    window = (t >= t_gust + 6.0) & (t < t_gust + 8.0)
    print(f"mean velocity error 6-8 s after the gust: {v[window].mean() - 1.0:+.4f} m/s")
    assert abs(v[window].mean() - 1.0) <= 0.02
    assert np.abs(v[(t >= t_gust) & (t < t_gust + 3.0)] - 1.0).max() > 0.03  # the gust did push it
