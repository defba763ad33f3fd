"""The minimum-time controller (issue 26, item 3): the time-optimal swing-free transfer of
:mod:`swingdamp.control.physical_limit` flown as a feed-forward, the LQR closing the loop around it.

For every velocity change the plan can ask of an axis (its steps' components along North and
East, and back to zero from each), :class:`TransferProfiles` solves, once when the controller is
built, the minimum-time transfer on the LQR's own discrete model (x = [v, theta, theta_dot,
a_f], :func:`swingdamp.fit.physical.discrete_matrices`) under the plan's acceleration and slew
bounds (with a share of the acceleration kept back for the feedback) and an optional peak-swing
bound, landing within a tight velocity band (so that the reference ends at the step's own
velocity). Per unit of velocity change it keeps the setpoint profile u_j and the predicted state
x_j, j = 0..N.

:class:`AxisMinTime` is an :class:`swingdamp.control.lqr.AxisLQR` (the same gain K on [z, v,
theta, theta_dot, a_f], the same Smith predictor over ``delay_steps``, the same filters and
hand-back) whose set-point is a trajectory: when the velocity reference changes by dv at tick s,
the setpoint at tick k is

    a_k = u_ref + K (x_ref - x_hat),   x_ref = [0, x_eq(v_base) + dv x_{k-s}],
                                       u_ref = u_eq(v_base) + dv u_{k-s}

with x_hat the predicted state ``delay_steps`` ahead (the reference is the profile delayed by the
same ticks, so prediction and reference refer to the same instant; the prediction starts from the
measurement with its filtered swing rate's error against the reference's through the same filter,
so that on a model without error x_hat is x_ref and the feedback adds nothing), x_eq, u_eq the model's
equilibrium at a velocity (the drag-induced swing and the input that holds it), and the integral
z of the velocity's error against the reference trajectory (not against the step: no wind-up
during the transfer). Changes that overlap add (the model is linear). A change larger than every
precomputed one is flown as the LQR flies a step (the reference jumps). Per tick: a few dozen
float operations, no solve. Units: m/s, rad, m/s^2, along the axis (North or East, NED).
"""

from __future__ import annotations


import numpy as np

from swingdamp.control.lqr import DEFAULT_Q, DEFAULT_R, AxisLQR
from swingdamp.control.physical_limit import equilibrium, minimum_transfer
from swingdamp.fit.physical import PendulumParams

REFERENCE_V_BAND = 0.002  # the reference lands within 0.2 % of the step (the figures' band is 2 %)
# MinTime's LQR weights the state (all but the integral) at STATE_WEIGHT_SCALE x the plan's (|K|
# about 0.6 x): with the reference doing the transfer, the feedback mostly answers the sensor
# noise, and at the full gain its setpoint's noise walked the velocity out of the 2 % band for
# seconds. Measured noise on, MinTime alone, seeds 0-3 (transfer / T*): 0.1 kg on 2 m 1.03, 1.04,
# 2.06, 7.12 at x 1, 1.03-1.08 at x 0.3 (1.04 at seed 0 after all the others, 1.19 before);
# seeds 0-1 at x 1 / x 0.3: 0.1 kg on 0.5 m 1.08-1.10 / 1.08-1.10, 0.3 kg on 0.5 m 1.11 / 1.11,
# 0.2 kg on 1 m 1.07-1.09 / 1.07-1.09, 0.3 kg on 2 m 1.08-1.09 / 1.09.
STATE_WEIGHT_SCALE = 0.3
# A double pendulum's own fit (swingdamp.fit.double_pendulum) replays the flight closely (S4's first
# step, the flown setpoints through the fit: swing error 0.45 deg RMS, against 1.9 deg for the single
# grey box), and the LQR around its transfers, designed on the highest mode's pendulum, then mostly
# answers the fit's residual (the velocity runs 3-8 % ahead of the reference) and the sensor noise:
# its weights on the state other than the integral are scaled by DOUBLE_PENDULUM_STATE_WEIGHT_SCALE
# (|K| about 0.4 x, the integral's weight kept), and the transfers keep the swing within
# DOUBLE_PENDULUM_SWING_DEG (the plan's MIN_TIME_SWING_DEG is 8). Measured on S4, noise on, seeds
# 1-3, MinTime alone (transfer / T* at its own swing): the plan's weights, 8 deg: 2.24-2.91; every
# weight / 4 (R x 4), 8 deg: 1.03-1.36; / 10, 8 deg: 1.03-1.56 (velocity late); / 2, 5 deg:
# 1.04-1.33; / 4, 5 deg: 1.04-1.22; / 10, 5 deg: 1.04-1.06; the state's / 10, the integral's kept,
# 5 deg: 1.06 on each seed after the LQR (1.04 at the benchmark's seed 4 after all the others,
# overshoot 2.6 %); / 10 with 4 deg: 1.37-1.39. On the fit the loop stays stable (slowest
# closed-loop pole 1.8 s with the plan's weights, 3.7 s with every weight / 10).
DOUBLE_PENDULUM_STATE_WEIGHT_SCALE = 0.1
DOUBLE_PENDULUM_SWING_DEG = 5.0


class TransferProfiles:
    """Time-optimal transfers per unit velocity change on the model (A, B, C, ts), one per
    magnitude in ``dvs`` (m/s); ``a_max`` (m/s^2), ``slew_mps3`` the bounds the profiles keep,
    ``theta_max_rad`` their peak-swing bound (None: none). Raises ValueError where a transfer
    does not exist (see :func:`swingdamp.control.physical_limit.minimum_transfer`).

    ``profiles`` is [(|dv|, rows)] by increasing |dv|, rows[j] = (u_j, v_j, theta_j,
    theta_dot_j, a_f_j) per m/s of change, j = 0..N; ``t_star_s`` the transfer time of each."""

    def __init__(self, A, B, C, ts: float, dvs, a_max: float, slew_mps3: float, theta_max_rad: float | None = None,
                 v_band: float = REFERENCE_V_BAND):
        A, B, C = np.asarray(A, dtype=float), np.asarray(B, dtype=float), np.asarray(C, dtype=float)
        self.ts = float(ts)
        x1, u1 = equilibrium(A, B[:, 0], C[0], 1.0)
        self.x_eq = tuple(float(x) for x in x1)  # equilibrium state per m/s (linear)
        self.u_eq = float(u1)
        self.profiles: list[tuple[float, tuple]] = []
        self.t_star_s: list[float] = []
        for d in sorted({round(abs(float(d)), 9) for d in dvs if abs(float(d)) > 1e-9}):
            r = minimum_transfer((A, B, C, ts), d, a_max, slew_mps3, theta_max_rad, v_band=v_band)
            N = r.n_steps
            u = np.append(r.a, r.a_hold) / d  # u_N onwards: the held input
            rows = tuple((float(u[j]), *(float(x) for x in r.x[j] / d)) for j in range(N + 1))
            self.profiles.append((d, rows))
            self.t_star_s.append(r.t_star_s)

    def for_change(self, dv: float):
        """(rows, scale) for a change of dv (m/s): the profile of the least magnitude >= |dv|,
        scaled by dv per m/s (within its bounds, the model being linear); None above them all."""
        for d, rows in self.profiles:
            if abs(dv) <= d + 1e-9:
                return rows
        return None


class ResponseProfiles:
    """The LQR's own step response as a reference (the LQR of the plan, issue 26): per m/s of
    velocity change, the law a = u_eq v_sp + K (x_eq v_sp - x) (the hold feed-forward, the
    integral held) flown from rest on the discrete model (A, B) (x = [v, theta, theta_dot, a_f],
    each setpoint acting at once: :class:`AxisMinTime` adds the loop's delay), until it is at
    the new equilibrium within ``tol`` or ``horizon_s``; ``K`` the LQR's gain on [z, v, theta,
    theta_dot, a_f]. The same interface as :class:`TransferProfiles` (``profiles`` one unit
    response, any change flown scaled: the model is linear); ``t_star_s`` holds its length."""

    def __init__(self, A, B, C, ts: float, K, horizon_s: float = 30.0, tol: float = 1e-6):
        A, B, C = np.asarray(A, dtype=float), np.asarray(B, dtype=float), np.asarray(C, dtype=float)
        self.ts = float(ts)
        x1, u1 = equilibrium(A, B[:, 0], C[0], 1.0)
        self.x_eq = tuple(float(x) for x in x1)
        self.u_eq = float(u1)
        k = np.asarray(K, dtype=float).ravel()[1:]
        x = np.zeros(A.shape[0])
        rows = []
        for _ in range(int(round(horizon_s / ts))):
            u = u1 + float(k @ (x1 - x))
            rows.append((u, *(float(v) for v in x)))
            if np.abs(x - x1).max() < tol and abs(u - u1) < tol:
                break
            x = A @ x + B[:, 0] * u
        self.profiles = [(1.0, tuple(rows))]
        self.t_star_s = [(len(rows) - 1) * self.ts]

    def for_change(self, dv: float):
        """The unit response's rows for any change (scaled by dv by the caller)."""
        return self.profiles[0][1]


class AxisMinTime(AxisLQR):
    """One axis of the minimum-time controller (see the module docstring); ``profiles`` a
    :class:`TransferProfiles` built on this axis's model (the LQR's ``discrete_matrices``)."""

    def __init__(self, params: PendulumParams, ts: float, profiles: TransferProfiles, Q=DEFAULT_Q, R=DEFAULT_R,
                 theta_trim: float = 0.0, delay_steps: int = 0, **kw):
        super().__init__(params, ts, Q, R, theta_trim=theta_trim, delay_steps=delay_steps, **kw)
        self.profiles = profiles
        self._xeq = profiles.x_eq
        self._ueq = profiles.u_eq

    def reset(self) -> None:
        super().reset()
        self.tick = 0
        self.v_sp_prev: float | None = None
        self.v_base = 0.0  # the velocity reference the finished transfers left (m/s)
        self.active: list[list] = []  # [start tick, dv, rows] of the transfers under way
        self.stepped = 0.0  # a change above every profile: flown as a step
        self.ref = self._ref_meas = (0.0, 0.0, 0.0, 0.0, 0.0)
        self._th_ref_prev: float | None = None
        self._thd_ref_f = 0.0  # the reference swing rate through the measured one's filter (rad/s)

    def _reference(self, index_shift: int) -> tuple[float, float, float, float, float]:
        """(u, v, theta, theta_dot, a_f) of the reference ``index_shift`` ticks before the
        current tick's profile index (0: the instant the setpoint sent now acts at)."""
        vb = self.v_base + self.stepped
        xe, u = self._xeq, vb * self._ueq
        v, th, thd, af = vb * xe[0], vb * xe[1], vb * xe[2], vb * xe[3]
        for start, dv, rows in self.active:
            j = self.tick - start - index_shift
            if j < 0:
                continue
            r = rows[j] if j < len(rows) else rows[-1]
            u += dv * r[0]
            v += dv * r[1]
            th += dv * r[2]
            thd += dv * r[3]
            af += dv * r[4]
        return u, v, th, thd, af

    def _advance(self, v_sp: float) -> None:
        """A new reference velocity starts a transfer; finished ones fold into the base."""
        if self.v_sp_prev is None:
            self.v_base = v_sp
        elif v_sp != self.v_sp_prev:
            dv = v_sp - self.v_sp_prev
            rows = self.profiles.for_change(dv)
            if rows is None:
                self.stepped += dv
            else:
                self.active.append([self.tick, dv, rows])
        self.v_sp_prev = v_sp
        d = self.delay_steps
        keep = []
        for tr in self.active:  # finished once its last row is behind the measurement (index - d)
            if self.tick - tr[0] - d >= len(tr[2]):
                self.v_base += tr[1]
            else:
                keep.append(tr)
        self.active = keep

    def _update(self, v: float, theta: float, v_sp: float) -> None:
        self._advance(v_sp)
        # the reference at the measurement's instant: the integral runs on the velocity's error
        # against it, and its swing rate goes through the same filtered backward difference as
        # the measured one (the filter's lag then cancels in the error instead of acting on it)
        r = self._reference(self.delay_steps)
        if self._th_ref_prev is not None:
            self._thd_ref_f += self.alpha * ((r[2] - self._th_ref_prev) / self.ts - self._thd_ref_f)
        self._th_ref_prev = r[2]
        self._ref_meas = r
        super()._update(v, theta, r[1])

    def step(self, v: float, theta: float, v_sp: float) -> float:
        theta = theta - self.theta_trim
        self._update(v, theta, v_sp)
        r = self._ref_meas
        v, theta, theta_dot, a_f = self._predicted(v, theta, r[3] + (self.theta_dot - self._thd_ref_f), self.a_f)
        u_r, v_r, th_r, thd_r, af_r = self.ref = self._reference(0)
        k = self._k
        self.a = (u_r + k[0] * (0.0 - self.z) + k[1] * (v_r - v) + k[2] * (th_r - theta) + k[3] * (thd_r - theta_dot)
                  + k[4] * (af_r - a_f))
        self._act(self.a)
        self.tick += 1
        return self.a

    def observe(self, v: float, theta: float, v_sp: float) -> None:
        super().observe(v, theta, v_sp)
        self.tick += 1

    def state(self) -> dict:
        return {**super().state(), "a_ref": self.ref[0], "v_ref": self.ref[1], "theta_ref": self.ref[2]}


def plan_changes(steps, axis: str) -> list[float]:
    """The velocity changes (m/s) the plan's damping ``steps`` ask of ``axis`` ("N" or "E"):
    each step's change from the one before (from hover), and from each step back to zero (a
    pause holds a zero reference)."""
    vs = [0.0] + [s.v_n_mps if axis == "N" else s.v_e_mps for s in steps]
    return [b - a for a, b in zip(vs, vs[1:])] + [-v for v in vs[1:]]
