"""Delay margins of the damping designs: how much more loop delay than they were designed for
they tolerate before their closed loop stops settling, on their own models.

Each controller (an :class:`AxisLQR` or :class:`AxisMPC`, built as the flight builds it) flies a
1 m/s step on the model it was designed on (the planar pendulum for the LQR, the identified
delay model for the MPC) with ``extra`` ticks of pure delay added between its output and the
model's input. The margin is the largest extra delay whose step still settles: |v - 1| < 0.05
m/s and |theta - theta_ss| < 1 deg over the last 5 s of 40 s. Deterministic, no noise.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Callable

import numpy as np

from swingdamp.fit.model import LinearModel
from swingdamp.fit.physical import PendulumParams, discrete_matrices

SIM_S = 40.0
MAX_EXTRA = 20  # ticks


def _settles(step: Callable[[float, float, float], float], plant_step, extra: int, ts: float) -> bool:
    n = int(SIM_S / ts)
    pipe = deque([0.0] * extra)
    v = th = 0.0
    tail_v, tail_th = [], []
    for k in range(n):
        a = step(v, th, 1.0)
        if not math.isfinite(a):
            return False
        pipe.append(a)
        v, th = plant_step(pipe.popleft())
        if not (abs(v) < 50 and abs(th) < 2.0):
            return False
        if k * ts >= SIM_S - 5.0:
            tail_v.append(v)
            tail_th.append(th)
    th_ss = sum(tail_th) / len(tail_th)  # the drag-induced steady angle
    return max(abs(x - 1.0) for x in tail_v) < 0.05 and max(abs(x - th_ss) for x in tail_th) < math.radians(1.0)


def _margin(ctl, make_plant, ts: float) -> float:
    """Largest extra delay (s) that still settles; -ts when even the design delay does not. The
    controller flies every delay, reset before each (the extra delay is in the pipe, not in it)."""
    last_ok = -1
    for extra in range(MAX_EXTRA + 1):
        ctl.reset()
        if not _settles(ctl.step, make_plant(), extra, ts):
            break
        last_ok = extra
    return last_ok * ts


def lqr_delay_margin_s(lqr, params: PendulumParams, ts: float) -> float:
    """``lqr``: an AxisLQR of its own (it is reset and flown here); its model is the planar
    pendulum ``params``."""
    A, B, _ = discrete_matrices(params, ts)

    def make_plant():
        x = np.zeros(4)

        def step(a):
            nonlocal x
            x = A @ x + B[:, 0] * a
            return float(x[0]), float(x[1])
        return step
    return _margin(lqr, make_plant, ts)


def mpc_delay_margin_s(mpc, model: LinearModel) -> float:
    """``mpc``: an AxisMPC of its own (it is reset and flown here); its model is the delay model
    ``model``."""
    u_trim, y_trim = float(model.u_trim[0]), np.asarray(model.y_trim, dtype=float)

    def make_plant():
        x = np.zeros(model.A.shape[0])

        def step(a):
            nonlocal x
            x = model.A @ x + model.B[:, 0] * (a - u_trim)
            y = model.C @ x
            return float(y[0] + y_trim[0]), float(y[1] + y_trim[1])
        return step
    return _margin(mpc, make_plant, model.ts)
