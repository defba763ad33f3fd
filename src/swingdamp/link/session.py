"""The companion's PX4 session, sans-I/O (h11's shape, STYLE.md).

:class:`Px4Session` is fed decoded MAVLink messages with the time they arrived
(:meth:`Px4Session.on_message`) and asked what to send (:meth:`Px4Session.poll`). It owns the
protocol: command retries and ACK matching (including PX4's double DO_SET_MODE ACK), mode
confirmation from HEARTBEAT/CURRENT_MODE, the parameter protocol, the offboard pre-stream rule,
the setpoint keep-alive, the companion's own HEARTBEAT and the telemetry watchdog. It has no
clock, no sockets and no event loop: every ``now`` comes from the caller, wall-clock seconds on a
real link and vehicle seconds in lockstep. Vehicle time itself always comes from the telemetry
(``time_boot_ms`` / ``time_usec``).

Operations (commands, mode changes, parameter reads and writes) return an :class:`Operation`
whose ``done`` flips once the protocol has an answer; ``result()`` then returns its value or
raises the :class:`VehicleError` that says why not. The caller owns overall timeouts.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from swingdamp.link.dialect import PX4, Dialect, DialectError, dialect_for, tilt_acceleration
from swingdamp.link.payload_position import GlobalFix, PendulumFill, acceleration_ned, interpolate, swing_fix
from swingdamp.link.takeover import ControlWatch, Takeover
from swingdamp.link.px4 import (NAN, PRESTREAM_MIN_HZ, PRESTREAM_S, M, Mode, Setpoint, custom_mode,
                           decode_custom_mode, result_name)

COMPANION_IDS = (245, M.MAV_COMP_ID_ONBOARD_COMPUTER)
PARAM_ATTEMPTS = 5  # PARAM_REQUEST_READs / PARAM_SETs before a parameter is given up on


# ---------------------------------------------------------------------- errors

class VehicleError(RuntimeError):
    """A vehicle operation failed; the message says what and why."""


class NoHeartbeat(VehicleError):
    pass


class LinkLost(VehicleError):
    pass


class TakenOver(VehicleError):
    """Someone else took the vehicle (the pilot's RC, a ground station, PX4's failsafe): from
    then on the run sends no command and no setpoint (:mod:`swingdamp.link.takeover`)."""


class CommandRefused(VehicleError):
    def __init__(self, what: str, result: int | None, reason: str = ""):
        self.result = result
        super().__init__(f"{what}: {result_name(result)}" + (f" ({reason})" if reason else ""))


# ---------------------------------------------------------------------- the mirror

def prestream_ok(times_s: list[float], now_s: float, clocks_s: list[float] | None = None,
                 rate: float = 1.0) -> bool:
    """True when the setpoints sent at ``times_s`` (vehicle time) cover the last PRESTREAM_S
    seconds at >= PRESTREAM_MIN_HZ (no gap longer than 1/PRESTREAM_MIN_HZ). ``clocks_s``: the
    sender's own clock at each send, ``rate`` vehicle seconds per second of it; a gap between two
    sends counts as the shorter of the two measures (an estimate of vehicle time that snaps to
    each position as it arrives opens gaps in a steady stream over a queued link)."""
    first = next((i for i, t in enumerate(times_s) if t >= now_s - PRESTREAM_S - 1e-9), None)
    if first is None or times_s[first] > now_s - PRESTREAM_S + 1.0 / PRESTREAM_MIN_HZ:
        return False
    recent = times_s[first:]
    gaps = [b - a for a, b in zip(recent, recent[1:])]
    if clocks_s is not None:
        c = clocks_s[first:]
        gaps = [min(g, (cb - ca) * rate) for g, ca, cb in zip(gaps, c, c[1:])]
    return max(gaps + [now_s - recent[-1]]) <= 1.0 / PRESTREAM_MIN_HZ + 1e-9


@dataclass
class VehicleState:
    """The autopilot as the companion sees it. SI units, NED, radians.

    ``payload_vector`` is the DEBUG_VECT name carrying (theta_N, theta_E, tension), or None;
    ``payload_sysid`` the MAVLink system of a payload that reports its own GLOBAL_POSITION_INT
    (:mod:`swingdamp.link.payload_position`), or None. ``dialect`` names the modes and reads what
    differs between autopilots (:mod:`swingdamp.link.dialect`). Fields ending in ``_at`` are in the
    session's clock (the ``now`` of the message's arrival).
    """

    payload_vector: str | None = "PAYLOAD"
    payload_sysid: int | None = None
    payload_offset_s: float = 0.0  # how far the vehicle's reported position lags the payload's (plan key)
    dialect: Dialect = PX4
    autopilot_id: int | None = None  # the autopilot's HEARTBEAT autopilot field
    sysid: int | None = None
    heartbeat_at: float = -math.inf
    mode_seen_at: float = -math.inf  # last HEARTBEAT or CURRENT_MODE
    custom_mode: int = 0
    armed: bool = False
    system_status: int = 0
    landed_state: int = M.MAV_LANDED_STATE_UNDEFINED
    t_s: float = NAN  # vehicle time of the latest LOCAL_POSITION_NED
    position_at: float = -math.inf
    position_ned: tuple = (NAN, NAN, NAN)
    velocity_ned: tuple = (NAN, NAN, NAN)
    attitude_rpy: tuple = (NAN, NAN, NAN)
    thrust: float = NAN
    acc_sp_ned: tuple = (NAN, NAN, NAN)  # the position controller's output (POSITION_TARGET afx..)
    vel_sp_ned: tuple = (NAN, NAN, NAN)
    payload_angles: tuple = (NAN, NAN)  # theta_N, theta_E
    cable_tension: float = NAN
    payload_t_s: float = NAN
    specific_force: tuple = (NAN, NAN, NAN)  # the accelerometer (HIGHRES_IMU), m/s^2, body FRD
    statustexts: list = field(default_factory=list)  # (at, severity, text)
    params: dict = field(default_factory=dict)
    param_types: dict = field(default_factory=dict)
    param_seen: dict = field(default_factory=dict)  # name -> PARAM_VALUEs received
    home_alt_m: float = NAN  # AMSL, from HOME_POSITION
    home_seen: int = 0
    prearm_ok: bool | None = None  # SYS_STATUS health bit; None until a SYS_STATUS arrived
    n_positions: int = 0
    n_payload: int = 0  # DEBUG_VECTs of the payload sensor (or the payload's own positions) received
    n_stale: int = 0  # samples that arrived after a newer one (reordered on the link), dropped
    # the autopilot's own recent samples, one per LOCAL_POSITION_NED (Sample.of at its time)
    history: collections.deque = field(default_factory=lambda: collections.deque(maxlen=64))
    # (arrival in the session's clock, vehicle time) of recent LOCAL_POSITION_NEDs
    arrivals: collections.deque = field(default_factory=lambda: collections.deque(maxlen=200))
    # with payload_sysid: the vehicle's recent GLOBAL_POSITION_INTs, and the swing between the payload's reports
    global_history: collections.deque = field(default_factory=lambda: collections.deque(maxlen=64))
    payload_fill: PendulumFill = field(default_factory=PendulumFill)
    _mode_name: tuple = field(default=(None, ""), repr=False, compare=False)  # (custom_mode, its name)

    @property
    def time_rate(self) -> float:
        """Vehicle seconds per second of the session's clock (a SITL's speed factor; 1 for a
        real vehicle and in lockstep), from the recent positions' arrivals."""
        if len(self.arrivals) < 10:
            return 1.0
        (w0, v0), (w1, v1) = self.arrivals[0], self.arrivals[-1]
        return (v1 - v0) / (w1 - w0) if w1 > w0 else 1.0

    @property
    def mode(self) -> tuple[int, int]:
        return decode_custom_mode(self.custom_mode)

    @property
    def mode_name(self) -> str:
        if self._mode_name[0] != self.custom_mode:  # named once per mode change, not per sample
            self._mode_name = (self.custom_mode, self.dialect.mode_name(self.custom_mode))
        return self._mode_name[1]

    @property
    def in_air(self) -> bool:
        return self.landed_state in (M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_TAKEOFF,
                                     M.MAV_LANDED_STATE_LANDING)

    def last_text(self, since: float = -math.inf) -> str:
        """The latest STATUSTEXT that arrived at or after ``since``, or ""."""
        if self.statustexts and self.statustexts[-1][0] >= since:
            return self.statustexts[-1][2]
        return ""

    def apply(self, msg, now: float) -> str:
        """Update from one message; returns its type (or HEARTBEAT_OTHER / OTHER_SYSTEM)."""
        t = msg.get_type()
        if t == "HEARTBEAT":
            if msg.autopilot == M.MAV_AUTOPILOT_INVALID or msg.get_srcComponent() != M.MAV_COMP_ID_AUTOPILOT1:
                return "HEARTBEAT_OTHER"
            if self.sysid is None:
                self.sysid = msg.get_srcSystem()
                self.autopilot_id = msg.autopilot
            elif msg.get_srcSystem() != self.sysid:
                return "OTHER_SYSTEM"
            self.heartbeat_at = self.mode_seen_at = now
            self.custom_mode = msg.custom_mode
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.system_status = msg.system_status
        elif self.sysid is None or msg.get_srcSystem() != self.sysid:
            if t == "GLOBAL_POSITION_INT" and msg.get_srcSystem() == self.payload_sysid and self.payload_sysid:
                return self._payload_position(msg)
            return "OTHER_SYSTEM"
        elif t == "LOCAL_POSITION_NED":
            if msg.time_boot_ms / 1000.0 <= self.t_s:  # overtaken on the link: older than what we have
                self.n_stale += 1
                return "STALE"
            self.t_s = msg.time_boot_ms / 1000.0
            if self.payload_sysid is not None:  # the swing at this sample, from the payload's last report
                filled = self.payload_fill.at(self.t_s, self.pivot_acceleration())
                if filled is not None:
                    self.payload_angles, self.payload_t_s = filled
            self.position_at = now
            self.position_ned = (msg.x, msg.y, msg.z)
            self.velocity_ned = (msg.vx, msg.vy, msg.vz)
            self.n_positions += 1
            self.history.append(Sample.of(self, self.t_s))
            self.arrivals.append((now, self.t_s))
        elif t == "CURRENT_MODE":
            self.custom_mode = msg.custom_mode
            self.mode_seen_at = now
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif t == "ATTITUDE":
            self.attitude_rpy = (msg.roll, msg.pitch, msg.yaw)
        elif t == "ATTITUDE_TARGET":
            self.thrust = msg.thrust
            if self.dialect.acc_from_attitude_target:  # ArduPilot: the PID's output is the tilt asked for
                self.acc_sp_ned = tilt_acceleration(msg.q)
        elif t == "POSITION_TARGET_LOCAL_NED":
            if not self.dialect.acc_from_attitude_target:
                self.acc_sp_ned = (msg.afx, msg.afy, msg.afz)
            self.vel_sp_ned = (msg.vx, msg.vy, msg.vz)
        elif t == "GLOBAL_POSITION_INT":
            if self.payload_sysid is not None:
                fix = GlobalFix.of(msg)
                if not self.global_history or fix.t_s > self.global_history[-1].t_s:
                    self.global_history.append(fix)
        elif t == "DEBUG_VECT":
            if self.payload_vector is not None and msg.name == self.payload_vector:
                if msg.time_usec * 1e-6 <= self.payload_t_s:  # overtaken on the link
                    self.n_stale += 1
                    return "STALE"
                self.payload_angles = (msg.x, msg.y)
                self.cable_tension = msg.z
                self.payload_t_s = msg.time_usec * 1e-6
                self.n_payload += 1
        elif t == "HIGHRES_IMU":
            self.specific_force = (msg.xacc, msg.yacc, msg.zacc)
        elif t == "STATUSTEXT":
            self.statustexts.append((now, msg.severity, msg.text))
            del self.statustexts[:-200]
        elif t == "PARAM_VALUE":
            self.params[msg.param_id] = self.dialect.param_from_wire(msg.param_value, msg.param_type)
            self.param_types[msg.param_id] = msg.param_type
            self.param_seen[msg.param_id] = self.param_seen.get(msg.param_id, 0) + 1
        elif t == "SYS_STATUS":
            self.prearm_ok = bool(msg.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
        elif t == "HOME_POSITION":
            self.home_alt_m = msg.altitude / 1000.0
            self.home_seen += 1
        return t

    def pivot_acceleration(self) -> tuple:
        """The vehicle's NED acceleration (m/s^2), what drives the payload's pendulum: from the
        accelerometer and the attitude (R f + g), the acceleration setpoint without them."""
        f, rpy = self.specific_force, self.attitude_rpy
        if all(math.isfinite(v) for v in (*f, *rpy)):
            return acceleration_ned(f, rpy)
        return self.acc_sp_ned

    def _payload_position(self, msg) -> str:
        """The payload's own GLOBAL_POSITION_INT: its swing against the vehicle's position then."""
        fix = GlobalFix.of(msg)
        if self.payload_fill.fix is not None and fix.t_s <= self.payload_fill.fix.t_s:  # overtaken on the link
            self.n_stale += 1
            return "STALE"
        self.n_payload += 1
        vehicle = interpolate(self.global_history, fix.t_s + self.payload_offset_s)
        swing = swing_fix(vehicle, fix) if vehicle is not None else None
        if swing is None:  # no vehicle position then, or the payload not below the vehicle (on the ground)
            self.payload_fill.fix = None
            self.payload_angles = (NAN, NAN)
            return "PAYLOAD_POSITION"
        self.payload_fill.update(swing, self.pivot_acceleration())
        self.payload_angles = swing.angles
        self.payload_t_s = swing.t_s
        return "PAYLOAD_POSITION"


@dataclass(frozen=True)
class Sample:
    """The vehicle at one control tick. ``t_s`` is the tick on the Ts grid (vehicle time)."""

    t_s: float
    t_meas_s: float  # vehicle time of the LOCAL_POSITION_NED used
    position_ned: tuple
    velocity_ned: tuple
    attitude_rpy: tuple
    thrust: float
    acc_sp_ned: tuple  # the autopilot's acceleration setpoint (its velocity PID's output)
    payload_angles: tuple  # (theta_N, theta_E) rad, NaN without a sensor
    mode: str
    armed: bool
    landed_state: int
    payload_t_s: float = NAN  # vehicle time of the payload angles used
    filled: bool = False  # a tick the companion missed, interpolated from the autopilot's samples
    specific_force: tuple = (NAN, NAN, NAN)  # the accelerometer's latest (m/s^2, body FRD)

    @classmethod
    def of(cls, st: VehicleState, t_grid: float) -> "Sample":
        return cls(t_s=t_grid, t_meas_s=st.t_s, position_ned=st.position_ned, velocity_ned=st.velocity_ned,
                   attitude_rpy=st.attitude_rpy, thrust=st.thrust, acc_sp_ned=st.acc_sp_ned,
                   payload_angles=st.payload_angles, mode=st.mode_name, armed=st.armed,
                   landed_state=st.landed_state, payload_t_s=st.payload_t_s, specific_force=st.specific_force)

    @classmethod
    def interpolated(cls, before: "Sample", after: "Sample", t_grid: float) -> "Sample":
        """A missed tick at ``t_grid`` from the autopilot's samples on either side of it:
        position, velocity, attitude, payload angles and setpoints linear in time, the rest
        from the nearer sample."""
        span = after.t_meas_s - before.t_meas_s
        w = min(max((t_grid - before.t_meas_s) / span, 0.0), 1.0) if span > 0 else 1.0

        def lerp(a, b):
            return tuple(x + w * (y - x) for x, y in zip(a, b))
        near = after if w >= 0.5 else before
        return dataclasses.replace(
            near, t_s=t_grid, t_meas_s=before.t_meas_s + w * span,
            position_ned=lerp(before.position_ned, after.position_ned),
            velocity_ned=lerp(before.velocity_ned, after.velocity_ned),
            attitude_rpy=lerp(before.attitude_rpy, after.attitude_rpy),
            acc_sp_ned=lerp(before.acc_sp_ned, after.acc_sp_ned),
            payload_angles=lerp(before.payload_angles, after.payload_angles),
            thrust=before.thrust + w * (after.thrust - before.thrust), filled=True)


# ---------------------------------------------------------------------- commands

@dataclass
class PendingCommand:
    command: int
    params: tuple
    attempts: int
    sent_at: float
    results: list = field(default_factory=list)  # every ACK result received, in order
    done: bool = False
    done_at: float = math.inf
    timed_out: bool = False

    @property
    def result(self) -> int | None:
        return self.results[-1] if self.results else None


class CommandTracker:
    """COMMAND_LONG bookkeeping: one outstanding command per command id (MAVLink's rule).

    ``start`` returns the message to send; ``on_ack`` records an ACK (IN_PROGRESS keeps the
    command open); ``poll`` returns retries that are due and marks commands that ran out.
    """

    def __init__(self, target: tuple[int, int] = (1, 1), own: tuple[int, int] = COMPANION_IDS,
                 retry_s: float = 0.5, attempts: int = 4):
        self.target = target
        self.own = own
        self.retry_s = retry_s
        self.max_attempts = attempts
        self.pending: dict[int, PendingCommand] = {}

    def _message(self, pc: PendingCommand):
        return M.MAVLink_command_long_message(self.target[0], self.target[1], pc.command,
                                              pc.attempts - 1, *pc.params)

    def start(self, command: int, params: tuple, now: float):
        p = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        pc = PendingCommand(command, p, 1, now)
        self.pending[command] = pc
        return pc, self._message(pc)

    def on_ack(self, ack, now: float) -> PendingCommand | None:
        """Record an ACK. Late ACKs of a finished command are still recorded for a while: some
        PX4 versions send an early ACCEPTED and then the commander's real verdict."""
        if ack.target_system not in (0, self.own[0]) or ack.target_component not in (0, self.own[1]):
            return None
        pc = self.pending.get(ack.command)
        if pc is None:
            return None
        pc.results.append(ack.result)
        if ack.result != M.MAV_RESULT_IN_PROGRESS and not pc.done:
            pc.done = True
            pc.done_at = now
        return pc

    def poll(self, now: float) -> list:
        out = []
        for cmd, pc in list(self.pending.items()):
            if pc.done:
                if now - pc.done_at > 2.0:
                    del self.pending[cmd]
                continue
            if pc.results and pc.results[-1] == M.MAV_RESULT_IN_PROGRESS:
                continue
            if now - pc.sent_at >= self.retry_s:
                if pc.attempts >= self.max_attempts:
                    pc.timed_out = True
                    pc.done = True
                    pc.done_at = now
                else:
                    pc.attempts += 1
                    pc.sent_at = now
                    out.append(self._message(pc))
        return out


# ---------------------------------------------------------------------- operations

class Operation:
    """A request to the autopilot in flight. ``done`` once answered (or given up on)."""

    what: str = "operation"

    def __init__(self, what: str):
        self.what = what
        self.done = False
        self.value = None
        self.error: VehicleError | None = None

    def _finish(self, value=None, error: VehicleError | None = None) -> None:
        if not self.done:
            self.done, self.value, self.error = True, value, error

    def update(self, session: "Px4Session", now: float) -> list:
        """Advance the operation; returns messages to send (retries)."""
        return []

    def result(self):
        if not self.done:
            raise VehicleError(f"{self.what}: no answer yet")
        if self.error is not None:
            raise self.error
        return self.value


class CommandOp(Operation):
    """A COMMAND_LONG: ACCEPTED -> done with the result; anything else -> CommandRefused."""

    def __init__(self, what: str, pc: PendingCommand, started: float):
        super().__init__(what)
        self.pc = pc
        self.started = started

    def update(self, session, now):
        pc = self.pc
        if not pc.done:
            return []
        if pc.timed_out or pc.result is None:
            self._finish(error=CommandRefused(self.what, None, f"no COMMAND_ACK after {pc.attempts} tries"))
        elif pc.result != M.MAV_RESULT_ACCEPTED:
            self._finish(error=CommandRefused(self.what, pc.result, session.state.last_text(self.started)))
        else:
            self._finish(pc.result)
        return []


class ModeOp(Operation):
    """DO_SET_MODE confirmed from HEARTBEAT/CURRENT_MODE, never from an ACCEPTED ACK alone: some
    PX4 versions ACK early and refuse later (DESIGN.md section 4)."""

    def __init__(self, mode: Mode, pc: PendingCommand, started: float):
        super().__init__(f"switch to {mode.name}")
        self.mode = mode
        self.pc = pc
        self.started = started

    def update(self, session, now):
        pc, st = self.pc, session.state
        refused = [r for r in pc.results if r not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS)]
        if refused:
            self._finish(error=CommandRefused(self.what, refused[-1], st.last_text(self.started)))
        elif pc.results and st.custom_mode == st.dialect.custom_mode(self.mode) and st.mode_seen_at >= self.started:
            self._finish(self.mode)
        elif pc.timed_out:
            self._finish(error=CommandRefused(self.what, None, f"no COMMAND_ACK after {pc.attempts} tries"))
        return []


class ParamOp(Operation):
    """PARAM_REQUEST_READ (``value`` None) or PARAM_SET, answered by a PARAM_VALUE echo; resent
    every ``retry_s`` up to ``attempts`` times."""

    def __init__(self, name: str, value: float | None, raw: tuple | None, started: float, retry_s: float,
                 attempts: int, seen_before: int):
        super().__init__(f"parameter {name}")
        self.name, self.want, self.raw = name, value, raw
        self.sent_at, self.retry_s, self.attempts, self.tries = started, retry_s, attempts, 1
        self.seen_before = seen_before

    def message(self, target):
        if self.raw is None:
            return M.MAVLink_param_request_read_message(*target, self.name.encode(), -1)
        return M.MAVLink_param_set_message(*target, self.name.encode(), *self.raw)

    @property
    def timeout_s(self) -> float:
        """How long all its tries may take, with 2 s for the last answer to come."""
        return self.retry_s * self.attempts + 2.0

    def update(self, session, now):
        st = session.state
        if st.param_seen.get(self.name, 0) > self.seen_before:
            got = st.params[self.name]
            if self.want is not None and not math.isclose(got, self.want, rel_tol=1e-6, abs_tol=1e-6):
                self._finish(error=VehicleError(f"parameter {self.name}: autopilot kept {got:g} instead of "
                                                f"{self.want:g}"))
            else:
                self._finish(got)
            return []
        if now - self.sent_at < self.retry_s:
            return []
        if self.tries >= self.attempts:
            verb = "PARAM_REQUEST_READ" if self.raw is None else "PARAM_SET"
            self._finish(error=VehicleError(f"parameter {self.name}: no PARAM_VALUE after {self.tries} "
                                            f"{verb}s (does this autopilot have it?)"))
            return []
        self.tries += 1
        self.sent_at = now
        return [self.message(session.target)]


# ---------------------------------------------------------------------- streams the companion needs

@dataclass(frozen=True)
class StreamRequest:
    msg_id: int
    interval_us: int
    essential: bool  # a refusal ends the connection; otherwise it is a warning


def stream_requests(sample_time_s: float, payload_vector: str | None, imu_swing: bool | None = None,
                    payload_sysid: int | None = None) -> list[StreamRequest]:
    """SET_MESSAGE_INTERVAL requests for what the flights read, and off (-1) for PX4's default
    streams the session never reads (each costs the companion a frame to take apart).

    Every stream comes once per tick: LOCAL_POSITION_NED (it drives the tick, on a grid placed
    halfway between its arrivals: :func:`swingdamp.link.vehicle.grid_phase`), POSITION_TARGET_LOCAL_NED
    (the identification's input), the payload sensor's DEBUG_VECT, the attitude, the thrust and
    the accelerometer. Each frame read costs the companion's tick about 50 us on a small computer
    (a datagram, a wake-up, a decode), and twice the control rate for the position, the target and
    the sensor cost it a fifth of its CPU (1961 -> 1549 us per tick here): a sample at most Ts old
    instead of Ts/2 is the cheaper trade at a swing period of seconds. When the swing is
    estimated from the IMU (``imu_swing``; default: when there is no payload sensor), the
    accelerometer and the attitude come at twice the control rate.
    Without a sensor DEBUG_VECT is off. With a payload that reports its own position
    (``payload_sysid``) the vehicle's GLOBAL_POSITION_INT comes at twice the control rate (the
    swing is the payload's position against it), else it is off. HEARTBEAT is not requested
    (PX4 answers that with FAILED).
    """
    fast, tick = int(round(sample_time_s / 2 * 1e6)), int(round(sample_time_s * 1e6))
    imu = fast if (payload_vector is None if imu_swing is None else imu_swing) else tick
    if payload_sysid is not None:  # the payload's own position, not a DEBUG_VECT (ArduPilot has no such stream)
        return [StreamRequest(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, fast, True),
                StreamRequest(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, fast, False),
                StreamRequest(M.MAVLINK_MSG_ID_ATTITUDE, imu, False),
                StreamRequest(M.MAVLINK_MSG_ID_ATTITUDE_TARGET, fast, False),
                StreamRequest(M.MAVLINK_MSG_ID_HIGHRES_IMU, imu, False),
                StreamRequest(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100_000, False),
                StreamRequest(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1, False),
                StreamRequest(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, fast, True)]
    return [StreamRequest(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, tick, True),
            StreamRequest(M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, tick, False),
            StreamRequest(M.MAVLINK_MSG_ID_ATTITUDE, imu, False),
            StreamRequest(M.MAVLINK_MSG_ID_ATTITUDE_TARGET, tick, False),
            StreamRequest(M.MAVLINK_MSG_ID_DEBUG_VECT, tick if payload_vector is not None else -1,
                          payload_vector is not None),
            StreamRequest(M.MAVLINK_MSG_ID_HIGHRES_IMU, imu, False),  # the swing estimator's accelerometer
            StreamRequest(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100_000, False),
            StreamRequest(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, -1, False),
            StreamRequest(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, fast if payload_sysid is not None else -1,
                          payload_sysid is not None)]


# ---------------------------------------------------------------------- the session

class Px4Session:
    """The companion's side of one PX4 link. Feed :meth:`on_message`, drain :meth:`poll`.

    Parameters
    ----------
    own : (sysid, compid) the companion speaks as.
    payload_vector : DEBUG_VECT name of the payload angles, or None.
    sample_time_s : Ts (s), the plan's (required: Ts has one default, the plan's); the setpoint keep-alive resends the current setpoint once per Ts of
        vehicle time when no new one was sent.
    watchdog_s : telemetry silence (in the caller's clock) after which the link is lost.
    """

    def __init__(self, own: tuple[int, int] = COMPANION_IDS, payload_vector: str | None = "PAYLOAD", *,
                 sample_time_s: float, watchdog_s: float = 0.5, command_retry_s: float = 0.5,
                 command_attempts: int = 8, heartbeat_period_s: float = 1.0, autopilot: str = "auto",
                 payload_sysid: int | None = None):
        self.own = own
        self.description = "link"  # named in the watchdog's verdict
        self.sample_time_s = sample_time_s
        self.watchdog_s = watchdog_s
        self.heartbeat_period_s = heartbeat_period_s
        self.state = VehicleState(payload_vector=payload_vector)
        self.autopilot = "auto"
        self.incompatible: str | None = None  # the plan's autopilot is not the one that answered
        self.configure(autopilot, payload_sysid)
        self.tracker = CommandTracker(own=own, retry_s=command_retry_s, attempts=command_attempts)
        self.lost: str | None = None
        self.warnings: list[str] = []
        self._ops: list[Operation] = []
        self._out: list = []
        self._next_heartbeat = -math.inf
        self._stream: Setpoint | None = None
        self._stream_times: list[float] = []  # vehicle_now() at each setpoint sent
        self._stream_clocks: list[float] = []  # ... and the session's clock then
        self._last_sent_t = -math.inf
        self._keep_alive_s = 0.0  # vehicle seconds after the last setpoint that the keep-alive resends it
        self.timesync_period_s = 0.2
        self._clock = -math.inf  # the latest ``now`` seen
        self._next_timesync = -math.inf
        self._timesync_sent: dict[int, float] = {}  # ts1 (ns) -> when sent
        self.rtt_samples: collections.deque[float] = collections.deque(maxlen=21)  # session clock, s
        # our own stalls, as the caller's loop monitor reports them (note_stall): a round trip that
        # spans one measures us, not the link, and is dropped; the watchdog counts silence only
        # while we were listening
        self.rtt_dropped = 0
        self._listening_since = -math.inf
        self.control = ControlWatch()  # who is in charge: the takeover, once someone else took the vehicle

    def configure(self, autopilot: str = "auto", payload_sysid: int | None = None,
                  payload_offset_s: float = 0.0) -> None:
        """The plan's autopilot ("auto": PX4's dialect unless the HEARTBEAT says ArduPilot) and
        the payload's own MAVLink system, if the swing comes from its position, with how far (s)
        the vehicle's reported position lags the payload's; before connecting."""
        dialect_for(autopilot)  # a clear error for a bad name
        self.autopilot = autopilot
        if autopilot != "auto" or self.state.autopilot_id is None:
            self.state.dialect = dialect_for(autopilot)
            self.state._mode_name = (None, "")
        self.state.payload_sysid = payload_sysid
        self.state.payload_offset_s = payload_offset_s

    @property
    def dialect(self) -> Dialect:
        return self.state.dialect

    def _heard_autopilot(self, autopilot_id: int) -> None:
        """The first autopilot HEARTBEAT: its dialect, or why the plan's cannot fly it."""
        ardupilot = autopilot_id == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        if self.autopilot == "auto":
            self.state.dialect = dialect_for(autopilot_id if ardupilot else "px4")
            self.state._mode_name = (None, "")
        elif ardupilot != (self.autopilot == "ardupilot"):
            found = "ArduPilot" if ardupilot else f"autopilot type {autopilot_id}"
            self.incompatible = (f"the plan's autopilot is {self.autopilot!r} but the vehicle's HEARTBEAT says "
                                 f"{found}: set autopilot = \"auto\" (or the right one) in the plan's [flight]")

    @property
    def takeover(self) -> Takeover | None:
        return self.control.takeover

    @property
    def rtt_s(self) -> float:
        """Median round trip of our TIMESYNC requests (session clock), NaN before any answer."""
        return float(np.median(self.rtt_samples)) if self.rtt_samples else NAN

    @property
    def rtt_p90_s(self) -> float:
        """The 90th percentile of the recent round trips, in vehicle seconds (jitter included)."""
        if not self.rtt_samples:
            return NAN
        return float(np.percentile(self.rtt_samples, 90)) * self.state.time_rate

    @property
    def one_way_latency_s(self) -> float:
        """Half the median round trip, in vehicle seconds: the link's latency each way."""
        return self.rtt_s * self.state.time_rate / 2.0

    def note_stall(self, now: float) -> None:
        """The caller's loop was not running until ``now`` (its own stall, seen by its monitor):
        round trips in flight across it are dropped, and the watchdog's silence starts here. Call
        it before feeding what arrived during the stall."""
        self._listening_since = max(self._listening_since, now)
        for ts1, sent in self._timesync_sent.items():
            if sent < now:
                self._timesync_sent[ts1] = -math.inf  # answered later: dropped, and counted

    @property
    def target(self) -> tuple[int, int]:
        return (self.state.sysid or 1, M.MAV_COMP_ID_AUTOPILOT1)

    # ------------------------------------------------------------------ input
    def on_message(self, msg, now: float) -> str:
        """Feed one decoded message that arrived at ``now``; returns its type."""
        self._clock = max(self._clock, now)
        first = self.state.autopilot_id is None
        t = self.state.apply(msg, now)
        if first and self.state.autopilot_id is not None:
            self._heard_autopilot(self.state.autopilot_id)
        if (t == "HEARTBEAT" or t == "CURRENT_MODE") and self.lost is None:
            st = self.state
            if self.control.observe(st.mode_name, st.armed, now, st.t_s) is not None:
                self._taken_over()
        if t == "COMMAND_ACK":
            self.tracker.on_ack(msg, now)
        elif t == "TIMESYNC":
            self._on_timesync(msg, now)
        elif t == "LOCAL_POSITION_NED":
            self._keep_alive()
        if t in ("COMMAND_ACK", "HEARTBEAT", "CURRENT_MODE", "PARAM_VALUE", "STATUSTEXT"):
            self._update_ops(now)
        return t

    # ------------------------------------------------------------------ output
    def poll(self, now: float) -> list:
        """Messages to send now: our HEARTBEAT, command and parameter retries, keep-alive, and
        whatever the operations started since the last poll. Also runs the watchdog."""
        self._clock = max(self._clock, now)
        if now >= self._next_heartbeat:
            self._out.append(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                                         0, 0, M.MAV_STATE_ACTIVE, 3))
            self._next_heartbeat = now + self.heartbeat_period_s
        self._out.extend(self.tracker.poll(now))  # nothing pending after a takeover (_taken_over)
        if self.state.sysid is not None and now >= self._next_timesync:
            ts1 = int(round(now * 1e9))
            self._timesync_sent[ts1] = now
            while len(self._timesync_sent) > 20:
                del self._timesync_sent[next(iter(self._timesync_sent))]
            self._out.append(M.MAVLink_timesync_message(0, ts1))
            self._next_timesync = now + self.timesync_period_s
        self._update_ops(now)
        st = self.state
        self._keep_alive()
        silent = now - max(st.position_at, self._listening_since)
        if self.lost is None and st.n_positions and silent > self.watchdog_s:
            self.declare_lost(f"no LOCAL_POSITION_NED for {now - st.position_at:.2f} s on {self.description}")
        out, self._out = self._out, []
        return out

    def _on_timesync(self, msg, now: float) -> None:
        if msg.tc1 == 0:  # the autopilot's own request: answer with our clock
            self._out.append(M.MAVLink_timesync_message(int(round(now * 1e9)), msg.ts1))
            return
        sent = self._timesync_sent.pop(msg.ts1, None)
        if sent == -math.inf:
            self.rtt_dropped += 1
        elif sent is not None:
            self.rtt_samples.append(now - sent)

    def has_output(self) -> bool:
        return bool(self._out)

    def awaiting_reply(self, now: float) -> bool:
        """An answer of the autopilot is awaited: a command's ACK or an operation's (mode,
        parameter, arming). Not our TIMESYNCs: a link that holds its reads gives every message it
        read late its arrival time (the kernel's), and the round trip is taken to that. (They
        blocked the holds of about one tick in five: each such tick read its ten datagrams in as
        many wake-ups.)"""
        return bool(self._ops or self.tracker.pending)

    def output(self, now: float) -> list:
        """What is queued to send, after the setpoint keep-alive's check at ``now``: the cheap
        part of :meth:`poll`, for every received batch (the timers, retries and watchdog run in
        :meth:`poll`, which the caller still calls periodically)."""
        self._clock = max(self._clock, now)
        self._keep_alive()
        out, self._out = self._out, []
        return out

    def _update_ops(self, now: float) -> None:
        for op in self._ops:
            self._out.extend(op.update(self, now))
        self._ops = [op for op in self._ops if not op.done]

    def _taken_over(self) -> None:
        """Someone else has the vehicle: nothing more is sent but our HEARTBEAT and TIMESYNC
        (not commands); what was queued is dropped, retries stop, operations fail."""
        self._stream = None
        self.tracker.pending.clear()
        self._out = [m for m in self._out if m.get_type() in ("HEARTBEAT", "TIMESYNC")]
        error = self.taken_over_error()
        for op in self._ops:
            op._finish(error=error)
        self._ops = []

    def taken_over_error(self) -> TakenOver:
        return TakenOver(self.control.takeover.describe(self.state.statustexts))

    def declare_lost(self, reason: str) -> None:
        """Stop commanding and ask for Hold (best effort: the link may be dead); after a
        takeover nothing is asked."""
        self.lost = reason
        self._stream = None
        if self.control.takeover is not None:
            return
        p1, p2, p3 = self.dialect.set_mode_params(Mode.HOLD)
        self._out.append(M.MAVLink_command_long_message(*self.target, M.MAV_CMD_DO_SET_MODE, 0, p1, p2, p3,
                                                        0, 0, 0, 0))
        for op in self._ops:
            op._finish(error=LinkLost(f"link lost: {reason}"))
        self._ops = []

    def check(self) -> None:
        """Raise TakenOver once someone else took the vehicle, LinkLost once the watchdog fired,
        VehicleError when the plan's autopilot is not the one that answered."""
        if self.incompatible is not None:
            raise VehicleError(self.incompatible)
        if self.control.takeover is not None:
            raise self.taken_over_error()
        if self.lost is not None:
            raise LinkLost(f"link lost: {self.lost}")

    # ------------------------------------------------------------------ operations
    def _start(self, op: Operation) -> Operation:
        self._ops.append(op)
        return op

    def command(self, command: int, *params: float, now: float, what: str | None = None) -> CommandOp:
        """Send COMMAND_LONG ``command``; retried until ACKed or out of attempts."""
        self.check()
        self._asking(command, params)
        self.tracker.target = self.target
        pc, msg = self.tracker.start(command, params, now)
        self._out.append(msg)
        return self._start(CommandOp(what or f"command {command}", pc, now))

    def _asking(self, command: int, params) -> None:
        """Tell the control watch what a command may lead PX4 to (swingdamp.link.takeover)."""
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            armed = bool(params and params[0] == 1)
            self.control.asked(arm=armed, disarm=not armed)
        elif command == M.MAV_CMD_NAV_TAKEOFF:
            self.control.asked(self.dialect.takeoff_modes)
        elif command == M.MAV_CMD_NAV_LAND:
            self.control.asked((Mode.LAND.name, Mode.HOLD.name), disarm=True)
        elif command == M.MAV_CMD_DO_SET_MODE and len(params) >= 3:
            value = custom_mode(int(params[1]), int(params[2])) if self.dialect is PX4 else int(params[1])
            self.control.asked((self.dialect.mode_name(value),))

    def set_mode(self, mode: Mode, now: float) -> ModeOp:
        self.check()
        try:
            params = self.dialect.set_mode_params(mode)
        except DialectError as exc:
            raise VehicleError(str(exc)) from None
        self._asking(M.MAV_CMD_DO_SET_MODE, params)
        self.tracker.target = self.target
        pc, msg = self.tracker.start(M.MAV_CMD_DO_SET_MODE, params, now)
        self._out.append(msg)
        return self._start(ModeOp(mode, pc, now))

    @property
    def param_retry_s(self) -> float:
        """How long a parameter request waits for its PARAM_VALUE before it is resent (session
        clock): 1 s, or four times the link's 90th-percentile round trip on a slow link (a 57600
        baud radio, a loaded PX4 answering late)."""
        if not self.rtt_samples:
            return 1.0
        return max(1.0, 4.0 * float(np.percentile(self.rtt_samples, 90)))

    def get_param(self, name: str, now: float, retry_s: float | None = None, attempts: int = PARAM_ATTEMPTS) -> ParamOp:
        self.check()
        retry_s = self.param_retry_s if retry_s is None else retry_s
        op = ParamOp(name, None, None, now, retry_s, attempts, self.state.param_seen.get(name, 0))
        self._out.append(op.message(self.target))
        return self._start(op)

    def set_param(self, name: str, value: float, now: float, retry_s: float | None = None,
                  attempts: int = PARAM_ATTEMPTS) -> ParamOp:
        """PARAM_SET with the type the autopilot reported (read the parameter first)."""
        self.check()
        retry_s = self.param_retry_s if retry_s is None else retry_s
        if name not in self.state.param_types:
            raise VehicleError(f"parameter {name}: its type is unknown (read it before setting it)")
        raw = self.dialect.param_to_wire(value, self.state.param_types[name])
        op = ParamOp(name, value, raw, now, retry_s, attempts, self.state.param_seen.get(name, 0))
        self._out.append(op.message(self.target))
        return self._start(op)

    def setup_signing(self, key: bytes, timestamp: int) -> None:
        """SETUP_SIGNING: give the autopilot our MAVLink 2 signing key (PX4 takes it when it has
        none; send it over a trusted link only)."""
        self._out.append(M.MAVLink_setup_signing_message(*self.target, list(key), timestamp))

    # ------------------------------------------------------------------ setpoints
    def _keep_alive(self) -> None:
        """Resend the current setpoint once per Ts of vehicle time between the stage's ticks;
        run on each position and on each poll (our own clock), so a lossy link's gaps do not
        stop the stream. After a setpoint of the stage it waits 1.5 Ts: the position that
        starts the next tick arrives Ts after the last one and the stage answers it with its
        own, so a resend at Ts would go out just before it, every tick, for nothing."""
        if self._stream is not None and self.lost is None and self.state.n_positions \
                and self.vehicle_now() - self._last_sent_t >= self._keep_alive_s - 1e-6:
            self._send_stream()
            self._keep_alive_s = self.sample_time_s

    def vehicle_now(self) -> float:
        """The vehicle time now, from the latest position and the time since it arrived."""
        st = self.state
        return st.t_s + max(0.0, self._clock - st.position_at) * st.time_rate

    def _send_stream(self) -> None:
        t = self.vehicle_now()
        self._out.append(self.dialect.setpoint_message(self._stream, self.target, int(t * 1000), self.state))
        self._last_sent_t = t
        self._stream_times.append(t)
        self._stream_clocks.append(self._clock)
        del self._stream_times[:-200], self._stream_clocks[:-200]

    def send_setpoint(self, sp: Setpoint) -> None:
        """Send ``sp`` now and keep it alive (once per Ts) until replaced or stopped."""
        self.check()
        if not all(math.isfinite(v) for v in sp.controlled()):
            raise VehicleError(f"refusing to send a non-finite setpoint {sp}")
        self._stream = sp
        try:
            self._send_stream()
        except DialectError as exc:
            self._stream = None
            raise VehicleError(str(exc)) from None
        self._keep_alive_s = 1.5 * self.sample_time_s

    def start_stream(self, sp: Setpoint) -> None:
        """Begin an offboard stream: forget the previous pre-stream history."""
        self._stream_times, self._stream_clocks = [], []
        self.send_setpoint(sp)

    def stop_stream(self) -> None:
        self._stream = None

    def prestream_ok(self) -> bool:
        """PX4's pre-stream rule is met (always, for a dialect without one: ArduPilot's GUIDED).
        A gap between two sends is also timed on the session's clock (at the clock rate):
        :meth:`vehicle_now` snaps to each position as it arrives, and over a 57600-baud link's
        queue the snaps put 57-59 ms gaps into a steady 32 Hz stream (the rule failed for 10 s)."""
        return not self.dialect.prestream or prestream_ok(self._stream_times, self.vehicle_now(),
                                                          self._stream_clocks, self.state.time_rate)


__all__ = ["COMPANION_IDS", "CommandOp", "CommandRefused", "CommandTracker", "LinkLost", "ModeOp", "NoHeartbeat",
           "Operation", "ParamOp", "PendingCommand", "Px4Session", "Sample", "StreamRequest", "VehicleError",
           "VehicleState", "custom_mode", "prestream_ok", "stream_requests"]
