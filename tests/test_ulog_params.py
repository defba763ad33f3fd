"""swingdamp.sim.ulog_params: a ULog's parameters and what the plant takes of them (issue 29, item 2)."""

import pytest

from tests.real_data import DATA, REASON
from swingdamp.sim import px4_params
from swingdamp.sim.plant import Plant
from swingdamp.sim.params import HONEYBEE_ULOG_PX4, Scenario
from swingdamp.sim.ulog_params import (FLIGHT_CONTROL_PARAMS, ULogParamsError, plant_params,
                             read_ulog_params)

ULOG = DATA / "log_120_no_load_velocity_steps.ulg"
needs_ulog = pytest.mark.skipif(not ULOG.exists(), reason=REASON)

# The Honeybee's PX4 settings on the shared no-load flight (issue 29, item 2; values as stored,
# float32 in the file)
HONEYBEE = {"MPC_XY_VEL_P_ACC": 1.5925, "MPC_XY_VEL_I_ACC": 0.79624, "MPC_XY_VEL_D_ACC": 0.3185,
            "MC_ROLL_P": 10.0, "MC_PITCH_P": 10.0, "MC_ROLLRATE_P": 0.06, "MC_PITCHRATE_P": 0.06,
            "MC_ROLLRATE_I": 0.2, "MC_PITCHRATE_I": 0.2, "MC_ROLLRATE_D": 0.0017, "MC_PITCHRATE_D": 0.0017,
            "MPC_THR_HOVER": 0.27, "MPC_ACC_HOR": 3.0, "MPC_JERK_MAX": 8.0}


@needs_ulog
def test_the_shared_ulogs_parameters_are_the_honeybees():
    params = read_ulog_params(ULOG)
    assert len(params) > 500  # the whole parameter set, not a handful
    for name, value in HONEYBEE.items():
        assert params[name] == pytest.approx(value, rel=1e-6), name


@needs_ulog
def test_the_plant_takes_the_flight_control_gains_and_names_what_it_cannot():
    taken, left_out = plant_params(read_ulog_params(ULOG))
    assert set(taken) | set(left_out) == set(FLIGHT_CONTROL_PARAMS)
    assert list(left_out) == ["MPC_JERK_MAX"] and "jerk" in left_out["MPC_JERK_MAX"]
    for name, value in HONEYBEE.items():
        if name in taken:
            assert taken[name] == pytest.approx(value, rel=1e-9), name  # float32 noise rounded away
    assert HONEYBEE_ULOG_PX4 == tuple(taken.items())  # the named profile is the file's
    ap = Plant(Scenario(px4=tuple(taken.items()))).autopilot
    assert ap.rate_ctl.kp[:2] == (0.06, 0.06) and ap.att_ctl.kp[:2] == (10.0, 10.0)
    assert ap.pos_ctl.kp_vel[0] == 1.5925 and ap.pos_ctl.hover_thrust == 0.27


def test_plant_params_reports_missing_unknown_and_out_of_range_values():
    taken, left_out = plant_params({"MPC_XY_VEL_P_ACC": 2.0, "MPC_JERK_MAX": 8.0, "MC_ROLL_P": 99.0},
                                   ("MPC_XY_VEL_P_ACC", "MPC_JERK_MAX", "MC_ROLL_P", "MC_YAW_P", "MC_ROLLRATE_FF"))
    assert taken == {"MPC_XY_VEL_P_ACC": 2.0}
    assert "outside" in left_out["MC_ROLL_P"]
    assert left_out["MC_YAW_P"] == "not in the file"
    assert "jerk" in left_out["MPC_JERK_MAX"]
    assert set(left_out) == {"MPC_JERK_MAX", "MC_ROLL_P", "MC_YAW_P", "MC_ROLLRATE_FF"}


def test_nothing_changes_without_the_file():
    # the plant's defaults are untouched by the module: the table still has its own values
    assert px4_params.PARAMS["MC_ROLLRATE_P"].default == 0.105
    assert px4_params.PARAMS["MPC_THR_HOVER"].default == 0.5


def test_a_file_that_is_not_a_ulog_is_refused(tmp_path):
    bad = tmp_path / "x.ulg"
    bad.write_bytes(b"not a ulog at all")
    with pytest.raises(ULogParamsError, match="x.ulg"):
        read_ulog_params(bad)
