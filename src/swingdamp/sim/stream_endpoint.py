"""The plant's MAVLink links besides UDP: a TCP server and a serial port, each a
:class:`Channel` with its own :class:`swingdamp.sim.px4_protocol.Px4Protocol` on the one plant (as every
PX4 MAVLink instance has its own streams and rates), moved by :class:`swingdamp.sim.endpoint.SimEndpoint`.

A serial port behaves like PX4's MAVLink module on a UART (src/modules/mavlink/mavlink_main.cpp):

* **Data rate.** PX4 sends at most ``_datarate`` bytes/s on a port: MAV_<n>_RATE, and with the
  default 0 "half of the theoretical maximum bandwidth", ``_baudrate / 20`` (``Mavlink::task_main``,
  the ``_datarate == 0`` branch; module.yaml: "If this is set to 0 a value of half of the
  theoretical maximum bandwidth is used"). MAV_1_RATE (TELEM2, the companion's port) defaults to 0.
* **Rate multiplier.** ``Mavlink::update_rate_mult()``, run every loop of the instance, sums
  each stream's bytes/s (``get_size()``: the message's full length + MAVLINK_NUM_NON_PAYLOAD_BYTES,
  over its interval) and scales every stream but the constant-rate ones (HEARTBEAT) by
  ``_rate_mult = (datarate - const_rate) / rate``, capped at 1 without flow control and never
  below 0.05 (``MavlinkStream::update``: ``interval /= get_rate_mult()``). So PX4 **does** scale
  its streams down to fit a slow serial link, silently: what the companion asked for arrives
  slower. :class:`Px4RateLimit` does the same here, thinning the protocol's stream frames by the
  multiplier (the protocol itself schedules at the requested intervals).
* **TX buffer.** ``Mavlink::send_start`` drops a whole message when it is longer than the free
  space of the UART's TX buffer (``FIONSPACE``), counted in ``tx_buffer_overruns``; TELEM2 on
  fmu-v5 (USART3) has a 3000-byte TX buffer (boards/px4/fmu-v5/nuttx-config/nsh/defconfig,
  CONFIG_USART3_TXBUFSIZE). :class:`Uart` is that buffer, drained at baud/10 bytes per second.

The UART's clock is **vehicle time**: at ``--speed 2`` the pty carries twice the bytes per wall
second, so the companion sees the same link per second of flight as at 1x (for a real serial
device between two computers, run the plant at 1x).

TCP (like PX4 SITL's UDP links, ``-r 4000000``) is not rate-limited: one client at a time, a new
client replaces the old, and the server waits for the next when its client leaves.
"""

from __future__ import annotations

import collections
import errno
import logging
import os
import socket
import tty
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

from swingdamp._mavsign.wire import split
from swingdamp.sim.px4_protocol import DEFAULT_RATES_HZ, Px4Protocol

log = logging.getLogger("swingdamp.sim.endpoint")

M = mavlink
MAX_READ = 65536
NON_PAYLOAD_BYTES = 12  # MAVLINK_NUM_NON_PAYLOAD_BYTES for MAVLink 2
CONST_RATE = frozenset({M.MAVLINK_MSG_ID_HEARTBEAT})  # PX4's const_rate() streams we have
MIN_RATE_MULT = 0.05  # "ensure the rate multiplier never drops below 5% so that something is always sent"
TX_BUFFER_BYTES = 3000  # TELEM2's UART TX buffer on fmu-v5 (CONFIG_USART3_TXBUFSIZE)
DEFAULT_SERIAL_BAUD = 921600  # PX4's SER_TEL2_BAUD default (Tools/serial/generate_config.py, TEL2)
MAX_TCP_BACKLOG = 256 * 1024  # bytes waiting for a TCP client that does not read; beyond, frames are dropped
RATE_MULT_PERIOD_US = 100_000  # how often the multiplier is recomputed (and after every command)


@dataclass
class ChannelStats:
    """One link's counters."""

    chunks_in: int = 0  # datagrams or reads
    bytes_in: int = 0
    frames_out: int = 0
    bytes_out: int = 0
    dropped: int = 0  # frames dropped: the TX buffer full (serial), a client that does not read (TCP)
    thinned: int = 0  # stream frames PX4's rate multiplier left out (serial)
    unsent: int = 0  # frames produced while no client was connected (TCP)
    send_errors: int = 0
    clients: int = 0  # TCP clients accepted
    min_rate_mult: float = 1.0
    overrun_bytes: int = 0  # serial: bytes on the line the other end did not take (not reading): lost


class Framer:
    """A byte stream to whole MAVLink frames: :meth:`feed` returns the bytes up to the end of the
    last complete frame and keeps the rest for the next chunk."""

    MAX_REST = 4096

    def __init__(self):
        self._rest = b""

    def feed(self, data: bytes) -> bytes:
        buf = self._rest + data if self._rest else data
        _, end = split(buf)
        self._rest = buf[end:] if end < len(buf) else b""
        if len(self._rest) > self.MAX_REST:  # cannot be a frame (at most 280 bytes): resynchronise
            self._rest = b""
        return buf[:end]

    def reset(self) -> None:
        self._rest = b""


def message_bytes(msg_id: int) -> int:
    """PX4's ``get_size()`` of a stream: the full payload length + the non-payload bytes."""
    cls = M.mavlink_map.get(msg_id)
    return (cls.unpacker.size if cls is not None else 0) + NON_PAYLOAD_BYTES


def frame_id(frame: bytes) -> int:
    if frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5]


class Px4RateLimit:
    """PX4's ``Mavlink::update_rate_mult()`` for one link of ``data_rate`` bytes/s, applied to
    the protocol's stream frames (module docstring)."""

    def __init__(self, protocol: Px4Protocol, data_rate: float):
        self.protocol = protocol
        self.data_rate = float(data_rate)
        self.mult = 1.0
        self._credit = {mid: 1.0 for mid in DEFAULT_RATES_HZ}
        self._sizes = {mid: message_bytes(mid) for mid in DEFAULT_RATES_HZ}
        self.update()

    def update(self) -> float:
        const = rate = 0.0
        for mid, size in self._sizes.items():
            iv = self.protocol.stream_interval_us(mid)
            if iv > 0:
                if mid in CONST_RATE:
                    const += size * 1e6 / iv
                else:
                    rate += size * 1e6 / iv
        mult = (self.data_rate - const) / rate if rate > 0 else 1.0
        self.mult = min(max(mult, MIN_RATE_MULT), 1.0)  # no flow control: never above the data rate
        return self.mult

    def passes(self, frame: bytes) -> bool:
        """Whether a frame from the protocol goes out (non-stream frames always do)."""
        mid = frame_id(frame)
        credit = self._credit.get(mid)
        if credit is None or mid in CONST_RATE or self.mult >= 1.0:
            return True
        credit += self.mult
        if credit >= 1.0 - 1e-9:
            self._credit[mid] = credit - 1.0
            return True
        self._credit[mid] = credit
        return False


class Uart:
    """A UART's TX side at ``baud`` (8N1: baud/10 bytes/s of vehicle time) behind a TX buffer
    of ``buffer_bytes``: :meth:`offer` a frame (False: dropped whole, the buffer lacks room, as
    PX4's ``send_start``), :meth:`transmit` what has gone out on the line by ``now_us``."""

    def __init__(self, baud: int, buffer_bytes: int = TX_BUFFER_BYTES):
        self.baud = int(baud)
        self.bytes_per_s = self.baud / 10.0
        self.buffer_bytes = buffer_bytes
        self._queue: collections.deque[bytes] = collections.deque()
        self.queued = 0  # bytes in the buffer
        self._credit = 0.0  # bytes the line has carried of the head frame
        self._t_us: int | None = None
        self.sent_bytes = 0

    def offer(self, frame: bytes) -> bool:
        if self.queued + len(frame) > self.buffer_bytes:
            return False
        self._queue.append(frame)
        self.queued += len(frame)
        return True

    def transmit(self, now_us: int) -> bytes:
        t0, self._t_us = self._t_us, now_us
        if not self._queue:
            self._credit = 0.0  # an idle line stores nothing up
            return b""
        if t0 is not None and now_us > t0:
            self._credit += (now_us - t0) * 1e-6 * self.bytes_per_s
        out = []
        q = self._queue
        while q and self._credit >= len(q[0]):
            f = q.popleft()
            self._credit -= len(f)
            self.queued -= len(f)
            out.append(f)
        if not q:
            self._credit = 0.0
        data = b"".join(out)
        self.sent_bytes += len(data)
        return data


class Channel:
    """One MAVLink link of the plant: a protocol and a transport. The endpoint calls
    :meth:`attach` once, then per plant step :meth:`drain` (when ``drain_every_step``),
    :meth:`send` with the protocol's due frames and :meth:`tick`; :meth:`close` at the end."""

    kind = "link"
    drain_every_step = True

    def __init__(self, protocol: Px4Protocol):
        self.protocol = protocol
        self.stats = ChannelStats()
        self._loop = None

    def attach(self, loop) -> None:
        self._loop = loop

    def detach(self) -> None:
        self._loop = None

    def drain(self) -> None:
        raise NotImplementedError

    def send(self, frames: list[bytes]) -> None:
        raise NotImplementedError

    def tick(self) -> None:
        pass

    def describe(self) -> str:
        raise NotImplementedError

    def close(self) -> None:
        pass


class TcpServerChannel(Channel):
    """A TCP server for one client at a time (a new client replaces the old)."""

    kind = "tcp"

    def __init__(self, protocol: Px4Protocol, bind: tuple[str, int]):
        super().__init__(protocol)
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._server.bind(bind)
            self._server.listen(4)
        except OSError:
            self._server.close()
            raise
        self._server.setblocking(False)
        self.bound = self._server.getsockname()[:2]
        self._client: socket.socket | None = None
        self.peer = None
        self._framer = Framer()
        self._backlog = bytearray()

    def describe(self) -> str:
        return f"tcp server on {self.bound[0]}:{self.bound[1]} (one client at a time)"

    def attach(self, loop) -> None:
        super().attach(loop)
        loop.add_reader(self._server.fileno(), self._accept)
        if self._client is not None:
            loop.add_reader(self._client.fileno(), self.drain)

    def detach(self) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self._server.fileno())
            if self._client is not None:
                self._loop.remove_reader(self._client.fileno())
        super().detach()

    def _accept(self) -> None:
        while True:
            try:
                conn, addr = self._server.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("tcp accept failed: %s", exc)
                return
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self._client is not None:
                log.info("tcp client %s:%d replaces %s:%d", *addr[:2], *self.peer[:2])
                self._drop_client()
            else:
                log.info("tcp client %s:%d connected", *addr[:2])
            self._client, self.peer = conn, addr
            self.stats.clients += 1
            self._framer.reset()
            if self._loop is not None:
                self._loop.add_reader(conn.fileno(), self.drain)

    def _drop_client(self) -> None:
        c, self._client = self._client, None
        if c is None:
            return
        if self._loop is not None:
            self._loop.remove_reader(c.fileno())
        c.close()
        self._backlog.clear()

    def drop_client(self) -> None:
        """Close the current client's connection (it may reconnect)."""
        self._drop_client()

    def drain(self) -> None:
        c = self._client
        while c is not None:
            try:
                data = c.recv(MAX_READ)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.info("tcp client %s:%d: %s", *self.peer[:2], exc)
                self._drop_client()
                return
            if not data:
                log.info("tcp client %s:%d left", *self.peer[:2])
                self._drop_client()
                return
            self.stats.chunks_in += 1
            self.stats.bytes_in += len(data)
            whole = self._framer.feed(data)
            if whole:
                self.send(self.protocol.receive_datagram(whole))

    def send(self, frames: list[bytes]) -> None:
        if not frames:
            return
        if self._client is None:
            self.stats.unsent += len(frames)
            return
        if len(self._backlog) > MAX_TCP_BACKLOG:
            self.stats.dropped += len(frames)
            return
        data = b"".join(frames)
        self.stats.frames_out += len(frames)
        self.stats.bytes_out += len(data)
        self._backlog += data
        self._flush()

    def _flush(self) -> None:
        while self._backlog and self._client is not None:
            try:
                n = self._client.send(self._backlog)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.stats.send_errors += 1
                log.info("tcp client %s:%d: %s", *self.peer[:2], exc)
                self._drop_client()
                return
            del self._backlog[:n]

    def tick(self) -> None:
        if self._backlog:
            self._flush()

    def close(self) -> None:
        self._drop_client()
        self._server.close()


def parse_serial(text: str) -> tuple[str, int]:
    """``PATH[:BAUD]`` (``pty[:BAUD]``: a pseudo-terminal the plant makes) -> (path, baud)."""
    path, sep, baud = text.rpartition(":")
    if sep and baud.isdigit():
        if not 0 < int(baud) <= 20_000_000:
            raise ValueError(f"--serial: bad baud rate {baud!r}")
        return path, int(baud)
    if not text:
        raise ValueError("--serial: expected PATH[:BAUD] or pty[:BAUD]")
    return text, DEFAULT_SERIAL_BAUD


def serial_error(path: str, exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text:
        return f"serial device {path}: no such device"
    if code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in text:
        return f"serial device {path}: in use by another program?"
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return f"serial device {path}: permission denied: add yourself to the dialout group"
    return f"serial device {path}: {getattr(exc, 'strerror', None) or text}"


class SerialChannel(Channel):
    """A serial port at ``baud``: a device (opened exclusively, raw, with pyserial) or, for
    ``path == "pty"``, a pseudo-terminal pair the plant makes and keeps both ends of (the slave's
    path, :attr:`path`, is what the companion opens). PX4's data rate, rate multiplier and TX
    buffer (module docstring); ``data_rate`` overrides MAV_<n>_RATE's default (baud/20)."""

    kind = "serial"

    def __init__(self, protocol: Px4Protocol, path: str, baud: int = DEFAULT_SERIAL_BAUD,
                 data_rate: float | None = None, tx_buffer: int = TX_BUFFER_BYTES):
        super().__init__(protocol)
        self.baud = int(baud)
        self._serial = None
        self._slave_fd: int | None = None
        if path == "pty":
            self._fd, self._slave_fd = os.openpty()
            tty.setraw(self._slave_fd)  # no echo, no line discipline before the companion opens it
            os.set_blocking(self._fd, False)
            self.path = os.ttyname(self._slave_fd)
        else:
            import serial

            try:
                self._serial = serial.Serial(path, self.baud, timeout=0, write_timeout=0, exclusive=True)
            except (OSError, ValueError) as exc:
                raise ConnectionError(serial_error(path, exc)) from None
            self._fd = self._serial.fileno()
            self.path = path
        self.data_rate = self.baud / 20.0 if data_rate is None else float(data_rate)
        self.uart = Uart(self.baud, tx_buffer)
        self.rate_limit = Px4RateLimit(protocol, self.data_rate)
        self._framer = Framer()
        self._next_mult_us = 0
        self.read_errors = 0

    def describe(self) -> str:
        return (f"serial {self.path} at {self.baud} baud (PX4 data rate {self.data_rate:.0f} B/s, "
                f"line {self.uart.bytes_per_s:.0f} B/s)")

    def attach(self, loop) -> None:
        super().attach(loop)
        loop.add_reader(self._fd, self.drain)

    def detach(self) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self._fd)
        super().detach()

    def drain(self) -> None:
        got = False
        while True:
            try:
                data = os.read(self._fd, MAX_READ)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # EIO: no one has the other end open (a device that went away)
                self.read_errors += 1
                if self.read_errors in (1, 1000):
                    log.warning("serial %s: %s", self.path, exc)
                break
            if not data:
                break
            self.stats.chunks_in += 1
            self.stats.bytes_in += len(data)
            whole = self._framer.feed(data)
            if whole:
                got = True
                self.send(self.protocol.receive_datagram(whole), replies=True)
        if got:  # a command may have changed a stream's interval
            self._update_mult()

    def _update_mult(self) -> None:
        m = self.rate_limit.update()
        if m < self.stats.min_rate_mult:
            self.stats.min_rate_mult = m

    def send(self, frames: list[bytes], replies: bool = False) -> None:
        rl, uart, st = self.rate_limit, self.uart, self.stats
        for f in frames:
            if not replies and not rl.passes(f):
                st.thinned += 1
            elif uart.offer(f):
                st.frames_out += 1
            else:
                st.dropped += 1

    def tick(self) -> None:
        now = self.protocol.plant.time_us
        if now >= self._next_mult_us:
            self._next_mult_us = now + RATE_MULT_PERIOD_US
            self._update_mult()
        data = self.uart.transmit(now)
        if data:
            self._write(data)

    def _write(self, data: bytes) -> None:
        """Hand what the line carried to the device. Without flow control a UART never waits
        for its receiver: what the other end does not take (a pty nobody reads, a full
        buffer) is lost there, counted in ``overrun_bytes``."""
        try:
            n = os.write(self._fd, data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self.stats.send_errors += 1
            if self.stats.send_errors in (1, 1000):
                log.warning("serial %s: write failed: %s", self.path, exc)
            n = 0
        self.stats.bytes_out += n
        self.stats.overrun_bytes += len(data) - n

    def close(self) -> None:
        if self._serial is not None:
            self._serial.close()
        else:
            os.close(self._fd)
            if self._slave_fd is not None:
                os.close(self._slave_fd)
