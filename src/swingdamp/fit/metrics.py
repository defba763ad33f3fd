"""The validation metric of the thesis (NMAE), the error the MPC sees, and the free-run error.

NMAE: ``n_runs`` open-loop simulations of ``run_s`` seconds, spread evenly over the held-out
data, each started from the true state (the true delay vector); the mean absolute error of each
output divided by that output's range on the training data; averaged over runs and outputs.
Over 20 s a constant disturbance compounds; the MPC never predicts from the bare state:
:func:`horizon_nmae` starts each prediction from the MPC's own Kalman estimate of state and
disturbance and runs it over the MPC's horizon only (normalised the same way).
"""

from __future__ import annotations

import numpy as np

from swingdamp.fit.model import LinearModel
from swingdamp.fit.signals import Segment


def run_starts(n: int, history: int, length: int, n_runs: int) -> np.ndarray:
    last = n - length - 1
    first = history - 1
    if last < first:
        return np.array([], dtype=int)
    return np.unique(np.linspace(first, last, n_runs).round().astype(int))


def open_loop_errors(model: LinearModel, seg: Segment, n_runs: int = 10, run_s: float = 20.0) -> list[np.ndarray]:
    """Absolute errors (length, ny) of each open-loop run on one segment."""
    h = model.history_needed
    length = min(int(round(run_s / model.ts)), len(seg) - h - 1)
    starts = run_starts(len(seg), h, length, n_runs)
    if len(starts) == 0:
        return []
    x0 = np.array([model.state_from_history(seg.y[k - h + 1:k + 1], seg.u[k - h + 1:k + 1]) for k in starts])
    pred = model.simulate_runs(x0, np.array([seg.u[k:k + length] for k in starts]))
    return [np.abs(p - seg.y[k + 1:k + 1 + length]) for p, k in zip(pred, starts)]


def nmae(model: LinearModel, segments: list[Segment], y_range: np.ndarray, n_runs: int = 10,
         run_s: float = 20.0) -> tuple[float, np.ndarray]:
    """(NMAE averaged over outputs, NMAE per output)."""
    errors = [e for seg in segments for e in open_loop_errors(model, seg, n_runs, run_s)]
    return normalised_mean(errors, y_range, "held-out data too short for an open-loop run")


def normalised_mean(errors: list[np.ndarray], y_range: np.ndarray, too_short: str) -> tuple[float, np.ndarray]:
    """(mean over outputs, per output) of the runs' absolute errors (length, ny), each run's mean
    divided by the outputs' training ranges; inf for a run that diverged; ValueError(too_short)
    without a run."""
    if not errors:
        raise ValueError(too_short)
    per_output = np.mean([e.mean(axis=0) / y_range for e in errors], axis=0)
    if not np.all(np.isfinite(per_output)):
        per_output = np.full_like(per_output, np.inf)
    return float(per_output.mean()), per_output


def freerun_mae(model: LinearModel, segments: list[Segment]) -> np.ndarray:
    """MAE per output of one open-loop run over each whole segment (from its start)."""
    errs = []
    h = model.history_needed
    for seg in segments:
        x0 = model.state_from_history(seg.y[:h], seg.u[:h])
        pred = model.simulate(x0, seg.u[h - 1:-1])
        errs.append(np.abs(pred - seg.y[h:]))
    e = np.concatenate(errs)
    return e.mean(axis=0) if np.all(np.isfinite(e)) else np.full(e.shape[1], np.inf)


def horizon_nmae(model: LinearModel, segments: list[Segment], y_range: np.ndarray, settings=None,
                 stride: int = 10) -> tuple[float, np.ndarray]:
    """(NMAE over outputs, per output) of the MPC's own predictions over its horizon
    (:func:`swingdamp.control.mpc.horizon_errors`, default MPC settings) on the held-out data."""
    from swingdamp.control.mpc import MPCSettings, horizon_errors

    settings = settings or MPCSettings()
    errors = [e for seg in segments for e in horizon_errors(model, seg, settings, stride)]
    return normalised_mean(errors, y_range, "held-out data too short for a prediction over the MPC's horizon")


def horizon_errors_known_disturbance(model: LinearModel, seg: Segment, settings=None, stride: int = 10,
                                     warmup: int = 100) -> list[np.ndarray]:
    """As :func:`swingdamp.control.mpc.horizon_errors`, but each prediction is told how the
    disturbances went on: before its j-th step it takes the input disturbance d and the angle
    bias d_theta the MPC's Kalman filter estimated at tick k + j (from the measurements up to
    k + j, never the one predicted). No MPC can know them in flight: a diagnostic of how much of
    the horizon error is the disturbance changing inside the horizon rather than the model."""
    from swingdamp.control.mpc import MPCSettings, augment, mpc_estimator

    settings = settings or MPCSettings()
    Aa, Ba, Cm, _, _ = augment(model, settings.b_ud)
    kf = mpc_estimator(Aa, Ba, Cm, model.n_states, settings)
    n, Np = model.n_states, settings.Np
    u, y = seg.u[:, 0], seg.y
    X = np.array([kf.step(u[k - 1] if k else 0.0, y[k]).copy() for k in range(len(seg))])
    out = []
    for k in range(warmup, len(seg) - Np, stride):
        Xp = X[k].copy()
        pred = np.empty((Np, y.shape[1]))
        for j in range(Np):
            Xp[n + 1:n + 3] = X[k + j, n + 1:n + 3]
            Xp = Aa @ Xp + Ba[:, 0] * u[k + j]
            pred[j] = Cm @ Xp
        out.append(np.abs(pred - y[k + 1:k + 1 + Np]))
    return out


def horizon_nmae_known_disturbance(model: LinearModel, segments: list[Segment], y_range: np.ndarray,
                                   settings=None, stride: int = 10) -> tuple[float, np.ndarray]:
    """(NMAE over outputs, per output) of :func:`horizon_errors_known_disturbance` on the
    held-out data, normalised as :func:`horizon_nmae`."""
    errors = [e for seg in segments for e in horizon_errors_known_disturbance(model, seg, settings, stride)]
    return normalised_mean(errors, y_range, "held-out data too short for a prediction over the MPC's horizon")
