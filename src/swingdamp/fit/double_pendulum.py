"""A double-pendulum grey box (issue 26): the planar vehicle with two point masses on two rigid
links, fitted to the identification flight when its swing shows two modes.

Linearised about hanging still, horizontal coordinates along the model's axis (m, NED):
vehicle x, first mass x + l1 th1, second x + l1 th1 + l2 th2 (th1, th2 the links' absolute
angles from the vertical, rad; th1 is the measured swing). With the tensions at rest
T1 = (m1 + m2) g, T2 = m2 g and each link's damping a force pair (c_i / l_i) th_i' (on the mass
below, minus; on the body above, plus: the plant's cable damping)::

    M  x''                       = F - c_air x' + T1 th1 + (c1/l1) th1'
    m1 (x'' + l1 th1'')          = -T1 th1 + T2 th2 - (c1/l1) th1' + (c2/l2) th2'
    m2 (x'' + l1 th1'' + l2 th2'') = -T2 th2 - (c2/l2) th2'

F = k (M + m1 + m2) a_f, a_f the acceleration setpoint through the attitude loop's first-order
lag (as :func:`swingdamp.fit.physical.discrete_matrices`). The discrete state is ordered
x = [v, th1, th1', a_f, th2, th2'] so that its first four are the single pendulum's (the LQR's,
the transfers' rows); outputs (v, th1).

The fit (:func:`fit_double_pendulum`) is the single grey box's multiple shooting
(:mod:`swingdamp.fit.greybox`) with the unmeasured second link's initial state of each window
solved by linear least squares inside the residual (the output is linear in it), from several
starts that put the model's two frequencies on the flight's two swing modes. The vehicle mass
and the total payload mass are the white box's; free are l1, l2, the second mass's share, c1,
c2, c_air, the input gain and the lag. Synchronous numerics, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares

from swingdamp.fit.greybox import _windows
from swingdamp.fit.physical import G, PendulumParams
from swingdamp.fit.signals import IdData

N_STATES = 6
# free parameters (log-scaled): l1, l2, m2 / (m1 + m2), c1, c2, c_air, input gain, lag
NAMES = ("length1_m", "length2_m", "mass2_share", "c1", "c2", "c_air", "input_gain", "lag_s")
LOWER = np.log([0.05, 0.05, 0.03, 1e-6, 1e-6, 1e-4, 0.3, 0.005])
UPPER = np.log([5.0, 5.0, 0.97, 1.0, 1.0, 3.0, 3.0, 1.0])
SHARES = (0.25, 0.5)  # the second mass's share of the payload at the starts


@dataclass(frozen=True)
class DoublePendulumParams:
    """Masses (kg), link lengths (m), link damping c1, c2 (N m s), vehicle drag c_air (N/(m/s)),
    input gain (1 ideally) and attitude-loop lag (s)."""

    vehicle_mass_kg: float
    mass1_kg: float
    length1_m: float
    mass2_kg: float
    length2_m: float
    c1: float
    c2: float
    c_air: float
    input_gain: float = 1.0
    lag_s: float = 0.0

    def modes_hz(self) -> list[float]:
        """The undamped swing frequencies (Hz), increasing."""
        mp = self.mass1_kg + self.mass2_kg
        return _frequencies(self.vehicle_mass_kg, mp, self.mass2_kg / mp, self.length1_m, self.length2_m).tolist()


def continuous_matrices(p: DoublePendulumParams) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) on x = [v, th1, th1', th2, th2'], u = F (N) (see the module docstring)."""
    M, m1, m2, l1, l2 = p.vehicle_mass_kg, p.mass1_kg, p.mass2_kg, p.length1_m, p.length2_m
    T1, T2 = (m1 + m2) * G, m2 * G
    d1, d2 = p.c1 / l1, p.c2 / l2
    # mass matrix on [x'', th1'', th2''] and the forces as rows over [v, th1, th1', th2, th2', F]
    Mm = np.array([[M, 0.0, 0.0], [m1, m1 * l1, 0.0], [m2, m2 * l1, m2 * l2]])
    Fm = np.array([
        [-p.c_air, T1, d1, 0.0, 0.0, 1.0],
        [0.0, -T1, -d1, T2, d2, 0.0],
        [0.0, 0.0, 0.0, -T2, -d2, 0.0],
    ])
    acc = np.linalg.solve(Mm, Fm)  # [x'', th1'', th2''] per state and input
    A = np.zeros((5, 5))
    A[0] = acc[0, :5]
    A[1, 2] = 1.0
    A[2] = acc[1, :5]
    A[3, 4] = 1.0
    A[4] = acc[2, :5]
    B = np.array([[acc[0, 5]], [0.0], [acc[1, 5]], [0.0], [acc[2, 5]]])
    return A, B


def discrete_matrices(p: DoublePendulumParams, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) on x = [v, th1, th1', a_f, th2, th2'], input the acceleration setpoint (m/s^2),
    outputs (v, th1): F = k (M + m1 + m2) a_f held over each step, a_f_{k+1} = alpha a_f_k +
    (1 - alpha) a_k with alpha = exp(-ts / lag) (0 without a lag)."""
    Ac, Bc = continuous_matrices(p)
    gain = p.input_gain * (p.vehicle_mass_kg + p.mass1_kg + p.mass2_kg)
    Mc = np.zeros((6, 6))  # continuous on [v, th1, th1', th2, th2', a_f], a_f held
    Mc[:5, :5] = Ac
    Mc[:5, 5] = Bc[:, 0] * gain
    E = expm(Mc * ts)
    alpha = math.exp(-ts / p.lag_s) if p.lag_s > 1e-9 else 0.0
    A = np.zeros((6, 6))
    src = (0, 1, 2, 5, 3, 4)  # discrete index -> continuous index
    for i, si in enumerate(src):
        if si == 5:
            continue
        for j, sj in enumerate(src):
            A[i, j] = E[si, sj]
    A[3, 3] = alpha
    B = np.zeros((6, 1))
    B[3, 0] = 1.0 - alpha
    C = np.zeros((2, 6))
    C[0, 0] = C[1, 1] = 1.0
    return A, B, C


def matrices_of(params: dict, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(A, B, C, ts) of the fit a grey box carries (``model.params["double_pendulum"]``)."""
    p = DoublePendulumParams(**{k: float(params[k]) for k in DoublePendulumParams.__dataclass_fields__})
    return (*discrete_matrices(p, ts), float(ts))


def _frequencies(M: float, mp: float, share: float, l1: float, l2: float) -> np.ndarray:
    p = DoublePendulumParams(M, mp * (1 - share), l1, mp * share, l2, 0.0, 0.0, 0.0)
    Ac, _ = continuous_matrices(p)
    w = np.sort(np.abs(np.linalg.eigvals(Ac).imag))
    w = w[w > 1e-6][::2]  # each conjugate pair once
    return w / (2 * math.pi)


def lengths_for_modes(M: float, mp: float, share: float, modes_hz) -> tuple[float, float]:
    """(l1, l2) (m) whose two undamped frequencies are ``modes_hz`` (Hz, two), for a vehicle M
    and payload mp (kg) of which ``share`` is the second mass; the closest in log frequency."""
    f = np.sort(np.asarray(modes_hz, dtype=float)[:2])

    def res(z):
        got = _frequencies(M, mp, share, *np.exp(z))
        return np.log(got[:2] / f) if len(got) >= 2 else np.full(2, 10.0)

    best = None
    for z0 in (np.log([0.5, 0.5]), np.log([0.3, 1.0]), np.log([1.0, 0.3])):
        r = least_squares(res, z0, bounds=(np.log([0.02, 0.02]), np.log([10.0, 10.0])))
        if best is None or r.cost < best.cost:
            best = r
    return tuple(float(x) for x in np.exp(best.x))


def fit_double_pendulum(data: IdData, start: PendulumParams, modes_hz, window_s: float = 10.0,
                        max_nfev: int = 100) -> tuple[DoublePendulumParams, dict]:
    """The double pendulum fitted to ``data`` (see the module docstring): ``start`` the single
    grey box (its vehicle mass, payload mass, drag, gain and lag start the fit), ``modes_hz`` the
    flight's two swing modes (Hz). Returns the params and an info dict (cost, starts). Raises
    ValueError without two modes or data for a window."""
    modes = sorted(float(f) for f in modes_hz)[:2]
    if len(modes) < 2 or not all(math.isfinite(f) and f > 0 for f in modes):
        raise ValueError(f"the double pendulum needs two positive swing modes, got {list(modes_hz)!r}")
    wins = _windows(data.train_full, data.ts, window_s)
    if not wins:
        raise ValueError("too little data for the double pendulum's windows")
    X0 = np.array([w[0] for w in wins])  # (w, 4): v, th1, th1', a_f
    U = np.array([w[1] for w in wins])
    Yt = np.array([w[2] for w in wins])
    scale = np.asarray(data.y_range, dtype=float)
    w_n, n = U.shape
    M, mp = start.vehicle_mass_kg, start.payload_mass_kg

    def params_of(z) -> DoublePendulumParams:
        l1, l2, s, c1, c2, ca, k, lag = np.exp(z)
        return DoublePendulumParams(M, mp * (1 - s), l1, mp * s, l2, c1, c2, ca, k, lag)

    def residuals(z):
        A, B, _ = discrete_matrices(params_of(z), data.ts)
        X = np.zeros((w_n + 2, N_STATES))
        X[:w_n, :4] = X0
        X[w_n, 4] = 1.0  # the free responses of the unmeasured th2 and th2'
        X[w_n + 1, 5] = 1.0
        Uw = np.vstack([U, np.zeros((2, n))])
        Y = np.empty((w_n + 2, n, 2))
        At, b = A.T, B[:, 0]
        for k in range(n):
            X = X @ At + np.outer(Uw[:, k], b)
            Y[:, k] = X[:, :2]
        Y = Y / scale
        R = (Y[:w_n] - Yt / scale).reshape(w_n, -1)  # (w, 2n)
        O = Y[w_n:].reshape(2, -1).T  # (2n, 2)
        Z, *_ = np.linalg.lstsq(O, -R.T, rcond=None)  # (2, w): each window's th2, th2' at its start
        return (R + (O @ Z).T).ravel()

    best, starts = None, []
    for share in SHARES:
        l1, l2 = lengths_for_modes(M, mp, share, modes)
        z0 = np.log([l1, l2, share, max(start.c_theta, 1e-4), 1e-3, max(start.c_air, 1e-3),
                     start.input_gain, max(start.lag_s, 0.05)])
        z0 = np.clip(z0, LOWER + 1e-9, UPPER - 1e-9)
        r = least_squares(residuals, z0, bounds=(LOWER, UPPER), max_nfev=max_nfev)
        starts.append({"mass2_share": share, "length1_m": l1, "length2_m": l2, "cost": float(r.cost)})
        if best is None or r.cost < best.cost:
            best = r
    p = params_of(best.x)
    info = {"cost": float(best.cost), "nfev": int(best.nfev), "windows": w_n, "starts": starts,
            "modes_hz": _frequencies(M, mp, p.mass2_kg / mp, p.length1_m, p.length2_m).tolist(),
            "flight_modes_hz": modes}
    return p, info


def single_cost(data: IdData, start: PendulumParams, window_s: float = 10.0) -> float:
    """The single grey box's cost on the same windows and residuals as :func:`fit_double_pendulum`
    (its measured initial state; 0.5 x the sum of squared normalised output errors)."""
    from swingdamp.fit.greybox import _simulate_batch
    from swingdamp.fit.physical import discrete_matrices as single_matrices

    wins = _windows(data.train_full, data.ts, window_s)
    A, B, _ = single_matrices(start, data.ts)
    Y = _simulate_batch(A, B, np.array([w[0] for w in wins]), np.array([w[1] for w in wins]))
    r = (Y - np.array([w[2] for w in wins])) / np.asarray(data.y_range, dtype=float)
    return 0.5 * float(np.sum(r * r))


def double_pendulum_fit(data: IdData, start: PendulumParams, modes_hz) -> dict:
    """The grey box's entries for a double pendulum: ``double_pendulum`` (its params, as
    :func:`matrices_of` reads them) and ``double_pendulum_fit`` (the fit's info, with the single
    grey box's cost beside it) when the fit explains the flight better than the single pendulum;
    otherwise only ``double_pendulum_fit`` with the reason (nothing for the controllers to use)."""
    try:
        p, info = fit_double_pendulum(data, start, modes_hz)
    except ValueError as exc:
        return {"double_pendulum_fit": {"refused": str(exc)}}
    info["single_cost"] = single_cost(data, start)
    if not info["cost"] < info["single_cost"]:
        info["refused"] = "it fits no better than the single pendulum"
        return {"double_pendulum_fit": info}
    return {"double_pendulum": {k: float(v) for k, v in asdict(p).items()}, "double_pendulum_fit": info}
