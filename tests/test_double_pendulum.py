"""The double-pendulum grey box (swingdamp.fit.double_pendulum): its model against closed forms,
its fit against data it made, and the transfers planned on it (issue 26)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swingdamp.control.min_time import TransferProfiles
from swingdamp.control.physical_limit import transfer_model
from swingdamp.fit.double_pendulum import (DoublePendulumParams, discrete_matrices, double_pendulum_fit,
                                             fit_double_pendulum)
from swingdamp.fit.model import LinearModel, ModelKind
from swingdamp.fit.physical import G, PendulumParams, physical_model
from swingdamp.fit.signals import IdData, Segment

TS = 0.03
S4 = DoublePendulumParams(0.796, 0.2, 0.5, 0.1, 0.6, 0.002, 0.002, 0.1, 1.0, 0.1)


def test_a_vanishing_second_mass_leaves_the_single_pendulum():
    p = DoublePendulumParams(0.8, 0.3, 1.0, 1e-7, 0.5, 0.0, 0.0, 0.0)
    single = PendulumParams(0.8, 0.3, 1.0, 0.0, 0.0).swing_frequency_hz
    assert p.modes_hz()[0] == pytest.approx(single, rel=1e-5)


def test_two_equal_masses_on_equal_links_under_a_heavy_vehicle_have_the_closed_form_modes():
    # a fixed support: w^2 = (2 -+ sqrt 2) g / l for m1 = m2, l1 = l2
    p = DoublePendulumParams(1e6, 0.1, 0.5, 0.1, 0.5, 0.0, 0.0, 0.0)
    want = [math.sqrt((2 - s * math.sqrt(2)) * G / 0.5) / (2 * math.pi) for s in (1, -1)]
    assert p.modes_hz() == pytest.approx(want, rel=1e-5)


def test_at_rest_the_held_input_balances_the_drag_and_the_links_hang_straight():
    A, B, C = discrete_matrices(S4, TS)
    v = 1.0
    a_hold = S4.c_air * v / (S4.input_gain * (S4.vehicle_mass_kg + S4.mass1_kg + S4.mass2_kg))
    x = np.array([v, 0.0, 0.0, a_hold, 0.0, 0.0])
    np.testing.assert_allclose(A @ x + B[:, 0] * a_hold, x, atol=1e-12)
    np.testing.assert_allclose(C @ x, [v, 0.0])


def simulated_data(p: DoublePendulumParams, seconds: float = 120.0, seed: int = 1) -> IdData:
    """The model's own response to a random staircase of setpoints, as the fit reads a flight."""
    rng = np.random.default_rng(seed)
    A, B, C = discrete_matrices(p, TS)
    n = int(seconds / TS)
    u = np.repeat(rng.uniform(-1.5, 1.5, n // 40 + 1), 40)[:n]
    x = np.zeros(6)
    y = np.empty((n, 2))
    for k in range(n):
        y[k] = C @ x
        x = A @ x + B[:, 0] * u[k]
    t = np.arange(n) * TS
    seg = Segment(t, y, u[:, None], np.full(n, np.nan), np.ones(n), np.zeros(n), np.full(n, np.nan))
    return IdData("N", TS, [seg], [seg.slice(0, 0)], [seg.slice(0, 0)], np.zeros(1), np.zeros(2), np.ptp(y, axis=0))


def test_the_fit_recovers_the_double_pendulum_that_made_the_data():
    data = simulated_data(S4)
    start = PendulumParams(S4.vehicle_mass_kg, S4.mass1_kg + S4.mass2_kg, 0.9, 0.01, 0.12, 1.0, 0.05)
    p, info = fit_double_pendulum(data, start, S4.modes_hz())
    assert p.length1_m == pytest.approx(S4.length1_m, rel=0.02)
    assert p.length2_m == pytest.approx(S4.length2_m, rel=0.02)
    assert p.mass2_kg == pytest.approx(S4.mass2_kg, rel=0.03)
    assert p.lag_s == pytest.approx(S4.lag_s, rel=0.03)
    assert info["modes_hz"] == pytest.approx(S4.modes_hz(), rel=0.01)
    entries = double_pendulum_fit(data, start, S4.modes_hz())
    assert entries["double_pendulum_fit"]["cost"] < entries["double_pendulum_fit"]["single_cost"]
    assert entries["double_pendulum"]["length1_m"] == pytest.approx(p.length1_m)


def test_without_two_modes_there_is_no_fit_and_the_reason_is_given():
    data = simulated_data(S4, seconds=30.0)
    start = PendulumParams(0.796, 0.3, 0.9, 0.01, 0.12)
    entries = double_pendulum_fit(data, start, [0.6])
    assert "double_pendulum" not in entries
    assert "two positive swing modes" in entries["double_pendulum_fit"]["refused"]


def test_the_transfers_are_planned_on_the_fit_and_leave_the_second_link_still():
    single = PendulumParams(0.796, 0.3, 0.97, 0.1, 0.07, 0.96, 0.024)
    grey = physical_model(single, TS, "greybox", params={"swing_modes_hz": [0.58, 1.12]})
    A1, *_ = transfer_model(grey)
    assert A1.shape == (6, 6)  # the first mode's pendulum and one appended oscillator
    grey.params["double_pendulum"] = {k: float(v) for k, v in S4.__dict__.items()}
    A, B, C, ts = transfer_model(grey)
    np.testing.assert_allclose(A, discrete_matrices(S4, TS)[0])
    prof = TransferProfiles(A, B, C, ts, [1.0], 3.6, 20.0, math.radians(5.0))
    rows = np.array(prof.profiles[0][1])  # (u, v, th1, th1', a_f, th2, th2') per m/s
    assert rows[-1, 1] == pytest.approx(1.0, abs=0.003)
    np.testing.assert_allclose(rows[-1, [2, 3, 5, 6]], 0.0, atol=1e-6)
    assert np.abs(rows[:, 2]).max() <= math.radians(5.0) + 1e-9
    # flown through the model from rest, the profile leaves both links hanging still
    x = np.zeros(6)
    for u in rows[:, 0]:
        x = A @ x + B[:, 0] * u
    np.testing.assert_allclose(x[[1, 2, 4, 5]], 0.0, atol=1e-6)
    assert isinstance(grey, LinearModel) and grey.kind is ModelKind.PHYSICAL
