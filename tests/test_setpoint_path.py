"""The autopilot's setpoint path in front of the fitted models (swingdamp.design.setpoint_path, issue 30)."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from swingdamp.link.dialect import PX4, ArduPilotDialect
from swingdamp.fit.model import LinearModel, ModelKind
from swingdamp.fit.model_set import ModelSet
from swingdamp.fit.physical import PendulumParams, continuous_matrices, discrete_matrices, physical_model
from swingdamp.design.setpoint_path import lag_model, with_setpoint_lag

TS = 0.03
P = PendulumParams(vehicle_mass_kg=3.0, payload_mass_kg=0.5, cable_length_m=1.0, c_theta=0.01, c_air=0.3,
                   input_gain=1.0, lag_s=0.005)


def step_response(A, B, C, n=200):
    x = np.zeros(A.shape[0])
    out = []
    for _ in range(n):
        x = A @ x + B[:, 0]
        out.append(C @ x)
    return np.array(out)


def exact_lagged(p: PendulumParams, tau: float, ts: float):
    """The pendulum behind a first-order lag tau, discretised exactly (zero-order hold of the
    setpoint u; x = [v, theta, theta_dot, a_f], a_f' = (u - a_f) / tau)."""
    Ac, Bc = continuous_matrices(p)
    gain = p.input_gain * (p.vehicle_mass_kg + p.payload_mass_kg)
    M = np.zeros((5, 5))
    M[:3, :3] = Ac
    M[:3, 3] = Bc[:, 0] * gain
    M[3, 3], M[3, 4] = -1.0 / tau, 1.0 / tau
    E = expm(M * ts)
    return E[:4, :4], E[:4, 4:5], np.eye(2, 4)


def test_a_delay_models_lag_state_matches_the_exact_discretisation_of_the_lagged_pendulum():
    """A model without a lag of its own (the pendulum driven by the setpoint, taken as a generic
    model) behind a 0.15 s lag responds as the exact zero-order-hold discretisation of the
    pendulum with that lag: the lag state is the lag, to within 0.5 % of the response's range."""
    p0 = dataclasses.replace(P, lag_s=0.0)
    Ac, Bc = continuous_matrices(p0)  # the pendulum driven by the setpoint itself, discretised exactly
    M = np.zeros((4, 4))
    M[:3, :3], M[:3, 3] = Ac, Bc[:, 0] * (p0.vehicle_mass_kg + p0.payload_mass_kg)
    E = expm(M * TS)
    A, B, C = E[:3, :3], E[:3, 3:4], np.eye(2, 3)
    generic = LinearModel(A, B, C, TS, kind=ModelKind.DELAY, method="dmdc")
    lagged = lag_model(generic, 0.15)
    assert lagged.n_states == generic.n_states + 1 and lagged.params["setpoint_lag_s"] == 0.15
    exact = step_response(*exact_lagged(p0, 0.15, TS))
    got = step_response(lagged.A, lagged.B, lagged.C)
    unlagged = step_response(A, B, C)
    span = np.ptp(exact, axis=0)
    assert np.max(np.abs(got - exact) / span) < 0.005
    assert np.max(np.abs(unlagged - exact) / span) > 0.05  # the lag matters at this size


def test_a_physical_models_lag_grows_and_its_matrices_follow():
    m = physical_model(P, TS, "greybox", axis="N",
                       params={"double_pendulum": {"lag_s": 0.01, "length1_m": 0.5}})
    out = lag_model(m, 0.15)
    assert out.params["lag_s"] == pytest.approx(0.155)
    assert out.params["double_pendulum"]["lag_s"] == pytest.approx(0.16)
    assert m.params["lag_s"] == pytest.approx(0.005)  # the fitted model itself is left as it was
    A, B, _ = discrete_matrices(dataclasses.replace(P, lag_s=0.155), TS)
    assert np.allclose(out.A, A) and np.allclose(out.B, B)


def test_with_setpoint_lag_keeps_each_kinds_first_axis_and_zero_is_the_same_set():
    north = physical_model(P, TS, "greybox", axis="N")
    east = physical_model(dataclasses.replace(P, cable_length_m=1.2), TS, "greybox", axis="E")
    ms = ModelSet()
    ms.add(east)
    ms.add(north)
    assert with_setpoint_lag(ms, 0.0) is ms
    out = with_setpoint_lag(ms, 0.1)
    assert out.get(ModelKind.PHYSICAL).axis == "E"  # still the first axis
    assert out.get(ModelKind.PHYSICAL, "N").params["lag_s"] == pytest.approx(0.105)


def test_the_dialects_setpoint_lag():
    assert PX4.setpoint_lag_params == () and PX4.setpoint_lag_s({}) == 0.0
    ap = ArduPilotDialect()
    assert ap.setpoint_lag_params == ("ATC_RATE_FF_ENAB", "ATC_INPUT_TC")
    assert ap.setpoint_lag_s({"ATC_RATE_FF_ENAB": 1.0, "ATC_INPUT_TC": 0.3}) == pytest.approx(0.3)
    assert ap.setpoint_lag_s({"ATC_RATE_FF_ENAB": 0.0, "ATC_INPUT_TC": 0.3}) == 0.0  # no shaping
    assert ap.setpoint_lag_s({}) == pytest.approx(0.15)  # not read: Copter's default
    assert ap.setpoint_lag_s({"ATC_INPUT_TC": math.nan}) == pytest.approx(0.15)
