"""The report's figures, drawn as the seed's chapter draws them (matplotlib, Agg backend: no
screen, no network). Each function takes what it draws and returns a Figure, or None when the
run has nothing to draw it from.

Conventions: time in seconds from the step's start, velocities in m/s, swing angles and
settling in degrees and swing periods, compute time in microseconds; one colour per controller
across every figure.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from swingdamp.frames import along  # noqa: E402

COLOURS = {"PID": "#7f7f7f", "LQR": "#1f77b4", "MPC": "#d62728", "MinTime": "#ff7f0e"}
EXTRA = ("#2ca02c", "#9467bd", "#8c564b", "#e377c2")


def colour(name: str, i: int = 0) -> str:
    return COLOURS.get(name, EXTRA[i % len(EXTRA)])


def _windows(run):
    return [w for w in (run.schedule.windows if run.schedule else ())
            if abs(along(*w.v_to, run.unit) - along(*w.v_from, run.unit)) > 1e-12]


def _finished(fig, ax, xlabel: str, ylabel: str, title: str):
    """Labels, a log-friendly grid and the legend on a one-axes figure; returns the figure."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def step_responses(run):
    """Per step (columns): velocity with the reference, and the swing angle under it; every
    controller overlaid (the seed's Figures 5.11-5.12)."""
    wins = _windows(run)
    if not wins or not run.controllers:
        return None
    lead = run.schedule.lead_s
    fig, axes = plt.subplots(2, len(wins), figsize=(4.2 * len(wins), 5.6), sharex="col", squeeze=False)
    for j, w in enumerate(wins):
        t0, t1 = w.t0_s - lead, w.t1_s - lead
        av, at = axes[0, j], axes[1, j]
        for i, c in enumerate(run.controllers):
            sel = (c.t_rel >= t0 - 1.0) & (c.t_rel < t1)
            if not sel.any():
                continue
            tt = c.t_rel[sel] - t0
            av.plot(tt, c.v[sel], color=colour(c.name, i), lw=1.2, label=c.name)
            at.plot(tt, np.degrees(c.theta[sel]), color=colour(c.name, i), lw=1.2, label=c.name)
        c0 = run.controllers[0]
        sel = (c0.t_rel >= t0 - 1.0) & (c0.t_rel < t1)
        av.plot(c0.t_rel[sel] - t0, c0.v_ref[sel], "k--", lw=0.9, label="reference")
        av.set_title(f"step {w.index}: {along(*w.v_from, run.unit):+g} -> {along(*w.v_to, run.unit):+g} m/s")
        av.set_ylabel(f"v_{run.axis} (m/s)")
        at.set_ylabel(f"theta_{run.axis} (deg)")
        at.set_xlabel("time from the step (s)")
        for ax in (av, at):
            ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def acceleration_setpoints(run):
    """Per step: the acceleration setpoint each controller gave (the PID's is the autopilot's
    own, from its telemetry), the seed's Figure 5.13."""
    wins = _windows(run)
    if not wins or not run.controllers:
        return None
    lead = run.schedule.lead_s
    fig, axes = plt.subplots(1, len(wins), figsize=(4.2 * len(wins), 3.0), squeeze=False)
    for j, w in enumerate(wins):
        t0, t1 = w.t0_s - lead, w.t1_s - lead
        ax = axes[0, j]
        for i, c in enumerate(run.controllers):
            sel = (c.t_rel >= t0 - 1.0) & (c.t_rel < t1)
            ax.plot(c.t_rel[sel] - t0, c.a[sel], color=colour(c.name, i), lw=1.0, label=c.name)
        ax.set_title(f"step {w.index}")
        ax.set_xlabel("time from the step (s)")
        ax.set_ylabel(f"a_{run.axis} setpoint (m/s^2)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def identification_fit(run, run_s: float = 20.0):
    """Each fitted model against the identification flight's test data (the part it was not
    fitted on): back-to-back open-loop runs of ``run_s`` seconds, each started from the
    measured history, per output (velocity, swing angle)."""
    from swingdamp.fit.signals import IdentificationError, prepare

    if run.identification is None or not run.models:
        return None
    fig, axes = plt.subplots(2, 1, figsize=(11, 5.6), sharex=True)
    drawn = False
    primary = run.models.first_models()  # the first identified axis's, by kind
    id_axis = primary[0].axis or "N" if primary else "N"
    for i, m in enumerate(primary):
        try:
            data = prepare([run.identification], m.axis or "N")
        except IdentificationError:
            continue
        seg = data.test[0]
        h, L = m.history_needed, int(round(run_s / m.ts))
        if not drawn:
            t = seg.t - seg.t[0]
            axes[0].plot(t, seg.y[:, 0] + data.y_trim[0], "k", lw=1.0, label="measured")
            axes[1].plot(t, np.degrees(seg.y[:, 1] + data.y_trim[1]), "k", lw=1.0, label="measured")
            drawn = True
        label = f"{m.method} (open loop, {run_s:g} s runs)"
        for k in range(h - 1, len(seg) - 2, L):
            n = min(L, len(seg) - k - 1)
            x0 = m.state_from_history(seg.y[k - h + 1:k + 1], seg.u[k - h + 1:k + 1])
            pred = m.simulate(x0, seg.u[k:k + n])
            tt = seg.t[k + 1:k + 1 + n] - seg.t[0]
            col = EXTRA[i % len(EXTRA)]
            axes[0].plot(tt, pred[:, 0] + data.y_trim[0], color=col, lw=1.0, label=label)
            axes[1].plot(tt, np.degrees(pred[:, 1] + data.y_trim[1]), color=col, lw=1.0, label=label)
            label = None
    if not drawn:
        plt.close(fig)
        return None
    axes[0].set_ylabel(f"v_{id_axis} (m/s)")
    axes[1].set_ylabel(f"theta_{id_axis} (deg)")
    axes[1].set_xlabel("time into the test data (s)")
    axes[0].set_title("identification: models against the held-out test data")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def swing_spectrum(run):
    """The spectrum the FFT length estimate reads (the swing angle's second difference over the
    identification flight), with its peak and the estimated cable length."""
    from swingdamp.fit.physical import Airframe, params_from_model
    from swingdamp.fit.pipeline import velocity_gains_of
    from swingdamp.fit.signals import IdentificationError, prepare
    from swingdamp.fit.whitebox import swing_spectrum as spectrum
    from swingdamp.fit.whitebox import whitebox_params

    from swingdamp.fit.model import ModelKind

    if run.identification is None:
        return None
    phys = run.models.get(ModelKind.PHYSICAL)
    try:
        data = prepare([run.identification], (phys.axis or "N") if phys is not None else "N")
    except IdentificationError:
        return None
    freqs, power = spectrum(data.train_full, data.ts)
    band = (freqs > 0.05) & (freqs < 3.0)
    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.semilogy(freqs[band], power[band], "k", lw=0.9, label="swing spectrum (2nd difference of theta)")
    try:
        params, info = whitebox_params(data, Airframe(), None, velocity_gains=velocity_gains_of(run.identification))
        f = info["swing_frequency_hz"]
        ax.axvline(f, color="#d62728", ls="--", lw=1.0,
                   label=f"FFT peak {f:.3f} Hz -> l = {params.cable_length_m:.2f} m (white box)")
    except IdentificationError:
        pass
    if phys is not None:
        p = params_from_model(phys)
        ax.axvline(p.swing_frequency_hz, color="#1f77b4", ls=":", lw=1.2,
                   label=f"{phys.method}: {p.swing_frequency_hz:.3f} Hz, l = {p.cable_length_m:.2f} m, "
                         f"m_p = {p.payload_mass_kg:.3f} kg")
    return _finished(fig, ax, "frequency (Hz)", "power", "payload swing spectrum (identification flight)")


def compute_times(run, speed: float | None):
    """Histogram of each acceleration controller's compute time per tick, with Ts and (when
    the plant ran at ``speed`` x real time) the wall-clock tick Ts / speed marked."""
    ctls = [c for c in run.controllers if c.flies_acceleration and np.isfinite(c.compute_s).any()]
    if not ctls:
        return None
    fig, ax = plt.subplots(figsize=(8, 3.6))
    all_us = np.concatenate([c.compute_s[np.isfinite(c.compute_s)] * 1e6 for c in ctls])
    lo, hi = max(all_us.min() * 0.8, 0.5), all_us.max() * 1.2
    ts_us = (run.plan or {}).get("sample_time_s", ctls[0].log.ts) * 1e6  # the plan's, else the log header's
    hi = max(hi, ts_us * 1.2)
    bins = np.logspace(math.log10(lo), math.log10(hi), 60)
    for i, c in enumerate(ctls):
        us = c.compute_s[np.isfinite(c.compute_s)] * 1e6
        ax.hist(us, bins=bins, histtype="step", lw=1.4, color=colour(c.name, i),
                label=f"{c.name}: median {np.median(us):.0f} us, p99 {np.percentile(us, 99):.0f} us")
    ax.axvline(ts_us, color="k", ls="--", lw=1.0, label=f"Ts = {ts_us / 1e3:g} ms")
    if speed:
        ax.axvline(ts_us / speed, color="k", ls=":", lw=1.0, label=f"Ts / speed = {ts_us / speed / 1e3:g} ms "
                                                                  f"(the wall tick at {speed:g}x)")
    ax.set_xscale("log")
    return _finished(fig, ax, "compute time per tick (us, wall clock)", "ticks", "controller compute time")


def settling_heatmaps(masses: list[float], lengths: list[float], values: dict[str, np.ndarray],
                      title: str = "swing settling (swing periods)", row_label: str = "payload mass (kg)",
                      col_label: str = "cable length (m)"):
    """One heat map per controller over the grid's first key (rows, payload mass) x its second
    (columns, cable length): the swing settling in swing periods ('never' where the swing never
    settled, '-' where there is no figure)."""
    names = list(values)
    if not names or not masses or not lengths:
        return None
    finite = np.concatenate([v[np.isfinite(v)] for v in values.values()]) if values else np.array([])
    vmax = float(finite.max()) if finite.size else 1.0
    fig, axes = plt.subplots(1, len(names), figsize=(3.8 * len(names) + 1.0, 3.6), squeeze=False,
                             layout="constrained")
    cmap = matplotlib.colormaps["viridis_r"].with_extremes(bad="#dddddd")
    im = None
    for ax, name in zip(axes[0], names):
        v = values[name]
        shown = np.where(np.isfinite(v), v, np.nan)
        im = ax.imshow(shown, cmap=cmap, vmin=0.0, vmax=vmax, origin="lower", aspect="auto")
        for r in range(len(masses)):
            for c in range(len(lengths)):
                x = v[r, c]
                text = "never" if np.isposinf(x) else "-" if np.isnan(x) else f"{x:.1f}"
                ax.text(c, r, text, ha="center", va="center", fontsize=9,
                        color="w" if np.isfinite(x) and x > 0.5 * vmax else "k")
        ax.set_xticks(range(len(lengths)), [f"{x:g}" for x in lengths])
        ax.set_yticks(range(len(masses)), [f"{x:g}" for x in masses])
        ax.set_xlabel(col_label)
        if ax is axes[0][0]:
            ax.set_ylabel(row_label)
        ax.set_title(name)
    fig.suptitle(title)
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.9, label="swing periods")
    return fig


def transfer_limit(points: dict[str, list[tuple[float, float]]], curve: list[tuple[float, float]],
                   title: str = "transfer time against peak swing",
                   swing_points: dict[str, list[tuple[float, float]]] | None = None):
    """Issue 26's picture: each controller's steps as (peak |theta| in deg, transfer time in s)
    markers, and the physical limit T* (s) as the peak-swing bound (deg) varies, drawn as a line
    (``curve``: (bound, T*) pairs; an infinite bound, no bound at all, as a dashed level);
    ``swing_points``, if given, the same steps' swing settling alone (s), as hollow markers."""
    if not points and not curve:
        return None
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    finite = sorted((b, t) for b, t in curve if math.isfinite(b))
    if finite:
        ax.plot([b for b, _ in finite], [t for _, t in finite], "k-", lw=1.5, label="T* (physical limit)")
    for b, t in curve:
        if not math.isfinite(b):
            ax.axhline(t, color="k", ls="--", lw=1.0, label=f"T* with no swing bound ({t:.2f} s)")
    for i, (name, pts) in enumerate(points.items()):
        pts = [(p, t) for p, t in pts if math.isfinite(p) and math.isfinite(t)]
        if pts:
            ax.plot([p for p, _ in pts], [t for _, t in pts], "o", ms=7, color=colour(name, i), label=name)
        sw = [(p, t) for p, t in (swing_points or {}).get(name, []) if math.isfinite(p) and math.isfinite(t)]
        if sw:
            ax.plot([p for p, _ in sw], [t for _, t in sw], "o", ms=7, mfc="none", color=colour(name, i),
                    label=f"{name}, swing settling alone")
    ax.set_ylim(bottom=0.0)
    return _finished(fig, ax, "peak |theta| (deg)", "transfer time (s)", title)


CURVE_BOUNDS_DEG = (2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 15.0)  # the T* curve's peak-swing bounds


def run_transfer_limit(run):
    """:func:`transfer_limit` of a run's first step (from the report's step figures and the
    steps' physical limit ``run.limit``); None without a limit or a finished first step."""
    from swingdamp.control.physical_limit import limit_curve

    windows = _windows(run)
    if run.limit is None or not windows:
        return None
    w = windows[0]
    v0, v1 = along(*w.v_from, run.unit), along(*w.v_to, run.unit)
    first = {c.name: next((s for s in c.steps if s["step"] == w.index), None) for c in run.controllers}
    first = {n: s for n, s in first.items() if s is not None}
    if not first:
        return None
    lim = run.limit
    curve = limit_curve((lim.A, lim.B, lim.C, lim.ts), v1 - v0, lim.a_max_mps2, lim.slew_mps3,
                        [math.radians(d) for d in CURVE_BOUNDS_DEG] + [None], v0=v0)
    pts = {n: [(s["peak_theta_deg"], s["transfer_time_s"])] for n, s in first.items()}
    swing = {n: [(s["peak_theta_deg"], s["swing_settling_s"])] for n, s in first.items()}
    return transfer_limit(pts, [(math.degrees(b) if math.isfinite(b) else math.inf, t) for b, t in curve],
                          title=f"step {w.index}: {v0:+g} -> {v1:+g} m/s, against the physical limit",
                          swing_points=swing)
