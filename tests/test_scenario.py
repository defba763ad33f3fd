"""Scenario files: defaults, overrides, and clear refusals naming the key."""

import math
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from swingdamp.sim.params import PayloadKind, Scenario
from swingdamp.sim.scenario import ScenarioError, load_scenario, scenario_from_mapping, with_overrides

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("path", sorted((ROOT / "scenarios").glob("*.toml")))
def test_shipped_scenarios_load(path):
    s = load_scenario(path)
    assert isinstance(s, Scenario)


def test_reference_scenario_equals_the_defaults():
    s = load_scenario(ROOT / "scenarios" / "reference.toml")
    d = Scenario()
    assert s.vehicle == d.vehicle and s.payload == d.payload and s.wind == d.wind
    assert s.initial == d.initial and s.home == d.home and s.seed == d.seed


def test_empty_scenario_is_all_defaults():
    assert scenario_from_mapping({}) == Scenario()


def test_values_are_taken():
    s = scenario_from_mapping({"payload": {"kind": "double", "mass_kg": 0.2, "mass2_kg": 0.1},
                               "wind": {"steps": [{"t_s": 8, "velocity_mps": [2, 0, 0]}]},
                               "vehicle": {"mass_kg": 0.546}, "px4": {"COM_OBL_RC_ACT": 5}, "seed": 3})
    assert s.payload.kind == PayloadKind.DOUBLE
    assert s.wind.steps[0].velocity_mps == (2.0, 0.0, 0.0)
    assert s.vehicle.mass_kg == 0.546 and s.px4 == (("COM_OBL_RC_ACT", 5.0),) and s.seed == 3


BAD = [
    ({"payload": {"mass_kg": -0.2}}, "payload.mass_kg: must be > 0"),
    ({"payload": {"cable_length_m": 0}}, "payload.cable_length_m: must be > 0"),
    ({"payload": {"cable_length_m": math.nan}}, "payload.cable_length_m: must be finite"),
    ({"payload": {"mass_kg": "heavy"}}, "payload.mass_kg: must be a number"),
    ({"payload": {"kind": "triple"}}, "payload.kind: must be one of none, single, double"),
    ({"payload": {"colour": "red"}}, "payload.colour: unknown key"),
    ({"paylod": {}}, "paylod: unknown key"),
    ({"vehicle": {"inertia_kgm2": [1e-3, 1e-3]}}, "vehicle.inertia_kgm2: must have 3 entries"),
    ({"vehicle": {"inertia_kgm2": [1e-3, -1e-3, 1e-3]}}, "vehicle.inertia_kgm2[1]: must be > 0"),
    ({"vehicle": {"mass_kg": math.inf}}, "vehicle.mass_kg: must be finite"),
    ({"noise": {"velocity_mps": -0.1}}, "noise.velocity_mps: must be >= 0"),
    ({"noise": {"enabled": 1}}, "noise.enabled: must be true or false"),
    ({"wind": {"steps": [{"t_s": -1, "velocity_mps": [1, 0, 0]}]}}, "wind.steps[0].t_s: must be >= 0"),
    ({"wind": {"steps": [{"t_s": 1, "speed": 2}]}}, "wind.steps[0].speed: unknown key"),
    ({"px4": {"MPC_NOPE": 1}}, "px4.MPC_NOPE: unknown PX4 parameter"),
    ({"px4": {"MPC_XY_VEL_P_ACC": 99}}, "px4.MPC_XY_VEL_P_ACC: "),
    ({"px4": {"COM_OBL_RC_ACT": 2.5}}, "px4.COM_OBL_RC_ACT: "),
    ({"seed": -1}, "seed: must be >= 0"),
    ({"seed": 1.5}, "seed: must be an integer"),
    ({"physics_rate_hz": 750}, "physics_rate_hz: must be a multiple of 500"),
    ({"payload": {"mass_kg": 3.0}}, "payload.mass_kg: vehicle cannot hover"),
]


@pytest.mark.parametrize("data,message", BAD)
def test_bad_scenarios_are_refused_naming_the_key(data, message):
    with pytest.raises(ScenarioError) as exc:
        scenario_from_mapping(data)
    assert message in str(exc.value)


def test_bad_file_names_the_file_and_key(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[payload]\nmass_kg = -1\n")
    with pytest.raises(ScenarioError, match=r"bad.toml:2: payload.mass_kg: must be > 0, got -1"):
        load_scenario(f)  # the shared loader names the line, as plans do
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    with pytest.raises(ScenarioError, match=r"bad.toml: not a text file"):
        load_scenario(f)
    with pytest.raises(ScenarioError, match=r"is a directory"):
        load_scenario(tmp_path)
    f.write_text("[payload\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")


def test_command_line_overrides_are_validated():
    s = with_overrides(Scenario(), payload_mass_kg=0.3, cable_length_m=2.0, wind_mps=(1.0, 0.0, 0.0))
    assert (s.payload.mass_kg, s.payload.cable_length_m, s.wind.constant_mps) == (0.3, 2.0, (1.0, 0.0, 0.0))
    with pytest.raises(ScenarioError, match="--cable-length: must be > 0"):
        with_overrides(Scenario(), cable_length_m=-1.0)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_any_float_for_a_length_is_taken_or_refused_cleanly(value):
    try:
        s = scenario_from_mapping({"payload": {"cable_length_m": value}})
    except ScenarioError as exc:
        assert "payload.cable_length_m" in str(exc)
    else:
        assert s.payload.cable_length_m == value and value > 0 and math.isfinite(value)
