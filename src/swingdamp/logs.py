"""Flight logs: the record of a flight on the Ts grid of vehicle time.

On disk a log is a CSV (one row per Ts, SI units, radians, NED) plus a JSON sidecar with the
plan, the scenario if known, versions, start time and status. :class:`FlightLogWriter` writes
rows as they come and flushes at least once a second, so a killed process loses at most a
second. Readers turn our CSV, the real-flight CSV format of ``shared/data/real-flights`` and PX4
ULog files into the same :class:`FlightLog`.
"""

from __future__ import annotations

import contextvars
import csv
import datetime as _dt
import functools
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


FORMAT = "swingdamp-flightlog"
VERSION = 1

# name -> unit; the core columns every log has (NaN where unknown).
COLUMNS: dict[str, str] = {
    "t": "s (vehicle time, the Ts grid)",
    "t_meas": "s (vehicle time of the autopilot's sample used: its own timestamp)",
    "v_n": "m/s", "v_e": "m/s", "v_d": "m/s",
    "p_n": "m", "p_e": "m", "p_d": "m",
    "theta_n": "rad", "theta_e": "rad",
    "a_n_sp": "m/s^2 (autopilot's acceleration setpoint)", "a_e_sp": "m/s^2", "a_d_sp": "m/s^2",
    "sp_v_n": "m/s (sent)", "sp_v_e": "m/s (sent)", "sp_a_n": "m/s^2 (sent)", "sp_a_e": "m/s^2 (sent)",
    "sp_p_d": "m (sent)",
    "thrust": "normalised", "roll": "rad", "pitch": "rad", "yaw": "rad",
    "f_x": "m/s^2 (specific force, body FRD: HIGHRES_IMU)", "f_y": "m/s^2", "f_z": "m/s^2",
    "mode": "PX4 mode name", "stage": "flight stage", "step": "step index (0 = none)",
    "filled": "1 = a tick the companion missed, interpolated from the autopilot's own samples",
}
TEXT_COLUMNS = {"mode", "stage"}


class LogFormatError(ValueError):
    """A file is not a flight log we can read; the message says why."""


def median_interval(t: np.ndarray) -> float:
    """The median spacing (s) of the times ``t``: the Ts of a log whose header does not say;
    NaN with fewer than two times."""
    return float(np.median(np.diff(t))) if len(t) > 1 else math.nan


@dataclass
class FlightLog:
    """Columns of equal length (numpy arrays; ``mode`` and ``stage`` are strings).

    ``meta`` holds the sidecar: ``ts``, ``source``, plan, scenario, versions, status.
    """

    data: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = {len(v) for v in self.data.values()}
        if len(n) > 1:
            raise LogFormatError(f"columns of different lengths: {sorted(n)}")
        for name in COLUMNS:
            if name not in self.data:
                self.data[name] = (np.full(len(self), "", dtype=object) if name in TEXT_COLUMNS
                                   else np.full(len(self), np.nan))

    def __len__(self) -> int:
        return len(next(iter(self.data.values()))) if self.data else 0

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    @property
    def ts(self) -> float:
        """Ts (s): the header's, else the median spacing of the ``t`` column."""
        return float(self.meta["ts"]) if "ts" in self.meta else median_interval(self.data["t"])

    def select(self, mask: np.ndarray) -> "FlightLog":
        return FlightLog({k: v[mask] for k, v in self.data.items()}, dict(self.meta))

    def to_csv(self, path: str | Path) -> Path:
        """Write CSV + sidecar (overwrites)."""
        path = Path(path)
        extra = [c for c in self.data if c not in COLUMNS]
        with FlightLogWriter(path, {**self.meta, "ts": self.ts}, extra_columns=extra) as w:
            for i in range(len(self)):
                w.append({k: v[i] for k, v in self.data.items()})
        return path


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if v is None:
        return "nan"
    f = float(v)
    return repr(f) if math.isfinite(f) else ("nan" if f != f else ("inf" if f > 0 else "-inf"))


def versions() -> dict[str, str]:
    """The versions of Python and the packages a result depends on (looked up once per process:
    the package metadata scan costs tens of ms, too much to repeat in flight)."""
    return dict(_versions())


@functools.lru_cache(maxsize=1)
def _versions() -> tuple[tuple[str, str], ...]:
    from importlib import metadata
    out = {"python": platform.python_version()}
    for dist in ("swingdamp", "pymavlink", "numpy", "scipy", "daqp", "osqp", "filterpy", "matplotlib"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return tuple(out.items())


def sidecar_path(csv_path: str | Path) -> Path:
    return Path(csv_path).with_suffix(".json")


def _write_json_atomic(path: Path, obj: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=_json_default))
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "__dataclass_fields__"):
        import dataclasses
        return dataclasses.asdict(o)
    if hasattr(o, "name"):
        return o.name
    return str(o)


ROW_SINK: contextvars.ContextVar = contextvars.ContextVar("swingdamp_row_sink", default=None)
"""Where every :class:`FlightLogWriter` opened in this context also hands its rows: an object
with ``opened(path, columns, meta) -> key``, ``row(key, cells)`` (the row's CSV text, column for
column, as written: a list the writer is done with, the sink may change it) and
``closed(key, status)``; None = none. Set around a run by :func:`swingdamp.cli.fly` and
:func:`swingdamp.sim.campaign.run_point` for the live view and ``run.mcap``
(:mod:`swingdamp.telemetry.live_view`); a sink must return at once (it is called on the tick)."""

PREDICTION_SINK: contextvars.ContextVar = contextvars.ContextVar("swingdamp_prediction_sink", default=None)
"""Where the damping stage hands what its controllers predict (:func:`prediction_sink`): an object
with ``controller(name, ctl) -> feed or None``, called as a controller's flight starts, and
``feed(t_s, measurement, reference)`` called on each tick the controller stepped, right after
its step (:class:`swingdamp.telemetry.live_view.Predictions`: the MPC's horizon and its model's one-step
prediction, at 10 Hz of vehicle time). It must not change the controller, and return at once."""


def prediction_sink():
    """PREDICTION_SINK's object; when none is set, the ROW_SINK's if it takes predictions too (the
    live view: one object for both, set by ``fly`` as the row sink); else None."""
    sink = PREDICTION_SINK.get()
    if sink is None:
        sink = ROW_SINK.get()
        if not callable(getattr(sink, "controller", None)):
            return None
    return sink


class FlightLogWriter:
    """Incremental CSV + JSON sidecar. Rows are dicts of column -> value; missing = NaN.
    ``meta`` must hold ``ts``, the plan's Ts (s): the header every reader takes Ts from."""

    def __init__(self, path: str | Path, meta: dict[str, Any], extra_columns=(),
                 flush_every_s: float = 1.0):
        if "ts" not in meta:
            raise ValueError(f"{path}: a flight log's header needs 'ts' (the plan's sample time, s)")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = list(COLUMNS) + [c for c in extra_columns if c not in COLUMNS]
        self._defaults = [(c, "" if c in TEXT_COLUMNS else math.nan) for c in self.columns]  # a missing cell's value
        self.meta = {"format": FORMAT, "version": VERSION, "columns": self.columns,
                     "units": COLUMNS, "start_time": _dt.datetime.now(_dt.timezone.utc).isoformat(),
                     "versions": versions(),
                     "status": "incomplete: recording (the log was not closed: the companion stopped mid-flight)"}
        self.meta.update(meta)
        self.meta["columns"] = self.columns
        self.rows = 0
        self._file = open(self.path, "w", newline="")
        self._csv = csv.writer(self._file)
        self._csv.writerow(self.columns)
        self._file.flush()
        self._flush_every = flush_every_s
        self._last_flush = time.monotonic()
        _write_json_atomic(sidecar_path(self.path), self.meta)
        self._sink = ROW_SINK.get()
        self._sink_key = self._sink.opened(self.path, self.columns, self.meta) if self._sink is not None else None

    def append(self, row: dict[str, Any]) -> None:
        get = row.get  # a float is its repr (nan, inf and -inf too, as _fmt writes them), on every tick
        cells = [repr(v) if type(v := get(c, d)) is float else _fmt(v) for c, d in self._defaults]
        self._csv.writerow(cells)
        if self._sink is not None:
            self._sink.row(self._sink_key, cells)
        self.rows += 1
        now = time.monotonic()
        if now - self._last_flush >= self._flush_every:
            self._file.flush()
            self._last_flush = now

    def flush(self) -> None:
        self._file.flush()

    def close(self, status: str = "ok", **summary) -> None:
        if self._file.closed:
            return
        self._file.flush()
        self._file.close()
        self.meta.update(status=status, rows=self.rows, end_time=_dt.datetime.now(_dt.timezone.utc).isoformat(),
                         **summary)
        _write_json_atomic(sidecar_path(self.path), self.meta)
        if self._sink is not None:
            self._sink.closed(self._sink_key, status)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close("ok" if exc_type is None else f"failed: {exc}")


# ---------------------------------------------------------------------- readers

def read_log(path: str | Path, ts: float | None = None) -> FlightLog:
    """Read any supported log: our CSV, the real-flight CSV, or a PX4 ULog (.ulg). ``ts`` (s) is
    the grid a ULog is resampled on (:func:`read_ulog`; required for one: the caller gives the
    plan's Ts); a CSV's Ts is its own."""
    path = Path(path)
    if not path.exists():
        raise LogFormatError(f"{path}: no such file")
    if path.is_dir():
        raise LogFormatError(f"{path}: is a directory; give the flight log's CSV (or .ulg) file")
    if path.suffix.lower() == ".ulg":
        if ts is None:
            raise LogFormatError(f"{path}: a PX4 ULog has no Ts of ours: give the grid (s) to resample it on")
        return read_ulog(path, ts=ts)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            header = next(csv.reader(f), None)
    except UnicodeDecodeError:
        raise LogFormatError(f"{path}: not a text file (flight logs are CSV, or PX4 ULog named .ulg)") from None
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read: {exc.strerror}") from None
    if not header:
        raise LogFormatError(f"{path}: empty file")
    try:
        if header[0] == "t" and "v_n" in header:
            return read_swingdamp_csv(path)
        if "angle.x" in header and "vel.x" in header:
            return read_real_flight_csv(path)
    except UnicodeDecodeError:
        raise LogFormatError(f"{path}: not a text file past its header (a damaged log?)") from None
    raise LogFormatError(f"{path}: unknown CSV header {header[:6]}...; expected a swingdamp flight log "
                         f"(t, v_n, ...) or the real-flight format (time, angle.x, angle.y, vel.x, ...)")


def read_swingdamp_csv(path: str | Path) -> FlightLog:
    path = Path(path)
    side = sidecar_path(path)
    meta = json.loads(side.read_text()) if side.exists() else {}
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    truncated = 0
    if body and len(body[-1]) != len(header):  # a row cut by a crash: dropped, and said so
        body = body[:-1]
        truncated = 1
    if any(len(r) != len(header) for r in body):
        bad = next(i for i, r in enumerate(body) if len(r) != len(header))
        raise LogFormatError(f"{path}:{bad + 2}: {len(body[bad])} fields where the header has {len(header)}")
    cols = list(zip(*body)) if body else [[] for _ in header]
    data = {}
    for name, values in zip(header, cols):
        if name in TEXT_COLUMNS:
            data[name] = np.array(values, dtype=object)
        else:
            try:
                data[name] = np.array([float(v) if v != "" else math.nan for v in values])
            except ValueError as exc:
                raise LogFormatError(f"{path}: column {name}: {exc}") from None
    if "ts" not in meta and len(body) > 1:  # a log without a header: its t column's spacing
        meta["ts"] = median_interval(data["t"])
    meta["source"] = str(path)
    meta["truncated_rows"] = truncated
    return FlightLog(data, meta)


def read_real_flight_csv(path: str | Path) -> FlightLog:
    """The real-flight CSV (README of shared/data/real-flights): angles in degrees with
    angle.x = -theta_E and angle.y = theta_N; velocities NED; acc_sp the position controller's
    output."""
    path = Path(path)
    raw = np.genfromtxt(path, delimiter=",", names=True, dtype=float, deletechars="")
    if raw.size == 0:
        raise LogFormatError(f"{path}: no rows")
    t = raw["time"]
    data = {
        "t": t - t[0],
        "v_n": raw["vel.x"], "v_e": raw["vel.y"], "v_d": raw["vel.z"],
        "theta_n": np.radians(raw["angle.y"]), "theta_e": -np.radians(raw["angle.x"]),
        "a_n_sp": raw["acc_sp.x"], "a_e_sp": raw["acc_sp.y"], "a_d_sp": raw["acc_sp.z"],
        "sp_v_n": raw["vel_sp.x"], "sp_v_e": raw["vel_sp.y"],
    }
    n = len(t)
    data["mode"] = np.full(n, "OFFBOARD", dtype=object)
    data["stage"] = np.full(n, "identification", dtype=object)
    meta = {"format": FORMAT, "version": VERSION, "ts": median_interval(t), "source": str(path),
            "source_format": "real-flight-csv", "time_offset_s": float(t[0])}
    return FlightLog(data, meta)


def read_ulog(path: str | Path, ts: float, payload_topic: str | None = None) -> FlightLog:
    """A PX4 ULog resampled onto the ``ts`` grid (s) of its vehicle_local_position (a ULog has no
    Ts of ours: the caller gives the plan's, e.g. ``swingdamp fit`` the plan default's).

    Uses vehicle_local_position (velocity, position), vehicle_local_position_setpoint
    (acceleration and velocity setpoints, thrust), vehicle_attitude (roll, pitch, yaw),
    sensor_combined (the specific force, averaged over each Ts) and, where
    present, a payload-angle topic (``payload_topic``, or the first topic whose name contains
    "payload", with fields theta_n/theta_e or x/y in rad).
    """
    from pyulog import ULog

    ts = float(ts)
    try:
        ulog = ULog(str(path))
    except Exception as exc:  # pyulog raises assorted errors on bad files
        raise LogFormatError(f"{path}: not a readable ULog: {exc}") from None
    topics = {}
    for d in ulog.data_list:
        topics.setdefault(d.name, d)
    if "vehicle_local_position" not in topics:
        raise LogFormatError(f"{path}: ULog has no vehicle_local_position")
    lp = topics["vehicle_local_position"].data
    t_us = lp["timestamp"].astype(float)
    grid = np.arange(t_us[0], t_us[-1], ts * 1e6)

    def interp(topic, field_name, hold=False):
        d = topics.get(topic)
        if d is None or field_name not in d.data:
            return np.full(len(grid), np.nan)
        tt = d.data["timestamp"].astype(float)
        y = d.data[field_name].astype(float)
        if hold:
            idx = np.clip(np.searchsorted(tt, grid, side="right") - 1, 0, len(tt) - 1)
            out = y[idx]
            out[grid < tt[0]] = np.nan
            return out
        out = np.interp(grid, tt, y)
        out[(grid < tt[0]) | (grid > tt[-1])] = np.nan
        return out

    def averaged(topic, field_name):
        """The mean of a fast topic's samples over each Ts around the grid point (the IMU's
        vibration would alias into a plain interpolation)."""
        d = topics.get(topic)
        if d is None or field_name not in d.data:
            return np.full(len(grid), np.nan)
        tt = d.data["timestamp"].astype(float)
        c = np.concatenate([[0.0], np.cumsum(d.data[field_name].astype(float))])
        lo = np.searchsorted(tt, grid - ts * 0.5e6)
        hi = np.searchsorted(tt, grid + ts * 0.5e6)
        n = hi - lo
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, (c[hi] - c[lo]) / n, np.nan)

    data = {"t": (grid - grid[0]) * 1e-6}
    for i, col in enumerate(("f_x", "f_y", "f_z")):  # body FRD specific force
        data[col] = averaged("sensor_combined", f"accelerometer_m_s2[{i}]")
    for col, fld in (("v_n", "vx"), ("v_e", "vy"), ("v_d", "vz"), ("p_n", "x"), ("p_e", "y"), ("p_d", "z")):
        data[col] = interp("vehicle_local_position", fld)
    sp = "vehicle_local_position_setpoint"
    for col, fld in (("a_n_sp", "acceleration[0]"), ("a_e_sp", "acceleration[1]"), ("a_d_sp", "acceleration[2]"),
                     ("sp_v_n", "vx"), ("sp_v_e", "vy")):
        data[col] = interp(sp, fld, hold=True)
    tx, ty, tz = (interp(sp, f"thrust[{i}]", hold=True) for i in range(3))
    data["thrust"] = np.sqrt(tx ** 2 + ty ** 2 + tz ** 2)
    q = [interp("vehicle_attitude", f"q[{i}]") for i in range(4)]
    w, x, y, z = q
    data["roll"] = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    data["pitch"] = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    data["yaw"] = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    name = payload_topic or next((n for n in topics if "payload" in n.lower()), None)
    if name is not None:
        fields = topics[name].data
        fn, fe = ("theta_n", "theta_e") if "theta_n" in fields else ("x", "y")
        data["theta_n"] = interp(name, fn)
        data["theta_e"] = interp(name, fe)
    meta = {"format": FORMAT, "version": VERSION, "ts": ts, "source": str(path), "source_format": "ulog",
            "payload_topic": name, "time_offset_s": float(grid[0] * 1e-6)}
    return FlightLog(data, meta)
