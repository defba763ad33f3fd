"""MPC on the identified delay model with a disturbance estimator (seed section 5.4, Table 5.2).

Plant: the DMDc/HAVOK companion-form model (deviation coordinates), augmented with the previous
swing angle (so theta_dot = (theta_k - theta_{k-1}) / Ts is an output, the seed's backward
difference) and an unmeasured input disturbance d entering the v row with gain b_ud:
X = [x; theta_prev; d]. A Kalman filter (:mod:`swingdamp.control.estimator`) estimates X.

Cost over the prediction horizon Np, with Nc free moves and the input held after:
sum (w_y (r - y))^2 + (w_u (u - u_target))^2 + (w_du du)^2, outputs [v, theta, theta_dot].
u_target is the steady-state input that holds v = r against the estimated disturbance
(offset-free target). Unconstrained: a precomputed condensed gain (the first row of the
solution). Constrained (|a| <= a_max, |du| <= slew * Ts): the dense QP with its fixed Hessian,
solved by DAQP (or OSQP, :mod:`swingdamp.control.qp`), warm-started; when the unconstrained
move sequence already satisfies every bound it is the QP's solution and no solver runs; if the
solver fails within its iteration budget, the clipped unconstrained move is sent (counted).
Optional move blocking groups the Nc moves into fewer blocks of growing length (single ticks
first). Nothing is decided on wall time, so a run is the same on any machine.

With a ``preview`` (:class:`PreviewTransfers`, issue 26: the plan's MPC, built by
:mod:`swingdamp.design.factory`), a change of the velocity reference is flown as a precomputed
time-optimal transfer instead of a step: over the horizon the outputs are weighted against the
transfer's and its moves ride on the QP's (``_preview_law``), so that on its own model the MPC
flies the transfer exactly and the feedback answers only what the model gets wrong; per tick one
precomputed vector per transfer under way is added to the folded law's output.

Per tick the linear part (the filter's update, the prediction over the moves not yet acting,
the target, f and the unconstrained U with the bounds' check) is one product with a matrix
folded at construction (:meth:`AxisMPC._fold_step`); the QP runs only when a bound is active.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from swingdamp.control import defaults
from swingdamp.control.qp import blocking_matrix, make_solver, move_blocks
from swingdamp.control.estimator import SteadyKalman
from swingdamp.control.mpc_settings import MPCSettings
from swingdamp.fit.model import LinearModel, ModelKind


def augment(model: LinearModel, b_ud: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A_aug, B_aug, C_meas, C_cost, Bd): X = [x; theta_prev; d; d_theta]; C_meas picks the
    measured [v, theta + d_theta], C_cost gives [v, theta, theta_dot] of the model.

    d is the seed's unmeasured input disturbance on the v row (gain b_ud). d_theta, an output
    bias on the swing angle (a sensor offset, as the real flights' potentiometer shows), is our
    addition: with one disturbance for two measured outputs the estimator keeps a steady
    innovation and the velocity settles off its setpoint (measured: 0.036 m/s under a
    0.3 m/s^2 disturbance); with two, the velocity is offset-free."""
    n = model.n_states
    A, B, C = model.A, model.B, model.C
    N = n + 3
    Aa = np.zeros((N, N))
    Aa[:n, :n] = A
    Aa[0, n + 1] = b_ud  # the disturbance enters the v row
    Aa[n, :n] = C[1]  # theta_prev_{k+1} = theta_k
    Aa[n + 1, n + 1] = 1.0
    Aa[n + 2, n + 2] = 1.0
    Ba = np.zeros((N, 1))
    Ba[:n] = B
    Cm = np.zeros((2, N))
    Cm[:, :n] = C
    Cm[1, n + 2] = 1.0
    Cc = np.zeros((3, N))
    Cc[:2, :n] = C
    Cc[2, :n] = C[1] / model.ts
    Cc[2, n] = -1.0 / model.ts
    Bd = np.zeros(N)
    Bd[0] = b_ud
    return Aa, Ba, Cm, Cc, Bd


def condensed(Aa, Ba, Cc, Np: int, Nc: int):
    """Phi (Np*3, N), Gamma (Np*3, Nc): outputs y_1..y_Np from X_0 and the Nc moves (held after)."""
    N = Aa.shape[0]
    nz = Cc.shape[0]
    Phi = np.empty((Np * nz, N))
    # impulse responses CA^i B
    marks = np.empty((Np, nz))
    Ai = np.eye(N)
    AiB = Ba[:, 0].copy()
    for i in range(Np):
        marks[i] = Cc @ AiB
        AiB = Aa @ AiB
        Ai = Aa @ Ai
        Phi[i * nz:(i + 1) * nz] = Cc @ Ai
    Gamma = np.zeros((Np * nz, Nc))
    for i in range(Np):  # y_{i+1} depends on u_0..u_i
        for j in range(min(i + 1, Nc)):
            if j < Nc - 1 or i < Nc - 1:
                Gamma[i * nz:(i + 1) * nz, j] = marks[i - j]
            else:  # the last move is held from Nc-1 to i
                Gamma[i * nz:(i + 1) * nz, j] = marks[:i - j + 1].sum(axis=0)
    return Phi, Gamma


class QPStatus(enum.IntEnum):
    """How the last move was found (logged as its number in the ``qp`` column)."""

    UNCONSTRAINED = 0  # no bounds: the precomputed gain
    INACTIVE = 1  # bounds set, none active: the unconstrained optimum is the QP's solution
    OSQP = 2  # the QP solver (DAQP or OSQP; the name is the column's history) solved the QP
    FALLBACK = 3  # the solver did not solve within its iteration budget: the clipped unconstrained move


def mpc_estimator(Aa: np.ndarray, Ba: np.ndarray, Cm: np.ndarray, n: int, s: MPCSettings) -> SteadyKalman:
    """The MPC's Kalman filter on the augmented model of a delay model with ``n`` states."""
    Q = np.zeros((n + 3, n + 3))
    Q[0, 0] = Q[1, 1] = s.process_noise  # the newest outputs; delay rows are exact shifts
    Q[n + 1, n + 1] = s.disturbance_noise
    Q[n + 2, n + 2] = s.bias_noise
    return SteadyKalman(Aa, Ba, Cm, Q, np.diag(s.measurement_noise))


def horizon_errors(model: LinearModel, seg, settings: MPCSettings = MPCSettings(), stride: int = 10,
                   warmup: int = 100) -> list[np.ndarray]:
    """What the MPC's predictions get wrong: its Kalman filter runs over the segment (deviation
    coordinates), and every ``stride`` ticks after ``warmup`` the augmented model predicts the
    measured outputs Np ticks ahead from the filter's estimate of state and disturbances, with
    the inputs that were applied. Absolute errors (Np, ny) per prediction."""
    Aa, Ba, Cm, _, _ = augment(model, settings.b_ud)
    kf = mpc_estimator(Aa, Ba, Cm, model.n_states, settings)
    Np = settings.Np
    u, y = seg.u[:, 0], seg.y
    out = []
    for k in range(len(seg)):
        X = kf.step(u[k - 1] if k else 0.0, y[k])
        if k < warmup or (k - warmup) % stride or k + Np >= len(seg):
            continue
        Xp = X.copy()
        pred = np.empty((Np, y.shape[1]))
        for j in range(Np):
            Xp = Aa @ Xp + Ba[:, 0] * u[k + j]
            pred[j] = Cm @ Xp
        out.append(np.abs(pred - y[k + 1:k + 1 + Np]))
    return out


@dataclass(frozen=True)
class PreviewTransfers:
    """The velocity changes an :class:`AxisMPC` previews over its horizon: ``transfers`` [(|dv|
    m/s, u, v, theta)] by increasing |dv|, per m/s of change the setpoint u_j (m/s^2), velocity
    v_j (m/s) and swing theta_j (rad) at ticks j = 0..N (deviations from the model's trim, at
    rest from N on); a change is flown on the least magnitude >= it, scaled."""

    transfers: tuple

    @classmethod
    def of(cls, profiles, C) -> "PreviewTransfers":
        """From :class:`swingdamp.control.min_time.TransferProfiles` on a model with outputs C (v, theta rows)."""
        C = np.asarray(C, dtype=float)
        out = []
        for d, rows in profiles.profiles:
            r = np.asarray(rows, dtype=float)
            x = r[:, 1:]
            out.append((d, r[:, 0].copy(), x @ C[0], x @ C[1]))
        return cls(tuple(out))


class AxisMPC:
    """One axis. ``step(v, theta, v_sp)`` takes measurements (absolute units) and returns the
    acceleration setpoint (m/s^2); trims convert to and from the model's deviation coordinates."""

    def __init__(self, model: LinearModel, settings: MPCSettings = MPCSettings(),
                 u_trim: float | None = None, y_trim: np.ndarray | None = None, preview=None):
        if model.kind is not ModelKind.DELAY:
            raise ValueError(f"the MPC needs a delay model (dmdc or havok), got {model.method}")
        s = self.settings = settings
        self.model = model
        self.ts = model.ts
        self.u_trim = float(model.u_trim[0] if u_trim is None else u_trim)
        self.y_trim = np.asarray(model.y_trim if y_trim is None else y_trim, dtype=float)
        Aa, Ba, Cm, Cc, Bd = augment(model, s.b_ud)
        self.Aa, self.Ba, self.Cm, self.Cc = Aa, Ba, Cm, Cc
        Np, Nc = s.Np, s.Nc
        self.blocks = move_blocks(Nc, s.move_blocks or None)
        T = blocking_matrix(self.blocks)  # the Nc per-tick moves from the block values
        Phi, Gamma = condensed(Aa, Ba, Cc, Np, Nc)
        Gamma = Gamma @ T
        vt = np.sort(np.concatenate([np.arange(0, 3 * Np, 3), np.arange(1, 3 * Np, 3)]))
        self._Phi_vt, self._Gamma_vt = Phi[vt], Gamma[vt]  # the v and theta rows: prediction() only
        wy2 = np.tile(np.square(s.w_y), Np)
        S = np.zeros((Np, Nc))  # full input sequence from the moves
        for i in range(Np):
            S[i, min(i, Nc - 1)] = 1.0
        S = S @ T
        D = (np.eye(Nc) - np.eye(Nc, k=-1)) @ T  # du_i = u_i - u_{i-1}, per tick
        e1 = np.zeros(Nc)
        e1[0] = 1.0
        GW = Gamma.T * wy2
        H = GW @ Gamma + s.w_u ** 2 * (S.T @ S) + s.w_du ** 2 * (D.T @ D)
        H = 0.5 * (H + H.T)
        self.H = H
        # f = -GW (R - Phi X) - w_u^2 S^T 1 u_t - w_du^2 D^T e1 u_prev ; U* = -H^-1 f
        Hinv = np.linalg.inv(H)
        rsel = np.tile([1.0, 0.0, 0.0], Np)  # the velocity reference over the horizon
        self._f_r = -(GW @ rsel)
        self._f_x = GW @ Phi
        self._f_t = -s.w_u ** 2 * S.sum(axis=0)
        self._f_p = -s.w_du ** 2 * (D.T @ e1)
        self.gain_x = -(Hinv @ self._f_x)[0]  # first move = gain_r r + gain_x X + gain_t u_t + gain_p u_prev
        self.gain_r = -(Hinv @ self._f_r)[0]
        self.gain_t = -(Hinv @ self._f_t)[0]
        self.gain_p = -(Hinv @ self._f_p)[0]
        self._Hinv = Hinv
        # steady state: X = Aa X + Ba u (d held), v(X) = r  ->  u_ss = m_r r + m_d d
        n = model.n_states
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = np.eye(n) - model.A
        M[:n, n] = -model.B[:, 0]
        M[n, :n] = model.C[0]
        rhs_r = np.zeros(n + 1)
        rhs_r[n] = 1.0
        rhs_d = np.zeros(n + 1)
        rhs_d[:n] = Bd[:n]
        sol_r = np.linalg.lstsq(M, rhs_r, rcond=None)[0]
        sol_d = np.linalg.lstsq(M, rhs_d, rcond=None)[0]
        self.m_r, self.m_d = float(sol_r[n]), float(sol_d[n])
        self.kalman = mpc_estimator(Aa, Ba, Cm, n, s)
        self.fallbacks = 0
        self.qp_solves = 0
        self._qp = None
        self._fold_step()
        self.preview = preview
        self._preview_tables = [] if preview is None else self._preview_law(preview, S, D, GW)
        if s.bounded:
            self._setup_qp()
        self.reset()

    def _preview_law(self, preview: "PreviewTransfers", S: np.ndarray, D: np.ndarray, GW: np.ndarray) -> list:
        """Per magnitude of ``preview`` [(|dv|, table)], table[j] (j = 0 .. its length - 1) the
        change, per m/s of a velocity change made j ticks ago, of the folded law's output [U;
        U + u_trim; the moves' differences; f] and the transfer's own moves at the blocks'
        starts c, when the reference over the horizon is the transfer instead of the step.

        The moves are the transfer's plus the QP's blocks, u = c + S U (c_i = u_ref(j + i) -
        m_r per m/s, against the step's offset-free target; the move sent now acts at the
        transfer's index j, the horizon's outputs are at j + 1 ..): a reference that the
        blocked moves could not follow is then followed exactly when the model is on it. The
        outputs [v, theta, theta_dot] are weighted against the transfer's, the input against
        its target (c cancels there), the moves' differences against the transfer's. Past the
        table's end the transfer is at rest at its velocity and is folded into the step."""
        s, ts = self.settings, self.ts
        Np, nb = s.Np, len(self.blocks)
        starts = np.concatenate([[0], np.cumsum(self.blocks)[:-1]]).astype(int)
        # the outputs' response to a per-tick input sequence over the horizon (Toeplitz)
        N = self.Aa.shape[0]
        marks = np.empty((Np, 3))
        x = self.Ba[:, 0].copy()
        for i in range(Np):
            marks[i] = self.Cc @ x
            x = self.Aa @ x
        G0 = np.zeros((Np * 3, Np))
        for i in range(Np):
            G0[3 * i:3 * i + 3, :i + 1] = marks[i::-1].T
        vt = np.sort(np.concatenate([np.arange(0, 3 * Np, 3), np.arange(1, 3 * Np, 3)]))
        tables = []
        for d, u, v, th in preview.transfers:
            L = len(u)
            pad = L + Np + 1
            u = np.concatenate([u, np.full(pad, u[-1])])
            v = np.concatenate([v, np.full(pad, v[-1])])
            th = np.concatenate([th, np.full(pad, th[-1])])
            th1 = th[-1]
            tab = np.empty((L, 6 * nb))
            yc = np.empty((L, 2 * Np))
            for j in range(L):
                dR = np.empty((Np, 3))
                dR[:, 0] = v[j + 1:j + 1 + Np] - 1.0  # the step's reference is 1 per m/s
                dR[:, 1] = th[j + 1:j + 1 + Np] - th1
                dR[:, 2] = (th[j + 1:j + 1 + Np] - th[j:j + Np]) / ts
                c = u[j:j + Np] - self.m_r
                Yc = G0 @ c
                F = GW @ (Yc - dR.ravel())
                F += s.w_du ** 2 * D[0] * ((u[j - 1] if j else 0.0) - self.m_r)
                U = -(self._Hinv @ F)
                cs = c[starts]
                # a block's first move steps from the last tick of the block before (c_{s - 1})
                dc = np.concatenate([[c[0]], c[starts[1:]] - c[starts[1:] - 1]])
                dus = U - np.concatenate([[0.0], U[:-1]]) + dc
                tab[j] = np.concatenate([U, U + cs, dus, F, cs, dc])
                yc[j] = Yc[vt]
            tables.append((d, tab, yc))
        return tables

    def _preview_change(self, v_sp: float) -> None:
        """A new velocity reference starts a previewed transfer (the least precomputed
        magnitude >= the change; above them all the step alone); finished ones are dropped."""
        if self._v_sp_prev is not None and v_sp != self._v_sp_prev:
            dv = v_sp - self._v_sp_prev
            for d, tab, yc in self._preview_tables:
                if abs(dv) <= d + 1e-9:
                    self._transfers.append([self._tick, dv, tab, yc])
                    break
        self._v_sp_prev = v_sp
        if self._transfers:
            self._transfers = [t for t in self._transfers if self._tick - t[0] < len(t[2])]

    def _preview_correction(self):
        """The sum of the transfers' corrections to the law's output at this tick (None: none)."""
        corr = None
        for start, dv, tab, _ in self._transfers:
            c = dv * tab[self._tick - start]
            corr = c if corr is None else corr + c
        return corr

    def _fold_step(self) -> None:
        """The flight path's arithmetic, folded at construction into one matrix per tick.

        Everything a tick computes before any bound is looked at is linear: the estimator's
        update, the prediction over the moves not yet acting, the offset-free target, the
        linear term f and the unconstrained block values U = -H^-1 f. On the stacked
        z = [x (the estimate before the tick); u acting; y; pending moves; r; u_prev; 1] one
        product gives [x+ (the new estimate); U; U + u_trim and the moves' differences (the
        bounds' check); f (the QP's linear term)]. ``_law`` is the same from the estimate
        itself (the first tick, which starts the estimate from the measurement)."""
        s = self.settings
        N, d, nb = self.Aa.shape[0], s.input_delay_steps, len(self.blocks)
        kal = self.kalman
        nk = N + 1 + kal.m  # the estimator's part of z: [x; u; y]
        nz = nk + d + 3  # + pending moves, r, u_prev, 1
        self._nk, self._nz = nk, nz
        # the law on zc = [X (N); pending (d); r; u_prev; 1]
        nc = N + d + 3
        Xp = np.zeros((N, nc))  # X predicted to when the move acts, as a function of zc
        Xp[:, :N] = np.eye(N)
        for j in range(d):
            Xp = self.Aa @ Xp
            Xp[:, N + j] += self.Ba[:, 0]
        e_r, e_p, e_1 = (np.eye(nc)[N + d + k] for k in range(3))
        u_t = self.m_r * e_r + self.m_d * Xp[-2]
        F = self._f_r[:, None] * e_r + self._f_x @ Xp + self._f_t[:, None] * u_t + self._f_p[:, None] * e_p
        U = -(self._Hinv @ F)
        a_seq = U + self.u_trim * e_1
        dus = U - np.vstack([e_p, U[:-1]])  # diff([u_prev, U])
        law = np.vstack([U, a_seq, dus, F])
        self._law = law
        # composed with the estimator's update: x+ = M [x; u; y]
        K = np.zeros((N + d + 3, nz))
        K[:N, :nk] = kal.M
        K[N:, nk:] = np.eye(d + 3)
        self._G = np.vstack([kal.M @ np.eye(nk, nz), law @ K])
        self._G_free = self._G[:N + 1].copy()  # unconstrained: the estimate and the first move only
        self._z = np.zeros(nz)
        self._z[-1] = 1.0
        self._zc = np.zeros(nc)
        self._zc[-1] = 1.0
        amax, slew = s.bounds
        du = slew * self.ts
        self._check_lim = np.concatenate([np.full(nb, amax + 1e-9), np.full(nb, du + 1e-9)])
        self._nb = nb
        self._y_trim = (float(self.y_trim[0]), float(self.y_trim[1]))  # plain floats: cheaper per tick

    # ------------------------------------------------------------------ QP
    def _setup_qp(self) -> None:
        s = self.settings
        self._qp = make_solver(s.qp_solver, self.H, s.osqp_max_iter)
        self._U_prev = None
        n = len(self.blocks)
        amax, slew = s.bounds
        amax = amax if math.isfinite(amax) else 1e9
        du = slew * self.ts if math.isfinite(slew) else 1e9
        self._lo_du, self._hi_du = np.full(n, -du), np.full(n, du)  # [0] is set per solve: + u_prev
        self._du_bound = du
        self._lo_u, self._hi_u = -amax - self.u_trim, amax - self.u_trim

    def solve_qp(self, f: np.ndarray, u_prev: float, tight: bool = False,
                 offsets: np.ndarray | None = None) -> tuple[np.ndarray | None, str]:
        """Solve the constrained QP for the linear term f (block values of the moves, deviation
        coordinates); returns (U or None, status). ``tight``: OSQP to 1e-10 (tests).
        ``offsets``: a previewed transfer's moves added to the blocks' ([its moves at the blocks'
        starts; their steps from the tick before each], :meth:`_preview_law`): the bounds hold
        on the sums."""
        s = self.settings
        du = self._du_bound
        lo_du, hi_du = self._lo_du, self._hi_du  # the solvers copy them
        lo_u, hi_u = self._lo_u, self._hi_u
        if offsets is not None:  # [the moves at the blocks' starts; their steps from the tick before]
            nb = len(offsets) // 2
            cs, dc = offsets[:nb], offsets[nb:]
            lo_du, hi_du = lo_du.copy(), hi_du.copy()
            lo_du[1:] = -du - dc[1:]
            hi_du[1:] = du - dc[1:]
            u_prev = u_prev - float(dc[0])
            lo_u, hi_u = lo_u - cs, hi_u - cs
        lo_du[0] = -du + u_prev  # du_0 = U_0 - u_prev
        hi_du[0] = du + u_prev
        warm = self._U_prev
        if warm is not None and len(warm) == s.Nc:  # no blocking: the last plan, one tick on
            warm = np.append(warm[1:], warm[-1])
        kw = {"tight": True} if tight and s.qp_solver == "osqp" else {}
        U, status = self._qp.solve(f, lo_u, hi_u, lo_du, hi_du, warm, **kw)
        self.qp_solves += 1
        if U is not None:
            self._U_prev = U
        return U, status

    # ------------------------------------------------------------------ stepping
    def reset(self) -> None:
        self.kalman.reset()
        self.u_prev = 0.0  # deviation coordinates
        # the last input_delay_steps + 1 moves sent, oldest first: [0] acted over the last interval
        self._applied = [0.0] * (self.settings.input_delay_steps + 1)
        self.a = self.u_trim
        self.last_status = QPStatus.UNCONSTRAINED
        self.last_solver_status = ""  # the solver's own status text of the last fallback
        self._U_prev = None
        self._tick = 0
        self._v_sp_prev: float | None = None
        self._transfers: list[list] = []  # [start tick, dv, table] of the previewed transfers under way
        self._corr = None  # this tick's preview correction of the law's output

    def linear_term(self, X: np.ndarray, r: float, u_t: float, u_prev: float) -> np.ndarray:
        return self._f_r * r + self._f_x @ X + self._f_t * u_t + self._f_p * u_prev

    def step(self, v: float, theta: float, v_sp: float) -> float:
        yt = self._y_trim
        r = v_sp - yt[0]
        kal, ap = self.kalman, self._applied
        constrained = self._qp is not None
        if kal._started:  # the estimator's update, the prediction and the law: one product (_fold_step)
            z, nk = self._z, self._nk
            z[:kal.n] = kal.x
            z[kal.n] = ap[0]  # the input in effect over the last interval: the move sent input_delay_steps earlier
            z[kal.n + 1] = v - yt[0]
            z[kal.n + 2] = theta - yt[1]
            for j in range(1, len(ap)):  # predicted to when this move will act
                z[nk + j - 1] = ap[j]
            z[-3] = r
            z[-2] = self.u_prev
            out = (self._G if constrained else self._G_free) @ z
            kal.x = out[:kal.n]
            law = out[kal.n:]
        else:  # the first tick: the estimate starts from the measurement
            X = kal.step(ap[0], np.array([v - yt[0], theta - yt[1]]))
            zc = self._zc
            zc[:kal.n] = X
            zc[kal.n:-3] = ap[1:]
            zc[-3] = r
            zc[-2] = self.u_prev
            law = self._law @ zc
        corr = None
        if self._preview_tables:
            self._preview_change(v_sp)
            corr = self._corr = self._preview_correction()
        if not constrained:
            u0 = float(law[0])
            if corr is not None:
                nb = self._nb
                u0 += float(corr[0] + corr[4 * nb])  # the block's change and the transfer's move
            self.last_status = QPStatus.UNCONSTRAINED
        else:
            u0 = self._constrained_move(law if corr is None else law + corr[:4 * self._nb], corr)
        self.u_prev = u0
        del ap[0]  # the pipe of moves, in place
        ap.append(u0)
        self.a = u0 + self.u_trim
        self._tick += 1
        return self.a

    def prediction(self, v_sp: float) -> tuple[int, np.ndarray, np.ndarray]:
        """What the last :meth:`step` planned, ``Y = Phi X + Gamma U``: (d, v (Np,) m/s,
        theta (Np,) rad), absolute units, the outputs predicted d + 1 .. d + Np ticks after the
        step's measurement (d = ``input_delay_steps``: the state when its move acts, predicted
        from the estimate through the moves still pending). ``v_sp`` (m/s) is the reference the
        step was given. U is the block moves of that step: the first the move applied, the rest
        the QP's plan when the constrained law solved one (or its optimum was feasible), else the
        unconstrained law's. theta is the swing as the sensor reads it (the estimated bias
        included), comparable with the measured one.

        Computed only when asked (a few small products): the step's law, its estimate and its
        outputs are untouched (nothing of the MPC is written). Call it right after step(), never
        after observe()."""
        d = self.settings.input_delay_steps
        if d < 1:
            raise ValueError("prediction() needs input_delay_steps >= 1 (the previous move is the law's u_prev)")
        N, ap, x = self.Aa.shape[0], self._applied, self.kalman.x
        zc = np.empty(N + d + 3)
        zc[:N] = x
        zc[N:N + d] = ap[:d]  # the moves that were pending at the step (the newest, ap[-1], is its own)
        zc[N + d] = v_sp - self._y_trim[0]
        zc[N + d + 1] = ap[-2]  # u_prev at the step: the move before
        zc[-1] = 1.0
        nb = self._nb
        if self._qp is not None and self.last_status in (QPStatus.INACTIVE, QPStatus.OSQP) \
                and self._U_prev is not None:
            U = np.array(self._U_prev, dtype=float)
        else:
            U = self._law[:nb] @ zc
            if self._corr is not None:
                U = U + self._corr[:nb]
        Yc = 0.0
        if self._corr is not None:  # a previewed transfer's moves ride on the blocks (_preview_law)
            U[0] = ap[-1] - self._corr[4 * nb]
            Yc = sum(dv * yc[self._tick - 1 - start] for start, dv, _, yc in self._transfers)
        else:
            U[0] = ap[-1]  # the move applied (the unconstrained law's to the last bit, a fallback's clip)
        X = x
        for j in range(d):
            X = self.Aa @ X + self.Ba[:, 0] * ap[j]
        Y = self._Phi_vt @ X + self._Gamma_vt @ U + Yc
        return d, Y[0::2] + self._y_trim[0], Y[1::2] + (self._y_trim[1] + float(x[-1]))

    def one_step(self) -> tuple[float, float]:
        """The model's prediction of the next tick's measurement (v m/s, theta rad, absolute: the
        estimator's prior, from the estimate and the move acting over the next interval), to
        hold against what is measured there. Right after step() or observe(); writes nothing."""
        X = self.Aa @ self.kalman.x + self.Ba[:, 0] * self._applied[0]
        y = self.Cm @ X
        return float(y[0]) + self._y_trim[0], float(y[1]) + self._y_trim[1]

    def observe(self, v: float, theta: float, v_sp: float) -> None:
        """A tick at which no new move can be sent (a missed tick, filled from the autopilot's
        samples): the estimator takes the measurement, and the last move stays in effect."""
        y = np.array([v - self.y_trim[0], theta - self.y_trim[1]])
        self.kalman.step(self._applied[0], y)
        del self._applied[0]
        self._applied.append(self.u_prev)
        if self._preview_tables:
            self._preview_change(v_sp)
        self._tick += 1

    def _constrained_move(self, law: np.ndarray, corr: np.ndarray | None = None) -> float:
        """The QP's first move from the folded law's output [U; U + u_trim, dU; f]: the whole
        unconstrained sequence is needed anyway to check the bounds, and its first element is
        the unconstrained move. ``corr``: a previewed transfer's (its moves at the blocks'
        starts, ``corr[4 nb:]``, are added to the blocks, whose bounds shift by them)."""
        nb = self._nb
        U = law[:nb]
        c = None if corr is None else corr[4 * nb:]
        c0 = 0.0 if c is None else float(c[0])
        u0 = float(U[0]) + c0
        if np.count_nonzero(np.abs(law[nb:3 * nb]) <= self._check_lim) == 2 * nb:  # every bound holds (NaN: none)
            self._U_prev = U  # the unconstrained optimum is feasible: it is the QP's solution
            self.last_status = QPStatus.INACTIVE
            return u0
        sol, status = self.solve_qp(law[3 * nb:4 * nb], self.u_prev, offsets=c)
        if sol is None:  # not solved within osqp_max_iter (or infeasible): the clipped move
            self.fallbacks += 1
            self.last_status = QPStatus.FALLBACK
            self.last_solver_status = status
            amax, slew = self.settings.bounds
            du = slew * self.ts
            lo = max(-amax - self.u_trim, self.u_prev - du)
            hi = min(amax - self.u_trim, self.u_prev + du)
            return float(min(max(u0, lo), hi))
        self.last_status = QPStatus.OSQP
        return float(sol[0]) + c0

    def state(self) -> dict:
        X = self.kalman.x
        return {"d_hat": float(X[-2]), "theta_bias": float(X[-1]), "a": self.a,
                "qp": int(self.last_status), "fallbacks": self.fallbacks}
