"""The Vehicle the flight stages fly, split by concern as MAVSDK is (action, offboard, telemetry,
param), and its two adapters around the sans-I/O :class:`swingdamp.link.session.Px4Session`:

* :class:`LinkVehicle`: over a :class:`swingdamp.link.transports.Link` (UDP to PX4 or ``swingdamp sim``);
  the session's clock is the wall clock, background tasks run in one TaskGroup.
* :class:`swingdamp.sim.lockstep.LockstepVehicle` (on the plant's side: the product never imports the
  plant): the plant's own PX4 protocol in the same process, real MAVLink bytes both ways, and
  vehicle time advanced only while the companion waits: no sockets, no wall-clock pacing,
  deterministic for a seed.

Everything a stage does (commands, mode changes, parameters, the offboard session, ticks) is
written once in :class:`SessionVehicle` against two primitives of an adapter: ``_now()`` (the
session's clock) and ``_wait_until(predicate, timeout_s, what)``.

Control ticks are on the ``sample_time_s`` grid of **vehicle time** (``time_boot_ms``), so a plant
running faster than real time is flown by the same code.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import time
from typing import AsyncIterator, Callable, Protocol

from swingdamp.link.transports import SESSION_MSG_IDS, Link, MavlinkCodec
from swingdamp.link.budget import fit_streams
from swingdamp._mavsign import timestamp_now
from swingdamp.link.px4 import M, Mode, Setpoint
from swingdamp.link.session import (COMPANION_IDS, CommandRefused, LinkLost, NoHeartbeat, Operation, Px4Session,
                               Sample, VehicleError, VehicleState, stream_requests)

HOLD_OVERRUN_MIN_S = 0.0003  # a hold of the link's reads ends at least this long after the next tick's position is due
HOLD_OVERRUN_MAX_S = 0.002  # ... and at most this long after (what waiting for the batch may add to a tick's lateness)
DELIVERY_WINDOW = 16  # the ticks whose position arrivals place the autopilot's schedule on our clock
HOLD_MIN_S = 0.002  # a shorter hold is not worth its timer
HOUSEKEEPING_S = 0.05  # the session's timers run after a batch read at least this long after their last run, s
HOUSEKEEPING_IDLE_S = 0.07  # ... and by a timer of their own when no batch came for this long (a silent link), s

__all__ = ["Action", "CommandRefused", "LinkLost", "LinkVehicle", "NoHeartbeat", "Offboard",
           "Param", "Sample", "SessionVehicle", "Telemetry", "Vehicle", "VehicleError"]


# ---------------------------------------------------------------------- the protocol

class Action(Protocol):
    async def arm(self) -> None: ...
    async def disarm(self) -> None: ...
    async def takeoff(self, altitude_m: float) -> None: ...
    async def hold(self) -> None: ...
    async def land(self, wait: bool = True) -> None: ...
    async def set_mode(self, mode: Mode) -> None: ...


class Offboard(Protocol):
    def session(self, initial: Setpoint) -> contextlib.AbstractAsyncContextManager: ...
    def send_setpoint(self, sp: Setpoint) -> None: ...


class Telemetry(Protocol):
    state: VehicleState

    def yaw_rad(self) -> float: ...
    def ticks(self) -> AsyncIterator[Sample]: ...


class Param(Protocol):
    async def get(self, name: str) -> float: ...
    async def set(self, name: str, value: float) -> float: ...


class Vehicle(Protocol):
    """What the flight stages need."""

    sample_time_s: float
    action: Action
    offboard: Offboard
    telemetry: Telemetry
    param: Param
    warnings: list[str]

    async def connect(self, timeout_s: float = 10.0) -> None: ...
    async def await_round_trips(self, count: int, timeout_s: float) -> int: ...


# ---------------------------------------------------------------------- the parts

class _ActionPart:
    def __init__(self, v: "SessionVehicle"):
        self._v = v

    async def set_mode(self, mode: Mode, timeout_s: float = 5.0) -> None:
        """Switch mode; confirmed from HEARTBEAT/CURRENT_MODE (see ModeOp)."""
        v = self._v
        await v._run(v.session.set_mode(mode, v._now()), timeout_s)

    async def arm(self, ready_timeout_s: float | None = None) -> None:
        """Wait for the pre-arm checks (SYS_STATUS health bit), then arm (ArduPilot: in GUIDED,
        the mode its takeoff runs in; the dialect says). PX4 refuses arming with
        TEMPORARILY_REJECTED for a while after boot ("heading estimate not stable"), ArduPilot
        with FAILED until its EKF uses GPS: retried once a second within ``ready_timeout_s``
        (the dialect's by default: 20 s on PX4, 90 s on ArduPilot)."""
        v = self._v
        st = v.session.state
        dialect = v.session.dialect
        if ready_timeout_s is None:
            ready_timeout_s = dialect.arm_ready_timeout_s
        deadline = v._now() + ready_timeout_s
        try:
            await v._wait_until(lambda: st.prearm_ok is not False, ready_timeout_s, "pre-arm checks")
        except LinkLost:
            raise
        except VehicleError:
            raise VehicleError(f"the autopilot's pre-arm checks did not pass within {ready_timeout_s:g} s "
                               f"({st.last_text() or 'no reason given'})") from None
        if dialect.arm_mode is not None:
            await self.set_mode(dialect.arm_mode)
        while True:
            try:
                await v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm")
                break
            except CommandRefused as exc:
                if exc.result not in dialect.arm_retry_results or v._now() + 1.0 > deadline:
                    raise
                await v._sleep(1.0)
        await v._wait_until(lambda: st.armed, 5.0, "armed in HEARTBEAT")

    async def disarm(self) -> None:
        await self._v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, what="disarm")

    async def takeoff(self, altitude_m: float, timeout_s: float = 60.0) -> None:
        """Take off to ``altitude_m`` above home and wait until the autopilot holds there (PX4:
        in Hold; ArduPilot: still in GUIDED, the climb done; the dialect says)."""
        v = self._v
        st = v.session.state
        dialect = v.session.dialect
        seen = st.home_seen
        await v.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, what="home position")
        await v._wait_until(lambda: st.home_seen > seen, 5.0, "HOME_POSITION")
        await v.command(M.MAV_CMD_NAV_TAKEOFF, *dialect.takeoff_params(altitude_m, st.home_alt_m), what="takeoff")
        await v._wait_until(lambda: dialect.took_off(st, altitude_m), timeout_s,
                            f"takeoff to {altitude_m} m and {dialect.hover_name}")

    async def hold(self) -> None:
        await self.set_mode(Mode.HOLD)

    async def land(self, wait: bool = True, timeout_s: float = 120.0) -> None:
        v = self._v
        await v.command(M.MAV_CMD_NAV_LAND, what="land")
        if wait:
            await v._wait_until(lambda: not v.session.state.armed, timeout_s, "landing and disarm")


class _ParamPart:
    def __init__(self, v: "SessionVehicle"):
        self._v = v

    async def get(self, name: str) -> float:
        """Read a parameter: resent until answered, within the session's retries (sized to the link)."""
        v = self._v
        op = v.session.get_param(name, v._now())
        return await v._run(op, op.timeout_s)

    async def set(self, name: str, value: float) -> float:
        """Set a parameter (its type learned from the autopilot) and confirm from the echo."""
        v = self._v
        if name not in v.session.state.param_types:
            await self.get(name)
        op = v.session.set_param(name, value, v._now())
        return await v._run(op, op.timeout_s)


class _OffboardPart:
    def __init__(self, v: "SessionVehicle"):
        self._v = v

    def send_setpoint(self, sp: Setpoint) -> None:
        """Send now and keep streaming it until replaced (only inside :meth:`session`)."""
        v = self._v
        v.session.send_setpoint(sp)
        v._send_output()
        if v._position_rx is not None:  # first setpoint after this LOCAL_POSITION_NED
            v.latencies_s.append(time.perf_counter() - v._position_rx)
            v._after_tick(v._position_rx)
            v._position_rx = None

    @contextlib.asynccontextmanager
    async def session(self, initial: Setpoint):
        """Pre-stream ``initial`` (>= 20 Hz for >= 1 s), switch to OFFBOARD, yield; on exit ask
        for Hold (the stream goes on until Hold is confirmed) and stop streaming."""
        v = self._v
        v.session.start_stream(initial)
        v._flush()
        try:
            await v._wait_until(v.session.prestream_ok, 10.0, "a 1 s setpoint pre-stream")
            await v.action.set_mode(Mode.OFFBOARD)
            yield self
        finally:
            if v.session.lost is None:
                with contextlib.suppress(VehicleError):
                    await v.action.set_mode(Mode.HOLD)
            v.session.stop_stream()


class _TelemetryPart:
    def __init__(self, v: "SessionVehicle"):
        self._v = v
        self.state = v.session.state

    def yaw_rad(self) -> float:
        yaw = self.state.attitude_rpy[2]
        return yaw if yaw == yaw else 0.0

    async def ticks(self) -> AsyncIterator[Sample]:
        """One Sample per Ts of vehicle time, driven by LOCAL_POSITION_NED arrivals: the first
        position at or after each grid point. Grid points the companion missed (it was late, or
        telemetry was lost) come first, interpolated from the autopilot's own samples and marked
        ``filled``. Raises LinkLost when the watchdog fires."""
        v, st = self._v, self.state
        ts = v.sample_time_s
        await v._wait_until(lambda: st.n_positions > 0, 5.0, "telemetry")
        phase = grid_phase([h.t_meas_s for h in st.history], ts)
        k = math.floor((st.t_s - phase) / ts + 1e-6)
        while True:
            n_seen = st.n_positions
            await v._wait_until(lambda: st.n_positions > n_seen and st.t_s >= (k + 1) * ts + phase - 1e-6, 2.0,
                                "the next control tick", on_position=True)
            k_now = max(k + 1, math.floor((st.t_s - phase) / ts + 1e-6))
            for j in range(k + 1, k_now):
                yield filled_tick(st.history, j * ts + phase)
            k = k_now
            yield Sample.of(st, k * ts + phase)


def grid_phase(times_s, ts: float) -> float:
    """Where the tick grid starts within Ts (s, vehicle time): the grid's points ``k Ts + phase``
    lie halfway between the autopilot's positions, so a position timed up to half its interval
    early or late still falls in its own tick (PX4 schedules a stream at a fixed rate but sends
    and stamps it up to a few ms either way). ``times_s``: recent LOCAL_POSITION_NED times (s),
    oldest first; their interval (the median spacing, rounded to Ts or a whole fraction of it)
    and their mean phase within it (circular) place the grid. With one position or none, the
    grid starts on a multiple of Ts."""
    t = list(times_s)[-9:]
    gaps = sorted(b - a for a, b in zip(t, t[1:]) if b > a)
    if not gaps:
        return 0.0
    interval = ts / max(1, round(ts / gaps[len(gaps) // 2]))  # Ts or a whole fraction of it
    w = 2.0 * math.pi / interval
    c = sum(math.cos(w * x) for x in t)
    s = sum(math.sin(w * x) for x in t)
    mean = (math.atan2(s, c) / w) % interval  # the positions' phase within their interval
    return (mean + 0.5 * interval) % ts


def filled_tick(history, t_grid: float) -> Sample:
    """The missed tick at ``t_grid`` from the autopilot's samples around it (``history``: the
    Samples of recent LOCAL_POSITION_NEDs, oldest first)."""
    before = next((h for h in reversed(history) if h.t_meas_s <= t_grid + 1e-9), history[0])
    after = next((h for h in history if h.t_meas_s >= t_grid - 1e-9), history[-1])
    return Sample.interpolated(before, after, t_grid)


# ---------------------------------------------------------------------- the shared implementation

class SessionVehicle:
    """The Vehicle over a :class:`Px4Session`; adapters supply the clock and the waiting."""

    description = "vehicle"
    link_bytes_per_s: float | None = None  # the link's byte budget (a serial line's baud / 10), None: not limited
    realtime = False  # True when the autopilot's clock runs whether or not the companion computes

    def __init__(self, *, payload_vector: str | None = "PAYLOAD", sample_time_s: float,
                 watchdog_s: float = 0.5, command_retry_s: float = 0.5, own: tuple[int, int] = COMPANION_IDS,
                 signing_key: bytes | None = None, provision_signing: bool = False, imu_swing: bool | None = None):
        self.sample_time_s = sample_time_s
        self.imu_swing = imu_swing  # the swing is estimated from the IMU (None: when there is no payload sensor)
        self.signing_key = signing_key  # MAVLink 2 signing: sign everything, accept only signed frames
        self.provision_signing = provision_signing  # give the key to an autopilot that has none
        self.session = Px4Session(own=own, payload_vector=payload_vector, sample_time_s=sample_time_s,
                                  watchdog_s=watchdog_s, command_retry_s=command_retry_s)
        self.session.description = self.description
        self.action = _ActionPart(self)
        self.param = _ParamPart(self)
        self.offboard = _OffboardPart(self)
        self.telemetry = _TelemetryPart(self)
        self.warnings: list[str] = []
        self.stale_dropped = 0  # messages the link queued before the vehicle listened, dropped at its start
        self.on_link_lost: Callable[[str], None] | None = None
        self._lost_reported = False
        self._failure: BaseException | None = None  # a background task's crash, raised as itself
        self._position_rx: float | None = None
        self.loop_monitor = None  # swingdamp.loop_monitor.LoopMonitor, when the mission runs one
        # wall seconds from a LOCAL_POSITION_NED's arrival to the next setpoint sent by a stage
        self.latencies_s: collections.deque[float] = collections.deque(maxlen=100_000)

    @property
    def state(self) -> VehicleState:
        return self.session.state

    # adapter primitives ------------------------------------------------
    def _now(self) -> float:
        raise NotImplementedError

    async def _wait_until(self, predicate, timeout_s: float, what: str, allow_lost: bool = False,
                          on_position: bool = False):
        """Until ``predicate()`` holds; ``on_position``: it can only change with a LOCAL_POSITION_NED
        (an adapter may re-check it on those alone)."""
        raise NotImplementedError

    def _flush(self) -> None:
        raise NotImplementedError

    def _send_output(self) -> None:
        """Send what the session has queued now (a setpoint just set); an adapter whose timers run
        elsewhere may skip them here."""
        self._flush()

    def _after_tick(self, position_rx: float) -> None:
        """A tick's setpoint is sent (``position_rx``: when its LOCAL_POSITION_NED arrived,
        perf_counter s); an adapter may rest until the next tick is due."""

    @property
    def codec(self) -> MavlinkCodec:
        """The companion's own codec (signs what it sends, checks what it receives)."""
        raise NotImplementedError

    # shared -------------------------------------------------------------
    def _check(self, allow_lost: bool = False) -> None:
        if self._failure is not None:
            raise self._failure
        if self.session.lost is not None and not self._lost_reported:
            self._lost_reported = True
            if self.on_link_lost is not None:
                self.on_link_lost(self.session.lost)
        if not allow_lost:
            self.session.check()

    async def _sleep(self, seconds: float) -> None:
        end = self._now() + seconds
        await self._wait_until(lambda: self._now() >= end, seconds + 1.0, f"{seconds:g} s")

    async def _run(self, op: Operation, timeout_s: float):
        self._flush()
        await self._wait_until(lambda: op.done, timeout_s, f"the answer to {op.what}")
        return op.result()

    async def heard_from_again(self, timeout_s: float = 5.0) -> bool:
        """After the link was lost: wait for a HEARTBEAT newer than now (True if one came)."""
        st, since = self.session.state, self._now()
        try:
            await self._wait_until(lambda: st.heartbeat_at > since, timeout_s, "the autopilot", allow_lost=True)
        except VehicleError:
            return False
        return True

    async def await_round_trips(self, count: int, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` (the adapter's clock) until the session holds ``count``
        TIMESYNC round trips; returns how many it holds."""
        samples, end = self.session.rtt_samples, self._now() + timeout_s
        await self._wait_until(lambda: len(samples) >= count or self._now() >= end, timeout_s + 1.0,
                               "TIMESYNC round trips")
        return len(samples)

    async def command(self, command: int, *params: float, what: str | None = None, timeout_s: float = 5.0) -> int:
        """COMMAND_LONG with retries; returns MAV_RESULT_ACCEPTED or raises CommandRefused."""
        return await self._run(self.session.command(command, *params, now=self._now(), what=what), timeout_s)

    async def connect(self, timeout_s: float = 10.0) -> None:
        """Wait for the autopilot's heartbeat, then request the streams the flights need. A
        refused stream is a warning unless the flights cannot do without it."""
        st = self.session.state
        codec = self.codec
        # what the link carries (a serial radio's bytes per second), before anything is waited for
        budget = fit_streams(stream_requests(self.sample_time_s, st.payload_vector, self.imu_swing,
                                             payload_sysid=st.payload_sysid), self.link_bytes_per_s,
                             self.sample_time_s, signed=self.signing_key is not None)
        if not budget.fits:
            raise VehicleError(budget.explanation)
        if budget.changed:
            self.warnings.append(budget.explanation)
        if self.signing_key is not None:
            codec.sign(self.signing_key)
            codec.accept_unsigned(self.provision_signing)
        try:
            await self._wait_until(lambda: st.sysid is not None, timeout_s, "a heartbeat")
        except VehicleError:
            hint = " (with signing on: does the autopilot have this key?)" if self.signing_key is not None else ""
            raise NoHeartbeat(f"no autopilot heartbeat on {self.description} within {timeout_s:g} s "
                              f"(is PX4 or `swingdamp sim` running and sending there?){hint}") from None
        if self.signing_key is not None and self.provision_signing:
            if codec.signed_received == 0:  # the autopilot does not sign yet: give it the key
                self.session.setup_signing(self.signing_key, timestamp_now())
                self._flush()
                try:
                    await self._wait_until(lambda: codec.signed_received > 0, 5.0, "signed messages")
                except VehicleError:
                    raise VehicleError("the autopilot did not start signing after SETUP_SIGNING (it may hold "
                                       "another key, or not support signing)") from None
            codec.accept_unsigned(False)
        for req in budget.requests:
            name = M.mavlink_map[req.msg_id].msgname if req.msg_id in M.mavlink_map else str(req.msg_id)
            rate = f"at {1e6 / req.interval_us:g} Hz" if req.interval_us > 0 else "off"
            try:
                await self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, req.msg_id, req.interval_us,
                                   what=f"stream {name} {rate}")
            except CommandRefused as exc:
                if req.essential:
                    raise
                self.warnings.append(f"{exc}; flying on the autopilot's default rate")
        await self._wait_until(lambda: st.n_positions > 0, timeout_s, "LOCAL_POSITION_NED")
        await self._check_rates()

    async def _check_rates(self, window_s: float = 1.0) -> None:
        """What actually arrives, over ``window_s`` of vehicle time: below 1/Ts the ticks are
        filled from the autopilot's samples (a warning); nothing at all from the payload
        sensor the plan names is a refusal."""
        st = self.session.state
        t0, n0, p0 = st.t_s, st.n_positions, st.n_payload
        await self._wait_until(lambda: st.t_s >= t0 + window_s, 10.0, f"{window_s:g} s of telemetry")
        need = 1.0 / self.sample_time_s
        got = (st.n_positions - n0) / (st.t_s - t0)
        if got < 0.95 * need:
            self.warnings.append(f"LOCAL_POSITION_NED arrives at {got:.1f} Hz, below the {need:.1f} Hz of the "
                                 f"control ticks: missed ticks are filled from the autopilot's samples")
        if st.payload_vector is not None and st.n_payload == p0:
            raise VehicleError(f"no DEBUG_VECT {st.payload_vector!r} (the payload angles) within {window_s:g} s: "
                               f"check the payload sensor, or fly with --payload-angles none")
        if st.payload_sysid is not None and st.n_payload == p0:
            raise VehicleError(f"no GLOBAL_POSITION_INT from the payload's system {st.payload_sysid} within "
                               f"{window_s:g} s: check the payload's own GPS link, or fly with --payload-angles none")


# ---------------------------------------------------------------------- over a link (asyncio)

class LinkVehicle(SessionVehicle):
    """A PX4 autopilot on the other end of ``link``. Use ``async with``: the reader and the
    housekeeping run in one TaskGroup; a crash in either is raised as itself by the next wait."""

    realtime = True  # the autopilot's clock runs on without us: nothing heavy on this loop

    def __init__(self, link: Link, **kw):
        self.link = link
        self.link_bytes_per_s = link.bytes_per_s
        link.codec.decode_only(SESSION_MSG_IDS)  # frames the session never reads are skipped undecoded
        self.description = link.description
        super().__init__(own=(link.mav.srcSystem, link.mav.srcComponent), **kw)
        self._waiters: list[asyncio.Future] = []  # re-checked after every received batch
        self._position_waiters: list[asyncio.Future] = []  # re-checked after a batch with a position
        self._group: asyncio.TaskGroup | None = None
        self._tasks: list[asyncio.Task] = []
        self._position_held = 0.0  # how long the last LOCAL_POSITION_NED waited in a hold of the link, s
        self.early_positions = 0  # ticks whose position arrived during a hold (read in one batch with the rest)
        # the recent tick positions: (arrival perf_counter s, vehicle time s)
        self._delivery: collections.deque[tuple[float, float]] = collections.deque(maxlen=DELIVERY_WINDOW)
        self._housekept = -math.inf  # loop time of the timers' last run
        self._housekeeping_timer: asyncio.TimerHandle | None = None

    async def __aenter__(self) -> "LinkVehicle":
        # what the link queued before (from its opening to now: seconds of streams, thousands of
        # messages on a slow start) is stale, and in one batch it would stall the loop (measured:
        # 4238 messages, 30-87 ms of the loop on a small computer); the session hears it again
        self.stale_dropped = self.link.discard_queued()
        self.link.on_messages = self._on_messages  # handled as they are decoded, not through a queue
        self._group = asyncio.TaskGroup()
        await self._group.__aenter__()
        self._tasks = [self._group.create_task(self._guard(self._reader), name="mavlink-reader")]
        self._housekeep()
        return self

    async def __aexit__(self, et, exc, tb) -> None:
        if self._housekeeping_timer is not None:
            self._housekeeping_timer.cancel()
        for t in self._tasks:
            t.cancel()
        try:
            # the body's own exception is not handed to the group (it would come back wrapped
            # in an ExceptionGroup); the tasks' exceptions are recorded by _guard
            await self._group.__aexit__(None, None, None)
        finally:
            self.link.close()
            self._wake()
        if exc is None and self._failure is not None:
            raise self._failure

    async def _guard(self, task) -> None:
        try:
            await task()  # created here: a task cancelled before it starts leaves no coroutine behind
        except asyncio.CancelledError:
            raise
        except BaseException as exc:  # noqa: BLE001 - recorded and raised by the flight as itself
            self._failure = exc
            self._wake()

    def _now(self) -> float:
        return time.monotonic()

    @property
    def codec(self) -> MavlinkCodec:
        return self.link.codec

    def _wake(self, positions: bool = True) -> None:
        """Wake the waiters to re-check their predicates (``positions``: those waiting on a
        LOCAL_POSITION_NED too)."""
        waiters, self._waiters = self._waiters, []
        if positions:
            waiters += self._position_waiters
            self._position_waiters = []
        for f in waiters:
            if not f.done():
                f.set_result(None)

    def _flush(self) -> None:
        session, now = self.session, self._now()
        for msg in session.poll(now):
            self.link.send(msg)
        if session.awaiting_reply(now):
            self.link.resume_reads()  # the answer is read as it arrives (a round trip is timed by it)

    def _send_output(self) -> None:
        """What the session has queued (the tick's setpoint) without its timers: those run in
        :meth:`_housekeep` every 50 ms or so, not on every tick."""
        for msg in self.session.output(self._now()):
            self.link.send(msg)

    def _after_tick(self, position_rx: float) -> None:
        """Hold the link's reads until just after the next tick's position is due: until then
        nothing read changes what a stage does, and one wake-up reads the tick's position with
        everything the streams sent since this one (each message timed at its arrival) instead of
        one wake-up for those and another for the position. Not while an answer is awaited, nor
        once the link is lost.

        When it is due: the autopilot sends it on a fixed schedule, and the quickest delivery of
        the last DELIVERY_WINDOW ticks (each one's arrival plus the vehicle time to the next
        position, at the autopilot's clock rate) places that schedule on our clock; the hold ends
        after it by the 90th percentile of their delays behind it, within HOLD_OVERRUN_MIN_S ..
        HOLD_OVERRUN_MAX_S (what a tick may wait for its batch: the lateness this costs). A
        position later than that wakes the loop itself."""
        session, st = self.session, self.session.state
        rate = st.time_rate
        if self._position_held > 0.0:
            self.early_positions += 1
        t_pos = st.history[-1].t_meas_s if st.history else st.t_s  # this tick's position, vehicle s
        self._delivery.append((position_rx, t_pos))
        now = self._now()
        if session.lost is not None or session.awaiting_reply(now):
            return
        t_next = t_pos + self.sample_time_s
        # when each of the recent positions says the next one comes (relative times: an error in the
        # clock rate costs its share of a second, not of the whole flight)
        expect = sorted(rx + (t_next - t) / rate for rx, t in self._delivery)
        due = expect[0]  # perf_counter s, at the quickest delivery
        overrun = min(HOLD_OVERRUN_MAX_S, max(HOLD_OVERRUN_MIN_S, expect[(9 * (len(expect) - 1)) // 10] - due))
        until = now + (due + overrun - time.perf_counter())
        if until - now > HOLD_MIN_S:
            self.link.hold_reads(until)

    def _on_messages(self, msgs: list) -> None:
        """The messages of the datagrams read in one wake-up, as the link decodes them (in its
        receive callback)."""
        try:
            session, now = self.session, self._now()
            if self.loop_monitor is not None and self.loop_monitor.stalled():
                session.note_stall(now)  # what is read now waited for us, not for the link
            position = False
            for msg in msgs:
                held = getattr(msg, "held_s", 0.0)  # read after a hold: it arrived that much earlier
                if session.on_message(msg, now - held) == "LOCAL_POSITION_NED":
                    self._position_rx = getattr(msg, "rx_time", None)
                    self._position_held = held
                    position = True
            if now - self._housekept >= HOUSEKEEPING_S:  # _now() is the loop's clock (monotonic)
                self._housekeep()  # the timers too, in this wake-up rather than one of their own
            else:
                for msg in session.output(now):  # replies and the keep-alive
                    self.link.send(msg)
            self._wake(position)
        except Exception as exc:  # noqa: BLE001 - recorded and raised by the flight as itself
            self._failure = exc
            self._wake()

    async def _reader(self) -> None:
        """What the link queues (nothing while ``on_messages`` takes every batch) until it is
        closed: a closed link is raised to the flight."""
        link = self.link
        while True:
            msg = await link.recv()
            msgs = [msg]
            while (msg := link.recv_nowait()) is not None:
                msgs.append(msg)
            self._on_messages(msgs)

    def _housekeep(self) -> None:
        """The session's timers (HEARTBEAT, TIMESYNC, command and parameter retries, the watchdog)
        and what they queue. They run in the wake-up of a batch read HOUSEKEEPING_S after their
        last run (in flight, every other tick's), and by a timer of their own only when the link
        has been silent for HOUSEKEEPING_IDLE_S. A wake-up of their own every 50 ms cost about
        100 us of CPU each here (an asyncio pass, whatever it does): 3-5 % of the damping tick's.
        ``__aexit__`` cancels the timer."""
        loop = asyncio.get_running_loop()
        self._housekept = loop.time()
        if self._housekeeping_timer is not None:
            self._housekeeping_timer.cancel()
        self._housekeeping_timer = loop.call_at(self._housekept + HOUSEKEEPING_IDLE_S, self._housekeep_idle)
        self._flush()
        if self.session.lost is not None:
            self._wake()

    def _housekeep_idle(self) -> None:
        try:
            self._housekeep()
        except Exception as exc:  # noqa: BLE001 - recorded and raised by the flight as itself
            self._failure = exc
            self._wake()

    async def _wait_until(self, predicate, timeout_s: float, what: str, allow_lost: bool = False,
                          on_position: bool = False):
        """Wait (wall time) until ``predicate()`` holds, re-checked after every received batch
        (``on_position``: after every batch with a LOCAL_POSITION_NED) and every 0.1 s."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            self._check(allow_lost)
            value = predicate()
            if value:
                return value
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise VehicleError(f"timed out after {timeout_s:g} s waiting for {what}")
            fut = loop.create_future()
            waiters = self._position_waiters if on_position else self._waiters
            waiters.append(fut)
            timer = loop.call_later(min(remaining, 0.1), _resolve, fut)  # cheaper than wait_for
            try:
                await fut
            finally:
                timer.cancel()


def _resolve(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)
