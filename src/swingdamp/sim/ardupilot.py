"""The plant speaking ArduPilot Copter (issue 30): its modes, arming, GUIDED's setpoint rules and
timeout, its parameter names, and SITL's slung payload as a MAVLink system of its own. Each
rule is ArduPilot's as docs/ardupilot-sitl.md records it (file:line in ArduPilot's tree and what
the running SITL answered); the physics and the control cascade are the plant's own
(:mod:`swingdamp.sim.cascade`), so a flight on it differs from the PX4-speaking plant only by what
ArduPilot does differently.

:class:`ArduCopter` is the autopilot (no I/O): Copter's mode numbers (STABILIZE 0 at boot, GUIDED
4, LOITER 5, RTL 6, LAND 9, BRAKE 17; the others are refused: the plant does not fly them),
arming refused (FAILED, "PreArm: Need Position Estimate") until the EKF would use GPS
(``gps_ready_s`` of vehicle time: ~40 s on SITL, scaled to 8 s here so that a test flight does not
spend its time waiting), arming only in GUIDED (the plant has no RC for the other armable modes),
NAV_TAKEOFF only armed, landed and in GUIDED (its TakeOff submode, then a position hold, still
GUIDED), and GUIDED's submodes: Pos, VelAccel (the velocity target jerk-limited to the commanded
one at WPNAV_ACCEL), Accel (the acceleration target jerk-limited at PSC_JERK_XY / PSC_JERK_Z and
integrated into velocity and position targets the loops track, unless GUID_OPTIONS bit 5 turns
horizontal velocity stabilisation off; the horizontal jerk no more than the angular acceleration
limit allows, AC_PosControl.cpp:449-470), and GUID_TIMEOUT (no setpoint for that long: velocity and
acceleration zeroed, the vehicle stops and holds, still in GUIDED). LOITER and BRAKE hold
position (the plant's Hold), LAND and RTL are the plant's. In every mode the attitude the
position controller asks for goes through ArduPilot's attitude input shaping
(:class:`AttitudeShaper`: ATC_INPUT_TC, ATC_ACCEL_x_MAX, its angular velocity fed forward to the
rate loop) before the attitude loop, and ATTITUDE_TARGET reports the shaped target, as
ArduPilot's does (GCS_MAVLink_Copter.cpp:86-107).

:class:`ArduPilotProtocol` is its MAVLink side (:class:`swingdamp.sim.px4_protocol.Px4Protocol`'s framing,
timing and streams): HEARTBEAT with autopilot ARDUPILOTMEGA and Copter's mode number, no
CURRENT_MODE, no DEBUG_VECT (SET_MESSAGE_INTERVAL for it FAILED), parameters as values in a
float (not bytewise) and unknown names unanswered, SET_POSITION_TARGET_LOCAL_NED with
ArduPilot's per-group ignore bits (any bit of a group ignores the group; acceleration + D
position is taken as acceleration alone, the D position dropped; a partial group falls to a
stop) and never a COMMAND_ACK for it, POSITION_TARGET_LOCAL_NED only in GUIDED with the
submode's type_mask, and the payload as system ``payload_sysid`` (2), component 35: HEARTBEAT at
1 Hz and GLOBAL_POSITION_INT at 10 Hz of its true position (cm altitude, cm/s velocity), sent on
this link once the companion has sent anything (ArduPilot's routing learns the link then).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import development as mavlink

from swingdamp.sim.autopilot import Autopilot, CommandOutcome, LandedState, NavState, Result, _Ramp
from swingdamp.sim.cascade import quat_conj, quat_mul
from swingdamp.sim.px4_protocol import NAN, Px4Protocol, _finite, geodetic
from swingdamp.sim.plant import Telemetry

M = mavlink

STABILIZE, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 4, 5, 6, 9, 17
MODE_NAMES = {STABILIZE: "STABILIZE", GUIDED: "GUIDED", LOITER: "LOITER", RTL: "RTL", LAND: "LAND", BRAKE: "BRAKE"}
_NAV_OF_MODE = {GUIDED: NavState.OFFBOARD, LOITER: NavState.AUTO_LOITER, BRAKE: NavState.AUTO_LOITER,
                RTL: NavState.AUTO_RTL, LAND: NavState.AUTO_LAND}
GPS_READY_S = 8.0  # vehicle s after boot until arming is allowed (SITL: ~40 s until "EKF3 IMU0 is using GPS")

# ArduPilot's own parameters the plant has (name: (default, min, max, MAV_PARAM_TYPE)); units as ArduPilot's
AP_PARAMS = {
    "GUID_TIMEOUT": (3.0, 0.1, 5.0, M.MAV_PARAM_TYPE_REAL32),  # s (Parameters.cpp:981-987)
    "GUID_OPTIONS": (0.0, 0.0, 255.0, M.MAV_PARAM_TYPE_INT32),
    "PSC_JERK_XY": (5.0, 1.0, 20.0, M.MAV_PARAM_TYPE_REAL32),  # m/s^3 (AC_PosControl.cpp:308-315)
    "PSC_JERK_Z": (5.0, 5.0, 50.0, M.MAV_PARAM_TYPE_REAL32),
    "WPNAV_ACCEL": (250.0, 50.0, 500.0, M.MAV_PARAM_TYPE_REAL32),  # cm/s^2
    "WPNAV_SPEED_UP": (250.0, 10.0, 1000.0, M.MAV_PARAM_TYPE_REAL32),  # cm/s
    "PILOT_ACCEL_Z": (250.0, 50.0, 500.0, M.MAV_PARAM_TYPE_INT16),  # cm/s^2
    "DISARM_DELAY": (10.0, 0.0, 127.0, M.MAV_PARAM_TYPE_INT16),
    # the attitude target's input shaping (AC_AttitudeControl.cpp:153, :63, :123; ATTITUDE_TARGET reports it)
    "ATC_INPUT_TC": (0.15, 0.0, 1.0, M.MAV_PARAM_TYPE_REAL32),  # s
    "ATC_ACCEL_R_MAX": (110000.0, 0.0, 180000.0, M.MAV_PARAM_TYPE_REAL32),  # cdeg/s^2 (0: no limit)
    "ATC_ACCEL_P_MAX": (110000.0, 0.0, 180000.0, M.MAV_PARAM_TYPE_REAL32),
    "ATC_ACCEL_Y_MAX": (27000.0, 0.0, 72000.0, M.MAV_PARAM_TYPE_REAL32),
    "ATC_RATE_FF_ENAB": (1.0, 0.0, 1.0, M.MAV_PARAM_TYPE_INT8),
}
# ArduPilot's velocity-loop gains (this tree's names) read and written as the plant's PX4 ones (same units)
AP_ALIASES = {"PSC_VELXY_P": "MPC_XY_VEL_P_ACC", "PSC_VELXY_I": "MPC_XY_VEL_I_ACC", "PSC_VELXY_D": "MPC_XY_VEL_D_ACC",
              "PSC_POSXY_P": "MPC_XY_P", "PSC_POSZ_P": "MPC_Z_P"}
NO_VEL_STAB_XY = 32  # GUID_OPTIONS bit 5

# SET_POSITION_TARGET_LOCAL_NED's groups of ignore bits
_POS, _VEL, _ACC, _FORCE, _YAW, _YAW_RATE = 0x007, 0x038, 0x1C0, 0x200, 0x400, 0x800
# POSITION_TARGET_LOCAL_NED's type_mask per GUIDED submode (GCS_MAVLink_Copter.cpp:142-207)
SUBMODE_MASK = {"takeoff": 0x0DF8, "pos": 0x0DF8, "posvelaccel": 0x0C00, "velaccel": 0x0C07, "accel": 0x0C3F}
PAYLOAD_COMPID = 35  # MAV_COMP_ID_USER11
PAYLOAD_PERIOD_US = 100_000  # 10 Hz (SIM_SlungPayload.h:85)


def _toward(x: float, target: float, step: float) -> float:
    return x + max(-step, min(step, target - x))


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """ArduPilot's square-root controller (AP_Math/control.cpp:468-505): linear ``p error``
    near zero, the square root of twice the limit past ``limit / p^2``, never past the error
    in one step."""
    if second_ord_lim <= 0.0:
        rate = error * p
    else:
        linear = second_ord_lim / (p * p)
        if error > linear:
            rate = math.sqrt(2.0 * second_ord_lim * (error - linear / 2.0))
        elif error < -linear:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - linear / 2.0))
        else:
            rate = error * p
    if dt > 0.0:
        rate = max(-abs(error) / dt, min(abs(error) / dt, rate))
    return rate


class AttitudeShaper:
    """ArduPilot's attitude input shaping with rate feed-forward (ATC_RATE_FF_ENAB,
    AC_AttitudeControl.cpp:856-871 and :1065-1093): the attitude target moves towards the
    attitude the position controller asks for at the angular velocity
    ``sqrt_controller(error, 1 / ATC_INPUT_TC, ATC_ACCEL_x_MAX)``, itself slewed at
    ATC_ACCEL_x_MAX, per body axis (the error as a small rotation vector). In the linear region
    the target follows with the first-order time constant ATC_INPUT_TC. The target and its
    angular velocity (the rate loop's feed-forward) are what the attitude loop tracks and what
    ATTITUDE_TARGET reports."""

    def __init__(self) -> None:
        self.q: tuple | None = None
        self.rates = (0.0, 0.0, 0.0)

    def reset(self, q) -> None:
        self.q, self.rates = tuple(q), (0.0, 0.0, 0.0)

    def step(self, q_desired, tc: float, accel_max, dt: float):
        if self.q is None:
            self.reset(q_desired)
            return self.q
        qe = quat_mul(quat_conj(self.q), q_desired)
        sign = 1.0 if qe[0] >= 0.0 else -1.0
        err = [2.0 * sign * qe[i + 1] for i in range(3)]
        p = 1.0 / max(tc, 0.01)
        rates = []
        for e, w, a_max in zip(err, self.rates, accel_max):
            want = sqrt_controller(e, p, a_max, dt)
            rates.append(_toward(w, want, a_max * dt) if a_max > 0.0 else want)
        self.rates = tuple(rates)
        wx, wy, wz = (r * dt / 2.0 for r in rates)  # q <- q (x) exp(omega dt / 2)
        q = quat_mul(self.q, (1.0, wx, wy, wz))
        n = math.sqrt(sum(c * c for c in q))
        self.q = tuple(c / n for c in q)
        return self.q


class ArduCopter(Autopilot):
    """ArduPilot Copter's commander and GUIDED mode over the plant's cascade (module docstring)."""

    def __init__(self, *args, gps_ready_s: float = GPS_READY_S, **kw):
        if kw.get("events"):
            raise ValueError("the scenario's [[events]] are PX4's (its modes and failsafes): the ArduPilot plant "
                             "does not fly them")
        super().__init__(*args, **kw)
        self.ap_mode = STABILIZE
        self.ap_params = {name: spec[0] for name, spec in AP_PARAMS.items()}
        self.gps_ready_s = gps_ready_s
        self.submode = "pos"
        self._cmd_vel = (0.0, 0.0, 0.0)
        self._cmd_acc = (0.0, 0.0, 0.0)
        self._cmd_pos = (NAN, NAN, NAN)
        self._cmd_yaw = NAN
        self._tgt_pos = [0.0, 0.0, 0.0]  # GUIDED's integrated targets (NED)
        self._tgt_vel = [0.0, 0.0, 0.0]
        self._tgt_acc = [0.0, 0.0, 0.0]
        self.timed_out = False  # GUID_TIMEOUT zeroed the last velocity/acceleration command
        self.shaper = AttitudeShaper()

    # ------------------------------------------------------------------ attitude
    def position_tick(self, t_s: float, est, dt: float) -> None:
        """The cascade's position tick, then ArduPilot's attitude input shaping on its attitude
        setpoint (:class:`AttitudeShaper`): what the attitude loop tracks and ATTITUDE_TARGET
        reports is the shaped target, not the position controller's attitude."""
        super().position_tick(t_s, est, dt)
        ap = self.ap_params
        flying = self.armed and not (self.landed_state == LandedState.ON_GROUND and not self._wants_climb())
        if not flying or self.attitude_target is not None or int(ap["ATC_RATE_FF_ENAB"]) == 0:
            self.shaper.reset(self.q_sp)
            return
        accel = tuple(math.radians(ap[k] / 100.0) for k in ("ATC_ACCEL_R_MAX", "ATC_ACCEL_P_MAX", "ATC_ACCEL_Y_MAX"))
        self.q_sp = self.shaper.step(self.q_sp, ap["ATC_INPUT_TC"], accel, dt)

    def attitude_tick(self, est) -> None:
        """The attitude loop on the shaped target, its angular velocity fed forward."""
        super().attitude_tick(est)
        if self.armed and self.attitude_target is None and any(self.shaper.rates):
            lim = self.att_ctl.rate_max
            self.rates_sp = tuple(max(-m, min(m, r + f)) for r, f, m in zip(self.rates_sp, self.shaper.rates, lim))

    def jerk_limit_xy(self) -> float:
        """The horizontal jerk GUIDED shapes with (m/s^3): PSC_JERK_XY, no more than the average
        jerk the angular acceleration limit allows, 0.5 sqrt(WPNAV_ACCEL ATC_ACCEL_x_MAX g)
        (AC_PosControl.cpp:449-470, with rate feed-forward on; ATC_RATE_R/P_MAX are 0, no limit)."""
        ap = self.ap_params
        jerk = ap["PSC_JERK_XY"]
        snap = min(ap["ATC_ACCEL_R_MAX"], ap["ATC_ACCEL_P_MAX"])
        if int(ap["ATC_RATE_FF_ENAB"]) and snap > 0.0:
            snap_mssss = math.radians(snap / 100.0) * 9.80665
            jerk = min(jerk, 0.5 * math.sqrt(ap["WPNAV_ACCEL"] / 100.0 * snap_mssss))
        return jerk

    # ------------------------------------------------------------------ parameters
    def get_ap_param(self, name: str) -> float | None:
        if name in self.ap_params:
            return self.ap_params[name]
        if name in AP_ALIASES:
            return self.params[AP_ALIASES[name]]
        return None

    def set_ap_param(self, name: str, value: float) -> float:
        """Set an ArduPilot parameter (clipped to its range, as ArduPilot does not: refused outside)."""
        if name in AP_ALIASES:
            return self.set_param(AP_ALIASES[name], value)
        default, lo, hi, ptype = AP_PARAMS[name]
        if not (_finite(value) and lo <= value <= hi):
            raise ValueError(f"{value:g} outside [{lo:g}, {hi:g}]")
        self.ap_params[name] = float(int(value)) if ptype != M.MAV_PARAM_TYPE_REAL32 else float(value)
        return self.ap_params[name]

    # ------------------------------------------------------------------ commander
    @property
    def offboard_signal(self) -> bool:
        return True  # GUIDED holds without a stream: no offboard-loss failsafe (GUID_TIMEOUT instead)

    def _offboard_lost(self) -> None:  # never called: offboard_signal is always True
        return

    def arming_refusal(self, heading_check: bool = True) -> str | None:
        """Why arming is refused now; ``heading_check=False``: the pre-arm checks alone (the
        SYS_STATUS bit), without the mode and landed checks of the arming itself."""
        if self.t_s < self.gps_ready_s:
            return "PreArm: Need Position Estimate"
        if self.battery_warning >= 2:
            return "PreArm: Battery critical"
        if not heading_check:
            return None
        if self.ap_mode != GUIDED:
            return f"Arm: Mode {MODE_NAMES.get(self.ap_mode, self.ap_mode)} not armable without RC"
        if self.landed_state != LandedState.ON_GROUND:
            return "Arm: not landed"
        return None

    def arm(self, force: bool = False) -> CommandOutcome:
        out = super().arm(force)
        if out.result == Result.TEMPORARILY_REJECTED:  # ArduPilot answers FAILED (GCS_Common.cpp:5173-5199)
            return CommandOutcome(Result.FAILED, out.text)
        return out

    def disarm(self, force: bool = False, reason: str = "external command") -> CommandOutcome:
        out = super().disarm(force, reason)
        if out.result == Result.TEMPORARILY_REJECTED:
            return CommandOutcome(Result.FAILED, out.text)
        return out

    def set_mode(self, main: int, sub: int = 0) -> CommandOutcome:
        """DO_SET_MODE with Copter's mode number ``main``."""
        return self.set_ap_mode(main)

    def set_ap_mode(self, number: int) -> CommandOutcome:
        if number not in _NAV_OF_MODE:
            self._event(4, f"Flight mode change failed: mode {number} not flown by the plant")
            return CommandOutcome(Result.FAILED, "mode not available")
        if number == GUIDED and self.t_s < self.gps_ready_s:
            self._event(4, "Flight mode change failed: GUIDED needs a position estimate")
            return CommandOutcome(Result.FAILED, "no position estimate")
        if number in (RTL, LAND, BRAKE) and not self.armed:
            self._event(4, f"Flight mode change failed: {MODE_NAMES[number]} while disarmed")
            return CommandOutcome(Result.FAILED, "disarmed")
        if number == self.ap_mode:
            return CommandOutcome(Result.ACCEPTED)
        self.ap_mode = number
        if number == GUIDED:
            self._guided_start()
        nav = _NAV_OF_MODE[number]
        if nav == self.nav_state:  # LOITER <-> BRAKE: a new hold where the vehicle is
            self.nav_state = NavState.POSCTL
        self._set_nav(nav)
        return CommandOutcome(Result.ACCEPTED)

    def request_nav(self, state: NavState) -> CommandOutcome:
        number = {NavState.AUTO_LAND: LAND, NavState.AUTO_RTL: RTL, NavState.AUTO_LOITER: BRAKE,
                  NavState.OFFBOARD: GUIDED}.get(state)
        if number is None:
            return CommandOutcome(Result.FAILED, "not an ArduPilot mode")
        return self.set_ap_mode(number)

    def takeoff(self, altitude_m: float = NAN) -> CommandOutcome:
        """NAV_TAKEOFF to ``altitude_m`` above home: armed, landed, in GUIDED and above the vehicle
        (takeoff.cpp:18-34), else FAILED."""
        pos = self.est.pos if self.est else (0.0, 0.0, 0.0)
        alt_now = self.home[2] - pos[2]
        if not (self.armed and self.ap_mode == GUIDED and self.landed_state == LandedState.ON_GROUND
                and _finite(altitude_m) and altitude_m > alt_now):
            return CommandOutcome(Result.FAILED, "takeoff refused")
        self._takeoff_target = (pos[0], pos[1], self.home[2] - altitude_m)
        self.submode = "takeoff"
        self._ramp = _Ramp(pos)
        return CommandOutcome(Result.ACCEPTED)

    def _wants_climb(self) -> bool:
        if self.nav_state == NavState.OFFBOARD:
            return self.submode == "takeoff" or (self.submode in ("velaccel", "accel", "posvelaccel")
                                                 and self._climb_commanded())
        return super()._wants_climb()

    def _climb_commanded(self) -> bool:
        return self._cmd_vel[2] < -0.1 or self._cmd_acc[2] < -0.5

    # ------------------------------------------------------------------ GUIDED
    def _guided_start(self) -> None:
        """GUIDED's init: hold where the vehicle is (Pos submode)."""
        pos = self.est.pos if self.est else (0.0, 0.0, 0.0)
        self.submode = "pos"
        self._hold_here(pos)

    def _hold_here(self, pos) -> None:
        self._tgt_pos = list(pos)
        self._tgt_vel = [0.0, 0.0, 0.0]
        self._tgt_acc = [0.0, 0.0, 0.0]
        self._hold = tuple(pos)

    def guided_command(self, submode: str, pos=(NAN,) * 3, vel=(0.0,) * 3, acc=(0.0,) * 3, yaw: float = NAN) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED ArduPilot took (after its mask rules): ``submode`` pos,
        posvelaccel, velaccel, accel or stop. Ignored outside GUIDED and during the takeoff."""
        if self.ap_mode != GUIDED or self.submode == "takeoff":
            return False
        if self.submode in ("pos", "takeoff") and submode != "pos":
            est = self.est
            if est is not None:
                self._tgt_pos = list(est.pos)
                self._tgt_vel = list(est.vel)
        if submode == "stop":
            submode, vel, acc = "velaccel", (0.0,) * 3, (0.0,) * 3
        if submode == "pos":
            self._hold = tuple(pos)
        self.submode = submode
        self._cmd_pos, self._cmd_vel, self._cmd_acc = tuple(pos), tuple(vel), tuple(acc)
        if _finite(yaw):
            self._cmd_yaw = yaw
        self.last_setpoint_s = self.t_s
        self.timed_out = False
        return True

    def _navigate(self, est, dt: float):
        if self.nav_state != NavState.OFFBOARD:
            return super()._navigate(est, dt)
        yaw = self._cmd_yaw if _finite(self._cmd_yaw) else self._yaw_sp
        nan3 = (NAN, NAN, NAN)
        if self.submode == "takeoff":
            tgt = self._takeoff_target
            p = self.params
            self._ramp.step(tgt, p["MPC_XY_CRUISE"], self.ap_params["WPNAV_SPEED_UP"] / 100.0, p["MPC_Z_VEL_MAX_DN"],
                            p["MPC_ACC_HOR"], dt)
            reached = self._ramp.pos[2] == tgt[2] and abs(est.pos[2] - tgt[2]) < 0.1
            if reached and self.landed_state == LandedState.IN_AIR:
                self.submode = "pos"
                self._hold_here(tgt)
            return tuple(self._ramp.pos), tuple(self._ramp.vel), nan3, yaw
        if self.submode == "pos":
            if self._ramp is None:
                self._ramp = _Ramp(est.pos)
            p = self.params
            self._ramp.step(self._hold, p["MPC_XY_CRUISE"], p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"],
                            p["MPC_ACC_HOR"], dt)
            return tuple(self._ramp.pos), tuple(self._ramp.vel), nan3, yaw
        if self.submode in ("velaccel", "accel") and not self.timed_out \
                and self.t_s - self.last_setpoint_s > self.ap_params["GUID_TIMEOUT"]:
            self.timed_out = True  # mode_guided.cpp:766-775: zeroed, through the velocity shaper
            self.submode, self._cmd_vel, self._cmd_acc = "velaccel", (0.0,) * 3, (0.0,) * 3
        if self.submode == "posvelaccel":
            self._shape_velocity(dt)
            return self._cmd_pos, tuple(self._tgt_vel), tuple(self._tgt_acc), yaw
        if self.submode == "velaccel":
            self._shape_velocity(dt)
        else:
            self._shape_acceleration(dt)
        for i in range(3):
            self._tgt_pos[i] += self._tgt_vel[i] * dt
        if self.submode == "accel" and int(self.ap_params["GUID_OPTIONS"]) & NO_VEL_STAB_XY:
            # the position and velocity errors zeroed every cycle (mode_guided.cpp:779-781): the
            # acceleration target alone, horizontally
            self._tgt_pos[0], self._tgt_pos[1] = est.pos[0], est.pos[1]
            self._tgt_vel[0], self._tgt_vel[1] = est.vel[0], est.vel[1]
            return (NAN, NAN, self._tgt_pos[2]), (NAN, NAN, self._tgt_vel[2]), tuple(self._tgt_acc), yaw
        return tuple(self._tgt_pos), tuple(self._tgt_vel), tuple(self._tgt_acc), yaw

    def _jerks(self) -> tuple[float, float]:
        return self.jerk_limit_xy(), self.ap_params["PSC_JERK_Z"]

    def _shape_acceleration(self, dt: float) -> None:
        """The acceleration target towards the command at most at the jerk limit (shape_accel_xy)."""
        jxy, jz = self._jerks()
        for i, j in ((0, jxy), (1, jxy), (2, jz)):
            self._tgt_acc[i] = _toward(self._tgt_acc[i], self._cmd_acc[i], j * dt)
            self._tgt_vel[i] += self._tgt_acc[i] * dt

    def _shape_velocity(self, dt: float) -> None:
        """The velocity target towards the command: the acceleration bounded (WPNAV_ACCEL
        horizontally, PILOT_ACCEL_Z vertically) and jerk-limited, braking in time (a square-root
        controller), plus the command's own acceleration."""
        jxy, jz = self._jerks()
        a_xy, a_z = self.ap_params["WPNAV_ACCEL"] / 100.0, self.ap_params["PILOT_ACCEL_Z"] / 100.0
        for i, j, a_max in ((0, jxy, a_xy), (1, jxy, a_xy), (2, jz, a_z)):
            err = self._cmd_vel[i] - self._tgt_vel[i]
            want = math.copysign(min(a_max, math.sqrt(2.0 * j * abs(err))), err) + self._cmd_acc[i]
            self._tgt_acc[i] = _toward(self._tgt_acc[i], want, j * dt)
            self._tgt_vel[i] += self._tgt_acc[i] * dt
            if (self._cmd_vel[i] - self._tgt_vel[i]) * err < 0.0:  # overshot the command: on it
                self._tgt_vel[i] = self._cmd_vel[i]

    # ------------------------------------------------------------------ reporting
    @property
    def custom_mode(self) -> int:
        return self.ap_mode


class ArduPilotProtocol(Px4Protocol):
    """ArduPilot Copter's MAVLink on the plant's link (module docstring)."""

    def __init__(self, plant, *args, payload_sysid: int = 2, **kw):
        super().__init__(plant, *args, **kw)
        if not isinstance(plant.autopilot, ArduCopter):
            raise ValueError("ArduPilotProtocol needs a plant built with autopilot='ardupilot'")
        for mid in (M.MAVLINK_MSG_ID_DEBUG_VECT, M.MAVLINK_MSG_ID_CURRENT_MODE):
            self._streams.pop(mid, None)
        self._ap_param_names = list(AP_PARAMS) + list(AP_ALIASES)
        self._ap_mode_seen = plant.autopilot.ap_mode
        self.payload_sysid = payload_sysid
        self._payload_mav = mavlink.MAVLink(None, srcSystem=payload_sysid, srcComponent=PAYLOAD_COMPID)
        self._routed = False  # the companion has sent something: the payload's messages reach it
        self._payload_next_us = plant.time_us
        self._payload_hb_next_us = plant.time_us
        self._next_due_us = self._earliest_due()

    # ------------------------------------------------------------------ input
    def receive_datagram(self, data: bytes) -> list[bytes]:
        self._routed = True  # learn_route: any message from another system on this link
        return super().receive_datagram(data)

    def _handle(self, msg) -> list[bytes]:
        t = msg.get_type()
        if t == "SET_MODE":
            if not self._for_us(msg.target_system):
                return []
            return [self._ack(M.MAV_CMD_DO_SET_MODE, self.plant.autopilot.set_ap_mode(msg.custom_mode).result, msg)]
        if t == "PARAM_REQUEST_LIST":
            if not self._for_us(msg.target_system, msg.target_component):
                return []
            return [self._ap_param_value(i) for i in range(len(self._ap_param_names))]
        return super()._handle(msg)

    def _command(self, msg) -> list[bytes]:
        ap = self.plant.autopilot
        cmd = msg.command
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not _finite(p[0]) or not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or not _finite(p[1]):
                res = Result.FAILED
            else:
                res = ap.set_ap_mode(int(p[1])).result
            return [self._ack(cmd, res, msg)]
        if cmd == M.MAV_CMD_NAV_TAKEOFF:  # param7: metres above home
            res = ap.takeoff(p[6] if _finite(p[6]) else NAN).result
            return [self._ack(cmd, res, msg)]
        if cmd == M.MAV_CMD_NAV_LAND:
            return [self._ack(cmd, ap.set_ap_mode(LAND).result, msg)]
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return [self._ack(cmd, ap.set_ap_mode(RTL).result, msg)]
        return super()._command(msg)

    def _set_interval(self, msg_id: float, interval_us: float, p3: float = 0.0, p4: float = 0.0,
                      p7: float = 0.0) -> Result:
        """ArduPilot: FAILED for a message it has no stream of (DEBUG_VECT, CURRENT_MODE)."""
        if _finite(msg_id) and int(msg_id) not in self._streams:
            return Result.FAILED
        return super()._set_interval(msg_id, interval_us, p3, p4, p7)

    def _position_target(self, msg) -> None:
        """ArduPilot's SET_POSITION_TARGET_LOCAL_NED (GCS_MAVLink_Copter.cpp:1030-1140), no ACK."""
        ap = self.plant.autopilot
        if ap.ap_mode != GUIDED:
            return  # silently ignored outside the guided modes
        mask = msg.type_mask
        if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            self._refuse("setpoint", f"SET_POSITION_TARGET_LOCAL_NED: frame {msg.coordinate_frame} not modelled")
            return
        pos_ok, vel_ok, acc_ok = not mask & _POS, not mask & _VEL, not mask & _ACC
        pos, vel, acc = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz)
        yaw = NAN if mask & _YAW else msg.yaw
        bad = (vel_ok and not all(_finite(v) and abs(v) <= 1000 for v in vel)) or \
              (acc_ok and not all(_finite(v) and abs(v) <= 1000 for v in acc)) or (acc_ok and mask & _FORCE)
        if bad:
            ap.guided_command("stop", yaw=yaw)
        elif pos_ok and vel_ok:
            ap.guided_command("posvelaccel", pos, vel, acc if acc_ok else (0.0,) * 3, yaw)
        elif vel_ok:
            ap.guided_command("velaccel", vel=vel, acc=acc if acc_ok else (0.0,) * 3, yaw=yaw)
        elif acc_ok:
            ap.guided_command("accel", acc=acc, yaw=yaw)
        elif pos_ok:
            ap.guided_command("pos", pos, yaw=yaw)
        else:  # any other combination: init(true), a stop
            ap.guided_command("stop", yaw=yaw)

    # ------------------------------------------------------------------ parameters
    def _ap_param_value(self, index: int) -> bytes:
        name = self._ap_param_names[index]
        ap = self.plant.autopilot
        ptype = AP_PARAMS[name][3] if name in AP_PARAMS else M.MAV_PARAM_TYPE_REAL32
        return self._pack(M.MAVLink_param_value_message(name.encode(), float(ap.get_ap_param(name)), ptype,
                                                        len(self._ap_param_names), index))

    def _ap_index(self, raw_id) -> int | None:
        name = (raw_id.decode(errors="replace") if isinstance(raw_id, bytes) else str(raw_id)).split("\x00")[0]
        return self._ap_param_names.index(name) if name in self._ap_param_names else None

    def _param_read(self, msg) -> list[bytes]:
        idx = msg.param_index if msg.param_index >= 0 else self._ap_index(msg.param_id)
        if idx is None or not 0 <= idx < len(self._ap_param_names):
            self._refuse("param", f"PARAM_REQUEST_READ for unknown parameter {msg.param_id!r}")
            return []  # ArduPilot does not answer an unknown name
        return [self._ap_param_value(idx)]

    def _param_set(self, msg) -> list[bytes]:
        idx = self._ap_index(msg.param_id)
        if idx is None:
            self._refuse("param", f"PARAM_SET of unknown parameter {msg.param_id!r}")
            return []
        try:
            self.plant.autopilot.set_ap_param(self._ap_param_names[idx], msg.param_value)
        except ValueError as exc:
            self._refuse("param", f"PARAM_SET {self._ap_param_names[idx]} refused: {exc}")
        return [self._ap_param_value(idx)]

    # ------------------------------------------------------------------ output
    def poll(self) -> list[bytes]:
        ap = self.plant.autopilot
        out: list[bytes] = []
        if ap.ap_mode != self._ap_mode_seen:  # ArduPilot announces a mode change with a HEARTBEAT
            self._ap_mode_seen = ap.ap_mode
            out.append(self._build(M.MAVLINK_MSG_ID_HEARTBEAT))
        self._mode_seen = ap.nav_state  # no CURRENT_MODE
        out.extend(super().poll())
        now = self.plant.time_us
        if self._routed and now >= self._payload_hb_next_us:
            self._payload_hb_next_us = now + 1_000_000
            out.append(self._payload_mav.heartbeat_encode(M.MAV_TYPE_AIRSHIP, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                          M.MAV_STATE_ACTIVE).pack(self._payload_mav))
        if now >= self._payload_next_us:
            self._payload_next_us += PAYLOAD_PERIOD_US
            if self._payload_next_us <= now:
                self._payload_next_us = now + PAYLOAD_PERIOD_US
            frame = self._payload_position() if self._routed else None
            if frame is not None:
                out.append(frame)
        self._next_due_us = min(self._next_due_us, self._payload_next_us)
        return out

    def pending(self) -> bool:
        ap = self.plant.autopilot
        return super().pending() or ap.ap_mode != self._ap_mode_seen or self.plant.time_us >= self._payload_next_us

    def _payload_position(self) -> bytes | None:
        """The payload's GLOBAL_POSITION_INT: its true position (SIM_SlungPayload.cpp:170-197)."""
        plant = self.plant
        truth = plant.truth()
        ppos = truth.payload_position_m
        if not all(_finite(v) for v in ppos):
            return None
        vel = payload_velocity(plant)
        lat, lon, alt = geodetic(self.home, ppos)
        alt_cm = int(round(alt * 100.0))
        rel_cm = int(round((plant.autopilot.home[2] - ppos[2]) * 100.0))
        msg = M.MAVLink_global_position_int_message(truth.time_us // 1000, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                    alt_cm * 10, rel_cm * 10, *(int(round(v * 100)) for v in vel), 0)
        return msg.pack(self._payload_mav)

    def _build(self, mid: int, tm: Telemetry | None = None) -> bytes | None:
        p, pk = self.plant, self._packer.pack
        ap = p.autopilot
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED \
                | (M.MAV_MODE_FLAG_GUIDED_ENABLED if ap.ap_mode == GUIDED else 0) \
                | (M.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
            status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
            return pk(M.MAVLink_heartbeat_message, M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                      ap.ap_mode, status, 3)
        if mid == M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            if ap.ap_mode != GUIDED:
                return None  # only sent in the guided modes
            tm = tm or p.telemetry()
            sub = ap.submode
            mask = SUBMODE_MASK.get(sub, 0x0C07)
            pos = tuple(ap._tgt_pos) if sub in ("posvelaccel",) else (ap._hold if sub in ("pos", "takeoff")
                                                                      else (0.0, 0.0, 0.0))
            vel = tuple(ap._cmd_vel) if sub in ("velaccel", "posvelaccel") else (0.0, 0.0, 0.0)
            acc = tuple(ap._cmd_acc) if sub in ("velaccel", "posvelaccel", "accel") else (0.0, 0.0, 0.0)
            return pk(M.MAVLink_position_target_local_ned_message, tm.time_us // 1000, M.MAV_FRAME_LOCAL_NED, mask,
                      *pos, *vel, *acc, 0.0, 0.0)
        if mid in (M.MAVLINK_MSG_ID_CURRENT_MODE, M.MAVLINK_MSG_ID_DEBUG_VECT):
            return None
        return super()._build(mid, tm)


def payload_velocity(plant) -> tuple[float, float, float]:
    """The (last) payload mass's true NED velocity (m/s): the vehicle's plus the line's rotation."""
    from swingdamp.sim import dynamics as dyn

    x, P = plant.x, plant.P
    v = [x[3] + P[dyn.P_L1] * x[20], x[4] + P[dyn.P_L1] * x[21], x[5] + P[dyn.P_L1] * x[22]]
    if plant.scenario.payload.kind.name == "DOUBLE":
        v = [v[i] + P[dyn.P_L2] * x[26 + i] for i in range(3)]
    return float(v[0]), float(v[1]), float(v[2])


__all__ = ["AP_ALIASES", "AP_PARAMS", "ArduCopter", "ArduPilotProtocol", "BRAKE", "GPS_READY_S", "GUIDED", "LAND",
           "LOITER", "RTL", "STABILIZE", "payload_velocity"]
