"""Telemetry, status, events and the result over MQTT, and commands back (aiomqtt, any broker).

Topics under ``swingdamp/<vehicle_id>/``:

- ``telemetry``: JSON at ``telemetry_hz`` of vehicle time (default 10 Hz):
  ``{"t_s", "stage", "step", "steps", "mode", "v_mps": [N, E], "v_sp_mps": [N, E],
  "theta_deg": [N, E], "seq"}`` (velocities in NED m/s, the step reference as the setpoint).
- ``status`` (retained): ``online``, then each stage as it starts (``connecting``,
  ``identification``, ``fitting``, ``damping``, ``damping LQR``, ... ``report``), then the final
  status (``ok``, ``degraded: ...``, ``failed: ...``); ``offline`` when the companion leaves,
  and as the broker's last will when it dies.
- ``events``: JSON ``{"t_wall", "kind", "text"}``: what the companion says (arming, takeoff,
  landing), mode changes, refusals, failures, commands taken or refused.
- ``result`` (retained): the mission's JSON summary.
- ``cmd`` (in): ``abort`` (hold, then land), ``pause`` / ``resume`` (the step schedule); plain
  text or ``{"command": "abort"}``.

The flight never waits on the broker: each publication is put on a bounded queue without
waiting (a full queue drops it, and drops are counted) and one task drains it. A broker that is
down at the start or goes away mid-flight costs a warning; the task reconnects with backoff
(0.5 s doubling to 10 s) and goes on from the queue. The URL parsing and message encoding are
plain functions (tested on values); the client lives in :class:`MqttBridge`.
"""

from __future__ import annotations

import asyncio
import json
import math
import ssl
import time
import urllib.parse
from dataclasses import dataclass, replace
from typing import Callable

TOPIC_ROOT = "swingdamp"
COMMANDS = ("abort", "pause", "resume")


class MqttUrlError(ValueError):
    """A broker URL that cannot be used (one line for the user)."""


@dataclass(frozen=True)
class MqttSettings:
    host: str
    port: int = 1883
    username: str | None = None
    password: str | None = None
    tls: bool = False
    ca_file: str | None = None  # trust this CA (PEM) instead of the system's
    tls_insecure: bool = False  # do not check the broker's host name (self-signed test brokers)
    vehicle_id: str = "1"
    telemetry_hz: float = 10.0
    queue_size: int = 2000
    client_id: str | None = None

    @property
    def prefix(self) -> str:
        return f"{TOPIC_ROOT}/{self.vehicle_id}"

    def redacted_url(self) -> str:
        who = f"{self.username}:***@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{who}{self.host}:{self.port}"


def parse_mqtt_url(url: str, **options) -> MqttSettings:
    """``mqtt://[user:pass@]host[:port]`` (1883) or ``mqtts://...`` (TLS, 8883) -> settings;
    ``options`` are further :class:`MqttSettings` fields (vehicle_id, telemetry_hz, ...)."""
    u = urllib.parse.urlsplit(url)
    if u.scheme not in ("mqtt", "mqtts"):
        raise MqttUrlError(f"{url!r}: expected mqtt://[user:pass@]host[:port] or mqtts://...")
    if not u.hostname:
        raise MqttUrlError(f"{url!r}: no broker host")
    try:
        port = u.port
    except ValueError:
        raise MqttUrlError(f"{url!r}: the port is not a number from 1 to 65535") from None
    if u.path not in ("", "/") or u.query or u.fragment:
        raise MqttUrlError(f"{url!r}: a broker URL has no path or query")
    tls = u.scheme == "mqtts"
    s = MqttSettings(host=u.hostname, port=port or (8883 if tls else 1883),
                     username=urllib.parse.unquote(u.username) if u.username else None,
                     password=urllib.parse.unquote(u.password) if u.password else None, tls=tls)
    s = replace(s, **options)
    if not (s.telemetry_hz > 0 and math.isfinite(s.telemetry_hz)):
        raise MqttUrlError(f"telemetry rate {s.telemetry_hz!r} Hz: must be above 0")
    if not s.vehicle_id or any(c in s.vehicle_id for c in "/+#"):
        raise MqttUrlError(f"vehicle id {s.vehicle_id!r}: must be non-empty, without '/', '+' or '#'")
    return s


def parse_command(payload: bytes) -> str | None:
    """The command a ``cmd`` message carries (``abort``, ``pause``, ``resume``), or None."""
    try:
        text = payload.decode("utf-8").strip()
    except UnicodeDecodeError:
        return None
    if text.startswith("{"):
        try:
            text = str(json.loads(text).get("command", ""))
        except (json.JSONDecodeError, AttributeError):
            return None
    text = text.lower()
    return text if text in COMMANDS else None


def event_kind(text: str) -> str:
    """The kind of a line the companion says: ``failure``, ``warning`` or ``info``."""
    low = text.lower()
    return ("failure" if any(w in low for w in ("fail", "refus", "denied", "lost", "abort", "safety"))
            else "warning" if low.startswith("warning") else "info")


def telemetry_payload(p, seq: int) -> bytes:
    """One telemetry message from a :class:`swingdamp.flights.common.Progress` (strict JSON)."""
    clean = lambda x: round(float(x), 4) if math.isfinite(x) else None
    return json.dumps({"seq": seq, "t_s": round(p.t_s, 3), "stage": p.stage, "step": p.step, "steps": p.steps,
                       "mode": p.mode, "v_mps": [clean(x) for x in p.velocity], "v_sp_mps": [clean(x) for x in p.v_sp],
                       "theta_deg": [clean(x) for x in p.swing_deg]}).encode()


class MqttBridge:
    """Publishes a mission over MQTT and hands the ``cmd`` topic's commands to it.

    ``abort`` is a :class:`swingdamp.flights.common.AbortRequest`, ``pause`` an Event (set =
    the schedule is paused). Use as ``async with MqttBridge(...) as bridge`` around the mission,
    and pass ``bridge.say``, ``bridge.progress``, ``bridge.stage`` along with the console's."""

    BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0, 10.0)
    FLUSH_S = 3.0  # at the end, how long the queue may take to reach the broker
    CLOSE_S = 2.0  # then how long the client may take to say goodbye before it is cancelled again

    def __init__(self, settings: MqttSettings, abort=None, pause: asyncio.Event | None = None,
                 warn: Callable[[str], None] = lambda m: None):
        self.settings = settings
        self.abort, self.pause = abort, pause
        self.warn = warn
        self.dropped = 0  # messages the full queue refused
        self.published = 0
        self.connects = 0
        self.commands: list[str] = []
        self.connected = False
        self._queue: asyncio.Queue | None = None
        self._task: asyncio.Task | None = None
        self._next_t = -math.inf
        self._seq = 0
        self._stage = None
        self._mode = None
        self._down_since: float | None = None

    # ---------------------------------------------------------------- publishing (never waits)

    def _put(self, suffix: str, payload: bytes | str, retain: bool = False, qos: int = 0) -> None:
        if self._queue is None:
            return
        try:
            self._queue.put_nowait((f"{self.settings.prefix}/{suffix}", payload, retain, qos))
        except asyncio.QueueFull:
            self.dropped += 1

    def progress(self, p) -> None:
        """A telemetry sample at the configured rate (vehicle time); stage and mode changes."""
        if p.stage != self._stage:
            self._stage = p.stage
            self._put("status", p.stage, retain=True, qos=1)
        if p.mode and p.mode != self._mode:
            if self._mode is not None:
                self.event("mode", f"the autopilot is in {p.mode}")
            self._mode = p.mode
        period = 1.0 / self.settings.telemetry_hz
        if p.t_s < self._next_t - 1e-9:
            return
        # due times on a fixed grid: ticks every Ts still give telemetry_hz on average
        self._next_t = max(self._next_t + period, p.t_s)
        self._seq += 1
        self._put("telemetry", telemetry_payload(p, self._seq))

    def stage(self, name: str) -> None:
        self._stage = name
        self._put("status", name, retain=True, qos=1)

    def event(self, kind: str, text: str) -> None:
        self._put("events", json.dumps({"t_wall": round(time.time(), 3), "kind": kind, "text": text}), qos=1)

    def say(self, text: str) -> None:
        self.event(event_kind(text), text)

    def link_lost(self, reason: str) -> None:
        self.event("failure", f"link lost: {reason}; stopped commanding, asked for Hold")

    def result(self, summary: dict) -> None:
        self._put("result", json.dumps(summary, default=str), retain=True, qos=1)

    # ---------------------------------------------------------------- the client task

    async def __aenter__(self) -> "MqttBridge":
        self._queue = asyncio.Queue(maxsize=self.settings.queue_size)
        self._put("status", "online", retain=True, qos=1)
        self._task = asyncio.create_task(self._run(), name="mqtt")
        return self

    async def __aexit__(self, *exc) -> None:
        self._put("status", "offline", retain=True, qos=1)
        deadline = time.monotonic() + self.FLUSH_S  # the last messages (the result) get their chance
        while self._queue.qsize() and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        if self._queue.qsize():
            self.dropped += self._queue.qsize()
            self.warn(f"MQTT: {self._queue.qsize()} messages not delivered (the broker was away at the end)")
        # aiomqtt's Client.__aexit__ (2.5) waits without a timeout for the broker to answer the
        # DISCONNECT; over TLS that answer was seen never to come (the run ended, its process did
        # not). The cancellation that brought it there is spent, so it is cancelled once more.
        for _ in range(2):
            self._task.cancel()
            done, _pending = await asyncio.wait({self._task}, timeout=self.CLOSE_S)
            if done:
                break
        else:
            self.warn(f"MQTT: the client did not close within {2 * self.CLOSE_S:g} s; left behind")
            return
        if not self._task.cancelled() and self._task.exception() is not None:
            raise self._task.exception()  # a crash of the client task is the run's, as before

    def _client(self):
        import aiomqtt

        s = self.settings
        tls = None
        if s.tls:
            tls = ssl.create_default_context(cafile=s.ca_file) if s.ca_file else ssl.create_default_context()
            if s.tls_insecure:
                tls.check_hostname = False
        will = aiomqtt.Will(f"{s.prefix}/status", "offline", qos=1, retain=True)
        return aiomqtt.Client(s.host, s.port, username=s.username, password=s.password, identifier=s.client_id,
                              will=will, tls_context=tls, timeout=5.0, keepalive=10)

    async def _run(self) -> None:
        import aiomqtt

        attempt = 0
        while True:
            try:
                async with self._client() as client:
                    self.connected, attempt = True, 0
                    self.connects += 1
                    if self._down_since is not None:
                        self.warn(f"MQTT: reconnected to {self.settings.redacted_url()} after "
                                  f"{time.monotonic() - self._down_since:.1f} s ({self.dropped} messages dropped "
                                  f"so far)")
                        self._down_since = None
                    await client.subscribe(f"{self.settings.prefix}/cmd", qos=1)
                    async with asyncio.TaskGroup() as tg:
                        tg.create_task(self._publish(client))
                        tg.create_task(self._listen(client))
            except* (aiomqtt.MqttError, OSError) as group:
                self.connected = False
                if self._down_since is None:
                    self._down_since = time.monotonic()
                    self.warn(f"MQTT: broker {self.settings.redacted_url()} unreachable ({group.exceptions[0]}); "
                              f"the flight goes on, reconnecting in the background")
            await asyncio.sleep(self.BACKOFF_S[min(attempt, len(self.BACKOFF_S) - 1)])
            attempt += 1

    async def _publish(self, client) -> None:
        pending = None
        try:
            while True:
                pending = await self._queue.get()
                topic, payload, retain, qos = pending
                await client.publish(topic, payload, qos=qos, retain=retain)
                self.published += 1
                pending = None
        finally:
            if pending is not None:  # not sent: first in line after the reconnect
                self._requeue(pending)

    def _requeue(self, item) -> None:
        items = [item]
        while not self._queue.empty():
            items.append(self._queue.get_nowait())
        for it in items[: self.settings.queue_size]:
            self._queue.put_nowait(it)
        self.dropped += max(0, len(items) - self.settings.queue_size)

    async def _listen(self, client) -> None:
        async for message in client.messages:
            cmd = parse_command(bytes(message.payload or b""))
            if cmd is None:
                self.event("refused", f"unknown command {bytes(message.payload or b'')[:40]!r} (expected one of "
                                      f"{', '.join(COMMANDS)})")
                continue
            self.commands.append(cmd)
            self._take(cmd)

    def _take(self, cmd: str) -> None:
        if cmd == "abort":
            if self.abort is not None:
                self.abort.request("aborted over MQTT")
            self.event("command", "abort: holding, then landing")
            self.warn("MQTT: abort received: holding, then landing")
        elif cmd == "pause":
            if self.pause is not None:
                self.pause.set()
            self.event("command", "pause: the step schedule holds (hover)")
            self.warn("MQTT: pause: the step schedule holds (hover)")
        elif cmd == "resume":
            if self.pause is not None:
                self.pause.clear()
            self.event("command", "resume: the step schedule goes on")
            self.warn("MQTT: resume: the step schedule goes on")
