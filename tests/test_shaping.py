"""Input shaping (issue 15): ZV / ZVD impulses, the shaped reference, and PID+ZV / PID+ZVD
flown in lockstep on S1 next to the LQR and the MPC."""

import cmath
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swingdamp.control.base import Measurement
from swingdamp.control.shaping import ShapedPID, shaper_impulses


def residual(amps, times, f_d, zeta):
    """Residual vibration of a lightly damped mode after the impulses (1 = unshaped)."""
    wn = 2 * math.pi * f_d / math.sqrt(1 - zeta ** 2)
    s = complex(-zeta * wn, 2 * math.pi * f_d)
    return abs(sum(a * cmath.exp(s * (times[-1] - t)) for a, t in zip(amps, times)))


@settings(max_examples=50, deadline=None)
@given(st.floats(0.2, 1.5), st.floats(0.0, 0.3))
def test_shapers_cancel_the_mode_they_are_tuned_to(f_d, zeta):
    for kind in ("ZV", "ZVD"):
        amps, times = shaper_impulses(kind, f_d, zeta)
        assert sum(amps) == pytest.approx(1.0) and all(a > 0 for a in amps)
        assert residual(amps, times, f_d, zeta) < 1e-9
    # ZVD is the robust one: at a 20 % frequency error it leaves less swing than ZV
    for err in (0.8, 1.2):
        zv = residual(*shaper_impulses("ZV", f_d, zeta), f_d * err, zeta)
        zvd = residual(*shaper_impulses("ZVD", f_d, zeta), f_d * err, zeta)
        assert zvd < zv < 0.5


def test_bad_shaper_arguments_are_refused():
    with pytest.raises(ValueError, match="f_d > 0"):
        shaper_impulses("ZV", 0.0, 0.05)
    with pytest.raises(ValueError, match="unknown shaper"):
        shaper_impulses("EI", 0.5, 0.05)


def test_the_shaped_reference_is_the_step_split_into_its_impulses():
    pid = ShapedPID("ZV", 0.5, 0.0)  # K = 1: half the step at once, the other half 1 s later
    m = lambda t: Measurement(t, 0.0, 0.0, 0.0, 0.0)
    out = [pid.step(m(k * 0.03), (1.0, -2.0)) for k in range(60)]
    assert out[0] == pytest.approx((0.5, -1.0)) and out[32] == pytest.approx((0.5, -1.0))
    assert out[34] == pytest.approx((1.0, -2.0)) and out[-1] == pytest.approx((1.0, -2.0))
    pid.observe(m(1.8), (0.0, 0.0))  # a missed tick still records the reference change
    assert pid.step(m(1.83), (0.0, 0.0)) == pytest.approx((0.5, -1.0))
    assert pid.step(m(2.85), (0.0, 0.0)) == pytest.approx((0.0, 0.0))


def test_pid_with_a_zv_shaper_flies_in_the_damping_flight_and_cuts_the_pid_swing(tmp_path):
    from swingdamp.fit.model import ModelKind
    from swingdamp.fit.pipeline import fit_logs
    from swingdamp.mission import MissionStatus
    from swingdamp.sim.lockstep import run_lockstep
    from swingdamp.plan.flight_plan import plan_from_mapping
    from swingdamp.sim.params import PayloadParams, Scenario
    from tests.id_flights import id_flight

    grey, _ = fit_logs([id_flight(0.3, 2.0)], "greybox")
    plan = plan_from_mapping({"name": "shapers", "damping": {
        "controllers": ["PID", "PID+ZV", "PID+ZVD"], "steps": [[1.0, 20.0], [-1.0, 20.0]], "settle_s": 5.0}})
    result = run_lockstep(plan, Scenario(payload=PayloadParams(mass_kg=0.3, cable_length_m=2.0), seed=4), tmp_path,
                          models={ModelKind.PHYSICAL: grey})
    assert result.status is MissionStatus.OK, result.status_text
    f_d = result.designs["PID+ZV"]["f_d_hz"]
    assert 0.3 < f_d < 0.45 and result.designs["PID+ZVD"]["shaper"] == "ZVD"  # the swing under the PID: 0.38 Hz
    pid, zv, zvd = (result.controllers[n]["swing_settling_s"] for n in ("PID", "PID+ZV", "PID+ZVD"))
    assert zv * 1.5 < pid and zvd * 1.5 < pid, (pid, zv, zvd)
    assert result.controllers["PID+ZVD"]["peak_theta_deg"] < result.controllers["PID"]["peak_theta_deg"]
    assert not result.warnings, result.warnings
    assert "PID+ZVD" in (tmp_path / "report.html").read_text()
