"""PX4's MAVLink behaviour for the plant, without sockets (h11-style).

:class:`Px4Protocol` is fed datagrams (:meth:`receive_datagram`) and the passage of vehicle time
(:meth:`poll`), and hands back encoded MAVLink 2 frames to send. It reproduces what a PX4
autopilot does on its onboard (offboard-API) link, as DESIGN.md section 4 lists: heartbeat with
PX4's custom_mode encoding, the default onboard stream rates and SET_MESSAGE_INTERVAL,
COMMAND_LONG with COMMAND_ACK, SET_MODE, the parameter protocol (INT32 encoded bytewise as PX4
does), SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET with PX4's acceptance rules,
TIMESYNC, STATUSTEXT for refusals and events, and DEBUG_VECT "PAYLOAD" with the swing angles.

Bad input never raises: malformed frames are dropped, and refused messages are counted in
:attr:`Px4Protocol.stats` and logged (rate-limited).

A spy for takeover tests: once a scenario event has taken the vehicle
(:attr:`swingdamp.sim.autopilot.Autopilot.takeover`), :attr:`Px4Protocol.after_takeover` counts every
message the companion sends on this link by type name (``COMMAND_LONG``,
``SET_POSITION_TARGET_LOCAL_NED``, ``PARAM_SET``, ...), but HEARTBEAT and TIMESYNC, which it keeps
sending and which command nothing; :attr:`Px4Protocol.after_takeover_notice` counts the same from
the first HEARTBEAT or CURRENT_MODE this link sent after the takeover (when the companion could
first know).
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import Counter
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

from swingdamp import _mavsign as mavsign
from swingdamp._mavsign.wire import JUNK, FramePacker, decode_frame, split, verify_skipped
from swingdamp.sim import px4_params
from swingdamp.sim.autopilot import AttitudeTarget, NavState, PositionTarget, Result
from swingdamp.sim.cascade import quat_to_euler
from swingdamp.sim.params import HomeParams
from swingdamp.sim.plant import Plant, Telemetry

log = logging.getLogger("sim.mavlink")

SYSID, COMPID = 1, 1
NAN = float("nan")
EARTH_RADIUS_M = 6_371_000.0
FORCE_DISARM_MAGIC = 21196.0

M = mavlink

UNSIGNED_ACCEPTED = {M.MAVLINK_MSG_ID_RADIO_STATUS}  # taken without a signature when signing is on

# What the companion may keep sending after a takeover: not commands (Px4Protocol.after_takeover)
NOT_COMMANDS = frozenset({"HEARTBEAT", "TIMESYNC"})
# Battery voltage model for SYS_STATUS: 4S, PX4's BAT1_V_EMPTY / BAT1_V_CHARGED per cell (V)
_CELLS, _V_EMPTY, _V_CHARGED = 4, 3.6, 4.05

# What Px4Protocol._handle reads (or ignores knowingly): frames of other ids are skipped from
# their header, unread (stats["skipped"]; before, they were decoded and counted "unhandled").
HANDLED_MSG_IDS = frozenset(c.id for c in (
    M.MAVLink_command_long_message, M.MAVLink_set_position_target_local_ned_message,
    M.MAVLink_set_attitude_target_message, M.MAVLink_set_mode_message, M.MAVLink_param_request_list_message,
    M.MAVLink_param_request_read_message, M.MAVLink_param_set_message, M.MAVLink_timesync_message,
    M.MAVLink_setup_signing_message, M.MAVLink_heartbeat_message, M.MAVLink_system_time_message,
    M.MAVLink_ping_message, M.MAVLink_radio_status_message))

# PX4's default rates on an onboard link (Hz), DESIGN.md section 4.
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    M.MAVLINK_MSG_ID_TIMESYNC: 10.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    M.MAVLINK_MSG_ID_DEBUG_VECT: 10.0,
}

SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
           | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS)

# SET_POSITION_TARGET_LOCAL_NED type_mask bits
_IGN_POS = (1, 2, 4)
_IGN_VEL = (8, 16, 32)
_IGN_ACC = (64, 128, 256)
_FORCE, _IGN_YAW, _IGN_YAW_RATE = 512, 1024, 2048

# The standard modes PX4 reports in CURRENT_MODE.
_STANDARD_MODE = {NavState.POSCTL: M.MAV_STANDARD_MODE_POSITION_HOLD, NavState.AUTO_LOITER:
                  M.MAV_STANDARD_MODE_POSITION_HOLD, NavState.AUTO_TAKEOFF: M.MAV_STANDARD_MODE_TAKEOFF,
                  NavState.AUTO_LAND: M.MAV_STANDARD_MODE_LAND, NavState.AUTO_RTL: M.MAV_STANDARD_MODE_SAFE_RECOVERY,
                  NavState.OFFBOARD: M.MAV_STANDARD_MODE_NON_STANDARD}


def _finite(v: float) -> bool:
    return v == v and abs(v) != math.inf


def _int32_as_float(v: int) -> float:
    """PX4 sends INT32 parameters bytewise: the float field holds the integer's bytes."""
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def _float_as_int32(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


@dataclass
class _Stream:
    interval_us: int  # 0: disabled
    next_us: int


class Px4Protocol:
    """PX4's side of one MAVLink link to the plant.

    Parameters
    ----------
    plant : the plant whose autopilot answers.
    home : geodetic home for GLOBAL_POSITION_INT and HOME_POSITION.
    payload_vector_name : DEBUG_VECT name carrying (theta_N, theta_E, tension).
    """

    def __init__(self, plant: Plant, home: HomeParams | None = None, payload_vector_name: str = "PAYLOAD",
                 signing_key: bytes | None = None):
        self.plant = plant
        self.home = home or plant.scenario.home
        self.payload_name = payload_vector_name.encode()[:10]
        self._mav = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)
        self._mav.robust_parsing = True
        self._packer = FramePacker(self._mav)  # frames byte-identical to msg.pack(self._mav)
        self.stats: Counter[str] = Counter()
        # the takeover spy (module docstring): messages received after the takeover, by type
        self.after_takeover: Counter[str] = Counter()
        self.after_takeover_notice: Counter[str] = Counter()
        self.takeover_notified_us: int | None = None  # vehicle time the takeover was first shown
        # how long after it was shown the latest message counted in after_takeover_notice came (vehicle s):
        # over a real link the companion's messages already in flight when it learnt of it arrive this late
        self.after_notice_latest_s: float | None = None
        now = plant.time_us
        self._streams = {mid: _Stream(int(round(1e6 / hz)), now) for mid, hz in DEFAULT_RATES_HZ.items()}
        self._next_due_us = now  # earliest next_us of the enabled streams, kept up to date
        self._events_seen = plant.autopilot.events_total
        self._mode_seen = plant.autopilot.nav_state
        self._param_names = list(px4_params.PARAMS)
        self._log_budget: Counter[str] = Counter()
        # MAVLink 2 signing as PX4 (main of 2026) does it: with a key (PX4 keeps it on the SD card)
        # every frame sent is signed and every frame received must carry a valid signature, but
        # for RADIO_STATUS; without one, a SETUP_SIGNING on the link provisions it.
        self._signing_in = mavlink.MAVLinkSigning()  # replay protection persists across datagrams
        self._parser = mavlink.MAVLink(None, srcSystem=SYSID, srcComponent=COMPID)  # decodes whole frames only
        self._parser.robust_parsing = True
        self._parser.signing = self._signing_in
        mavsign.harden(self._parser)
        self.wanted: frozenset | None = HANDLED_MSG_IDS  # None: decode every frame
        self.signing_key: bytes | None = None
        if signing_key is not None:
            self._set_signing_key(signing_key)

    def _set_signing_key(self, key: bytes | None) -> None:
        self.signing_key = key
        for sig in (self._mav.signing, self._signing_in):
            sig.secret_key = key
            sig.link_id = 0
            sig.timestamp = max(sig.timestamp, mavsign.timestamp_now())
        self._mav.signing.sign_outgoing = key is not None
        self._signing_in.allow_unsigned_callback = (lambda mav, msg_id: msg_id in UNSIGNED_ACCEPTED) \
            if key is not None else None

    # ------------------------------------------------------------------ input
    def receive_datagram(self, data: bytes) -> list[bytes]:
        """Handle one datagram from the companion; returns frames to send back. Each datagram
        is parsed on its own (an incomplete frame at its end is dropped); frames of ids not in
        ``self.wanted`` are skipped from their header, unread (a signed one only has its signature
        checked, for replay protection)."""
        parser, wanted, stats = self._parser, self.wanted, self.stats
        ap = self.plant.autopilot
        out: list[bytes] = []
        frames, end = split(data)
        if not frames:
            stats["incomplete"] += 1
        for mid, i, j in frames:
            if mid == JUNK:
                stats["bad_data"] += 1
                continue
            if wanted is not None and mid not in wanted:
                stats["skipped"] += 1
                if data[i + 2] & 1:  # keeps replay protection as if decoded
                    verify_skipped(parser, mid, data[i:j])
                if ap.takeover is not None:
                    cls = mavlink.mavlink_map.get(mid)
                    self._spy(cls.msgname if cls is not None else f"MSG_{mid}")
                continue
            try:
                msg = decode_frame(parser, bytearray(data[i:j]))
            except Exception as exc:  # pymavlink raises on some malformed frames even when robust
                self._refuse("undecodable", f"dropped an undecodable frame: {exc}")
                continue
            if msg._type == "BAD_DATA":
                stats["bad_signature" if "signature" in str(getattr(msg, "reason", "")) else "bad_data"] += 1
                continue
            stats["received"] += 1
            if ap.takeover is not None:
                self._spy(msg.get_type())
            try:
                out.extend(self._handle(msg))
            except (ValueError, TypeError, OverflowError, struct.error) as exc:
                self._refuse("bad_message", f"refused {msg.get_type()}: {exc}")
        return out

    def _spy(self, name: str) -> None:
        """Count a message received after the takeover (HEARTBEAT and TIMESYNC excepted)."""
        if name in NOT_COMMANDS:
            return
        self.after_takeover[name] += 1
        if self.takeover_notified_us is not None:
            self.after_takeover_notice[name] += 1
            self.after_notice_latest_s = (self.plant.time_us - self.takeover_notified_us) / 1e6

    def _refuse(self, kind: str, text: str) -> None:
        self.stats[kind] += 1
        self._log_budget[kind] += 1
        n = self._log_budget[kind]
        if n <= 5 or n % 1000 == 0:
            log.info("%s (%s #%d)", text, kind, n)

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, SYSID):
            self._refuse("other_system", f"ignored a message for system {target_system}")
            return False
        if target_component is not None and target_component not in (0, COMPID):
            self._refuse("other_component", f"ignored a message for component {target_component}")
            return False
        return True

    def _handle(self, msg) -> list[bytes]:
        t = msg.get_type()
        if t == "COMMAND_LONG":
            if not self._for_us(msg.target_system, msg.target_component):
                return []
            return self._command(msg)
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(msg.target_system, msg.target_component):
                self._position_target(msg)
            return []
        if t == "SET_ATTITUDE_TARGET":
            if self._for_us(msg.target_system, msg.target_component):
                self._attitude_target(msg)
            return []
        if t == "SET_MODE":
            if not self._for_us(msg.target_system):
                return []
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            res = self.plant.autopilot.set_mode(main, sub)
            return [self._ack(M.MAV_CMD_DO_SET_MODE, res.result, msg)]
        if t == "PARAM_REQUEST_LIST":
            if not self._for_us(msg.target_system, msg.target_component):
                return []
            return [self._param_value(i) for i in range(len(self._param_names))]
        if t == "PARAM_REQUEST_READ":
            if not self._for_us(msg.target_system, msg.target_component):
                return []
            return self._param_read(msg)
        if t == "PARAM_SET":
            if not self._for_us(msg.target_system, msg.target_component):
                return []
            return self._param_set(msg)
        if t == "TIMESYNC":
            if msg.tc1 == 0:
                return [self._pack(M.MAVLink_timesync_message(self.plant.time_us * 1000, msg.ts1))]
            return []
        if t == "SETUP_SIGNING":
            if self._for_us(msg.target_system, msg.target_component):
                self._setup_signing(msg)
            return []
        if t in ("HEARTBEAT", "SYSTEM_TIME", "PING", "RADIO_STATUS"):
            return []
        self._refuse("unhandled", f"ignored {t}")
        return []

    def _setup_signing(self, msg) -> None:
        """PX4's rules: without a key any SETUP_SIGNING provisions one; with a key only a signed
        one (it could not be parsed otherwise) changes it, and an all-zero key with timestamp 0
        turns signing off."""
        key = bytes(msg.secret_key)
        blank = not any(key) and msg.initial_timestamp == 0
        if self.signing_key is None and blank:
            self._refuse("signing", "SETUP_SIGNING with a blank key while signing is off: ignored")
            return
        self._set_signing_key(None if blank else key)
        if not blank:
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, msg.initial_timestamp)
        log.info("signing %s", "disabled" if blank else "key set")

    # ------------------------------------------------------------------ commands
    def _ack(self, command: int, result: int, msg) -> bytes:
        return self._pack(M.MAVLink_command_ack_message(
            command, int(result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _command(self, msg) -> list[bytes]:
        ap = self.plant.autopilot
        cmd = msg.command
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        extra: list[bytes] = []
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == FORCE_DISARM_MAGIC
            if p[0] == 1.0:
                res = ap.arm(force=force).result
            elif p[0] == 0.0:
                res = ap.disarm(force=force).result
            else:
                res = Result.DENIED
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if not _finite(p[0]) or not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                res = Result.DENIED
            elif not (_finite(p[1]) and _finite(p[2])):
                res = Result.DENIED
            else:
                res = ap.set_mode(int(p[1]), int(p[2])).result
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = p[6] - self.home.alt_m if _finite(p[6]) else NAN
            res = ap.takeoff(alt).result
        elif cmd == M.MAV_CMD_NAV_LAND:
            res = ap.land().result
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            res = ap.request_nav(NavState.AUTO_RTL).result
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            res = self._set_interval(p[0], p[1], p[2], p[3], p[6])
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            frame = self._build(int(p[0])) if _finite(p[0]) and 0 <= p[0] < 1 << 24 else None
            if frame is None:
                res = Result.DENIED
            else:
                res = Result.ACCEPTED
                extra.append(frame)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            res = Result.ACCEPTED
            extra.append(self._build(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        else:
            self._refuse("unsupported_command", f"unsupported command {cmd}")
            res = Result.UNSUPPORTED
        return [self._ack(cmd, res, msg)] + extra

    def _set_interval(self, msg_id: float, interval_us: float, p3: float = 0.0, p4: float = 0.0,
                      p7: float = 0.0) -> Result:
        """PX4's ``MavlinkReceiver::set_message_interval``: FAILED for HEARTBEAT, for an id no
        stream has and for a param3, param4 or response target (param7) other than 0; an interval that is neither < 0 (off)
        nor > 0 (NaN too) restores the default rate."""
        if not _finite(msg_id):
            return Result.DENIED
        mid = int(msg_id)
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:  # seen on PX4 SITL (main of 2026), DESIGN.md section 4
            return Result.FAILED
        if any(_finite(q) and int(q + 0.5) != 0 for q in (p3, p4, p7)):
            return Result.FAILED
        if mid not in DEFAULT_RATES_HZ:  # no stream of that id: PX4_ERROR, acked FAILED as the others
            return Result.FAILED
        s = self._streams[mid]
        if not (interval_us < 0 or interval_us > 0):
            s.interval_us = int(round(1e6 / DEFAULT_RATES_HZ[mid]))
        elif interval_us < 0:
            s.interval_us = 0
        else:
            s.interval_us = max(int(interval_us), 1000)  # PX4 caps streams at the loop rate
        s.next_us = self.plant.time_us
        self._next_due_us = self._earliest_due()
        return Result.ACCEPTED

    # ------------------------------------------------------------------ setpoints
    def _position_target(self, msg) -> None:
        mask = msg.type_mask
        frame = msg.coordinate_frame
        if mask & _FORCE:
            self._refuse("setpoint", "SET_POSITION_TARGET_LOCAL_NED: force setpoints not supported")
            return
        pos = tuple(NAN if mask & b else v for b, v in zip(_IGN_POS, (msg.x, msg.y, msg.z)))
        vel = tuple(NAN if mask & b else v for b, v in zip(_IGN_VEL, (msg.vx, msg.vy, msg.vz)))
        acc = tuple(NAN if mask & b else v for b, v in zip(_IGN_ACC, (msg.afx, msg.afy, msg.afz)))
        if frame == M.MAV_FRAME_BODY_NED:
            if any(_finite(v) for v in pos):
                self._refuse("setpoint", "SET_POSITION_TARGET_LOCAL_NED: BODY_NED position not supported")
                return
            yaw = quat_to_euler(self.plant.estimate.q)[2]
            c, s = math.cos(yaw), math.sin(yaw)
            vel = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2])
            acc = (c * acc[0] - s * acc[1], s * acc[0] + c * acc[1], acc[2])
        elif frame != M.MAV_FRAME_LOCAL_NED:
            self._refuse("setpoint", f"SET_POSITION_TARGET_LOCAL_NED: frame {frame} not supported")
            return
        target = PositionTarget(pos=pos, vel=vel, acc=acc,
                                yaw=NAN if mask & _IGN_YAW else msg.yaw,
                                yaw_rate=NAN if mask & _IGN_YAW_RATE else msg.yaw_rate)
        if not self.plant.autopilot.set_position_target(target):
            self._refuse("setpoint", f"refused setpoint (type_mask {mask}): invalid or out of range")

    def _attitude_target(self, msg) -> None:
        mask = msg.type_mask
        ignore_att = bool(mask & 128)
        rates = tuple(0.0 if mask & b else v for b, v in zip((1, 2, 4), (msg.body_roll_rate, msg.body_pitch_rate,
                                                                         msg.body_yaw_rate)))
        q = None if ignore_att else tuple(msg.q)
        ok = all(_finite(v) for v in rates) and _finite(msg.thrust) and (
            q is None or (all(_finite(v) for v in q) and abs(sum(v * v for v in q) - 1.0) < 1e-2))
        if not ok or not self.plant.autopilot.set_attitude_target(AttitudeTarget(q=q, rates=rates, thrust=msg.thrust)):
            self._refuse("setpoint", "refused SET_ATTITUDE_TARGET: invalid values")

    # ------------------------------------------------------------------ parameters
    def _param_value(self, index: int) -> bytes:
        name = self._param_names[index]
        spec = px4_params.PARAMS[name]
        value = self.plant.autopilot.params[name]
        if spec.is_int:
            f, ptype = _int32_as_float(int(value)), M.MAV_PARAM_TYPE_INT32
        else:
            f, ptype = float(value), M.MAV_PARAM_TYPE_REAL32
        return self._pack(M.MAVLink_param_value_message(name.encode(), f, ptype, len(self._param_names), index))

    def _param_index(self, raw_id) -> int | None:
        name = raw_id.decode(errors="replace") if isinstance(raw_id, bytes) else str(raw_id)
        name = name.split("\x00")[0]
        return self._param_names.index(name) if name in px4_params.PARAMS else None

    def _param_read(self, msg) -> list[bytes]:
        idx = msg.param_index if msg.param_index >= 0 else self._param_index(msg.param_id)
        if idx is None or not 0 <= idx < len(self._param_names):
            self._refuse("param", f"PARAM_REQUEST_READ for unknown parameter {msg.param_id!r}")
            return []
        return [self._param_value(idx)]

    def _param_set(self, msg) -> list[bytes]:
        idx = self._param_index(msg.param_id)
        if idx is None:
            self._refuse("param", f"PARAM_SET of unknown parameter {msg.param_id!r}")
            return []
        name = self._param_names[idx]
        value = _float_as_int32(msg.param_value) if msg.param_type == M.MAV_PARAM_TYPE_INT32 else msg.param_value
        try:
            self.plant.autopilot.set_param(name, value)
        except ValueError as exc:
            self._refuse("param", f"PARAM_SET {name} refused: {exc}")
        return [self._param_value(idx)]  # the value now in force, changed or not

    # ------------------------------------------------------------------ output
    def _pack(self, msg) -> bytes:
        return self._packer.pack_message(msg)

    def poll(self) -> list[bytes]:
        """Frames due at the plant's current vehicle time: streams, mode changes, events."""
        now = self.plant.time_us
        out: list[bytes] = []
        ap = self.plant.autopilot
        tm = self.plant.telemetry()  # one sample for every message of this instant
        shown = False  # a HEARTBEAT or CURRENT_MODE goes out: the vehicle's state is visible
        if ap.nav_state != self._mode_seen:
            self._mode_seen = ap.nav_state
            out.append(self._build(M.MAVLINK_MSG_ID_CURRENT_MODE, tm))
            out.append(self._build(M.MAVLINK_MSG_ID_HEARTBEAT, tm))
            shown = True
        events = ap.events
        n_new = ap.events_total - self._events_seen
        if n_new > 0:
            for _, severity, text in list(events)[-min(n_new, len(events)):]:
                out.append(self._pack(M.MAVLink_statustext_message(severity, text.encode()[:50])))
            self._events_seen += n_new
        build, due = self._build, None
        for mid, s in self._streams.items():
            iv = s.interval_us
            if not iv:
                continue
            if now >= s.next_us:
                frame = build(mid, tm)
                if frame is not None:
                    out.append(frame)
                    shown = shown or mid == M.MAVLINK_MSG_ID_HEARTBEAT
                s.next_us += iv
                if s.next_us <= now:  # fell behind (e.g. rate raised): don't burst
                    s.next_us = now + iv
            if due is None or s.next_us < due:
                due = s.next_us
        self._next_due_us = now + 1_000_000 if due is None else due  # as _earliest_due()
        if shown and self.takeover_notified_us is None and ap.takeover is not None:
            self.takeover_notified_us = now
        return out

    def pending(self) -> bool:
        """True when :meth:`poll` has something to send at the current vehicle time."""
        ap = self.plant.autopilot
        return (self.plant.time_us >= self._next_due_us or ap.events_total != self._events_seen
                or ap.nav_state != self._mode_seen)

    def next_due_us(self) -> int:
        return self._next_due_us

    def _earliest_due(self) -> int:
        return min((s.next_us for s in self._streams.values() if s.interval_us), default=self.plant.time_us + 1_000_000)

    def stream_interval_us(self, msg_id: int) -> int:
        return self._streams[msg_id].interval_us

    def _build(self, mid: int, tm: Telemetry | None = None) -> bytes | None:
        """Encode message ``mid`` from telemetry ``tm`` (the current one if None), or None if
        not producible."""
        p, pk = self.plant, self._packer.pack
        tm = tm or p.telemetry()
        ap = p.autopilot
        ms = tm.time_us // 1000
        # the fast streams first
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return pk(M.MAVLink_local_position_ned_message, ms, *tm.position_m, *tm.velocity_mps)
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return pk(M.MAVLink_attitude_message, ms, *tm.euler_rad, *tm.body_rates_radps)
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return pk(M.MAVLink_attitude_target_message, ms, 0, tm.attitude_sp_q, *tm.body_rates_sp_radps, tm.thrust_sp)
        elif mid == M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            t = ap.position_target
            vsp = tm.velocity_sp_mps
            return pk(M.MAVLink_position_target_local_ned_message, ms, M.MAV_FRAME_LOCAL_NED, 0, *t.pos, *vsp,
                      *tm.acceleration_sp_mps2, quat_to_euler(tm.attitude_sp_q)[2], NAN)
        elif mid == M.MAVLINK_MSG_ID_HIGHRES_IMU:
            f = tm.specific_force_frd  # the accelerometer: specific force, body FRD (noise, vibration, bias)
            alt = self.home.alt_m - tm.position_m[2]
            return pk(M.MAVLink_highres_imu_message, tm.time_us, f[0], f[1], f[2], *tm.body_rates_radps,
                      0.2, 0.0, 0.4, 1013.25 * math.exp(-alt / 8434.0), 0.0, alt, 25.0, 0x1FFF, 0)
        elif mid == M.MAVLINK_MSG_ID_DEBUG_VECT:
            th = tm.payload_angles_rad
            return pk(M.MAVLink_debug_vect_message, self.payload_name, tm.time_us, th[0], th[1], tm.cable_tension_n)
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return pk(M.MAVLink_attitude_quaternion_message, ms, *tm.attitude_q, *tm.body_rates_radps)
        elif mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.geodetic(tm.position_m)
            v = tm.velocity_mps
            hdg = int(round(math.degrees(tm.euler_rad[2]) % 360.0 * 100)) % 36000
            return pk(M.MAVLink_global_position_int_message, ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                      int(round(alt * 1000)), int(round((ap.home[2] - tm.position_m[2]) * 1000)),
                      *(int(round(c * 100)) for c in v), hdg)
        elif mid == M.MAVLINK_MSG_ID_TIMESYNC:
            return pk(M.MAVLink_timesync_message, 0, tm.time_us * 1000)
        elif mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return pk(M.MAVLink_extended_sys_state_message, M.MAV_VTOL_STATE_UNDEFINED, int(tm.landed_state))
        elif mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            present, enabled, health = self._sensor_bits()
            soc = ap.battery_remaining
            mv = int(round(_CELLS * (_V_EMPTY + soc * (_V_CHARGED - _V_EMPTY)) * 1000.0))
            pct = math.ceil(round(soc * 100.0, 6))  # PX4: ceil(remaining * 100)
            return pk(M.MAVLink_sys_status_message, present, enabled, health, 250, mv, 500, pct, 0, 0, 0, 0, 0, 0)
        elif mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED \
                | M.MAV_MODE_FLAG_GUIDED_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
            if ap.nav_state in (NavState.AUTO_TAKEOFF, NavState.AUTO_LOITER, NavState.AUTO_LAND, NavState.AUTO_RTL):
                base |= M.MAV_MODE_FLAG_AUTO_ENABLED
            status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
            if ap.failsafe and ap.armed:
                status = M.MAV_STATE_CRITICAL
            return pk(M.MAVLink_heartbeat_message, M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, ap.custom_mode,
                      status, 3)
        elif mid == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return pk(M.MAVLink_system_time_message, int(time.time() * 1e6), ms)
        elif mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            h = self.home
            hp = ap.home
            return pk(M.MAVLink_home_position_message, int(h.lat_deg * 1e7), int(h.lon_deg * 1e7),
                      int(h.alt_m * 1000), hp[0], hp[1], hp[2], (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, tm.time_us)
        elif mid == M.MAVLINK_MSG_ID_CURRENT_MODE:
            return pk(M.MAVLink_current_mode_message, _STANDARD_MODE[ap.nav_state], ap.custom_mode, ap.custom_mode)
        elif mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)
            version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reports 1.15.0 release
            return pk(M.MAVLink_autopilot_version_message, caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1)
        return None

    def _sensor_bits(self) -> tuple[int, int, int]:
        """SYS_STATUS present / enabled / health as PX4 fills them from its health report: the
        battery unhealthy from its low warning on, the RC receiver (with ``has_rc``) unhealthy
        once lost, the pre-arm bit in health only."""
        ap = self.plant.autopilot
        bat, rc = M.MAV_SYS_STATUS_SENSOR_BATTERY, M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        present = SENSORS | bat | (rc if ap.rc_available else 0)
        enabled = present | (rc if ap.has_rc else 0)
        health = SENSORS | (bat if ap.battery_warning == 0 else 0) | (rc if ap.rc_available else 0) \
            | (M.MAV_SYS_STATUS_PREARM_CHECK if self._armable() else 0)
        return present, enabled, health

    def _armable(self) -> bool:
        return self.plant.autopilot.arming_refusal(heading_check=False) is None

    def geodetic(self, ned) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a local NED position (flat earth about home)."""
        return geodetic(self.home, ned)


def geodetic(home: HomeParams, ned) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a local NED position (flat earth about ``home``)."""
    lat = home.lat_deg + math.degrees(ned[0] / EARTH_RADIUS_M)
    lon = home.lon_deg + math.degrees(ned[1] / (EARTH_RADIUS_M * math.cos(math.radians(home.lat_deg))))
    return lat, lon, home.alt_m - ned[2]
