"""The typed results of the pipeline: the controllers' spec registry (companion.control.kinds)."""

import pytest

from companion.control.base import SetpointKind
from companion.control.kinds import SPECS, base_name, models_needed, refit_name, spec_of
from companion.ident.model import ModelKind
from companion.plans import CONTROLLERS, needs_models, not_flyable, plan_from_mapping


def test_the_plans_names_are_the_registrys():
    assert CONTROLLERS == ("PID", "PID+ZV", "PID+ZVD", "LQR", "MPC", "MinTime") == tuple(SPECS)


def test_specs_say_what_each_controller_flies_and_needs():
    assert spec_of("PID").setpoint is SetpointKind.VELOCITY and not spec_of("PID").models
    assert spec_of("PID+ZVD").shaper == "ZVD" and not spec_of("PID+ZVD").needs_angles
    assert spec_of("MPC").models == {ModelKind.DELAY} and spec_of("MPC").needs_angles
    assert spec_of("MinTime").models == {ModelKind.PHYSICAL}  # the fit gives it its grey box without an LQR
    with pytest.raises(ValueError, match="unknown controller 'LQG'"):
        spec_of("LQG")


def test_refit_names_round_trip():
    assert refit_name("LQR", 1) == "LQR-refit" and refit_name("LQR-refit", 2) == "LQR-refit2"
    assert base_name("PID+ZV-refit3") == "PID+ZV" and spec_of("MPC-refit2") is SPECS["MPC"]


def test_models_needed():
    assert models_needed(["PID"]) == frozenset()
    assert models_needed(["PID"], estimated_angles=True) == {ModelKind.PHYSICAL}
    assert models_needed(["PID+ZV", "MPC"]) == {ModelKind.PHYSICAL, ModelKind.DELAY}


def test_flyability_from_the_specs():
    def plan(ctl, angles):
        return plan_from_mapping({"flight": {"payload_angles": angles},
                                  "damping": {"controllers": ctl, "steps": [[1.0, 10.0]]}})
    assert not_flyable(plan(["PID", "PID+ZV"], "none")) is None
    assert "MinTime damping needs the payload's swing angles" in not_flyable(plan(["PID", "MinTime"], "none"))
    assert not needs_models(plan(["PID"], "debug_vect:P")) and needs_models(plan(["PID"], "estimated"))
    assert needs_models(plan(["PID+ZV"], "none"))
