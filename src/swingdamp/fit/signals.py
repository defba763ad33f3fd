"""Signal preparation: pick the axis, remove trims, split train/validation/test.

Convention (python-control's): arrays here are (n_samples, n_signals) — rows are time.
Outputs y = [v, theta] for the axis (m/s, rad), input u = [a_sp] (m/s^2, the autopilot's
acceleration setpoint during the identification flight).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from swingdamp.logs import FlightLog

AXES = {"N": ("v_n", "theta_n", "a_n_sp"), "E": ("v_e", "theta_e", "a_e_sp")}
TRAIN_FRACTION = 0.6
VALIDATION_FRACTION_OF_TRAIN = 0.25
MAX_GAP_SAMPLES = 3  # missing samples in a row that the fit fills by linear interpolation


class IdentificationError(ValueError):
    """The data cannot identify anything; the message says why."""


@dataclass
class Segment:
    """One contiguous stretch of one log on the Ts grid."""

    t: np.ndarray  # (n,) s
    y: np.ndarray  # (n, 2) [v, theta]
    u: np.ndarray  # (n, 1) [a_sp]
    thrust: np.ndarray  # (n,) normalised collective (NaN if unknown)
    tilt_cos: np.ndarray  # (n,) cos(roll) cos(pitch)
    v_d: np.ndarray  # (n,) m/s
    tilt_tan: np.ndarray  # (n,) the thrust's tilt toward the axis: its horizontal / upward component (NaN: no attitude)
    source: str = ""

    def __len__(self) -> int:
        return len(self.t)

    def slice(self, a: int, b: int) -> "Segment":
        return Segment(self.t[a:b], self.y[a:b], self.u[a:b], self.thrust[a:b], self.tilt_cos[a:b],
                       self.v_d[a:b], self.tilt_tan[a:b], self.source)


@dataclass
class IdData:
    """Prepared data of one or more logs: per-log segments split into train / validation / test.

    ``u_trim`` and ``y_trim`` (means over the training data) are removed from every segment.
    ``train_full`` is train + validation (what the final fit uses); test never overlaps it.
    """

    axis: str
    ts: float
    train: list[Segment]
    validation: list[Segment]
    test: list[Segment]
    u_trim: np.ndarray
    y_trim: np.ndarray
    y_range: np.ndarray  # range of each output over the training data
    sources: list[str] = field(default_factory=list)
    filled: int = 0  # samples interpolated into gaps of at most MAX_GAP_SAMPLES
    protocol: str = "split"  # "split" (held-out test) or "thesis" (in sample: the test lies inside train)
    thesis: object = None  # the thesis protocol's swingdamp.fit.thesis.ThesisData (its units, for DMDc)

    @property
    def train_full(self) -> list[Segment]:
        if self.protocol == "thesis":  # validation is the test, already inside train
            return self.train
        return [_join(a, b) for a, b in zip(self.train, self.validation)]

    @property
    def whole(self) -> list[Segment]:
        """Each log's whole prepared segment (train, validation and test in time order)."""
        if self.protocol == "thesis":
            return self.train
        return [_join(a, b) for a, b in zip(self.train_full, self.test)]


def _join(a: Segment, b: Segment) -> Segment:
    return Segment(*(np.concatenate([getattr(a, f), getattr(b, f)]) for f in
                     ("t", "y", "u", "thrust", "tilt_cos", "v_d", "tilt_tan")), a.source)


def identification_rows(log: FlightLog) -> np.ndarray:
    """Rows of the identification stage flown in OFFBOARD (all rows for imported logs)."""
    stage, mode = log["stage"], log["mode"]
    mask = np.ones(len(log), dtype=bool)
    if any(s for s in stage):
        mask &= np.array([s in ("identification", "") for s in stage])
    if any(m for m in mode):
        mask &= np.array([m in ("OFFBOARD", "") for m in mode])
    return mask


def segment_of(log: FlightLog, axis: str) -> Segment:
    if axis not in AXES:
        raise IdentificationError(f"axis must be N or E, got {axis!r}")
    v, th, a = AXES[axis]
    sel = log.select(identification_rows(log))
    if len(sel) == 0:
        raise IdentificationError(f"{log.meta.get('source', 'log')}: no identification rows")
    tilt = np.cos(sel["roll"]) * np.cos(sel["pitch"])
    tan_n, tan_e = thrust_tilt_tangents(sel["roll"], sel["pitch"], sel["yaw"])
    return Segment(t=sel["t"].astype(float), y=np.column_stack([sel[v], sel[th]]).astype(float),
                   u=sel[a].astype(float).reshape(-1, 1), thrust=sel["thrust"].astype(float),
                   tilt_cos=tilt.astype(float), v_d=sel["v_d"].astype(float),
                   tilt_tan=(tan_n if axis == "N" else tan_e).astype(float), source=str(log.meta.get("source", "")))


def thrust_tilt_tangents(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(tan toward N, tan toward E) of the thrust direction (the body's -z axis in NED, Euler
    angles ZYX in rad): its N and E components over its upward component."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    z_n, z_e, z_d = cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr  # body z in NED
    return -z_n / z_d, -z_e / z_d


def check_segment(seg: Segment, ts: float, min_samples: int) -> None:
    src = seg.source or "log"
    if len(seg) < min_samples:
        raise IdentificationError(f"{src}: only {len(seg)} samples; at least {min_samples} are needed")
    for name, arr in (("velocity", seg.y[:, 0]), ("swing angle", seg.y[:, 1]), ("acceleration setpoint", seg.u[:, 0])):
        bad = ~np.isfinite(arr)
        if bad.any():
            raise IdentificationError(f"{src}: {bad.sum()} missing (NaN) {name} samples, first at t = "
                                      f"{seg.t[np.argmax(bad)]:.2f} s; a swing-angle source is required "
                                      f"(fly with a payload sensor, or fill the holes before fitting)")
    dt = np.diff(seg.t)
    if len(dt) and (np.abs(dt - ts) > 0.5 * ts).any():
        i = int(np.argmax(np.abs(dt - ts) > 0.5 * ts))
        raise IdentificationError(f"{src}: a gap of {dt[i]:.3f} s at t = {seg.t[i]:.2f} s; the data must be on "
                                  f"one Ts = {ts:g} s grid (gaps of up to {MAX_GAP_SAMPLES} samples are filled)")
    if np.std(seg.u[:, 0]) < 1e-3:
        raise IdentificationError(f"{src}: the acceleration setpoint barely moves (std "
                                  f"{np.std(seg.u[:, 0]):.2g} m/s^2): no excitation to identify from")
    if np.std(seg.y[:, 1]) < 1e-4:
        raise IdentificationError(f"{src}: the swing angle does not move: no payload dynamics to identify")


def fill_gaps(seg: Segment, ts: float, max_missing: int = MAX_GAP_SAMPLES) -> tuple[Segment, int]:
    """Put the segment back on its Ts grid: up to ``max_missing`` samples missing in a row
    (ticks lost on the link, or a late companion) are interpolated linearly; a longer gap, or
    one off the grid, is refused naming where. Returns (segment, samples filled)."""
    if len(seg) < 2:
        return seg, 0
    dt = np.diff(seg.t)
    steps = np.rint(dt / ts).astype(int)
    off_grid = (np.abs(dt - steps * ts) > 0.25 * ts) | (steps < 1)
    too_long = steps - 1 > max_missing
    bad = off_grid | too_long
    if bad.any():
        i = int(np.argmax(bad))
        what = f"{steps[i] - 1} samples missing" if not off_grid[i] else "off the Ts grid"
        raise IdentificationError(f"{seg.source or 'log'}: a gap of {dt[i]:.3f} s at t = {seg.t[i]:.2f} s "
                                  f"({what}); at most {max_missing} missing samples in a row are filled")
    if (steps == 1).all():
        return seg, 0
    k = np.concatenate([[0], np.cumsum(steps)])  # each sample's index on the grid
    grid = np.arange(k[-1] + 1)

    def on_grid(x):
        if x.ndim == 1:
            return np.interp(grid, k, x)
        return np.column_stack([np.interp(grid, k, x[:, j]) for j in range(x.shape[1])])
    t = seg.t[0] + grid * ts
    out = Segment(t, on_grid(seg.y), on_grid(seg.u), on_grid(seg.thrust), on_grid(seg.tilt_cos), on_grid(seg.v_d),
                  on_grid(seg.tilt_tan),
                  seg.source)
    return out, int(len(grid) - len(seg))


def smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average (window samples, odd); edges use the available samples."""
    if window <= 1:
        return x
    k = np.ones(window) / window
    pad = window // 2
    xp = np.pad(x, [(pad, pad)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    if x.ndim == 1:
        return np.convolve(xp, k, mode="valid")
    return np.column_stack([np.convolve(xp[:, j], k, mode="valid") for j in range(x.shape[1])])


PROTOCOLS = ("split", "thesis")
# The thesis's protocol for practical flights, as its author's code executes it
# (swingdamp.fit.thesis: every step with its file:line in his scripts).
THESIS_TEST_S = 50.0  # s: its test, 0:Ts:50 (extract_data.m's T_test)


def _segments(logs: list[FlightLog], axis: str, ts: float, min_samples: int) -> tuple[list[Segment], int]:
    if not logs:
        raise IdentificationError("no logs given")
    segs, filled = [], 0
    for log in logs:
        seg, n = fill_gaps(segment_of(log, axis), ts)
        check_segment(seg, ts, min_samples)
        segs.append(seg)
        filled += n
    return segs, filled


def prepare_thesis(logs: list[FlightLog], axis: str = "N", ts: float | None = None,
                   min_samples: int = 200) -> IdData:
    """The thesis author's protocol (:mod:`swingdamp.fit.thesis`) on one log: the whole record
    smoothed (loess on [v, theta], Gaussian on a_sp), train its first 120 s, test its first 50 s
    (in sample; it also chooses (q, p)); the input's record mean and the angle's removed, the
    velocity's not; y_range the smoothed record's. The segments are in SI; ``thesis`` holds the
    same data in the author's units for his DMDc. Comparable with his figures, not with the
    held-out split's."""
    from swingdamp.fit.thesis import ThesisProtocol, prepare as prepare_author, segments_of

    ts = ts or (logs[0].ts if logs else None)  # the first log's header (no logs: _segments says so)
    segs, filled = _segments(logs, axis, ts, min_samples)
    if len(segs) != 1:
        raise IdentificationError(f"the thesis protocol fits one log at a time (its author's pipeline reads one "
                                  f"record), got {len(segs)}")
    seg = segs[0]
    author = prepare_author(seg, ThesisProtocol(ts_s=ts))
    train, test = segments_of(author, seg)
    return IdData(axis=axis, ts=ts, train=[train], validation=[test], test=[test], u_trim=author.u_bar,
                  y_trim=np.array([0.0, author.angle_mean_rad]), y_range=author.y_range_si, sources=[seg.source],
                  filled=filled, protocol="thesis", thesis=author)


def _trims(training: list[Segment]):
    """(u_trim, y_trim, y_range, detrend) of the training segments: the means removed by detrend."""
    u_trim = np.mean(np.concatenate([s.u for s in training]), axis=0)
    y_all = np.concatenate([s.y for s in training])
    y_trim = y_all.mean(axis=0)

    def detrend(s: Segment) -> Segment:
        return Segment(s.t, s.y - y_trim, s.u - u_trim, s.thrust, s.tilt_cos, s.v_d, s.tilt_tan, s.source)
    return u_trim, y_trim, y_all.max(axis=0) - y_all.min(axis=0), detrend


def prepare(logs: list[FlightLog], axis: str = "N", ts: float | None = None, min_samples: int = 200,
            smoothing: int = 1, train_fraction: float = TRAIN_FRACTION) -> IdData:
    """Split each log (first ``train_fraction`` train, of which the last quarter validates; the
    rest test), remove the input and output trims of the training data, optionally smooth."""
    ts = ts or (logs[0].ts if logs else None)  # the first log's header (no logs: _segments says so)
    segs, filled = _segments(logs, axis, ts, min_samples)
    if smoothing > 1:
        segs = [Segment(s.t, smooth(s.y, smoothing), s.u, s.thrust, s.tilt_cos, s.v_d, s.tilt_tan, s.source)
                for s in segs]
    train, val, test = [], [], []
    for s in segs:
        n_train = int(round(train_fraction * len(s)))
        n_fit = int(round((1 - VALIDATION_FRACTION_OF_TRAIN) * n_train))
        train.append(s.slice(0, n_fit))
        val.append(s.slice(n_fit, n_train))
        test.append(s.slice(n_train, len(s)))
    u_trim, y_trim, y_range, detrend = _trims([_join(a, b) for a, b in zip(train, val)])
    return IdData(axis=axis, ts=ts, train=[detrend(s) for s in train], validation=[detrend(s) for s in val],
                  test=[detrend(s) for s in test], u_trim=u_trim, y_trim=y_trim, y_range=y_range,
                  sources=[s.source for s in segs], filled=filled)
