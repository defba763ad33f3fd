"""The thesis author's identification protocol, as his code executes it (issue 29).

His pipeline is ``esl-sun/Quad_Sim-Murray-Louw``, ``system_id/`` (MATLAB); file:line below at its
HEAD (f669ae4). Run in GNU Octave it gives 0.0506 on the real l = 1 m flight and 0.0308 on the
l = 2 m one (issue 29); :data:`AUTHOR_FIGURES`. Every step, in his order:

1. Outputs [v, theta] with the angle **in degrees**, mean-removed over the record
   (``practical_flights/extract_flight_data.m:158,162``); the input the autopilot's acceleration
   setpoint. The velocity is never mean-removed.
2. Smoothing over the **whole record before any split** (``extract_data.m:198-199``): outputs
   ``smoothdata(.., 'loess', 20)``, input ``smoothdata(.., 'gaussian', 8)``
   (:mod:`swingdamp.fit.smoothing`).
3. A linear resample on ``0:Ts:end`` (Ts 0.03 s); training is the first ``floor(T / Ts)``
   samples (T = 120 s, ``system_id_setup.m``, ``param_sweep.m``), test is ``0:Ts:50`` (1667
   samples, inside the training data).
4. Input offset: the mean of the smoothed input over the **full record**, removed from train and
   test (``extract_data.m:292-298``). Normaliser: 1 / (max - min) of the smoothed full-record
   output (``system_id_setup.m:40``).
5. DMDc: regressor [y(k); y(k-1); ...; y(k-q+1); u(k)] unscaled, AB = Y2 pinv(U_p S_p V_p'),
   rank-p truncated, no stabilisation (``DMD_part_1.m``, ``DMD_part_2.m``).
6. Error (``run_model.m:4-39``): 10 free runs of floor(20 / Ts) = 666 steps starting at
   q + 1 + j floor((N_test - 666 - q) / 10), j = 0..9 (MATLAB's 1-based indices), the delays
   from the smoothed test data; per run sum |y_hat - y| / 666 times the normaliser (the first
   sample, equal by construction, counted); the mean of the 10, then of the two outputs.
7. The minimum over q = 50:10:120, p = 2..q (``param_sweep.m:73``).

The sweep does one SVD per q and every rank p from it, and simulates all ranks' models and all
10 runs at once. Arrays are (n_samples, n_signals), rows are time (python-control's convention).
The 60/40 protocol (:func:`swingdamp.fit.signals.prepare`) keeps its own conventions (SI
units, trims over the training data, a held-out test).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from swingdamp.fit.dmdc import companion_form, delay_regressors
from swingdamp.fit.model import LinearModel, ModelKind
from swingdamp.fit.signals import THESIS_TEST_S, IdentificationError, Segment
from swingdamp.fit.smoothing import gaussian, loess

# The author's code on the shared flights (issue 29; his Octave run): best NMAE, its (q, p), and
# per output [velocity, angle]. Keyed by a part of the flight's file name.
AUTHOR_FIGURES = {
    "l-1_mp-0.2": {"nmae": 0.0506, "q": 100, "p": 25, "nmae_outputs": (0.0727, 0.0286)},
    "l-2_mp-0.3": {"nmae": 0.0308, "q": 120, "p": 29, "nmae_outputs": (0.0315, 0.0302)},
}


def author_figure(name: str) -> dict | None:
    """The author's figures for a flight whose file name contains a key of AUTHOR_FIGURES."""
    return next((v for k, v in AUTHOR_FIGURES.items() if k in str(name)), None)


@dataclass(frozen=True)
class ThesisProtocol:
    """The settings of the author's protocol (module docstring); every value his code's."""

    ts_s: float = 0.03  # s, sample time (system_id_setup.m)
    train_s: float = 120.0  # s, training length from t = 0 (T_train)
    test_s: float = THESIS_TEST_S  # s, test 0:Ts:test_s, inside the training data (T_test)
    output_window: int = 20  # samples, smoothdata 'loess' on the outputs
    input_window: int = 8  # samples, smoothdata 'gaussian' on the input
    n_runs: int = 10  # free runs on the test data (run.number)
    run_s: float = 20.0  # s, each run's length (run.window)
    qs: tuple[int, ...] = tuple(range(50, 121, 10))  # delays swept (q_min:q_increment:q_max)
    p_min: int = 2  # ranks swept: p_min..q

    @property
    def n_train(self) -> int:
        return int(math.floor(self.train_s / self.ts_s + 1e-9))

    @property
    def n_test(self) -> int:  # 0:Ts:test_s
        return int(math.floor(self.test_s / self.ts_s + 1e-9)) + 1

    @property
    def run_n(self) -> int:
        return int(math.floor(self.run_s / self.ts_s + 1e-9))

    def options(self) -> dict:
        """What distinguishes this protocol from the 60/40 one, for the fit summary."""
        return {**asdict(self), "angle_unit": "deg, mean-removed over the record",
                "smoothing": f"whole record before any split: outputs loess {self.output_window}, "
                             f"input gaussian {self.input_window}",
                "training": f"the first floor({self.train_s:g}/Ts) = {self.n_train} samples",
                "test": f"0:Ts:{self.test_s:g} ({self.n_test} samples), inside the training data",
                "input_offset": "mean of the smoothed input over the full record",
                "output_offset": "none (velocity raw, angle mean-removed over the record)",
                "normaliser": "1/(max-min) of the smoothed full-record output",
                "regressor": "[y(k); ...; y(k-q+1); u(k)] unscaled, AB = Y2 pinv(U_p S_p V_p'), no stabilisation",
                "error": f"{self.n_runs} free runs of {self.run_n} steps from the smoothed test data's delays, "
                         f"first sample counted; mean over runs then outputs",
                "selection": f"minimum over q = {self.qs[0]}:{self.qs[1] - self.qs[0] if len(self.qs) > 1 else 0}:"
                             f"{self.qs[-1]}, p = {self.p_min}..q on the test data"}


AUTHOR = ThesisProtocol()
DEG_PER_RAD = 180.0 / math.pi


@dataclass
class ThesisData:
    """One record prepared as the author's code prepares it. Outputs [v m/s, theta deg]."""

    ts: float
    y_train: np.ndarray  # (n_train, 2), offsets not removed (the angle's record mean is)
    u_train: np.ndarray  # (n_train, 1), u_bar removed
    y_test: np.ndarray  # (n_test, 2)
    u_test: np.ndarray  # (n_test, 1)
    u_bar: np.ndarray  # (1,) m/s^2, mean of the smoothed input over the record
    angle_mean_rad: float  # the angle's mean over the record (removed before anything else)
    weight: np.ndarray  # (2,) 1 / (max - min) of the smoothed record's outputs ([1/(m/s), 1/deg])
    record_samples: int
    protocol: ThesisProtocol = field(default_factory=ThesisProtocol)

    @property
    def y_range_si(self) -> np.ndarray:
        """The normaliser's ranges in SI ([m/s, rad])."""
        return np.array([1.0 / self.weight[0], 1.0 / self.weight[1] / DEG_PER_RAD])


def prepare(seg: Segment, protocol: ThesisProtocol = AUTHOR) -> ThesisData:
    """A record (one log's Segment, [v, theta rad], a_sp) as the author's code prepares it."""
    y = np.asarray(seg.y, dtype=float).copy()
    angle_mean = float(np.mean(y[:, 1]))
    y[:, 1] = (y[:, 1] - angle_mean) * DEG_PER_RAD
    y_s = loess(y, protocol.output_window)
    u_s = gaussian(np.asarray(seg.u, dtype=float), protocol.input_window)
    t = np.asarray(seg.t, dtype=float) - float(seg.t[0])
    ts = protocol.ts_s
    grid = np.arange(int(math.floor(t[-1] / ts + 1e-9)) + 1) * ts  # 0:Ts:end
    y_r = np.column_stack([np.interp(grid, t, y_s[:, j]) for j in range(y_s.shape[1])])
    u_r = np.column_stack([np.interp(grid, t, u_s[:, j]) for j in range(u_s.shape[1])])
    n_train, n_test = min(protocol.n_train, len(grid)), min(protocol.n_test, len(grid))
    if n_test < protocol.run_n + protocol.n_runs + 2:
        raise IdentificationError(f"{seg.source or 'log'}: {len(grid)} samples on the Ts grid; the thesis protocol "
                                  f"needs {protocol.run_n + protocol.n_runs + 2} and more for the delays")
    u_bar = u_r.mean(axis=0)
    u_r = u_r - u_bar
    weight = 1.0 / (y_r.max(axis=0) - y_r.min(axis=0))
    return ThesisData(ts=ts, y_train=y_r[:n_train], u_train=u_r[:n_train], y_test=y_r[:n_test],
                      u_test=u_r[:n_test], u_bar=u_bar, angle_mean_rad=angle_mean, weight=weight,
                      record_samples=len(grid), protocol=protocol)


def regressors(data: ThesisData, q: int) -> tuple[np.ndarray, np.ndarray]:
    """Omega (2q + 1, m) and Y2 (2, m) of the training data (DMD_part_1.m)."""
    return delay_regressors([Segment(np.arange(len(data.y_train)) * data.ts, data.y_train, data.u_train,
                                     *([np.full(len(data.y_train), np.nan)] * 4))], q)


def rank_path(omega: np.ndarray, y2: np.ndarray, ranks) -> np.ndarray:
    """AB = Y2 pinv(U_p S_p V_p') for every p in ``ranks`` from one SVD: (len(ranks), ny, rows)."""
    # Omega' = Q R, R' = U S W': Omega = U S (Q W)' (the SVD of a wide matrix through its QR, 2-3x
    # faster here than numpy's own), and Y2 V = (Y2 Q) W
    Q, R = np.linalg.qr(omega.T)
    U, s, Wt = np.linalg.svd(R.T)
    ranks = np.asarray(list(ranks), dtype=int)
    if ranks.min() < 1 or ranks.max() > len(s):
        raise IdentificationError(f"ranks must lie in 1..{len(s)} (the regressor's size)")
    # MATLAB's pinv drops singular values below max(size) * eps(s_1): so does the path
    keep = s > max(omega.shape) * np.spacing(s[0])
    coef = ((y2 @ Q) @ Wt.T) * np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)  # (ny, r)
    terms = coef[None, :, :].transpose(2, 1, 0) * U.T[:, None, :]  # (r, ny, rows): one rank's term each
    return np.cumsum(terms, axis=0)[ranks - 1]


def run_starts(n_test: int, q: int, protocol: ThesisProtocol = AUTHOR) -> np.ndarray:
    """0-based first samples of the free runs (run_model.m:4-5)."""
    interval = (n_test - protocol.run_n - q) // protocol.n_runs
    if interval < 1:
        raise IdentificationError(f"test data of {n_test} samples are too short for q = {q}")
    return q + np.arange(protocol.n_runs) * interval  # MATLAB's q + 1 + j interval, 1-based


def free_run_nmae(AB: np.ndarray, data: ThesisData, q: int) -> np.ndarray:
    """The author's error of each model AB (P, ny, ny q + nu): (P, ny) per output, each the mean
    over the free runs of sum |y_hat - y| / run_n times the normaliser (inf where a run diverged)."""
    AB = np.asarray(AB, dtype=float)
    P, ny, _ = AB.shape
    protocol = data.protocol
    N = protocol.run_n
    starts = run_starts(len(data.y_test), q, protocol)
    R = len(starts)
    # the delay coefficients in time order (oldest first), so that a window of the buffer is the regressor
    A_old = AB[:, :, :ny * q].reshape(P, ny, q, ny)[:, :, ::-1, :].reshape(P, ny, ny * q).transpose(0, 2, 1)
    b = AB[:, :, ny * q:]  # (P, ny, nu)
    H = np.empty((P, R, q - 1 + N, ny))
    H[:, :, :q] = np.stack([data.y_test[s - q + 1:s + 1] for s in starts])[None]
    u = np.stack([data.u_test[s:s + N] for s in starts])  # (R, N, nu)
    with np.errstate(all="ignore"):
        for k in range(N - 1):
            window = H[:, :, k:k + q].reshape(P, R, q * ny)
            H[:, :, q + k] = window @ A_old + np.einsum("pin,rn->pri", b, u[:, k])
        y_hat = H[:, :, q - 1:]  # (P, R, N, ny), y_hat[0] the measured start
        y_true = np.stack([data.y_test[s:s + N] for s in starts])[None]
        err = np.abs(y_hat - y_true).sum(axis=2) / N * data.weight  # (P, R, ny)
        per = err.mean(axis=1)
    per[~np.isfinite(per).all(axis=1)] = np.inf
    return per


@dataclass
class SweepResult:
    q: int
    p: int
    nmae: float
    nmae_outputs: np.ndarray  # (ny,)
    table: list[tuple[int, int, float, float, float]]  # (q, p, NMAE, velocity, angle) per pair


def sweep(data: ThesisData, qs=None, ranks=None) -> SweepResult:
    """The author's grid (q in ``qs``, p = p_min..q or ``ranks``), one SVD per q; the best pair."""
    protocol = data.protocol
    table = []
    for q in (qs or protocol.qs):
        omega, y2 = regressors(data, q)
        ps = [p for p in (ranks or range(protocol.p_min, q + 1)) if p <= omega.shape[0]]
        per = free_run_nmae(rank_path(omega, y2, ps), data, q)
        table += [(q, p, float(e.mean()), float(e[0]), float(e[1])) for p, e in zip(ps, per)]
    if not table:
        raise IdentificationError("no (q, p) pair could be fitted on these data")
    q, p, best, *per = min(table, key=lambda r: r[2])
    return SweepResult(q, p, best, np.array(per), table)


def fit(data: ThesisData, q: int, p: int) -> np.ndarray:
    """AB (ny, ny q + nu) at one (q, p), on the author's units ([m/s, deg])."""
    omega, y2 = regressors(data, q)
    if not 1 <= p <= omega.shape[0]:
        raise IdentificationError(f"rank p = {p} must be between 1 and {omega.shape[0]} (the regressor's size)")
    return rank_path(omega, y2, [p])[0]


def to_model(AB: np.ndarray, data: ThesisData, q: int, p: int, **kw) -> LinearModel:
    """The fitted AB as a LinearModel in SI ([v m/s, theta rad]; the same predictions, the angle
    rows and columns rescaled), on deviations from u_trim = u_bar and y_trim = [0, angle mean]."""
    ny = AB.shape[0]
    D = np.array([1.0, DEG_PER_RAD])  # y_author = D y_si
    G = AB.copy()
    for j in range(q):
        G[:, j * ny:(j + 1) * ny] = AB[:, j * ny:(j + 1) * ny] * D[None, :] / D[:, None]
    G[:, ny * q:] = AB[:, ny * q:] / D[:, None]
    A, B, C = companion_form(G, ny, q)
    params = {"q": q, "p": p, "input_delay": 0, "svd_rank": int(p), "protocol": "thesis"}
    params.update(kw.pop("params", {}))
    kw.update(u_trim=data.u_bar, y_trim=np.array([0.0, data.angle_mean_rad]))
    return LinearModel(A, B, C, data.ts, kind=ModelKind.DELAY, method="dmdc", n_delays=q, params=params, **kw)


def model_nmae(model: LinearModel, data: ThesisData) -> tuple[float, np.ndarray]:
    """The author's error (free_run_nmae's) of any delay model in SI on deviations from its trims
    (the thesis protocol's: u_bar and [0, angle mean]): (mean over outputs, per output)."""
    protocol = data.protocol
    N, h = protocol.run_n, model.history_needed
    y = data.y_test / np.array([1.0, DEG_PER_RAD])
    u = data.u_test
    errs = []
    with np.errstate(all="ignore"):
        for s in run_starts(len(y), h, protocol):
            x0 = model.state_from_history(y[s - h + 1:s + 1], u[s - h + 1:s + 1])
            pred = model.simulate(x0, u[s:s + N - 1])
            errs.append(np.abs(pred - y[s + 1:s + N]).sum(axis=0) / N / data.y_range_si)
    per = np.mean(errs, axis=0)
    if not np.all(np.isfinite(per)):
        per = np.full_like(per, np.inf)
    return float(per.mean()), per


def segments_of(data: ThesisData, seg: Segment) -> tuple[Segment, Segment]:
    """(train, test) as Segments in SI on deviations from the protocol's trims ([v m/s, theta
    rad], the other fields of ``seg`` on the same grid): for the estimators other than DMDc and
    for the MPC-horizon error."""
    t = np.asarray(seg.t, dtype=float) - float(seg.t[0])
    grid = np.arange(len(data.y_train)) * data.ts  # the test is the training data's first samples

    def on_grid(x):
        return np.interp(grid, t, np.asarray(x, dtype=float))
    full = Segment(grid + float(seg.t[0]), data.y_train / np.array([1.0, DEG_PER_RAD]), data.u_train,
                   *(on_grid(getattr(seg, f)) for f in ("thrust", "tilt_cos", "v_d", "tilt_tan")), seg.source)
    return full, full.slice(0, len(data.y_test))
