"""Equations of motion against closed forms (swing frequency, the planar linear model,
energy conservation, double-pendulum normal modes)."""

import dataclasses
import math

import numpy as np
import pytest

from swingdamp.sim import dynamics as dyn
from swingdamp.sim.params import (GRAVITY_MPS2 as G, InitialState, NoiseParams, PayloadKind, PayloadParams,
                        Scenario, VehicleParams)


def frictionless(payload: PayloadParams, **initial) -> Scenario:
    """No drag, no cable damping, no noise; starting 50 m up."""
    return Scenario(vehicle=VehicleParams(drag_area_m2=(0.0, 0.0, 0.0)),
                    payload=dataclasses.replace(payload, drag_area_m2=0.0, cable_damping_nms=0.0, damping2_nms=0.0),
                    noise=NoiseParams(enabled=False),
                    initial=InitialState(position_m=(0.0, 0.0, -50.0), **initial))


def hover_motors(s: Scenario, x: np.ndarray) -> np.ndarray:
    """Equal rotor thrusts carrying vehicle + payload; set both the command and the state."""
    each = (s.vehicle.mass_kg + s.payload.total_mass_kg) * G / 4
    x[dyn.IX_MOTOR:dyn.IX_MOTOR + 4] = each
    return np.full(4, each)


def simulate(s: Scenario, seconds: float, captive: bool = False, x0=None, every: int = 1):
    P = dyn.pack_params(s)
    P[dyn.P_CAPTIVE] = 1.0 if captive else 0.0
    P[dyn.P_GROUND] = 0.0
    x = dyn.initial_state(s) if x0 is None else x0.copy()
    cmd = hover_motors(s, x)
    aux = np.zeros(dyn.N_AUX)
    zero = np.zeros(3)
    dt = 1.0 / s.physics_rate_hz
    n = int(round(seconds / dt / every))
    t = np.arange(1, n + 1) * dt * every
    xs = np.empty((n, dyn.N_STATE))
    for k in range(n):
        dyn.rk4_steps(x, cmd, zero, zero, P, dt, every, aux)
        xs[k] = x
    return t, xs, P


@pytest.mark.parametrize("length", [0.5, 1.0, 2.0])
def test_captive_swing_period_is_that_of_a_simple_pendulum(length):
    s = frictionless(PayloadParams(mass_kg=0.2, cable_length_m=length),
                     payload_angles_rad=(math.radians(1.0), 0.0))
    t, xs, _ = simulate(s, 30.0, captive=True)
    theta = np.arctan2(xs[:, dyn.IX_R1], xs[:, dyn.IX_R1 + 2])
    from tests.plant_helpers import zero_crossing_period
    period = zero_crossing_period(t, theta)
    expected = 2 * math.pi * math.sqrt(length / G)
    assert period == pytest.approx(expected, rel=0.01)


@pytest.mark.parametrize("mass,length", [(0.1, 0.5), (0.3, 2.0), (0.2, 1.0)])
def test_free_vehicle_swing_frequency(mass, length):
    """With the vehicle free and thrust unchanged: w^2 = g (m_Q + m_p) / (m_Q l)."""
    s = frictionless(PayloadParams(mass_kg=mass, cable_length_m=length),
                     payload_angles_rad=(math.radians(1.0), 0.0))
    t, xs, _ = simulate(s, 30.0)
    theta = np.arctan2(xs[:, dyn.IX_R1], xs[:, dyn.IX_R1 + 2])
    from tests.plant_helpers import zero_crossing_period
    w = 2 * math.pi / zero_crossing_period(t, theta)
    mq = s.vehicle.mass_kg
    assert w ** 2 == pytest.approx(G * (mq + mass) / (mq * length), rel=0.01)


def planar_linear_model(mq, mp, l, c_theta, c_air=0.0):
    """DESIGN.md section 6: x = [v, theta, theta_dot], u = F (N)."""
    A = np.array([
        [-c_air / mq, mp * G / mq, c_theta / (l * mq)],
        [0.0, 0.0, 1.0],
        [c_air / (mq * l), -(mq + mp) * G / (mq * l), -c_theta * (mq + mp) / (mq * mp * l * l)],
    ])
    B = np.array([1.0 / mq, 0.0, -1.0 / (mq * l)])
    return A, B


@pytest.mark.parametrize("mp,l,c", [(0.2, 1.0, 0.001), (0.3, 2.0, 0.05), (0.1, 0.5, 0.02)])
def test_jacobian_at_hover_equals_the_planar_linear_model(mp, l, c):
    """Numerical Jacobian of the full 6-DOF plant at hover, reduced to the North axis.

    This pins the sign of the gravity term that the seed's eq. 5.16 prints as positive."""
    s = Scenario(payload=PayloadParams(mass_kg=mp, cable_length_m=l, cable_damping_nms=c),
                 noise=NoiseParams(enabled=False), initial=InitialState(position_m=(0.0, 0.0, -50.0)))
    P = dyn.pack_params(s)
    P[dyn.P_GROUND] = 0.0
    base = dyn.initial_state(s)
    cmd = hover_motors(s, base)
    dx = np.zeros(dyn.N_STATE)
    aux = np.zeros(dyn.N_AUX)

    def f(z):
        v, th, thd, force = z
        x = base.copy()
        x[dyn.IX_VEL] = v
        x[dyn.IX_R1:dyn.IX_R1 + 3] = (math.sin(th), 0.0, math.cos(th))
        x[dyn.IX_R1D:dyn.IX_R1D + 3] = (thd * math.cos(th), 0.0, -thd * math.sin(th))
        dyn.derivative(x, cmd, np.zeros(3), np.array([force, 0.0, 0.0]), P, dx, aux)
        r, rd, rdd = x[dyn.IX_R1:dyn.IX_R1 + 3], x[dyn.IX_R1D:dyn.IX_R1D + 3], dx[dyn.IX_R1D:dyn.IX_R1D + 3]
        theta_dot = r[2] * rd[0] - r[0] * rd[2]
        theta_ddot = r[2] * rdd[0] - r[0] * rdd[2]
        return np.array([dx[dyn.IX_VEL], theta_dot, theta_ddot])

    J = np.empty((3, 4))
    for j in range(4):
        h = 1e-6
        e = np.zeros(4)
        e[j] = h
        J[:, j] = (f(e) - f(-e)) / (2 * h)
    A, B = planar_linear_model(s.vehicle.mass_kg, mp, l, c)
    expected = np.column_stack([A, B])
    for i in range(3):
        for j in range(4):
            if expected[i, j] == 0.0:
                assert abs(J[i, j]) < 1e-7, (i, j, J[i, j])
            else:
                assert J[i, j] == pytest.approx(expected[i, j], rel=1e-3), (i, j)
    # the gravity term of theta'' is negative: a hanging pendulum is stable
    assert J[2, 1] < 0


@pytest.mark.parametrize("kind", [PayloadKind.SINGLE, PayloadKind.DOUBLE])
def test_energy_is_conserved_without_drag_and_damping(kind):
    s = frictionless(PayloadParams(kind=kind, mass_kg=0.3, cable_length_m=1.5, mass2_kg=0.1, length2_m=0.6),
                     payload_angles_rad=(math.radians(25.0), math.radians(-10.0)),
                     payload_angles2_rad=(math.radians(-15.0), math.radians(5.0)),
                     velocity_mps=(1.0, 0.5, -0.2))
    x0 = dyn.initial_state(s)
    x0[dyn.IX_R1D:dyn.IX_R1D + 3] = np.cross([0.0, 0.0, 0.7], x0[dyn.IX_R1:dyn.IX_R1 + 3])  # spin about D
    t, xs, P = simulate(s, 10.0, x0=x0, every=10)
    thrust = 4 * (s.vehicle.mass_kg + s.payload.total_mass_kg) * G / 4

    def energy(x):
        # mechanical energy minus the work of the constant upward thrust
        return dyn.mechanical_energy(x, P) + thrust * x[dyn.IX_POS + 2]

    hover_motors(s, x0)
    e0 = energy(x0)
    kinetic_scale = 0.5 * (s.vehicle.mass_kg + s.payload.total_mass_kg) * 1.2 ** 2 \
        + s.payload.total_mass_kg * G * 1.5
    drift = max(abs(energy(x) - e0) for x in xs)
    assert drift / kinetic_scale < 1e-6
    # and the cable constraint holds
    assert np.allclose(np.linalg.norm(xs[:, dyn.IX_R1:dyn.IX_R1 + 3], axis=1), 1.0, atol=1e-12)


def test_double_pendulum_shows_two_swing_frequencies():
    m1, m2, l1, l2 = 0.2, 0.1, 0.5, 0.6
    s = frictionless(PayloadParams(kind=PayloadKind.DOUBLE, mass_kg=m1, cable_length_m=l1, mass2_kg=m2, length2_m=l2),
                     payload_angles_rad=(math.radians(2.0), 0.0), payload_angles2_rad=(math.radians(-1.0), 0.0))
    t, xs, _ = simulate(s, 80.0, captive=True, every=10)
    theta = np.arctan2(xs[:, dyn.IX_R1], xs[:, dyn.IX_R1 + 2])
    # normal modes of a double pendulum on a fixed support: det(K - w^2 M) = 0
    M = np.array([[(m1 + m2) * l1 ** 2, m2 * l1 * l2], [m2 * l1 * l2, m2 * l2 ** 2]])
    K = G * np.array([[(m1 + m2) * l1, 0.0], [0.0, m2 * l2]])
    w = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real))
    f_expected = w / (2 * math.pi)
    dt = t[1] - t[0]
    spec = np.abs(np.fft.rfft((theta - theta.mean()) * np.hanning(len(theta)), n=1 << 18))
    freqs = np.fft.rfftfreq(1 << 18, dt)
    peaks = [i for i in range(1, len(spec) - 1) if spec[i] > spec[i - 1] and spec[i] >= spec[i + 1]
             and spec[i] > 0.02 * spec.max()]
    peak_freqs = sorted(freqs[i] for i in sorted(peaks, key=lambda i: -spec[i])[:2])
    assert len(peak_freqs) == 2
    assert peak_freqs[0] == pytest.approx(f_expected[0], rel=0.02)
    assert peak_freqs[1] == pytest.approx(f_expected[1], rel=0.02)
    assert peak_freqs[1] > 1.5 * peak_freqs[0]


def test_no_payload_hovers_on_its_own_weight():
    s = Scenario(payload=PayloadParams(kind=PayloadKind.NONE), noise=NoiseParams(enabled=False),
                 initial=InitialState(position_m=(0.0, 0.0, -10.0)))
    t, xs, _ = simulate(s, 2.0)
    assert np.allclose(xs[-1, dyn.IX_VEL:dyn.IX_VEL + 3], 0.0, atol=1e-9)
