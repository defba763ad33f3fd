"""Step-response and swing figures of merit (DESIGN.md section 8), from arrays on the Ts grid."""

from __future__ import annotations

import math

import numpy as np

from companion.frames import along

SWING_BAND_RAD = math.radians(1.0)


def step_metrics(t: np.ndarray, v: np.ndarray, theta: np.ndarray, a: np.ndarray, t_step: float, v0: float,
                 v1: float, t_end: float, swing_period_s: float | None = None, compute_s: np.ndarray | None = None,
                 tail_s: float = 2.0, t_star_s: float | None = None) -> dict:
    """Figures of one velocity step from v0 to v1 at t_step, held until t_end.

    theta_ss is the mean swing angle over the last ``tail_s`` of the step (the drag-induced
    steady angle); swing settling is when |theta - theta_ss| (theta averaged over 0.15 s) stays
    below 1 degree; velocity settling uses v averaged over 0.3 s (both against sensor noise).
    The transfer time is the later of the two (s, from the step; inf if either never settles)
    and, given ``t_star_s`` (the minimum transfer time of
    :func:`companion.control.physical_limit.minimum_transfer`, s), its ratio to it (NaN without)."""
    sel = (t >= t_step) & (t < t_end)
    tt, vv, th, aa = t[sel] - t_step, v[sel], theta[sel], a[sel]
    dv = v1 - v0
    y = (vv - v0) / dv if dv != 0 else np.zeros_like(vv)
    tail = tt >= tt[-1] - tail_s
    out = {}
    i10 = np.argmax(y >= 0.1) if (y >= 0.1).any() else None
    i90 = np.argmax(y >= 0.9) if (y >= 0.9).any() else None
    out["rise_time_s"] = float(tt[i90] - tt[i10]) if i10 is not None and i90 is not None else math.inf
    out["overshoot"] = float(max(y.max() - 1.0, 0.0))
    # 2 % settling on a 0.3 s moving average: the measured velocity's own noise (about 0.02 m/s)
    # would otherwise keep a 1 m/s step outside a 2 % band for ever
    w = max(1, int(round(0.3 / (np.median(np.diff(tt)) if len(tt) > 1 else 0.03))))
    ys = np.convolve(y, np.ones(w) / w, mode="same") if len(y) > w else y
    outside = np.where(np.abs(ys[: len(ys) - w // 2] - 1.0) > 0.02)[0]
    out["settling_s"] = float(tt[outside[-1] + 1]) if len(outside) and outside[-1] + 1 < len(tt) else (
        0.0 if not len(outside) else math.inf)
    out["steady_state_error"] = float(abs(vv[tail].mean() - v1))
    theta_ss = float(np.nanmean(th[tail]))
    out["theta_ss_deg"] = math.degrees(theta_ss)
    out["peak_theta_deg"] = float(math.degrees(np.nanmax(np.abs(th))))
    # swing settling on a 0.15 s moving average of theta: long against the swing period (>= 1 s),
    # short enough to keep the swing, and it stops single noisy samples (sigma 0.2 deg) from
    # counting as swing
    ws = max(1, int(round(0.15 / (np.median(np.diff(tt)) if len(tt) > 1 else 0.03))))
    th_s = np.convolve(th, np.ones(ws) / ws, mode="same") if len(th) > ws else th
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
    dt = np.median(np.diff(tt)) if len(tt) > 1 else 1.0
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
    the schedule's :class:`companion.schedule.StepWindow` s (times from the schedule's start);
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
FIELDS = [("rise_time_s", "velocity rise 10-90 % (s)", "{:.2f}"), ("overshoot", "overshoot (%)", "{:.1%}"),
          ("settling_s", "2 % settling (s)", "{:.1f}"), ("steady_state_error", "steady-state error (m/s)", "{:.3f}"),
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
