"""A PX4 vehicle session over a MAVLink link (asyncio edge around :mod:`companion.session`).

``MavlinkVehicle`` waits for the autopilot's heartbeat, mirrors its state, requests the stream
rates it needs, sends commands with ACK matching and retries, confirms mode changes from
HEARTBEAT/CURRENT_MODE (never from an ACK alone), reads and writes parameters, and runs the
offboard session: pre-stream setpoints (>= 20 Hz for >= 1 s), switch to OFFBOARD, keep
streaming every tick, leave cleanly. A watchdog declares the link lost when no
LOCAL_POSITION_NED arrived for ``watchdog_s`` of wall time: commanding stops and Hold is asked.

Control ticks are on the ``sample_time_s`` grid of **vehicle time** (``time_boot_ms``), so a
plant running faster than real time is flown by the same code.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import time
from dataclasses import dataclass
from typing import AsyncIterator, Protocol

from companion.link import Link
from companion.session import (PX4_MODES, CommandTracker, M, Setpoint, VehicleState, custom_mode,
                               param_to_wire, prestream_ok)

NAN = float("nan")


class VehicleError(RuntimeError):
    """A vehicle operation failed; the message says what and why."""


class NoHeartbeat(VehicleError):
    pass


class CommandRefused(VehicleError):
    def __init__(self, what: str, result: int | None, reason: str = ""):
        self.result = result
        name = "no answer" if result is None else M.enums["MAV_RESULT"][result].name if result in M.enums[
            "MAV_RESULT"] else str(result)
        super().__init__(f"{what}: {name}" + (f" ({reason})" if reason else ""))


class LinkLost(VehicleError):
    pass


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


class Vehicle(Protocol):
    """What the flight stages need; MavlinkVehicle implements it (an in-process plant may too)."""

    sample_time_s: float
    state: VehicleState

    async def arm(self) -> None: ...
    async def takeoff(self, altitude_m: float) -> None: ...
    async def hold(self) -> None: ...
    async def land(self, wait: bool = True) -> None: ...
    async def get_param(self, name: str) -> float: ...
    async def set_param(self, name: str, value: float) -> float: ...
    def send_setpoint(self, sp: Setpoint) -> None: ...
    def offboard(self, initial: Setpoint) -> contextlib.AbstractAsyncContextManager: ...
    def ticks(self) -> AsyncIterator[Sample]: ...


# Streams the flights read, requested at twice the control rate.
NEEDED_STREAMS = (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                  M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_TARGET, M.MAVLINK_MSG_ID_DEBUG_VECT)
SLOW_STREAMS = {M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 100_000, M.MAVLINK_MSG_ID_HEARTBEAT: 1_000_000}


class MavlinkVehicle:
    """A PX4 autopilot on the other end of ``link``. Use ``async with`` (or start/close)."""

    def __init__(self, link: Link, *, payload_vector: str | None = "PAYLOAD", sample_time_s: float = 0.03,
                 watchdog_s: float = 0.5, command_retry_s: float = 0.5):
        self.link = link
        self.sample_time_s = sample_time_s
        self.watchdog_s = watchdog_s
        self.state = VehicleState(payload_vector=payload_vector)
        self.tracker = CommandTracker(own=(link.mav.srcSystem, link.mav.srcComponent), retry_s=command_retry_s)
        self.link_lost: str | None = None
        self._waiters: list[asyncio.Future] = []
        self._tasks: list[asyncio.Task] = []
        self._stream: Setpoint | None = None
        self._stream_times: list[float] = []
        self._last_sent_t = -math.inf
        self._yaw_hold = 0.0
        self.on_link_lost = None  # optional callback(reason)
        self._position_rx: float | None = None
        # wall seconds from a LOCAL_POSITION_NED's arrival to the next setpoint sent by a stage
        self.latencies_s: collections.deque[float] = collections.deque(maxlen=100_000)

    # ------------------------------------------------------------------ lifecycle
    async def __aenter__(self) -> "MavlinkVehicle":
        self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    def start(self) -> None:
        self._tasks = [asyncio.create_task(self._reader(), name="mavlink-reader"),
                       asyncio.create_task(self._housekeeping(), name="mavlink-housekeeping")]

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks = []
        self.link.close()
        self._wake()

    @property
    def target(self) -> tuple[int, int]:
        return (self.state.sysid or 1, M.MAV_COMP_ID_AUTOPILOT1)

    # ------------------------------------------------------------------ background work
    def _wake(self) -> None:
        waiters, self._waiters = self._waiters, []
        for f in waiters:
            if not f.done():
                f.set_result(None)

    async def _reader(self) -> None:
        link, st = self.link, self.state
        while True:
            msg = await link.recv()
            now = time.monotonic()
            while msg is not None:
                t = st.apply(msg, now)
                if t == "COMMAND_ACK":
                    self.tracker.on_ack(msg, now)
                elif t == "LOCAL_POSITION_NED":
                    self._position_rx = getattr(msg, "rx_time", None)
                    if self._stream is not None and self.link_lost is None \
                            and st.t_s - self._last_sent_t >= self.sample_time_s - 1e-6:
                        self._send_stream(self._stream)  # keep the stream alive between stage ticks
                msg = link.recv_nowait()
            self._wake()

    async def _housekeeping(self) -> None:
        next_hb = 0.0
        while True:
            now = time.monotonic()
            if now >= next_hb:
                self._send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                       M.MAV_STATE_ACTIVE, 3))
                next_hb = now + 1.0
            for msg in self.tracker.poll(now):
                self._send(msg)
            if self.link_lost is None and self.state.n_positions and now - self.state.position_wall > self.watchdog_s:
                self._declare_lost(f"no LOCAL_POSITION_NED for {now - self.state.position_wall:.2f} s "
                                   f"on {self.link.description}")
            await asyncio.sleep(0.05)

    def _declare_lost(self, reason: str) -> None:
        self.link_lost = reason
        self._stream = None  # stop commanding
        with contextlib.suppress(Exception):  # ask for Hold, best effort: the link may be dead
            self._send(M.MAVLink_command_long_message(*self.target, M.MAV_CMD_DO_SET_MODE, 0,
                                                      M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3, 0, 0, 0, 0))
        if self.on_link_lost is not None:
            self.on_link_lost(reason)
        self._wake()

    def _send(self, msg) -> None:
        self.link.send(msg)

    def _check(self) -> None:
        if self.link_lost is not None:
            raise LinkLost(f"link lost: {self.link_lost}")

    async def wait_until(self, predicate, timeout_s: float, what: str, allow_lost: bool = False):
        """Wait (wall time) until ``predicate()`` holds, re-checked after every received batch."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            if not allow_lost:
                self._check()
            value = predicate()
            if value:
                return value
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise VehicleError(f"timed out after {timeout_s:g} s waiting for {what}")
            fut = loop.create_future()
            self._waiters.append(fut)
            try:
                await asyncio.wait_for(fut, min(remaining, 0.1))
            except asyncio.TimeoutError:
                pass

    async def wait_vehicle_time(self, seconds: float, timeout_s: float = 60.0) -> None:
        end = self.state.t_s + seconds
        await self.wait_until(lambda: self.state.t_s >= end, timeout_s, f"{seconds:g} s of vehicle time")

    # ------------------------------------------------------------------ connection
    async def connect(self, timeout_s: float = 10.0) -> None:
        """Wait for the autopilot's heartbeat, then request the streams the flights need."""
        try:
            await self.wait_until(lambda: self.state.sysid is not None, timeout_s, "a heartbeat")
        except VehicleError:
            raise NoHeartbeat(f"no autopilot heartbeat on {self.link.description} within {timeout_s:g} s "
                              f"(is PX4 or `swingdamp sim` running and sending there?)") from None
        await self.request_rates()
        await self.wait_until(lambda: self.state.n_positions > 0, timeout_s, "LOCAL_POSITION_NED")

    async def request_rates(self) -> None:
        """SET_MESSAGE_INTERVAL for what we read: never rely on the autopilot's defaults."""
        interval = int(round(self.sample_time_s / 2 * 1e6))
        for mid in NEEDED_STREAMS:
            await self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval, what=f"stream {mid}")
        for mid, us in SLOW_STREAMS.items():
            await self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, us, what=f"stream {mid}")

    # ------------------------------------------------------------------ commands
    async def command(self, command: int, *params: float, what: str | None = None, timeout_s: float = 5.0) -> int:
        """COMMAND_LONG with retries; returns MAV_RESULT_ACCEPTED or raises CommandRefused."""
        self._check()
        pc, msg = self.tracker.start(command, params, time.monotonic())
        self._send(msg)
        await self.wait_until(lambda: pc.done, timeout_s, f"the answer to command {command}")
        if pc.timed_out or pc.result is None:
            raise CommandRefused(what or f"command {command}", None, f"no COMMAND_ACK after {pc.attempts} tries")
        if pc.result != M.MAV_RESULT_ACCEPTED:
            raise CommandRefused(what or f"command {command}", pc.result, self._last_text())
        return pc.result

    def _last_text(self, since: float | None = None) -> str:
        texts = self.state.statustexts
        if not texts:
            return ""
        wall, _, text = texts[-1]
        return text if since is None or wall >= since else ""

    async def set_mode(self, name: str, timeout_s: float = 5.0) -> None:
        """Switch mode and confirm it from HEARTBEAT/CURRENT_MODE. An ACCEPTED ACK alone is not
        trusted (some PX4 versions ACK early and refuse later, DESIGN.md section 4)."""
        main, sub = PX4_MODES[name]
        self._check()
        started = time.monotonic()
        pc, msg = self.tracker.start(M.MAV_CMD_DO_SET_MODE, (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub),
                                     started)
        self._send(msg)
        want = custom_mode(main, sub)

        def settled():
            refused = [r for r in pc.results if r not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS)]
            if refused:
                return "refused"
            if self.state.custom_mode == want and self.state.heartbeat_wall >= started - 1e-9 and pc.results:
                return "ok"
            return pc.timed_out and "timeout"

        verdict = await self.wait_until(settled, timeout_s, f"mode {name}")
        if verdict != "ok":
            refused = [r for r in pc.results if r != M.MAV_RESULT_ACCEPTED]
            raise CommandRefused(f"switch to {name}", refused[-1] if refused else None, self._last_text(started))

    async def arm(self, ready_timeout_s: float = 20.0) -> None:
        """Wait for PX4's pre-arm checks (SYS_STATUS health bit) to pass, then arm."""
        try:
            await self.wait_until(lambda: self.state.prearm_ok is not False, ready_timeout_s, "pre-arm checks")
        except LinkLost:
            raise
        except VehicleError:
            raise VehicleError(f"the autopilot's pre-arm checks did not pass within {ready_timeout_s:g} s "
                               f"({self._last_text() or 'no reason given'})") from None
        await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm")
        await self.wait_until(lambda: self.state.armed, 5.0, "armed in HEARTBEAT")

    async def disarm(self) -> None:
        await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, what="disarm")

    async def takeoff(self, altitude_m: float, timeout_s: float = 60.0) -> None:
        """Take off to ``altitude_m`` above home and wait until PX4 holds there."""
        home_alt = await self._home_amsl()
        await self.command(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, home_alt + altitude_m, what="takeoff")
        await self.wait_until(lambda: self.state.mode_name == "HOLD" and self.state.in_air
                              and -self.state.position_ned[2] > 0.8 * altitude_m, timeout_s,
                              f"takeoff to {altitude_m} m and Hold")

    async def _home_amsl(self) -> float:
        self.state.home_alt_m = NAN
        await self.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, what="home position")
        await self.wait_until(lambda: self.state.home_alt_m == self.state.home_alt_m, 5.0, "HOME_POSITION")
        return self.state.home_alt_m

    async def hold(self) -> None:
        await self.set_mode("HOLD")

    async def land(self, wait: bool = True, timeout_s: float = 120.0) -> None:
        await self.command(M.MAV_CMD_NAV_LAND, what="land")
        if wait:
            await self.wait_until(lambda: not self.state.armed, timeout_s, "landing and disarm")

    # ------------------------------------------------------------------ parameters
    async def get_param(self, name: str, timeout_s: float = 3.0) -> float:
        self._check()
        self.state.params.pop(name, None)
        for _ in range(3):
            self._send(M.MAVLink_param_request_read_message(*self.target, name.encode(), -1))
            try:
                return (await self.wait_until(lambda: name in self.state.params and (self.state.params[name],),
                                              timeout_s / 3, f"parameter {name}"))[0]
            except VehicleError:
                self._check()
        raise VehicleError(f"parameter {name}: no PARAM_VALUE (does this autopilot have it?)")

    async def set_param(self, name: str, value: float) -> float:
        """Set a parameter (its type learned from the autopilot) and confirm from the echo."""
        if name not in self.state.param_types:
            await self.get_param(name)
        raw, ptype = param_to_wire(value, self.state.param_types[name] != M.MAV_PARAM_TYPE_REAL32)
        for _ in range(3):
            self.state.params.pop(name, None)
            self._send(M.MAVLink_param_set_message(*self.target, name.encode(), raw, ptype))
            try:
                got = (await self.wait_until(lambda: name in self.state.params and (self.state.params[name],),
                                             1.0, f"PARAM_VALUE {name}"))[0]
            except VehicleError:
                self._check()
                continue
            if not math.isclose(got, value, rel_tol=1e-6, abs_tol=1e-6):
                raise VehicleError(f"parameter {name}: autopilot kept {got} instead of {value}")
            return got
        raise VehicleError(f"parameter {name}: no answer to PARAM_SET")

    # ------------------------------------------------------------------ setpoints and ticks
    def _send_stream(self, sp: Setpoint) -> None:
        self._send(sp.message(self.target, int(self.state.t_s * 1000)))
        self._last_sent_t = self.state.t_s
        self._stream_times.append(self.state.t_s)
        del self._stream_times[:-200]

    def send_setpoint(self, sp: Setpoint) -> None:
        """Send now and keep streaming it until replaced (only inside an offboard session)."""
        self._check()
        self._stream = sp
        self._send_stream(sp)
        if self._position_rx is not None:  # first setpoint after this LOCAL_POSITION_NED
            self.latencies_s.append(time.perf_counter() - self._position_rx)
            self._position_rx = None

    @property
    def yaw_hold(self) -> float:
        return self._yaw_hold

    @contextlib.asynccontextmanager
    async def offboard(self, initial: Setpoint):
        """Pre-stream ``initial``, switch to OFFBOARD, yield; on exit ask for Hold and stop."""
        self._stream_times = []
        self.send_setpoint(initial)
        await self.wait_until(lambda: prestream_ok(self._stream_times, self.state.t_s), 10.0,
                              "a 1 s setpoint pre-stream")
        await self.set_mode("OFFBOARD")
        try:
            yield self
        finally:
            if self.link_lost is None:
                with contextlib.suppress(VehicleError):
                    await self.set_mode("HOLD")  # the stream continues until Hold is confirmed
            self._stream = None

    def capture_yaw(self) -> float:
        self._yaw_hold = self.state.attitude_rpy[2] if self.state.attitude_rpy[2] == self.state.attitude_rpy[2] \
            else 0.0
        return self._yaw_hold

    def sample(self, t_grid: float) -> Sample:
        st = self.state
        return Sample(t_s=t_grid, t_meas_s=st.t_s, position_ned=st.position_ned, velocity_ned=st.velocity_ned,
                      attitude_rpy=st.attitude_rpy, thrust=st.thrust, acc_sp_ned=st.acc_sp_ned,
                      payload_angles=st.payload_angles, mode=st.mode_name, armed=st.armed,
                      landed_state=st.landed_state)

    async def ticks(self) -> AsyncIterator[Sample]:
        """One Sample per Ts of vehicle time, driven by LOCAL_POSITION_NED arrivals. Raises
        LinkLost when the watchdog fires."""
        ts = self.sample_time_s
        await self.wait_until(lambda: self.state.n_positions > 0, 5.0, "telemetry")
        k0 = math.floor(self.state.t_s / ts + 1e-6)
        k = k0
        while True:
            n_seen = self.state.n_positions
            await self.wait_until(lambda: self.state.n_positions > n_seen and self.state.t_s >= (k + 1) * ts - 1e-6,
                                  2.0, "the next control tick")
            k_now = math.floor(self.state.t_s / ts + 1e-6)
            k = max(k + 1, k_now)
            yield self.sample(k * ts)

