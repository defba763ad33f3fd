"""Damping without a payload-angle sensor (issue 16): the IMU's specific force from the plant,
the cable-angle inversion, the estimator in the damping flight against the sensor."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swingdamp.fit.accelerometer import body_to_ned, cable_angles
from swingdamp.fit.model import ModelKind
from swingdamp.fit.pipeline import fit_logs
from swingdamp.fit.signals import thrust_tilt_tangents
from swingdamp.fit.sensorless import NoPayload
from swingdamp.logs import FlightLog, read_log
from swingdamp.mission import MissionStatus
from swingdamp.sim.lockstep import run_lockstep
from swingdamp.plan.flight_plan import PlanError, plan_from_mapping
from swingdamp.sim.dynamics import unit_from_angles
from swingdamp.sim.params import GRAVITY_MPS2, MassStep, NoiseParams, PayloadKind, PayloadParams, Scenario
from swingdamp.sim.plant import Plant
from tests.id_flights import id_flight, id_plan

angle = st.floats(-0.5, 0.5)


@settings(max_examples=100, deadline=None)
@given(angle, angle, st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-3.0, 3.0),
       st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(0.0, 0.2))
def test_the_inversion_recovers_the_cable_angles_from_the_specific_force(tn, te, roll, pitch, yaw, vn, ve, c):
    """f_body = R^T (T_c r - c v) / m_Q with T_c = m_p g: inverted, the projected angles come back."""
    mq, mp = 0.8, 0.2
    R = body_to_ned(roll, pitch, yaw)
    r = unit_from_angles(tn, te)
    v = np.array([vn, ve, 0.0])
    f = R.T @ (mp * GRAVITY_MPS2 * r - c * v) / mq + np.array([0.0, 0.0, -15.0])  # thrust along body z
    scale = mq / (mp * GRAVITY_MPS2)
    got = cable_angles(f, (roll, pitch, yaw), v, (scale, scale), (c / mq, c / mq))
    assert got == pytest.approx((tn, te), abs=1e-9)


def test_body_to_ned_is_a_rotation_whose_z_axis_is_the_thrust_line():
    R = body_to_ned(0.2, -0.3, 1.1)
    assert R @ R.T == pytest.approx(np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    tn, te = thrust_tilt_tangents(np.array([0.2]), np.array([-0.3]), np.array([1.1]))
    assert (-R[0, 2] / R[2, 2], -R[1, 2] / R[2, 2]) == pytest.approx((tn[0], te[0]))


def test_the_plant_streams_the_specific_force_with_the_scenario_bias():
    noise = NoiseParams(accel_mps2=0.0, imu_vibration_mps2=0.0, accel_bias_mps2=(0.03, -0.02, 0.05))
    plant = Plant(Scenario(noise=noise))
    plant.advance(0.5)  # on the ground: the ground holds the weight, the IMU feels -g along body z
    f = plant.telemetry().specific_force_frd
    assert f == pytest.approx((0.03, -0.02, -GRAVITY_MPS2 + 0.05), abs=1e-3)


def test_the_angle_sources_parse_and_bad_ones_are_refused():
    for src in ("estimated", "estimated+debug_vect:PAYLOAD"):
        p = plan_from_mapping({"flight": {"payload_angles": src}, "damping": {"steps": [[1.0, 5.0], [-1.0, 5.0]]}})
        assert p.estimated_angles and p.payload_vector == (None if src == "estimated" else "PAYLOAD")
    with pytest.raises(PlanError, match="estimated"):
        plan_from_mapping({"flight": {"payload_angles": "estimated+none"}})


def plan(angles):
    """Both flights' plan; the MPC flies steps on both (``preview = false``: the MPC previews its
    transfers only on measured angles, so the sensor's figure would be another controller's)."""
    return plan_from_mapping({"name": "sensorless", "flight": {"payload_angles": angles},
                              "damping": {"controllers": ["LQR", "MPC"], "steps": [[1.0, 20.0], [-1.0, 20.0]],
                                          "settle_s": 5.0, "mpc": {"preview": False}}})


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    log = id_flight(0.2, 1.0)
    models = {ModelKind.PHYSICAL: fit_logs([log], "greybox")[0],
              ModelKind.DELAY: fit_logs([log], "dmdc", stabilise=True)[0]}
    sc = Scenario(payload=PayloadParams(mass_kg=0.2, cable_length_m=1.0), seed=4)
    out = tmp_path_factory.mktemp("sensorless")
    return (run_lockstep(plan("debug_vect:PAYLOAD"), sc, out / "sensor", models=models, report=False),
            run_lockstep(plan("estimated+debug_vect:PAYLOAD"), sc, out / "estimated", models=models), out)


def test_the_estimate_tracks_the_sensor_within_a_degree(flights):
    _, est, out = flights
    assert est.status is MissionStatus.OK, est.status_text
    for run in est.damping:
        log = read_log(run.log)
        e = np.column_stack([log["theta_n"] - log["sensor_theta_n"], log["theta_e"] - log["sensor_theta_e"]])
        rms = math.degrees(math.sqrt(np.nanmean(e ** 2)))
        assert rms <= 1.0, (run.name, rms)
        assert np.all(np.isfinite(log["est_sd_n"])) and np.isfinite(log["pseudo_theta_n"]).mean() > 0.99
        assert np.mean(log["payload_probability"] > 0.99) > 0.99, run.name  # the payload is there throughout


def test_lqr_and_mpc_on_the_estimate_settle_within_one_and_a_half_times_the_sensor_figure(flights):
    sensor, est, out = flights
    for name in ("LQR", "MPC"):
        a, b = sensor.controllers[name]["swing_periods"], est.controllers[name]["swing_periods"]
        assert b <= 1.5 * a, (name, a, b)
    assert "LQR" in (out / "estimated" / "report.html").read_text()


def test_estimated_angles_need_a_physical_model(tmp_path):
    log = id_flight(0.2, 1.0)
    dmdc = fit_logs([log], "dmdc", stabilise=True)[0]
    p = plan_from_mapping({"name": "x", "flight": {"payload_angles": "estimated"},
                           "damping": {"controllers": ["MPC"], "steps": [[1.0, 5.0], [-1.0, 5.0]]}})
    result = run_lockstep(p, Scenario(), tmp_path, models={ModelKind.DELAY: dmdc}, report=False)
    assert result.status is MissionStatus.FAILED and "estimated swing angles need" in result.reason


def _blind(log):
    """The log as a vehicle without a payload-angle sensor records it: no swing angles."""
    data = dict(log.data)
    data["theta_n"] = np.full(len(log), np.nan)
    data["theta_e"] = np.full(len(log), np.nan)
    return FlightLog(data, dict(log.meta))


@pytest.mark.parametrize("mp,l", [(0.1, 0.5), (0.2, 1.0), (0.3, 2.0), (0.1, 2.0)])
def test_sensorless_identification_finds_the_cable_from_the_accelerometer(mp, l):
    """Issue 16.2: no angle sensor; l and m_p / m_Q from the accelerometer, then the grey box on
    the estimated angles with the accelerometer's m_p / m_Q and the thrust's total mass. The
    issue's targets: l within 5 %, m_p within 10 % (over the nine grid points, measured: l
    within 1.1 %, m_p within 3.3 %)."""
    _, g = fit_logs([_blind(id_flight(mp, l))], "greybox")
    imu = g.sensorless[0]
    assert abs(imu["cable_length"] / l - 1) <= 0.05, imu
    assert abs(g.cable_length / l - 1) <= 0.05, g.cable_length
    assert abs(imu["mass_ratio"] / (mp / 0.796) - 1) <= 0.10, imu
    assert abs(g.payload_mass / mp - 1) <= 0.10, g.payload_mass
    assert g.mass_ratio_source == "the accelerometer" and g.accelerometer["from"] == "the accelerometer alone"


def test_with_the_sensor_the_accelerometer_is_calibrated_on_its_angles():
    """The grey box carries the inversion's calibration (one linear solve on the sensor's angles):
    m_p / m_Q within 3 % of the plant's, the drag mostly quadratic (the plant's body drag is)."""
    model, g = fit_logs([id_flight(0.2, 1.0)], "greybox")
    cal = model.params["accelerometer"]
    assert cal["from"] == "swing angles" and cal == g.accelerometer
    assert abs(cal["mass_ratio"] / (0.2 / 0.796) - 1) <= 0.03, cal
    assert cal["quadratic_drag_per_g"] > 3 * cal["drag_per_g"] > 0, cal
    assert model.params["hover_thrust"] == pytest.approx(0.357, rel=0.05)


def _no_swing_rms_deg(log) -> float:
    return float(np.degrees(np.sqrt(np.nanmean(log["theta_n"] ** 2 + log["theta_e"] ** 2))))


def test_an_empty_vehicle_flown_with_a_payloads_models_shows_no_swing(tmp_path):
    """Issue 16's no-payload target: the default payload's models, a vehicle without a payload.
    The thrust holding altitude is the bare vehicle's (1 / (1 + r) of the identification's), so
    the estimator weighs the payload at ~0 from the first ticks and estimates no swing (target
    0.5 deg RMS)."""
    log = id_flight(0.2, 1.0)
    models = {ModelKind.PHYSICAL: fit_logs([log], "greybox")[0]}
    p = plan_from_mapping({"name": "bare", "flight": {"payload_angles": "estimated"},
                           "damping": {"controllers": ["LQR"], "steps": [[1.0, 15.0], [-1.0, 15.0]], "settle_s": 3.0}})
    result = run_lockstep(p, Scenario(payload=PayloadParams(kind=PayloadKind.NONE), seed=5), tmp_path, models=models,
                          report=False)
    assert result.status is MissionStatus.OK, result.status_text
    flown = read_log(result.damping[0].log)
    assert _no_swing_rms_deg(flown) <= 0.5
    assert np.mean(flown["payload_probability"] < 0.01) > 0.95


def test_a_dropped_payload_stops_being_estimated(tmp_path):
    """The payload released mid-flight (0.2 kg -> 10 g at t = 20 s, on the first step), the
    re-identification that would follow turned off: within a second the estimator weighs it at
    ~0, and the controllers stop damping a swing that no longer exists. (With it on, the
    re-identification finds no payload and ends the damping flights with that.)"""
    log = id_flight(0.2, 1.0)
    models = {ModelKind.PHYSICAL: fit_logs([log], "greybox")[0]}
    p = plan_from_mapping({"name": "drop", "flight": {"payload_angles": "estimated"},  # no re-identification
                           "damping": {"controllers": ["LQR"], "steps": [[1.0, 15.0], [-1.0, 15.0]], "settle_s": 3.0,
                                       "reidentify": False}})
    drop_s = 20.0
    payload = PayloadParams(mass_kg=0.2, cable_length_m=1.0, mass_steps=(MassStep(t_s=drop_s, mass_kg=0.01),))
    result = run_lockstep(p, Scenario(payload=payload, seed=6), tmp_path, models=models, report=False)
    assert result.status is MissionStatus.OK, result.status_text
    flown = read_log(result.damping[0].log)
    t, prob = flown["t"], flown["payload_probability"]
    assert t[0] < drop_s - 5 and t[-1] > drop_s + 10, (t[0], t[-1])
    assert np.all(prob[(t > t[0] + 1.0) & (t < drop_s)] > 0.99)
    after = t > drop_s + 1.0
    assert np.all(prob[after] < 0.01)
    assert np.degrees(np.nanmax(np.abs(flown["theta_n"][after]))) < 0.5


def test_without_a_payload_the_identification_says_it_found_none(tmp_path):
    scenario = Scenario(payload=PayloadParams(kind=PayloadKind.NONE), seed=2021)
    result = run_lockstep(id_plan(2021, 20), scenario, tmp_path, report=False)
    assert result.status is MissionStatus.OK, result.status_text
    with pytest.raises(NoPayload, match="no payload found: the accelerometer shows no cable pull"):
        fit_logs([read_log(result.log)], "greybox")


def test_the_whole_mission_without_a_sensor(tmp_path):
    """Identification and damping on the accelerometer alone: the plant streams no swing angles
    the companion uses, the identification log has none, and the fit, the design and the damping
    run on the estimate."""
    import tomllib

    from tests.conftest import ROOT

    d = tomllib.loads((ROOT / "flightplans" / "id_then_damp.toml").read_text())
    d["flight"]["payload_angles"] = "estimated"
    result = run_lockstep(plan_from_mapping(d), Scenario(seed=4), tmp_path, report=False)
    assert result.status is MissionStatus.OK, result.status_text
    assert not np.isfinite(read_log(tmp_path / "identification.csv")["theta_n"]).any()
    phys = result.fits["physical"]
    assert abs(phys.cable_length - 1.0) <= 0.05 and phys.sensorless is not None
    for name in ("LQR", "MPC"):
        assert result.controllers[name]["swing_periods"] <= 2.0, (name, result.controllers[name])
    assert result.controllers["PID"]["swing_periods"] >= 2 * result.controllers["LQR"]["swing_periods"]


UDP_PLAN = """name = "sensorless_udp"
[flight]
payload_angles = "debug_vect:PAYLOAD"
[safety]
max_horizontal_speed_mps = 2.5
geofence_radius_m = 40.0
[damping]
controllers = ["LQR", "MPC"]
settle_s = 5.0
steps = [[1.0, 20.0], [-1.0, 20.0]]
"""


def test_over_udp_the_estimate_tracks_the_sensor_within_a_degree(tmp_path):
    """The smaller tier over real UDP (`python -m swingdamp.sim` at 5x, `swingdamp fly`): LQR and MPC
    damping flights on the estimate (the sensor logged beside it): the estimate within
    the issue's 1 deg RMS of the sensor, the payload weighed present, no hand-back. The settling
    ratio is the lockstep benchmark's (benchmarks/sensorless.py): over UDP on these 2-core
    machines it depends on the load (7 runs at 5x: the LQR within 1.5x in 6, the MPC settled in
    5; the others left 0.6 deg RMS of swing, just over the 1 deg band; one CI run with a 225 ms
    loop latency failed other UDP tests too)."""
    import json
    import subprocess
    import sys

    from swingdamp.sim.process import ROOT, SimProcess, free_udp_port

    log = id_flight(0.2, 1.0)
    paths = []
    for kind, method in ((ModelKind.PHYSICAL, "greybox"), (ModelKind.DELAY, "dmdc")):
        model = fit_logs([log], method, stabilise=method == "dmdc")[0]
        paths += ["--model", str(model.save(tmp_path / f"model-{method}.json"))]
    plan = tmp_path / "plan.toml"
    plan.write_text(UDP_PLAN)
    port = free_udp_port()
    with SimProcess(port, "--seed", "4", speed=5.0):
        fly = subprocess.run([sys.executable, "-m", "swingdamp.cli", "fly", "--plan", str(plan), "--connect",
                              f"udpin://127.0.0.1:{port}", "--out", str(tmp_path / "estimated"), "--payload-angles",
                              "estimated+debug_vect:PAYLOAD", *paths, "--json"], cwd=ROOT, capture_output=True,
                             text=True, timeout=300)
    est = json.loads(fly.stdout.strip().splitlines()[-1])  # status "ok" or "degraded: <why>"
    assert est["status"].split(":")[0] in ("ok", "degraded"), fly.stdout[-2000:] + fly.stderr[-2000:]
    for name in ("LQR", "MPC"):
        assert not est["damping"][name]["handed_back"], est["damping"][name]["handed_back"]
        flown = read_log(tmp_path / "estimated" / f"damping-{name}.csv")
        e = np.column_stack([flown["theta_n"] - flown["sensor_theta_n"], flown["theta_e"] - flown["sensor_theta_e"]])
        assert math.degrees(math.sqrt(np.nanmean(e ** 2))) <= 1.0, name
        assert np.mean(flown["payload_probability"] > 0.99) > 0.99, name


@settings(max_examples=50, deadline=None)
@given(st.floats(0.3, 2.0), st.floats(0.0, 0.5), st.floats(0.5, 1.5), st.floats(0.0, 0.3), st.floats(0.2, 3.0))
def test_the_bare_vehicle_model_is_the_pendulum_model_without_its_payload(mq, c_air, gain, lag, l):
    """The no-payload hypothesis's [v, a_f] model is the grey box's as the payload's mass goes
    to zero (no cable damping): the cable no longer pulls on the vehicle."""
    from swingdamp.fit.physical import PendulumParams, discrete_matrices, vehicle_matrices

    p = PendulumParams(mq, 1e-9, l, 0.0, c_air, gain, lag)
    A4, B4, _ = discrete_matrices(p, 0.03)
    A2, B2 = vehicle_matrices(p, 0.03)
    keep = [0, 3]
    assert A4[np.ix_(keep, keep)] == pytest.approx(A2, abs=1e-7)
    assert B4[keep] == pytest.approx(B2, abs=1e-9)
