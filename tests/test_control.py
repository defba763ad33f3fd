"""Controllers against independent computations: python-control's LQR, OSQP's QP solution,
offset-free disturbance rejection on the identified model."""

import dataclasses

import control
import numpy as np
import pytest

from swingdamp.control.lqr import augmented_model, lagged_model, lqr, lqr_gain
from swingdamp.control.mpc import AxisMPC, MPCSettings
from swingdamp.fit.physical import PendulumParams
from swingdamp.fit.pipeline import fit_logs
from tests.id_flights import id_flight

CORRECTED = PendulumParams(0.796, 0.3, 2.0, c_theta=0.001, c_air=0.12)


def test_lqr_gain_matches_python_control():
    A, B = augmented_model(CORRECTED)
    Q, R = np.diag([0.1, 10.0, 0.0, 100.0]), np.array([[13.0]])
    K_ref, S_ref, E_ref = control.lqr(A, B, Q, R)
    K, S, E = lqr(A, B, Q, R)
    assert np.allclose(K, K_ref, atol=1e-6, rtol=0) and np.allclose(S, S_ref, atol=1e-6, rtol=0)
    # DESIGN.md section 7: about [-0.09, 0.82, -1.90, -2.15] on this model
    assert K[0] == pytest.approx([-0.088, 0.885, -1.894, -2.162], abs=0.01)


def test_without_lag_the_gain_is_the_seeds_per_unit_of_force():
    p = CORRECTED
    K = lqr_gain(p)
    assert K.shape == (1, 5) and K[0, 4] == 0.0
    assert K[0, :4] * (p.input_gain * (p.vehicle_mass_kg + p.payload_mass_kg)) == pytest.approx(
        [-0.088, 0.885, -1.894, -2.162], abs=0.01)


@pytest.mark.parametrize("mp", [0.1, 0.2, 0.3])
@pytest.mark.parametrize("l", [0.5, 1.0, 1.5, 2.0])
def test_lqr_closed_loop_is_stable_over_the_payload_grid(mp, l):
    """On the model with the attitude loop's lag (tau 0.095 s, as the grey box identifies it):
    the lag-aware design is stable and damps the swing at least as well as the seed's at short
    cables, where the lag costs the most phase."""
    p = PendulumParams(0.796, mp, l, 0.005, 0.077, input_gain=0.985, lag_s=0.095)
    A, B = lagged_model(p)
    K = lqr_gain(p)
    eig = np.linalg.eigvals(A - B @ K)
    assert np.max(eig.real) < -1e-3
    seed_design = lqr_gain(dataclasses.replace(p, lag_s=0.0))
    eig_seed = np.linalg.eigvals(A - B @ seed_design)
    zeta = lambda e: min(-x.real / abs(x) for x in e if abs(x.imag) > 0.1)
    if l <= 0.5:
        assert zeta(eig) >= zeta(eig_seed) + 0.1, (zeta(eig), zeta(eig_seed))


def test_the_seeds_sign_error_would_destabilise_the_plant():
    """Eq. 5.16 prints +(m_p+m_Q) g/(m_Q l): a gain designed on it, applied to the true model."""
    p = CORRECTED
    A, B = augmented_model(p)
    A_seed = A.copy()
    A_seed[3, 2] = -A[3, 2]
    K_seed, _, _ = lqr(A_seed, B, np.diag([0.1, 10.0, 0.0, 100.0]), np.array([[13.0]]))
    assert np.max(np.linalg.eigvals(A - B @ K_seed).real) > 0


@pytest.fixture(scope="module")
def dmdc_model():
    model, _ = fit_logs([id_flight(0.3, 2.0)], "dmdc", q=20, p=31)
    return model


def _state(mpc, model):
    """An estimator state after a short closed loop on the model, mid-step."""
    x = np.zeros(model.n_states)
    for k in range(40):
        y = model.C @ x
        a = mpc.step(y[0] + model.y_trim[0], y[1] + model.y_trim[1], 1.0)
        x = model.A @ x + model.B[:, 0] * (a - model.u_trim[0])
    return mpc.kalman.x.copy()


def test_unconstrained_first_move_equals_the_osqp_solution(dmdc_model):
    mpc = AxisMPC(dmdc_model, MPCSettings(a_max_mps2=50.0, slew_mps3=1e4))  # bounds far away
    X = _state(mpc, dmdc_model)
    r, u_prev = 1.0 - dmdc_model.y_trim[0], mpc.u_prev
    u_t = mpc.m_r * r + mpc.m_d * X[-2]
    gain_move = mpc.gain_r * r + mpc.gain_x @ X + mpc.gain_t * u_t + mpc.gain_p * u_prev
    U, status = mpc.solve_qp(mpc.linear_term(X, r, u_t, u_prev), u_prev, tight=True)
    assert status == "solved"
    assert U[0] == pytest.approx(gain_move, abs=1e-6)


def test_active_bound_is_respected_and_differs_from_clipping(dmdc_model):
    amax = 0.3
    mpc = AxisMPC(dmdc_model, MPCSettings(a_max_mps2=amax, slew_mps3=1e4))
    x = np.zeros(dmdc_model.n_states)
    mpc.reset()
    y = dmdc_model.C @ x
    mpc.step(y[0] + dmdc_model.y_trim[0], y[1] + dmdc_model.y_trim[1], 0.0)
    X = mpc.kalman.x.copy()
    r, u_prev = 2.0 - dmdc_model.y_trim[0], mpc.u_prev  # a big step: the bound is active
    u_t = mpc.m_r * r + mpc.m_d * X[-2]
    unconstrained = mpc.gain_r * r + mpc.gain_x @ X + mpc.gain_t * u_t + mpc.gain_p * u_prev
    U, status = mpc.solve_qp(mpc.linear_term(X, r, u_t, u_prev), u_prev, tight=True)
    a_seq = U + mpc.u_trim
    assert status == "solved" and np.all(np.abs(a_seq) <= amax + 1e-6)
    assert abs(unconstrained + mpc.u_trim) > amax  # the bound binds ...
    clipped = np.clip(unconstrained + mpc.u_trim, -amax, amax)
    assert abs(a_seq[0] - clipped) > 1e-3  # ... and the QP's move is not the clipped one


def test_mpc_is_offset_free_against_an_input_disturbance(dmdc_model):
    m = dmdc_model
    mpc = AxisMPC(m)
    x = np.zeros(m.n_states)
    v = []
    for k in range(1500):
        y = m.C @ x
        a = mpc.step(y[0] + m.y_trim[0], y[1] + m.y_trim[1], 1.0)
        x = m.A @ x + m.B[:, 0] * (a - m.u_trim[0] + (0.3 if k > 500 else 0.0))
        v.append(y[0] + m.y_trim[0])
    assert abs(np.mean(v[-100:]) - 1.0) < 2e-3
    assert mpc.state()["d_hat"] != 0.0
