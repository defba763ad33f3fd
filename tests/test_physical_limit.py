"""The physical limit T* (swingdamp.control.physical_limit, issue 26) against closed forms, and
the transfer-time figures of swingdamp.report.metrics.

The closed forms are for the trolley pendulum: a point of suspension whose acceleration a(t) is
the input (no lag, no drag), v' = a, theta'' = -w^2 theta - a/l, w^2 = g/l. From rest, the
swing at T is

    theta'(T)/w + i theta(T) = -(1/(l w)) e^{i w T} integral_0^T a(t) e^{-i w t} dt,

so a swing-free velocity change dv in time T is a profile with
integral_0^T a dt = dv and integral_0^T a(t) e^{-i w t} dt = 0, |a| <= a_max. Let tau = dv/a_max,
the time at full acceleration with no swing condition.

* One-signed profiles (0 <= a <= a_max, the class of the input shapers). Pontryagin's switching
  function is c0 + c1 cos(w t + phi), so the optimum is on-off-on: two pulses of a_max. Two equal
  pulses cancel each other's swing iff they are half a period apart, and they carry dv between
  them, so each lasts tau/2 and

      T*_ZV = pi/w + tau/2        (tau <= 2 pi/w: the pulses do not overlap)

  the ZV shaper's two-pulse transfer at full acceleration. As a_max grows, T* -> pi/w: half a
  swing period (two impulses, the ZV shaper itself).
* Profiles that may brake (-a_max <= a <= a_max, what the controllers do). The switching function
  is the same, now a = a_max sign(.): bang-bang, for T < 2 pi/w with at most two switches; by
  symmetry about T/2 the profile is +a_max, -a_max for a time d, +a_max, with T = tau + 2 d
  (the integral) and the cosine moment of the symmetric profile zero:

      sin(w (tau/2 + d)) = 2 sin(w d / 2),   smallest d > 0,   T*_bb = tau + 2 d

  which is shorter than T*_ZV; and with a loose bound T* tends to zero, not to half a period
  (large accelerations back and forth): "half a swing period" is the one-signed limit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

from swingdamp.control.physical_limit import limit_curve, minimum_transfer
from swingdamp.settling import SWING_BAND_RAD
from swingdamp.fit.physical import G, PendulumParams, physical_model
from swingdamp.report.metrics import FIELDS, step_metrics, transfer_figures

TS = 0.02
L = 1.0
W = math.sqrt(G / L)
HALF = math.pi / W
NO_SLEW = 1e6  # m/s^3: no slew bound


def trolley(ts: float = TS, length: float = L):
    """(A, B, C, ts) of the trolley pendulum, x = [v, theta, theta_dot], input a, zero-order hold."""
    w2 = G / length
    M = np.zeros((4, 4))
    M[:3, :3] = [[0, 0, 0], [0, 0, 1], [0, -w2, 0]]
    M[:3, 3] = [1.0, 0.0, -1.0 / length]
    E = expm(M * ts)
    return E[:3, :3], E[:3, 3:], np.array([[1.0, 0, 0], [0, 1.0, 0]]), ts


def bang_bang_time(tau: float) -> float:
    f = lambda d: math.sin(W * (tau / 2 + d)) - 2 * math.sin(W * d / 2)  # noqa: E731
    ds = np.linspace(1e-6, 2 * math.pi / W, 2001)
    vals = [f(d) for d in ds]
    i = next(i for i in range(len(ds) - 1) if vals[i] * vals[i + 1] <= 0)
    return tau + 2 * brentq(f, ds[i], ds[i + 1])


@pytest.mark.parametrize("a_max", [2.0, 1.0])
def test_one_signed_two_pulse_closed_form(a_max):
    r = minimum_transfer(trolley(), 1.0, a_max, NO_SLEW, one_signed=True, tail_s=1.0)
    assert r.t_star_s == pytest.approx(HALF + 0.5 / a_max, abs=2 * TS)
    assert r.a.min() >= -1e-9 and r.a.max() <= a_max + 1e-9
    # on-off-on: full acceleration at both ends, the swing and its rate zero at T
    assert r.a[0] == pytest.approx(a_max, rel=1e-6) and r.a[-1] == pytest.approx(a_max, rel=0.5)
    assert abs(r.x[r.n_steps, 1]) < 1e-9 and abs(r.x[r.n_steps, 2]) < 1e-9
    assert abs(r.v[r.n_steps] - 1.0) <= 0.02 + 1e-9


def test_loose_bound_tends_to_half_a_period_one_signed_and_below_when_braking():
    loose = minimum_transfer(trolley(), 1.0, 200.0, NO_SLEW, one_signed=True, tail_s=1.0)
    assert loose.t_star_s == pytest.approx(HALF, abs=2 * TS)
    braking = minimum_transfer(trolley(), 1.0, 200.0, NO_SLEW, tail_s=1.0)
    assert braking.t_star_s < 0.5 * HALF  # back and forth: no half-period floor without a sign constraint


@pytest.mark.parametrize("a_max", [2.0, 1.0])
def test_braking_bang_bang_closed_form(a_max):
    r = minimum_transfer(trolley(), 1.0, a_max, NO_SLEW, tail_s=1.0)
    assert r.t_star_s == pytest.approx(bang_bang_time(1.0 / a_max), abs=2 * TS)
    assert r.t_star_s < HALF + 0.5 / a_max
    assert r.a.min() < -0.9 * a_max  # it brakes


def greybox(mp=0.2, l=1.0, ts=0.03, **kw):
    p = PendulumParams(0.796, mp, l, kw.pop("c_theta", 0.004), kw.pop("c_air", 0.06), kw.pop("gain", 0.98),
                       kw.pop("lag", 0.095))
    return physical_model(p, ts, "test")


def test_greybox_with_lag_under_plan_limits_and_tightening_swing_bound():
    m = greybox()
    free = minimum_transfer(m, 1.0, 4.0, 20.0)
    # the prediction: within the limits, swing-free and held from T*
    a = free.a_full
    assert np.abs(a).max() <= 4.0 + 1e-9
    assert np.abs(np.diff(np.concatenate([[0.0], a]))).max() <= 20.0 * m.ts + 1e-9
    after = free.t >= free.t_star_s - 1e-9
    assert np.abs(free.theta[after]).max() <= SWING_BAND_RAD + 1e-9
    assert np.abs(free.v[after] - 1.0).max() <= 0.02 + 1e-9
    assert free.x[free.n_steps, 3] == pytest.approx(free.a_hold, abs=1e-9)  # the lagged acceleration at rest
    # a tighter peak-swing bound costs time, and is kept
    curve = limit_curve(m, 1.0, 4.0, 20.0, [math.radians(d) for d in (8.0, 4.0, 2.5)])
    times = [free.t_star_s] + [t for _, t in curve]
    assert len(curve) == 3 and all(b >= a - 1e-9 for a, b in zip(times, times[1:])) and times[-1] > 1.5 * times[0]
    tight = minimum_transfer(m, 1.0, 4.0, 20.0, math.radians(2.5))
    assert tight.peak_theta_rad <= math.radians(2.5) + 1e-9
    # the same backwards
    back = minimum_transfer(m, -1.0, 4.0, 20.0, v0=1.0)
    assert back.t_star_s == pytest.approx(free.t_star_s, abs=m.ts)


def test_infeasible_inputs_raise():
    m = greybox()
    with pytest.raises(ValueError, match="a_max must be a positive"):
        minimum_transfer(m, 1.0, 0.0, 20.0)
    with pytest.raises(ValueError, match="slew_max must be a positive"):
        minimum_transfer(m, 1.0, 4.0, -1.0)
    with pytest.raises(ValueError, match="dv must be a nonzero"):
        minimum_transfer(m, 0.0, 4.0, 20.0)
    with pytest.raises(ValueError, match="theta_max must be positive"):
        minimum_transfer(m, 1.0, 4.0, 20.0, 0.0)
    with pytest.raises(ValueError, match="needs |a|"):
        minimum_transfer(greybox(c_air=3.0), 2.0, 0.5, 20.0)  # the drag at v1 needs more than a_max
    with pytest.raises(ValueError, match="no swing-free transfer"):
        minimum_transfer(m, 1.0, 4.0, 20.0, math.radians(0.2), max_time_s=3.0)
    with pytest.raises(ValueError, match="single-input"):
        minimum_transfer((np.eye(3), np.ones((3, 2)), np.eye(3)[:2], 0.03), 1.0, 4.0, 20.0)


def test_transfer_figures_in_the_step_metrics():
    ts = 0.03
    t = np.arange(0, 12, ts)
    v = np.clip(t - 2.0, 0, 1)  # a 1 m/s ramp from t = 2 s to 3 s
    theta = np.where(t < 2.0, 0.0, math.radians(5) * np.exp(-(t - 2.0)) * np.sin(4 * (t - 2.0)))
    a = np.gradient(v, ts)
    m = step_metrics(t, v, theta, a, 2.0, 0.0, 1.0, 12.0)
    assert m["transfer_time_s"] == max(m["settling_s"], m["swing_settling_s"])
    assert m["swing_settling_s"] > m["settling_s"] and math.isnan(m["transfer_ratio"])
    m2 = step_metrics(t, v, theta, a, 2.0, 0.0, 1.0, 12.0, t_star_s=1.0)
    assert m2["transfer_ratio"] == pytest.approx(m2["transfer_time_s"])
    same = lambda d: {k: x for k, x in d.items() if k != "transfer_ratio"}  # noqa: E731
    assert same(m2) == same(m)
    assert transfer_figures(1.0, math.inf, 2.0)["transfer_ratio"] == math.inf
    assert {"transfer_time_s", "transfer_ratio"} <= {k for k, _, _ in FIELDS}


def test_velocity_figures_measure_the_response_not_the_sensor_noise():
    """The rule of step_metrics: excursions past the 2 % band count only beyond 3 sigma of the
    0.3 s average's noise, sigma estimated from the log at rest before the step. Noise-free it is
    the plain 2 % band; with the plant's 0.02 m/s of white noise, a response that settles at
    2.53 s (noise-free) reads 1.90-2.83 s on 40 seeds (the plain band on the same average:
    2.29-19.27 s, set by the last noise excursion), and the overshoot of the average stays under
    3 % (at most 2.5 %) where the raw samples' read 4.9-8.1 %."""
    from swingdamp.report.metrics import VELOCITY_BAND, white_noise_sigma

    ts = 0.03
    t = np.arange(-5.0, 20.0, ts)
    tp = np.clip(t, 0.0, None)
    v = np.where(t < 0, 0.0, 1 - np.exp(-tp / 0.6) * (1 + 0.3 * np.sin(3 * tp)))
    theta, a = np.zeros_like(t), np.zeros_like(t)
    clean = step_metrics(t, v, theta, a, 0.0, 0.0, 1.0, 20.0)
    # the plain band's settling, by hand: the sample after the 0.3 s average's last exit
    ys = np.convolve(v[t >= 0], np.ones(10) / 10, mode="same")[:-5]
    assert clean["settling_s"] == pytest.approx(tp[t >= 0][np.where(np.abs(ys - 1) > VELOCITY_BAND)[0][-1] + 1])
    assert clean["settling_s"] == pytest.approx(2.53, abs=0.01) and clean["settling_band_mps"] == 0.02
    assert clean["overshoot"] == clean["overshoot_raw"] == 0.0
    rng = np.random.default_rng(7)
    for _ in range(40):
        m = step_metrics(t, v + rng.normal(0.0, 0.02, len(t)), theta, a, 0.0, 0.0, 1.0, 20.0)
        assert 1.8 <= m["settling_s"] <= 3.0 and m["overshoot"] < 0.03 < m["overshoot_raw"], m
        assert m["velocity_noise_mps"] == pytest.approx(0.02, rel=0.3)
    # a hover's wander (1 cm/s at 0.5 Hz) does not count as noise
    assert white_noise_sigma(0.01 * np.sin(np.arange(300) * ts * 3) + rng.normal(0, 0.02, 300)) == pytest.approx(
        0.02, rel=0.15)
    assert white_noise_sigma(0.01 * np.sin(np.arange(300) * ts * 3)) < 1e-4


def test_optimal_profile_flown_open_loop_on_the_plant_settles_within_ten_percent():
    """The plan's limits on the default payload (0.2 kg, 1 m), noise off, settling on the true
    velocity and swing. The model is the plant's: lag 0.095 s (the grey-box fits on the payload
    grid give 0.091-0.095 s), c_air the plant's drag secant at 1 m/s (0.5 rho C_D A v^2 / v, body
    and payload: 0.06 N s/m) so that the held setpoint holds v1, and the input gain that lands
    this open-loop profile on v1 (0.995; the grey-box fits give 0.983-0.987 with their c_air of
    0.073 from the 1.5 m/s identification range). Open loop, a 1 % gain error is half the 2 %
    velocity band: with gain 0.98 the plant overshoots to 1.023 m/s and settles after 2.6 s."""
    from swingdamp.sim.autopilot import PositionTarget
    from swingdamp.sim.params import NoiseParams, Scenario
    from swingdamp.sim.plant import Plant
    from swingdamp.sim.scripted import enter_offboard, take_off
    from tests.plant_helpers import settling_time

    nan = math.nan
    sc = Scenario(noise=NoiseParams(enabled=False))
    model = greybox(sc.payload.mass_kg, sc.payload.cable_length_m, gain=0.995)
    r = minimum_transfer(model, 1.0, 4.0, 20.0)
    plant = Plant(sc)
    z = take_off(plant, 2.5)

    def target(a):
        return PositionTarget(pos=(nan, nan, z), acc=(float(a), 0.0, nan))

    enter_offboard(plant, target(0.0))
    for _ in range(50):
        plant.autopilot.set_position_target(target(0.0))
        plant.advance(0.02)
    a = np.concatenate([r.a, np.full(int(round(4.0 / model.ts)), r.a_hold)])
    t, v, th = np.arange(len(a) + 1) * model.ts, [], []
    for ak in a:
        tr = plant.truth()
        v.append(tr.velocity_mps[0])
        th.append(tr.payload_angles_rad[0])
        plant.autopilot.set_position_target(target(ak))
        plant.advance(model.ts)
    tr = plant.truth()
    v.append(tr.velocity_mps[0])
    th.append(tr.payload_angles_rad[0])
    t, v, th = t, np.array(v), np.array(th)
    v_settle = settling_time(t, v, 1.0, 0.02)
    swing_out = np.where(np.abs(th) >= SWING_BAND_RAD)[0]
    swing_settle = float(t[swing_out[-1] + 1]) if len(swing_out) else 0.0
    assert max(v_settle, swing_settle) <= 1.1 * r.t_star_s, (v_settle, swing_settle, r.t_star_s)
    assert np.max(np.abs(th)) == pytest.approx(r.peak_theta_rad, rel=0.1)  # the predicted peak swing


def test_a_lower_bound_on_t_star_changes_nothing_but_the_search():
    from swingdamp.control.physical_limit import StepLimit

    m = greybox()
    free = minimum_transfer(m, 1.0, 4.0, 20.0)
    for deg in (3.0, 6.0):
        plain = minimum_transfer(m, 1.0, 4.0, 20.0, math.radians(deg))
        hinted = minimum_transfer(m, 1.0, 4.0, 20.0, math.radians(deg), at_least_s=free.t_star_s)
        assert hinted.t_star_s == plain.t_star_s > free.t_star_s
    lim = StepLimit.from_dict(StepLimit.of(m, 4.0, 20.0).as_dict())  # through a log's sidecar
    assert lim.t_star_s(0.0, 1.0) == free.t_star_s
    assert lim.t_star_s(0.0, 1.0, {"peak_theta_deg": 6.0}) == minimum_transfer(m, 1.0, 4.0, 20.0,
                                                                               math.radians(6.0)).t_star_s
    assert math.isnan(lim.t_star_s(0.0, 1.0, {"peak_theta_deg": 0.5}))  # none within STEP_LIMIT_MAX_S
    assert math.isnan(lim.t_star_s(1.0, 1.0))


def test_a_further_swing_mode_is_left_still_whatever_its_share_of_the_swing():
    """with_modes: a second mode (a double pendulum's) appended to the grey box; the transfer on
    the augmented model leaves that mode still, checked on the mode itself integrated finely
    (its lagged drive, 100 substeps a tick) with the profile, and costs time over the one-mode
    T*; no further mode changes nothing. model_modes reads the modes a grey box carries."""
    from scipy.integrate import solve_ivp

    from swingdamp.control.physical_limit import model_modes, with_modes

    m = greybox()
    A, B, C, ts = with_modes(m, [])
    assert np.array_equal(A, m.A) and np.array_equal(C, m.C)
    f2, z2 = 1.1, 0.02
    two = minimum_transfer(with_modes(m, [(f2, z2)]), 1.0, 4.0, 20.0)
    one = minimum_transfer(m, 1.0, 4.0, 20.0)
    assert two.t_star_s > one.t_star_s
    w = 2 * math.pi * f2
    tau = -ts / math.log(m.A[3, 3])
    a = np.append(two.a_full, two.a_hold)

    def rhs(t, y):  # [q, q', a_f]; the setpoint held over each tick
        u = a[min(int(t / ts + 1e-9), len(a) - 1)]
        return [y[1], -w * w * y[0] - 2 * z2 * w * y[1] + y[2], (u - y[2]) / tau]

    t_end = two.t_star_s + 3.0
    y0 = [0.0, 0.0, two.x[0, 3]]
    sol = solve_ivp(rhs, (0.0, t_end), y0, max_step=ts / 100, t_eval=np.arange(0, t_end, ts / 10), rtol=1e-9, atol=1e-12)
    q, qd = sol.y[0], sol.y[1]
    amp = np.hypot(q - two.a_hold / w ** 2, qd / w)  # about the mode's rest under the held input
    after = sol.t >= two.t_star_s
    assert amp[after].max() < 0.01 * amp.max()
    # without the condition the same mode keeps swinging after the one-mode transfer
    a = np.append(one.a_full, one.a_hold)
    sol = solve_ivp(rhs, (0.0, t_end), y0, max_step=ts / 100, t_eval=np.arange(0, t_end, ts / 10), rtol=1e-9, atol=1e-12)
    amp1 = np.hypot(sol.y[0] - one.a_hold / w ** 2, sol.y[1] / w)
    assert amp1[sol.t >= one.t_star_s].max() > 0.1 * amp1.max()
    m.params["swing_modes_hz"] = [0.6, f2]
    assert model_modes(m) == [(f2, 0.0)]
