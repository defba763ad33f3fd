"""Step-response and swing figures of merit (DESIGN.md section 8), from arrays on the Ts grid.

The velocity figures measure the controller, not the sensor's noise (issue 26): an excursion
from the 2 % settling band counts only past ``NOISE_K`` standard deviations of the noise on the
averaged velocity, that noise estimated from the log itself at rest before the step
(:func:`white_noise_sigma`), and the overshoot is read on the same average (:func:`step_metrics`
states the rule). Without noise the widening vanishes and the figures are those of the plain
2 % band."""

from __future__ import annotations

import math

import numpy as np

from swingdamp.frames import along
from swingdamp.logs import median_interval
from swingdamp.settling import SWING_BAND_RAD, VELOCITY_BAND

VELOCITY_AVERAGE_S = 0.3  # the moving average the velocity figures are read on (s)
SWING_AVERAGE_S = 0.15  # the moving average the swing settling is read on (s)
# the velocity band is widened by this many sigma of the averaged velocity's noise: a velocity
# held within 2 % of the step then reads settled unless its noise goes past 3 sigma, where with
# the plain band (0.02 m/s on a 1 m/s step, 3.0 sigma of the plant's 0.02 m/s noise after the
# 0.3 s average) a velocity held exactly on its reference left it after 1.5 s in 42 % of 20 s windows
NOISE_K = 3.0
NOISE_WINDOW_S = 3.0  # the rest before a step over which the velocity's noise is estimated (s)
MIN_NOISE_SAMPLES = 10  # fewer samples before the step: the noise is estimated on the step's tail
# an estimate below this is no noise (m/s): a smooth hover's second differences read up to about
# 1.2e-4 m/s noise-free (the payload grid's PID hovers), and no velocity estimate is this quiet
# (the plant's 0.02 m/s, PX4's EKF a few cm/s); without the floor a noise-free velocity grazing
# the band's edge by 2e-5 m/s (PID on 0.2 kg, 2 m) read 11.4 s instead of 13.5 s
NOISE_FLOOR_MPS = 1e-3


def white_noise_sigma(x: np.ndarray) -> float:
    """Standard deviation of the white noise on a signal sampled on a uniform grid, from its second
    differences: for white noise of sigma s, x[k+1] - 2 x[k] + x[k-1] has variance 6 s^2, while
    a smooth motion contributes only its curvature times Ts^2 (at rest, a hover's wander, about
    1e-4 m/s). Robust: 1.4826 x the median absolute deviation, so a single outlier does not widen
    it. Noise that is not white (a real EKF's filtered velocity) is underestimated, which only
    narrows the widening (the figure is then as strict as the plain band). 0 for fewer than 5
    finite samples.

    Parameters
    ----------
    x : (n,) array, the signal's samples (NaN ignored, as gaps)."""
    x = np.asarray(x, dtype=float)
    d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
    d2 = d2[np.isfinite(d2)]
    if len(d2) < 3:
        return 0.0
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def moving_average(x: np.ndarray, w: int) -> np.ndarray:
    """The ``w``-sample moving average of ``x``, centred (``np.convolve``'s "same"; the first and
    last ``w // 2`` samples average over zeros beyond the ends: callers leave them out)."""
    return np.convolve(x, np.ones(w) / w, mode="same") if len(x) > w else np.asarray(x, dtype=float)


def step_metrics(t: np.ndarray, v: np.ndarray, theta: np.ndarray, a: np.ndarray, t_step: float, v0: float,
                 v1: float, t_end: float, swing_period_s: float | None = None, compute_s: np.ndarray | None = None,
                 tail_s: float = 2.0, t_star_s: float | None = None) -> dict:
    """Figures of one velocity step from v0 to v1 at t_step, held until t_end.

    ``t`` (s), ``v`` (m/s), ``theta`` (rad) and ``a`` (m/s^2) are (n,) arrays on the Ts grid,
    which may start before ``t_step``: the samples of the ``NOISE_WINDOW_S`` before it are the
    rest the velocity's noise is estimated on.

    Velocity (one rule for every controller and for real flights): v is read on its
    ``VELOCITY_AVERAGE_S`` (0.3 s) moving average. An excursion counts only past the 2 % band
    widened by ``NOISE_K`` (3) sigma of that average's noise,
    ``|v - v1| > 0.02 |v1 - v0| + 3 sigma_v / sqrt(w)`` (``settling_band_mps``), sigma_v the
    white noise on the raw velocity estimated from the log itself (:func:`white_noise_sigma`
    over the rest before the step; over the step's last ``tail_s`` when the log starts at the
    step; never the simulator's setting; 0 under ``NOISE_FLOOR_MPS``), w the average's length in samples; the settling time
    is the first sample back inside the plain 2 % band after the last such excursion (inf if
    none). So a velocity held within 2 % reads settled unless its noise goes past 3 sigma, and
    excursions less than 3 sigma past the band (0.019 m/s with the plant's 0.02 m/s of noise)
    are not resolved. The overshoot is the peak of the same average
    past v1 (``overshoot``; the raw samples' peak, which the noise alone lifts by about 3 sigma_v,
    is kept as ``overshoot_raw``). A noise-free velocity's sigma_v reads 1e-9 to 1.2e-4 m/s
    (a hover's smooth motion), under ``NOISE_FLOOR_MPS`` (1 mm/s): no noise, and the band is
    exactly the plain 2 %. The rise time (10-90 %) is read on the raw velocity.

    Swing: theta_ss is the mean swing angle over the last ``tail_s`` of the step (the
    drag-induced steady angle); swing settling is when |theta - theta_ss| (theta averaged over
    0.15 s) stays below 1 degree (not widened: the payload sensor's 0.2 deg of noise is 0.09 deg
    after the average, a ninth of the band, and noise alone never leaves it).

    The transfer time is the later of the two settlings (s, from the step; inf if either never
    settles) and, given ``t_star_s`` (the minimum transfer time of
    :func:`swingdamp.control.physical_limit.minimum_transfer`, s, the noise-free definition),
    its ratio to it (NaN without)."""
    sel = (t >= t_step) & (t < t_end)
    tt, vv, th, aa = t[sel] - t_step, v[sel], theta[sel], a[sel]
    dv = v1 - v0
    y = (vv - v0) / dv if dv != 0 else np.zeros_like(vv)
    tail = tt >= tt[-1] - tail_s
    out = {}
    i10 = np.argmax(y >= 0.1) if (y >= 0.1).any() else None
    i90 = np.argmax(y >= 0.9) if (y >= 0.9).any() else None
    out["rise_time_s"] = float(tt[i90] - tt[i10]) if i10 is not None and i90 is not None else math.inf
    dt = median_interval(tt)
    w = max(1, int(round(VELOCITY_AVERAGE_S / dt))) if dt > 0 else 1  # a lone sample: no average
    ys = moving_average(y, w)
    valid = ys[: len(ys) - w // 2]  # the last w // 2 average over zeros past the end
    rest = (t >= t_step - NOISE_WINDOW_S) & (t < t_step)
    sigma_v = white_noise_sigma(v[rest] if rest.sum() >= MIN_NOISE_SAMPLES else vv[tail])
    sigma_v = sigma_v if sigma_v >= NOISE_FLOOR_MPS else 0.0
    band = VELOCITY_BAND + (NOISE_K * sigma_v / math.sqrt(w) / abs(dv) if dv != 0 else 0.0)
    out["velocity_noise_mps"] = sigma_v
    out["settling_band_mps"] = band * abs(dv)
    out["overshoot"] = float(max(valid.max() - 1.0, 0.0)) if len(valid) else math.nan
    out["overshoot_raw"] = float(max(y.max() - 1.0, 0.0))
    err = np.abs(valid - 1.0)
    outside = np.where(err > band)[0]  # excursions the noise cannot explain
    last = outside[-1] if len(outside) else -1
    inside = np.where(err[last + 1:] <= VELOCITY_BAND)[0]  # then the first sample in the plain band
    out["settling_s"] = float(tt[last + 1 + inside[0]]) if len(inside) else math.inf
    out["steady_state_error"] = float(abs(vv[tail].mean() - v1))
    theta_ss = float(np.nanmean(th[tail]))
    out["theta_ss_deg"] = math.degrees(theta_ss)
    out["peak_theta_deg"] = float(math.degrees(np.nanmax(np.abs(th))))
    # swing settling on a 0.15 s moving average of theta: long against the swing period (>= 1 s),
    # short enough to keep the swing, and it stops single noisy samples (sigma 0.2 deg) from
    # counting as swing
    ws = max(1, int(round(SWING_AVERAGE_S / dt)))
    th_s = moving_average(th, ws)
    dev = np.abs(th_s - theta_ss)
    dev[: ws // 2] = np.abs(th[: ws // 2] - theta_ss)
    dev[len(dev) - ws // 2:] = np.abs(th[len(th) - ws // 2:] - theta_ss)
    out_band = np.where(dev >= SWING_BAND_RAD)[0]
    if not len(out_band):
        out["swing_settling_s"] = 0.0
    elif tt[out_band[-1]] >= tt[-1] - tail_s:
        out["swing_settling_s"] = math.inf
    else:
        out["swing_settling_s"] = float(tt[out_band[-1] + 1])
    out["swing_periods"] = (out["swing_settling_s"] / swing_period_s) if swing_period_s else math.nan
    out.update(transfer_figures(out["settling_s"], out["swing_settling_s"], t_star_s))
    out["residual_swing_rms_deg"] = float(math.degrees(np.sqrt(np.nanmean((th[tail] - theta_ss) ** 2))))
    out["acc_rms_mps2"] = float(np.sqrt(np.mean(aa ** 2)))
    out["acc_peak_mps2"] = float(np.max(np.abs(aa)))
    out["acc_slew_peak_mps3"] = float(np.max(np.abs(np.diff(aa))) / dt) if len(aa) > 1 else 0.0
    if compute_s is not None and len(compute_s):
        c = np.asarray(compute_s)[sel] * 1e6
        c = c[np.isfinite(c)]
        out["compute_median_us"] = float(np.median(c)) if len(c) else math.nan
        out["compute_p99_us"] = float(np.percentile(c, 99)) if len(c) else math.nan
    else:
        out["compute_median_us"] = out["compute_p99_us"] = math.nan
    return out


def transfer_figures(settling_s: float, swing_settling_s: float, t_star_s: float | None = None) -> dict:
    """``transfer_time_s``: the later of velocity settling (2 %) and swing settling (1 deg), s;
    ``transfer_ratio``: that over ``t_star_s`` (the physical limit T*, s), NaN without one."""
    transfer = max(float(settling_s), float(swing_settling_s))
    ratio = transfer / t_star_s if t_star_s is not None and math.isfinite(t_star_s) and t_star_s > 0 else math.nan
    return {"transfer_time_s": transfer, "transfer_ratio": ratio}


def schedule_metrics(t: np.ndarray, v: np.ndarray, theta: np.ndarray, a: np.ndarray, windows, lead_s: float,
                     unit: tuple[float, float], swing_period_s: float | None = None,
                     compute_s: np.ndarray | None = None, skip: set[int] | frozenset = frozenset(),
                     theta_cross: np.ndarray | None = None, t_star_s=None) -> list[dict]:
    """The figures of every step of a schedule that was flown to its end.

    ``t`` is seconds from the end of the schedule's lead (the first step's start), ``windows``
    the schedule's :class:`swingdamp.plan.schedule.StepWindow` s (times from the schedule's start);
    ``v``, ``theta`` and ``a`` are the components along the steps' direction ``unit`` (N, E),
    ``theta_cross`` the swing across it (rad, 90 deg to the right), if given. Steps with no
    change along ``unit`` are skipped. Each step's figures carry its 1-based ``step`` index;
    steps in ``skip`` (paused) are left out. ``t_star_s``, if given, is the physical limit T* (s)
    for the transfer ratio: a number for every step, or a function of (v0, v1, figures) (m/s
    along ``unit``, the step's figures so far) returning one (or None)."""
    out = []
    for w in windows:
        v0, v1 = along(*w.v_from, unit), along(*w.v_to, unit)
        if w.index in skip or abs(v1 - v0) < 1e-12 or not len(t) or t[-1] < w.t1_s - lead_s - 0.1:
            continue
        m = step_metrics(t, v, theta, a, w.t0_s - lead_s, v0, v1, w.t1_s - lead_s, swing_period_s, compute_s)
        if t_star_s is not None:
            ts_ = t_star_s(v0, v1, m) if callable(t_star_s) else t_star_s
            m["t_star_s"] = math.nan if ts_ is None else float(ts_)
            m.update(transfer_figures(m["settling_s"], m["swing_settling_s"], ts_))
        if theta_cross is not None:
            sel = (t >= w.t0_s - lead_s) & (t < w.t1_s - lead_s)
            m["cross_peak_theta_deg"] = float(math.degrees(np.nanmax(np.abs(theta_cross[sel])))) if sel.any() \
                else math.nan
        out.append({"step": w.index, **m})
    return out


# (key, label, format) of every figure of merit, in the order the tables show them
FIELDS = [("rise_time_s", "velocity rise 10-90 % (s)", "{:.2f}"),
          ("overshoot", "overshoot, 0.3 s average (%)", "{:.1%}"),
          ("settling_s", "settling, 2 % + 3 sigma (s)", "{:.1f}"),
          ("settling_band_mps", "  its band (m/s)", "{:.3f}"), ("steady_state_error", "steady-state error (m/s)", "{:.3f}"),
          ("peak_theta_deg", "peak |theta| (deg)", "{:.1f}"),
          ("cross_peak_theta_deg", "peak |theta| across (deg)", "{:.1f}"), ("swing_settling_s", "swing < 1 deg after (s)", "{:.1f}"),
          ("swing_periods", "  in swing periods", "{:.1f}"),
          ("transfer_time_s", "transfer time (s)", "{:.1f}"), ("transfer_ratio", "  to the limit T*", "{:.2f}"),
          ("t_star_s", "  T* at its peak swing (s)", "{:.2f}"),
          ("residual_swing_rms_deg", "residual swing RMS (deg)", "{:.2f}"),
          ("acc_rms_mps2", "a_sp RMS (m/s^2)", "{:.2f}"), ("acc_peak_mps2", "a_sp peak (m/s^2)", "{:.2f}"),
          ("acc_slew_peak_mps3", "a_sp slew peak (m/s^3)", "{:.1f}"), ("compute_median_us", "compute median (us)", "{:.0f}"),
          ("compute_p99_us", "compute p99 (us)", "{:.0f}")]


def format_value(v, fmt: str) -> str:
    """One figure as the tables show it: '-' for none, 'never' for an infinite time."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "never"
    return fmt.format(v)


def format_table(rows: dict[str, dict]) -> str:
    """A comparison table, one column per controller."""
    names = list(rows)
    lines = [f"{'':28}" + "".join(f"{n:>12}" for n in names)]
    for key, label, fmt in FIELDS:
        cells = [f"{format_value(rows[n].get(key, math.nan), fmt):>12}" for n in names]
        lines.append(f"{label:28}" + "".join(cells))
    return "\n".join(lines)
