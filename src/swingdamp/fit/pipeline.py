"""From flight logs to a validated model: the one place the CLI (and the demo) fit through."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from swingdamp.fit.dmdc import DMDc
from swingdamp.fit.double_pendulum import double_pendulum_fit
from swingdamp.fit.greybox import fit_greybox
from swingdamp.fit.havok import HAVOK
from swingdamp.fit.metrics import freerun_mae, horizon_nmae, nmae
from swingdamp.fit.model import LinearModel, ModelKind
from swingdamp.fit.online import hover_thrust_of
from swingdamp.fit.physical import Airframe
from swingdamp.fit.search import search
from swingdamp.fit.signals import PROTOCOLS, IdData, IdentificationError, prepare, prepare_thesis
from swingdamp.fit.summary import BothAxesSummary, FitSummary, Stabilised
from swingdamp.fit.whitebox import fit_whitebox
from swingdamp.logs import FlightLog

PX4_DEFAULT_VELOCITY_GAINS = {"MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_I_ACC": 0.4, "MPC_XY_VEL_D_ACC": 0.2}


# Measured on S4 (m1 0.2, m2 0.1 kg, l1 0.5, l2 0.6 m; modes 0.58 and 1.12 Hz), in lockstep: an
# LQR designed on the first mode leaves the second undamped (its feedback rings at 1.35 Hz,
# 1.5-2.4 deg, in 3 of 4 steps), and a notch at the second mode made it worse; designed on the
# second mode's equivalent pendulum it damps both, in 1.7-2.0 first-mode periods.
LQR_MODE_NOTE = "the LQR is designed on the highest swing mode"


# Issue 29, item 4: fits that survive wind. What wind does to today's fits, measured on the plant
# (benchmarks/wind_flights.py: S3, l = 2 m, with 4 m/s RMS gusts, against the same flight calm):
# see benchmarks/real_flights.py's wind rows. The disturbance-aware fit (fit_logs(disturbance=True)):
DISTURBANCE_WINDOW_S = 4.0  # one unknown input offset per 4 s of data (DMDc; grey box: per shooting window)


@dataclass(frozen=True)
class Estimator:
    """One identification method, registered in :data:`ESTIMATORS` by its name (``fit
    --method``): what kind of model it gives and how :func:`fit_logs` fits it. A DELAY
    estimator's ``make(q, p, offset_window)`` is the regression (:class:`swingdamp.fit.dmdc.
    DMDc`, :class:`swingdamp.fit.havok.HAVOK`), searched over (q, p); a PHYSICAL one is the
    white box (RLS mass, FFT length), ``refine``d by the grey box's shooting fit."""

    method: str
    kind: ModelKind
    disturbance_fit: str  # what the disturbance-aware fit does for it (FitSummary.disturbance_fit)
    make: Callable | None = None  # DELAY: (q, p, offset_window) -> an estimator with fit(segments).to_model(ts, ...)
    offset_window: bool = False  # DELAY: the disturbance-aware fit eliminates an input offset per window
    thesis: bool = False  # the thesis author's own protocol exists for it (swingdamp.fit.thesis)
    refine: bool = False  # PHYSICAL: the white box refined by the grey box's shooting fit

    @property
    def delay(self) -> bool:
        return self.kind is ModelKind.DELAY


ESTIMATORS: dict[str, Estimator] = {e.method: e for e in (
    Estimator("dmdc", ModelKind.DELAY,
              f"an input offset per {DISTURBANCE_WINDOW_S:g} s eliminated from the regression; (q, p) by the "
              f"MPC's horizon NMAE on the validation data",
              make=lambda q, p, window: DMDc(q, p, offset_window=window), offset_window=True, thesis=True),
    Estimator("havok", ModelKind.DELAY, "(q, p) by the MPC's horizon NMAE on the validation data",
              make=lambda q, p, window: HAVOK(q, p)),
    Estimator("whitebox", ModelKind.PHYSICAL,
              "none (the white box's estimates are the swing's frequency and the swing's pull)"),
    Estimator("greybox", ModelKind.PHYSICAL,
              f"an input offset per {DISTURBANCE_WINDOW_S:g} s shooting window, fitted with the parameters",
              refine=True),
)}
METHODS = tuple(ESTIMATORS)
DISTURBANCE_FIT = {name: e.disturbance_fit for name, e in ESTIMATORS.items()}


def velocity_gains_of(log: FlightLog) -> tuple[float, float, float] | None:
    """(P, I, D) the autopilot flew the identification with, from our log's plan; None if unknown."""
    plan = log.meta.get("plan")
    if not isinstance(plan, dict):
        return None
    gains = dict(PX4_DEFAULT_VELOCITY_GAINS)
    ident = plan.get("identification") or {}
    for name, value in ident.get("gains", []) or []:
        gains[name] = float(value)
    return gains["MPC_XY_VEL_P_ACC"], gains["MPC_XY_VEL_I_ACC"], gains["MPC_XY_VEL_D_ACC"]


def _provenance(logs: list[FlightLog]) -> dict:
    out = []
    for log in logs:
        src = log.meta.get("source", "")
        entry = {"source": src, "rows": len(log)}
        p = Path(src)
        if p.is_file():
            entry["sha256"] = hashlib.sha256(p.read_bytes()).hexdigest()
        out.append(entry)
    return {"logs": out}


# Logs of one payload measure the same swing within about 1 % (swingdamp.fit.swing_mode); the
# real l = 1 m and l = 2 m flights differ by 41 %. Fitted together they gave an NMAE of 0.080, worse
# than either alone (0.050, 0.034): one linear model cannot be two pendulums.
SAME_PAYLOAD_TOLERANCE = 0.10


def same_payload(data: IdData) -> list[float]:
    """Each log's swing frequency (Hz); IdentificationError when two differ by more than
    SAME_PAYLOAD_TOLERANCE: the logs carry different payloads and must be fitted one by one."""
    from swingdamp.fit.swing_mode import fit_swing_mode

    segments = data.whole
    if len(segments) < 2:
        return []
    freqs = [fit_swing_mode(seg.y[:, 1], seg.y[:, 0], data.ts).frequency_hz for seg in segments]
    lo, hi = int(np.argmin(freqs)), int(np.argmax(freqs))
    if freqs[hi] > freqs[lo] * (1 + SAME_PAYLOAD_TOLERANCE):
        name = lambda i: Path(data.sources[i] or f"log {i + 1}").name  # noqa: E731
        raise IdentificationError(
            f"the logs carry different payloads: the swing is {freqs[lo]:.3f} Hz in {name(lo)} and {freqs[hi]:.3f} Hz "
            f"in {name(hi)} ({freqs[hi] / freqs[lo] - 1:.0%} apart); one model cannot fit both, fit each on its own")
    return freqs


def sensorless_logs(logs: list[FlightLog], axis: str,
                    calibrate: bool = False) -> tuple[list[FlightLog], list[dict], list[dict]]:
    """The logs, those without swing angles given angles estimated from their accelerometer
    (:mod:`swingdamp.fit.sensorless`); what that estimate found per log; and the
    accelerometer's calibration (what the swing estimator inverts the specific force with) of
    every log without angles and, with ``calibrate``, of those with them."""
    from swingdamp.fit.sensorless import calibrate_with_angles, calibration_of, has_swing_angles, \
        with_estimated_angles

    out, found, calibrations = [], [], []
    for log in logs:
        if has_swing_angles(log, axis):
            out.append(log)
            cal = calibrate_with_angles(log) if calibrate else None
            if cal is not None:
                calibrations.append(cal)
            continue
        est, cable = with_estimated_angles(log)
        out.append(est)
        found.append({"source": str(log.meta.get("source", "")), "cable_length": cable.cable_length_m,
                      "swing_frequency_hz": cable.frequency_hz, "mass_ratio": cable.mass_ratio,
                      "fit_rms": cable.rms_error, "samples": cable.samples})
        calibrations.append(calibration_of(cable))
    return out, found, calibrations


def accelerometer_calibration(calibrations: list[dict]) -> dict | None:
    """The logs' calibrations in one: each term averaged, weighted by the logs' samples."""
    if not calibrations:
        return None
    w = np.array([c["samples"] for c in calibrations], dtype=float)
    out = {k: float(np.average([c[k] for c in calibrations], weights=w))
           for k in ("mass_ratio", "drag_per_g", "quadratic_drag_per_g")}
    out["bias"] = np.average([c["bias"] for c in calibrations], axis=0, weights=w).tolist()
    out["from"] = ", ".join(sorted({c["from"] for c in calibrations}))
    return out


def fit_logs(logs: list[FlightLog], method: str = "dmdc", axis: str = "N", q: int | None = None,
             p: int | None = None, payload_mass_kg: float | None = None, airframe: Airframe = Airframe(),
             max_points: int | None = None, stabilise: bool = False,
             protocol: str = "split", disturbance: bool = False) -> tuple[LinearModel, FitSummary]:
    """Fit ``method`` to the logs and validate. ``protocol`` "split" (the default): train on the
    first 60 % of each log, test on the rest; "thesis": the thesis author's in-sample protocol on
    one log as his code executes it (:mod:`swingdamp.fit.thesis`: for DMDc his units, error and
    (q, p) sweep; the other methods get his data preparation and our error), for comparison
    with his figures; the summary's ``protocol_options`` name what distinguishes it.
    ``stabilise``: a DMDc/HAVOK model with eigenvalues outside the unit circle is contracted
    onto the unit circle (:meth:`LinearModel.contracted`); the summary gives the NMAE before
    and after (the cost of doing it). ``disturbance``: the fit for flights in wind
    (DISTURBANCE_FIT): DMDc with an input offset per DISTURBANCE_WINDOW_S and (q, p) chosen by
    the MPC's horizon NMAE, HAVOK chosen by it, the grey box with an input offset per shooting
    window; the summary's ``disturbance_fit`` says which."""
    est_spec = ESTIMATORS.get(method)
    if est_spec is None:
        raise IdentificationError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if protocol not in PROTOCOLS:
        raise IdentificationError(f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    logs, sensorless, calibrations = sensorless_logs(logs, axis, calibrate=not est_spec.delay)
    data = prepare(logs, axis) if protocol == "split" else prepare_thesis(logs, axis)
    modes = same_payload(data)
    found = dict(method=method, axis=axis, protocol=protocol, filled_samples=data.filled,  # FitSummary's fields
                 log_swing_hz=modes or None, sensorless=sensorless or None,
                 truncated_rows=sum(int(log.meta.get("truncated_rows", 0)) for log in logs))
    common = dict(axis=axis, u_trim=data.u_trim, y_trim=data.y_trim, output_names=(f"v_{axis.lower()}",
                                                                                   f"theta_{axis.lower()}"),
                  input_names=(f"a_{axis.lower()}_sp",), provenance=_provenance(logs))
    if protocol == "thesis":
        found["protocol_options"] = data.thesis.protocol.options()
    window = None
    if disturbance:
        if protocol != "split":
            raise IdentificationError("the disturbance-aware fit is for the held-out split protocol only")
        window = int(round(DISTURBANCE_WINDOW_S / data.ts)) if est_spec.offset_window else None
        found["disturbance_fit"] = est_spec.disturbance_fit
    if est_spec.delay:
        if (q is None or p is None) and not (data.thesis is not None and est_spec.thesis):
            result = search(data, method, max_points=max_points, criterion="horizon" if disturbance else "nmae",
                            offset_window=window)
            q = q or result.q
            p = p or result.p
            found["search"] = {"table": [list(r) for r in result.table], "complete": result.complete,
                               "seconds": result.seconds, "validation_nmae": result.validation_nmae}
        if data.thesis is not None and est_spec.thesis:
            return _fit_thesis_dmdc(data, q, p, common, found, stabilise)
        est = est_spec.make(q, p, window).fit(data.train_full)
        model = est.to_model(data.ts, **common)
        model.params["svd_rank"] = int(p)  # p: a re-fit at the same (q, p) needs it (n_states is q x outputs)
        found.update(q=q, p=p)
    else:
        gains = velocity_gains_of(logs[0])
        cal = accelerometer_calibration(calibrations)
        # no log with swing angles: m_p / m_Q is the accelerometer's (the swing's pull on the vehicle
        # would be measured on angles estimated from that same accelerometer)
        ratio = cal["mass_ratio"] if cal is not None and len(sensorless) == len(logs) else None
        model, params = fit_whitebox(data, airframe, payload_mass_kg, velocity_gains=gains, mass_ratio=ratio)
        est = model.params.get("estimates", {})
        found.update(vehicle_mass=params.vehicle_mass_kg, configured_vehicle_mass=airframe.mass_kg,
                     mass_warning=est.get("warning"))
        if "mass_ratio" in est:
            found["mass_ratio"] = est["mass_ratio"]
            found["mass_ratio_source"] = est.get("mass_ratio_source", "the swing's pull")
        if "mode_warning" in est:
            found["swing_modes_hz"] = est["swing_modes_hz"]
            found["mode_warning"] = est["mode_warning"]
        shooting = dict(window_s=DISTURBANCE_WINDOW_S, window_offsets=True) if disturbance else {}
        if est_spec.refine:
            model, params, _ = fit_greybox(data, params, **shooting)
        if "swing_modes_hz" in est:
            # several modes (a double pendulum): the model is the first mode's, and the LQR is
            # designed on the highest mode's equivalent pendulum (LQR_MODE_NOTE)
            model.params["swing_modes_hz"] = est["swing_modes_hz"]
            _, top = fit_whitebox(data, airframe, payload_mass_kg, velocity_gains=gains, mode=-1, mass_ratio=ratio)
            if est_spec.refine:
                _, top, _ = fit_greybox(data, top, **shooting)
            model.params["lqr_design"] = dataclasses.asdict(top)
            found["lqr_design_cable_length"] = top.cable_length_m
            if est_spec.refine:  # both modes in one grey box: MinTime's transfers (ident.double_pendulum)
                model.params.update(double_pendulum_fit(data, params, est["swing_modes_hz"]))
        model.axis, model.u_trim, model.y_trim = axis, data.u_trim, data.y_trim
        model.output_names, model.input_names = common["output_names"], common["input_names"]
        model.provenance = common["provenance"]
        if cal is not None:  # the swing estimator's inversion (swingdamp.control.swing_estimator)
            model.params["accelerometer"] = cal
            found["accelerometer"] = cal
        hover = [h for h in (hover_thrust_of(log) for log in logs) if math.isfinite(h)]
        if hover:  # the weight it flew with: the swing estimator's test of whether the payload is there
            model.params["hover_thrust"] = float(np.mean(hover))
        found.update(payload_mass=params.payload_mass_kg, cable_length=params.cable_length_m,
                     swing_frequency_hz=params.swing_frequency_hz)
        if not est_spec.refine:  # the white box's own estimates
            found["estimates"] = model.params.get("estimates", {})
    score, per = nmae(model, data.test, data.y_range)
    if stabilise and est_spec.delay and model.spectral_radius() > 1.0:
        before = model.spectral_radius()
        model = model.contracted()
        unstable_score = score
        score, per = nmae(model, data.test, data.y_range)
        found["stabilised"] = Stabilised(before, unstable_score, score)
    free = freerun_mae(model, data.test)
    if model.kind is ModelKind.DELAY:
        try:  # the error the MPC sees: its horizon, from its own estimate of state and disturbance
            h, h_per = horizon_nmae(model, data.test, data.y_range)
            found.update(horizon_nmae=h, horizon_nmae_outputs=h_per.tolist())
        except ValueError:
            pass
    model.validation = {"nmae": score, "nmae_outputs": per.tolist(), "freerun_mae": free.tolist(),
                        "test_samples": int(sum(len(s) for s in data.test)),
                        "train_samples": int(sum(len(s) for s in data.train_full)),
                        "spectral_radius": model.spectral_radius()}
    return model, _summary(found, model, score, per, free)


def _summary(found: dict, model: LinearModel, score: float, per: np.ndarray, free: np.ndarray) -> FitSummary:
    """The fit's summary: what it found (``found``, FitSummary's fields) and its model's test figures."""
    return FitSummary(**found, nmae=score, nmae_outputs=per.tolist(), freerun_mae=free.tolist(),
                      spectral_radius=model.spectral_radius(),
                      warning=None if np.isfinite(score) else "the model diverges on the test data")


def _fit_thesis_dmdc(data: IdData, q: int | None, p: int | None, common: dict, found: dict,
                     stabilise: bool) -> tuple[LinearModel, FitSummary]:
    """DMDc under the thesis author's protocol, in his units, with his error and his (q, p) sweep
    (:mod:`swingdamp.fit.thesis`); the model handed back in SI with his trims."""
    from swingdamp.fit import thesis

    td = data.thesis
    if q is None or p is None:
        t0 = time.perf_counter()
        result = thesis.sweep(td, qs=[q] if q else None, ranks=[p] if p else None)
        q, p = result.q, result.p
        found["search"] = {"table": [list(r[:3]) for r in result.table], "complete": True,
                           "seconds": time.perf_counter() - t0, "validation_nmae": result.nmae,
                           "grid": "the author's: q = 50:10:120, p = 2..q, scored on the test data"}
    AB = thesis.fit(td, q, p)
    kw = {k: v for k, v in common.items() if k not in ("u_trim", "y_trim")}
    model = thesis.to_model(AB, td, q, p, **kw)
    per = thesis.free_run_nmae(AB[None], td, q)[0]
    score = float(per.mean())
    found.update(q=q, p=p)
    if stabilise and model.spectral_radius() > 1.0:
        before, unstable_score = model.spectral_radius(), score
        model = model.contracted()
        score, per = thesis.model_nmae(model, td)
        found["stabilised"] = Stabilised(before, unstable_score, score)
    # no MPC-horizon error: in sample it says nothing, and its Kalman design on 2q = 100-240 states
    # costs 15 s or more
    free = freerun_mae(model, data.test)
    model.validation = {"nmae": score, "nmae_outputs": per.tolist(), "freerun_mae": free.tolist(),
                        "test_samples": len(td.y_test), "train_samples": len(td.y_train),
                        "spectral_radius": model.spectral_radius(), "metric": "the thesis author's (run_model.m)"}
    return model, _summary(found, model, score, per, free)


# Issue 29, item 3: on a flight exciting both axes, the swing has one frequency (one cable) and the
# fits should be alike; these are the targets benchmarks/real_flights.py and the tests hold them to.
# Measured on the real two-axis flight (manual steps, swings up to 31 deg): 0.4864 Hz on both axes;
# NMAE N 0.138, E 0.171 (searched; 1.23x). Why E is worse, looked for: not the angles' frame or
# sign (each angle answers its own axis's acceleration with a positive gain, the other's under
# 0.9 deg of rotation), nor the vehicle (a_sp -> dv/dt gains 0.74 / 0.77, lags 3 / 4 ticks, drag
# alike); E's unexplained acceleration moves from -0.03 m/s^2 in the training 60 % to -0.13 in the
# test 40 % (N's 0.17 -> 0.18), which the 20 s free runs integrate into E's velocity error (0.20 vs
# N's 0.12). The MPC's horizon error, which estimates that disturbance, narrows the gap (searched:
# E 0.070, N 0.064, 1.10x) and at one (q, p) = (20, 12) reverses it (0.053 vs 0.064). A joint
# 4-output model (both axes' inputs and outputs) lowers N's angle error (0.155 -> 0.093) but not
# E's: cross-coupling is not E's problem. E's swing gain is 6 % above N's (the potentiometer
# joystick's scale, or the cable's attachment). Neither axis meets the 60/40 target 0.05 here.
BOTH_AXES_FREQUENCY_TOLERANCE = 0.03
BOTH_AXES_NMAE_RATIO = 1.5


def fit_both_axes(logs: list[FlightLog], method: str = "dmdc",
                  **kw) -> tuple[dict[str, LinearModel], BothAxesSummary]:
    """``fit_logs`` on North and on East (``fit --axis both``): ({"N": model, "E": model}, summary)
    with each axis's summary in ``summary.axes`` carrying the swing mode measured on that axis
    (:func:`swingdamp.fit.swing_mode.fit_swing_mode`, on the same data the fit prepares), and
    ``summary.comparison``: the two frequencies' relative difference and the worse axis's
    NMAE over the better's."""
    from swingdamp.fit.swing_mode import fit_swing_mode

    models, axes = {}, {}
    angled, _, _ = sensorless_logs(logs, "N")  # the swing's measurements: the fits' own angles
    for axis in ("N", "E"):
        model, s = fit_logs(logs, method, axis, **kw)
        data = prepare(angled, axis)
        modes = [fit_swing_mode(seg.y[:, 1], seg.y[:, 0], data.ts) for seg in data.whole]
        w = np.array([len(seg) for seg in data.whole], dtype=float)
        s = dataclasses.replace(s, swing_frequency_hz=float(np.average([m.frequency_hz for m in modes], weights=w)),
                                swing_damping_ratio=float(np.average([m.damping_ratio for m in modes], weights=w)))
        models[axis], axes[axis] = model, s
    from swingdamp.fit.swing_mode import axis_coupling

    f_n, f_e = axes["N"].swing_frequency_hz, axes["E"].swing_frequency_hz
    # the angles' frame, sign and scale per axis: each angle's response to both axes' accelerations
    n, e = prepare(angled, "N").whole, prepare(angled, "E").whole
    mode = fit_swing_mode(n[0].y[:, 1], n[0].y[:, 0], n[0].t[1] - n[0].t[0])
    K = axis_coupling(n[0].y[:, 1], e[0].y[:, 1], n[0].y[:, 0], e[0].y[:, 0], n[0].t[1] - n[0].t[0], mode)
    worse = max(axes, key=lambda a: axes[a].nmae)
    better = "E" if worse == "N" else "N"
    comparison = {"swing_frequency_difference": abs(f_n - f_e) / min(f_n, f_e),
                  "nmae_ratio": axes[worse].nmae / axes[better].nmae, "worse_axis": worse,
                  "swing_gains": K.tolist(),  # rows theta_N, theta_E; columns a_N, a_E (the first log's)
                  "frame_rotation_deg": [math.degrees(math.atan2(-K[0, 1], K[0, 0])),
                                         math.degrees(math.atan2(K[1, 0], K[1, 1]))],
                  "swing_gain_ratio_e_to_n": float(K[1, 1] / K[0, 0]),
                  "targets": {"swing_frequency_difference": BOTH_AXES_FREQUENCY_TOLERANCE,
                              "nmae_ratio": BOTH_AXES_NMAE_RATIO}}
    return models, BothAxesSummary(method, axes, comparison)
