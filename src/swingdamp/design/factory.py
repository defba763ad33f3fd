"""Build the plan's controllers from fitted models."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from swingdamp.control import defaults, mpc_settings
from swingdamp.design import swing_scaling
from swingdamp.control.base import SetpointKind, TwoAxis
from swingdamp.design.design import ControllerDesign, Design
from swingdamp.control.kinds import SPECS, spec_of
from swingdamp.control.lqr import AxisLQR, lqr_gain
from swingdamp.control.min_time import (DOUBLE_PENDULUM_STATE_WEIGHT_SCALE, DOUBLE_PENDULUM_SWING_DEG,
                                        STATE_WEIGHT_SCALE, AxisMinTime, ResponseProfiles, TransferProfiles,
                                        plan_changes)
from swingdamp.control.physical_limit import transfer_model
from swingdamp.control.pid import AutopilotPID
from swingdamp.control.shaping import ShapedPID
from swingdamp.control.mpc import AxisMPC, PreviewTransfers
from swingdamp.fit.model import LinearModel, ModelKind
from swingdamp.fit.model_set import ModelSet
from swingdamp.fit.physical import PendulumParams, discrete_matrices, params_from_model
from swingdamp.fit.swing_mode import pendulum_length_m
from swingdamp.plan.flight_plan import FlightPlan


class ModelMissing(ValueError):
    pass


LOCAL_RTT_S = 0.012  # a median round trip below this (vehicle time) is a local link


def input_delay_steps(ts: float, median_rtt_s: float) -> int:
    """Ticks from a measurement to the autopilot acting on the move computed from it: one on a
    local link (the autopilot's 50 Hz loop and the tick's phase); over a real link, two plus the
    median round trip in ticks. Measured in lockstep (default payload, benchmarks/
    fault_tolerance.py): at 25 +- 10 ms with 20 % loss, 2 and 3 ticks did not settle the swing in
    every seed, 4 and 5 did; at 10 +- 5 ms 3 beat 2. Erring a tick long costs little; erring short
    oscillates, and so does erring several ticks long (a UDP plant at 10x on a loaded machine
    whose round trips' tail was taken for the link's). The median, not a tail, sizes it."""
    if not math.isfinite(median_rtt_s) or median_rtt_s < LOCAL_RTT_S:
        return 1
    return 2 + int(round(median_rtt_s / ts))


MIN_TIME = SPECS["MinTime"].name  # the time-optimal reference flown with the LQR around it (swingdamp.control.min_time)


def shaper_mode(m: LinearModel, frequency_scale: float = 1.0) -> tuple[float, float]:
    """(damped frequency in Hz, damping ratio) a shaper is tuned to: the identified pendulum's
    swing under PX4's default velocity PID (which flies the damping flights' velocity
    setpoints), its frequency times ``frequency_scale`` (a deliberate error, for robustness runs)."""
    from swingdamp.fit.pipeline import PX4_DEFAULT_VELOCITY_GAINS as G
    from swingdamp.fit.whitebox import closed_loop_swing_mode

    p = params_from_model(m)
    gains = (G["MPC_XY_VEL_P_ACC"], G["MPC_XY_VEL_I_ACC"], G["MPC_XY_VEL_D_ACC"])
    f_d, zeta = closed_loop_swing_mode(p.cable_length_m, p.vehicle_mass_kg, p.payload_mass_kg, gains,
                                       c_air=p.c_air, c_theta=p.c_theta)
    return f_d * frequency_scale, zeta


def build_controller(name: str, models: ModelSet | dict, plan: FlightPlan,
                     median_rtt_s: float = 0.0, preview_ok: bool = True):
    """PID -> the autopilot's own velocity PID (velocity setpoints); LQR, MPC and MinTime (the
    time-optimal transfer flown with the LQR around it, :mod:`swingdamp.control.min_time`) ->
    TwoAxis acceleration controllers. The LQR flies its own step response on its model as the
    reference (:class:`swingdamp.control.min_time.ResponseProfiles`, the integral on the error
    against it; ``defaults.LQR_RESPONSE_REFERENCE``), the plain law for a double pendulum.

    ``models``: a :class:`swingdamp.fit.model_set.ModelSet` (or ``{ModelKind: model}``). An
    axis identified on its own flies its own model with its trims; one that was not flies the
    other axis's model at zero trims. ``preview_ok`` False: the MPC flies steps even where the
    plan's ``[damping.mpc] preview`` would have it preview (an autopilot's input shaping behind
    the setpoint; a design fallen back to the local link's)."""
    models = ModelSet.of(models)
    d = plan.damping
    ts = plan.sample_time_s
    amax = plan.safety.max_acceleration_mps2
    spec = spec_of(name)  # ValueError for an unknown name
    if spec.setpoint is SetpointKind.VELOCITY and spec.shaper is None:
        return AutopilotPID()
    if spec.shaper is not None:
        m = models.get(ModelKind.PHYSICAL)
        if m is None:
            raise ModelMissing(f"{name} needs a white- or grey-box model for the swing's frequency")
        f_d, zeta = shaper_mode(m, d.shaper_frequency_scale)
        return ShapedPID(spec.shaper, f_d, zeta)
    if name == "LQR":
        if models.get(ModelKind.PHYSICAL) is None:
            raise ModelMissing("the LQR needs a white- or grey-box model (fit --method greybox)")
        extra = input_delay_steps(ts, median_rtt_s) - 1  # beyond what a local link already has

        def axis_lqr(axis: str) -> AxisLQR:
            m, own = models.for_axis(ModelKind.PHYSICAL, axis)
            p = params_from_model(m)
            if "lqr_design" in m.params:  # several swing modes: designed on the highest (ident.pipeline)
                p = PendulumParams(**m.params["lqr_design"])
            Q = swing_scaling.lqr_weights(d.lqr.Q, _swing_ratio(models, axis, plan))
            trim = float(m.y_trim[1]) if own else 0.0
            # a double pendulum's LQR is designed on its highest mode's pendulum, whose step
            # response is not the vehicle's: it flies the plain law (measured on S4, noise on:
            # transfer 3.85 s plain, 4.27 s tracking that pendulum's response)
            if not defaults.LQR_RESPONSE_REFERENCE or "lqr_design" in m.params:
                return AxisLQR(p, ts, Q, d.lqr.R, theta_trim=trim, delay_steps=extra)
            # two degrees of freedom: the law's own step response on the model (the hold
            # feed-forward, the integral held) is the reference the same gain tracks, and the
            # integral runs on the velocity's error against it (defaults.LQR_RESPONSE_REFERENCE)
            Q = (Q[0] * defaults.LQR_INTEGRAL_SCALE, *Q[1:])
            A, B, C = discrete_matrices(p, ts)
            response = ResponseProfiles(A, B, C, ts, lqr_gain(p, Q, d.lqr.R))
            return AxisMinTime(p, ts, response, Q, d.lqr.R, theta_trim=trim, delay_steps=extra)

        return TwoAxis("LQR", axis_lqr("N"), axis_lqr("E"), max_acc_mps2=amax)
    if name == MIN_TIME:
        if models.get(ModelKind.PHYSICAL) is None:
            raise ModelMissing(f"{MIN_TIME} needs a white- or grey-box model (fit --method greybox)")
        # the LQR's predictor over the link's delay, and the ticks the feed-forward was measured to need
        delay = input_delay_steps(ts, median_rtt_s) - 1 + defaults.MIN_TIME_LOCAL_DELAY_TICKS
        theta_max = math.radians(defaults.MIN_TIME_SWING_DEG) if defaults.MIN_TIME_SWING_DEG else None

        def axis_min_time(axis: str) -> AxisMinTime:
            m, own = models.for_axis(ModelKind.PHYSICAL, axis)
            p = params_from_model(m)
            if "lqr_design" in m.params:
                p = PendulumParams(**m.params["lqr_design"])
            Q = swing_scaling.lqr_weights(d.lqr.Q, _swing_ratio(models, axis, plan))
            Q = (Q[0] * defaults.MIN_TIME_INTEGRAL_SCALE, *Q[1:])
            # the feedback around the transfers gentler than the LQR's (min_time.STATE_WEIGHT_SCALE)
            double = "double_pendulum" in m.params
            scale = DOUBLE_PENDULUM_STATE_WEIGHT_SCALE if double else STATE_WEIGHT_SCALE
            Q = (Q[0], *(q * scale for q in Q[1:]))
            # the transfers on the model of the measured swing (physical_limit.transfer_model: a
            # double pendulum's own fit when the identification made one, else the first mode's
            # pendulum with the further modes appended; the LQR around them is designed on the
            # highest mode's, as the LQR is)
            A, B, C, _ = transfer_model(m, ts)
            # the time-optimal transfers (HiGHS LPs, 0.1-0.3 s each) are solved here, in the worker
            # that builds the design, never in a tick. Each axis's bounds are the plan's times its
            # share of the steps' direction: the two axes' profiles are then the along-direction
            # one's components (the model being linear), and their resultant keeps the plan's bound
            share = abs(d.unit[0] if axis == "N" else d.unit[1])
            bound = math.radians(DOUBLE_PENDULUM_SWING_DEG) if double and theta_max else theta_max
            profiles = TransferProfiles(A, B, C, ts, plan_changes(d.steps, axis),
                                        amax * defaults.MIN_TIME_ACC_SHARE * share, d.mpc.slew_mps3 * share,
                                        bound and bound * share)
            return AxisMinTime(p, ts, profiles, Q, d.lqr.R, theta_trim=float(m.y_trim[1]) if own else 0.0,
                               delay_steps=delay)

        return TwoAxis(MIN_TIME, axis_min_time("N"), axis_min_time("E"), max_acc_mps2=amax)
    if name == "MPC":
        if models.get(ModelKind.DELAY) is None:
            raise ModelMissing("the MPC needs a DMDc or HAVOK model (fit --method dmdc)")
        s = d.mpc  # the plan's MPCSettings; the design adds the |a| bound and the link's input delay
        settings = dataclasses.replace(s, a_max_mps2=amax, input_delay_steps=input_delay_steps(ts, median_rtt_s))

        def axis_mpc(axis: str) -> AxisMPC:
            m, own = models.for_axis(ModelKind.DELAY, axis)
            rho = m.spectral_radius()
            if rho > 1.0 + 1e-9:
                raise ModelMissing(f"the MPC refuses the {m.method} model: it is unstable (spectral radius "
                                   f"{rho:.4f}); fit it with --stabilise (contracts its eigenvalues onto the unit "
                                   f"circle, at an NMAE cost that fit reports)")
            if abs(m.ts - ts) > 1e-9:
                raise ModelMissing(f"the model's Ts ({m.ts} s) differs from the plan's sample time ({ts} s)")
            w_y, w_du = swing_scaling.mpc_weights(s.w_y, s.w_du, _swing_ratio(models, axis, plan))
            # the preview on a local link only: a time-optimal transfer rides on the slew bound, and a
            # setpoint the link drops (held by the autopilot) puts it a whole slew step off
            # (tests/test_faults.py, 25 ms and 20 % loss: the swing settled in 5.0 s previewed, the
            # test's bound 3.6 s); over a link the MPC flies steps, as it did before the preview. Nor on
            # estimated swing angles (swingdamp.control.swing_estimator): tests/test_sensorless.py's
            # whole mission, the MPC previewing: 9.8 swing periods to settle (the test's bound 2). Nor
            # behind an autopilot's attitude input shaping (ArduPilot's ATC_INPUT_TC, design_damping's
            # setpoint_lag_s): the quick mission on the plant speaking ArduPilot, MPC 1.95 / 2.03 swing
            # periods previewing against 1.15 / 1.17 flying steps
            previewable = settings.input_delay_steps == 1 and not plan.payload_angles.estimated and preview_ok
            preview = _mpc_preview(models, m, plan, axis) if s.preview and previewable else None
            if preview is not None:
                w_y = tuple(w * mpc_settings.PREVIEW_OUTPUT_WEIGHT_SCALE for w in w_y)
            st = dataclasses.replace(settings, w_y=w_y, w_du=w_du,
                                     bias_noise=_mpc_bias_noise(models, axis, plan, settings.bias_noise))
            return AxisMPC(m, st, preview=preview) if own else AxisMPC(m, st, u_trim=0.0, y_trim=np.zeros(2),
                                                                        preview=preview)

        return TwoAxis("MPC", axis_mpc("N"), axis_mpc("E"), max_acc_mps2=amax)
    raise ValueError(f"unknown controller {name!r}")


def line_length_of(models: ModelSet | dict, axis: str = "N") -> float | None:
    """The line length (m) on ``axis``: the physical model's, else the pendulum length of the delay
    model's swing frequency, g / (2 pi f)^2 (None without either)."""
    m, _ = ModelSet.of(models).for_axis(ModelKind.PHYSICAL, axis)
    if m is not None:
        return params_from_model(m).cable_length_m
    f = swing_frequency_of(models, axis)
    return pendulum_length_m(f) if f else None


def _mpc_bias_noise(models: ModelSet | dict, axis: str, plan: FlightPlan, default: float) -> float:
    """The MPC estimator's swing-bias random walk (per tick): the sensor's ``default``, or for a
    swing from the payload's own position the wander of the two positions' difference over the
    line (:data:`swingdamp.control.mpc_settings.POSITION_WANDER_M_PER_SQRT_S`)."""
    if plan.payload_angles.sysid is None:
        return default
    length = line_length_of(models, axis)
    if not length or length <= 0:
        return default
    wander = mpc_settings.POSITION_WANDER_M_PER_SQRT_S
    return max(default, wander ** 2 * plan.sample_time_s / length ** 2)


def _mpc_preview(models: ModelSet, m: LinearModel, plan: FlightPlan, axis: str) -> PreviewTransfers | None:
    """The time-optimal transfers the MPC previews (:data:`swingdamp.control.mpc_settings.PREVIEW`)
    for the plan's changes along ``axis``, under the axis's share of the plan's bounds (as
    MinTime's): planned on the axis's grey box when there is one (the model T* is taken on,
    :func:`swingdamp.control.physical_limit.transfer_model`), else on the MPC's own delay model
    ``m`` (whose state, its outputs' history, must be still for a whole window at the end: a
    longer transfer); None where the model admits none (the MPC then flies steps)."""
    d = plan.damping
    share = abs(d.unit[0] if axis == "N" else d.unit[1])
    if share < 1e-9:
        return None
    grey = models.for_axis(ModelKind.PHYSICAL, axis)[0] if mpc_settings.PREVIEW_MODEL == "greybox" else None
    deg = DOUBLE_PENDULUM_SWING_DEG if grey is not None and "double_pendulum" in grey.params else \
        mpc_settings.PREVIEW_SWING_DEG
    theta = math.radians(deg) * share if mpc_settings.PREVIEW_SWING_DEG else None
    A, B, C, ts = transfer_model(grey, m.ts) if grey is not None else (m.A, m.B, m.C, m.ts)
    try:
        profiles = TransferProfiles(A, B, C, ts, plan_changes(d.steps, axis),
                                    plan.safety.max_acceleration_mps2 * mpc_settings.PREVIEW_ACC_SHARE * share,
                                    d.mpc.slew_mps3 * mpc_settings.PREVIEW_SLEW_SHARE * share, theta)
    except ValueError:
        return None
    return PreviewTransfers.of(profiles, C)


def controller_design(ctl, models: ModelSet | dict, plan: FlightPlan) -> ControllerDesign | None:
    """A damping controller's :class:`swingdamp.design.design.ControllerDesign`: its gain (the
    LQR's K; the MPC's first-move gain on the state) or shaper, the loop delay it was designed
    for and the delay it tolerates on its own model (:mod:`swingdamp.design.margins`); None for
    the plain PID. Takes a second or so: run it off the event loop."""
    from swingdamp.design.margins import lqr_delay_margin_s, mpc_delay_margin_s

    ts = plan.sample_time_s
    if isinstance(ctl, ShapedPID):
        return ControllerDesign(ctl.name, shaper=ctl.shaper, f_d_hz=ctl.f_d_hz, zeta=ctl.zeta,
                                impulses=tuple(zip(ctl.amplitudes, ctl.times)))
    axis = getattr(ctl, "north", None)
    if isinstance(axis, AxisLQR):
        p = axis.params
        tolerated = lqr_delay_margin_s(AxisLQR(p, ts, axis.Q, axis.R, delay_steps=axis.delay_steps), p, ts)
        return ControllerDesign(ctl.name, gain=tuple(float(k) for k in axis.K), Q=tuple(axis.Q),
                                designed_for_s=(1 + axis.delay_steps) * ts, tolerates_s=tolerated)
    if isinstance(axis, AxisMPC):
        m = ModelSet.of(models).get(ModelKind.DELAY)
        st = dataclasses.replace(axis.settings, a_max_mps2=math.inf, slew_mps3=math.inf)  # the linear law
        tolerated = mpc_delay_margin_s(AxisMPC(m, st), m)
        return ControllerDesign(ctl.name, gain_norm=float(np.linalg.norm(axis.gain_x)),
                                designed_for_s=st.input_delay_steps * ts, tolerates_s=tolerated)
    return None


def design_report(controllers: list, models: ModelSet | dict, plan: FlightPlan) -> dict[str, dict]:
    """:func:`controller_design` of each controller as summary.json holds it (name -> figures)."""
    return {d.name: d.as_dict() for d in (controller_design(c, models, plan) for c in controllers) if d is not None}


def swing_frequency_of(models: ModelSet | dict, axis: str = "N") -> float | None:
    """The first swing mode's frequency (Hz) on ``axis``: the physical model's if there is one,
    else the least damped swing-band pole pair of the delay model (None without either)."""
    m, _ = ModelSet.of(models).for_axis(ModelKind.PHYSICAL, axis)
    if m is not None:
        return params_from_model(m).swing_frequency_hz
    m, _ = ModelSet.of(models).for_axis(ModelKind.DELAY, axis)
    return None if m is None else swing_scaling.delay_model_swing_hz(m.A, m.ts)


def _swing_ratio(models: ModelSet | dict, axis: str, plan: FlightPlan) -> float:
    """The identified swing frequency over the plan's reference: what the weights are carried by."""
    return swing_scaling.ratio(swing_frequency_of(models, axis), plan.damping.reference_swing_hz)


def swing_period_of(models: ModelSet | dict) -> float | None:
    """Free swing period (s) of the first mode, from the physical model, if there is one."""
    m = ModelSet.of(models).get(ModelKind.PHYSICAL)
    if m is None:
        return None
    return 1.0 / params_from_model(m).swing_frequency_hz


def build_estimator(models: ModelSet | dict, plan: FlightPlan):
    """The swing estimator (:mod:`swingdamp.control.swing_estimator`) on the physical models, for
    a plan whose controllers fly on ``estimated`` angles; None otherwise."""
    from swingdamp.control.swing_estimator import SwingEstimator

    if not plan.payload_angles.estimated:
        return None
    models = ModelSet.of(models)
    if models.get(ModelKind.PHYSICAL) is None:
        raise ModelMissing("estimated swing angles need a white- or grey-box model (the pendulum the "
                           "estimator runs on): fit --method greybox")
    physical = [models.for_axis(ModelKind.PHYSICAL, axis)[0] for axis in ("N", "E")]
    north, east = (params_from_model(m) for m in physical)
    return SwingEstimator(north, east, plan.sample_time_s, physical[0].params.get("accelerometer"),
                          physical[0].params.get("hover_thrust"))


def design_damping(plan: FlightPlan, models: ModelSet | dict, median_rtt_s: float,
                   names: list[str] | None = None, setpoint_lag_s: float = 0.0) -> Design:
    """Build the plan's damping controllers (or ``names``) for a link whose median round trip
    (vehicle s) is ``median_rtt_s``, with their :func:`controller_design`, on the models behind
    the autopilot's ``setpoint_lag_s`` (:mod:`swingdamp.design.setpoint_path`). A design that does not
    settle on its own model even at the delay it was designed for (a negative margin) is never
    flown: it is designed again for a local link (one tick) and flown so if that settles, else
    refused, each with one line in ``said``. Seconds of numerics: run it off the event loop."""
    from swingdamp.design.setpoint_path import with_setpoint_lag

    names = list(plan.damping.controllers if names is None else names)
    models = with_setpoint_lag(models, setpoint_lag_s)
    controllers, designs, said, refused = [], {}, [], []
    for name in names:
        ctl = build_controller(name, models, plan, median_rtt_s, preview_ok=setpoint_lag_s == 0.0)
        dsg = controller_design(ctl, models, plan)
        if dsg is not None and not dsg.settles:
            local = build_controller(name, models, plan, 0.0, preview_ok=False)
            local_dsg = controller_design(local, models, plan)
            if local_dsg.settles and local_dsg.designed_for_s < dsg.designed_for_s:
                said.append(f"{name}: the design for {dsg.designed_for_s * 1e3:.0f} ms of loop delay does not "
                            f"settle on its own model; flying the design for "
                            f"{local_dsg.designed_for_s * 1e3:.0f} ms, which does")
                ctl, dsg = local, dataclasses.replace(local_dsg, fallback_from_s=dsg.designed_for_s)
            else:
                refused.append(f"{name} refused: its design does not settle on its own model even at "
                               f"{local_dsg.designed_for_s * 1e3:.0f} ms of loop delay")
                said.append(refused[-1])
                continue
        controllers.append(ctl)
        if dsg is not None:
            designs[ctl.name] = dsg
    limit = step_limit(models, plan)
    for ctl in controllers:  # what its steps' transfer times are held against (the stage's figures)
        ctl.limit = limit
    return Design(controllers, designs, said, refused, build_estimator(models, plan), swing_period_of(models))


def step_limit(models: ModelSet | dict, plan: FlightPlan):
    """The physical limit the damping steps are graded against
    (:class:`swingdamp.control.physical_limit.StepLimit`): the grey box of the axis the steps
    run along (North when diagonal), |a| <= safety.max_acceleration_mps2 and slew <=
    damping.mpc.slew_mps3, with a double pendulum's further modes (they too must be left still);
    None without a white- or grey-box model."""
    from swingdamp.control.physical_limit import StepLimit

    un, ue = plan.damping.unit
    m, _ = ModelSet.of(models).for_axis(ModelKind.PHYSICAL, "N" if abs(un) >= abs(ue) else "E")
    if m is None:
        return None
    return StepLimit.of(transfer_model(m), plan.safety.max_acceleration_mps2, plan.damping.mpc.slew_mps3)
