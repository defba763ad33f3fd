"""White box: RLS total-mass estimate and FFT cable-length estimate (the thesis's estimators).

RLS (with forgetting): vertical force balance F_z = m (g - a_D), F_z = thrust * T_max * cos(roll)
cos(pitch), a_D from the differentiated vertical velocity. FFT: the swing frequency f is the
spectral peak of theta inside the band of plausible cable lengths, and
l = ((m_Q + m_p)/m_Q) g / (2 pi f)^2.
"""

from __future__ import annotations

import math

import numpy as np

from swingdamp.fit.physical import G, Airframe, PendulumParams, continuous_matrices, physical_model
from swingdamp.fit.signals import IdData, IdentificationError, Segment, smooth


def rls_total_mass(segments: list[Segment], ts: float, airframe: Airframe, forgetting: float = 0.999,
                   m0: float | None = None) -> tuple[float, np.ndarray]:
    """(final estimate of the total mass in kg, its history)."""
    m = m0 if m0 is not None else airframe.mass_kg
    P = 1.0
    hist = []
    for s in segments:
        if not np.isfinite(s.thrust).all():
            raise IdentificationError(f"{s.source or 'log'}: no thrust in the log: the RLS mass estimate needs "
                                      f"the autopilot's thrust (give the payload mass instead)")
        a_d = np.gradient(smooth(s.v_d, 9), ts)
        fz = s.thrust * airframe.max_thrust_n * s.tilt_cos
        phi = G - a_d
        for y, x in zip(fz, phi):
            k = P * x / (forgetting + x * P * x)
            m += k * (y - x * m)
            P = (P - k * x * P) / forgetting
            hist.append(m)
    return float(m), np.array(hist)


MASS_DISAGREEMENT = 0.10  # a configured vehicle mass this far (relative) from the flight's is reported


def coupling_mass_ratio(segments: list[Segment], ts: float, window: int = 9) -> tuple[float, float] | None:
    """(r = m_p / m_Q, its standard error) from the swing's pull on the vehicle, or None without
    the attitude in the log.

    Horizontally on the axis, m_Q a = T sin(phi) + T_c sin(theta) - drag, with the thrust T
    carrying the weight of both (T cos(phi) ~ (m_Q + m_p) g) and the cable tension
    T_c ~ m_p g; so a - g tan(phi) = r g (tan(phi) + sin(theta)) - (c/m_Q) v + const. The
    acceleration is the derivative of the velocity, every signal smoothed by the same
    ``window``-sample moving average (a linear filter keeps the linear relation); least squares
    over the segments. No thrust model and no configured mass enter it."""
    rows, ys = [], []
    for s in segments:
        if len(s) < 4 * window or not np.isfinite(s.tilt_tan).all():
            return None
        v = smooth(s.y[:, 0], window)
        a = np.gradient(v, ts)
        tan = smooth(s.tilt_tan, window)
        th = smooth(s.y[:, 1], window)
        k = slice(window, len(s) - window)
        ys.append((a - G * tan)[k])
        rows.append(np.column_stack([G * (tan + np.sin(th)), v, np.ones_like(v)])[k])
    X, y = np.concatenate(rows), np.concatenate(ys)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    cov = np.linalg.inv(X.T @ X) * (resid @ resid) / max(len(y) - X.shape[1], 1)
    return float(coef[0]), float(math.sqrt(cov[0, 0]))


def swing_spectrum(segments: list[Segment], ts: float, derivative: int = 2,
                   nfft: int = 1 << 16) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies in Hz, power) of the swing angle's ``derivative``-th difference, Hann-windowed,
    summed over the segments: the spectrum the FFT length estimate reads its peak from."""
    spectra = []
    for s in segments:
        th = np.diff(s.y[:, 1], n=derivative) if derivative else s.y[:, 1]
        th = th - th.mean()
        spectra.append(np.abs(np.fft.rfft(th * np.hanning(len(th)), n=nfft)) ** 2)
    return np.fft.rfftfreq(nfft, ts), np.sum(spectra, axis=0)


MODE_MIN_POWER = 0.2  # a spectral peak with this share of the largest one's power is a swing mode
MODE_SEPARATION = 1.6  # peaks closer in frequency than this ratio are one mode (leakage; the closed loop
# splits a single pendulum's peak by up to 1.4: S5, 0.1 kg on 2 m; S4's two modes are 1.9 apart)


def swing_modes(segments: list[Segment], ts: float, f_band: tuple[float, float], derivative: int = 2,
                smooth_hz: float = 0.025) -> list[tuple[float, float]]:
    """The swing's modes inside ``f_band``: (frequency in Hz, power relative to the strongest),
    lowest frequency first. Peaks of the (whitened, ``smooth_hz``-smoothed) spectrum with at
    least MODE_MIN_POWER of the largest; peaks within MODE_SEPARATION of a stronger one are the
    same mode. A single pendulum has one; a double pendulum two (S4: 0.58 and 1.12 Hz)."""
    from scipy.signal import find_peaks

    freqs, power = swing_spectrum(segments, ts, derivative)
    band = (freqs >= f_band[0]) & (freqs <= f_band[1])
    if not band.any():
        raise IdentificationError("the frequency band of plausible cable lengths is empty at this Ts")
    fb = freqs[band]
    w = max(1, int(round(smooth_hz / (freqs[1] - freqs[0]))))
    pb = np.convolve(power, np.ones(w) / w, mode="same")[band]
    idx, _ = find_peaks(pb)
    if not len(idx):
        idx = np.array([int(np.argmax(pb))])
    top = pb[idx].max()
    strong = sorted((i for i in idx if pb[i] >= MODE_MIN_POWER * top), key=lambda i: -pb[i])
    modes: list[int] = []
    for i in strong:
        if all(max(fb[i], fb[j]) / min(fb[i], fb[j]) >= MODE_SEPARATION for j in modes):
            modes.append(i)
    return sorted((float(fb[i]), float(pb[i] / top)) for i in modes)


def swing_frequency(segments: list[Segment], ts: float, f_band: tuple[float, float], derivative: int = 2,
                    mode: int = 0) -> float:
    """A swing mode's frequency (Hz), the first by default (``mode`` indexes :func:`swing_modes`,
    -1 the highest): the peak, within ``f_band``, of the spectrum of the swing angle's
    ``derivative``-th difference, near that mode.
    Differencing twice whitens the step excitation (whose spectrum falls as 1/f^2), which
    otherwise drags the peak of theta's own spectrum below the resonance; it also favours a
    double pendulum's second mode, which is why the mode is chosen first: the first mode is the
    one that carries the payload's motion."""
    modes = swing_modes(segments, ts, f_band, derivative)
    first = modes[mode if -len(modes) <= mode < len(modes) else 0][0]
    lo, hi = max(f_band[0], first / 1.15), min(f_band[1], first * 1.15)
    freqs, power = swing_spectrum(segments, ts, derivative)
    band = (freqs >= lo) & (freqs <= hi)
    idx = np.where(band)[0]
    i = idx[np.argmax(power[idx])]
    if 0 < i < len(power) - 1:  # parabolic interpolation of the log power
        a, b, c = np.log(power[i - 1:i + 2] + 1e-300)
        shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
        return float(freqs[i] + shift * (freqs[1] - freqs[0]))
    return float(freqs[i])


def length_from_frequency(f_hz: float, mq: float, mp: float) -> float:
    """The thesis's FFT length: l = ((m_Q + m_p)/m_Q) g / (2 pi f)^2 (the free vehicle's swing)."""
    return ((mq + mp) / mq) * G / (2 * math.pi * f_hz) ** 2


def closed_loop_swing_frequency(l: float, mq: float, mp: float, gains: tuple[float, float, float],
                                c_air: float = 0.0, c_theta: float = 0.0, lag_s: float = 0.09) -> float:
    """Damped frequency (Hz) of the pendulum mode when PX4's velocity PID (P, I, D; D on the
    measured acceleration) flies the planar model at a constant velocity setpoint, the thrust
    vector following the acceleration setpoint with a first-order lag (the attitude loop)."""
    return closed_loop_swing_mode(l, mq, mp, gains, c_air, c_theta, lag_s)[0]


def closed_loop_swing_mode(l: float, mq: float, mp: float, gains: tuple[float, float, float],
                           c_air: float = 0.0, c_theta: float = 0.0, lag_s: float = 0.09) -> tuple[float, float]:
    """(damped frequency in Hz, damping ratio) of the pendulum mode under PX4's velocity PID,
    as in :func:`closed_loop_swing_frequency`."""
    P, I, D = gains
    r = mp / mq
    Ac, _ = continuous_matrices(PendulumParams(mq, mp, l, c_theta, c_air))
    # states [v, theta, theta_dot, z = integral of the velocity error, a_f]
    vdot = np.zeros(5)
    vdot[:3] = Ac[0]
    vdot[4] = 1 + r  # F / m_Q = (1 + r) a_f
    a_sp = -D * vdot
    a_sp[0] -= P
    a_sp[3] += I
    A = np.zeros((5, 5))
    A[0] = vdot
    A[1, 2] = 1.0
    A[2, :3] = Ac[2]
    A[2, 4] = -(1 + r) / l
    A[3, 0] = -1.0
    A[4] = a_sp / lag_s
    A[4, 4] -= 1.0 / lag_s
    lam = np.linalg.eigvals(A)
    mode = lam[np.argmax(np.abs(lam.imag))]
    return float(abs(mode.imag) / (2 * math.pi)), float(-mode.real / abs(mode))


def length_from_closed_loop_frequency(f_hz: float, mq: float, mp: float, gains: tuple[float, float, float],
                                      band: tuple[float, float] = (0.05, 20.0)) -> float:
    """Invert :func:`closed_loop_swing_frequency` for l (the FFT estimate without the closed-loop bias)."""
    from scipy.optimize import brentq
    g = lambda l: closed_loop_swing_frequency(l, mq, mp, gains) - f_hz
    lo, hi = band
    if g(lo) * g(hi) > 0:
        raise IdentificationError(f"no cable length in {band} m swings at {f_hz:.3f} Hz under this velocity loop")
    return float(brentq(g, lo, hi, xtol=1e-6))


def whitebox_params(data: IdData, airframe: Airframe = Airframe(), payload_mass_kg: float | None = None,
                    length_band_m: tuple[float, float] = (0.2, 5.0),
                    velocity_gains: tuple[float, float, float] | None = None,
                    mode: int = 0, mass_ratio: float | None = None) -> tuple[PendulumParams, dict]:
    """RLS mass (unless ``payload_mass_kg`` is given) and FFT length -> PendulumParams.

    ``mass_ratio``: m_p / m_Q measured elsewhere (the accelerometer's, when the logs have no
    swing angles: the coupling regression on angles estimated from that same accelerometer
    would only return it attenuated by the estimate's noise); otherwise the swing's pull on the
    vehicle (:func:`coupling_mass_ratio`).

    With the autopilot's velocity gains (P, I, D) of the identification flight known, the FFT
    frequency is inverted through the closed loop of the planar model and PX4's velocity PID;
    without them, the thesis's free-vehicle formula is used (biased high under a tight loop)."""
    segs = data.train_full
    info = {"configured_vehicle_mass_kg": airframe.mass_kg}
    if mass_ratio is not None:
        ratio = (float(mass_ratio), math.nan)
        info["mass_ratio"], info["mass_ratio_source"] = ratio[0], "the accelerometer"
    else:
        ratio = coupling_mass_ratio(segs, data.ts)
        if ratio is not None:
            info["mass_ratio"], info["mass_ratio_stderr"] = ratio
    mq = airframe.mass_kg
    if payload_mass_kg is None:
        total, _ = rls_total_mass(segs, data.ts, airframe)
        info["rls_total_mass_kg"] = total
        if ratio is not None:  # both masses from the flight: m_Q = M / (1 + r), m_p = M r / (1 + r)
            mq = total / (1.0 + ratio[0])
        mp = total - mq
        if not 0.0 < mp < 5.0:
            raise IdentificationError(f"the RLS total mass {total:.3f} kg leaves an implausible payload mass "
                                      f"{mp:.3f} kg (is the airframe's mass {airframe.mass_kg} kg right?)")
    else:
        mp = float(payload_mass_kg)
        info["payload_mass_given"] = True
        if ratio is not None and ratio[0] > 0.01:
            mq = mp / ratio[0]
    info["vehicle_mass_kg"] = mq
    if abs(mq - airframe.mass_kg) > MASS_DISAGREEMENT * airframe.mass_kg:
        info["warning"] = (f"the flight shows a vehicle mass of {mq:.3f} kg, not the configured {airframe.mass_kg:g} kg "
                           f"(payload mass {mp:.3f} kg): the models use the flight's")
    f_of = lambda l: math.sqrt(G * (mq + mp) / (mq * l)) / (2 * math.pi)
    band = (f_of(length_band_m[1]), f_of(length_band_m[0]))
    f = swing_frequency(segs, data.ts, band, mode=mode)
    info["swing_frequency_hz"] = f
    modes = swing_modes(segs, data.ts, band)
    if len(modes) > 1:
        info["swing_modes_hz"] = [m[0] for m in modes]
        info["mode_warning"] = (f"the swing has {len(modes)} modes ({', '.join(f'{m[0]:.2f}' for m in modes)} Hz; a "
                                f"double pendulum?): the grey box models the first, the LQR is designed on the highest "
                                f"(which then damps both)")
    info["fft_length_free_formula_m"] = length_from_frequency(f, mq, mp)
    if velocity_gains is not None:
        l = length_from_closed_loop_frequency(f, mq, mp, velocity_gains)
        info["velocity_gains"] = list(velocity_gains)
    else:
        l = info["fft_length_free_formula_m"]
    return PendulumParams(mq, mp, l, airframe.c_theta, airframe.c_air), info


def fit_whitebox(data: IdData, airframe: Airframe = Airframe(), payload_mass_kg: float | None = None,
                 velocity_gains: tuple[float, float, float] | None = None, mode: int = 0,
                 mass_ratio: float | None = None):
    """The white-box model of swing mode ``mode`` (the first by default)."""
    p, info = whitebox_params(data, airframe, payload_mass_kg, velocity_gains=velocity_gains, mode=mode,
                              mass_ratio=mass_ratio)
    model = physical_model(p, data.ts, "whitebox", axis=data.axis, u_trim=data.u_trim, y_trim=data.y_trim,
                           params={"estimates": info})
    return model, p
