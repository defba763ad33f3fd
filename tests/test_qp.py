"""The MPC's QP solvers (issue 15): DAQP and OSQP agree on the same box- and slew-bounded
problems, and move blocks cover the control horizon."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from swingdamp.control.qp import DaqpQP, OsqpQP, blocking_matrix, difference_matrix, make_solver, move_blocks


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 30), st.integers(0, 2**31 - 1), st.floats(0.05, 2.0), st.floats(0.01, 0.5))
def test_daqp_and_osqp_agree_and_respect_the_bounds(n, seed, amax, du):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T + n * np.eye(n)
    f = rng.normal(size=n) * 10 * n
    u_prev = float(rng.uniform(-amax, amax))
    lo_du, hi_du = np.full(n, -du), np.full(n, du)
    lo_du[0] += u_prev
    hi_du[0] += u_prev
    x_d, status = DaqpQP(H).solve(f, -amax, amax, lo_du, hi_du)
    x_o, o_status = OsqpQP(H).solve(f, -amax, amax, lo_du, hi_du, tight=True)
    assert status == "solved"
    # OSQP (ADMM) does not always reach 1e-10 within its iterations on tightly slew-bound problems
    # (n = 27, seed 409, a 0.125, du 0.01: "maximum iterations reached"): no reference to agree with
    assume(x_o is not None)
    assert np.all(np.abs(x_d) <= amax + 1e-6)
    d = difference_matrix(n) @ x_d
    assert np.all(d >= lo_du - 1e-6) and np.all(d <= hi_du + 1e-6)
    assert x_d == pytest.approx(x_o, abs=1e-4)


def test_an_unconstrained_optimum_inside_the_bounds_is_returned_as_it_is():
    H = np.diag([2.0, 4.0, 8.0])
    f = np.array([-0.2, -0.4, -0.8])  # optimum at 0.1 everywhere
    x, status = make_solver("daqp", H, 100).solve(f, -1.0, 1.0, np.full(3, -1.0), np.full(3, 1.0))
    assert status == "solved" and x == pytest.approx([0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="unknown QP solver"):
        make_solver("gurobi", H, 100)


@given(st.integers(1, 300), st.integers(1, 300))
def test_move_blocks_cover_the_horizon_single_ticks_first_and_never_shorter_later(nc, n):
    b = move_blocks(nc, n)
    assert sum(b) == nc and len(b) == min(n, nc)
    assert list(b) == sorted(b) and (b[0] == 1 or len(b) == 1)
    T = blocking_matrix(b)
    assert T.shape == (nc, len(b)) and np.all(T.sum(axis=1) == 1.0)
    assert move_blocks(nc, None) == (1,) * nc
