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
    errs = []
    for k in run_starts(len(seg), h, length, n_runs):
        x0 = model.state_from_history(seg.y[k - h + 1:k + 1], seg.u[k - h + 1:k + 1])
        pred = model.simulate(x0, seg.u[k:k + length])
        errs.append(np.abs(pred - seg.y[k + 1:k + 1 + length]))
    return errs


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
