"""MAVLink 2 message signing helpers shared by the companion and the plant: the key file, the
timestamp, and a signature check that verifies before it records.

pymavlink's ``MAVLink.check_signature`` stores a frame's timestamp for its stream *before* it
compares the signature, so one forged frame with a large timestamp (a fuzzed one did it here)
makes every later, validly signed frame of that stream look like a replay: a denial of service
by anyone who can send one datagram. :func:`harden` replaces the check on a parser with one that
records the timestamp only for a frame whose signature is good, as the MAVLink signing
specification describes.
"""

from __future__ import annotations

import hashlib
import re
import struct
import time
import types
from pathlib import Path

__all__ = ["KeyFileError", "harden", "read_key_file", "timestamp_now"]

EPOCH_2015_S = 1420070400  # 2015-01-01 00:00 UTC
NEW_STREAM_WINDOW = 6_000_000  # a new stream may be up to one minute (10 us units) behind us


class KeyFileError(ValueError):
    """A signing key file that cannot be used; the message names the file."""


def read_key_file(path: str | Path) -> bytes:
    """The 32-byte key in ``path``: 64 hex digits, or else a passphrase whose SHA-256 is the key
    (as MAVProxy's and QGroundControl's signing setup do). Keys live in files so that they never
    appear on a command line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else "not a text file"
        raise KeyFileError(f"{path}: cannot read the signing key: {why}") from None
    if not text:
        raise KeyFileError(f"{path}: the signing key file is empty")
    if re.fullmatch(r"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.encode()).digest()


def timestamp_now(now_s: float | None = None) -> int:
    """MAVLink 2 signing timestamp: units of 10 us since 2015-01-01 00:00 UTC."""
    return int(((time.time() if now_s is None else now_s) - EPOCH_2015_S) * 1e5)


def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    signing = self.signing
    h = hashlib.new("sha256")
    h.update(signing.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != bytes(msgbuf[-6:]):
        return False
    tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    timestamp = tlow + (thigh << 32)
    stream = (msgbuf[-13], src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None and timestamp <= last:
        return False  # a replay, or out of order
    if last is None and timestamp + NEW_STREAM_WINDOW < signing.timestamp:
        return False  # a new stream far in the past
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


def harden(parser) -> None:
    """Give a pymavlink ``MAVLink`` parser the verify-then-record signature check."""
    parser.check_signature = types.MethodType(_check_signature, parser)
