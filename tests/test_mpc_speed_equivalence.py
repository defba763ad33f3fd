"""The flight path's folded arithmetic (issue "Real time on a companion computer") gives what the
straightforward numpy code gave: the MPC with its Kalman filter, the LQR's predictor and the
swing estimator, each replayed over a recorded sequence against a reference written the way the
controllers computed before (within 1e-12); and every controller survives pickling."""

import math
import pickle
from types import SimpleNamespace

import numpy as np
import pytest

from swingdamp.control.base import Measurement, TwoAxis
from swingdamp.control.lqr import AxisLQR
from swingdamp.control.mpc import AxisMPC, MPCSettings, QPStatus
from swingdamp.control.swing_estimator import SwingEstimator
from swingdamp.fit.accelerometer import body_to_ned, cable_angles
from swingdamp.fit.physical import PendulumParams
from swingdamp.fit.pipeline import fit_logs
from tests.id_flights import id_flight

TOL = 1e-12
PARAMS = PendulumParams(vehicle_mass_kg=0.8, payload_mass_kg=0.3, cable_length_m=2.0, c_theta=0.02, c_air=0.3,
                        input_gain=1.0, lag_s=0.1)


@pytest.fixture(scope="module")
def dmdc_model():
    model, _ = fit_logs([id_flight(0.3, 2.0)], "dmdc", q=20, p=31)
    return model


class ReferenceMPC:
    """AxisMPC.step as it was computed before the folding: the filter's three products, the
    prediction loop, the linear term, -H^-1 f and the bounds' check on U (its own QP)."""

    def __init__(self, mpc: AxisMPC):
        self.m = mpc
        self.reset()

    def reset(self):
        self.x = np.zeros(self.m.Aa.shape[0])
        self.started = False
        self.u_prev = 0.0
        self.applied = [0.0] * (self.m.settings.input_delay_steps + 1)

    def step(self, v, theta, v_sp):
        m, kal = self.m, self.m.kalman
        y = np.array([v - m.y_trim[0], theta - m.y_trim[1]])
        if not self.started:
            self.started = True
            k = kal.n_model
            self.x[:k] = np.tile(y, k // 2 + 1)[:k]
            self.x[k] = y[1]
        else:
            self.x = kal._IA @ self.x + kal._IB * self.applied[0] + kal.L @ y
        X = self.x
        for u in self.applied[1:]:
            X = m.Aa @ X + m.Ba[:, 0] * u
        r = v_sp - m.y_trim[0]
        u_t = m.m_r * r + m.m_d * X[-2]
        s = m.settings
        if not s.bounded:
            u0 = m.gain_r * r + m.gain_x @ X + m.gain_t * u_t + m.gain_p * self.u_prev
            status = QPStatus.UNCONSTRAINED
        else:
            f = m.linear_term(X, r, u_t, self.u_prev)
            U = -(m._Hinv @ f)
            u0 = float(U[0])
            dus = np.diff(np.concatenate([[self.u_prev], U]))
            if np.all(np.abs(U + m.u_trim) <= s.a_max_mps2 + 1e-9) and np.all(np.abs(dus) <= s.slew_mps3 * m.ts + 1e-9):
                status = QPStatus.INACTIVE
            else:
                sol, _ = m.solve_qp(f, self.u_prev)
                u0, status = float(sol[0]), QPStatus.OSQP
        self.u_prev = u0
        self.applied = (self.applied + [u0])[-(s.input_delay_steps + 1):]
        return u0 + m.u_trim, status, self.x


def recorded_loop(model, n=900, seed=3):
    """(v, theta, v_sp) of a noisy closed loop on the model flown by the default constrained MPC
    through velocity steps, a wind step half way."""
    rng = np.random.default_rng(seed)
    ctl = AxisMPC(model, MPCSettings(a_max_mps2=1.0, slew_mps3=5.0))
    x = np.zeros(model.n_states)
    out = []
    for k in range(n):
        y = model.C @ x + model.y_trim + rng.normal(0.0, [0.02, 0.003])
        v_sp = (0.0, 1.5, -1.0, 0.5)[(k // 150) % 4]
        a = ctl.step(y[0], y[1], v_sp)
        x = model.A @ x + model.B[:, 0] * (a - model.u_trim[0] + (0.3 if k > n // 2 else 0.0))
        out.append((float(y[0]), float(y[1]), v_sp))
    return out


@pytest.mark.parametrize("settings", [
    MPCSettings(),  # unconstrained: the precomputed gain
    MPCSettings(a_max_mps2=4.0, slew_mps3=20.0),  # the flight default
    MPCSettings(a_max_mps2=0.6, slew_mps3=1.5),  # saturating: the QP runs most ticks
    MPCSettings(a_max_mps2=0.6, slew_mps3=math.inf, input_delay_steps=2),
    MPCSettings(a_max_mps2=math.inf, slew_mps3=2.0, input_delay_steps=0, move_blocks=None),
], ids=["unconstrained", "default", "saturating", "delay2", "delay0-unblocked"])
def test_the_folded_mpc_step_equals_the_reference_over_a_recorded_loop(dmdc_model, settings):
    loop = recorded_loop(dmdc_model)
    fast, ref = AxisMPC(dmdc_model, settings), ReferenceMPC(AxisMPC(dmdc_model, settings))
    statuses = set()
    for v, theta, v_sp in loop:
        a = fast.step(v, theta, v_sp)
        a_ref, status, x_ref = ref.step(v, theta, v_sp)
        assert a == pytest.approx(a_ref, abs=TOL, rel=0)
        assert np.max(np.abs(fast.kalman.x - x_ref)) < TOL
        assert fast.last_status == status
        statuses.add(status)
    if settings.a_max_mps2 == 0.6:
        assert QPStatus.OSQP in statuses and QPStatus.INACTIVE in statuses  # both paths compared


def test_observe_keeps_the_estimator_and_the_pipe_of_moves(dmdc_model):
    s = MPCSettings(a_max_mps2=4.0, slew_mps3=20.0, input_delay_steps=2)
    fast, ref = AxisMPC(dmdc_model, s), ReferenceMPC(AxisMPC(dmdc_model, s))
    for k, (v, theta, v_sp) in enumerate(recorded_loop(dmdc_model, n=300)):
        if k % 7 == 3:  # a missed tick
            fast.observe(v, theta, v_sp)
            kal = ref.m.kalman
            ref.x = kal._IA @ ref.x + kal._IB * ref.applied[0] + kal.L @ np.array([v - ref.m.y_trim[0], theta - ref.m.y_trim[1]])
            ref.applied = (ref.applied + [ref.u_prev])[-3:]
        else:
            assert fast.step(v, theta, v_sp) == pytest.approx(ref.step(v, theta, v_sp)[0], abs=TOL, rel=0)
        assert np.max(np.abs(fast.kalman.x - ref.x)) < TOL


def _two_axis_mpc(model, s):
    return TwoAxis("MPC", AxisMPC(model, s), AxisMPC(model, s, u_trim=0.0, y_trim=np.zeros(2)), 4.0)


def _measurements(loop):
    return [(Measurement(0.03 * k, v, 0.5 * v, th, -th), (r, 0.5 * r)) for k, (v, th, r) in enumerate(loop)]


@pytest.mark.parametrize("make", [
    lambda m: _two_axis_mpc(m, MPCSettings(a_max_mps2=0.6, slew_mps3=1.5)),
    lambda m: _two_axis_mpc(m, MPCSettings(a_max_mps2=0.6, slew_mps3=1.5, qp_solver="osqp")),
    lambda m: TwoAxis("LQR", AxisLQR(PARAMS, 0.03, delay_steps=1), AxisLQR(PARAMS, 0.03), 4.0),
], ids=["mpc-daqp", "mpc-osqp", "lqr"])
def test_a_pickled_controller_steps_identically(dmdc_model, make):
    ctl = make(dmdc_model)
    copy = pickle.loads(pickle.dumps(ctl))
    for m, ref in _measurements(recorded_loop(dmdc_model, n=400)):
        assert copy.step(m, ref) == ctl.step(m, ref)
        assert copy.state() == ctl.state()


def test_a_pickled_mpc_mid_flight_goes_on_as_the_original(dmdc_model):
    ctl = _two_axis_mpc(dmdc_model, MPCSettings(a_max_mps2=0.6, slew_mps3=1.5))
    ms = _measurements(recorded_loop(dmdc_model, n=400))
    for m, ref in ms[:200]:
        ctl.step(m, ref)
    copy = pickle.loads(pickle.dumps(ctl))  # the QP solver is set up again: its warm start is new
    for m, ref in ms[200:]:
        assert copy.step(m, ref) == pytest.approx(ctl.step(m, ref), abs=1e-9)


# ---------------------------------------------------------------------- LQR
def _lqr_reference(ctl: AxisLQR, v, theta, v_sp, st):
    """AxisLQR.step as before: the predictor through numpy products."""
    theta = theta - ctl.theta_trim
    if st["theta_prev"] is not None:
        st["theta_dot"] += ctl.alpha * ((theta - st["theta_prev"]) / ctl.ts - st["theta_dot"])
    st["theta_prev"] = theta
    st["z"] = min(max(st["z"] + (v_sp - v) * ctl.ts, -ctl.integral_limit), ctl.integral_limit)
    X = np.array([v, theta, st["theta_dot"], st["a_f"]])
    for u in st["pending"]:
        X = ctl.Ad @ X + ctl.Bd[:, 0] * u
    k = ctl.K
    a = k[0] * -st["z"] + k[1] * (v_sp - X[0]) + k[2] * -X[1] + k[3] * -X[2] + k[4] * -X[3]
    st["pending"].append(a)
    acting = st["pending"].pop(0)
    st["a_f"] = ctl.Ad[3, 3] * st["a_f"] + (1.0 - ctl.Ad[3, 3]) * acting
    return a


@pytest.mark.parametrize("delay", [1, 3])
def test_the_lqr_predictor_in_floats_equals_the_numpy_one(dmdc_model, delay):
    ctl = AxisLQR(PARAMS, 0.03, theta_trim=0.01, delay_steps=delay)
    st = {"z": 0.0, "theta_prev": None, "theta_dot": 0.0, "a_f": 0.0, "pending": [0.0] * delay}
    for v, theta, v_sp in recorded_loop(dmdc_model, n=400):
        assert ctl.step(v, theta, v_sp) == pytest.approx(_lqr_reference(ctl, v, theta, v_sp, st), abs=TOL, rel=0)


# ---------------------------------------------------------------------- swing estimator
def _cable_angles_reference(f_frd, rpy, v_ned, force_scale, drag, quadratic_drag=(0.0, 0.0)):
    R = body_to_ned(*rpy)
    v_b = R.T @ np.asarray(v_ned, dtype=float)
    speed = float(np.linalg.norm(v_b))
    rx = force_scale[0] * (f_frd[0] + (drag[0] + quadratic_drag[0] * speed) * v_b[0])
    ry = force_scale[1] * (f_frd[1] + (drag[1] + quadratic_drag[1] * speed) * v_b[1])
    h2 = rx * rx + ry * ry
    if h2 > 0.98:
        rx, ry = rx * math.sqrt(0.98 / h2), ry * math.sqrt(0.98 / h2)
        h2 = 0.98
    r = R @ np.array([rx, ry, math.sqrt(1.0 - h2)])
    return math.atan2(r[0], r[2]), math.atan2(r[1], r[2])


def _filter_reference(flt, x, u, y):
    """One of the estimator's filters as before: predict, innovate, correct."""
    xp = flt.A @ x + flt.B * u
    nu = y - flt.C @ xp
    return xp + flt.L @ nu, flt._log_norm - 0.5 * float(nu[-1]) ** 2 / flt._s_z


def _samples(n=700, seed=5):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        t = 0.03 * k
        rpy = (0.05 * math.sin(1.3 * t) + rng.normal(0, 0.005), -0.08 * math.sin(0.9 * t), 0.4 + 0.01 * t)
        v = (1.2 * math.sin(0.3 * t), 0.6 * math.cos(0.2 * t), 0.02 * rng.normal())
        f = (0.9 * math.sin(3.5 * t) + rng.normal(0, 0.15), -0.5 * math.cos(3.5 * t) + rng.normal(0, 0.15),
             -9.81 + rng.normal(0, 0.1))
        if k == 300:
            f = (9.0, 8.0, -9.81)  # a jolt: the inversion caps the direction
        if k == 400:
            f = (math.nan, 0.0, -9.81)  # the IMU not heard
        acc = (0.5 * math.cos(0.3 * t), -0.3 * math.sin(0.2 * t), 0.0)
        out.append(SimpleNamespace(specific_force=f, attitude_rpy=rpy, velocity_ned=v, acc_sp_ned=acc,
                                   thrust=0.55 + 0.01 * rng.normal()))
    return out


def test_the_inversion_in_floats_equals_the_matrix_one():
    for s in _samples(200):
        if not math.isfinite(s.specific_force[0]):
            continue
        got = cable_angles(s.specific_force, s.attitude_rpy, s.velocity_ned, (0.4, 0.35), (0.2, 0.25), (0.01, 0.02))
        want = _cable_angles_reference(s.specific_force, s.attitude_rpy, s.velocity_ned, (0.4, 0.35), (0.2, 0.25),
                                       (0.01, 0.02))
        assert got == pytest.approx(want, abs=TOL, rel=0)


@pytest.mark.parametrize("accelerometer,hover", [
    (None, None),
    ({"mass_ratio": 0.37, "drag_per_g": 0.01, "quadratic_drag_per_g": 0.008, "bias": [0.003, -0.002]}, 0.55),
])
def test_the_swing_estimator_equals_the_reference_over_a_recorded_sequence(accelerometer, hover):
    est = SwingEstimator(PARAMS, PARAMS, 0.03, accelerometer, hover)
    ref = SwingEstimator(PARAMS, PARAMS, 0.03, accelerometer, hover)  # its filters' matrices and constants
    xs = [[None, None], [None, None]]  # per axis: the payload's and the bare filter's state
    mu = ref.payload_probability
    for s in _samples():
        got = est.update(s)
        if not math.isfinite(s.specific_force[0]):
            assert all(math.isnan(g) for g in got)
            continue
        f = (s.specific_force[0] - ref.bias[0], s.specific_force[1] - ref.bias[1], s.specific_force[2])
        z = _cable_angles_reference(f, s.attitude_rpy, s.velocity_ned, ref.force_scale, ref.drag, ref.quadratic_drag)
        line = (math.atan2(*body_to_ned(*s.attitude_rpy)[[0, 2], 2]), math.atan2(*body_to_ned(*s.attitude_rpy)[[1, 2], 2]))
        steps = []
        for i, ax in enumerate(ref.axes):
            u, v = s.acc_sp_ned[i], s.velocity_ned[i]
            if xs[i][0] is None:
                xs[i] = [np.array([v, z[i], 0.0, u, 0.0]), np.array([v, u, z[i] - line[i]])]
                lp = lb = 0.0
            else:
                xs[i][0], lp = _filter_reference(ax.payload, xs[i][0], u, np.array([v, z[i]]))
                xs[i][1], lb = _filter_reference(ax.bare, xs[i][1], u, np.array([v, z[i] - line[i]]))
            steps.append((float(xs[i][0][1]), lp, lb))
        mu = 0.999 * mu + 0.001 * (1.0 - mu)
        log_ratio = max(-50.0, min(50.0, sum(st[1] - st[2] for st in steps) + ref._thrust_evidence(s)))
        mu = min(1.0 - 1e-6, max(1e-6, mu / (mu + (1.0 - mu) * math.exp(-log_ratio))))
        assert est.payload_probability == pytest.approx(mu, abs=TOL, rel=0)
        assert got == pytest.approx(tuple(mu * st[0] for st in steps), abs=TOL, rel=0)
        for i in range(2):
            assert np.max(np.abs(est.axes[i].payload.x - xs[i][0])) < TOL
            assert np.max(np.abs(est.axes[i].bare.x - xs[i][1])) < TOL


def test_a_pickled_swing_estimator_estimates_identically():
    est = SwingEstimator(PARAMS, PARAMS, 0.03, None, 0.55)
    copy = pickle.loads(pickle.dumps(est))
    for s in _samples(300):
        got, want = copy.update(s), est.update(s)
        assert got == want or all(math.isnan(g) and math.isnan(w) for g, w in zip(got, want))
        assert copy.payload_probability == est.payload_probability
