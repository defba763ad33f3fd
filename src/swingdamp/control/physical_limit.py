"""The physical limit of a swing-free velocity change (issue 26): the minimum transfer time T*.

For a linear discrete model on the Ts grid (the grey box as the companion has it, with its
attitude-loop lag: x = [v, theta, theta_dot, a_f], input the acceleration setpoint a), a
velocity change dv along the model's axis, the plan's acceleration bound |a| <= a_max and slew
bound |a_k - a_{k-1}| <= slew_max Ts, and optionally a peak-swing bound |theta_k| <= theta_max,
T* = N* Ts is the least number of steps N for which a setpoint profile a_0..a_{N-1} exists such
that, from rest at v0 (the model's equilibrium at v0, with its input),

* at step N the model is at rest at some v_N within 2 % of |dv| of v1 = v0 + dv: every state is
  the equilibrium of v_N (swing and swing rate zero, the lagged acceleration at its steady
  value), and from N on the setpoint is held at that equilibrium's input (zero for a drag-free
  model, the value that holds v_N against the model's linear drag otherwise), so in the model v
  stays in the 2 % band and theta in the 1-degree band (at zero) for ever;
* |a| <= a_max and the slew bound hold on the profile, on the step from the start's input and
  on the step onto the held input;
* the peak-swing bound, if given, holds at every step 1..N.

Each N is one linear feasibility problem (scipy.optimize.linprog, HiGHS); feasibility is monotone
in N (a feasible profile delayed by one step at the start input stays feasible), so N* is found
by doubling then bisection. All quantities are deviations from the model's trim, in the model's
axis frame (North or East, NED, as the model was identified): v in m/s along the axis, theta in
rad in the model's own sign convention (every swing bound is symmetric), a in m/s^2 along the
axis, times in s from the start of the transfer. Synchronous, no I/O, deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from swingdamp.settling import VELOCITY_BAND as V_BAND  # the step figures' 2 % band

STEP_LIMIT_MAX_S = 8.0  # the longest T* a step's figures look for (s)


@dataclass(frozen=True)
class TransferLimit:
    """The minimum-time transfer: ``t_star_s`` = ``n_steps`` x ``ts`` (s); ``a`` the setpoint
    profile a_0..a_{N-1} (m/s^2, deviations from trim, along the model's axis), held at
    ``a_hold`` from N on; ``t`` the sample times 0..(N + tail) Ts (s, from the start of the
    transfer); ``x`` the predicted state at those times (rows; columns the model's state,
    deviations); ``v`` and ``theta`` the predicted velocity (m/s) and swing (rad) at those
    times; ``peak_theta_rad`` the predicted peak |theta| (rad)."""

    t_star_s: float
    n_steps: int
    ts: float
    a: np.ndarray
    a_hold: float
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    peak_theta_rad: float

    @property
    def a_full(self) -> np.ndarray:
        """The setpoints over ``t[:-1]``: the profile, then the held input over the tail."""
        return np.concatenate([self.a, np.full(len(self.t) - 1 - self.n_steps, self.a_hold)])


def _matrices(model):
    """(A, B, C, ts) from a LinearModel or a tuple (A, B, C, ts); B a single input column."""
    if isinstance(model, tuple):
        A, B, C, ts = model
    else:
        A, B, C, ts = model.A, model.B, model.C, model.ts
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    C = np.atleast_2d(np.asarray(C, dtype=float))
    if B.shape[1] != 1:
        raise ValueError(f"the limit needs a single-input model, got {B.shape[1]} inputs")
    if C.shape[0] < 2:
        raise ValueError("the model's outputs must be (v, theta)")
    return A, B[:, 0], C, float(ts)


def model_modes(model) -> list[tuple[float, float]]:
    """The swing modes a grey box carries beyond its own pendulum's, as (frequency Hz, damping
    ratio): a double pendulum's (:mod:`swingdamp.fit.pipeline`, ``params["swing_modes_hz"]``,
    the first being the model's own) from the second on; the highest mode's damping ratio from
    the pendulum the pipeline fits to it (``params["lqr_design"]``), 0 for the others (a mode
    taken undamped asks the transfer to leave it still regardless). [] for a single mode."""
    params = getattr(model, "params", None) or {}
    freqs = [float(f) for f in params.get("swing_modes_hz") or []][1:]
    if not freqs:
        return []
    zetas = [0.0] * len(freqs)
    top = params.get("lqr_design")
    if top:
        from swingdamp.fit.physical import PendulumParams, continuous_matrices

        Ac, _ = continuous_matrices(PendulumParams(**top))
        w2, c = -Ac[2, 1], -Ac[2, 2]  # theta'' = -w^2 theta - 2 zeta w theta' + ...
        zetas[-1] = float(c / (2 * math.sqrt(w2))) if w2 > 0 else 0.0
    return list(zip(freqs, zetas))


def with_modes(model, modes, lag_index: int = 3):
    """(A, B, C, ts): the discrete model (a LinearModel or a tuple, as :func:`minimum_transfer`
    takes it) with one oscillator per (frequency Hz, damping ratio) in ``modes`` appended to its
    state, q'' + 2 zeta w q' + w^2 q = a_f, driven by the model's lagged acceleration (state
    ``lag_index``, the grey box's a_f: a_f' = (a - a_f) / tau, tau from its discrete pole; the
    setpoint itself when the model has no lag), held over each step as the model holds it. The
    outputs are the model's. A mode of a double pendulum is driven by the force on the vehicle,
    so by a_f up to a factor: the terminal condition of a transfer (every state at rest) leaves
    each such mode still whatever its share of the measured swing, which the model need not know.
    q in m/s^2 / w^2 (s^2 m/s^2), q' its rate."""
    from scipy.linalg import expm

    A, b, C, ts = _matrices(model)
    n = A.shape[0]
    modes = list(modes)
    if not modes:
        return A, b.reshape(-1, 1), C, ts
    alpha = float(A[lag_index, lag_index])
    lagged = alpha > 1e-12
    tau = -ts / math.log(alpha) if lagged else 0.0
    m = 2 * len(modes)
    Aa = np.zeros((n + m, n + m))
    Aa[:n, :n] = A
    Ba = np.zeros(n + m)
    Ba[:n] = b
    for i, (f_hz, zeta) in enumerate(modes):
        if not (math.isfinite(f_hz) and f_hz > 0 and math.isfinite(zeta) and zeta >= 0):
            raise ValueError(f"a swing mode needs a positive frequency and a damping ratio >= 0, got ({f_hz!r}, {zeta!r})")
        w = 2 * math.pi * f_hz
        # continuous [q, q', a_f, a] (a held): exact over one step, a_f's own row the model's
        M = np.zeros((4, 4))
        M[0, 1] = 1.0
        M[1, 0], M[1, 1] = -w * w, -2 * zeta * w
        if lagged:
            M[1, 2] = 1.0
            M[2, 2], M[2, 3] = -1.0 / tau, 1.0 / tau
        else:
            M[1, 3] = 1.0
        E = expm(M * ts)
        r = n + 2 * i
        Aa[r:r + 2, r:r + 2] = E[:2, :2]
        Aa[r:r + 2, lag_index] = E[:2, 2] if lagged else 0.0
        Ba[r:r + 2] = E[:2, 3]
    Ca = np.zeros((C.shape[0], n + m))
    Ca[:, :n] = C
    return Aa, Ba.reshape(-1, 1), Ca, ts


def transfer_model(model, ts: float | None = None):
    """(A, B, C, ts): the model a grey box's transfers are planned on, on ``ts`` (s; the model's
    own by default): its double pendulum when the identification fitted one
    (``params["double_pendulum"]``, :mod:`swingdamp.fit.double_pendulum`: both modes, and the
    lag, from the flight), else its own pendulum with every further swing mode appended
    (:func:`with_modes`). The first four states are [v, theta, theta_dot, a_f] either way."""
    from swingdamp.fit.physical import discrete_matrices, params_from_model

    ts = float(model.ts if ts is None else ts)
    double = (getattr(model, "params", None) or {}).get("double_pendulum")
    if double:
        from swingdamp.fit.double_pendulum import matrices_of

        return matrices_of(double, ts)
    return with_modes((*discrete_matrices(params_from_model(model), ts), ts), model_modes(model))


def equilibrium(A: np.ndarray, b: np.ndarray, c_v: np.ndarray, v: float) -> tuple[np.ndarray, float]:
    """(x, u) with x = A x + b u and c_v x = v: the model at rest at velocity v (m/s)."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A - np.eye(n)
    M[:n, n] = b
    M[n, :n] = c_v
    rhs = np.zeros(n + 1)
    rhs[n] = v
    sol, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    if np.linalg.norm(M @ sol - rhs) > 1e-9 * max(1.0, abs(v)):
        raise ValueError("the model has no equilibrium at a constant velocity (not a velocity model?)")
    return sol[:n], float(sol[n])


class _Problem:
    """One transfer's data; :meth:`solve` is the feasibility LP for N steps."""

    def __init__(self, A, b, C, ts, dv, v0, a_max, slew, theta_max, tail_steps, v_index, theta_index,
                 one_signed=False, v_band=V_BAND):
        self.A, self.b, self.C, self.ts = A, b, C, ts
        self.c_v, self.c_th = C[v_index], C[theta_index]
        self.dv, self.v0, self.v1 = dv, v0, v0 + dv
        self.a_max, self.du = a_max, slew * ts
        self.theta_max, self.tail = theta_max, tail_steps
        self.v_band = v_band
        self.x0, self.u0 = equilibrium(A, b, self.c_v, v0)
        self.x1, self.u1 = equilibrium(A, b, self.c_v, self.v1)
        if abs(self.u0) > a_max or abs(self.u1) > a_max:
            raise ValueError(f"holding v0 = {v0:g} or v1 = {self.v1:g} m/s needs |a| = "
                             f"{max(abs(self.u0), abs(self.u1)):.3g} m/s^2, above the bound {a_max:g}")
        self.n = A.shape[0]
        self.w, self.wu = (self.x1 - self.x0) / dv, (self.u1 - self.u0) / dv  # equilibrium per m/s
        self.bounds = (-a_max, a_max)
        if one_signed:  # the setpoint never opposes the change (beyond the start's own input)
            self.bounds = (min(0.0, self.u0), a_max) if dv > 0 else (-a_max, max(0.0, self.u0))

    def _predict(self, N: int):
        """x_k = P[k] + G[k] @ u for k = 0..N (u the N inputs)."""
        A, b, n = self.A, self.b, self.n
        G = np.zeros((N + 1, n, N))
        P = np.zeros((N + 1, n))
        P[0] = self.x0
        for k in range(N):
            G[k + 1] = A @ G[k]
            G[k + 1][:, k] += b
            P[k + 1] = A @ P[k]
        return G, P

    def solve(self, N: int, centre: bool = False):
        """(profile (N,), held input) of a feasible transfer in N steps (m/s^2), or None;
        ``centre``: of the feasible ones, the one that ends closest to v1 (least |v_N - v1|)."""
        n = self.n
        G, P = self._predict(N)
        A_ub, b_ub, A_eq, b_eq = [], [], [], []

        def band(row_g, row_p, lo, hi):  # lo <= row_g @ u + row_p <= hi
            A_ub.append(row_g)
            b_ub.append(hi - row_p)
            A_ub.append(-row_g)
            b_ub.append(row_p - lo)

        # at N the state is the equilibrium of some v_N in the band: x_N - x1 = s w, w the
        # equilibrium state per unit velocity (the model is linear), s = v_N - v1 in +-2 % of |dv|;
        # from N on the input is that equilibrium's, u1 + s wu: at rest, held for ever
        vb = self.v_band * abs(self.dv)
        s_g, s_p = self.c_v @ G[N], self.c_v @ P[N] - self.v1  # s = s_g u + s_p
        E_g = G[N] - np.outer(self.w, s_g)
        E_p = P[N] - self.x1 - self.w * s_p
        for i in range(n):
            if np.abs(E_g[i]).max() > 1e-12 or abs(E_p[i]) > 1e-12:  # the v row vanishes by construction
                A_eq.append(E_g[i])
                b_eq.append(-E_p[i])
        band(s_g, s_p, -vb, vb)
        # slew: from the start input, between steps, and onto the held input
        for k in range(N + 1):
            row = np.zeros(N)
            const = 0.0
            if k < N:
                row[k] += 1.0
            else:
                row += self.wu * s_g
                const += self.u1 + self.wu * s_p
            if k == 0:
                const -= self.u0
            else:
                row[k - 1] -= 1.0
            band(row, const, -self.du, self.du)
        held = (self.wu * s_g, self.u1 + self.wu * s_p)
        band(held[0], held[1], -self.a_max, self.a_max)
        # peak-swing bound on 1..N (the state is at rest from N on)
        if self.theta_max is not None:
            th_g = np.einsum("j,kjn->kn", self.c_th, G)
            th_p = P @ self.c_th
            for k in range(1, N + 1):
                band(th_g[k], th_p[k], -self.theta_max, self.theta_max)
        A_ub, A_eq = np.array(A_ub), np.array(A_eq) if A_eq else None
        cost, bounds = np.zeros(N), [self.bounds] * N
        if centre:  # one more variable r >= |s|, minimised
            A_ub = np.vstack([np.column_stack([A_ub, np.zeros(len(A_ub))]),
                              np.append(s_g, -1.0), np.append(-s_g, -1.0)])
            b_ub = b_ub + [-s_p, s_p]
            A_eq = None if A_eq is None else np.column_stack([A_eq, np.zeros(len(A_eq))])
            cost, bounds = np.append(cost, 1.0), bounds + [(0.0, None)]
        res = linprog(cost, A_ub=A_ub, b_ub=np.array(b_ub), A_eq=A_eq, b_eq=np.array(b_eq) if b_eq else None,
                      bounds=bounds, method="highs")
        if res.status != 0:
            return None
        u = np.asarray(res.x[:N], dtype=float)
        return u, float(held[0] @ u + held[1])

    def trajectory(self, u: np.ndarray, u_hold: float):
        N = len(u)
        uu = np.concatenate([u, np.full(self.tail, u_hold)])
        x = np.empty((N + self.tail + 1, self.n))
        x[0] = self.x0
        for k, uk in enumerate(uu):
            x[k + 1] = self.A @ x[k] + self.b * uk
        return x


def minimum_transfer(model, dv: float, a_max: float, slew_max: float, theta_max: float | None = None, *,
                     v0: float = 0.0, max_time_s: float = 30.0, tail_s: float = 3.0, v_index: int = 0,
                     theta_index: int = 1, one_signed: bool = False, v_band: float = V_BAND,
                     at_least_s: float = 0.0) -> TransferLimit:
    """The minimum-time swing-free velocity change (see the module docstring).

    ``model``: a :class:`swingdamp.fit.model.LinearModel` (or a tuple (A, B, C, ts)) whose
    single input is the acceleration setpoint (m/s^2) and whose outputs ``C[v_index]``,
    ``C[theta_index]`` are the velocity (m/s) and swing angle (rad) along its axis; ``dv`` the
    velocity change (m/s, nonzero), ``v0`` the start velocity (m/s, deviation from trim);
    ``a_max`` (m/s^2) and ``slew_max`` (m/s^3) the plan's bounds on the setpoint; ``theta_max``
    (rad) the peak-swing bound, None for none; ``max_time_s`` the longest transfer looked for
    (s); ``tail_s`` how long after T the returned prediction runs (s); ``one_signed``: the setpoint
    may not oppose the change (a >= 0 for dv > 0: the class of input shapers and of the two-pulse
    closed form; by default the profile may brake, which is what the controllers do, and with a
    loose acceleration bound it can then be much shorter than half a swing period); ``v_band`` the
    velocity band at T (fraction of |dv|; the step figures' 2 % by default, a tighter one for a
    reference to be flown: :mod:`swingdamp.control.min_time`); ``at_least_s`` a time known not to
    exceed T* (s; e.g. T* of the same change without the swing bound): the search starts there.

    Raises ValueError for bounds that are not positive, a velocity that cannot be held within
    ``a_max``, or no transfer within ``max_time_s``."""
    A, b, C, ts = _matrices(model)
    for name, val in (("a_max", a_max), ("slew_max", slew_max), ("max_time_s", max_time_s), ("ts", ts)):
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive number, got {val!r}")
    if theta_max is not None and not (math.isfinite(theta_max) and theta_max > 0):
        raise ValueError(f"theta_max must be positive (rad) or None, got {theta_max!r}")
    if not (math.isfinite(v_band) and 0 <= v_band < 1):
        raise ValueError(f"v_band must be a fraction in [0, 1), got {v_band!r}")
    if not math.isfinite(dv) or dv == 0:
        raise ValueError(f"dv must be a nonzero velocity change (m/s), got {dv!r}")
    tail = max(1, int(round(tail_s / ts)))
    prob = _Problem(A, b, C, ts, float(dv), float(v0), float(a_max), float(slew_max), theta_max, tail,
                    v_index, theta_index, one_signed, float(v_band))
    n_max = int(math.ceil(max_time_s / ts))
    # a lower bound to start from: the velocity change at full acceleration
    hi = max(1, min(n_max, int(math.floor(abs(dv) * (1 - v_band) / a_max / ts)) - 1))
    known_bad = 0  # N = 0 cannot change the velocity
    floor = min(n_max, int(math.floor(at_least_s / ts + 1e-9)))
    if floor > hi:
        known_bad, hi = floor - 1, floor
    while (u := prob.solve(hi)) is None:
        if hi >= n_max:
            what = "" if theta_max is None else f", |theta| <= {math.degrees(theta_max):.3g} deg"
            raise ValueError(f"no swing-free transfer of dv = {dv:g} m/s within {max_time_s:g} s under "
                             f"|a| <= {a_max:g} m/s^2, slew <= {slew_max:g} m/s^3{what}")
        known_bad, hi = hi, min(n_max, max(hi + 1, (3 * hi) // 2))
    best = (hi, u)
    while hi - known_bad > 1:  # infeasible at known_bad, feasible at hi (monotone in N)
        mid = (known_bad + hi) // 2
        u = prob.solve(mid)
        if u is None:
            known_bad = mid
        else:
            hi, best = mid, (mid, u)
    N = best[0]
    u, u_hold = prob.solve(N, centre=True) or best[1]
    x = prob.trajectory(u, u_hold)
    v = x @ prob.c_v
    th = x @ prob.c_th
    return TransferLimit(t_star_s=N * ts, n_steps=N, ts=ts, a=u, a_hold=u_hold, t=np.arange(len(x)) * ts, x=x,
                         v=v, theta=th, peak_theta_rad=float(np.max(np.abs(th))))


def limit_curve(model, dv: float, a_max: float, slew_max: float, theta_bounds_rad, **kw) -> list[tuple[float, float]]:
    """(peak-swing bound in rad, T* in s) for each bound in ``theta_bounds_rad`` (None: no bound);
    bounds with no transfer within ``max_time_s`` are left out. The T* curve of issue 26's figure."""
    out = []
    for th in theta_bounds_rad:
        try:
            out.append((math.inf if th is None else float(th),
                        minimum_transfer(model, dv, a_max, slew_max, th, **kw).t_star_s))
        except ValueError:
            continue
    return out


@dataclass(frozen=True)
class StepLimit:
    """What a step's transfer time is held against: the model ``(A, B, C, ts)`` (the grey box
    of the steps' axis, as :func:`minimum_transfer` takes it) and the plan's bounds, ``a_max_mps2``
    (m/s^2) and ``slew_mps3`` (m/s^3). Picklable (it travels with a design from the worker)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    ts: float
    a_max_mps2: float
    slew_mps3: float
    _free: dict = field(default_factory=dict, compare=False, repr=False)  # (v0, v1) -> T* with no swing bound

    @classmethod
    def of(cls, model, a_max_mps2: float, slew_mps3: float) -> "StepLimit":
        A, b, C, ts = _matrices(model)
        return cls(A, b.reshape(-1, 1), C, ts, float(a_max_mps2), float(slew_mps3))

    def as_dict(self) -> dict:
        """Plain data (a log's sidecar), read back by :meth:`from_dict`."""
        return {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(), "ts": self.ts,
                "a_max_mps2": self.a_max_mps2, "slew_mps3": self.slew_mps3}

    @classmethod
    def from_dict(cls, d: dict) -> "StepLimit":
        return cls.of((d["A"], d["B"], d["C"], d["ts"]), d["a_max_mps2"], d["slew_mps3"])

    def t_star_s(self, v0: float, v1: float, figures: dict | None = None) -> float:
        """T* (s) of the change v0 -> v1 (m/s along the axis) under the peak swing of the step's
        ``figures`` (``peak_theta_deg``; no swing bound without it); NaN where there is none
        within ``STEP_LIMIT_MAX_S`` (a swing bound so tight costs seconds of LPs to search)."""
        if v1 == v0:
            return math.nan
        peak = (figures or {}).get("peak_theta_deg")
        theta_max = math.radians(peak) if peak is not None and math.isfinite(peak) and peak > 0 else None
        model = (self.A, self.B, self.C, self.ts)
        try:
            if (v0, v1) not in self._free:
                self._free[(v0, v1)] = minimum_transfer(model, v1 - v0, self.a_max_mps2, self.slew_mps3,
                                                        v0=v0, max_time_s=STEP_LIMIT_MAX_S).t_star_s
            free = self._free[(v0, v1)]
            if theta_max is None:
                return free
            return minimum_transfer(model, v1 - v0, self.a_max_mps2, self.slew_mps3, theta_max, v0=v0,
                                    at_least_s=free, max_time_s=STEP_LIMIT_MAX_S).t_star_s
        except ValueError:
            return math.nan
