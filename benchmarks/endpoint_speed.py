"""Highest speed factor at which the plant's MAVLink endpoint keeps every requested stream at
its rate (in vehicle time) and keeps pace with the wall clock (issue 3 target: >= 10).

For each speed factor it starts ``python -m swingdamp.sim --speed N`` on loopback and flies it with a
scripted pymavlink client for 120 s of vehicle time: raise LOCAL_POSITION_NED,
POSITION_TARGET_LOCAL_NED and DEBUG_VECT to 50 Hz (and turn off the 50-100 Hz streams the client
does not read: ATTITUDE, ATTITUDE_QUATERNION, HIGHRES_IMU, GLOBAL_POSITION_INT, as a companion
would), arm, take off, and stream N/E velocity + D position setpoints every 30 ms of vehicle time
through +-1 m/s steps. A speed passes when each requested stream's rate is within 5 % of 50 Hz,
no gap exceeds 3 periods, and vehicle time advanced at >= 95 % of the requested speed.
Last line: ``max speed factor: X``.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink.dialects.v20 import development as M

ROOT = Path(__file__).resolve().parent.parent
VEHICLE_S = 120.0
STREAMS = {M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
           M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: "POSITION_TARGET_LOCAL_NED",
           M.MAVLINK_MSG_ID_DEBUG_VECT: "DEBUG_VECT"}
OFF = [M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_HIGHRES_IMU,
       M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
NAN = math.nan


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.settimeout(0.01)
        self.mav = M.MAVLink(None, 255, 190)
        self.peer = None
        self.t = 0.0
        self.stamps = {name: [] for name in STREAMS.values()}
        self.acks = {}
        self.custom_mode = 0
        self.z = 0.0

    def pump(self):
        try:
            data, self.peer = self.sock.recvfrom(4096)
        except socket.timeout:
            return
        for m in self.mav.parse_buffer(data) or []:
            t = m.get_type()
            if t == "LOCAL_POSITION_NED":
                self.t = m.time_boot_ms / 1000
                self.z = m.z
                self.stamps[t].append(self.t)
            elif t == "POSITION_TARGET_LOCAL_NED":
                self.stamps[t].append(m.time_boot_ms / 1000)
            elif t == "DEBUG_VECT":
                self.stamps[t].append(m.time_usec * 1e-6)
            elif t == "COMMAND_ACK":
                self.acks[m.command] = m.result
            elif t == "HEARTBEAT":
                self.custom_mode = m.custom_mode

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def command(self, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        self.acks.pop(cmd, None)
        for _ in range(50):
            self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
            end = time.monotonic() + 0.2
            while time.monotonic() < end and cmd not in self.acks:
                self.pump()
            if cmd in self.acks:
                return self.acks[cmd]
        raise RuntimeError(f"no ACK for command {cmd}")


def run(speed: float) -> tuple[bool, str]:
    c = Client()
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "swingdamp.sim", "--speed", str(speed), "--bind", f"127.0.0.1:{port}",
                             "--target", f"127.0.0.1:{c.sock.getsockname()[1]}"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        proc.stdout.readline()
        while c.peer is None:
            c.pump()
        for mid in STREAMS:
            c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 20000)
        for mid in OFF:
            c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1)
        while c.t < 2.1:  # PX4 (and the plant) refuse arming for about 2 s after boot
            c.pump()
        c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.command(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN)
        while c.custom_mode != (4 << 16) | (3 << 24) or c.t < 10:
            c.pump()
        z = c.z
        for v in c.stamps.values():
            v.clear()
        t_start, wall_start = c.t, time.monotonic()
        next_sp = c.t
        offboard = False
        while c.t < t_start + VEHICLE_S:
            c.pump()
            if c.t >= next_sp:
                k = int((c.t - t_start) // 10)
                vn = (0.0, 1.0, 0.0, -1.0)[k % 4]
                c.send(M.MAVLink_set_position_target_local_ned_message(int(c.t * 1000), 1, 1, 1, 2531, 0, 0, z,
                                                                       vn, 0, 0, 0, 0, 0, 0, 0))
                next_sp = c.t + 0.03
                if not offboard and c.t > t_start + 1.0:
                    c.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
                    offboard = True
        wall = time.monotonic() - wall_start
        achieved = (c.t - t_start) / wall
        ok = achieved >= 0.95 * speed
        parts = [f"speed {speed:g}: achieved {achieved:.1f}x"]
        for name, st in c.stamps.items():
            hz = (len(st) - 1) / (st[-1] - st[0])
            gap = max(b - a for a, b in zip(st, st[1:]))
            ok = ok and abs(hz - 50.0) <= 2.5 and gap <= 0.06 + 1e-9
            parts.append(f"{name} {hz:.1f} Hz (max gap {gap * 1000:.0f} ms)")
        parts.append("PASS" if ok else "FAIL")
        return ok, ", ".join(parts)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
        c.sock.close()


def main() -> None:
    best = 0.0
    for speed in (5, 10, 15, 20, 30, 40, 60):
        ok, line = run(float(speed))
        print(line, flush=True)
        if not ok:
            break
        best = speed
    print(f"max speed factor: {best:g}")


if __name__ == "__main__":
    main()
