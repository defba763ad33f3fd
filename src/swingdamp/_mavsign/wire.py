"""MAVLink frames without pymavlink's per-byte parser, for the per-tick hot path of both sides.

:func:`split` frames a buffer by its headers exactly as pymavlink's robust parser does (it also
consumes a frame's whole claimed length before checking its CRC), so a frame whose id nobody
reads can be skipped from its header, before any CRC, signature or payload work;
:func:`decode_frame` decodes a frame as pymavlink's ``MAVLink.decode`` does (the same checks
in the same order, CRC with crc_extra, the parser's signature check and counters, and the same
message object), with the per-message work precomputed; :class:`FramePacker` packs frames
byte-identical to pymavlink's ``msg.pack(mav)`` (same field expressions, crc_extra, CRC routine
and signing) without building a message object. tests/test_codec_skip.py holds both to
pymavlink on every message of the dialect and on garbled streams.
"""

from __future__ import annotations

import hashlib
import inspect
import operator
import re
import struct

from pymavlink.dialects.v20 import development as mavlink

V1, V2 = mavlink.PROTOCOL_MARKER_V1, mavlink.PROTOCOL_MARKER_V2  # 0xFE, 0xFD
JUNK = -1  # msg id of a run of bytes before the next magic (pymavlink's "Bad prefix")

_HEADER = struct.Struct("<BBBBBBBHB")
# pymavlink's CRC-16/MCRF4XX: fastcrc's when installed (as pymavlink uses it), else pymavlink's own
_crc16 = (lambda b: mavlink.mcrf4xx(b, 0xFFFF)) if mavlink.mcrf4xx is not None else (lambda b: mavlink.x25crc(b).crc)
_CRC = struct.Struct("<H")
_SIGN = struct.Struct("<BQ")


def split(buf, start: int = 0) -> tuple[list[tuple[int, int, int]], int]:
    """([(msg id or JUNK, begin, end), ...], end of the complete frames) of ``buf`` from
    ``start``; bytes after that end are an incomplete frame (waiting for more)."""
    out = []
    i, n = start, len(buf)
    while i < n:
        b = buf[i]
        if b == V2:
            if n - i < 3:
                break
            j = i + buf[i + 1] + (25 if buf[i + 2] & 1 else 12)  # header 10 + CRC 2 (+ signature 13)
            if j > n:
                break
            out.append((buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16, i, j))
        elif b == V1:
            if n - i < 3:  # pymavlink needs 3 bytes before it knows any frame's length
                break
            j = i + buf[i + 1] + 8  # header 6 + CRC 2
            if j > n:
                break
            out.append((buf[i + 5], i, j))
        else:
            j1, j2 = buf.find(b"\xfe", i + 1), buf.find(b"\xfd", i + 1)
            j = min(j1 if j1 >= 0 else n, j2 if j2 >= 0 else n)
            out.append((JUNK, i, j))
        i = j
    return out, i


def decode_frame(parser, frame: bytearray):
    """One complete frame decoded by ``parser`` (a pymavlink ``MAVLink``) as its robust parser
    would: the message, or a ``MAVLink_bad_data`` (bad CRC, signature, flags or fields)."""
    try:
        if frame[0] == V2 and frame[2] & ~mavlink.MAVLINK_IFLAG_SIGNED:
            raise mavlink.MAVError(f"invalid incompat_flags 0x{frame[2]:x}")
        return _decode(parser, frame)
    except mavlink.MAVError as reason:
        parser.total_receive_errors += 1
        return mavlink.MAVLink_bad_data(frame, reason.message)


_SPECS: dict = {}  # msg id -> (class, crc_extra, payload struct, [(tip, L)], string fields, simple reorder)


def _spec(mid: int):
    cls = mavlink.mavlink_map[mid]
    lens = cls.lengths
    fields = [(sum(lens[:o]), lens[o]) for o in cls.orders]  # pymavlink's (tip, L) per declared field
    strings = [i for i, t in enumerate(cls.fieldtypes) if t == "char"]
    simple = None  # no arrays, no strings: the declared fields are the unpacked ones reordered
    if not strings and all(k == 1 for k in lens):
        simple = operator.itemgetter(*cls.orders) if len(cls.orders) > 1 else (lambda t: t)
    spec = _SPECS[mid] = (cls, cls.crc_extra, cls.unpacker, fields, strings, simple)
    return spec


def _decode(parser, msgbuf: bytearray):
    """``parser.decode(msgbuf)`` for a frame from :func:`split`, without its per-field
    generality: the same checks in the same order (length, CRC with crc_extra, signature and
    the signing counters), the same fields and the same message object."""
    n = len(msgbuf)
    if msgbuf[0] == V2:
        headerlen, mlen, incompat_flags, compat_flags, seq, src_system, src_component = 10, *msgbuf[1:7]
        mid = msgbuf[7] | msgbuf[8] << 8 | msgbuf[9] << 16
    else:
        headerlen, (mlen, seq, src_system, src_component, mid), incompat_flags, compat_flags = 6, msgbuf[1:6], 0, 0
    spec = _SPECS.get(mid)
    if spec is None:
        if mid not in mavlink.mavlink_map:
            return parser.decode(msgbuf)  # MAVLink_unknown, as pymavlink makes it
        spec = _spec(mid)
    cls, crc_extra, unpacker, fields, strings, simple = spec
    signature_len = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED else 0
    end = n - 2 - signature_len
    if mlen != end - headerlen:
        raise mavlink.MAVError(f"invalid MAVLink message length. Got {end - headerlen} expected {mlen}, msgId={mid}")
    crc = msgbuf[end] | msgbuf[end + 1] << 8
    crcbuf = msgbuf[1:end]
    crcbuf.append(crc_extra)
    crc2 = _crc16(crcbuf)
    if crc != crc2 and not mavlink.MAVLINK_IGNORE_CRC:
        raise mavlink.MAVError("invalid MAVLink CRC in msgID %u 0x%04x should be 0x%04x" % (mid, crc, crc2))
    sig_ok = False
    signing = parser.signing
    if signature_len:
        signing.sig_count += 1
    if signing.secret_key is not None:
        accept = False
        if signature_len:
            sig_ok = accept = parser.check_signature(msgbuf, src_system, src_component)
            if sig_ok:
                signing.goodsig_count += 1
            else:
                signing.badsig_count += 1
        if not accept and signing.allow_unsigned_callback is not None:
            accept = signing.allow_unsigned_callback(parser, mid)
            if accept:
                signing.unsigned_count += 1
            else:
                signing.reject_count += 1
        if not accept:
            raise mavlink.MAVError("Invalid signature")
    payload = msgbuf[headerlen:end]
    csize = unpacker.size
    if len(payload) < csize:
        payload += bytes(csize - len(payload))  # MAVLink 2 strips trailing zeros
    elif len(payload) > csize:
        payload = payload[:csize]
    try:
        t = unpacker.unpack(payload)
    except struct.error as emsg:
        raise mavlink.MAVError(f"Unable to unpack MAVLink payload type={cls} payloadLength={csize}: {emsg}")
    if simple is not None:
        tlist = simple(t)
    else:
        tlist = [t[tip] if k == 1 or isinstance(t[tip], bytes) else list(t[tip:tip + k]) for tip, k in fields]
        for i in strings:
            if isinstance(tlist[i], bytes):
                tlist[i] = tlist[i].rstrip(b"\x00")
    try:
        m = cls(*tlist)
    except Exception as emsg:
        raise mavlink.MAVError(f"Unable to instantiate MAVLink message of type {cls} : {emsg}")
    m._signed = sig_ok
    if sig_ok:
        m._link_id = msgbuf[-13]
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:end]
    m._crc = crc
    m._header = mavlink.MAVLink_header(mid, incompat_flags, compat_flags, mlen, seq, src_system, src_component)
    return m


def verify_skipped(parser, mid: int, frame) -> bool:
    """For a frame skipped unread: True if it is signed and its signature is good under
    ``parser``'s key (``parser.check_signature``, hardened by :func:`mavsign.harden`, then
    records its stream's timestamp, so replay protection stays as if it had been decoded)."""
    if frame[0] != V2 or not frame[2] & mavlink.MAVLINK_IFLAG_SIGNED or parser.signing.secret_key is None \
            or mid not in mavlink.mavlink_map:  # pymavlink does not check an unknown message's signature
        return False
    return parser.check_signature(frame, frame[5], frame[6])


_PACK_SOURCE: dict = {}  # message class -> (source of its f and g, their default arguments)


def _pack_source(cls) -> tuple[str, dict]:
    """The source of ``cls``'s two packers and their defaults, made once per process: it reads
    pymavlink's ``cls.pack`` with ``inspect.getsource``, which the first time reads and splits the
    whole dialect module (megabytes): 10-20 ms here, several times that on a small computer,
    enough to stall a flight's loop. :meth:`FramePacker.warm` makes them before a link opens."""
    src = _PACK_SOURCE.get(cls)
    if src is None:
        m = re.search(r"self\.unpacker\.pack\((.*)\), force_mavlink1", inspect.getsource(cls.pack))
        fields = m.group(1)
        params = list(inspect.signature(cls.__init__).parameters.values())[1:]
        defaults = {f"_d{i}": p.default for i, p in enumerate(params) if p.default is not inspect.Parameter.empty}
        sig = ", ".join(f"{p.name}=_d{i}" if f"_d{i}" in defaults else p.name for i, p in enumerate(params))
        args = re.sub(r"self\.(?:_(\w+)_raw\b|(\w+))", lambda g: g.group(1) or g.group(2), fields)
        src = _PACK_SOURCE[cls] = (f"def f({sig}):\n    return _frame(_id, _extra, _pack({args}))\n"
                                   f"def g(self):\n    return _frame(_id, _extra, _pack({fields}))", defaults)
    return src


def _packers(cls, frame):
    """(f(*constructor args), g(msg)) -> the frame of ``cls``: the payload struct-packed with
    the field expressions of pymavlink's own ``cls.pack`` (wire order, arrays expanded, some
    strings as ``_x_raw``), then ``frame(id, crc_extra, payload)``."""
    text, defaults = _pack_source(cls)
    env = {"_pack": cls.unpacker.pack, "_frame": frame, "_id": cls.id, "_extra": cls.crc_extra, **defaults}
    exec(text, env)  # noqa: S102 - pymavlink's own code
    return env["f"], env["g"]


class FramePacker:
    """MAVLink 2 frames from ``mav``'s ids, sequence number and signing state, byte-identical
    to ``cls(*args).pack(mav)`` (and, like it, leaving ``mav.seq`` alone)."""

    def __init__(self, mav):
        self.mav = mav
        self._fns: dict = {}

    def warm(self, classes) -> None:
        """Make the packers of these message classes now, not at their first frame."""
        for cls in classes:
            self.packer(cls)

    def packer(self, cls):
        """f(*constructor args of ``cls``) -> its frame (cached)."""
        fns = self._fns.get(cls)
        if fns is None:
            fns = self._fns[cls] = _packers(cls, self.frame)
        return fns[0]

    def pack(self, cls, *args) -> bytes:
        """The frame of message class ``cls`` built from constructor ``args``."""
        try:
            return self._fns[cls][0](*args)
        except KeyError:
            return self.packer(cls)(*args)

    def pack_message(self, msg) -> bytes:
        """The frame of message object ``msg`` (its fields as they are now)."""
        cls = type(msg)
        self.packer(cls)
        return self._fns[cls][1](msg)

    def frame(self, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
        """Header, payload without trailing zeros (MAVLink 2 keeps at least one byte), CRC with
        ``crc_extra``, and the signature when ``mav`` signs."""
        mav = self.mav
        payload = payload.rstrip(b"\0") or payload[:1]
        signing = mav.signing
        sign = signing.sign_outgoing
        buf = _HEADER.pack(V2, len(payload), 1 if sign else 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                           msg_id & 0xFFFF, msg_id >> 16) + payload
        buf += _CRC.pack(_crc16(buf[1:] + bytes((crc_extra,))))
        if sign:
            buf += _SIGN.pack(signing.link_id, signing.timestamp)[:7]
            buf += hashlib.sha256(signing.secret_key + buf).digest()[:6]
            signing.timestamp += 1
        return buf
