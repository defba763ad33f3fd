"""The PX4 parameters the plant's autopilot uses: names, defaults and units as in PX4.

Defaults are PX4's except the body-rate and angle gains, which are this airframe's tuning (an airframe
file does the same in PX4): the Honeybee's inertia is about a third of a 450 mm frame's, and
these gains give the seed's rate-loop figures (about 3.6 % overshoot, 0.024 s rise on a 1 rad/s
step; about 0.3 s rise and 0.47 s settling on a 1 rad attitude step). The table is the single source for the autopilot (which reads values by name), the scenario
loader (which overrides them) and the MAVLink parameter protocol.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ParamSpec:
    default: float
    is_int: bool
    minimum: float
    maximum: float
    unit: str
    description: str


_F, _I = False, True

PARAMS: dict[str, ParamSpec] = {
    # Position / velocity control (mc_pos_control)
    "MPC_XY_P": ParamSpec(0.95, _F, 0.0, 2.0, "1/s", "horizontal position gain"),
    "MPC_XY_VEL_P_ACC": ParamSpec(1.8, _F, 1.2, 5.0, "1/s", "horizontal velocity P gain"),
    "MPC_XY_VEL_I_ACC": ParamSpec(0.4, _F, 0.0, 60.0, "1/s^2", "horizontal velocity I gain"),
    "MPC_XY_VEL_D_ACC": ParamSpec(0.2, _F, 0.1, 2.0, "-", "horizontal velocity D gain"),
    "MPC_Z_P": ParamSpec(1.0, _F, 0.1, 1.5, "1/s", "vertical position gain"),
    "MPC_Z_VEL_P_ACC": ParamSpec(4.0, _F, 2.0, 15.0, "1/s", "vertical velocity P gain"),
    "MPC_Z_VEL_I_ACC": ParamSpec(2.0, _F, 0.2, 3.0, "1/s^2", "vertical velocity I gain"),
    "MPC_Z_VEL_D_ACC": ParamSpec(0.0, _F, 0.0, 2.0, "-", "vertical velocity D gain"),
    "MPC_XY_VEL_MAX": ParamSpec(12.0, _F, 0.0, 20.0, "m/s", "horizontal velocity limit"),
    "MPC_XY_CRUISE": ParamSpec(5.0, _F, 3.0, 20.0, "m/s", "auto-mode cruise speed"),
    "MPC_ACC_HOR": ParamSpec(3.0, _F, 2.0, 15.0, "m/s^2", "auto-mode horizontal acceleration"),
    "MPC_Z_VEL_MAX_UP": ParamSpec(3.0, _F, 0.5, 8.0, "m/s", "climb rate limit"),
    "MPC_Z_VEL_MAX_DN": ParamSpec(1.5, _F, 0.5, 4.0, "m/s", "descent rate limit"),
    "MPC_TKO_SPEED": ParamSpec(1.5, _F, 1.0, 5.0, "m/s", "takeoff climb rate"),
    "MPC_LAND_SPEED": ParamSpec(0.7, _F, 0.6, 4.0, "m/s", "landing descent rate"),
    "MPC_LAND_ALT2": ParamSpec(5.0, _F, 0.0, 122.0, "m", "altitude below which to descend at land speed"),
    "MPC_TILTMAX_AIR": ParamSpec(45.0, _F, 20.0, 89.0, "deg", "maximum tilt in air"),
    "MPC_THR_HOVER": ParamSpec(0.5, _F, 0.1, 0.8, "norm", "initial hover thrust"),
    "MPC_THR_MIN": ParamSpec(0.12, _F, 0.05, 1.0, "norm", "minimum collective thrust in air"),
    "MPC_THR_MAX": ParamSpec(1.0, _F, 0.0, 1.0, "norm", "maximum collective thrust"),
    "MPC_THR_XY_MARG": ParamSpec(0.3, _F, 0.0, 0.5, "norm", "horizontal thrust margin"),
    "MPC_USE_HTE": ParamSpec(1, _I, 0, 1, "-", "use the hover-thrust estimate"),
    "HTE_HT_NOISE": ParamSpec(0.0036, _F, 0.0001, 1.0, "norm", "hover-thrust process noise"),
    "HTE_ACC_GATE": ParamSpec(3.0, _F, 1.0, 10.0, "SD", "hover-thrust innovation gate"),
    "HTE_HT_ERR_INIT": ParamSpec(0.1, _F, 0.0, 1.0, "norm", "initial hover-thrust uncertainty"),
    # Attitude and rate control (mc_att_control, mc_rate_control)
    "MC_ROLL_P": ParamSpec(8.0, _F, 0.0, 12.0, "1/s", "roll angle gain"),
    "MC_PITCH_P": ParamSpec(8.0, _F, 0.0, 12.0, "1/s", "pitch angle gain"),
    "MC_YAW_P": ParamSpec(2.8, _F, 0.0, 5.0, "1/s", "yaw angle gain"),
    "MC_ROLLRATE_MAX": ParamSpec(220.0, _F, 0.0, 1800.0, "deg/s", "roll rate limit"),
    "MC_PITCHRATE_MAX": ParamSpec(220.0, _F, 0.0, 1800.0, "deg/s", "pitch rate limit"),
    "MC_YAWRATE_MAX": ParamSpec(200.0, _F, 0.0, 1800.0, "deg/s", "yaw rate limit"),
    "MC_ROLLRATE_P": ParamSpec(0.105, _F, 0.01, 0.5, "-", "roll rate P gain"),
    "MC_ROLLRATE_I": ParamSpec(0.2, _F, 0.0, 10.0, "-", "roll rate I gain"),
    "MC_ROLLRATE_D": ParamSpec(0.0008, _F, 0.0, 0.01, "-", "roll rate D gain"),
    "MC_RR_INT_LIM": ParamSpec(0.3, _F, 0.0, 1.0, "-", "roll rate integrator limit"),
    "MC_PITCHRATE_P": ParamSpec(0.15, _F, 0.01, 0.6, "-", "pitch rate P gain"),
    "MC_PITCHRATE_I": ParamSpec(0.2, _F, 0.0, 10.0, "-", "pitch rate I gain"),
    "MC_PITCHRATE_D": ParamSpec(0.00115, _F, 0.0, 0.01, "-", "pitch rate D gain"),
    "MC_PR_INT_LIM": ParamSpec(0.3, _F, 0.0, 1.0, "-", "pitch rate integrator limit"),
    "MC_YAWRATE_P": ParamSpec(0.2, _F, 0.0, 0.6, "-", "yaw rate P gain"),
    "MC_YAWRATE_I": ParamSpec(0.1, _F, 0.0, 10.0, "-", "yaw rate I gain"),
    "MC_YAWRATE_D": ParamSpec(0.0, _F, 0.0, 0.01, "-", "yaw rate D gain"),
    "MC_YR_INT_LIM": ParamSpec(0.3, _F, 0.0, 1.0, "-", "yaw rate integrator limit"),
    "IMU_DGYRO_CUTOFF": ParamSpec(30.0, _F, 0.0, 1000.0, "Hz", "rate-derivative low-pass cutoff"),
    # PX4's default is 30 Hz (v1.12; 40 later). Off (0) here by default: the plant's default rate
    # gains reproduce the seed's measured 1 rad/s rate step (3.6 % overshoot, tests/test_autopilot)
    # without it, and with it at 30 Hz the step overshoots 52 %: a rate-gain retune is due first.
    # The Honeybee's ULog profile (swingdamp.sim.params.HONEYBEE_ULOG_PX4) flies it at the ULog's 30 Hz.
    "IMU_GYRO_CUTOFF": ParamSpec(0.0, _F, 0.0, 1000.0, "Hz", "gyro low-pass cutoff the rate loop controls (0: off)"),
    # Commander / navigator
    "COM_OF_LOSS_T": ParamSpec(1.0, _F, 0.0, 60.0, "s", "offboard loss timeout"),
    "COM_OBL_RC_ACT": ParamSpec(0, _I, 0, 7, "-", "offboard loss action (0 Position .. 5 Hold)"),
    "NAV_RCL_ACT": ParamSpec(2, _I, 0, 6, "-", "RC loss action (2 Return, 3 Land, 1 Hold)"),
    # Failsafes the scenario's [[events]] trigger (commander failsafe framework, navigator geofence)
    "COM_RC_IN_MODE": ParamSpec(3, _I, 0, 8, "-", "manual control source (4: manual control disabled)"),
    "COM_RC_LOSS_T": ParamSpec(0.5, _F, 0.0, 35.0, "s", "RC loss timeout"),
    "COM_RCL_EXCEPT": ParamSpec(0, _I, 0, 31, "-", "modes without RC-loss failsafe (bit 1 auto modes, 2 offboard)"),
    "COM_FAIL_ACT_T": ParamSpec(5.0, _F, 0.0, 25.0, "s", "Hold before a failsafe's Return or Land"),
    "COM_LOW_BAT_ACT": ParamSpec(0, _I, 0, 3, "-", "battery failsafe (0 warn, 2 Land, 3 Return then Land)"),
    "BAT_LOW_THR": ParamSpec(0.15, _F, 0.12, 0.5, "norm", "battery low warning threshold"),
    "BAT_CRIT_THR": ParamSpec(0.07, _F, 0.05, 0.5, "norm", "battery critical threshold"),
    "BAT_EMERGEN_THR": ParamSpec(0.05, _F, 0.03, 0.5, "norm", "battery emergency threshold"),
    "GF_ACTION": ParamSpec(2, _I, 0, 5, "-", "geofence breach action (1 warn, 2 Hold, 3 Return, 4 Terminate, 5 Land)"),
    "COM_DISARM_PRFLT": ParamSpec(10.0, _F, -1.0, 20.0, "s", "auto-disarm after arming without takeoff"),
    "COM_DISARM_LAND": ParamSpec(2.0, _F, -1.0, 20.0, "s", "auto-disarm after landing"),
    "MIS_TAKEOFF_ALT": ParamSpec(2.5, _F, 0.0, 100.0, "m", "default takeoff altitude"),
    "RTL_RETURN_ALT": ParamSpec(60.0, _F, 0.0, 150.0, "m", "return altitude"),
    "RTL_DESCEND_ALT": ParamSpec(30.0, _F, 2.0, 100.0, "m", "altitude of the descent over home"),
    "RTL_CONE_ANG": ParamSpec(45, _I, 0, 90, "deg", "half-angle of the return cone over home"),
    "NAV_ACC_RAD": ParamSpec(10.0, _F, 0.05, 200.0, "m", "waypoint acceptance radius"),
}


def default_values() -> dict[str, float]:
    return {name: spec.default for name, spec in PARAMS.items()}


def check_value(name: str, value: float) -> float:
    """Validate a parameter value; returns it as float (integers stay integral)."""
    spec = PARAMS.get(name)
    if spec is None:
        raise KeyError(f"unknown PX4 parameter {name!r}")
    v = float(value)
    if v != v or v in (float("inf"), float("-inf")):
        raise ValueError(f"PX4 parameter {name}: value must be finite, got {value!r}")
    if spec.is_int and v != int(v):
        raise ValueError(f"PX4 parameter {name}: must be an integer, got {value!r}")
    if not spec.minimum <= v <= spec.maximum:
        raise ValueError(f"PX4 parameter {name}: {v} outside [{spec.minimum}, {spec.maximum}]")
    return v
