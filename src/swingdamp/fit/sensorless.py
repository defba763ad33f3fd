"""Identification without a payload-angle sensor: the cable from the accelerometer (issue 16).

The thrust acts along body z, so the body x and y components of the specific force f (m/s^2,
HIGHRES_IMU) carry only the cable's pull and the vehicle's drag (swing_estimator's equation):

    f_b,xy / g = r * (R^T n)_xy - c' v_b,xy - c'' |v| v_b,xy + b_xy,    r = m_p / m_Q (T ~ m_p g),

with R body -> NED (the attitude), n ~ (theta_N, theta_E, 1) the cable's direction, c' = c /
(m_Q g) and c'' the vehicle's linear (rotor) and quadratic (airframe) drag, b the
accelerometer's bias over g. (Linear drag alone left the quadratic part to r: 1-2 % low even on
the true angles.) The swing angles are unknown, but the pendulum's own dynamics tie them to the
vehicle's measured acceleration a (NED, from the velocity): theta'' + 2 zeta omega theta' +
omega^2 theta = -(omega^2 / g) a (a pivot-driven point pendulum, omega^2 = g / l), so for a
fixed (omega, zeta) each angle is a known forced response plus two free-response constants.

The pendulum restarts every WINDOW_S (20 s) from free constants of its own: a single response
over the whole flight accumulates what the linear, lightly damped model misses (the payload's
quadratic drag damps more at speed than in hover) and the velocity noise near the swing
frequency, and both pulled r 4-11 % low. The specific force is then linear in r, r x (each
window's free constants), c', c'' and b: one least-squares solve per (omega, zeta), the
windows' constants projected out window by window, searched as in
:mod:`swingdamp.fit.swing_mode`. The last solve is corrected for the velocity noise that
survives the projections (:func:`_noise_corrected`). Out come l = g / omega^2 and r (on our
plant's payload grid: l within 1 %, r within 4 %, always low: the tension's dynamic part is not
modelled); the swing angles follow from the static inversion (``ident.accelerometer.cable_angles``
with the fitted r, drags and b), smoothed by loess over 20 samples (the accelerometer's
vibration is broadband; the swing is below 1.5 Hz).

With angles from a sensor the same equation is one linear solve (:func:`calibrate_with_angles`):
the calibration the swing estimator inverts the accelerometer with in flight.

No payload: r stays at the noise floor, and the fit says so (:class:`NoPayload`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from swingdamp.fit.accelerometer import body_to_ned, cable_angles
from swingdamp.fit.physical import G
from swingdamp.fit.signals import IdentificationError
from swingdamp.fit.smoothing import loess
from swingdamp.fit.swing_mode import pendulum_length_m, response_basis
from swingdamp.logs import FlightLog

# m_p / m_Q below this is no payload: the fit's noise floor on our plant's accelerometer is about
# 0.005 with no payload, and the lightest payload the seed flies (0.1 kg under 0.8 kg) is 0.125
NO_PAYLOAD_RATIO = 0.03
SMOOTHING_WINDOW = 20
WINDOW_S = 20.0  # the pendulum restarts from free constants every window (see the module docstring)


class NoPayload(IdentificationError):
    """The accelerometer shows no cable pull: there is no payload to identify."""


@dataclass(frozen=True)
class CableFromImu:
    frequency_hz: float
    damping_ratio: float
    mass_ratio: float  # m_p / m_Q
    drag_per_g: float  # c / (m_Q g), s/m: the vehicle's linear (rotor) drag
    quadratic_drag_per_g: float  # c2 / (m_Q g), s^2/m^2: its quadratic (airframe) drag, on |v| v
    bias: tuple[float, float]  # the body x, y specific-force bias over g
    rms_error: float  # of the fitted f_xy / g
    samples: int  # log rows with the accelerometer and the attitude

    @property
    def cable_length_m(self) -> float:
        return pendulum_length_m(self.frequency_hz)


def _inputs(log: FlightLog) -> dict:
    need = ("f_x", "f_y", "roll", "pitch", "yaw", "v_n", "v_e", "v_d")
    rows = np.ones(len(log), dtype=bool)
    for k in need:
        rows &= np.isfinite(np.asarray(log[k], dtype=float))
    if rows.sum() < 200:
        raise IdentificationError(f"{log.meta.get('source', 'log')}: without swing angles the fit needs the "
                                  f"accelerometer (HIGHRES_IMU: f_x, f_y) and the attitude; only {int(rows.sum())} "
                                  f"samples have them")
    d = {k: np.asarray(log[k], dtype=float) for k in need} | {"ok": rows}
    n = len(rows)
    Rt = np.empty((n, 3, 3))
    for i in range(n):
        Rt[i] = body_to_ned(*(np.nan_to_num(d[k][i]) for k in ("roll", "pitch", "yaw"))).T
    d["Rt"] = Rt
    d["v_b"] = np.einsum("nij,nj->ni", Rt, np.nan_to_num(np.column_stack([d["v_n"], d["v_e"], d["v_d"]])))
    d["a_n"] = np.gradient(np.nan_to_num(d["v_n"]), log.ts)
    d["a_e"] = np.gradient(np.nan_to_num(d["v_e"]), log.ts)
    return d


def _dense(d: dict, ts: float, omega: float, zeta: float) -> tuple[np.ndarray, np.ndarray, list]:
    """(D, y, windows) of the body x and y equations (D: 2 x rows x 5, y: 2 x rows). D's columns:
    r (the forced angle in each window plus the tilt), then :func:`_drag_and_bias`; each window:
    (its log rows with the IMU, its 4 free-response columns times r, x rows stacked over y)."""
    n = len(d["v_n"])
    k = omega * omega / G
    Rt, v_b, ok = d["Rt"], d["v_b"], d["ok"]
    speed = np.linalg.norm(v_b, axis=1)
    th_n, th_e = np.zeros(n), np.zeros(n)
    windows = []
    w = max(int(round(WINDOW_S / ts)), 10)
    for a in range(0, n, w):
        sl = slice(a, min(n, a + w))
        bn = response_basis(d["a_n"][sl], ts, omega, zeta)
        be = response_basis(d["a_e"][sl], ts, omega, zeta)
        th_n[sl], th_e[sl] = k * bn[:, 0], k * be[:, 0]
        free = [np.column_stack([Rt[sl, row, 0] * bn[:, 2], Rt[sl, row, 0] * bn[:, 3], Rt[sl, row, 1] * be[:, 2],
                                 Rt[sl, row, 1] * be[:, 3]])[ok[sl]] for row in (0, 1)]
        windows.append((np.arange(sl.start, sl.stop)[ok[sl]], np.vstack(free)))
    cols = []
    for row in (0, 1):
        r_col = Rt[:, row, 0] * th_n + Rt[:, row, 1] * th_e + Rt[:, row, 2]
        cols.append(np.column_stack([r_col, _drag_and_bias(v_b, speed, row)]))
    return np.stack(cols), np.stack([d["f_x"] / G, d["f_y"] / G]), windows


def _drag_and_bias(v_b: np.ndarray, speed: np.ndarray, row: int) -> np.ndarray:
    """The columns of c', c'', b_x, b_y in the body ``row`` (0: x, 1: y) equation."""
    n = len(speed)
    return np.column_stack([-v_b[:, row], -speed * v_b[:, row], np.full(n, float(row == 0)),
                            np.full(n, float(row == 1))])


def _projected(d: dict, ts: float, omega: float, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """(D~, y~): the dense columns and the specific force with each window's free response
    projected out (Frisch-Waugh: the window's 4 columns are a small least-squares problem of
    their own, so the whole fit costs one pass over the log)."""
    D, y, windows = _dense(d, ts, omega, zeta)
    out_D, out_y = [], []
    for rows, F in windows:
        if len(rows) < 8:
            continue
        Dw = np.vstack([D[0, rows], D[1, rows]])
        yw = np.concatenate([y[0, rows], y[1, rows]])
        Q, _ = np.linalg.qr(F)
        out_D.append(Dw - Q @ (Q.T @ Dw))
        out_y.append(yw - Q @ (Q.T @ yw))
    return np.vstack(out_D), np.concatenate(out_y)


def _cost(d, ts, omega, zeta):
    X, y = _projected(d, ts, omega, zeta)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = X @ coef - y
    return float(r @ r), coef, len(y)


def _noise_corrected(d: dict, ts: float, omega: float, zeta: float, draws: int = 8) -> np.ndarray:
    """The coefficients with the velocity noise's share taken out of the forced column.

    The acceleration is the measured velocity's derivative, so the velocity's white noise
    (sigma_v, from its second differences: var(d2 v) = 6 sigma_v^2 where the motion's own second
    difference is negligible at Ts) enters the forced response, and the lightly damped pendulum
    accumulates what lies near its frequency: an errors-in-variables bias that pulls r low.
    Corrected least squares on the r column after the other columns are partialled out: its
    energy minus the noise's expected share of it, measured by running velocity noise of that
    sigma (seeded, ``draws`` times) through the same columns and projections."""
    X, y = _projected(d, ts, omega, zeta)
    others = X[:, 1:]
    part = lambda c: c - others @ np.linalg.lstsq(others, c, rcond=None)[0]  # noqa: E731
    x_r, y_r = part(X[:, 0]), part(y)
    v = np.concatenate([np.diff(np.nan_to_num(d[k][d["ok"]]), 2) for k in ("v_n", "v_e")])
    sigma_v = float(np.std(v) / math.sqrt(6.0))
    rng = np.random.default_rng(16)
    n = len(d["v_n"])
    quiet = dict(d, Rt=d["Rt"].copy(), v_b=np.zeros_like(d["v_b"]))
    quiet["Rt"][:, :, 2] = 0.0  # the tilt carries no velocity noise
    noise = 0.0
    for _ in range(draws):
        quiet["a_n"] = np.gradient(sigma_v * rng.standard_normal(n), ts)
        quiet["a_e"] = np.gradient(sigma_v * rng.standard_normal(n), ts)
        Xn, _ = _projected(quiet, ts, omega, zeta)
        e = part(Xn[:, 0])
        noise += float(e @ e) / draws
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    coef[0] = float(x_r @ y_r) / max(float(x_r @ x_r) - noise, 0.5 * float(x_r @ x_r))
    return coef


def fit_cable_from_imu(log: FlightLog, band_hz=(0.2, 1.5), d: dict | None = None) -> CableFromImu:
    """The cable's swing frequency and m_p / m_Q from the accelerometer alone; :class:`NoPayload`
    when there is no cable pull. ``d``: the log's inputs if already read (:func:`_inputs`)."""
    d = _inputs(log) if d is None else d
    ts = log.ts
    best = None
    for f in np.linspace(band_hz[0], band_hz[1], 40):
        cost, coef, _ = _cost(d, ts, 2 * math.pi * f, 0.02)
        if best is None or cost < best[0]:
            best = (cost, f)
    res = minimize(lambda x: _cost(d, ts, 2 * math.pi * x[0], x[1])[0], x0=[best[1], 0.02], method="L-BFGS-B",
                   bounds=[band_hz, (0.0, 0.5)])
    f, zeta = float(res.x[0]), float(res.x[1])
    cost, _, n = _cost(d, ts, 2 * math.pi * f, zeta)
    coef = _noise_corrected(d, ts, 2 * math.pi * f, zeta)
    out = CableFromImu(f, zeta, float(coef[0]), float(coef[1]), float(coef[2]), (float(coef[3]), float(coef[4])),
                       math.sqrt(cost / n), int(d["ok"].sum()))
    if out.mass_ratio < NO_PAYLOAD_RATIO:
        raise NoPayload(f"{log.meta.get('source', 'log')}: no payload found: the accelerometer shows no cable pull "
                        f"(m_p / m_Q = {out.mass_ratio:.3f} from the IMU, below {NO_PAYLOAD_RATIO}); "
                        f"there is no swing to identify or damp")
    return out


def calibrate_with_angles(log: FlightLog, d: dict | None = None) -> dict | None:
    """The same equation on a log that has swing angles (a sensor's): one linear solve for r,
    the drag and the bias, the accelerometer's calibration the swing estimator inverts with (a
    cross-check of the mass ratio, too). None without the accelerometer or the angles."""
    try:
        d = _inputs(log) if d is None else d
    except IdentificationError:
        return None
    tn, te = (np.asarray(log[k], dtype=float) for k in ("theta_n", "theta_e"))
    ok = d["ok"] & np.isfinite(tn) & np.isfinite(te)
    if ok.sum() < 200:
        return None
    tan_n, tan_e = np.tan(tn[ok]), np.tan(te[ok])
    norm = np.sqrt(1.0 + tan_n ** 2 + tan_e ** 2)
    n = np.column_stack([tan_n, tan_e, np.ones_like(tan_n)]) / norm[:, None]  # the cable's unit vector, NED
    Rt, v_b = d["Rt"][ok], d["v_b"][ok]
    cable_b = np.einsum("nij,nj->ni", Rt, n)
    speed = np.linalg.norm(v_b, axis=1)
    rows = [np.column_stack([cable_b[:, i], _drag_and_bias(v_b, speed, i)]) for i in (0, 1)]
    X = np.vstack(rows)
    y = np.concatenate([d["f_x"][ok] / G, d["f_y"][ok] / G])
    c, *_ = np.linalg.lstsq(X, y, rcond=None)
    return {"mass_ratio": float(c[0]), "drag_per_g": float(c[1]), "quadratic_drag_per_g": float(c[2]),
            "bias": [float(c[3]), float(c[4])], "samples": int(ok.sum()), "from": "swing angles"}


def calibration_of(cable: CableFromImu) -> dict:
    """The accelerometer's calibration (as :func:`calibrate_with_angles` gives it) of a fit
    without angles."""
    return {"mass_ratio": cable.mass_ratio, "drag_per_g": cable.drag_per_g,
            "quadratic_drag_per_g": cable.quadratic_drag_per_g, "bias": list(cable.bias), "samples": cable.samples,
            "from": "the accelerometer alone"}


def estimated_angles(log: FlightLog, cable: CableFromImu, d: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(theta_N, theta_E) in rad per row: the static inversion of each accelerometer sample with
    the fitted ratio, drag and bias, loess-smoothed; NaN where the IMU or attitude is missing."""
    d = _inputs(log) if d is None else d
    scale = 1.0 / (cable.mass_ratio * G)
    drag, quadratic = cable.drag_per_g * G, cable.quadratic_drag_per_g * G
    n = len(d["v_n"])
    th = np.full((n, 2), np.nan)
    for i in np.flatnonzero(d["ok"]):
        f = (d["f_x"][i] - cable.bias[0] * G, d["f_y"][i] - cable.bias[1] * G, 0.0)
        th[i] = cable_angles(f, (d["roll"][i], d["pitch"][i], d["yaw"][i]), (d["v_n"][i], d["v_e"][i], d["v_d"][i]),
                             (scale, scale), (drag, drag), (quadratic, quadratic))
    ok = d["ok"]
    th[ok] = loess(th[ok], SMOOTHING_WINDOW, reach_beyond=1.0)  # the window it was tuned with (every sample counts)
    return th[:, 0], th[:, 1]


def with_estimated_angles(log: FlightLog) -> tuple[FlightLog, CableFromImu]:
    """The log with its swing angles estimated from the IMU (and the fit that gave them)."""
    d = _inputs(log)
    cable = fit_cable_from_imu(log, d=d)
    th_n, th_e = estimated_angles(log, cable, d)
    data = dict(log.data)
    data["theta_n"], data["theta_e"] = th_n, th_e
    meta = dict(log.meta)
    meta["swing_angles"] = "estimated from the accelerometer (swingdamp.fit.sensorless)"
    return FlightLog(data, meta), cable


def has_swing_angles(log: FlightLog, axis: str) -> bool:
    theta = np.asarray(log["theta_n" if axis == "N" else "theta_e"], dtype=float)
    return bool(np.isfinite(theta).mean() > 0.5)
