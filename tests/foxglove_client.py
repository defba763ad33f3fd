"""A Foxglove WebSocket client for the tests and the benchmark (``websockets``; subprotocol
``foxglove.sdk.v1``, the SDK's name for the ``foxglove.websocket.v1`` wire format, either offered):
takes the server's ``serverInfo`` and ``advertise``, subscribes to
every advertised channel, and keeps each message as (topic, log time ns, payload). ``stall``:
subscribes, then never reads again (its socket's buffers fill; the server must drop for it)."""

from __future__ import annotations

import json
import struct
import threading
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 0x01


class FoxgloveClient:
    def __init__(self, url: str, topics: set[str], stall: bool = False):
        self.url, self.topics, self.stall = url, set(topics), stall
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}  # channel id -> advertised channel
        self.messages: list[tuple[str, int, bytes]] = []
        self.subscribed = threading.Event()
        self.error: BaseException | None = None
        self._subs: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-client", daemon=True)

    def start(self, timeout_s: float = 10.0) -> "FoxgloveClient":
        """Connect and subscribe to ``topics`` (all of them advertised), then return."""
        self._thread.start()
        if not self.subscribed.wait(timeout_s):
            raise AssertionError(f"not subscribed within {timeout_s} s: {self.error!r}, advertised "
                                 f"{sorted(c['topic'] for c in self.channels.values())}")
        return self

    def _run(self) -> None:
        try:
            with connect(self.url, subprotocols=SUBPROTOCOLS, max_size=None,
                         max_queue=1 if self.stall else 4096, open_timeout=10, close_timeout=1) as ws:
                while not self.subscribed.is_set():
                    self._control(json.loads(ws.recv(timeout=10)))
                    if self.topics <= {c["topic"] for c in self.channels.values()}:
                        subs = [{"id": i, "channelId": cid} for i, cid in enumerate(sorted(self.channels))]
                        self._subs = {s["id"]: self.channels[s["channelId"]]["topic"] for s in subs}
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        self.subscribed.set()
                if self.stall:
                    self._stop.wait()
                    return
                while not self._stop.is_set():
                    try:
                        frame = ws.recv(timeout=0.2)
                    except TimeoutError:
                        continue
                    if isinstance(frame, bytes):
                        if frame[0] == MESSAGE_DATA:
                            sub, t_ns = struct.unpack_from("<IQ", frame, 1)
                            self.messages.append((self._subs[sub], t_ns, frame[13:]))
                    else:
                        self._control(json.loads(frame))
        except ConnectionClosed:
            pass
        except BaseException as exc:  # noqa: BLE001 - reported by start() and the tests
            self.error = exc

    def _control(self, msg: dict) -> None:
        if msg.get("op") == "serverInfo":
            self.server_info = msg
        elif msg.get("op") == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch

    def of(self, topic: str) -> list[tuple[int, dict]]:
        """(log time ns, decoded JSON) of every message received on ``topic``."""
        return [(t, json.loads(p)) for tp, t, p in self.messages if tp == topic]

    def stop(self, quiet_s: float = 0.0) -> None:
        """Stop after ``quiet_s`` without a new message (the server's last ones drain first)."""
        last, t = len(self.messages), time.monotonic()
        while quiet_s and time.monotonic() - t < quiet_s:
            time.sleep(0.05)
            if len(self.messages) != last:
                last, t = len(self.messages), time.monotonic()
        self._stop.set()
        self._thread.join(10)
