"""A PX4 ULog's parameters, and which of them the plant's autopilot can take (issue 29, item 2).

A ULog stores the vehicle's parameters as it booted (the definition section's 'P' messages) and
the changes made in flight (data-section 'P' messages); :func:`read_ulog_params` returns the
values in force at the end of the flight (pyulog's parser, already the flight-log importer's).

:func:`plant_params` maps a parameter dictionary onto the plant: a parameter of
``swingdamp.sim.px4_params.PARAMS`` is taken by name (the plant's autopilot reads them by PX4's own names
and units); the others are returned separately with the reason the plant has no counterpart, so
that a replay can say what it left out. Nothing here changes the plant's defaults: the result is
meant for ``Scenario(px4=...)`` or ``Autopilot.set_param``.
"""

from __future__ import annotations

from pathlib import Path

from swingdamp.sim import px4_params

# The vehicle's flight-control settings a replay takes from a ULog (issue 29, item 2): velocity
# PID, attitude P, body-rate PID, hover thrust, acceleration and jerk limits.
FLIGHT_CONTROL_PARAMS: tuple[str, ...] = (
    "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC",
    "MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P",
    "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D",
    "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D",
    "MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D",
    "MPC_THR_HOVER", "MPC_ACC_HOR", "MPC_JERK_MAX", "IMU_GYRO_CUTOFF",
)
VELOCITY_GAINS: tuple[str, ...] = FLIGHT_CONTROL_PARAMS[:3]

# Why a parameter of the list above has no counterpart in the plant (swingdamp.sim.autopilot / swingdamp.sim.cascade).
NO_COUNTERPART: dict[str, str] = {
    "MPC_JERK_MAX": "the plant has no jerk-limited setpoint smoothing (PX4 applies it in Position "
                    "mode's trajectory generator, not to OFFBOARD velocity setpoints)",
    "MC_ROLLRATE_FF": "no rate feed-forward in the plant's rate PID",
    "MC_PITCHRATE_FF": "no rate feed-forward in the plant's rate PID",
    "MC_YAWRATE_FF": "no rate feed-forward in the plant's rate PID",
    "MC_ROLLRATE_K": "no rate-loop global gain in the plant's rate PID",
    "MC_PITCHRATE_K": "no rate-loop global gain in the plant's rate PID",
    "MC_YAWRATE_K": "no rate-loop global gain in the plant's rate PID",
}


class ULogParamsError(ValueError):
    """The file is not a ULog pyulog can read."""


def read_ulog_params(path: str | Path) -> dict[str, float]:
    """The parameters of a PX4 ULog, by name: the boot values with the in-flight changes applied
    (the last change of each wins). Integers stay integral floats."""
    from pyulog import ULog  # lazy: only a replay from a ULog needs it

    try:
        ulog = ULog(str(path), [])  # no topics: the definitions and parameters only
    except Exception as exc:  # pyulog raises assorted errors on bad files
        raise ULogParamsError(f"{path}: not a readable ULog ({exc})") from exc
    params = {name: float(v) for name, v in ulog.initial_parameters.items()}
    for _t_us, name, value in ulog.changed_parameters:
        params[name] = float(value)
    return params


def _value_for_plant(name: str, value: float) -> float:
    # float32 in the file (1.5925 reads 1.5924999713897705): the plant takes 7 significant digits
    return float(f"{value:.7g}")


def plant_params(params: dict[str, float], names: tuple[str, ...] = FLIGHT_CONTROL_PARAMS
                 ) -> tuple[dict[str, float], dict[str, str]]:
    """``(taken, left_out)``: of ``names``, the values the plant's autopilot takes (validated by
    ``swingdamp.sim.px4_params.check_value``) and, for the others, why not (absent from the file, no
    counterpart in the plant, or outside the plant's range)."""
    taken: dict[str, float] = {}
    left_out: dict[str, str] = {}
    for name in names:
        if name not in params:
            left_out[name] = "not in the file"
        elif name not in px4_params.PARAMS:
            left_out[name] = NO_COUNTERPART.get(name, "not a parameter of the plant's autopilot")
        else:
            try:
                taken[name] = px4_params.check_value(name, _value_for_plant(name, params[name]))
            except ValueError as exc:
                left_out[name] = str(exc)
    return taken, left_out
