"""The payload's swing mode (frequency, damping ratio) measured from a flight, the same way for a
real flight and for the plant's replay of it (benchmarks/sim_to_real.py).

The pendulum driven by the vehicle's horizontal acceleration a (m/s^2, from the measured
velocity), small angles:

    theta'' + 2 zeta omega theta' + omega^2 theta = -k a,   k = 1 / l for a point mass,

plus a constant sensor bias b. For a fixed (omega, zeta) the response is linear in k, b and the
two constants of the free response, so they come from one linear least-squares solve (variable
projection) and only (omega, zeta) are searched: a grid, then a bounded refinement. An output
error fit: the model runs over the whole record from the measured acceleration alone, so noise
on theta does not bias the damping (an equation-error ARX on the same data gave zeta 0.4-0.8).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.signal import cont2discrete, lfilter

from swingdamp.fit.physical import G


@dataclass(frozen=True)
class SwingMode:
    frequency_hz: float  # undamped natural frequency of the swing
    damping_ratio: float
    gain: float  # k (1/m): theta'' per unit of -a
    bias_rad: float
    rms_error_rad: float  # of the fitted response against the measured swing


def pendulum_length_m(frequency_hz: float) -> float:
    """g / omega^2: the point-mass pendulum swinging at this frequency with its pivot accelerated."""
    return G / (2 * math.pi * frequency_hz) ** 2


@functools.lru_cache(maxsize=256)
def _swing_filter(ts: float, omega: float, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """The zero-order-hold discretisation (numerator, denominator) of -1 / (s^2 + 2 zeta omega s
    + omega^2) at ts; once per (omega, zeta): the sensorless fit asks for it in every window."""
    b, d, _ = cont2discrete(([-1.0], [1.0, 2 * zeta * omega, omega * omega]), ts, method="zoh")
    b, d = np.ravel(b), np.ravel(d)
    b.flags.writeable = d.flags.writeable = False  # shared by every caller
    return b, d


def response_basis(a: np.ndarray, ts: float, omega: float, zeta: float) -> np.ndarray:
    """Columns: the response of theta'' + 2 zeta omega theta' + omega^2 theta = -a (zero start),
    a constant, and the free response's two components (exp(-zeta omega t) cos / sin)."""
    b, d = _swing_filter(ts, omega, zeta)
    forced = lfilter(b, d, a)
    t = np.arange(len(a)) * ts
    wd = omega * math.sqrt(max(1.0 - zeta * zeta, 1e-9))
    env = np.exp(-zeta * omega * t)
    return np.column_stack([forced, np.ones(len(a)), env * np.cos(wd * t), env * np.sin(wd * t)])


def _solve(theta, a, ts, omega, zeta, ok):
    X = response_basis(a, ts, omega, zeta)
    coef, *_ = np.linalg.lstsq(X[ok], theta[ok], rcond=None)
    r = X[ok] @ coef - theta[ok]
    return float(r @ r), coef


def fit_swing_mode(theta: np.ndarray, v: np.ndarray, ts: float, band_hz=(0.2, 1.5)) -> SwingMode:
    """The swing mode of theta (rad) driven by d(v)/dt (v in m/s), on a Ts grid (NaN allowed in
    theta: left out of the fit; NaN in v: its acceleration taken as 0)."""
    theta = np.asarray(theta, dtype=float)
    a = np.nan_to_num(np.gradient(np.nan_to_num(np.asarray(v, dtype=float)), ts))
    ok = np.isfinite(theta)
    if ok.sum() < 100:
        raise ValueError("fewer than 100 swing samples: too short to measure a swing mode")
    th = np.where(ok, theta, 0.0)
    best = None
    for f in np.linspace(band_hz[0], band_hz[1], 60):
        for zeta in (0.005, 0.02, 0.05, 0.1, 0.2):
            cost, _ = _solve(th, a, ts, 2 * math.pi * f, zeta, ok)
            if best is None or cost < best[0]:
                best = (cost, f, zeta)
    res = minimize(lambda x: _solve(th, a, ts, 2 * math.pi * x[0], x[1], ok)[0], x0=[best[1], best[2]],
                   method="L-BFGS-B", bounds=[band_hz, (0.0, 0.9)])
    f, zeta = float(res.x[0]), float(res.x[1])
    cost, coef = _solve(th, a, ts, 2 * math.pi * f, zeta, ok)
    return SwingMode(f, zeta, float(coef[0]), float(coef[1]), math.sqrt(cost / ok.sum()))


def axis_coupling(theta_n: np.ndarray, theta_e: np.ndarray, v_n: np.ndarray, v_e: np.ndarray, ts: float,
                  mode: SwingMode) -> np.ndarray:
    """K (2, 2): each swing angle (rows theta_N, theta_E, rad) as the pendulum's response (at the
    mode's frequency and damping) to both axes' accelerations (columns a_N, a_E, from v in m/s),
    one least-squares solve per row with a bias and the free response. A right frame and sign give
    K ~ diag(k, k) with k > 0 (the gain of fit_swing_mode); a sensor frame rotated by psi from
    NED gives K ~ k [[cos psi, -sin psi], [sin psi, cos psi]], so -atan(K_NE / K_NN) and
    atan(K_EN / K_EE) are psi as each row sees it, and K_EE / K_NN the scale asymmetry."""
    w = 2 * math.pi * mode.frequency_hz
    a = [np.nan_to_num(np.gradient(np.nan_to_num(np.asarray(v, dtype=float)), ts)) for v in (v_n, v_e)]
    forced = [response_basis(x, ts, w, mode.damping_ratio) for x in a]
    K = np.zeros((2, 2))
    for i, theta in enumerate((theta_n, theta_e)):
        theta = np.asarray(theta, dtype=float)
        ok = np.isfinite(theta)
        X = np.column_stack([forced[0][:, 0], forced[1][:, 0], forced[0][:, 1:]])
        coef, *_ = np.linalg.lstsq(X[ok], theta[ok], rcond=None)
        K[i] = coef[:2]
    return K
