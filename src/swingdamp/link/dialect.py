"""Autopilot dialects: what the companion says differently to PX4 and to ArduPilot Copter
(issue 30; ArduPilot's facts with file:line in docs/ardupilot-sitl.md). Sans-I/O, no state but
the altitude loop's gains.

The session speaks one :class:`Dialect`: PX4's (the default) or ArduPilot's, chosen by the plan
(``autopilot = "px4" | "ardupilot" | "auto"``) or, with ``auto``, by the first autopilot
HEARTBEAT's ``autopilot`` field (MAV_AUTOPILOT_ARDUPILOTMEGA = 3). The stages, fits, controllers
and reports speak the companion's own vocabulary, PX4's mode names (:class:`swingdamp.link.px4.Mode`):
a dialect names the autopilot's modes by the part they play for the companion (ArduPilot's
GUIDED is ``OFFBOARD``: the companion flies it; BRAKE is ``HOLD``; LAND, RTL as they are; its
other modes by ArduPilot's names), and turns the companion's setpoints, mode requests, takeoff
and parameter names into the autopilot's.

ArduPilot's GUIDED tests SET_POSITION_TARGET_LOCAL_NED's ignore bits per group (position,
velocity, acceleration): a D position cannot come with N/E velocities or accelerations (with
accelerations it is dropped silently; a partial group stops the vehicle). So the companion's
"N/E velocity + D position" is sent as velocities with a D velocity from a small altitude loop
of ours, and "N/E acceleration + D position" as all three accelerations with the D acceleration
from the same loop (a PD on altitude, the gains of the check flight against ArduPilot's SITL).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swingdamp.link.px4 import (MASK_ACC_NE_POS_D, MASK_VEL_NE_POS_D, NAN, M, Mode, Setpoint, decode_custom_mode,
                           mode_name, param_from_wire, param_to_wire)

AUTOPILOTS = ("auto", "px4", "ardupilot")
G = 9.80665


class DialectError(ValueError):
    """The companion's request has no form in this autopilot's dialect."""


@dataclass(frozen=True)
class AltitudeLoop:
    """Our own altitude hold for ArduPilot's GUIDED (NED, SI): a D velocity ``kp_vel (p_d* - p_d)``
    for velocity setpoints, a D acceleration ``kp (p_d* - p_d) - kd v_d`` for acceleration
    setpoints, each clipped."""

    kp_vel: float = 1.0  # 1/s, as ArduPilot's own PSC_POSZ_P
    max_vel_mps: float = 1.0
    kp: float = 1.0  # 1/s^2 (check_sitl.py's, held the height of the SITL's 2 m / 0.5 kg payload flight)
    kd: float = 1.5  # 1/s
    max_acc_mps2: float = 3.0

    def velocity(self, p_d_target: float, p_d: float) -> float:
        v = self.kp_vel * (p_d_target - p_d)
        return max(-self.max_vel_mps, min(self.max_vel_mps, v))

    def acceleration(self, p_d_target: float, p_d: float, v_d: float) -> float:
        a = self.kp * (p_d_target - p_d) - self.kd * v_d
        return max(-self.max_acc_mps2, min(self.max_acc_mps2, a))


class Dialect:
    """PX4's: the companion's vocabulary is PX4's own."""

    name = "px4"
    autopilot_id = M.MAV_AUTOPILOT_PX4
    arm_ready_timeout_s = 20.0
    arm_mode: Mode | None = None  # the mode to arm in (None: whatever the autopilot is in)
    arm_retry_results = frozenset({M.MAV_RESULT_TEMPORARILY_REJECTED})  # arming refusals worth retrying
    hover_name = "Hold"  # what the vehicle does once the takeoff is done
    prestream = True  # OFFBOARD needs a live setpoint stream first
    acc_from_attitude_target = False  # the acceleration setpoint comes from POSITION_TARGET_LOCAL_NED
    takeoff_modes = (Mode.TAKEOFF.name, Mode.HOLD.name)  # what NAV_TAKEOFF may show

    def mode_name(self, value: int) -> str:
        return mode_name(*decode_custom_mode(value))

    def custom_mode(self, mode: Mode) -> int:
        return mode.custom_mode

    def set_mode_params(self, mode: Mode) -> tuple:
        """DO_SET_MODE's params 1-3 for ``mode``."""
        return (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *mode.value)

    def takeoff_params(self, altitude_m: float, home_alt_m: float) -> tuple:
        """NAV_TAKEOFF's seven params: PX4 takes param7 as AMSL altitude."""
        return (NAN, 0, 0, NAN, NAN, NAN, home_alt_m + altitude_m)

    def took_off(self, st, altitude_m: float) -> bool:
        return st.mode_name == "HOLD" and st.in_air and -st.position_ned[2] > 0.8 * altitude_m

    def setpoint_message(self, sp: Setpoint, target: tuple[int, int], time_boot_ms: int, st):
        return sp.message(target, time_boot_ms)

    def param_names(self, name: str) -> tuple[str, ...]:
        """This autopilot's names for the companion's parameter ``name`` (PX4's), to try in turn."""
        return (name,)

    def param_to_wire(self, value: float, param_type: int) -> tuple[float, int]:
        return param_to_wire(value, param_type != M.MAV_PARAM_TYPE_REAL32)

    def param_from_wire(self, value: float, param_type: int) -> float:
        return param_from_wire(value, param_type)

    def damping_params(self) -> tuple:
        """(name, value) parameter overrides for the damping flights (restored afterwards)."""
        return ()

    setpoint_lag_params: tuple[str, ...] = ()  # the parameters setpoint_lag_s needs (read from the autopilot)

    def setpoint_lag_s(self, values: dict) -> float:
        """The first-order lag (s) between the companion's acceleration setpoint and the input
        the identification took (:mod:`swingdamp.design.setpoint_path`), from ``values`` of
        ``setpoint_lag_params``: none on PX4, whose identification input is the setpoint itself."""
        return 0.0


# ArduPilot Copter's modes (ArduCopter/mode.h:77-109)
ARDUPILOT_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                   7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                   17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD",
                   23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}
GUIDED, LOITER, RTL, LAND, BRAKE = 4, 5, 6, 9, 17
# the companion's modes as ArduPilot's numbers, and the names ArduPilot's modes go by for the companion
_TO_ARDUPILOT = {Mode.OFFBOARD: GUIDED, Mode.HOLD: BRAKE, Mode.LAND: LAND, Mode.RTL: RTL}
_ROLE_NAMES = {GUIDED: Mode.OFFBOARD.name, BRAKE: Mode.HOLD.name, LAND: Mode.LAND.name, RTL: Mode.RTL.name}

# SET_POSITION_TARGET_LOCAL_NED type masks ArduPilot flies (bits set = ignored): yaw used, yaw rate not
AP_MASK_VELOCITY = 0x0007 | 0x01C0 | 0x0800  # 0x09C7: velocities (VelAccel submode)
AP_MASK_ACCELERATION = 0x0007 | 0x0038 | 0x0800  # 0x083F: all three accelerations (Accel submode)

# PX4's velocity-loop gains and ArduPilot's (this tree's PSC_VELXY_*, later master's PSC_NE_VEL_*): the
# same units, acceleration per velocity error (AC_PosControl.cpp:246-295)
_PARAMS = {"MPC_XY_VEL_P_ACC": ("PSC_VELXY_P", "PSC_NE_VEL_P"),
           "MPC_XY_VEL_I_ACC": ("PSC_VELXY_I", "PSC_NE_VEL_I"),
           "MPC_XY_VEL_D_ACC": ("PSC_VELXY_D", "PSC_NE_VEL_D")}
GUID_OPTIONS_NO_VEL_STAB_XY = 32  # GUID_OPTIONS bit 5: acceleration setpoints not tracked by the velocity loop
PSC_JERK_XY_MAX = 20.0  # m/s^3, the parameter's range end (AC_PosControl.cpp:308-315)
ATC_INPUT_TC_DEFAULT_S = 0.15  # Copter's attitude input time constant (AC_AttitudeControl.cpp:15)


class ArduPilotDialect(Dialect):
    """ArduPilot Copter's: GUIDED for everything the companion flies."""

    name = "ardupilot"
    autopilot_id = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    arm_ready_timeout_s = 90.0  # COMPONENT_ARM_DISARM is FAILED until the EKF uses GPS (~40 s after boot)
    arm_mode = Mode.OFFBOARD  # GUIDED: NAV_TAKEOFF runs there (takeoff.cpp:18-34)
    arm_retry_results = frozenset({M.MAV_RESULT_FAILED, M.MAV_RESULT_TEMPORARILY_REJECTED})
    hover_name = "GUIDED's position hold"
    prestream = False  # GUIDED holds position without a stream
    acc_from_attitude_target = True  # POSITION_TARGET_LOCAL_NED carries GUIDED's own targets, not the PID's output
    takeoff_modes = (Mode.OFFBOARD.name,)  # the takeoff is GUIDED's TakeOff submode

    def __init__(self, altitude: AltitudeLoop | None = None):
        self.altitude = altitude or AltitudeLoop()

    def mode_name(self, value: int) -> str:
        return _ROLE_NAMES.get(value) or ARDUPILOT_MODES.get(value, f"MODE{value}")

    def custom_mode(self, mode: Mode) -> int:
        try:
            return _TO_ARDUPILOT[mode]
        except KeyError:
            raise DialectError(f"ArduPilot has no mode for the companion's {mode.name}") from None

    def set_mode_params(self, mode: Mode) -> tuple:
        return (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, self.custom_mode(mode), 0)

    def takeoff_params(self, altitude_m: float, home_alt_m: float) -> tuple:
        """ArduPilot takes param7 as the altitude above home (GCS_MAVLink_Copter.cpp:634)."""
        return (0, 0, 0, 0, 0, 0, altitude_m)

    def took_off(self, st, altitude_m: float) -> bool:
        """GUIDED's takeoff done: at 95 % of the altitude and no longer climbing."""
        return (st.mode_name == Mode.OFFBOARD.name and st.in_air and -st.position_ned[2] > 0.95 * altitude_m
                and abs(st.velocity_ned[2]) < 0.2)

    def setpoint_message(self, sp: Setpoint, target: tuple[int, int], time_boot_ms: int, st):
        """The companion's setpoint in GUIDED's terms, the D position held by our altitude loop
        on the latest LOCAL_POSITION_NED (``st``)."""
        p_d, v_d = st.position_ned[2], st.velocity_ned[2]
        if not (math.isfinite(p_d) and math.isfinite(v_d)):
            p_d, v_d = sp.pos[2], 0.0  # no position yet: no correction
        if sp.type_mask == MASK_VEL_NE_POS_D:
            mask, acc = AP_MASK_VELOCITY, (0.0,) * 3
            vel = (sp.vel[0], sp.vel[1], self.altitude.velocity(sp.pos[2], p_d))
        elif sp.type_mask == MASK_ACC_NE_POS_D:
            mask, vel = AP_MASK_ACCELERATION, (0.0,) * 3
            acc = (sp.acc[0], sp.acc[1], self.altitude.acceleration(sp.pos[2], p_d, v_d))
        else:
            raise DialectError(f"ArduPilot's GUIDED cannot fly the setpoint type_mask {sp.type_mask:#06x}")
        return M.MAVLink_set_position_target_local_ned_message(
            int(time_boot_ms) & 0xFFFFFFFF, target[0], target[1], M.MAV_FRAME_LOCAL_NED, mask,
            0.0, 0.0, 0.0, *map(float, vel), *map(float, acc), float(sp.yaw), 0.0)

    def param_names(self, name: str) -> tuple[str, ...]:
        if name in _PARAMS:
            return _PARAMS[name]
        if name.startswith("MPC_") or name.startswith("COM_") or name.startswith("NAV_"):
            raise DialectError(f"the PX4 parameter {name} has no ArduPilot counterpart known to swingdamp "
                               f"(use ArduPilot's own name in the plan)")
        return (name,)

    def param_to_wire(self, value: float, param_type: int) -> tuple[float, int]:
        """ArduPilot sends every type as the value in a float (not bytewise)."""
        return float(value), param_type

    def param_from_wire(self, value: float, param_type: int) -> float:
        return float(value)

    def damping_params(self) -> tuple:
        """The damping flights' acceleration setpoints as PX4 flies them: not tracked by GUIDED's
        velocity loop (GUID_OPTIONS bit 5) and with the fastest jerk limit PSC_JERK_XY allows."""
        return (("GUID_OPTIONS", float(GUID_OPTIONS_NO_VEL_STAB_XY)), ("PSC_JERK_XY", PSC_JERK_XY_MAX))

    setpoint_lag_params = ("ATC_RATE_FF_ENAB", "ATC_INPUT_TC")

    def setpoint_lag_s(self, values: dict) -> float:
        """ATC_INPUT_TC: the identification's input is ATTITUDE_TARGET's tilt, the attitude
        target after the input shaping (AC_AttitudeControl.cpp:856-871, a first-order lag of
        ATC_INPUT_TC in its linear region), which a damping setpoint still has to go through;
        no shaping (0) with ATC_RATE_FF_ENAB = 0. A value not read (NaN or absent): Copter's
        defaults, shaping on with 0.15 s."""
        ff, tc = values.get("ATC_RATE_FF_ENAB", math.nan), values.get("ATC_INPUT_TC", math.nan)
        if math.isfinite(ff) and int(ff) == 0:
            return 0.0
        return float(tc) if math.isfinite(tc) and tc >= 0.0 else ATC_INPUT_TC_DEFAULT_S


PX4 = Dialect()


def dialect_for(autopilot: str | int) -> Dialect:
    """The dialect of a plan's ``autopilot`` ("px4", "ardupilot") or a HEARTBEAT's autopilot id."""
    if autopilot in ("ardupilot", M.MAV_AUTOPILOT_ARDUPILOTMEGA):
        return ArduPilotDialect()
    if autopilot in ("px4", "auto", M.MAV_AUTOPILOT_PX4):
        return PX4
    raise DialectError(f"autopilot must be one of {', '.join(AUTOPILOTS)}, got {autopilot!r}")


def tilt_acceleration(q) -> tuple[float, float, float]:
    """The horizontal acceleration (N, E; m/s^2) an attitude setpoint ``q`` (w, x, y, z; body FRD ->
    NED) asks for at constant altitude: g times the thrust axis' horizontal over its vertical
    part; D is NaN (the thrust's size is not known in m/s^2)."""
    w, x, y, z = q
    zn = 2.0 * (x * z + w * y)  # the body z axis in NED (third column of the rotation)
    ze = 2.0 * (y * z - w * x)
    zd = 1.0 - 2.0 * (x * x + y * y)
    if zd <= 0.05:
        return (NAN, NAN, NAN)
    return (-G * zn / zd, -G * ze / zd, NAN)


__all__ = ["AP_MASK_ACCELERATION", "AP_MASK_VELOCITY", "ARDUPILOT_MODES", "AUTOPILOTS", "AltitudeLoop",
           "ArduPilotDialect", "Dialect", "DialectError", "PX4", "dialect_for", "tilt_acceleration"]
