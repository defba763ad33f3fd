"""Hyper-parameter search over (q delays, rank p) on validation data, budgeted in grid points (never
in seconds: the same log gives the same model on any machine)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from swingdamp.fit.dmdc import DMDc
from swingdamp.fit.havok import HAVOK
from swingdamp.fit.metrics import horizon_nmae, nmae
from swingdamp.fit.signals import IdData, IdentificationError

DEFAULT_Q = (2, 4, 6, 8, 10, 12, 15, 20, 25, 30)
RANK_FRACTIONS = (0.3, 0.45, 0.6, 0.75, 0.9, 1.0)


def default_grid(qs=DEFAULT_Q, ny: int = 2, nu: int = 1) -> list[tuple[int, int]]:
    grid = []
    for q in qs:
        full = ny * q + nu
        for p in sorted({max(3, min(full, int(round(f * full)))) for f in RANK_FRACTIONS}):
            grid.append((q, p))
    return grid


@dataclass
class SearchResult:
    q: int
    p: int
    validation_nmae: float
    table: list[tuple[int, int, float]]  # (q, p, validation NMAE) for every pair tried
    complete: bool  # False when the grid-point budget stopped the search early
    seconds: float  # how long it took (reported, never decided on)


def search(data: IdData, method: str = "dmdc", grid=None, max_points: int | None = None,
           criterion: str = "nmae", offset_window: int | None = None) -> SearchResult:
    """Fit each (q, p) on the training part and score it on the validation part; at most
    ``max_points`` pairs of the grid, in its order (None: all of them). ``criterion`` "nmae":
    the 20 s open-loop runs' NMAE; "horizon": the MPC's horizon NMAE (its Kalman estimate of
    state and disturbance, :func:`swingdamp.fit.metrics.horizon_nmae`), which does not charge a
    model for a disturbance no model predicts. ``offset_window`` (DMDc): an input offset per
    window of that many samples (:class:`DMDc`)."""
    if criterion not in ("nmae", "horizon"):
        raise IdentificationError(f"unknown selection criterion {criterion!r}; choose nmae or horizon")
    factors: dict = {}  # DMDc: each q's regressors and SVD, shared by its ranks
    if method == "dmdc":
        fit = lambda q, p: DMDc(q, p, offset_window=offset_window).fit(data.train, factors)  # noqa: E731
    else:
        fit = lambda q, p: HAVOK(q, p).fit(data.train)  # noqa: E731
    score_of = nmae if criterion == "nmae" else horizon_nmae
    grid = list(grid or default_grid())
    complete = max_points is None or max_points >= len(grid)
    if not complete:
        grid = grid[:max(1, max_points)]
    t0 = time.perf_counter()
    table = []
    for q, p in grid:
        try:
            model = fit(q, p).to_model(data.ts)
            score, _ = score_of(model, data.validation, data.y_range)
        except (IdentificationError, ValueError, FloatingPointError, OverflowError, np.linalg.LinAlgError):
            continue
        table.append((q, p, score))
    if not table:
        raise IdentificationError("no (q, p) pair could be fitted and validated on these data")
    q, p, best = min(table, key=lambda r: r[2])
    return SearchResult(q, p, best, table, complete, time.perf_counter() - t0)
