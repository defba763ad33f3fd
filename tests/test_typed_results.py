"""The typed results of the pipeline: the controllers' spec registry (swingdamp.control.kinds), the
model set, the designs, the log stages, the estimators and the fit's summary (swingdamp.fit.summary)."""

import dataclasses

import pytest

from swingdamp.control.base import SetpointKind
from swingdamp.control.kinds import SPECS, base_name, models_needed, refit_name, spec_of
from swingdamp.fit.model import ModelKind
from swingdamp.plan.flight_plan import CONTROLLERS, needs_models, not_flyable, plan_from_mapping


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


def _model(kind, axis, method):
    from swingdamp.fit.model import LinearModel
    return LinearModel(A=[[0.9]], B=[[0.1]], C=[[1.0], [0.0]], ts=0.03, kind=kind, method=method, axis=axis)


def test_model_set_keys_by_kind_and_axis_with_a_first_axis_per_kind():
    from swingdamp.fit.model_set import Axis, DuplicateModel, ModelSet
    models = ModelSet()
    east, north = _model(ModelKind.DELAY, "E", "dmdc"), _model(ModelKind.DELAY, "N", "dmdc")
    models.add(east)  # the first of its kind: its first axis
    models.add(north)
    assert models.get(ModelKind.DELAY) is east and models.get(ModelKind.DELAY, Axis.N) is north
    assert models.for_axis(ModelKind.PHYSICAL, "N") == (None, False) and ModelKind.PHYSICAL not in models
    assert [lbl for lbl, _ in models.items()] == ["delay", "delay/N"]
    with pytest.raises(DuplicateModel, match="a second delay model for axis N"):
        models.add(_model(ModelKind.DELAY, "N", "havok"))
    assert ModelSet.of({ModelKind.DELAY: north}).for_axis(ModelKind.DELAY, "E") == (north, False)


def test_model_set_from_files_and_from_a_run_folder(tmp_path):
    from swingdamp.cli import _load_models
    from swingdamp.fit.model_set import ModelSet
    from swingdamp.plan.flight_plan import PlanError
    _model(ModelKind.DELAY, "N", "dmdc").save(tmp_path / "model-dmdc.json")
    _model(ModelKind.DELAY, "E", "dmdc").save(tmp_path / "model-dmdc-E.json")
    _model(ModelKind.PHYSICAL, "N", "greybox").save(tmp_path / "model-greybox.json")
    (tmp_path / "model-broken.json").write_text("{")
    run = ModelSet.load_run_folder(tmp_path)  # -E: a second axis, whatever the files' order
    assert [lbl for lbl, _ in run.items()] == ["delay", "physical", "delay/E"]
    assert run.files() == {"delay": "model-dmdc.json", "delay/E": "model-dmdc-E.json",
                           "physical": "model-greybox.json"}
    given = _load_models([tmp_path / "model-dmdc-E.json", tmp_path / "model-dmdc.json"])  # --model: by order
    assert given.get(ModelKind.DELAY).axis == "E" and given.label(ModelKind.DELAY, "N") == "delay/N"
    with pytest.raises(PlanError, match="model-dmdc.json: a second delay model for axis N"):
        _load_models([tmp_path / "model-dmdc.json", tmp_path / "model-dmdc.json"])


def test_a_controller_design_is_its_summary_entry_and_its_line():
    from swingdamp.design.design import ControllerDesign, Design
    lqr = ControllerDesign("LQR", designed_for_s=0.06, tolerates_s=0.21, gain=(1.0, -2.5), Q=(1.0, 2.0))
    zv = ControllerDesign("PID+ZV", shaper="ZV", f_d_hz=0.38, zeta=0.1, impulses=((0.6, 0.0), (0.4, 1.32)))
    mpc = ControllerDesign("MPC", designed_for_s=0.12, tolerates_s=-0.01, gain_norm=3.25, fallback_from_s=0.3)
    assert Design([], {"LQR": lqr, "PID+ZV": zv, "MPC": mpc}).summary() == {
        "LQR": {"gain": [1.0, -2.5], "Q": [1.0, 2.0], "designed_for_s": 0.06, "tolerates_s": 0.21},
        "PID+ZV": {"shaper": "ZV", "f_d_hz": 0.38, "zeta": 0.1, "impulses": [(0.6, 0.0), (0.4, 1.32)]},
        "MPC": {"gain_norm": 3.25, "designed_for_s": 0.12, "tolerates_s": -0.01, "fallback_from_s": 0.3}}
    assert lqr.settles and zv.settles and not mpc.settles
    assert lqr.describe() == ("LQR: K = [1.000, -2.500], designed for 60 ms of loop delay, "
                              "tolerates 210 ms on its model")
    assert zv.describe().endswith("f_d = 0.380 Hz, zeta = 0.100, impulses at 0.00, 1.32 s")
    assert mpc.describe().startswith("MPC: |K_x| = 3.250, designed for 120 ms")


def test_log_stages_are_written_and_read_back_by_one_class():
    from swingdamp.stage_names import LogStage, Stage
    assert str(LogStage(Stage.DAMPING, "PID+ZV-refit2", paused=True)) == "damping-PID+ZV-refit2-paused"
    assert str(LogStage(Stage.IDENTIFICATION)) == "identification" and f"{Stage.DAMPING}" == "damping"
    for text in ("damping-MPC", "damping-LQR-refit-paused", "return", "identification"):
        assert str(LogStage.parse(text)) == text
    assert LogStage.parse("damping-LQR-paused") == LogStage(Stage.DAMPING, "LQR", True)
    assert LogStage.parse("takeoff") is None and LogStage.parse("") is None
    assert Stage.refitting(2) == "re-fitting 2"


def test_the_estimators_are_a_registry():
    from swingdamp.fit.pipeline import DISTURBANCE_FIT, ESTIMATORS, METHODS, fit_logs
    from swingdamp.fit.signals import IdentificationError
    assert METHODS == ("dmdc", "havok", "whitebox", "greybox")
    assert [e.kind for e in ESTIMATORS.values()] == [ModelKind.DELAY] * 2 + [ModelKind.PHYSICAL] * 2
    assert ESTIMATORS["greybox"].refine and not ESTIMATORS["whitebox"].refine and ESTIMATORS["dmdc"].thesis
    assert type(ESTIMATORS["havok"].make(4, 3, None)).__name__ == "HAVOK"
    assert ESTIMATORS["dmdc"].make(4, 3, 100).offset_window == 100
    assert DISTURBANCE_FIT["havok"] == "(q, p) by the MPC's horizon NMAE on the validation data"
    with pytest.raises(IdentificationError, match="unknown method 'era'; choose one of dmdc, havok, whitebox, greybox"):
        fit_logs([], "era")


def test_a_fit_summary_is_its_json_with_the_fields_that_apply_in_order():
    from swingdamp.fit.summary import BothAxesSummary, FitSummary, Stabilised
    common = dict(method="dmdc", axis="N", protocol="split", filled_samples=0, truncated_rows=0, nmae=0.05,
                  nmae_outputs=[0.06, 0.04], freerun_mae=[0.2, 0.03], spectral_radius=1.0)
    delay = FitSummary(**common, q=20, p=30, stabilised=Stabilised(1.002, 0.04, 0.05), horizon_nmae=0.02,
                       horizon_nmae_outputs=[0.03, 0.01])
    assert list(delay.as_dict()) == ["method", "axis", "protocol", "filled_samples", "truncated_rows", "q", "p",
                                     "stabilised", "horizon_nmae", "horizon_nmae_outputs", "nmae", "nmae_outputs",
                                     "freerun_mae", "spectral_radius"]
    assert delay.as_dict()["stabilised"] == {"spectral_radius_before": 1.002, "nmae_before": 0.04, "nmae_after": 0.05,
                                             "how": "every eigenvalue scaled by one factor, the largest onto the "
                                                    "unit circle (companion form kept)"}
    assert not delay.physical and not hasattr(delay, "__getitem__")
    both = dataclasses.replace(delay, swing_frequency_hz=0.49, swing_damping_ratio=0.02, warning="diverges")
    assert list(both.as_dict())[-3:] == ["warning", "swing_frequency_hz", "swing_damping_ratio"]  # measured per axis
    grey = FitSummary(**{**common, "method": "greybox"}, vehicle_mass=0.8, configured_vehicle_mass=0.796,
                      mass_warning="m_Q", payload_mass=0.2, cable_length=1.0, swing_frequency_hz=0.5,
                      swing_damping_ratio=0.02)
    assert grey.physical and list(grey.as_dict())[5:] == [
        "vehicle_mass", "configured_vehicle_mass", "mass_warning", "payload_mass", "cable_length",
        "swing_frequency_hz", "nmae", "nmae_outputs", "freerun_mae", "spectral_radius", "swing_damping_ratio"]
    assert BothAxesSummary("dmdc", {"N": delay}, {"nmae_ratio": 1.1}).as_dict() == {
        "method": "dmdc", "axis": "both", "axes": {"N": delay.as_dict()}, "comparison": {"nmae_ratio": 1.1}}
