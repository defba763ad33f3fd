"""The pilot stays in charge, in lockstep (issue "The pilot stays in charge", item 3): the
pilot's RC switch, a ground station's Hold and PX4's failsafes take the vehicle in every stage
(the identification, a damping controller's flight, the landing between flights, a
re-identification), as scenario events of the plant. Each flight asserts, on the plant's side
(``Px4Protocol.after_takeover``), that not one command and not one setpoint left the companion
after it; that the logs end at it (no fit on taken-over data); and the status and exit code."""

import asyncio

import pytest

from swingdamp.fit.model import ModelKind
from swingdamp.fit.pipeline import fit_logs
from swingdamp.logs import read_log
from swingdamp.mission import TAKEN_OVER_EXIT_CODE, MissionStatus, run_mission
from swingdamp.plan.flight_plan import plan_from_mapping
from swingdamp.sim.lockstep import LockstepVehicle
from swingdamp.sim.plant import Plant
from swingdamp.sim.scenario import scenario_from_mapping
from tests.id_flights import id_flight
from swingdamp.plan.flight_plan import DEFAULT_SAMPLE_TIME_S

TS = 0.03
SAFETY = {"max_horizontal_speed_mps": 2.5, "geofence_radius_m": 60.0}
ID_GAINS = {"MPC_XY_VEL_P_ACC": 1.5, "MPC_XY_VEL_I_ACC": 0.3}
IDENT = {"name": "takeover_id", "safety": SAFETY,
         "identification": {"settle_s": 2.0, "gains": ID_GAINS,
                            "steps": [[1.0, 5.0], [0.0, 5.0], [-1.0, 5.0], [0.0, 5.0]]}}
DAMP = {"name": "takeover_damp", "safety": SAFETY,
        "damping": {"controllers": ["LQR", "MPC"], "settle_s": 3.0, "steps": [[1.0, 12.0], [0.0, 10.0]]}}


@pytest.fixture(scope="module")
def models():
    log = id_flight(0.2, 1.0)  # the default payload
    return {ModelKind.DELAY: fit_logs([log], "dmdc")[0], ModelKind.PHYSICAL: fit_logs([log], "greybox")[0]}


def fly(tmp_path, plan: dict, events: list[dict], models=None, **scenario):
    """The plan in lockstep against the default plant with ``events``; (result, plant protocol)."""
    scen = scenario_from_mapping({"name": "takeover", "seed": 5, "events": events, **scenario})
    vehicle = LockstepVehicle(Plant(scen), payload_vector="PAYLOAD", sample_time_s=DEFAULT_SAMPLE_TIME_S)
    vehicle.plant.warm_up()
    result = asyncio.run(run_mission(vehicle, plan_from_mapping(plan), tmp_path, models=models,
                                     meta={"plant": "lockstep"}, report=False))
    return result, vehicle


def assert_taken_over(result, vehicle, mode_word: str, notice: bool = False):
    """Interrupted with the takeover's own status and exit code; nothing commanded after it."""
    proto, ap = vehicle.protocol, vehicle.plant.autopilot
    assert ap.takeover_at_s is not None, "the event never fired"
    assert result.status is MissionStatus.INTERRUPTED, result.status_text
    assert result.status_text.startswith(f"interrupted: taken over ({mode_word}"), result.status_text
    assert result.exit_code == TAKEN_OVER_EXIT_CODE and result.taken_over is not None
    # a mode change is in CURRENT_MODE at once; a disarm only in the next 1 Hz HEARTBEAT (as on PX4)
    after = proto.after_takeover_notice if notice else proto.after_takeover
    assert sum(after.values()) == 0, dict(after)
    return ap.takeover_at_s


def assert_log_ends_at(path, t_takeover: float):
    log = read_log(path)
    assert len(log["t"]) > 0
    assert log["t"][-1] <= t_takeover + TS + 1e-9, (log["t"][-1], t_takeover)
    assert set(log["mode"]) == {"OFFBOARD"}


def test_the_pilots_switch_during_the_identification(tmp_path):
    result, vehicle = fly(tmp_path, IDENT, [{"kind": "rc_mode_switch", "after_mode": "OFFBOARD", "after_s": 8.0}],
                          has_rc=True)
    t = assert_taken_over(result, vehicle, "PX4 now in POSCTL, by the pilot (RC mode switch)")
    assert_log_ends_at(result.log, t)
    assert not result.fits and not result.damping  # no fit on taken-over data
    ap = vehicle.plant.autopilot
    assert ap.armed and ap.nav_state.name == "POSCTL"  # the vehicle is the pilot's, in the air
    # the identification gains stay set (no PARAM_SET after the takeover): the operator is told the values
    assert ap.params["MPC_XY_VEL_P_ACC"] == pytest.approx(1.5)
    restore = [w for w in result.warnings if "not restored" in w]
    assert restore and "MPC_XY_VEL_P_ACC = 1.8" in restore[0] and "MPC_XY_VEL_I_ACC" in restore[0], result.warnings


def test_the_pilots_switch_during_the_takeoff(tmp_path):
    result, vehicle = fly(tmp_path, IDENT, [{"kind": "rc_mode_switch", "after_mode": "AUTO_TAKEOFF", "after_s": 1.0}],
                          has_rc=True)
    assert_taken_over(result, vehicle, "PX4 now in POSCTL")
    assert result.rows == 0


@pytest.mark.parametrize("event, scenario, words", [
    ({"kind": "gcs_mode", "mode": "AUTO_LOITER"}, {}, "PX4 now in HOLD, by a ground station or the pilot"),
    ({"kind": "rc_loss"}, {"has_rc": True}, "PX4 now in"),
    ({"kind": "battery_low", "level": "critical"}, {"px4": {"COM_LOW_BAT_ACT": 3}}, "PX4 now in HOLD, by PX4's failsafe"),
    ({"kind": "geofence_breach"}, {}, "PX4 now in HOLD, by PX4's failsafe"),
])
def test_a_ground_station_and_each_failsafe_during_the_identification(tmp_path, event, scenario, words):
    result, vehicle = fly(tmp_path, IDENT, [{**event, "after_mode": "OFFBOARD", "after_s": 6.0}], **scenario)
    t = assert_taken_over(result, vehicle, words)
    assert_log_ends_at(result.log, t)
    assert not result.fits


def test_a_kill_switch_disarm_is_seen_in_the_next_heartbeat_and_nothing_follows(tmp_path):
    result, vehicle = fly(tmp_path, IDENT, [{"kind": "disarm", "after_mode": "OFFBOARD", "after_s": 6.0}])
    t = assert_taken_over(result, vehicle, "PX4 disarmed the vehicle", notice=True)
    assert_log_ends_at(result.log, t + 1.0)  # PX4's HEARTBEAT is 1 Hz: the disarm is seen within a second


@pytest.mark.parametrize("after_s, flown", [(8.0, []), (40.0, ["LQR"])])
def test_the_pilot_takes_over_each_damping_controller(tmp_path, models, after_s, flown):
    # one OFFBOARD session flies both controllers: 8 s into it the LQR flies, 40 s the MPC
    result, vehicle = fly(tmp_path, DAMP, [{"kind": "rc_mode_switch", "after_mode": "OFFBOARD", "after_s": after_s}],
                          models=models, has_rc=True)
    t = assert_taken_over(result, vehicle, "PX4 now in POSCTL")
    assert [r.name for r in result.damping if r.completed] == flown
    taken = result.damping[-1]
    assert taken.name == ("MPC" if flown else "LQR") and not taken.completed
    assert_log_ends_at(taken.log, t)


def test_the_pilot_takes_over_during_the_damping_flights_takeoff(tmp_path, models):
    result, vehicle = fly(tmp_path, DAMP, [{"kind": "rc_mode_switch", "after_mode": "AUTO_TAKEOFF", "after_s": 2.0}],
                          models=models, has_rc=True)
    assert_taken_over(result, vehicle, "PX4 now in POSCTL")
    assert result.damping == []


def test_the_pilot_takes_over_in_the_landing_between_the_two_flights(tmp_path):
    plan = {**IDENT, "damping": DAMP["damping"]}
    result, vehicle = fly(tmp_path, plan, [{"kind": "rc_mode_switch", "after_mode": "AUTO_LAND", "after_s": 1.0}],
                          has_rc=True)
    assert_taken_over(result, vehicle, "PX4 now in POSCTL")
    assert result.rows > 0 and not result.fits and result.damping == []  # the damping flight never starts


def test_a_ground_station_takes_over_during_a_re_identification(tmp_path, models):
    plan = {**DAMP, "identification": IDENT["identification"],
            "damping": {**DAMP["damping"], "reidentify": True, "steps": [[1.0, 15.0], [0.0, 15.0], [-1.0, 15.0],
                                                                          [0.0, 15.0]]}}
    # the payload doubles at 25 s, in the LQR's flight: noticed, the vehicle flies back to the
    # start and re-identifies under the PID; at 55 s (in that segment) a ground station commands Hold
    result, vehicle = fly(tmp_path, plan, [{"kind": "gcs_mode", "mode": "AUTO_LOITER", "at_s": 55.0}], models=models,
                          payload={"mass_kg": 0.2, "cable_length_m": 1.0, "mass_steps": [{"t_s": 25.0, "mass_kg": 0.4}]})
    t = assert_taken_over(result, vehicle, "PX4 now in HOLD")
    reid = tmp_path / "reidentification-1.csv"
    assert reid.is_file()
    log = read_log(reid)
    assert (log["stage"] == "identification").any(), set(log["stage"])  # taken in its steps, after the return
    assert_log_ends_at(reid, t)
    assert not result.reidentifications and not (tmp_path / "refit-1").exists()  # no re-fit on taken-over data


def test_over_udp_the_pilots_switch_ends_the_run_and_nothing_follows(tmp_path):
    """`python -m swingdamp.sim --scenario scenarios/pilot_takeover.toml` (the RC switch to Position 15 s
    into OFFBOARD) and `swingdamp fly` over real UDP at 4x (or what the machine sustains): exit
    code 4, the status, and the plant's count of what arrived once the takeover was shown. Over a real link a setpoint already
    in flight when the companion learnt of it may still arrive: within 0.2 s of vehicle time (50 ms
    of wall time at 4x, more at a lower speed), never later."""
    import json
    import os
    import subprocess
    import sys

    from swingdamp.sim.process import ROOT, SimProcess, free_udp_port
    from tests.sim_process import flight_speed
    plan = tmp_path / "id.toml"
    plan.write_text('name = "id"\n[identification]\nsettle_s = 2.0\n'
                    'steps = [[1.0, 5.0], [0.0, 5.0], [-1.0, 5.0], [0.0, 5.0]]\n'
                    '[identification.gains]\nMPC_XY_VEL_P_ACC = 1.5\n')
    port = free_udp_port()
    with SimProcess(port, "--scenario", str(ROOT / "scenarios" / "pilot_takeover.toml"), "--no-gcs",
                    speed=flight_speed(4.0)) as sim:
        r = subprocess.run([sys.executable, "-m", "swingdamp.cli", "fly", "--plan", str(plan), "--connect",
                            f"udpin://127.0.0.1:{port}", "--out", str(tmp_path / "out"), "--json"], cwd=ROOT,
                           capture_output=True, text=True, timeout=240, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
        _, said = sim.stop()
    assert r.returncode == TAKEN_OVER_EXIT_CODE, r.stdout[-2000:] + r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["status"].startswith("interrupted: taken over (PX4 now in POSCTL, by the pilot"), summary["status"]
    assert summary["taken_over"]["mode"] == "POSCTL"
    assert any("MPC_XY_VEL_P_ACC = " in w and "not restored" in w for w in summary["warnings"]), summary["warnings"]
    line = next(ln for ln in said.splitlines() if "taken over at vehicle time" in ln)
    sent = line.split("the companion sent: ", 1)[1]
    if sent != "nothing":
        latest = float(sent.split("the latest ", 1)[1].split(" s after")[0])
        assert latest <= 0.2 and "COMMAND_LONG" not in sent and "PARAM_SET" not in sent, line
    log = read_log(summary["log"])
    assert set(log["mode"]) == {"OFFBOARD"}


def fly_until_a_ground_station_holds(plan, connection: str, out_dir, gcs) -> tuple[int, str, str]:
    """`swingdamp fly --plan plan --connect connection` as its own process; once the ground
    station ``gcs`` (a tests.sim_process.MavClient on the autopilot's GCS link) sees OFFBOARD, 4 s
    later it commands Hold (AUTO.LOITER). Returns the run's (exit code, stdout, stderr)."""
    import os
    import subprocess
    import sys

    from swingdamp.sim.process import ROOT
    from tests.sim_process import M
    fly = subprocess.Popen([sys.executable, "-m", "swingdamp.cli", "fly", "--plan", str(plan), "--connect", connection,
                            "--out", str(out_dir), "--json"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    try:
        gcs.wait_mode(6, 0, timeout=120.0)  # the companion's OFFBOARD, seen from the ground station
        gcs.wait_vehicle_time(4.0)
        assert gcs.set_mode(4, 3) == M.MAV_RESULT_ACCEPTED  # AUTO.LOITER: Hold
        out, err = fly.communicate(timeout=120)
    finally:
        if fly.poll() is None:
            fly.kill()
    return fly.returncode, out, err


def test_over_udp_a_ground_stations_hold_on_its_own_link_ends_the_run(tmp_path):
    """A second MAVLink client on the plant's ground-station link (as QGroundControl on PX4
    SITL's 18570/14550) commands Hold while `swingdamp fly` identifies in OFFBOARD (4x, or what the
    machine sustains): PX4 accepts it
    at once, and the companion stops (exit code 4), naming a ground station or the pilot."""
    import json

    from swingdamp.sim.process import SimProcess, free_udp_port
    from tests.sim_process import MavClient, flight_speed
    plan = tmp_path / "id.toml"
    plan.write_text('name = "id"\n[identification]\nsettle_s = 2.0\n'
                    'steps = [[1.0, 5.0], [0.0, 5.0], [-1.0, 5.0], [0.0, 5.0], [1.0, 5.0], [0.0, 5.0]]\n')
    port, gcs = free_udp_port(), MavClient()
    try:
        with SimProcess(port, "--gcs-port", str(free_udp_port()), "--gcs-target", f"127.0.0.1:{gcs.port}",
                        speed=flight_speed(4.0)):
            code, out, err = fly_until_a_ground_station_holds(plan, f"udpin://127.0.0.1:{port}", tmp_path / "out", gcs)
    finally:
        gcs.close()
    assert code == TAKEN_OVER_EXIT_CODE, out[-2000:] + err[-2000:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["status"] == "interrupted: taken over (PX4 now in HOLD, by a ground station or the pilot)", \
        summary["status"]
    assert set(read_log(summary["log"])["mode"]) == {"OFFBOARD"}
