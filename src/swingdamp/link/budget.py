"""Fit the telemetry the companion asks PX4 for to the link's byte budget (pure, no I/O).

A UART carries ``baud / 10`` bytes/s (8N1). PX4 does not fill it: its MAVLink instance on a
serial port sends at most its *data rate*, ``MAV_<n>_RATE`` bytes/s, and with the default 0 that
is half the line, ``baud / 20`` (src/modules/mavlink/mavlink_main.cpp, ``Mavlink::task_main``:
"convert bits to bytes and use 1/2 of bandwidth by default"). When the streams configured on the
instance need more, PX4 does not refuse anything: ``Mavlink::update_rate_mult()`` scales every
stream but HEARTBEAT down by the same factor (``_rate_mult``, at least 0.05), so a 66.7 Hz
LOCAL_POSITION_NED quietly arrives at 25 Hz and the control ticks are filled. The companion
therefore decides itself, before takeoff, what it asks for:

* everything as :func:`swingdamp.link.session.stream_requests` asks, if it fits in ``share`` (80 %) of
  PX4's data rate together with the default streams the requests leave on (SYS_STATUS,
  TIMESYNC, HOME_POSITION, HEARTBEAT...); the remaining 20 % is for what PX4 sends outside its
  streams (COMMAND_ACK, STATUSTEXT, PARAM_VALUE) and its own estimate of a stream's size;
* else the optional streams (least important first: the request list is in order of
  importance) are lowered to the control rate 1/Ts, then turned off (or, for those the flights
  cannot do without at all, lowered to a slow rate), then the essential ones lowered to 1/Ts;
  what was lowered is raised again (most important first) where the room allows;
* and if even the essential streams at 1/Ts do not fit, or the companion's own uplink (the
  setpoints at 1/Ts, its HEARTBEAT and TIMESYNC) does not fit in ``share`` of the line, the run
  must refuse before takeoff, saying the budget and what it needs.

A stream's cost is its frame length times its rate: a MAVLink 2 frame is 10 header bytes + 2 CRC
bytes (+ 13 when signed) + the payload, whose trailing zero bytes are cut on the wire, so the
payload's full length (pymavlink's, extensions included) is an upper bound. PX4 budgets with the
same full length (``get_size()``: ``MAVLINK_MSG_ID_..._LEN + MAVLINK_NUM_NON_PAYLOAD_BYTES``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Iterable

from pymavlink.dialects.v20 import development as mavlink

from swingdamp.link.session import StreamRequest

M = mavlink

HEADER_CRC_BYTES = 12  # MAVLink 2: 10 header bytes + 2 CRC bytes
SIGNATURE_BYTES = 13
SHARE = 0.8  # of the autopilot's data rate for the streams the companion configures

# PX4's default rates on an onboard link (Hz; DESIGN.md section 4), HEARTBEAT included: what a
# stream the requests do not mention costs. Real PX4 has more onboard defaults than these (ALTITUDE,
# ODOMETRY, ESTIMATOR_STATUS...): on a slow port give it MAV_<n>_MODE Minimal or turn them off.
PX4_ONBOARD_DEFAULT_HZ: dict[int, float] = {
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

# Optional streams the flights still cannot do without at all: instead of off they go down to
# this rate. EXTENDED_SYS_STATE carries in_air, which the takeoff and landing waits read (the
# session marks it optional only because a refused rate leaves PX4's default 5 Hz); ATTITUDE
# carries the yaw each stage holds.
KEEP_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 1.0,
}

# What turning a stream off costs the flights (said in the explanation).
LOSS: dict[int, str] = {
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: "no autopilot velocity/acceleration setpoint in the logs",
    M.MAVLINK_MSG_ID_ATTITUDE: "roll/pitch/yaw in the logs only at that rate",
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: "no thrust in the logs: the payload-change watch is blind",
    M.MAVLINK_MSG_ID_DEBUG_VECT: "no payload angles",
    M.MAVLINK_MSG_ID_HIGHRES_IMU: "no accelerometer: the swing estimator cannot run",
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "takeoff and landing seen later",
}


def payload_bytes(msg_id: int) -> int:
    """The full payload length of ``msg_id`` (extensions included): an upper bound of what a
    frame carries once its trailing zeros are cut."""
    cls = M.mavlink_map.get(msg_id)
    if cls is None:
        raise ValueError(f"unknown MAVLink message id {msg_id}")
    return cls.unpacker.size


def frame_bytes(msg_id: int, signed: bool = False) -> int:
    """Bytes of one MAVLink 2 frame of ``msg_id`` at most (header, payload, CRC, signature)."""
    return HEADER_CRC_BYTES + payload_bytes(msg_id) + (SIGNATURE_BYTES if signed else 0)


def name_of(msg_id: int) -> str:
    cls = M.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else str(msg_id)


def requested_hz(req: StreamRequest, defaults: dict[int, float] = PX4_ONBOARD_DEFAULT_HZ) -> float:
    """The rate a request leaves the stream at: off (-1) 0 Hz, 0 PX4's default, else 1e6/interval."""
    if req.interval_us < 0:
        return 0.0
    if req.interval_us == 0:
        return defaults.get(req.msg_id, 0.0)
    return 1e6 / req.interval_us


def stream_cost(msg_id: int, hz: float, signed: bool = False) -> float:
    """Bytes/s of ``msg_id`` at ``hz``."""
    return frame_bytes(msg_id, signed) * hz if hz > 0 else 0.0


def px4_data_rate(line_bytes_per_s: float, mav_rate: float = 0.0) -> float:
    """What PX4 sends at most on a serial port carrying ``line_bytes_per_s`` (baud/10), as it
    sets its data rate from MAV_<n>_RATE (``mav_rate``; 0: half the line)."""
    return line_bytes_per_s / 2.0 if mav_rate <= 0 else float(mav_rate)


def uplink_cost(sample_time_s: float, signed: bool = False, timesync_hz: float = 5.0,
                setpoint_id: int = M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED) -> float:
    """Bytes/s the companion itself sends in flight: one setpoint per Ts, its HEARTBEAT at 1 Hz
    and TIMESYNC requests (the session's 5 Hz); commands and parameters come in bursts on top."""
    return (stream_cost(setpoint_id, 1.0 / sample_time_s, signed) + stream_cost(M.MAVLINK_MSG_ID_HEARTBEAT, 1.0, signed)
            + stream_cost(M.MAVLINK_MSG_ID_TIMESYNC, timesync_hz, signed))


@dataclass(frozen=True)
class StreamBudget:
    """What :func:`fit_streams` decided. ``requests`` go to PX4 as SET_MESSAGE_INTERVAL (the
    same order as given, intervals adjusted); ``fits`` False means refuse the run
    (``explanation`` says why in one line); ``changes`` is one entry per adjusted stream."""

    requests: tuple[StreamRequest, ...]
    fits: bool
    explanation: str
    changes: tuple[str, ...] = ()
    line_bytes_per_s: float | None = None  # the link's capacity (None: not limited)
    budget_bytes_per_s: float | None = None  # share of the autopilot's data rate
    cost_bytes_per_s: float = 0.0  # what the adjusted streams and the defaults left on cost
    uplink_bytes_per_s: float = 0.0

    @property
    def changed(self) -> bool:
        return bool(self.changes)


def _hz_text(hz: float) -> str:
    return "off" if hz <= 0 else f"{hz:.3g} Hz"


def _interval(hz: float) -> int:
    return -1 if hz <= 0 else int(round(1e6 / hz))


def fit_streams(requests: Iterable[StreamRequest], line_bytes_per_s: float | None, sample_time_s: float, *,
                share: float = SHARE, autopilot_bytes_per_s: float | None = None, signed: bool = False,
                defaults: dict[int, float] = PX4_ONBOARD_DEFAULT_HZ) -> StreamBudget:
    """Fit ``requests`` (in order of importance) to a link of ``line_bytes_per_s`` (baud/10 for
    a UART; None: not limited, everything as asked).

    ``autopilot_bytes_per_s`` is what the autopilot sends at most on it (default PX4's
    ``px4_data_rate``: half the line); the requested streams and the defaults they leave on
    get ``share`` of it. ``signed``: every frame carries a signature. ``defaults`` are the
    autopilot's default rates (Hz), for the streams the requests do not mention.
    """
    reqs = tuple(requests)
    if line_bytes_per_s is None:
        return StreamBudget(reqs, True, "the link is not rate-limited: the streams go as requested")
    if not line_bytes_per_s > 0 or not sample_time_s > 0 or not 0 < share <= 1:
        raise ValueError("fit_streams: line_bytes_per_s, sample_time_s and share must be > 0 (share <= 1)")
    data_rate = px4_data_rate(line_bytes_per_s) if autopilot_bytes_per_s is None else float(autopilot_bytes_per_s)
    budget = share * min(data_rate, line_bytes_per_s)
    ctl_hz = 1.0 / sample_time_s
    mentioned = {r.msg_id for r in reqs}
    fixed = sum(stream_cost(mid, hz, signed) for mid, hz in defaults.items() if mid not in mentioned)

    asked = [requested_hz(r, defaults) for r in reqs]
    adjustable = [r.interval_us > 0 for r in reqs]  # default (0) and off (-1) are left as they are
    floor = [min(hz, ctl_hz) for hz in asked]
    last = [f if r.essential else min(KEEP_HZ.get(r.msg_id, 0.0), f) for r, f in zip(reqs, floor)]
    rate = list(asked)

    def cost() -> float:
        return fixed + sum(stream_cost(r.msg_id, hz, signed) for r, hz in zip(reqs, rate))

    def fits() -> bool:
        return cost() <= budget + 1e-9

    up = uplink_cost(sample_time_s, signed)
    up_budget = share * line_bytes_per_s
    head = (f"{line_bytes_per_s * 10:.0f}-baud link ({line_bytes_per_s:.0f} B/s; the autopilot sends at most "
            f"{data_rate:.0f} B/s, {share:.0%} of it {budget:.0f} B/s for its streams)")
    if up > up_budget + 1e-9:
        return StreamBudget(reqs, False, f"{head}: the companion's own setpoints, HEARTBEAT and TIMESYNC need "
                                         f"{up:.0f} B/s, over {share:.0%} of the line ({up_budget:.0f} B/s): use a "
                                         f"faster link or a longer sample time", (), line_bytes_per_s, budget, cost(),
                            up)
    if fits():
        return StreamBudget(reqs, True, f"{head}: the requested streams fit ({cost():.0f} B/s)", (),
                            line_bytes_per_s, budget, cost(), up)
    full = cost()
    order = [i for i in reversed(range(len(reqs))) if adjustable[i]]  # least important first
    done = False
    for stage in ("lower", "drop", "essential"):
        for i in order:
            if reqs[i].essential != (stage == "essential"):
                continue
            target = last[i] if stage == "drop" else floor[i]
            if rate[i] > target:
                rate[i] = target
                if fits():
                    done = True
                    break
        if done:
            break
    if not fits():
        need = [(reqs[i], rate[i]) for i in range(len(reqs)) if rate[i] > 0 and adjustable[i]]
        what = ", ".join(f"{name_of(r.msg_id)} {_hz_text(hz)} {stream_cost(r.msg_id, hz, signed):.0f} B/s"
                         for r, hz in need)
        what = f"{what}, and {fixed:.0f} B/s of" if what else f"{fixed:.0f} B/s of them"
        return StreamBudget(reqs, False,
                            f"{head}: the streams the flights need, at their lowest rates, cost {cost():.0f} B/s "
                            f"({what} the autopilot's default streams): use a faster "
                            f"baud rate, raise PX4's MAV_<n>_RATE, or fly without what is not needed "
                            f"(e.g. --payload-angles none)", (), line_bytes_per_s, budget, cost(), up)
    # raise again what the room allows, most important first
    for i in range(len(reqs)):
        if not adjustable[i] or rate[i] >= asked[i]:
            continue
        for target in ((floor[i], asked[i]) if rate[i] < floor[i] else (asked[i],)):
            old, rate[i] = rate[i], target
            if not fits():
                rate[i] = old
                break
    out, changes = [], []
    for r, a, hz in zip(reqs, asked, rate):
        if abs(hz - a) > 1e-9:
            lost = hz <= 0 or hz <= KEEP_HZ.get(r.msg_id, 0.0)
            loss = f" ({LOSS[r.msg_id]})" if lost and r.msg_id in LOSS else ""
            changes.append(f"{name_of(r.msg_id)} {_hz_text(a)} -> {_hz_text(hz)}{loss}")
            out.append(dataclasses.replace(r, interval_us=_interval(hz)))
        else:
            out.append(r)
    return StreamBudget(tuple(out), True,
                        f"{head}: the requested streams with the defaults need {full:.0f} B/s; flying with "
                        + "; ".join(changes)
                        + f" ({cost():.0f} B/s in all)", tuple(changes), line_bytes_per_s, budget, cost(), up)


__all__ = ["HEADER_CRC_BYTES", "KEEP_HZ", "PX4_ONBOARD_DEFAULT_HZ", "SHARE", "StreamBudget", "fit_streams",
           "frame_bytes", "payload_bytes", "px4_data_rate", "requested_hz", "stream_cost", "uplink_cost"]
