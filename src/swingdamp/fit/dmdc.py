"""DMDc with delay coordinates (DESIGN.md section 6).

Regressor Omega_k = [y_k; y_{k-1}; ...; y_{k-q+1}; u_{k-d}] (q delays, input latency d), target
y_{k+1}. [A | A_d | B] = Y' V_p S_p^-1 U_p^T from the rank-p truncated SVD of Omega, then one
companion-form state space: x = [y_k; ...; y_{k-q+1}], A_big = [[A, A_d], [I, 0]], B_big = [B; 0].
"""

from __future__ import annotations

import numpy as np

from swingdamp.fit.model import LinearModel, ModelKind
from swingdamp.fit.signals import IdentificationError, Segment


def delay_regressors(segments: list[Segment], q: int, input_delay: int = 0,
                     offset_window: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Omega (q ny + nu, m) and Y' (ny, m), columns from every segment (no column spans two).

    ``offset_window`` (samples): each segment's columns are cut into windows of that many, and
    each window's mean is removed from its columns of Omega and Y' (:func:`remove_window_means`)."""
    cols, targets = [], []
    for s in segments:
        y, u = s.y, s.u
        n, ny = y.shape
        start = max(q - 1, input_delay)
        if n - 1 - start < 1:
            continue
        idx = np.arange(start, n - 1)
        blocks = [y[idx - j] for j in range(q)] + [u[idx - input_delay]]
        omega, target = np.hstack(blocks).T, y[idx + 1].T
        if offset_window:
            omega, target = remove_window_means(omega, target, offset_window)
        cols.append(omega)
        targets.append(target)
    if not cols:
        raise IdentificationError(f"the data are too short for {q} delays")
    return np.hstack(cols), np.hstack(targets)


def remove_window_means(omega: np.ndarray, y_next: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Omega and Y' (columns in time order) less each window's mean (windows of ``window``
    columns; a short last window joins the one before): the regression with an unknown constant
    offset per window, the offsets eliminated (Frisch-Waugh-Lovell). What a slowly varying
    disturbance (a wind's drag, a setpoint bias) adds to every row in a window drops out of the
    fit instead of biasing [A | A_d | B]."""
    m = omega.shape[1]
    bounds = list(range(0, m, window)) + [m]
    if len(bounds) > 2 and bounds[-1] - bounds[-2] < window // 2:
        del bounds[-2]
    omega, y_next = omega.copy(), y_next.copy()
    for a, b in zip(bounds[:-1], bounds[1:]):
        omega[:, a:b] -= omega[:, a:b].mean(axis=1, keepdims=True)
        y_next[:, a:b] -= y_next[:, a:b].mean(axis=1, keepdims=True)
    return omega, y_next


def dmdc_regression(omega: np.ndarray, y_next: np.ndarray, rank: int | None = None) -> np.ndarray:
    """G = Y' V_p S_p^-1 U_p^T (rank-p truncated SVD of Omega; full rank if None)."""
    return truncated_regression(np.linalg.svd(omega, full_matrices=False), y_next, rank)


def truncated_regression(svd, y_next: np.ndarray, rank: int | None = None) -> np.ndarray:
    """:func:`dmdc_regression` from Omega's thin SVD (U, s, Vt), which every rank of one q shares."""
    U, s, Vt = svd
    p = len(s) if rank is None else int(rank)
    if not 1 <= p <= len(s):
        raise IdentificationError(f"rank p = {rank} must be between 1 and {len(s)} (the regressor's size)")
    if s[p - 1] <= s[0] * 1e-12:
        raise IdentificationError(f"the regressor has rank below p = {p}: the data do not excite "
                                  f"{p} independent directions (no excitation?)")
    return (y_next @ Vt[:p].T) @ np.diag(1.0 / s[:p]) @ U[:, :p].T


def companion_form(G: np.ndarray, ny: int, q: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_big, B_big, C) from G = [A | A_d | B] (ny rows)."""
    n = ny * q
    A = np.zeros((n, n))
    A[:ny, :] = G[:, :n]
    if q > 1:
        A[ny:, :-ny] = np.eye(n - ny)
    B = np.zeros((n, G.shape[1] - n))
    B[:ny, :] = G[:, n:]
    C = np.zeros((ny, n))
    C[:, :ny] = np.eye(ny)
    return A, B, C


class DMDc:
    """``DMDc(n_delays=q, rank=p, input_delay=d).fit(segments)``; learned ``G_``, ``A_``,
    ``B_``, ``C_`` (companion form), ``singular_values_``. ``offset_window`` (samples): an
    unknown input offset per window of that many samples, eliminated from the fit
    (:func:`remove_window_means`; None: none)."""

    method = "dmdc"

    def __init__(self, n_delays: int = 10, rank: int | None = None, input_delay: int = 0,
                 offset_window: int | None = None):
        self.n_delays = n_delays
        self.rank = rank
        self.input_delay = input_delay
        self.offset_window = offset_window

    def fit(self, segments: list[Segment], factors: dict | None = None) -> "DMDc":
        """``factors``: a dict the caller keeps over fits of the same segments (the search's
        grid), in which each (q, d, window)'s regressors and their SVD are kept, so that the
        ranks of one q share one factorisation (the same G as computing it again)."""
        if self.n_delays < 1:
            raise IdentificationError(f"n_delays must be >= 1, got {self.n_delays}")
        key = (self.n_delays, self.input_delay, self.offset_window)
        if factors is not None and key in factors:
            y_next, svd = factors[key]
        else:
            omega, y_next = delay_regressors(segments, self.n_delays, self.input_delay, self.offset_window)
            if omega.shape[1] < omega.shape[0] * 3:
                raise IdentificationError(f"{omega.shape[1]} samples are too few for {self.n_delays} delays "
                                          f"(need at least {omega.shape[0] * 3})")
            svd = np.linalg.svd(omega, full_matrices=False)
            if factors is not None:
                factors[key] = y_next, svd
        self.singular_values_ = svd[1]
        self.G_ = truncated_regression(svd, y_next, self.rank)
        ny = y_next.shape[0]
        self.A_, self.B_, self.C_ = companion_form(self.G_, ny, self.n_delays)
        return self

    def to_model(self, ts: float, **kw) -> LinearModel:
        if not hasattr(self, "G_"):
            raise RuntimeError("DMDc is not fitted yet: call fit() first")
        if self.input_delay:
            raise IdentificationError("a model with input latency needs the latency in its state; "
                                      "use input_delay = 0 for controller models")
        params = {"q": self.n_delays, "p": self.rank if self.rank is not None else len(self.singular_values_),
                  "input_delay": self.input_delay,
                  **({"offset_window": self.offset_window} if self.offset_window else {})}
        params.update(kw.pop("params", {}))
        return LinearModel(self.A_, self.B_, self.C_, ts, kind=ModelKind.DELAY, method=self.method,
                           n_delays=self.n_delays, params=params, **kw)
