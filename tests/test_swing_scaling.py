"""The controllers' weights carried to the payload flown (swingdamp.design.swing_scaling)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from swingdamp.design import swing_scaling
from swingdamp.design.factory import build_controller, swing_frequency_of
from swingdamp.control.lqr import augmented_model, lqr_gain
from swingdamp.fit.model import ModelKind
from swingdamp.fit.physical import PendulumParams, discrete_matrices, physical_model
from swingdamp.plan.flight_plan import load_plan
from tests.conftest import ROOT


def _closed_loop_poles(p: PendulumParams, Q, R) -> np.ndarray:
    A, B = augmented_model(p)
    gain = p.input_gain * (p.vehicle_mass_kg + p.payload_mass_kg)
    K = np.atleast_2d(lqr_gain(p, Q, R))[:, :4] * gain  # on the force, without the lag state
    return np.sort_complex(np.linalg.eigvals(A - B @ K))


@settings(max_examples=25, deadline=None)
@given(l1=st.floats(0.3, 3.0), l2=st.floats(0.3, 3.0), mp=st.floats(0.05, 0.5))
def test_rescaled_lqr_keeps_its_closed_loop_in_units_of_the_swing(l1, l2, mp):
    """Without damping or lag the pendulum is the same system in t' = omega t at every length, so
    the rescaled weights must give closed-loop poles that scale exactly with the swing frequency."""
    Q, R = (0.1, 10.0, 0.0, 100.0), 13.0
    p1, p2 = (PendulumParams(0.8, mp, length, 0.0, 0.0) for length in (l1, l2))
    f1, f2 = p1.swing_frequency_hz, p2.swing_frequency_hz
    e1 = _closed_loop_poles(p1, Q, R) / f1
    e2 = _closed_loop_poles(p2, swing_scaling.lqr_weights(Q, swing_scaling.ratio(f2, f1)), R) / f2
    assert np.allclose(e1, e2, rtol=1e-5, atol=1e-6)


def test_ratio_one_or_no_reference_leaves_the_weights():
    assert swing_scaling.ratio(0.8, 0.0) == 1.0 and swing_scaling.ratio(None, 0.56) == 1.0
    assert swing_scaling.lqr_weights((0.1, 10.0, 0.0, 100.0), 1.0) == (0.1, 10.0, 0.0, 100.0)
    assert swing_scaling.mpc_weights((2.0, 0.0, 10.0), 10.0, 1.0) == ((2.0, 0.0, 10.0), 10.0)
    w_y, w_du = swing_scaling.mpc_weights((2.0, 0.0, 10.0), 10.0, 2.0)
    assert w_y == (4.0, 0.0, 5.0) and w_du == 5.0


def test_the_swing_frequency_is_read_off_a_delay_model():
    """A discretised pendulum's A: its least damped swing-band pair is the pendulum's frequency."""
    p = PendulumParams(0.8, 0.3, 0.5, 0.001, 0.0)
    Ad, _, _ = discrete_matrices(p, 0.03)
    f = swing_scaling.delay_model_swing_hz(Ad, 0.03)
    assert f is not None and math.isclose(f, p.swing_frequency_hz, rel_tol=0.02)
    assert swing_scaling.delay_model_swing_hz(np.diag([0.9, 0.5]), 0.03) is None


def test_the_factory_designs_on_the_identified_swing():
    """The LQR built for a 0.5 m cable carries the rescaled weights (and the plan's as given with
    reference_swing_hz = 0); flying its own step response as the reference (two degrees of
    freedom, defaults.LQR_RESPONSE_REFERENCE) its integral weight is then LQR_INTEGRAL_SCALE x."""
    import dataclasses

    from swingdamp.control import defaults

    def as_flown(q):
        q = tuple(q)
        return (q[0] * defaults.LQR_INTEGRAL_SCALE, *q[1:]) if defaults.LQR_RESPONSE_REFERENCE else q

    plan = load_plan(ROOT / "flightplans" / "id_then_damp.toml")
    p = PendulumParams(0.796, 0.3, 0.5, 0.001, 0.01, 1.0, 0.1)
    models = {ModelKind.PHYSICAL: physical_model(p, 0.03, "greybox")}
    assert math.isclose(swing_frequency_of(models), p.swing_frequency_hz)
    lqr = build_controller("LQR", models, plan).north
    r = p.swing_frequency_hz / plan.damping.reference_swing_hz
    assert np.allclose(lqr.Q, as_flown(swing_scaling.lqr_weights(plan.damping.lqr.Q, r)))
    assert not np.allclose(lqr.Q, as_flown(plan.damping.lqr.Q))  # rescaled indeed
    fixed = dataclasses.replace(plan, damping=dataclasses.replace(plan.damping, reference_swing_hz=0.0))
    assert build_controller("LQR", models, fixed).north.Q == as_flown(plan.damping.lqr.Q)


def test_a_swing_from_the_payloads_position_gives_the_mpc_a_wandering_bias_scaled_by_the_line():
    """With ``position:SYSID`` the MPC's swing bias is a random walk of POSITION_WANDER metres per
    sqrt(s) over the identified line (the two positions' difference wanders: a slow false swing the
    MPC would otherwise fly); with a sensor it keeps the sensor's constant-offset setting."""
    import dataclasses

    from swingdamp.control import mpc_settings
    from swingdamp.design.factory import _mpc_bias_noise, line_length_of

    plan = load_plan(ROOT / "flightplans" / "quick_id_then_damp.toml")
    sensor = mpc_settings.MPCSettings().bias_noise
    by_position = dataclasses.replace(plan, payload_angles="position:2")
    w = mpc_settings.POSITION_WANDER_M_PER_SQRT_S
    for length in (1.0, 2.0):
        models = {ModelKind.PHYSICAL: physical_model(PendulumParams(3.0, 0.3, length, 0.001, 0.01), 0.03, "greybox")}
        assert math.isclose(line_length_of(models), length)
        assert _mpc_bias_noise(models, "N", plan, sensor) == sensor
        assert math.isclose(_mpc_bias_noise(models, "N", by_position, sensor), w ** 2 * plan.sample_time_s / length ** 2)
    assert _mpc_bias_noise({}, "N", by_position, sensor) == sensor  # no model: no line to scale by
    assert math.isclose(_mpc_bias_noise(models, "N", by_position, sensor) * 4,
                        _mpc_bias_noise({ModelKind.PHYSICAL: physical_model(
                            PendulumParams(3.0, 0.3, 1.0, 0.001, 0.01), 0.03, "greybox")}, "N", by_position, sensor))
