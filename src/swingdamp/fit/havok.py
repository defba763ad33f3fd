"""HAVOK with control, mapped to the same companion form as DMDc (DESIGN.md section 6).

Hankel matrix of y (q delays, newest on top) stacked with u; rank-p SVD H ~ U_p S_p V_p^T; regress
the time-shifted columns of V_p^T, v_{k+1} = A~ v_k (u is part of v); eigenvalues of A~ outside
the unit circle are scaled onto it; the reduced model is mapped back through T = U_p S_p to delay
coordinates, and its delay rows are overwritten with the pure shift.
"""

from __future__ import annotations

import numpy as np

from swingdamp.fit.dmdc import companion_form, delay_regressors
from swingdamp.fit.model import LinearModel, ModelKind
from swingdamp.fit.signals import IdentificationError, Segment


def stabilise(A: np.ndarray) -> tuple[np.ndarray, int]:
    """Scale eigenvalues with |lambda| > 1 onto the unit circle; returns (A, how many)."""
    lam, V = np.linalg.eig(A)
    outside = np.abs(lam) > 1.0
    if not outside.any():
        return A, 0
    lam = np.where(outside, lam / np.abs(lam), lam)
    A2 = (V @ np.diag(lam) @ np.linalg.inv(V)).real
    return A2, int(outside.sum())


class HAVOK:
    """``HAVOK(n_delays=q, rank=p).fit(segments)``; learned ``G_`` ([A | A_d | B] rows),
    ``A_``, ``B_``, ``C_`` (companion form), ``A_reduced_``, ``n_stabilised_``."""

    method = "havok"

    def __init__(self, n_delays: int = 10, rank: int | None = None):
        self.n_delays = n_delays
        self.rank = rank

    def fit(self, segments: list[Segment]) -> "HAVOK":
        q = self.n_delays
        omega, y_next = delay_regressors(segments, q)  # columns: [hankel column; u_k]
        ny = y_next.shape[0]
        # time-shifted pairs inside each segment: column j and j+1 belong together unless a
        # segment boundary lies between them
        bounds = []
        for s in segments:
            m = len(s) - 1 - (q - 1)
            bounds.append(max(m, 0))
        U, s, Vt = np.linalg.svd(omega, full_matrices=False)
        p = len(s) if self.rank is None else int(self.rank)
        if not 1 <= p <= len(s):
            raise IdentificationError(f"rank p = {self.rank} must be between 1 and {len(s)}")
        if s[p - 1] <= s[0] * 1e-12:
            raise IdentificationError(f"the Hankel matrix has rank below p = {p}: no excitation?")
        V = Vt[:p]  # (p, m)
        pairs = []
        start = 0
        for m in bounds:
            pairs.extend(range(start, start + m - 1))
            start += m
        idx = np.array(pairs)
        V1, V2 = V[:, idx], V[:, idx + 1]
        A_red = V2 @ np.linalg.pinv(V1)
        A_red, self.n_stabilised_ = stabilise(A_red)
        T = U[:, :p] * s[:p]  # delay coordinates <- reduced
        Tinv = np.linalg.pinv(T)
        full = T @ A_red @ Tinv  # predicts the next [hankel column; u] from the current one
        n = ny * q
        # the next newest output: rows 0..ny-1 of the next hankel column
        self.G_ = full[:ny, :]
        self.A_reduced_ = A_red
        self.singular_values_ = s
        self.A_, self.B_, self.C_ = companion_form(self.G_, ny, q)
        if self.G_.shape[1] != n + 1:
            raise IdentificationError("HAVOK needs exactly one input")
        return self

    def to_model(self, ts: float, **kw) -> LinearModel:
        if not hasattr(self, "G_"):
            raise RuntimeError("HAVOK is not fitted yet: call fit() first")
        params = {"q": self.n_delays, "p": self.rank if self.rank is not None else len(self.singular_values_),
                  "stabilised_eigenvalues": self.n_stabilised_}
        params.update(kw.pop("params", {}))
        return LinearModel(self.A_, self.B_, self.C_, ts, kind=ModelKind.DELAY, method=self.method,
                           n_delays=self.n_delays, params=params, **kw)
