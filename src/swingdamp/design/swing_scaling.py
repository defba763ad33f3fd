"""Controller weights carried from the payload they were tuned on to the payload flown.

The seed tuned the LQR's Q, R and the MPC's weights on one payload (m_p 0.2 kg, l 1 m under the
0.8 kg Honeybee: swing 0.56 Hz, ``defaults.REFERENCE_SWING_HZ``, plan key
``damping.reference_swing_hz``). With the same weights on every payload the velocity loop has the
same speed in seconds, so in swing periods a short cable is slow (a 0.5 m cable took 2.0-2.2
periods) and a long one fast.

Time in units of the swing, t' = omega t, with velocities in units of g / omega and the
acceleration in units of g: the cost integral keeps its shape when each weight scales with the
power of omega its state carries. With r = f / f_ref (the swing frequency over the reference's):

- LQR on [integral of the v error, v, theta, theta_dot] (squared weights):
  Q' = [q_int r^4, q_v r^2, q_theta, q_theta_dot / r^2], R unchanged.
- MPC (weights on the un-squared errors, summed per tick): w_v' = w_v r, w_theta' = w_theta,
  w_theta_dot' = w_theta_dot / r, w_u' = w_u, w_du' = w_du / r (du per tick ~ Ts da/dt).

Measured on the payload grid (benchmarks/payload_grid.py): 0.3 kg on 0.5 m from 2.04 (LQR) and
2.09 (MPC) periods to 1.6 and 1.45 with the same overshoot.
"""

from __future__ import annotations

import math

import numpy as np


def ratio(swing_hz: float | None, reference_hz: float | None) -> float:
    """f / f_ref, or 1 (no rescaling) when either is missing or 0."""
    if not reference_hz or not swing_hz or not (swing_hz > 0.0 and math.isfinite(swing_hz)):
        return 1.0
    return float(swing_hz) / float(reference_hz)


def lqr_weights(Q, r: float) -> tuple[float, float, float, float]:
    """The LQR's Q = [integral, v, theta, theta_dot] at the frequency ratio ``r``."""
    q_i, q_v, q_th, q_thd = (float(q) for q in Q)
    return (q_i * r ** 4, q_v * r ** 2, q_th, q_thd / r ** 2)


def mpc_weights(w_y, w_du: float, r: float) -> tuple[tuple[float, float, float], float]:
    """The MPC's (w_y on [v, theta, theta_dot], w_du) at the frequency ratio ``r``."""
    w_v, w_th, w_thd = (float(w) for w in w_y)
    return (w_v * r, w_th, w_thd / r), float(w_du) / r


def delay_model_swing_hz(A: np.ndarray, ts: float, band_hz: tuple[float, float] = (0.1, 5.0)) -> float | None:
    """The swing frequency (Hz) a delay model carries: the least damped complex pole pair of its
    discrete A with a frequency inside ``band_hz``; None if it has none."""
    best = None
    for z in np.linalg.eigvals(np.asarray(A, dtype=float)):
        if abs(z.imag) < 1e-9 or z.imag < 0 or abs(z) < 1e-12:
            continue
        s = np.log(z) / ts
        f = abs(s.imag) / (2 * math.pi)
        if band_hz[0] <= f <= band_hz[1] and (best is None or abs(z) > best[0]):
            best = (abs(z), abs(s) / (2 * math.pi))
    return None if best is None else float(best[1])
