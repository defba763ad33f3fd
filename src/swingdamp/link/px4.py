"""PX4's numbers as the companion needs them (DESIGN.md section 4): custom-mode encoding, the
offboard setpoint type masks, the INT32 bytewise parameter encoding, and the setpoint message.

The plant keeps its own copy of these facts (``src/swingdamp/sim/``): behaviour is never shared between the
two sides, so each keeps checking the other.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

M = mavlink
NAN = float("nan")


class Mode(enum.Enum):
    """PX4 flight modes by (main mode, sub mode) of custom_mode = main << 16 | sub << 24."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def custom_mode(self) -> int:
        return custom_mode(*self.value)


_MODE_BY_PAIR = {m.value: m for m in Mode}


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def decode_custom_mode(value: int) -> tuple[int, int]:
    return (value >> 16) & 0xFF, (value >> 24) & 0xFF


def mode_name(main: int, sub: int) -> str:
    """A readable name of a (main, sub) pair; unknown AUTO sub modes read ``AUTO.<sub>``."""
    m = _MODE_BY_PAIR.get((main, sub))
    if m is not None:
        return m.name
    if main == 4:
        return f"AUTO.{sub}"
    m = _MODE_BY_PAIR.get((main, 0))
    return m.name if m is not None else f"{main}/{sub}"


# SET_POSITION_TARGET_LOCAL_NED type masks (bits set = ignored)
MASK_VEL_NE_POS_D = 1 + 2 + 32 + 64 + 128 + 256 + 2048  # 2531: identification flight
MASK_ACC_NE_POS_D = 1 + 2 + 8 + 16 + 32 + 256 + 2048  # 2363: damping flight

PRESTREAM_S = 1.0  # PX4 needs a live stream before it accepts OFFBOARD
PRESTREAM_MIN_HZ = 20.0

FORCE_DISARM_MAGIC = 21196.0

_INT_TYPES = (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT32, M.MAV_PARAM_TYPE_INT16,
              M.MAV_PARAM_TYPE_UINT16, M.MAV_PARAM_TYPE_INT8, M.MAV_PARAM_TYPE_UINT8)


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
    if param_type in _INT_TYPES:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


def result_name(result: int | None) -> str:
    """MAV_RESULT_... name of a COMMAND_ACK result, or "no answer"."""
    if result is None:
        return "no answer"
    entry = M.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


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

    def controlled(self) -> tuple[float, ...]:
        """The values PX4 flies: the fields the type mask does not ignore (pos, vel, acc order)."""
        fields = (*self.pos, *self.vel, *self.acc)
        return tuple(v for i, v in enumerate(fields) if not self.type_mask & (1 << i))

    def message(self, target: tuple[int, int], time_boot_ms: int):
        def wire(v):  # ignored fields travel as 0 (PX4 reads the mask)
            return 0.0 if v != v else float(v)
        return M.MAVLink_set_position_target_local_ned_message(
            int(time_boot_ms) & 0xFFFFFFFF, target[0], target[1], M.MAV_FRAME_LOCAL_NED, self.type_mask,
            *map(wire, self.pos), *map(wire, self.vel), *map(wire, self.acc), float(self.yaw), 0.0)
