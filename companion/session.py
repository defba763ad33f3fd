"""The companion's side of a PX4 MAVLink session as plain code (no sockets, no asyncio).

* :class:`VehicleState` mirrors what the autopilot reports; :meth:`VehicleState.apply` is fed
  each decoded message with the wall time it arrived.
* :class:`CommandTracker` matches COMMAND_ACKs to COMMAND_LONGs and schedules retries (the
  ``confirmation`` field counts them, as MAVLink asks).
* PX4 knowledge: custom-mode encoding, the INT32 bytewise parameter encoding, setpoint type
  masks, and the offboard pre-stream rule.

Times: ``now`` arguments are wall-clock seconds (``time.monotonic``); vehicle time comes from
the telemetry (``time_boot_ms`` / ``time_usec``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import development as mavlink

M = mavlink
NAN = float("nan")

# PX4 custom modes: name -> (main mode, sub mode), DESIGN.md section 4.
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "TAKEOFF": (4, 2), "HOLD": (4, 3),
    "MISSION": (4, 4), "RTL": (4, 5), "LAND": (4, 6), "OFFBOARD": (6, 0), "STABILIZED": (7, 0),
}
_MODE_NAMES = {v: k for k, v in PX4_MODES.items()}

# SET_POSITION_TARGET_LOCAL_NED type masks (bits set = ignored)
MASK_VEL_NE_POS_D = 1 + 2 + 32 + 64 + 128 + 256 + 2048  # 2531: identification flight
MASK_ACC_NE_POS_D = 1 + 2 + 8 + 16 + 32 + 256 + 2048  # 2363: damping flight

PRESTREAM_S = 1.0  # PX4 needs a live stream before it accepts OFFBOARD
PRESTREAM_MIN_HZ = 20.0


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def decode_custom_mode(value: int) -> tuple[int, int]:
    return (value >> 16) & 0xFF, (value >> 24) & 0xFF


def mode_name(main: int, sub: int) -> str:
    if main == 4 and (main, sub) not in _MODE_NAMES:
        return f"AUTO.{sub}"
    return _MODE_NAMES.get((main, sub), _MODE_NAMES.get((main, 0), f"{main}/{sub}"))


def param_to_wire(value: float, is_int: bool) -> tuple[float, int]:
    """(param_value, param_type) as PX4 expects them: INT32 travels bytewise in the float.

    Integers whose bytes form a signalling NaN (-8388607..-4194305 and 2139095041..2143289343)
    cannot pass through a float without changing, so they are refused; PX4 has no such values."""
    if is_int:
        v = int(value)
        if -8388607 <= v <= -4194305 or 2139095041 <= v <= 2143289343:
            raise ValueError(f"integer parameter value {v} cannot be sent bytewise in a MAVLink float")
        return struct.unpack("<f", struct.pack("<i", v))[0], M.MAV_PARAM_TYPE_INT32
    return float(value), M.MAV_PARAM_TYPE_REAL32


def param_from_wire(value: float, param_type: int) -> float:
    if param_type in (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT32, M.MAV_PARAM_TYPE_INT16,
                      M.MAV_PARAM_TYPE_UINT16, M.MAV_PARAM_TYPE_INT8, M.MAV_PARAM_TYPE_UINT8):
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


def prestream_ok(times_s: list[float], now_s: float) -> bool:
    """True when the setpoints sent at ``times_s`` (vehicle time) cover the last PRESTREAM_S
    seconds at >= PRESTREAM_MIN_HZ (no gap longer than 1/PRESTREAM_MIN_HZ)."""
    recent = [t for t in times_s if t >= now_s - PRESTREAM_S - 1e-9]
    if not recent or recent[0] > now_s - PRESTREAM_S + 1.0 / PRESTREAM_MIN_HZ:
        return False
    gaps = [b - a for a, b in zip(recent, recent[1:])] + [now_s - recent[-1]]
    return max(gaps) <= 1.0 / PRESTREAM_MIN_HZ + 1e-9


@dataclass
class VehicleState:
    """The autopilot as the companion sees it. SI units, NED, radians.

    ``payload_vector`` is the DEBUG_VECT name carrying (theta_N, theta_E, tension), or None.
    """

    payload_vector: str | None = "PAYLOAD"
    sysid: int | None = None
    heartbeat_wall: float = -math.inf
    custom_mode: int = 0
    armed: bool = False
    system_status: int = 0
    landed_state: int = M.MAV_LANDED_STATE_UNDEFINED
    t_s: float = NAN  # vehicle time of the latest LOCAL_POSITION_NED
    position_wall: float = -math.inf  # wall time it arrived
    position_ned: tuple = (NAN, NAN, NAN)
    velocity_ned: tuple = (NAN, NAN, NAN)
    attitude_rpy: tuple = (NAN, NAN, NAN)
    thrust: float = NAN
    acc_sp_ned: tuple = (NAN, NAN, NAN)  # the position controller's output (POSITION_TARGET afx..)
    vel_sp_ned: tuple = (NAN, NAN, NAN)
    payload_angles: tuple = (NAN, NAN)  # theta_N, theta_E
    cable_tension: float = NAN
    payload_t_s: float = NAN
    statustexts: list = field(default_factory=list)  # (wall, severity, text)
    params: dict = field(default_factory=dict)
    param_types: dict = field(default_factory=dict)
    home_alt_m: float = NAN  # AMSL, from HOME_POSITION
    prearm_ok: bool | None = None  # SYS_STATUS health bit; None until a SYS_STATUS arrived
    n_positions: int = 0

    @property
    def mode(self) -> tuple[int, int]:
        return decode_custom_mode(self.custom_mode)

    @property
    def mode_name(self) -> str:
        return mode_name(*self.mode)

    @property
    def in_air(self) -> bool:
        return self.landed_state in (M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_TAKEOFF,
                                     M.MAV_LANDED_STATE_LANDING)

    def apply(self, msg, now: float) -> str:
        """Update from one message; returns its type."""
        t = msg.get_type()
        src_comp = msg.get_srcComponent()
        if t == "HEARTBEAT":
            if msg.autopilot == M.MAV_AUTOPILOT_INVALID or src_comp != M.MAV_COMP_ID_AUTOPILOT1:
                return "HEARTBEAT_OTHER"
            if self.sysid is None:
                self.sysid = msg.get_srcSystem()
            self.heartbeat_wall = now
            self.custom_mode = msg.custom_mode
            self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.system_status = msg.system_status
        elif self.sysid is not None and msg.get_srcSystem() != self.sysid:
            return "OTHER_SYSTEM"
        elif t == "LOCAL_POSITION_NED":
            self.t_s = msg.time_boot_ms / 1000.0
            self.position_wall = now
            self.position_ned = (msg.x, msg.y, msg.z)
            self.velocity_ned = (msg.vx, msg.vy, msg.vz)
            self.n_positions += 1
        elif t == "CURRENT_MODE":
            self.custom_mode = msg.custom_mode
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif t == "ATTITUDE":
            self.attitude_rpy = (msg.roll, msg.pitch, msg.yaw)
        elif t == "ATTITUDE_TARGET":
            self.thrust = msg.thrust
        elif t == "POSITION_TARGET_LOCAL_NED":
            self.acc_sp_ned = (msg.afx, msg.afy, msg.afz)
            self.vel_sp_ned = (msg.vx, msg.vy, msg.vz)
        elif t == "DEBUG_VECT":
            if self.payload_vector is not None and msg.name == self.payload_vector:
                self.payload_angles = (msg.x, msg.y)
                self.cable_tension = msg.z
                self.payload_t_s = msg.time_usec * 1e-6
        elif t == "STATUSTEXT":
            self.statustexts.append((now, msg.severity, msg.text))
            del self.statustexts[:-200]
        elif t == "PARAM_VALUE":
            self.params[msg.param_id] = param_from_wire(msg.param_value, msg.param_type)
            self.param_types[msg.param_id] = msg.param_type
        elif t == "SYS_STATUS":
            self.prearm_ok = bool(msg.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
        elif t == "HOME_POSITION":
            self.home_alt_m = msg.altitude / 1000.0
        return t


@dataclass(frozen=True)
class Setpoint:
    """One SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED: NaN = not controlled (SI, NED, rad)."""

    type_mask: int
    pos: tuple = (NAN, NAN, NAN)
    vel: tuple = (NAN, NAN, NAN)
    acc: tuple = (NAN, NAN, NAN)
    yaw: float = 0.0

    @classmethod
    def velocity_ne(cls, v_n: float, v_e: float, p_d: float, yaw: float) -> "Setpoint":
        """N/E velocity (m/s) with altitude held by a D position (m): the identification flight."""
        return cls(MASK_VEL_NE_POS_D, pos=(NAN, NAN, p_d), vel=(v_n, v_e, NAN), yaw=yaw)

    @classmethod
    def acceleration_ne(cls, a_n: float, a_e: float, p_d: float, yaw: float) -> "Setpoint":
        """N/E acceleration (m/s^2) with a D position (m): the damping flight."""
        return cls(MASK_ACC_NE_POS_D, pos=(NAN, NAN, p_d), acc=(a_n, a_e, NAN), yaw=yaw)

    def message(self, target: tuple[int, int], time_boot_ms: int):
        def wire(v):  # ignored fields travel as 0 (PX4 reads the mask)
            return 0.0 if v != v else float(v)
        return M.MAVLink_set_position_target_local_ned_message(
            int(time_boot_ms) & 0xFFFFFFFF, target[0], target[1], M.MAV_FRAME_LOCAL_NED, self.type_mask,
            *map(wire, self.pos), *map(wire, self.vel), *map(wire, self.acc), float(self.yaw), 0.0)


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

    def __init__(self, target: tuple[int, int] = (1, 1), own: tuple[int, int] = (245, 191),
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
