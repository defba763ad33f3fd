"""Grey box (beyond the seed): fit l, m_p, c_theta, c_air, the input gain and the input lag of the
planar model to the identification data by least squares on the simulated output.

Multiple shooting: the training data are cut into windows of ``window_s``; each is simulated
open loop from its measured state (v, theta, theta_dot from a smoothed difference); residuals are
the output errors normalised by each output's range. Starts from the white-box estimates, which
the thesis shows are biased by the closed loop (the FFT length lands 10-25 % off on real flights).
"""

from __future__ import annotations


import numpy as np
from scipy.optimize import least_squares

from swingdamp.fit.physical import PendulumParams, discrete_matrices, physical_model
from swingdamp.fit.signals import IdData, Segment, smooth

# free parameters (log-scaled): cable length, payload mass, c_theta, c_air, input gain, lag
NAMES = ("cable_length_m", "payload_mass_kg", "c_theta", "c_air", "input_gain", "lag_s")
LOWER = np.log([0.1, 0.01, 1e-6, 1e-4, 0.3, 0.005])
UPPER = np.log([10.0, 3.0, 1.0, 3.0, 3.0, 1.0])
OFFSET_BOUND = 5.0  # m/s^2: the window offsets' bound (window_offsets)


def _windows(segments: list[Segment], ts: float, window_s: float):
    n = int(round(window_s / ts))
    out = []
    for s in segments:
        th_s = smooth(s.y[:, 1], 5)
        th_dot = np.gradient(th_s, ts)
        for a in range(1, len(s) - n - 1, n):
            x0 = np.array([s.y[a, 0], s.y[a, 1], th_dot[a], s.u[a - 1, 0]])
            out.append((x0, s.u[a:a + n, 0], s.y[a + 1:a + n + 1]))
    return out


def _simulate_batch(A, B, X0, U):
    """Simulate all windows at once: X0 (w, 4), U (w, n) -> Y (w, n, 2)."""
    w, n = U.shape
    X = X0.copy()
    Y = np.empty((w, n, 2))
    At, bt = A.T, B[:, 0]
    for k in range(n):
        X = X @ At + np.outer(U[:, k], bt)
        Y[:, k] = X[:, :2]
    return Y


def fit_greybox(data: IdData, start: PendulumParams, window_s: float = 10.0, max_nfev: int = 200,
                fit_mass: bool = False, window_offsets: bool = False):
    """Least-squares refinement of ``start``; returns (LinearModel, PendulumParams, info).

    The payload mass stays at the start value (the RLS estimate, or the known mass) unless
    ``fit_mass``: with it free, m_p and l trade off against each other (the swing frequency
    fixes only (m_Q + m_p)/l) and both drift by several per cent. ``window_offsets``: each
    shooting window's input gets an unknown constant offset (m/s^2, a wind's drag), fitted with
    the parameters and dropped from the model."""
    wins = _windows(data.train_full, data.ts, window_s)
    if not wins:
        raise ValueError("too little data for the grey-box windows")
    X0 = np.array([w[0] for w in wins])
    U = np.array([w[1] for w in wins])
    Yt = np.array([w[2] for w in wins])
    scale = data.y_range

    free = [0, 1, 2, 3, 4, 5] if fit_mass else [0, 2, 3, 4, 5]
    n_off = len(wins) if window_offsets else 0

    def params_of(zf):
        z = z0.copy()
        z[free] = zf[:len(free)]
        v = np.exp(z)
        return PendulumParams(start.vehicle_mass_kg, v[1], v[0], v[2], v[3], v[4], v[5])

    def residuals(z):
        A, B, _ = discrete_matrices(params_of(z), data.ts)
        Uw = U + z[len(free):, None] if n_off else U
        Y = _simulate_batch(A, B, X0, Uw)
        return ((Y - Yt) / scale).ravel()

    z0 = np.log([start.cable_length_m, start.payload_mass_kg, max(start.c_theta, 1e-5), max(start.c_air, 1e-3),
                 start.input_gain, max(start.lag_s, 0.05)])
    z0 = np.clip(z0, LOWER + 1e-9, UPPER - 1e-9)
    lo, hi = np.concatenate([LOWER[free], np.full(n_off, -OFFSET_BOUND)]), \
        np.concatenate([UPPER[free], np.full(n_off, OFFSET_BOUND)])
    res = least_squares(residuals, np.concatenate([z0[free], np.zeros(n_off)]), bounds=(lo, hi), x_scale=1.0,
                        max_nfev=max_nfev)
    p = params_of(res.x)
    info = {"cost": float(res.cost), "nfev": int(res.nfev), "windows": len(wins), "success": bool(res.success),
            "fitted": [NAMES[i] for i in free],
            "start": dict(zip(NAMES, np.exp(z0).tolist())),
            **({"window_offsets": res.x[len(free):].tolist()} if n_off else {})}
    model = physical_model(p, data.ts, "greybox", axis=data.axis, u_trim=data.u_trim, y_trim=data.y_trim,
                           params={"fit": info})
    return model, p, info
