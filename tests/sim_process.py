"""A small pymavlink client for the plant (pymavlink's codec on a plain UDP socket), and the
speed factor the udp tier flies the plant at; the plant process itself is
:class:`swingdamp.sim.process.SimProcess`."""

from __future__ import annotations

import functools
import math
import socket
import time

from pymavlink.dialects.v20 import development as mavlink



NAN = math.nan
M = mavlink


@functools.lru_cache(maxsize=None)
def sustained_speed() -> float:
    """The speed factor this machine sustains now for a flight over UDP (the demo's own choice:
    :mod:`swingdamp.sim.demo_speed`'s CPU and scheduler probes, at least 1x), measured once per
    process."""
    from swingdamp.sim.demo_speed import measure_cost, measure_lateness, pick_speed

    choice = pick_speed(measure_cost(), measure_lateness())
    return choice.speed if choice.feasible else 1.0


STALL_SAFE_SPEED = 5.0  # PX4's offboard timeout (1 s) in wall time stays twice the longest stall seen under load


def flight_speed(wanted: float) -> float:
    """The speed to fly a udp test's plant at: ``wanted``, or what the machine sustains when
    that is less (a test whose subject is not the speed factor itself: under load a flight at 10x
    misses PX4's deadlines and the heartbeat that a quiet machine meets), and at most
    STALL_SAFE_SPEED. At N x, PX4's COM_OF_LOSS_T (1 s) is 1/N s of wall time. Beside the test
    tiers this machine stalls the companion's loop now and then for up to 105 ms with the loop
    thread using 0.1-8 ms of CPU in it (seen in 3 of 29 runs of the live-view flight: the process
    not running, not our work). At 10x one such stall is PX4's failsafe (a CI run failed so:
    'offboard signal lost', RTL); at 5x it is half the deadline. The probes behind
    :func:`sustained_speed` see load when they run, not a stall that comes later."""
    return min(wanted, sustained_speed(), STALL_SAFE_SPEED)


def mission_why(result) -> str:
    """A mission result's status line and its loop's longest stalls (wall ms, with the loop
    thread's CPU in them, at vehicle time t_s): what a udp test says when its flight failed."""
    overall = (result.loop or {}).get("overall", {})
    stalls = ", ".join(f"{s['ms']:.0f} ms ({s['cpu_ms'] or 0:.1f} ms CPU) at t={s['t_s']:.2f} s in {s['stage']}"
                       for s in overall.get("worst_stalls", []))
    return f"{result.status_text}; longest loop stalls: {stalls or 'none over 20 ms'}"


SO_RCVBUFFORCE = 33  # Linux (asm-generic/socket.h); Python's socket module does not name it


class MavClient:
    """A synchronous MAVLink 2 client on a UDP socket (sysid 255, compid 190, like a GCS/companion)."""

    def __init__(self, port: int | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port or 0))
        try:  # room for seconds of a 10x plant's streams while this process waits for a core
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 1 << 22)
        except OSError:  # not root: as much as net.core.rmem_max allows
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.port = self.sock.getsockname()[1]
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.peer = None
        self.time_s = 0.0  # latest vehicle time seen in telemetry
        self.latest: dict[str, object] = {}
        self.log: list = []
        self.keep_log = False

    def close(self):
        self.sock.close()

    def send(self, msg) -> None:
        assert self.peer is not None, "no peer yet"
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.peer)

    def pump(self, duration: float = 0.0) -> list:
        """Receive for ``duration`` s wall time (at least one read); returns messages."""
        out = []
        end = time.monotonic() + duration
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except socket.timeout:
                data = None
            if data:
                self.peer = addr
                for msg in self.mav.parse_buffer(data) or []:
                    t = msg.get_type()
                    self.latest[t] = msg
                    if t == "LOCAL_POSITION_NED":
                        self.time_s = msg.time_boot_ms / 1000.0
                    out.append(msg)
                    if self.keep_log:
                        self.log.append((self.time_s, msg))
            if time.monotonic() >= end:
                return out

    def wait(self, predicate, timeout: float = 10.0, what: str = "condition"):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for msg in self.pump(0.0):
                if predicate(msg):
                    return msg
        raise AssertionError(f"timed out waiting for {what}")

    def wait_vehicle_time(self, seconds: float, while_doing=None, period_s: float = 0.02, timeout: float = 120.0):
        """Pump until vehicle time advanced by ``seconds``; call while_doing() every ``period_s`` vehicle s."""
        end = self.time_s + seconds
        next_call = self.time_s
        wall_end = time.monotonic() + timeout
        while self.time_s < end:
            if while_doing is not None and self.time_s >= next_call:
                while_doing()
                next_call = self.time_s + period_s
            self.pump(0.0)
            if time.monotonic() > wall_end:
                raise AssertionError("vehicle time stopped advancing")

    def command(self, cmd: int, *params: float, timeout: float = 5.0, target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(target[0], target[1], cmd, 0, *p))
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout, f"ACK of {cmd}").result

    def set_mode(self, main: int, sub: int = 0) -> int:
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def custom_mode(self) -> tuple[int, int]:
        hb = self.latest["HEARTBEAT"]
        return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF

    def wait_mode(self, main: int, sub: int = 0, timeout: float = 30.0):
        return self.wait(lambda m: m.get_type() == "HEARTBEAT" and ((m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF) == (main, sub),
                         timeout, f"mode {main}/{sub}")

    def setpoint(self, type_mask: int, pos=(NAN, NAN, NAN), vel=(NAN, NAN, NAN), acc=(NAN, NAN, NAN),
                 frame: int = M.MAV_FRAME_LOCAL_NED, target=(1, 1)) -> None:
        self.send(M.MAVLink_set_position_target_local_ned_message(
            int(self.time_s * 1000), target[0], target[1], frame, type_mask, *pos, *vel, *acc, 0.0, 0.0))

    def param_set(self, name: str, value: float, is_int: bool = False) -> float:
        import struct
        if is_int:
            raw = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            ptype = M.MAV_PARAM_TYPE_INT32
        else:
            raw, ptype = float(value), M.MAV_PARAM_TYPE_REAL32
        self.send(M.MAVLink_param_set_message(1, 1, name.encode(), raw, ptype))
        pv = self.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 5.0, f"PARAM_VALUE {name}")
        if pv.param_type == M.MAV_PARAM_TYPE_INT32:
            return struct.unpack("<i", struct.pack("<f", pv.param_value))[0]
        return pv.param_value
