"""The fit's summary as a typed result: :class:`FitSummary` (what :func:`swingdamp.fit.pipeline.
fit_logs` found and how well its model predicts), :class:`Stabilised` (the cost of contracting an
unstable model) and :class:`BothAxesSummary` (``fit --axis both``). ``as_dict()`` is the JSON
summary.json, the CLI and the re-identifications carry."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

CONTRACTION = "every eigenvalue scaled by one factor, the largest onto the unit circle (companion form kept)"


@dataclass(frozen=True)
class Stabilised:
    """A DMDc/HAVOK model contracted onto the unit circle (``fit_logs(stabilise=True)``): its
    spectral radius and test NMAE before, its test NMAE after."""

    spectral_radius_before: float
    nmae_before: float
    nmae_after: float
    how: str = CONTRACTION

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True, kw_only=True)
class FitSummary:
    """One model's fit on one axis. Masses in kg, lengths in m, frequencies in Hz; NMAEs are
    fractions of each output's range (v, theta), free-run MAEs in m/s and rad. A field that is
    None does not apply to this fit and is absent from :meth:`as_dict`, whose keys come in the
    fields' order: the data, the delay fit's (q, p), the physical fit's parameters, the test
    figures."""

    method: str  # fit --method: dmdc, havok, whitebox, greybox
    axis: str  # N or E
    protocol: str  # split (held out) or thesis (the thesis author's, in sample)
    filled_samples: int  # missing samples interpolated
    log_swing_hz: list[float] | None = None  # each log's swing frequency, when there are several (one payload)
    sensorless: list[dict] | None = None  # per log without swing angles: what the accelerometer's estimate found
    truncated_rows: int  # rows cut mid-way (a log not closed), dropped
    protocol_options: dict | None = None  # the thesis protocol's options (fit.thesis.ThesisProtocol.options)
    disturbance_fit: str | None = None  # what the disturbance-aware fit did (fit.pipeline.DISTURBANCE_FIT)
    search: dict | None = None  # the (q, p) search: table, complete, seconds, validation_nmae (grid)
    q: int | None = None  # delays (DMDc, HAVOK)
    p: int | None = None  # SVD rank
    vehicle_mass: float | None = None  # m_Q from the flight (white and grey box)
    configured_vehicle_mass: float | None = None
    mass_ratio: float | None = None  # m_p / m_Q
    mass_ratio_source: str | None = None
    mass_warning: str | None = None  # the flight's m_Q is not the configured one
    swing_modes_hz: list[float] | None = None  # several swing modes (a double pendulum)
    mode_warning: str | None = None
    lqr_design_cable_length: float | None = None  # the highest mode's pendulum, the LQR's
    accelerometer: dict | None = None  # the swing estimator's calibration (fit.pipeline.accelerometer_calibration)
    payload_mass: float | None = None
    cable_length: float | None = None
    swing_frequency_hz: float | None = None  # the physical fit's, or (fit --axis both) the axis's swing mode
    estimates: dict | None = None  # the white box's own estimates (its model's params["estimates"])
    stabilised: Stabilised | None = None
    horizon_nmae: float | None = None  # over the MPC's horizon, from its Kalman filter (delay models)
    horizon_nmae_outputs: list[float] | None = None
    nmae: float  # test NMAE, mean over the outputs
    nmae_outputs: list[float]
    freerun_mae: list[float]
    spectral_radius: float
    warning: str | None = None  # the model diverges on the test data
    swing_damping_ratio: float | None = None  # fit --axis both: the axis's swing mode's

    @property
    def physical(self) -> bool:
        """A white or grey box's fit (a cable length), not a delay model's."""
        return self.cable_length is not None

    def as_dict(self) -> dict:
        """The fields that apply, in order; a delay fit's swing mode (fit --axis both) last."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = value.as_dict() if isinstance(value, Stabilised) else value
        if not self.physical:
            for key in ("swing_frequency_hz", "swing_damping_ratio"):
                if key in out:
                    out[key] = out.pop(key)
        return out


@dataclass(frozen=True)
class BothAxesSummary:
    """``fit --axis both``: each axis's fit (with its swing mode) and ``comparison``, the two
    axes compared (fit.pipeline.fit_both_axes)."""

    method: str
    axes: dict[str, FitSummary]
    comparison: dict

    def as_dict(self) -> dict:
        return {"method": self.method, "axis": "both", "axes": {a: s.as_dict() for a, s in self.axes.items()},
                "comparison": self.comparison}
