"""The fast MAVLink paths (swingdamp._mavsign.wire) against pymavlink: packing byte-identical for every
message of the dialect (signed too), framing and decoding identical to pymavlink's robust
parser on clean, mixed, garbled and split input, and skipping by id that never hands on an
unread, unsigned or forged frame."""

import random

import pytest

from swingdamp import _mavsign as mavsign
import swingdamp._mavsign.wire as wire
from swingdamp.link.transports import SESSION_MSG_IDS, MavlinkCodec
from swingdamp.sim.params import Scenario
from swingdamp.sim.plant import Plant
from swingdamp.sim.px4_protocol import HANDLED_MSG_IDS, M, Px4Protocol

KEY = bytes(range(32))
_INT = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
        "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
        "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}


def random_args(cls, rng):
    """Constructor arguments for ``cls``, random, with zeros often (trailing-zero stripping)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    args = []
    for name, typ in zip(cls.fieldnames, cls.fieldtypes):
        n = lengths[name]

        def one():
            if rng.random() < 0.3:
                return 0
            if typ in ("float", "double"):
                return rng.choice([rng.uniform(-1e4, 1e4), float("nan"), float("inf"), -0.0])
            lo, hi = _INT[typ]
            return rng.randint(lo, hi)
        if typ == "char":
            args.append(bytes(rng.randrange(33, 127) for _ in range(rng.randint(0, n or 1))))
        elif n:
            args.append([one() for _ in range(n)])
        else:
            args.append(one())
    return args


def frames_of(rng, mav, count):
    return [cls(*random_args(cls, rng)).pack(mav) for cls in rng.choices(list(M.mavlink_map.values()), k=count)]


@pytest.mark.parametrize("signed", [False, True])
def test_packing_is_byte_identical_to_pymavlink_for_every_message(signed):
    rng = random.Random(1)
    ref, fast = M.MAVLink(None, 1, 1), M.MAVLink(None, 1, 1)
    if signed:
        for m in (ref, fast):
            m.signing.secret_key, m.signing.link_id, m.signing.timestamp, m.signing.sign_outgoing = KEY, 3, 10**9, True
    packer = wire.FramePacker(fast)
    for _ in range(5):
        for cls in M.mavlink_map.values():
            args = random_args(cls, rng)
            msg = cls(*args)
            expected = msg.pack(ref)
            assert packer.pack(cls, *args) == expected, cls.msgname
            assert packer.pack_message(msg) == msg.pack(ref), cls.msgname  # the next signing timestamp
    assert ref.signing.timestamp == fast.signing.timestamp


def garble(rng, frames):
    """A byte stream of frames (MAVLink 1 and 2), junk, bit flips and cut frames."""
    out = bytearray()
    for f in frames:
        f = bytearray(f)
        r = rng.random()
        if r < 0.1:
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
        elif r < 0.15:
            f = f[:rng.randrange(len(f))]
        elif r < 0.2:
            out += bytes(rng.randrange(256) for _ in range(rng.randint(1, 20)))
        out += f
    return bytes(out)


def chunks(rng, data):
    i = 0
    while i < len(data):
        j = i + rng.randint(1, 300)
        yield data[i:j]
        i = j


def pymavlink_reference(parser, pieces):
    out = []
    for p in pieces:
        out.extend(parser.parse_buffer(p) or [])
    return out


def key(m):
    """Everything a decoded message carries (NaNs compared by repr)."""
    return (m.get_type(), repr(m.to_dict()), bytes(m.get_msgbuf()), m.get_payload(), m.get_crc(),
            vars(m.get_header()), m.get_signed(), m.get_link_id(), type(m),
            repr(sorted((k, v) for k, v in vars(m).items() if k != "_header")))  # every attribute, as pymavlink sets it


@pytest.mark.parametrize("signed", [False, True])
def test_decoding_matches_pymavlink_robust_parsing_and_skipping_only_drops_unwanted(signed):
    rng = random.Random(7 + signed)
    v2, v1 = M.MAVLink(None, 1, 1), M.MAVLink(None, 1, 1)
    frames = frames_of(rng, v2, 1500)
    frames += [cls(*random_args(cls, rng)).pack(v1, force_mavlink1=True)
               for cls in rng.choices([c for c in M.mavlink_map.values() if c.id < 256], k=300)]
    if signed:
        signer = M.MAVLink(None, 1, 1)
        signer.signing.secret_key, signer.signing.timestamp, signer.signing.sign_outgoing = KEY, 10**9, True
        frames += frames_of(rng, signer, 1500)
    rng.shuffle(frames)  # a signed stream out of order: some replays refused, identically
    pieces = list(chunks(rng, garble(rng, frames)))
    wanted = set(rng.sample(sorted(M.mavlink_map), 60)) | set(SESSION_MSG_IDS)

    def codec(ids):
        c = MavlinkCodec(245, 191, wanted=ids)
        if signed:
            c.sign(KEY)
        return c
    ref = M.MAVLink(None, 245, 191)
    ref.robust_parsing = True
    if signed:
        ref.signing.secret_key, ref.signing.timestamp = KEY, 10**9
    mavsign.harden(ref)
    expected = pymavlink_reference(ref, pieces)
    good = [m for m in expected if m.get_type() != "BAD_DATA"]
    all_ids, only = codec(None), codec(wanted)
    for c in (all_ids, only):
        c.parser.signing.timestamp = 10**9
    got_all = [m for p in pieces for m in all_ids.decode(p)]
    got_only = [m for p in pieces for m in only.decode(p)]
    assert [key(m) for m in got_all] == [key(m) for m in good]
    assert all_ids.bad == len(expected) - len(good)
    assert all_ids.signed_received == sum(m.get_signed() for m in good)
    # skipping: exactly the wanted ones of what pymavlink would hand on, nothing else
    assert [key(m) for m in got_only] == [key(m) for m in good if m.get_msgId() in wanted]
    assert only.skipped > 500 and all(m.get_msgId() in wanted for m in got_only)
    assert only.signed_received == all_ids.signed_received  # skipped signed frames verified, not decoded
    if signed:
        assert all(m.get_signed() for m in got_only)  # no unsigned frame got through


def test_a_skipped_signed_frame_leaves_replay_protection_and_signing_alone():
    signer = M.MAVLink(None, 1, 1)
    signer.signing.secret_key, signer.signing.timestamp, signer.signing.sign_outgoing = KEY, 10**9, True
    codec = MavlinkCodec(245, 191, wanted=SESSION_MSG_IDS)
    codec.sign(KEY)
    codec.parser.signing.timestamp = 10**9
    hb = M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
    quat = M.MAVLink_attitude_quaternion_message(1, 1, 0, 0, 0, 0, 0, 0)
    first, skipped, later = hb.pack(signer), quat.pack(signer), hb.pack(signer)
    assert codec.decode(first) and codec.decode(skipped) == [] and codec.skipped == 1
    assert codec.signed_received == 2 and codec.bad == 0  # its signature was checked
    assert codec.decode(skipped) == [] and codec.signed_received == 2  # a replayed skipped frame: not good
    assert len(codec.decode(later)) == 1 and codec.signed_received == 3
    assert codec.decode(first) == [] and codec.bad == 1  # a replay is still refused
    unsigned = M.MAVLink(None, 1, 1)
    assert codec.decode(hb.pack(unsigned)) == [] and codec.bad == 2  # and an unsigned frame too


def test_frames_in_one_datagram_and_a_frame_split_across_two():
    mav = M.MAVLink(None, 1, 1)
    a = M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(mav)
    b = M.MAVLink_vfr_hud_message(1.0, 2.0, 3, 4, 5.0, 6.0).pack(mav)  # a message the session never reads
    c = M.MAVLink_local_position_ned_message(7, 1, 2, 3, 4, 5, 6).pack(mav)
    codec = MavlinkCodec(245, 191, wanted=SESSION_MSG_IDS)
    data = b"\x00\x01" + a + b + c
    got = codec.decode(data[:len(data) - 5]) + codec.decode(data[len(data) - 5:])
    assert [m.get_type() for m in got] == ["HEARTBEAT", "LOCAL_POSITION_NED"] and got[1].time_boot_ms == 7
    assert codec.skipped == 1 and codec.bad == 1  # the junk prefix


def test_the_plant_skips_what_it_does_not_read_and_counts_it_unreceived():
    plant = Plant(Scenario())
    proto = Px4Protocol(plant)
    gcs = M.MAVLink(None, 255, 190)
    other = M.MAVLink_gps_raw_int_message(1, 3, 0, 0, 0, 0, 0, 0, 0, 10).pack(gcs)
    assert M.MAVLINK_MSG_ID_GPS_RAW_INT not in HANDLED_MSG_IDS
    ts = M.MAVLink_timesync_message(0, 777).pack(gcs)
    replies = proto.receive_datagram(other + ts + other)
    assert len(replies) == 1 and proto.stats["skipped"] == 2 and proto.stats["received"] == 1
    proto.wanted = None  # everything decoded: the old "unhandled"
    proto.receive_datagram(other)
    assert proto.stats["unhandled"] == 1 and proto.stats["received"] == 2


def test_decoding_only_what_the_session_reads_logs_the_same_flight(tmp_path):
    """A short lockstep identification flight, signed: the log is byte-identical whether the
    companion decodes every frame or only SESSION_MSG_IDS, and the other streams were skipped."""
    import asyncio

    from swingdamp.mission import run_mission
    from swingdamp.sim.lockstep import lockstep_vehicle
    from swingdamp.plan.flight_plan import plan_from_mapping

    plan = plan_from_mapping({"name": "short", "identification": {"settle_s": 1.0, "steps": [[1.0, 3.0], [0.0, 3.0]]}})
    logs, bad = [], []
    for ids in (None, SESSION_MSG_IDS):
        vehicle = lockstep_vehicle(plan, Scenario(seed=4), signing_key=KEY)
        vehicle.codec.decode_only(ids)
        result = asyncio.run(run_mission(vehicle, plan, tmp_path / str(len(logs)), report=False))
        assert result.status.value == "ok", result.status_text
        # what the session never reads and did not turn off (SYSTEM_TIME, PX4's own requests) is skipped
        assert (vehicle.codec.skipped > 10) == (ids is not None) and vehicle.protocol.stats["skipped"] == 0
        assert vehicle.codec.signed_received > 1000
        bad.append(vehicle.codec.bad)
        logs.append((tmp_path / str(len(logs)) / "identification.csv").read_bytes())
    assert logs[0] == logs[1] and bad[0] == bad[1]
