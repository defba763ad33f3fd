"""Pure pieces of the control cascade: quaternion helpers, attitude from thrust, mixer."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from swingdamp.sim.cascade import (Mixer, PositionControl, body_z_to_attitude, quat_from_euler, quat_mul, quat_to_euler)
from swingdamp.sim.dynamics import quat_to_dcm
from swingdamp.sim import px4_params

angles = st.floats(min_value=-1.4, max_value=1.4)
yaws = st.floats(min_value=-3.1, max_value=3.1)


@given(angles, angles, yaws)
def test_euler_round_trip(roll, pitch, yaw):
    r, p, y = quat_to_euler(quat_from_euler(roll, pitch, yaw))
    assert (r, p, y) == pytest.approx((roll, pitch, yaw), abs=1e-9)


@settings(deadline=None)  # the first call loads numba's compiled quat_to_dcm
@given(st.floats(-0.9, 0.9), st.floats(-0.9, 0.9), yaws)
def test_attitude_from_body_z_has_that_body_z_and_heading(zx, zy, yaw):
    z = np.array([zx, zy, 1.0])
    z /= np.linalg.norm(z)
    q = body_z_to_attitude(tuple(z), yaw)
    R = np.empty((3, 3))
    quat_to_dcm(np.array(q), R)
    assert np.allclose(R[:, 2], z, atol=1e-9)
    # body x lies in the vertical plane of the heading
    heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert abs(np.dot(np.cross(heading, [0, 0, 1.0]), R[:, 0])) < 1e-9


def test_quaternion_product_composes_rotations():
    a, b = quat_from_euler(0.1, 0.0, 0.0), quat_from_euler(0.0, 0.0, 0.3)
    Ra, Rb, Rab = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    quat_to_dcm(np.array(a), Ra)
    quat_to_dcm(np.array(b), Rb)
    quat_to_dcm(np.array(quat_mul(a, b)), Rab)
    assert np.allclose(Rab, Ra @ Rb)


@given(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.02, 0.02), st.floats(0.2, 0.7))
def test_mixer_reproduces_demanded_torque_and_thrust_when_unsaturated(tx, ty, tz, c):
    arm, k, tmax = 0.11, 0.016, 6.85
    a = arm / math.sqrt(2)
    # rotor thrusts -> (roll, pitch, yaw torque, total thrust)
    E = np.array([[-a, a, a, -a], [a, -a, a, -a], [k, k, -k, -k], [1.0, 1.0, 1.0, 1.0]])
    exact = np.linalg.solve(E, [tx, ty, tz, 4 * c * tmax])
    T = np.array(Mixer(arm, k, tmax).mix((tx, ty, tz), c))
    assert np.all((T >= 0.0) & (T <= tmax))
    if np.all((exact >= 0.0) & (exact <= tmax)):
        assert np.allclose(T, exact, atol=1e-9)
    elif 0.0 < T.min() and T.max() < tmax:
        # desaturated by shifting the collective: roll/pitch torque kept
        assert np.allclose((E @ T)[:2], [tx, ty], atol=1e-9)


def test_pure_acceleration_axis_passes_straight_through_and_tilt_is_limited():
    pc = PositionControl(px4_params.default_values())
    pc.hover_thrust = 0.4
    nan = math.nan
    pc.update((0, 0, -2), (0, 0, 0), (0, 0, 0), (nan, nan, -2), (nan, nan, nan), (1.5, -0.5, nan), 0.02)
    assert pc.acc_sp[0] == 1.5 and pc.acc_sp[1] == -0.5
    thr = pc.thr_sp
    assert thr[0] / -thr[2] == pytest.approx(1.5 / 9.80665, rel=1e-6)
    pc.update((0, 0, -2), (0, 0, 0), (0, 0, 0), (nan, nan, -2), (nan, nan, nan), (50.0, 0.0, nan), 0.02)
    thr = pc.thr_sp
    assert math.atan2(math.hypot(thr[0], thr[1]), -thr[2]) == pytest.approx(math.radians(45), abs=1e-6)


def test_gyro_low_pass_is_px4s_second_order_butterworth():
    """The rate loop's gyro filter (IMU_GYRO_CUTOFF): scipy's Butterworth by the bilinear
    transform at the same cutoff, started at steady state; off at 0 Hz and at Nyquist."""
    from scipy.signal import butter, lfilter, lfilter_zi

    from swingdamp.sim.cascade import LowPass2p

    dt, fc = 0.002, 30.0
    x = np.random.default_rng(4).normal(size=2000) + 1.5
    f = LowPass2p(fc)
    ours = np.array([f.apply(v, dt) for v in x])
    b, a = butter(2, fc, fs=1.0 / dt)
    ref = lfilter(b, a, x, zi=lfilter_zi(b, a) * x[0])[0]
    assert np.allclose(ours, ref, atol=1e-9)
    assert np.std(ours[100:]) < 0.5 * np.std(x[100:])  # it does filter
    assert LowPass2p(0.0).apply(3.0, dt) == 3.0 and LowPass2p(300.0).apply(3.0, dt) == 3.0


def test_rate_loop_controls_the_filtered_gyro():
    """A rate step seen through IMU_GYRO_CUTOFF: the P term's error decays over the filter's
    few ms, not in one sample (the plant was more lenient than PX4 without it)."""
    from swingdamp.sim.cascade import RateControl

    p = {k: v.default for k, v in px4_params.PARAMS.items()}
    p.update(MC_ROLLRATE_I=0.0, MC_ROLLRATE_D=0.0, IMU_GYRO_CUTOFF=30.0)  # PX4's (off by default here)
    rc = RateControl(p)
    rc.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.002, landed=False)
    first = rc.update((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.002, landed=False)[0]
    assert -p["MC_ROLLRATE_P"] * 0.2 < first < 0.0  # a fraction of the unfiltered -P * 1 rad/s
    for _ in range(100):
        last = rc.update((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.002, landed=False)[0]
    assert last == pytest.approx(-p["MC_ROLLRATE_P"], rel=1e-3)
