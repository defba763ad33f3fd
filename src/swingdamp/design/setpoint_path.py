"""The autopilot's path from the companion's acceleration setpoint to the input the models were
identified on, when that input is not the setpoint itself (issue 30). Pure numerics.

On ArduPilot the identification's input is the tilt of ATTITUDE_TARGET (its velocity PID's
output is not reported), and ATTITUDE_TARGET is the attitude target *after* the attitude
controller's input shaping (AC_AttitudeControl.cpp:856-871): in its linear region a first-order
lag of ATC_INPUT_TC (0.15 s by default) on the lean angle the acceleration asks for. The fits then
find almost no lag between their input and the vehicle (SITL: 5 ms, the grey box's lower bound),
but a damping controller's setpoint goes through the shaping first: measured on SITL, the
ATTITUDE_TARGET tilt followed the sent acceleration with 0.14-0.18 s of first-order lag and
20-60 ms of delay. :func:`with_setpoint_lag` puts that lag in front of the fitted models, so the
controllers are designed for the path their setpoints take. PX4's identification input is
the acceleration setpoint itself (POSITION_TARGET_LOCAL_NED): nothing to add there.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from swingdamp.fit.model import LinearModel, ModelKind
from swingdamp.fit.model_set import ModelSet
from swingdamp.fit.physical import discrete_matrices, params_from_model


def lag_model(model: LinearModel, tau_s: float) -> LinearModel:
    """``model`` driven through a first-order lag ``tau_s`` (s) on its input.

    A physical (grey-box) model has its own input lag: ``lag_s`` grows by ``tau_s`` (two
    first-order lags as one of their summed time constants, exact to first order in frequency;
    the fitted lag is near zero where this is used) and its matrices are rebuilt from the
    parameters; a double pendulum's parameters and an LQR design's are carried the same way.
    Any other model gets the lag state a_f appended: a_f' = (u - a_f) / tau_s, and the model is
    driven by a_f's average over each step (zero-order hold of u)."""
    if not tau_s > 0.0:
        return model
    if model.kind is ModelKind.PHYSICAL:
        params = dict(model.params)
        params["lag_s"] = float(params["lag_s"]) + tau_s
        for key in ("lqr_design", "double_pendulum"):
            if isinstance(params.get(key), dict) and "lag_s" in params[key]:
                params[key] = {**params[key], "lag_s": float(params[key]["lag_s"]) + tau_s}
        params["setpoint_lag_s"] = tau_s
        p = params_from_model(dataclasses.replace(model, params=params))
        A, B, C = discrete_matrices(p, model.ts)
        if A.shape != model.A.shape:
            raise ValueError(f"the {model.method} model's matrices are not the single pendulum's")
        return dataclasses.replace(model, A=A, B=B, C=C, params=params)
    n, ts = model.n_states, model.ts
    alpha = math.exp(-ts / tau_s)
    beta = tau_s / ts * (1.0 - alpha)  # a_f's mean over a step = beta a_f_k + (1 - beta) u_k
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = model.A
    A[:n, n] = model.B[:, 0] * beta
    A[n, n] = alpha
    B = np.zeros((n + 1, 1))
    B[:n, 0] = model.B[:, 0] * (1.0 - beta)
    B[n, 0] = 1.0 - alpha
    C = np.hstack([model.C, np.zeros((model.C.shape[0], 1))])
    return dataclasses.replace(model, A=A, B=B, C=C, params={**model.params, "setpoint_lag_s": tau_s})


def with_setpoint_lag(models, tau_s: float) -> ModelSet:
    """Every model of ``models`` (a ModelSet or ``{ModelKind: model}``) behind the lag ``tau_s``
    (s; 0: the same set)."""
    models = ModelSet.of(models)
    if not tau_s > 0.0:
        return models
    out = ModelSet()
    for label, m in models.items():
        out.add(lag_model(m, tau_s), first="/" not in label)
    return out


__all__ = ["lag_model", "with_setpoint_lag"]
