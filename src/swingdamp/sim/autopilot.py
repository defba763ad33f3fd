"""A PX4-like autopilot: commander (arming, modes, failsafes), navigator (takeoff, loiter, land,
return), offboard setpoint handling, and the control cascade of :mod:`swingdamp.sim.cascade` at its rates.

No I/O: the plant calls :meth:`Autopilot.position_tick`, :meth:`attitude_tick` and
:meth:`rate_tick` with state estimates; the MAVLink endpoint (or a test) calls the command
methods, which return a :class:`CommandOutcome` carrying a MAVLink MAV_RESULT value. Events a
pilot should see (PX4's STATUSTEXT) are queued in :attr:`Autopilot.events`.

Mode rules are those of DESIGN.md section 4, checked against PX4's commander behaviour.

The scenario's ``[[events]]`` (:class:`swingdamp.sim.params.PilotEvent`) are checked at the commander's rate
in :meth:`Autopilot.position_tick`: a safety pilot's RC mode switch, a ground station's
DO_SET_MODE or forced disarm, and PX4's failsafes (RC loss, battery, geofence) as PX4's
commander and its failsafe framework (``src/modules/commander/failsafe/``) handle them: the
action per parameter (NAV_RCL_ACT, COM_LOW_BAT_ACT, GF_ACTION), a Hold of COM_FAIL_ACT_T before
a failsafe's Return or Land, PX4's STATUSTEXT wording, no STATUSTEXT for a mode switch. The
first mode change or disarm an event causes is recorded in :attr:`Autopilot.takeover`. Offboard
setpoints never bring OFFBOARD back by themselves; a DO_SET_MODE OFFBOARD is accepted as PX4
accepts it (a mode switch is a user takeover of a failsafe).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from swingdamp.sim import px4_params
from swingdamp.sim.cascade import (AttitudeControl, HoverThrustEstimator, Mixer, PositionControl, RateControl,
                         body_z_to_attitude, quat_to_euler)
from swingdamp.sim.params import BATTERY_LEVELS, EventKind, PilotEvent, VehicleParams

NAN = float("nan")


def _finite(v: float) -> bool:
    return v == v and abs(v) != math.inf


class Result(enum.IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


@dataclass(frozen=True)
class CommandOutcome:
    result: Result
    text: str = ""

    @property
    def ok(self) -> bool:
        return self.result == Result.ACCEPTED


class NavState(enum.Enum):
    """Navigation modes with PX4's (main mode, sub mode) custom_mode encoding."""

    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def label(self) -> str:
        return {"POSCTL": "Position", "AUTO_TAKEOFF": "Takeoff", "AUTO_LOITER": "Hold",
                "AUTO_RTL": "Return", "AUTO_LAND": "Land", "OFFBOARD": "Offboard"}[self.name]

    @classmethod
    def from_modes(cls, main: int, sub: int) -> "NavState | None":
        """The state of a PX4 (main, sub) mode pair; sub modes only matter for AUTO (4)."""
        for s in cls:
            m, sb = s.value
            if m == main and (m != 4 or sb == sub):
                return s
        return None


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


# Modes the commander will not arm in (PX4: mode_req_prevent_arming).
_NOT_ARMABLE = {NavState.AUTO_RTL, NavState.AUTO_LAND}
# Modes that need manual control (mode_requirements.cpp mode_req_manual_control): without an RC
# link PX4 can neither run nor arm in them
_NEEDS_MANUAL_CONTROL = {NavState.POSCTL}
# COM_OBL_RC_ACT values needing RC fall through to NAV_RCL_ACT (no RC on this vehicle).
_OBL_ACTION = {3: NavState.AUTO_RTL, 4: NavState.AUTO_LAND, 5: NavState.AUTO_LOITER}
_RCL_ACTION = {1: NavState.AUTO_LOITER, 2: NavState.AUTO_RTL, 3: NavState.AUTO_LAND}

# MAV_SEVERITY of PX4's mavlink_log_emergency / _critical
SEV_EMERGENCY, SEV_CRITICAL = 0, 2


class _Act(enum.IntEnum):
    """A failsafe action, in the order of severity of PX4's failsafe framework (framework.h)."""

    NONE = 0
    WARN = 1
    HOLD = 2
    RTL = 3
    LAND = 4
    DISARM = 5
    TERMINATE = 6


_ACT_MODE = {_Act.HOLD: NavState.AUTO_LOITER, _Act.RTL: NavState.AUTO_RTL, _Act.LAND: NavState.AUTO_LAND}
# NAV_RCL_ACT (failsafe.cpp fromNavDllOrRclActParam); 0 and 4 are no action
_RCL_FAILSAFE = {1: _Act.HOLD, 2: _Act.RTL, 3: _Act.LAND, 5: _Act.TERMINATE, 6: _Act.DISARM}
# GF_ACTION (failsafe.cpp fromGfActParam)
_GF_FAILSAFE = {0: _Act.NONE, 1: _Act.WARN, 2: _Act.HOLD, 3: _Act.RTL, 4: _Act.TERMINATE, 5: _Act.LAND}
# per battery warning level (2 critical, 3 emergency; 1 low only warns), the action for each
# COM_LOW_BAT_ACT (fromBatteryWarningActParam): 0 warning only (the default), 1 Return
# (deprecated), 2 Land, 3 Return at critical and Land at emergency
_BATTERY_FAILSAFE = {2: {1: _Act.RTL, 2: _Act.LAND, 3: _Act.RTL}, 3: {1: _Act.RTL, 2: _Act.LAND, 3: _Act.LAND}}
# the health check's STATUSTEXT when the battery warning rises (batteryCheck.cpp)
_BATTERY_TEXT = {1: (SEV_CRITICAL, "Low battery"), 2: (SEV_CRITICAL, "Critical battery"),
                 3: (SEV_EMERGENCY, "Emergency battery level")}
# the geofence check's STATUSTEXT (geofenceCheck.cpp), per fence of swingdamp.sim.params.FENCES
_FENCE_TEXT = {"max_distance": "Geofence: exceeding maximum distance to Home",
               "max_altitude": "Geofence: exceeding maximum altitude above Home",
               "custom": "Geofence: approaching or outside geofence"}
BATTERY_START = 0.9  # state of charge at boot (SYS_STATUS battery_remaining 90 %)
_EPS = 1e-9  # s: trigger times compare with this slack (ticks are integer microseconds)

ESTIMATOR_READY_S = 1.0  # like EKF2 alignment after boot: the pre-arm checks fail before this
# PX4 SITL (main of 2026) refuses arming for about 2 s more ("heading estimate not stable")
# although its pre-arm health bit is already set (DESIGN.md section 4)
HEADING_STABLE_S = 2.0  # about 2 s after boot, as seen


@dataclass(frozen=True)
class Takeover:
    """The first time a scenario event took the vehicle from whoever flew it: a mode change it
    caused (at once, or after COM_RC_LOSS_T for an RC loss) or a disarm."""

    t_s: float  # vehicle time
    kind: EventKind
    mode: NavState  # the mode PX4 went to (the mode it stayed in, for a disarm)
    armed: bool  # False after a disarm


@dataclass
class Estimate:
    """What the autopilot knows (noisy), NED / FRD, SI units."""

    pos: tuple
    vel: tuple
    acc: tuple
    q: tuple
    rates: tuple


@dataclass
class PositionTarget:
    """An offboard setpoint: NaN = axis not controlled at that level (PX4 trajectory_setpoint)."""

    pos: tuple = (NAN, NAN, NAN)
    vel: tuple = (NAN, NAN, NAN)
    acc: tuple = (NAN, NAN, NAN)
    yaw: float = NAN
    yaw_rate: float = NAN

    def valid(self) -> bool:
        """PX4's PositionControl input check: every axis has a finite entry; N/E in pairs."""
        for i in range(3):
            if not (_finite(self.pos[i]) or _finite(self.vel[i]) or _finite(self.acc[i])):
                return False
        for v in (self.pos, self.vel, self.acc):
            if _finite(v[0]) != _finite(v[1]):
                return False
        return True


@dataclass
class AttitudeTarget:
    """An offboard attitude or body-rate setpoint (SET_ATTITUDE_TARGET)."""

    q: tuple | None  # attitude, or None for rate control
    rates: tuple  # rad/s FRD (used when q is None, or as feed-forward)
    thrust: float  # normalised collective 0..1


class _Ramp:
    """A position reference that travels to a target with bounded speed and acceleration."""

    def __init__(self, pos):
        self.pos = list(pos)
        self.vel = [0.0, 0.0, 0.0]

    def step(self, target, v_xy: float, v_up: float, v_dn: float, acc: float, dt: float) -> None:
        d = [target[i] - self.pos[i] for i in range(3)]
        dxy = math.hypot(d[0], d[1])
        want = [0.0, 0.0, 0.0]
        if dxy > 1e-6:
            s = min(v_xy, math.sqrt(2.0 * acc * dxy))
            want[0], want[1] = d[0] / dxy * s, d[1] / dxy * s
        vz_max = v_dn if d[2] > 0 else v_up
        want[2] = math.copysign(min(vz_max, math.sqrt(2.0 * acc * abs(d[2]))), d[2])
        for i in range(3):
            dv = want[i] - self.vel[i]
            dv = max(-acc * dt, min(acc * dt, dv))
            self.vel[i] += dv
            step = self.vel[i] * dt
            if abs(step) >= abs(d[i]):
                self.pos[i] = target[i]
                self.vel[i] = want[i] if abs(d[i]) > 1e-6 else 0.0
            else:
                self.pos[i] += step


class Autopilot:
    """Commander + navigator + control cascade of one PX4 multicopter."""

    def __init__(self, vehicle: VehicleParams, param_overrides: dict[str, float] | None = None,
                 events: Sequence[PilotEvent] = (), has_rc: bool = False):
        """``events``: the scenario's [[events]], fired once each at their trigger; ``has_rc``: a
        safety pilot's RC link is connected (PX4 has manual control)."""
        self.params = px4_params.default_values()
        for name, value in (param_overrides or {}).items():
            self.params[name] = px4_params.check_value(name, value)
        self.pos_ctl = PositionControl(self.params)
        self.hte = HoverThrustEstimator(self.params)
        self.att_ctl = AttitudeControl(self.params)
        self.rate_ctl = RateControl(self.params)
        self.mixer = Mixer(vehicle.arm_length_m, vehicle.yaw_moment_per_thrust_m,
                           vehicle.max_thrust_per_motor_n)
        self.events: deque[tuple[float, int, str]] = deque(maxlen=100)  # (t_s, MAV_SEVERITY, text)
        self.events_total = 0  # ever queued; the deque keeps the last 100
        self._event_last: dict[str, float] = {}
        self.mode_changes: list[tuple[float, NavState]] = []
        self.t_s = 0.0
        self.armed = False
        self.nav_state = NavState.AUTO_LOITER
        self.landed_state = LandedState.ON_GROUND
        self.home = (0.0, 0.0, 0.0)
        self.failsafe = False
        self._armed_at = 0.0
        self._took_off = False
        self._landed_since: float | None = None
        self._touchdown_at: float | None = None
        self.position_target = PositionTarget()
        self.attitude_target: AttitudeTarget | None = None
        self.last_setpoint_s = -math.inf
        self._ramp: _Ramp | None = None
        self._hold = (0.0, 0.0, 0.0)
        self._yaw_sp = 0.0
        self._rtl_phase = ""
        self._rtl_alt = 0.0
        self._takeoff_target = (0.0, 0.0, 0.0)
        self.est: Estimate | None = None
        # the pilot, ground stations and PX4's failsafes (scenario events)
        self.has_rc = has_rc
        self.rc_lost = False  # PX4's manual_control_signal_lost: silent for COM_RC_LOSS_T
        self._rc_silent_since: float | None = None
        self._rcl_handled = False  # the RC-loss failsafe fired (or RC was lost at arming: ignored)
        self.battery_remaining = BATTERY_START  # state of charge, 0..1
        self.battery_warning = 0  # 0 none, 1 low, 2 critical, 3 emergency (battery_status warning)
        self._battery_warning_at_arming = 0
        self._delayed_failsafe: tuple[float, _Act] | None = None  # (due_s, action) after the Hold
        self._pending_events = list(events)
        self.fired_events: list[tuple[float, PilotEvent]] = []  # (t_s, event), in firing order
        self.takeover: Takeover | None = None
        # outputs
        self.q_sp = (1.0, 0.0, 0.0, 0.0)
        self.thrust_sp = 0.0  # normalised collective
        self.rates_sp = (0.0, 0.0, 0.0)
        self.torque_sp = (0.0, 0.0, 0.0)
        self.motor_cmd = [0.0, 0.0, 0.0, 0.0]

    # ------------------------------------------------------------------ parameters
    def set_param(self, name: str, value: float) -> float:
        """Set a PX4 parameter (validated) and reconfigure the running controllers."""
        v = px4_params.check_value(name, value)
        self.params[name] = v
        for part in (self.pos_ctl, self.hte, self.att_ctl, self.rate_ctl):
            part.configure(self.params)
        return v

    # ------------------------------------------------------------------ events
    def _event(self, severity: int, text: str, throttle_s: float = 0.0) -> None:
        """Queue a STATUSTEXT; with throttle_s, repeats of the same text are dropped for that long."""
        if throttle_s > 0.0:
            last = self._event_last.get(text)
            if last is not None and self.t_s - last < throttle_s:
                return
            self._event_last[text] = self.t_s
        self.events.append((self.t_s, severity, text))
        self.events_total += 1

    def _set_nav(self, state: NavState) -> None:
        if state == self.nav_state:
            return
        self.nav_state = state
        self.mode_changes.append((self.t_s, state))
        est = self.est
        pos = est.pos if est else (0.0, 0.0, 0.0)
        self._yaw_sp = quat_to_euler(est.q)[2] if est else 0.0
        self._hold = tuple(pos)
        if state == NavState.AUTO_LOITER and self._takeoff_target_active():
            self._hold = self._takeoff_target
        self._ramp = _Ramp(pos)
        if state == NavState.AUTO_RTL:
            self._start_rtl()
        if state == NavState.AUTO_LAND and self.landed_state == LandedState.IN_AIR:
            self.landed_state = LandedState.LANDING

    def _takeoff_target_active(self) -> bool:
        return self.est is not None and abs(self.est.pos[2] - self._takeoff_target[2]) < 1.0

    # ------------------------------------------------------------------ commands
    @property
    def offboard_signal(self) -> bool:
        return self.t_s - self.last_setpoint_s <= self.params["COM_OF_LOSS_T"]

    def arming_refusal(self, heading_check: bool = True) -> str | None:
        """Why arming would be refused now (PX4's pre-arm checks), or None if armable. The
        heading check is not part of what the SYS_STATUS pre-arm bit reports
        (``heading_check=False``)."""
        if self.t_s < ESTIMATOR_READY_S:
            return "Preflight Fail: ekf2 not ready"
        if heading_check and self.t_s < HEADING_STABLE_S:
            return "Arming denied: heading estimate not stable"
        if self.battery_warning >= 2:  # PX4's battery check blocks arming from critical on
            return "Arming denied: Resolve system health failures first"
        if self.nav_state in _NOT_ARMABLE:
            return f"Arming denied: not possible in {self.nav_state.label} mode"
        if self.nav_state in _NEEDS_MANUAL_CONTROL and not self.rc_available:  # modeCheck.cpp
            return "Preflight Fail: No manual control input"
        if self.nav_state == NavState.OFFBOARD and not self.offboard_signal:
            return "Arming denied: no offboard signal"
        if self.landed_state != LandedState.ON_GROUND:
            return "Arming denied: not landed"
        return None

    def arm(self, force: bool = False) -> CommandOutcome:
        if self.armed:
            return CommandOutcome(Result.ACCEPTED, "already armed")
        if not force:
            reason = self.arming_refusal()
            if reason:
                self._event(4, reason)
                return CommandOutcome(Result.TEMPORARILY_REJECTED, reason)
        self.armed = True
        self._armed_at = self.t_s
        self._took_off = False
        self._battery_warning_at_arming = self.battery_warning  # PX4 acts only on a worse warning
        self._rcl_handled = self.rc_lost  # RC lost at arming: PX4 treats it as optional
        self.pos_ctl.reset()
        self.rate_ctl.reset()
        self._event(6, "Armed by external command")
        return CommandOutcome(Result.ACCEPTED)

    def disarm(self, force: bool = False, reason: str = "external command") -> CommandOutcome:
        if not self.armed:
            return CommandOutcome(Result.ACCEPTED, "already disarmed")
        if not force and self.landed_state not in (LandedState.ON_GROUND,):
            text = "Disarming denied: not landed"
            self._event(4, text)
            return CommandOutcome(Result.TEMPORARILY_REJECTED, text)
        self.armed = False
        self._touchdown_at = None
        self._delayed_failsafe = None
        self._event(6, f"Disarmed by {reason}")
        if self.nav_state in (NavState.AUTO_LAND, NavState.AUTO_RTL, NavState.AUTO_TAKEOFF):
            self._set_nav(NavState.AUTO_LOITER)
        return CommandOutcome(Result.ACCEPTED)

    def set_mode(self, main: int, sub: int) -> CommandOutcome:
        state = NavState.from_modes(main, sub)
        if state is None:
            text = f"Switching to mode {main}/{sub} is not possible: no manual control or unsupported"
            self._event(4, text)
            return CommandOutcome(Result.TEMPORARILY_REJECTED, text)
        return self.request_nav(state)

    def request_nav(self, state: NavState) -> CommandOutcome:
        # PX4 accepts OFFBOARD without a setpoint stream while disarmed (arming is then denied)
        # and refuses it while armed (DESIGN.md section 4)
        if state == NavState.OFFBOARD and not self.offboard_signal and self.armed:
            text = "Switching to Offboard is currently not possible: no offboard signal"
            self._event(4, text)
            return CommandOutcome(Result.TEMPORARILY_REJECTED, text)
        if state in _NEEDS_MANUAL_CONTROL and self.armed and not self.rc_available:
            # PX4 cannot run Position without manual control: while armed the switch is refused
            # (UserModeIntention::change; disarmed it is always accepted, and arming is denied);
            # its "Switching to Position is currently not available" goes to QGroundControl only
            return CommandOutcome(Result.TEMPORARILY_REJECTED, f"Switching to {state.label} is currently not available")
        if state == NavState.AUTO_TAKEOFF:
            return self.takeoff()
        self.failsafe = False  # a mode switch during a failsafe is a user takeover (PX4)
        self._delayed_failsafe = None
        self._set_nav(state)
        return CommandOutcome(Result.ACCEPTED)

    def takeoff(self, altitude_m: float = NAN) -> CommandOutcome:
        """NAV_TAKEOFF: climb to ``altitude_m`` above home (default MIS_TAKEOFF_ALT), then Hold."""
        if self.nav_state == NavState.AUTO_TAKEOFF:
            return CommandOutcome(Result.ACCEPTED, "takeoff already in progress")
        alt = altitude_m if _finite(altitude_m) and altitude_m > 0 else self.params["MIS_TAKEOFF_ALT"]
        pos = self.est.pos if self.est else (0.0, 0.0, 0.0)
        self._takeoff_target = (pos[0], pos[1], self.home[2] - alt)
        self.failsafe = False
        self._delayed_failsafe = None
        self._set_nav(NavState.AUTO_TAKEOFF)
        return CommandOutcome(Result.ACCEPTED)

    def land(self) -> CommandOutcome:
        return self.request_nav(NavState.AUTO_LAND)

    def set_position_target(self, target: PositionTarget) -> bool:
        """Take an offboard position/velocity/acceleration setpoint. Invalid mixes are ignored
        (returns False), as PX4's position controller refuses them."""
        if not target.valid():
            self._event(4, "Offboard setpoint ignored: invalid per-axis mix", throttle_s=5.0)
            return False
        for v in (*target.pos, *target.vel, *target.acc):
            if _finite(v) and abs(v) > 1e4:
                self._event(4, "Offboard setpoint ignored: out of range", throttle_s=5.0)
                return False
        self.position_target = target
        self.attitude_target = None
        self.last_setpoint_s = self.t_s
        return True

    def set_attitude_target(self, target: AttitudeTarget) -> bool:
        if not (0.0 <= target.thrust <= 1.0):
            return False
        self.attitude_target = target
        self.last_setpoint_s = self.t_s
        return True

    # ------------------------------------------------------------------ periodic work
    def position_tick(self, t_s: float, est: Estimate, dt: float) -> None:
        """Commander checks, navigator, land detector and position control (50 Hz)."""
        self.t_s = t_s
        self.est = est
        p = self.params
        if self._pending_events:
            self._fire_due_events()
        self._failsafe_checks()
        if self.armed and not self._took_off and p["COM_DISARM_PRFLT"] > 0 \
                and t_s - self._armed_at > p["COM_DISARM_PRFLT"] \
                and self.landed_state == LandedState.ON_GROUND and self.nav_state != NavState.AUTO_TAKEOFF:
            self.disarm(reason="auto-disarm: no takeoff")
        if self.nav_state == NavState.OFFBOARD and not self.offboard_signal and self.armed:
            self._offboard_lost()
        self._land_detector(t_s, est)

        if not self.armed:
            self._idle()
            return
        if self.landed_state == LandedState.ON_GROUND and not self._wants_climb():
            self._idle()
            return
        if self.nav_state == NavState.OFFBOARD and self.attitude_target is not None:
            a = self.attitude_target
            self.thrust_sp = a.thrust
            self.q_sp = a.q if a.q is not None else est.q
            return
        pos_sp, vel_sp, acc_sp, yaw = self._navigate(est, dt)
        pc = self.pos_ctl
        pc.update(est.pos, est.vel, est.acc, pos_sp, vel_sp, acc_sp, dt)
        thr = pc.thr_sp
        mag = math.sqrt(thr[0] ** 2 + thr[1] ** 2 + thr[2] ** 2)
        self.thrust_sp = mag
        if mag > 1e-6:
            self.q_sp = body_z_to_attitude((-thr[0] / mag, -thr[1] / mag, -thr[2] / mag), yaw)
        if self.landed_state == LandedState.IN_AIR and p["MPC_USE_HTE"] > 0.5:
            thrust_up = -thr[2]
            pc.hover_thrust = self.hte.update(thrust_up, -est.acc[2], dt)

    def attitude_tick(self, est: Estimate) -> None:
        if not self.armed:
            self.rates_sp = (0.0, 0.0, 0.0)
            return
        a = self.attitude_target if self.nav_state == NavState.OFFBOARD else None
        if a is not None and a.q is None:
            self.rates_sp = a.rates
        else:
            self.rates_sp = self.att_ctl.update(est.q, self.q_sp)

    def rate_tick(self, rates, dt: float) -> list[float]:
        """Rate PID and mixer (500 Hz); returns the commanded rotor thrusts (N)."""
        if not self.armed:
            self.rate_ctl.reset()
            self.motor_cmd = [0.0, 0.0, 0.0, 0.0]
            return self.motor_cmd
        landed = self.landed_state == LandedState.ON_GROUND
        self.torque_sp = self.rate_ctl.update(self.rates_sp, rates, dt, landed)
        self.motor_cmd = self.mixer.mix_normalized(self.torque_sp, self.thrust_sp)
        return self.motor_cmd

    # ------------------------------------------------------------------ internals
    def _idle(self) -> None:
        self.pos_ctl.reset()
        self.thrust_sp = 0.0
        if self.est is not None:
            self.q_sp = self.est.q

    def _wants_climb(self) -> bool:
        if self.nav_state == NavState.AUTO_TAKEOFF:
            return True
        if self.nav_state == NavState.OFFBOARD:
            if self.attitude_target is not None:
                return self.attitude_target.thrust > 0.0
            t = self.position_target
            return (_finite(t.vel[2]) and t.vel[2] < -0.1) or (_finite(t.pos[2]) and t.pos[2] < self.home[2] - 0.2) \
                or (_finite(t.acc[2]) and t.acc[2] < -0.5)
        return False

    def _offboard_lost(self) -> None:
        act = int(self.params["COM_OBL_RC_ACT"])
        if act == 7 or (act == 6):
            target = None
        elif act <= 2 and self.rc_available:
            target = NavState.POSCTL  # Position (Altitude and Stabilized are not modelled: Position for them)
        else:
            target = _OBL_ACTION.get(act) or _RCL_ACTION.get(int(self.params["NAV_RCL_ACT"]), NavState.AUTO_LOITER)
        self._event(3, "Failsafe activated: offboard signal lost")
        self.failsafe = True
        if target is None:
            self.disarm(force=True, reason="failsafe")
            self._set_nav(NavState.AUTO_LOITER)
        else:
            self._set_nav(target)

    def _land_detector(self, t_s: float, est: Estimate) -> None:
        alt = self.home[2] - est.pos[2]
        still = abs(est.vel[2]) < 0.25 and math.hypot(est.vel[0], est.vel[1]) < 0.5
        if self.landed_state in (LandedState.ON_GROUND, LandedState.TAKEOFF):
            if self.armed and alt > 0.3 and self.thrust_sp > 0.0:
                self.landed_state = LandedState.IN_AIR
                self._took_off = True
                self._event(6, "Takeoff detected")
            elif self.armed and self._wants_climb():
                self.landed_state = LandedState.TAKEOFF
            elif self.landed_state == LandedState.TAKEOFF and not self.armed:
                self.landed_state = LandedState.ON_GROUND
            return
        descending = self.nav_state in (NavState.AUTO_LAND,) or (
            self.nav_state == NavState.AUTO_RTL and self._rtl_phase == "land") or (
            self.nav_state == NavState.OFFBOARD and not self._wants_climb())
        if alt < 0.15 and still and (descending or not self.armed):
            if self._landed_since is None:
                self._landed_since = t_s
            elif t_s - self._landed_since > 0.5:
                self.landed_state = LandedState.ON_GROUND
                self._landed_since = None
                self._touchdown_at = t_s
                self._event(6, "Landing detected")
        else:
            self._landed_since = None
        if self.landed_state == LandedState.ON_GROUND:
            return
        if self.nav_state == NavState.AUTO_LAND or (self.nav_state == NavState.AUTO_RTL and self._rtl_phase == "land"):
            self.landed_state = LandedState.LANDING
        else:
            self.landed_state = LandedState.IN_AIR

    def check_auto_disarm(self, t_s: float) -> None:
        if self.armed and self._touchdown_at is not None and self.params["COM_DISARM_LAND"] >= 0 \
                and self.landed_state == LandedState.ON_GROUND \
                and t_s - self._touchdown_at >= self.params["COM_DISARM_LAND"]:
            self.disarm(reason="auto-disarm after landing")

    def _start_rtl(self) -> None:
        est = self.est
        pos = est.pos if est else (0.0, 0.0, 0.0)
        alt = self.home[2] - pos[2]
        dist = math.hypot(pos[0] - self.home[0], pos[1] - self.home[1])
        p = self.params
        cone = math.radians(p["RTL_CONE_ANG"])
        cone_alt = dist / math.tan(cone) if 0 < cone < math.pi / 2 else p["RTL_RETURN_ALT"]
        ret = min(p["RTL_RETURN_ALT"], max(p["RTL_DESCEND_ALT"], cone_alt))
        self._rtl_alt = max(alt, ret)
        self._rtl_phase = "climb"

    def _navigate(self, est: Estimate, dt: float):
        """Setpoints (pos, vel, acc, yaw) for the current mode."""
        p = self.params
        ramp_limits = (p["MPC_XY_CRUISE"], p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"], p["MPC_ACC_HOR"])
        st = self.nav_state
        yaw = self._yaw_sp
        nan3 = (NAN, NAN, NAN)
        if st == NavState.OFFBOARD:
            t = self.position_target
            if _finite(t.yaw):
                yaw = t.yaw
            elif _finite(t.yaw_rate):
                self._yaw_sp += t.yaw_rate * dt
                yaw = self._yaw_sp
            return t.pos, t.vel, t.acc, yaw
        if st == NavState.AUTO_TAKEOFF:
            tgt = self._takeoff_target
            self._ramp.step(tgt, ramp_limits[0], p["MPC_TKO_SPEED"], ramp_limits[2], ramp_limits[3], dt)
            if self._ramp.pos[2] == tgt[2] and abs(est.pos[2] - tgt[2]) < 0.25 and self.landed_state == LandedState.IN_AIR:
                self._set_nav(NavState.AUTO_LOITER)
                self._hold = tgt
            return tuple(self._ramp.pos), tuple(self._ramp.vel), nan3, yaw
        if st in (NavState.AUTO_LOITER, NavState.POSCTL):
            self._ramp.step(self._hold, *ramp_limits, dt)
            return tuple(self._ramp.pos), tuple(self._ramp.vel), nan3, yaw
        if st == NavState.AUTO_RTL and self._rtl_phase != "land":
            home = self.home
            if self._rtl_phase == "climb":
                tgt = (self._ramp.pos[0], self._ramp.pos[1], home[2] - self._rtl_alt)
                if est.pos[2] <= tgt[2] + 0.5:
                    self._rtl_phase = "return"
            if self._rtl_phase == "return":
                tgt = (home[0], home[1], home[2] - self._rtl_alt)
                if math.hypot(est.pos[0] - home[0], est.pos[1] - home[1]) < 0.5:
                    self._rtl_phase = "land"
                    self._event(6, "RTL: landing")
            self._ramp.step(tgt, *ramp_limits, dt)
            return tuple(self._ramp.pos), tuple(self._ramp.vel), nan3, yaw
        # AUTO_LAND (and the last RTL phase): hold horizontally, descend at the land speed.
        alt = self.home[2] - est.pos[2]
        speed = p["MPC_LAND_SPEED"] if alt < p["MPC_LAND_ALT2"] else p["MPC_Z_VEL_MAX_DN"]
        hx, hy = (self.home[0], self.home[1]) if st == NavState.AUTO_RTL else self._hold[:2]
        self._ramp.step((hx, hy, self._ramp.pos[2]), *ramp_limits, dt)
        return (self._ramp.pos[0], self._ramp.pos[1], NAN), (self._ramp.vel[0], self._ramp.vel[1], speed), nan3, yaw

    # ------------------------------------------------------------------ scenario events
    @property
    def rc_available(self) -> bool:
        """PX4 has manual control: an RC link that is not lost, and COM_RC_IN_MODE not 4."""
        return self.has_rc and not self.rc_lost and int(self.params["COM_RC_IN_MODE"]) != 4

    @property
    def takeover_at_s(self) -> float | None:
        """Vehicle time (s) of the first event-driven takeover (:attr:`takeover`), None until then."""
        return self.takeover.t_s if self.takeover else None

    def _fire_due_events(self) -> None:
        t = self.t_s
        due = [ev for ev in self._pending_events if self._event_due(ev, t)]
        if not due:
            return
        self._pending_events = [ev for ev in self._pending_events if not any(ev is d for d in due)]
        for ev in due:  # in scenario order
            self.fired_events.append((t, ev))
            self._apply_event(ev)

    def _event_due(self, ev: PilotEvent, t: float) -> bool:
        if not ev.after_mode:
            return t >= ev.at_s - _EPS  # NaN (no trigger) never fires
        n = 0
        for t_entry, state in self.mode_changes:
            if state.name == ev.after_mode:
                n += 1
                if n == ev.count:
                    return t >= t_entry + ev.after_s - _EPS
        return False

    def _apply_event(self, ev: PilotEvent) -> None:
        before = (self.nav_state, self.armed)
        kind = ev.kind
        if kind == EventKind.RC_MODE_SWITCH:
            # PX4 switches at once (ACTION_SWITCH_MODE from the RC) and sends no STATUSTEXT for it;
            # a switch flipped on a silent RC link never reaches it
            if self.rc_available and self._rc_silent_since is None:
                self.request_nav(NavState[ev.target_mode])
        elif kind == EventKind.GCS_MODE:
            self.set_mode(*NavState[ev.target_mode].value)  # DO_SET_MODE, as from any link
        elif kind == EventKind.RC_LOSS:
            if self.has_rc and self._rc_silent_since is None:
                self._rc_silent_since = self.t_s  # lost after COM_RC_LOSS_T (_failsafe_checks)
        elif kind == EventKind.BATTERY_LOW:
            self._battery_falls(BATTERY_LEVELS.index(ev.level) + 1)
        elif kind == EventKind.GEOFENCE_BREACH:
            self._geofence_breach(ev.fence)
        elif kind == EventKind.DISARM:
            self.disarm(force=True)  # "Disarmed by external command", in the air too
        if (self.nav_state, self.armed) != before:
            self._took_over(kind)

    def _took_over(self, kind: EventKind) -> None:
        if self.takeover is None:
            self.takeover = Takeover(self.t_s, kind, self.nav_state, self.armed)

    def _failsafe_checks(self) -> None:
        """RC-loss detection and failsafe, and the action due after a failsafe's Hold (50 Hz)."""
        p = self.params
        if self._rc_silent_since is not None and not self.rc_lost \
                and self.t_s - self._rc_silent_since >= p["COM_RC_LOSS_T"] - _EPS:
            self.rc_lost = True  # PX4 reports "Manual control lost" as an event only, no STATUSTEXT
        if self.rc_lost and self.armed and not self._rcl_handled and int(p["COM_RC_IN_MODE"]) != 4 \
                and not self._rc_loss_exempt():
            self._rcl_handled = True
            self._failsafe(EventKind.RC_LOSS, _RCL_FAILSAFE.get(int(p["NAV_RCL_ACT"]), _Act.NONE))
        if self._delayed_failsafe is not None and self.t_s >= self._delayed_failsafe[0] - _EPS:
            _, action = self._delayed_failsafe
            self._delayed_failsafe = None
            self._event(SEV_CRITICAL, "Failsafe activated")
            self._set_nav(_ACT_MODE[action])

    def _rc_loss_exempt(self) -> bool:
        """COM_RCL_EXCEPT: bit 2 exempts Offboard, bit 1 the auto modes; never Position."""
        bits = int(self.params["COM_RCL_EXCEPT"])
        if self.nav_state == NavState.OFFBOARD:
            return bool(bits & 4)
        if self.nav_state == NavState.POSCTL:
            return False
        return bool(bits & 2)

    def _battery_falls(self, level: int) -> None:
        """The battery's state of charge falls just below warning ``level`` (1 low, 2 critical,
        3 emergency): the health check's STATUSTEXT, then COM_LOW_BAT_ACT."""
        p = self.params
        threshold = (p["BAT_LOW_THR"], p["BAT_CRIT_THR"], p["BAT_EMERGEN_THR"])[level - 1]
        self.battery_remaining = min(self.battery_remaining, threshold - 0.01)
        if level <= self.battery_warning:
            return
        self.battery_warning = level
        self._event(*_BATTERY_TEXT[level])
        if self.armed and level > self._battery_warning_at_arming:
            action = _BATTERY_FAILSAFE.get(level, {}).get(int(p["COM_LOW_BAT_ACT"]), _Act.WARN)
            self._failsafe(EventKind.BATTERY_LOW, action)

    def _geofence_breach(self, fence: str) -> None:
        act = int(self.params["GF_ACTION"])
        if act == 0:
            return  # GF_ACTION None: the navigator does not check the fence at all
        self._event(SEV_CRITICAL, _FENCE_TEXT[fence])
        self._failsafe(EventKind.GEOFENCE_BREACH, _GF_FAILSAFE.get(act, _Act.WARN))

    def _failsafe(self, cause: EventKind, action: _Act) -> None:
        """PX4's failsafe framework for one newly failed condition (armed only): Hold at once;
        Return or Land after a Hold of COM_FAIL_ACT_T (the pilot may switch modes meanwhile);
        Disarm and Terminate (modelled as a disarm: the motors stop) at once."""
        if action <= _Act.WARN or not self.armed:
            return  # a warning's own text (PX4's failsafe "events") is not a STATUSTEXT
        if action in (_Act.DISARM, _Act.TERMINATE):
            self._event(SEV_CRITICAL, "Failsafe activated")
            self.disarm(force=True, reason="failsafe")
            self._took_over(cause)
            return
        if action == _Act.RTL and self.nav_state in (NavState.AUTO_RTL, NavState.AUTO_LAND):
            return  # PX4 turns a Return into a warning while returning or landing
        target = _ACT_MODE[action]
        if self._delayed_failsafe is not None:  # in the Hold before another action: the worse one, when due
            due, pending = self._delayed_failsafe
            self._delayed_failsafe = (due, max(pending, action))
            return
        delay = self.params["COM_FAIL_ACT_T"]
        was_failsafe = self.failsafe
        in_failsafe_hold = was_failsafe and self.nav_state == NavState.AUTO_LOITER
        # no Hold first when already in a failsafe Return or Land (PX4 clears the delay then)
        beyond_hold = was_failsafe and self.nav_state in (NavState.AUTO_RTL, NavState.AUTO_LAND)
        self.failsafe = True
        if target != NavState.AUTO_LOITER and delay > 0.1 and not beyond_hold:
            if not in_failsafe_hold:  # PX4 notifies only an action worse than the one selected
                self._event(SEV_CRITICAL, f"Failsafe activated: entering Hold for {int(delay + 0.5)} seconds")
            self._delayed_failsafe = (self.t_s + delay, action)
            self._set_nav(NavState.AUTO_LOITER)
        else:
            if not (was_failsafe and self.nav_state == target):  # not the action already selected
                self._event(SEV_CRITICAL, "Failsafe activated")
            self._set_nav(target)
        self._took_over(cause)

    # ------------------------------------------------------------------ reporting
    @property
    def custom_mode(self) -> int:
        return self.nav_state.custom_mode

    @property
    def hover_thrust(self) -> float:
        return self.pos_ctl.hover_thrust
