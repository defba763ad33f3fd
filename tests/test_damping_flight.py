"""Damping flights in lockstep (the companion's stages against the plant's PX4 protocol in
process, real MAVLink bytes, deterministic), sensor noise on, models fitted to an
identification flight of the same plant (DESIGN.md S1 and S3)."""

import math

import numpy as np
import pytest

from swingdamp.fit.model import ModelKind
from swingdamp.fit.pipeline import fit_logs
from swingdamp.logs import read_log
from swingdamp.sim.lockstep import run_lockstep
from swingdamp.plan.flight_plan import plan_from_mapping
from swingdamp.sim.params import PayloadParams, Scenario, WindParams, WindStep
from tests.id_flights import id_flight

MQ, MP, L = 0.796, 0.3, 2.0
SWING_PERIOD = 2 * math.pi / math.sqrt(9.80665 * (MQ + MP) / (MQ * L))


def damping_plan(controllers, dwell):
    return plan_from_mapping({
        "name": "test_damping",
        "safety": {"max_horizontal_speed_mps": 2.5, "max_acceleration_mps2": 4.0, "geofence_radius_m": 60.0},
        "damping": {"controllers": controllers, "settle_s": 5.0,
                    "steps": [[1.0, dwell], [0.0, 10.0], [-1.0, dwell], [0.0, 10.0]]}})


@pytest.fixture(scope="module")
def models():
    log = id_flight(MP, L)
    dm, _ = fit_logs([log], "dmdc")
    gm, _ = fit_logs([log], "greybox")
    return {ModelKind.DELAY: dm, ModelKind.PHYSICAL: gm}


def fly(tmp_path, models, controllers, dwell, scenario=None):
    scenario = scenario or Scenario(payload=PayloadParams(mass_kg=MP, cable_length_m=L))
    result = run_lockstep(damping_plan(controllers, dwell), scenario, tmp_path, models=models, report=False)
    assert result.status.value == "ok", result.status_text
    return result


def test_s1_lqr_and_mpc_stop_the_swing_the_pid_does_not(tmp_path, models):
    result = fly(tmp_path, models, ["PID", "LQR", "MPC"], 22.0)
    from swingdamp.report.metrics import format_table
    print(format_table(result.controllers))
    c = result.controllers
    for name in ("LQR", "MPC"):
        assert c[name]["swing_settling_s"] <= 2 * SWING_PERIOD, (name, c[name])
        assert c[name]["overshoot"] <= 0.15, (name, c[name])
        assert c[name]["steady_state_error"] <= 0.02, (name, c[name])
        assert c[name]["compute_p99_us"] > 0
    slowest = max(c["LQR"]["swing_settling_s"], c["MPC"]["swing_settling_s"])
    assert c["PID"]["swing_settling_s"] >= 2 * slowest, c
    # the logs carry the controller's state and the setpoints sent; compute times lie beside them
    runs = {r.name: r for r in result.damping}
    log = read_log(runs["MPC"].log)
    steps = log["step"] == 1
    assert np.isfinite(log["n_d_hat"][steps]).all()
    assert np.isfinite(log["sp_a_n"][steps]).all() and np.isnan(log["sp_v_n"][steps]).all()
    compute = np.loadtxt(runs["MPC"].compute_log, delimiter=",", skiprows=1)
    assert len(compute) == len(log) and np.nanmax(compute[:, 1]) > 0
    pid = read_log(runs["PID"].log)
    assert np.isfinite(pid["sp_v_n"]).all()


def test_s3_mpc_rejects_a_wind_step(tmp_path, models):
    t_gust = 20.0  # vehicle time: about 8 s into the first step of this plan
    s3 = Scenario(name="S3", seed=3, payload=PayloadParams(mass_kg=MP, cable_length_m=L),
                  wind=WindParams(steps=(WindStep(t_s=t_gust, velocity_mps=(2.0, 0.0, 0.0)),)))
    result = fly(tmp_path, models, ["MPC"], 24.0, s3)
    log = read_log(result.damping[0].log)
    t, v, step = log["t"], log["v_n"], log["step"]
    t_step = t[step == 1][0]
    print(f"step at t = {t_step:.2f} s, gust at {t_gust} s ({t_gust - t_step:.1f} s into the step)")
    assert 5.0 <= t_gust - t_step <= 11.0, (t_step, t_gust)  # the gust comes well into the step
    window = (t >= t_gust + 6.0) & (t < t_gust + 8.0)
    print(f"mean velocity error 6-8 s after the gust: {v[window].mean() - 1.0:+.4f} m/s")
    assert abs(v[window].mean() - 1.0) <= 0.02
    assert np.abs(v[(t >= t_gust) & (t < t_gust + 3.0)] - 1.0).max() > 0.03  # the gust did push it
