"""The MPC's constrained QP behind one small interface, with two solvers.

The condensed problem has a fixed Hessian: minimise 0.5 U' H U + f' U subject to simple bounds
lo_u <= U <= hi_u (the acceleration bound on every move) and lo_du <= D U <= hi_du (the slew
bound between moves; D's first row is U_0 alone, the caller puts the previous move into its
bounds). Only f and the bounds change from tick to tick.

- ``daqp`` (the default): DAQP, a dual active-set solver for dense QPs (Arnstrom, Bemporad and
  Axehill 2022). Its workspace is set up once, with H factored once; each tick updates f and the
  bounds, and the previous tick's active set is its warm start. A solve stops on an iteration
  budget, never on time.
- ``osqp``: OSQP (ADMM, sparse KKT factored once at a fixed rho), warm-started from the
  previous solution; the solver the MPC had first, kept for comparison.

Both return (U, status text) or (None, status text) when they did not solve.
"""

from __future__ import annotations

import numpy as np

SOLVERS = ("daqp", "osqp")

OSQP_SETTINGS = {"rho": 0.3, "adaptive_rho": False, "eps_abs": 1e-4, "eps_rel": 1e-4, "check_termination": 5,
                 "time_limit": 1e10}  # no wall-clock limit (OSQP's default): the budget is max_iter


def difference_matrix(n: int) -> np.ndarray:
    """D with (D U)_0 = U_0 and (D U)_i = U_i - U_{i-1}."""
    return np.eye(n) - np.eye(n, k=-1)


class DaqpQP:
    """DAQP on the dense problem; H is factored once, in the constructor."""

    name = "daqp"

    def __init__(self, H: np.ndarray, max_iter: int = 2000):
        import daqp

        n = H.shape[0]
        self.n = n
        self._D = difference_matrix(n)
        self._model = daqp.Model()
        big = 1e9 * np.ones(2 * n)
        flag, _ = self._model.setup(np.ascontiguousarray(H, dtype=float), np.zeros(n), self._D, big, -big,
                                    np.zeros(2 * n, dtype=np.int32))
        if flag < 0:
            raise ValueError(f"DAQP could not set up the MPC's QP (exit flag {flag}): is H positive definite?")
        self._model.settings = {"iter_limit": max_iter}
        self._upper = np.empty(2 * n)
        self._lower = np.empty(2 * n)
        self._args = (H, max_iter)

    def __reduce__(self):
        """Pickled as its problem (the solver's state is native): a controller designed in a
        worker process is set up again where it flies."""
        return (type(self), self._args)

    def solve(self, f, lo_u, hi_u, lo_du, hi_du, warm=None) -> tuple[np.ndarray | None, str]:
        n = self.n
        upper, lower = self._upper, self._lower
        upper[:n] = hi_u
        upper[n:] = hi_du
        lower[:n] = lo_u
        lower[n:] = lo_du
        self._model.update(f=np.asarray(f, dtype=float), bupper=upper, blower=lower)
        x, _, flag, info = self._model.solve()
        if flag < 1 or x is None or not np.isfinite(x).all():  # the method: a third of np.all's cost
            return None, f"daqp exit flag {flag} after {info.get('iterations', '?')} iterations"
        return np.asarray(x, dtype=float), "solved"


class OsqpQP:
    """OSQP on the same problem (sparse, KKT factored once at a fixed rho)."""

    name = "osqp"

    def __init__(self, H: np.ndarray, max_iter: int = 4000):
        import osqp
        from scipy import sparse

        n = H.shape[0]
        self.n = n
        self.max_iter = max_iter
        self._A = sparse.vstack([sparse.eye(n), sparse.csc_matrix(difference_matrix(n))]).tocsc()
        self._qp = osqp.OSQP()
        big = 1e9
        # Tuned on the recorded S1 closed loop (benchmarks/control_step.py): a fixed rho avoids
        # refactorising the KKT matrix, and 1e-4 m/s^2 is accuracy enough for a move.
        self._qp.setup(P=sparse.csc_matrix(np.triu(H)), q=np.zeros(n), A=self._A, l=-big * np.ones(2 * n),
                       u=big * np.ones(2 * n), verbose=False, warm_starting=True, polishing=False, **OSQP_SETTINGS,
                       max_iter=max_iter)
        self._args = (H, max_iter)

    def __reduce__(self):
        """Pickled as its problem, as :class:`DaqpQP` is."""
        return (type(self), self._args)

    def solve(self, f, lo_u, hi_u, lo_du, hi_du, warm=None, tight: bool = False) -> tuple[np.ndarray | None, str]:
        lo = np.concatenate([np.broadcast_to(lo_u, self.n), lo_du])
        hi = np.concatenate([np.broadcast_to(hi_u, self.n), hi_du])
        self._qp.update(q=np.asarray(f, dtype=float), l=lo, u=hi)
        if tight:
            self._qp.update_settings(eps_abs=1e-10, eps_rel=1e-10, max_iter=200000)
        if warm is not None:
            self._qp.warm_start(x=warm)
        res = self._qp.solve(raise_error=False)
        if tight:
            self._qp.update_settings(eps_abs=OSQP_SETTINGS["eps_abs"], eps_rel=OSQP_SETTINGS["eps_rel"],
                                     max_iter=self.max_iter)
        status = res.info.status
        if status not in ("solved", "solved inaccurate") or res.x is None or not np.all(np.isfinite(res.x)):
            return None, status
        return res.x, "solved"


def make_solver(name: str, H: np.ndarray, max_iter: int):
    if name == "daqp":
        return DaqpQP(H, max_iter)
    if name == "osqp":
        return OsqpQP(H, max_iter)
    raise ValueError(f"unknown QP solver {name!r} (one of {', '.join(SOLVERS)})")


def move_blocks(nc: int, n_blocks: int | None) -> tuple[int, ...]:
    """Lengths (ticks) of ``n_blocks`` move blocks covering ``nc`` ticks: lengths growing
    geometrically (single ticks first: the moves that are sent), never shorter later; None: no
    blocking (nc blocks of 1)."""
    if n_blocks is None or n_blocks >= nc:
        return (1,) * nc
    if n_blocks < 1:
        raise ValueError(f"n_blocks must be >= 1, got {n_blocks}")
    n = n_blocks
    if n == 1:
        return (nc,)
    lo, hi = 1.0, float(nc) ** (1.0 / (n - 1))  # the ratio q with 1 + q + ... + q^(n-1) = nc
    for _ in range(200):
        q = 0.5 * (lo + hi)
        lo, hi = (q, hi) if np.sum(q ** np.arange(n)) < nc else (lo, q)
    cum = np.cumsum(hi ** np.arange(n))
    edges = [int(e) for e in np.floor(cum * nc / cum[-1] + 1e-9)]
    edges[-1] = nc
    for k in range(n):  # strictly increasing, room for the blocks after
        edges[k] = min(max(edges[k], edges[k - 1] + 1 if k else 1), nc - (n - 1 - k))
    lengths = sorted(b - a for a, b in zip([0] + edges, edges))  # rounding jitter out: never shorter later
    return tuple(lengths)


def blocking_matrix(lengths: tuple[int, ...]) -> np.ndarray:
    """T (sum(lengths), len(lengths)): the per-tick moves from the block values."""
    T = np.zeros((sum(lengths), len(lengths)))
    i = 0
    for j, n in enumerate(lengths):
        T[i:i + n, j] = 1.0
        i += n
    return T
