"""Flight plans: the shipped ones load; bad ones are refused with their specific message."""

from pathlib import Path

import pytest

from swingdamp.plan.flight_plan import PlanError, generate_steps, load_plan, max_excursion, plan_from_mapping

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("path", sorted((ROOT / "flightplans").glob("*.toml")))
def test_shipped_plans_load(path):
    plan = load_plan(path)
    assert (plan.identification is not None and plan.identification.steps) or plan.damping.steps


def test_generated_steps_return_to_the_start_every_third_step():
    steps = generate_steps(seed=3, count=12, amplitude_mps=1.5, dwell_min_s=4, dwell_max_s=8)
    assert all(abs(s.v_n_mps) <= 1.5 for s in steps)
    disp = 0.0
    for i, s in enumerate(steps, 1):
        disp += s.v_n_mps * s.dwell_s
        if i % 3 == 0:
            assert disp == pytest.approx(0.0, abs=1e-9)
    assert generate_steps(3, 12, 1.5, 4, 8) == steps  # seeded
    assert max_excursion(steps) < 30


GOOD = {"identification": {"steps": [[1.0, 5.0], [0.0, 5.0]]}}


def with_(path: str, value, base=None):
    import copy
    d = copy.deepcopy(base or GOOD)
    keys = path.split(".")
    t = d
    for k in keys[:-1]:
        t = t.setdefault(k, {})
    t[keys[-1]] = value
    return d


BAD = [
    ({}, "nothing to fly"),  # checked by the CLI; plan_from_mapping accepts no identification
    (with_("identification.steps", [[1.0, -5.0]]), "identification.steps[0]: dwell must be > 0 s, got -5.0"),
    (with_("identification.steps", [[1.0]]), "identification.steps[0]: must be a list of 2 numbers"),
    (with_("identification.steps", [["fast", 5.0]]), "identification.steps[0]: must be a number, got 'fast'"),
    (with_("identification.steps", []), "identification.steps: must be a non-empty list"),
    (with_("identification.steps", [[5.0, 5.0]]), "above safety.max_horizontal_speed_mps = 3.0"),
    (with_("identification.steps", [[2.0, 40.0]]), "beyond safety.geofence_radius_m = 50.0"),
    (with_("identification.axis", "Z"), "identification.axis: must be 'N', 'E' or 'both'"),
    (with_("identification.colour", "red"), "identification.colour: unknown key"),
    (with_("flight.takeoff_altitude_m", "high"), "flight.takeoff_altitude_m: must be a number"),
    (with_("flight.takeoff_altitude_m", 30.0), "outside the safety altitude band"),
    (with_("flight.sample_time_s", 0.5), "flight.sample_time_s: must be <= 0.1"),
    (with_("flight.payload_angles", "joystick"), "flight.payload_angles: expected 'none', 'debug_vect:NAME'"),
    (with_("flight.payload_angles", "position:0"), "'position:SYSID' (SYSID 1-255), got 'position:0'"),
    (with_("flight.payload_angles", "position:300"), "'position:SYSID' (SYSID 1-255), got 'position:300'"),
    (with_("flight.payload_position_offset_s", 0.5), "flight.payload_position_offset_s: must be <= 0.2, got 0.5"),
    (with_("flight.payload_position_offset_s", "26ms"), "flight.payload_position_offset_s: must be a number"),
    (with_("flight.autopilot", "inav"), "flight.autopilot: must be one of auto, px4, ardupilot, got 'inav'"),
    (with_("connection.url", "ftp://x:1"), "connection.url: unknown scheme 'ftp'"),
    (with_("safety.geofence_radius_m", 0), "safety.geofence_radius_m: must be > 0"),
    (with_("safety.altitude_min_m", 30.0), "safety.altitude_min_m: must be below safety.altitude_max_m"),
    (with_("identification.gains", {"mpc_xy_p": 1.0}), "identification.gains.mpc_xy_p: not a PX4 parameter name"),
    (with_("identification.generated", {"count": 3}), "give exactly one of 'steps'"),
    (with_("identification", {"generated": {"count": 0}}), "identification.generated.count: must be an integer"),
    (with_("identification", {"generated": {"dwell_min_s": 5, "dwell_max_s": 2}}),
     "identification.generated.dwell_max_s: must be >= dwell_min_s"),
    (with_("identification", {"generated": {"amplitude_mps": 4.0}}),
     "identification.generated.amplitude_mps: steps up to 4.00 m/s would exceed"),
    (with_("extra", 1), "extra: unknown key"),
]


@pytest.mark.parametrize("data,message", BAD[1:])
def test_bad_plans_give_their_specific_message(data, message):
    with pytest.raises(PlanError) as exc:
        plan_from_mapping(data)
    assert message in str(exc.value)


def test_messages_carry_the_file_line(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('name = "x"\n\n[identification]\naxis = "N"\nsteps = [[1.0, -2.0]]\n')
    with pytest.raises(PlanError, match=r"p.toml:5: identification.steps\[0\]: dwell must be > 0"):
        load_plan(f)
    f.write_text('[flight]\ntakeoff_altitude_m = 2.5\nsample_time = 0.03\n[identification]\nsteps=[[1,1]]\n')
    with pytest.raises(PlanError, match=r"p.toml:3: flight.sample_time: unknown key"):
        load_plan(f)


DAMPING_BAD = [
    ({"controllers": ["PID", "XYZ"], "steps": [[1.0, 5.0]]}, "damping.controllers: must be a list of distinct"),
    ({"steps": [[4.0, 5.0]]}, "damping.steps[0]: 4.00 m/s is above safety.max_horizontal_speed_mps"),
    ({"steps": [[1.0, 20.0]]}, "the 3 controllers' steps fly 60.0 m from the start"),
    ({"steps": [[1.0, 5.0]], "mpc": {"Nc": 200}}, "damping.mpc.Nc: the control horizon (200) cannot exceed"),
    ({"steps": [[1.0, 5.0]], "lqr": {"Q": [1, 2]}}, "damping.lqr.Q: must have 4 entries, got 2"),
    ({"steps": [[1.0, 5.0]], "lqr": {"R": 0}}, "damping.lqr.R: must be > 0"),
    ({"steps": [[1.0, 5.0]], "mpc": {"model": "neural"}}, "damping.mpc.model: must be 'dmdc' or 'havok'"),
    ({"steps": [[1.0, 5.0]], "mpc": {"horizon": 3}}, "damping.mpc.horizon: unknown key"),
    ({}, "damping: needs 'steps'"),
]


@pytest.mark.parametrize("damping,message", DAMPING_BAD)
def test_bad_damping_sections(damping, message):
    with pytest.raises(PlanError) as exc:
        plan_from_mapping({"damping": damping})
    assert message in str(exc.value)


def test_cli_refuses_a_plan_without_identification(tmp_path):
    import subprocess
    import sys
    f = tmp_path / "empty.toml"
    f.write_text('name = "empty"\n')
    r = subprocess.run([sys.executable, "-m", "swingdamp.cli", "fly", "--plan", str(f), "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "nothing to fly" in r.stderr
    f.write_text('name = "d"\n[damping]\nsteps = [[1.0, 5.0], [-1.0, 5.0]]\n')
    r = subprocess.run([sys.executable, "-m", "swingdamp.cli", "fly", "--plan", str(f), "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "needs --model" in r.stderr


def test_safety_monitor_aborts_on_swing_geofence_altitude_and_speed():
    from swingdamp.plan.flight_plan import SafetyLimits
    from swingdamp.flights.common import SafetyMonitor
    from swingdamp.link.vehicle import Sample
    import math as m

    mon = SafetyMonitor(SafetyLimits(max_horizontal_speed_mps=2.0, geofence_radius_m=10.0, altitude_min_m=1.0,
                                     altitude_max_m=5.0, max_swing_deg=30.0), (0.0, 0.0))

    def sample(pos=(0.0, 0.0, -2.5), vel=(0.0, 0.0, 0.0), angles=(0.0, 0.0), armed=True):
        return Sample(0.0, 0.0, pos, vel, (0, 0, 0), 0.4, (0, 0, 0), angles, "OFFBOARD", armed, 2)

    assert mon.check(sample()) is None
    assert mon.check(sample(angles=(m.nan, m.nan))) is None  # no payload sensor
    assert "payload swing 31.0 deg" in mon.check(sample(angles=(m.radians(31.0), 0.0)))
    assert "geofence" in mon.check(sample(pos=(8.0, 8.0, -2.5)))
    assert "altitude" in mon.check(sample(pos=(0.0, 0.0, -6.0)))
    assert "horizontal speed" in mon.check(sample(vel=(3.5, 0.0, 0.0)))
    assert "disarmed" in mon.check(sample(armed=False))


def test_an_ardupilot_plan_with_the_payloads_own_position():
    from swingdamp.plan.flight_plan import not_flyable

    plan = load_plan(ROOT / "flightplans" / "ardupilot_quick.toml")
    assert plan.autopilot == "ardupilot" and plan.payload_sysid == 2 and plan.payload_vector is None
    assert not_flyable(plan) is None  # LQR and MPC have their angles
    assert load_plan(ROOT / "flightplans" / "quick_id_then_damp.toml").autopilot == "auto"
    assert load_plan(ROOT / "flightplans" / "quick_id_then_damp.toml").payload_sysid is None
    assert plan.payload_position_offset_s == 0.0  # none unless the plan says
    assert plan_from_mapping({"flight": {"payload_position_offset_s": 0.026}}).payload_position_offset_s == 0.026


@pytest.mark.parametrize("text, vector, sysid, estimated", [
    ("none", None, None, False), ("estimated", None, None, True), ("debug_vect:PAYLOAD", "PAYLOAD", None, False),
    ("estimated+debug_vect:SW_1", "SW_1", None, True), ("position:2", None, 2, False),
])
def test_the_payload_angle_source_is_parsed_once_into_a_typed_value(text, vector, sysid, estimated):
    """flight.payload_angles becomes a PayloadAngles on loading (and on dataclasses.replace with the
    text): its fields are what the rest reads, str() gives the text back, and the sidecar's plan holds it."""
    import dataclasses

    from swingdamp.plan.flight_plan import PayloadAngles

    plan = plan_from_mapping({"flight": {"payload_angles": text}, "identification": {"steps": [[1.0, 4.0]]}})
    a = plan.payload_angles
    assert isinstance(a, PayloadAngles) and (a.vector, a.sysid, a.estimated) == (vector, sysid, estimated)
    assert str(a) == text and plan.as_dict()["payload_angles"] == text and a.any == (text != "none")
    assert dataclasses.replace(plan_from_mapping({}), payload_angles=text).payload_angles == a
    with pytest.raises(PlanError, match="--payload-angles: expected 'none'"):
        PayloadAngles.parse("x" + text, "--payload-angles")


def test_the_plans_mpc_section_is_the_controllers_settings():
    """[damping.mpc] is built into swingdamp.control.mpc.MPCSettings itself (one class): the plan's
    keys only, named as the plan names them (errors too), the plan's slew bound kept for the
    minimum-time transfer and the step limit when the MPC flies unconstrained."""
    from swingdamp.control import defaults
    from swingdamp.control.mpc import MPCSettings

    damp = {"steps": [[1.0, 5.0]]}
    mpc = plan_from_mapping({"damping": damp}).damping.mpc
    assert type(mpc) is MPCSettings and mpc.slew_mps3 == defaults.MPC_SLEW_MPS3 and mpc.qp_solver == "daqp"
    assert mpc.bounds == (float("inf"), defaults.MPC_SLEW_MPS3)  # the design adds the |a| bound
    free = plan_from_mapping({"damping": {**damp, "mpc": {"constrained": False, "solver": "osqp"}}})
    assert free.damping.mpc.qp_solver == "osqp" and free.damping.mpc.slew_mps3 == defaults.MPC_SLEW_MPS3
    assert not free.damping.mpc.bounded and free.as_dict()["damping"]["mpc"]["solver"] == "osqp"
    assert set(free.as_dict()["damping"]["mpc"]) == {"Np", "Nc", "w_y", "w_u", "w_du", "b_ud", "constrained",
                                                      "slew_mps3", "solver", "move_blocks", "model", "preview"}
    with pytest.raises(PlanError, match=r"damping\.mpc\.solver: must be 'daqp' or 'osqp'"):
        plan_from_mapping({"damping": {**damp, "mpc": {"solver": "cvx"}}})
    for key in ("qp_solver", "a_max_mps2", "process_noise"):  # the controller's own fields are no plan keys
        with pytest.raises(PlanError, match=f"damping.mpc.{key}: unknown key"):
            plan_from_mapping({"damping": {**damp, "mpc": {key: 1}}})
