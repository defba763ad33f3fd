"""LinearModel: a discrete state-space model with its signal names, trims, validation figures and
provenance; JSON on disk that loads back bit for bit.

x_{k+1} = A x_k + B u_k,  y_k = C x_k, on deviations from the trims (u - u_trim, y - y_trim).
``kind`` "delay": x = [y_k; y_{k-1}; ...; y_{k-q+1}] (DMDc, HAVOK, companion form);
``kind`` "physical": x = [v, theta, theta_dot, a_f] (the planar pendulum model with a first-order
input lag a_f; white and grey box).
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

MODEL_FORMAT = "swingdamp-model"
MODEL_VERSION = 1


class ModelFileError(ValueError):
    """A model file cannot be used; the message says why."""


class ModelKind(str, enum.Enum):
    """What a model's state is (see the module docstring); the value is what model files hold."""

    DELAY = "delay"
    PHYSICAL = "physical"


@dataclass
class LinearModel:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    ts: float
    kind: ModelKind
    method: str
    axis: str = "N"
    n_delays: int = 1
    output_names: tuple = ("v", "theta")
    input_names: tuple = ("a_sp",)
    u_trim: np.ndarray = field(default_factory=lambda: np.zeros(1))
    y_trim: np.ndarray = field(default_factory=lambda: np.zeros(2))
    params: dict = field(default_factory=dict)
    validation: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        self.A = np.atleast_2d(np.asarray(self.A, dtype=float))
        self.B = np.asarray(self.B, dtype=float).reshape(self.A.shape[0], -1)
        self.C = np.atleast_2d(np.asarray(self.C, dtype=float))
        self.u_trim = np.asarray(self.u_trim, dtype=float).reshape(-1)
        self.y_trim = np.asarray(self.y_trim, dtype=float).reshape(-1)
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.C.shape[1] != n:
            raise ModelFileError(f"inconsistent shapes A {self.A.shape}, B {self.B.shape}, C {self.C.shape}")

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def history_needed(self) -> int:
        """Samples of past y (and u) needed to build the state."""
        return self.n_delays if self.kind is ModelKind.DELAY else 2

    def state_from_history(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """State at the newest sample from past deviations y_hist (h, ny) and u_hist (h, nu),
        oldest first, h = history_needed."""
        if self.kind is ModelKind.DELAY:
            return y_hist[::-1][: self.n_delays].reshape(-1)
        v, th = y_hist[-1]
        th_dot = (y_hist[-1, 1] - y_hist[-2, 1]) / self.ts
        return np.array([v, th, th_dot, u_hist[-2, 0]])

    def simulate(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Outputs y_1..y_N (N, ny) for inputs u_0..u_{N-1} (N, nu) from x0 (deviations)."""
        return self.simulate_runs(np.asarray(x0, dtype=float)[None], np.asarray(u, dtype=float)[None])[0]

    def simulate_runs(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:meth:`simulate` of R runs side by side: x0 (R, n_states), u (R, N, nu) -> (R, N, ny),
        one pass over the N steps for all of them. A delay model in companion form (the state is
        the last d outputs, newest first: A shifts them and computes only the newest, B and C
        touch only it) steps as its recurrence, y_{k+1} = sum_i A_i y_{k-i} + B_0 u_k: ny of the
        n_states rows of A per step (1/25 of the products on the demo's 50-state model)."""
        x = np.array(x0, dtype=float)
        bu = np.asarray(u, dtype=float) @ self.B.T  # (R, N, n): every step's input term at once
        runs, steps = bu.shape[:2]
        ny, n = self.C.shape
        if self._companion():
            d = n // ny
            # the outputs oldest first, and A's newest rows with their column blocks in that order
            y = np.empty((runs, d + steps, ny))
            y[:, :d] = x.reshape(runs, d, ny)[:, ::-1]
            a = self.A[:ny].reshape(ny, d, ny)[:, ::-1].reshape(ny, n).T
            for k in range(steps):
                y[:, d + k] = y[:, k:k + d].reshape(runs, n) @ a + bu[:, k, :ny]
            return y[:, d:].copy()
        At, Ct = self.A.T, self.C.T
        out = np.empty((runs, steps, ny))
        for k in range(steps):
            x = x @ At + bu[:, k]
            out[:, k] = x @ Ct
        return out

    def _companion(self) -> bool:
        """Whether A, B, C have the companion form of delay coordinates (see simulate_runs)."""
        ny, n = self.C.shape
        if self.kind is not ModelKind.DELAY or n % ny or n == ny:
            return False
        return (np.array_equal(self.A[ny:], np.eye(n - ny, n)) and not np.any(self.B[ny:])
                and np.array_equal(self.C, np.eye(ny, n)))

    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.A))))

    def contracted(self, radius: float = 1.0) -> "LinearModel":
        """A delay model whose eigenvalues are all scaled by one factor rho so that the largest
        sits at ``radius`` (itself if already inside). In companion form this is exact and keeps
        the form: the coefficient of y_{k-i} is multiplied by rho^(i+1), B is unchanged. Every
        mode decays a little faster. On the real flights the mode outside is the swing itself,
        identified slightly growing; the default puts it on the unit circle (undamped), which
        costs less NMAE than 0.999 or than moving that pair alone (measured, see the README)."""
        if self.kind is not ModelKind.DELAY:
            raise ValueError("only delay models are contracted")
        r = self.spectral_radius()
        if r <= radius:
            return self
        rho = radius / r
        ny = self.C.shape[0]
        A = self.A.copy()
        for i in range(self.n_delays):
            A[:ny, i * ny:(i + 1) * ny] *= rho ** (i + 1)
        out = dataclasses.replace(self, A=A, params={**self.params, "contracted": {
            "spectral_radius_before": r, "radius": radius, "rho": rho}})
        return out

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        return {"format": MODEL_FORMAT, "version": MODEL_VERSION, "method": self.method, "kind": self.kind.value,
                "axis": self.axis, "ts": self.ts, "n_delays": self.n_delays,
                "output_names": list(self.output_names), "input_names": list(self.input_names),
                "A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(),
                "u_trim": self.u_trim.tolist(), "y_trim": self.y_trim.tolist(), "params": self.params,
                "validation": self.validation, "provenance": self.provenance}

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        # json writes floats with repr(): they load back exactly
        path.write_text(json.dumps(self.to_dict(), indent=1, default=_jsonable, allow_nan=True))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "LinearModel":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except IsADirectoryError:
            raise ModelFileError(f"{path}: is a directory, not a model file") from None
        except OSError as exc:
            raise ModelFileError(f"{path}: cannot read model file: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise ModelFileError(f"{path}: not a text file (a swingdamp model file is JSON)") from None
        except json.JSONDecodeError as exc:
            raise ModelFileError(f"{path}: not a swingdamp model file (invalid JSON at line {exc.lineno}: "
                                 f"{exc.msg})") from None
        return cls.from_dict(d, str(path))

    @classmethod
    def from_dict(cls, d: dict, where: str = "model") -> "LinearModel":
        if not isinstance(d, dict) or d.get("format") != MODEL_FORMAT:
            fmt = d.get("format") if isinstance(d, dict) else None
            raise ModelFileError(f"{where}: not a swingdamp model file (format {fmt!r})")
        if d.get("version") != MODEL_VERSION:
            raise ModelFileError(f"{where}: model file version {d.get('version')!r}; this swingdamp reads version "
                                 f"{MODEL_VERSION}")
        try:
            return cls(A=np.array(d["A"], dtype=float), B=np.array(d["B"], dtype=float),
                       C=np.array(d["C"], dtype=float), ts=float(d["ts"]), kind=ModelKind(d["kind"]), method=d["method"],
                       axis=d.get("axis", "N"), n_delays=int(d.get("n_delays", 1)),
                       output_names=tuple(d["output_names"]), input_names=tuple(d["input_names"]),
                       u_trim=np.array(d["u_trim"], dtype=float), y_trim=np.array(d["y_trim"], dtype=float),
                       params=d.get("params", {}), validation=d.get("validation", {}),
                       provenance=d.get("provenance", {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelFileError(f"{where}: corrupt model file ({type(exc).__name__}: {exc})") from None


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    return str(o)
