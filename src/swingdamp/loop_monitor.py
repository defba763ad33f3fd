"""The companion's own real-time health, per stage: how long its event loop was unavailable, how
late its control ticks were (wall time from the LOCAL_POSITION_NED that starts a tick to the
setpoint sent for it), and its CPU time per tick.

The loop's unavailability is timed at its selector (:class:`_TimedSelector`, put in front of the
running loop's own): every pass of the loop, the time it ran callbacks without polling its
sockets (a computation on the loop) and how late its poll came back after the next timer was due
(the process not scheduled: a busy or confined machine). That costs two clock reads per pass and
no wake-up of its own; a timer that samples the lag every 10 ms (the fallback on a loop without a
selector, e.g. the Windows proactor) woke the process 100 times a second, about a tenth of the
companion's CPU on a slow computer.

:class:`StageFigures` is plain numbers (tested on plain values); :class:`LoopMonitor` is the
asyncio edge that samples the loop. PX4 declares offboard lost after COM_OF_LOSS_T (1.0 s) of
silence; a stall of the loop is what would cause it, so every run reports its longest one.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field

import numpy as np

LAG_PERIOD_S = 0.01  # the fallback timer's period: stalls shorter than this can go unseen
STALL_S = 0.02  # a wake-up later than this is a stall of ours (the session drops RTT samples across it)
LAG_FLOOR_S = 0.001  # a pass's lag at or under this is the poll's own millisecond rounding, not kept


async def yield_to_loop() -> None:
    """Let the loop's other callbacks (the link's reader, the keep-alive, the monitor's timer) run
    between the pieces of a hand-over (between stages, between two controllers' flights): a
    coroutine step that closes a log, writes summary.json or a sidecar and starts the next part
    at once took 20-48 ms on the slow machine (PYTHONASYNCIODEBUG=1 with benchmarks/realtime.py),
    the loop's longest stalls."""
    await asyncio.sleep(0)


@dataclass
class StageFigures:
    """One stage's figures. Lags and lateness in wall seconds; CPU in process seconds; ``ticks``
    counts Ts of vehicle time flown in the stage."""

    name: str
    lags_s: list[float] = field(default_factory=list)
    lateness_s: list[float] = field(default_factory=list)
    cpu_s: float = 0.0
    ticks: float = 0.0
    wall_s: float = 0.0

    def as_dict(self, ts: float) -> dict:
        """``stall_max_ms`` (the longest wake-up lag), ``lateness_p999_ms``, ``cpu_us_per_tick``
        and ``cpu_pct_1x`` (CPU per tick over Ts: the share of one core the stage needs at 1x)."""
        lag = max(self.lags_s, default=math.nan)
        late = float(np.percentile(self.lateness_s, 99.9)) if self.lateness_s else math.nan
        per_tick = self.cpu_s / self.ticks if self.ticks > 0 else math.nan
        return {"stall_max_ms": lag * 1e3, "lateness_p999_ms": late * 1e3, "lateness_max_ms":
                max(self.lateness_s, default=math.nan) * 1e3, "cpu_us_per_tick": per_tick * 1e6,
                "cpu_pct_1x": per_tick / ts * 100.0, "ticks": round(self.ticks), "wall_s": self.wall_s}


class LoopMonitor:
    """Measures the event loop's lag (when ``sample_lag``: over a real link; in lockstep the wall
    clock means nothing and only CPU is counted) at the running loop's selector, or with a timer
    every ``LAG_PERIOD_S`` where the loop has none, and splits the figures by stage. ``lateness``
    is the vehicle's deque of tick latencies (wall s), read as it grows; ``vehicle_time`` returns
    the vehicle's clock (s); ``on_stall(lag_s)`` hears every stall."""

    def __init__(self, ts: float, vehicle_time=lambda: math.nan, lateness=None, sample_lag: bool = True,
                 on_stall=lambda lag_s: None):
        self.ts = ts
        self.vehicle_time = vehicle_time
        self.lateness = lateness
        self.sample_lag = sample_lag
        self.on_stall = on_stall
        self.stages: list[StageFigures] = []
        self._timer: asyncio.TimerHandle | None = None
        self._selector: _TimedSelector | None = None
        self._due = 0.0
        self._cpu0 = self._t0 = self._wall0 = 0.0
        self._late_seen = 0
        self.stalls = 0
        self.worst: list[tuple[float, str, float, float]] = []  # the longest stalls: (lag s, stage, vehicle time s, CPU s)
        self.last_beat = time.perf_counter()  # when the loop last polled (or the fallback timer ran)
        self.last_cpu = time.thread_time()  # the loop thread's CPU time at its last poll's return, s
        self._wait_lag = 0.0  # how long what the loop's last poll returned may have waited for us, s

    def stalled(self) -> bool:
        """The loop was unavailable for longer than a stall just before, or is now: whatever is read
        now waited for us, not for the link."""
        if not self.sample_lag:
            return False
        if self._selector is not None:
            return self._wait_lag > STALL_S or time.perf_counter() - self.last_beat > STALL_S
        return time.perf_counter() - self.last_beat > LAG_PERIOD_S + STALL_S

    def stage(self, name: str) -> None:
        """Close the current stage and open ``name``."""
        self._close()
        self.stages.append(StageFigures(name, lags_s=[0.0] if self.sample_lag else []))
        self._cpu0, self._t0, self._wall0 = time.process_time(), self.vehicle_time(), time.perf_counter()

    def _close(self) -> None:
        if not self.stages:
            return
        cur = self.stages[-1]
        cur.cpu_s += time.process_time() - self._cpu0
        cur.wall_s += time.perf_counter() - self._wall0
        dt = self.vehicle_time() - self._t0
        cur.ticks += dt / self.ts if math.isfinite(dt) and dt > 0 else 0.0
        if self.lateness is not None:
            new = list(self.lateness)[self._late_seen:] if len(self.lateness) > self._late_seen else []
            cur.lateness_s.extend(new)
            self._late_seen = len(self.lateness)
        self._cpu0, self._t0, self._wall0 = time.process_time(), self.vehicle_time(), time.perf_counter()

    async def __aenter__(self) -> "LoopMonitor":
        loop = asyncio.get_running_loop()
        if loop.get_debug():  # PYTHONASYNCIODEBUG=1: asyncio names every callback that stalls us
            loop.slow_callback_duration = STALL_S
        if self.sample_lag:
            self._loop = loop
            self.last_beat = time.perf_counter()
            inner = getattr(loop, "_selector", None)  # asyncio's selector loops keep it there (CPython 3.4-3.13)
            if callable(getattr(inner, "select", None)) and not isinstance(inner, _TimedSelector):
                self._selector = _TimedSelector(inner, self)
                loop._selector = self._selector
            else:
                self._due = loop.time() + LAG_PERIOD_S
                self._timer = loop.call_at(self._due, self._beat)
        return self

    async def __aexit__(self, *exc) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if self._selector is not None:
            self._loop._selector = self._selector.inner
            self._selector = None
        self._close()

    def _lag(self, lag: float, cpu: float = math.nan) -> None:
        """One measured unavailability of the loop, s; ``cpu``: the loop thread's CPU in that pass
        (its callbacks and its poll, s): about the stall's length when the loop computed, much
        less when the machine did not run it (another process, a CPU quota)."""
        if lag <= LAG_FLOOR_S:
            return
        if self.stages:
            self.stages[-1].lags_s.append(lag)
        if lag > STALL_S:
            self.stalls += 1
            self.worst = sorted(self.worst + [(lag, self.stages[-1].name if self.stages else "",
                                               self.vehicle_time(), cpu)], reverse=True)[:5]
            self.on_stall(lag)

    def _beat(self) -> None:
        """The fallback timer's callback (a plain timer, no task): how late it runs is the loop's
        lag; it re-arms itself LAG_PERIOD_S later."""
        loop = self._loop
        now = loop.time()
        lag = now - self._due
        self.last_beat = time.perf_counter()
        self._due = now + LAG_PERIOD_S
        self._timer = loop.call_at(self._due, self._beat)
        self._lag(lag)

    def summary(self) -> dict:
        """Per stage (in order; a stage entered twice is merged) and ``overall``."""
        self._close()
        merged: dict[str, StageFigures] = {}
        for s in self.stages:
            m = merged.setdefault(s.name, StageFigures(s.name))
            m.lags_s += s.lags_s
            m.lateness_s += s.lateness_s
            m.cpu_s += s.cpu_s
            m.ticks += s.ticks
            m.wall_s += s.wall_s
        total = StageFigures("overall")
        for m in merged.values():
            total.lags_s += m.lags_s
            total.lateness_s += m.lateness_s
            total.cpu_s += m.cpu_s
            total.ticks += m.ticks
            total.wall_s += m.wall_s
        out = {name: m.as_dict(self.ts) for name, m in merged.items()}
        out["overall"] = total.as_dict(self.ts)
        out["overall"].update(lag_sampled=self.sample_lag, stalls=self.stalls,
                              worst_stalls=[{"ms": lag * 1e3, "stage": st, "t_s": t,
                                             "cpu_ms": cpu * 1e3 if math.isfinite(cpu) else None}
                                            for lag, st, t, cpu in self.worst])
        return out


def format_loop_line(summary: dict) -> str:
    """The final line: ``loop stall max ms: X`` with the tick lateness and the damping's CPU."""
    o = summary.get("overall", {})
    parts = [f"loop stall max ms: {_fmt(o.get('stall_max_ms'))}",
             f"tick lateness p99.9 {_fmt(o.get('lateness_p999_ms'))} ms"]
    d = summary.get("damping")
    if d is not None:
        parts.append(f"damping CPU {_fmt(d.get('cpu_us_per_tick'), 0)} us/tick ({_fmt(d.get('cpu_pct_1x'))} % of "
                     f"a core at 1x)")
    return ", ".join(parts)


def _fmt(x, digits: int = 1) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


class _TimedSelector:
    """The running loop's selector with each poll timed (everything else is the selector's own).

    A pass of the loop is callbacks, then a poll. The callbacks' run (from the last poll's return
    to this poll) is time in which nothing the loop waits for could be served; a poll that comes
    back later than the timeout the loop gave it (its next timer) is time the process was not
    running. The larger of the two is the pass's lag. What a poll returns at once after a long run
    of callbacks waited for them (:meth:`LoopMonitor.stalled`)."""

    def __init__(self, inner, monitor: LoopMonitor):
        self.inner = inner
        self._monitor = monitor

    def select(self, timeout=None):
        mon = self._monitor
        t0 = time.perf_counter()
        ran = t0 - mon.last_beat
        events = self.inner.select(timeout)
        t1 = time.perf_counter()
        mon.last_beat = t1
        waited = t1 - t0
        late = waited - timeout if timeout is not None and timeout > 0 else 0.0
        mon._wait_lag = max(late, ran if waited < LAG_FLOOR_S else 0.0)
        lag = ran if ran > late else late
        cpu = time.thread_time()
        if lag > LAG_FLOOR_S:
            mon._lag(lag, cpu - mon.last_cpu)
        mon.last_cpu = cpu
        return events

    def __getattr__(self, name):
        return getattr(self.inner, name)
