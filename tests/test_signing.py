"""MAVLink 2 signing (PX4 since 2026): the plant, holding a key, signs everything and ignores
unsigned or wrongly signed frames; the companion with the same key flies it; a key can be
provisioned with SETUP_SIGNING; signed frames survive fuzzing (none is taken unless intact)."""

import asyncio
import hashlib
import json
import os
import random
import subprocess
import sys
import time

import pytest

from swingdamp.link.transports import MavlinkCodec
from swingdamp._mavsign import read_key_file
from swingdamp.mission import MissionStatus, run_mission
from swingdamp.sim.lockstep import lockstep_vehicle
from swingdamp.plan.flight_plan import plan_from_mapping
from swingdamp.link.session import NoHeartbeat
from swingdamp.sim.lockstep import LockstepVehicle
from swingdamp.sim.autopilot import HEADING_STABLE_S
from swingdamp.sim.params import Scenario
from swingdamp.sim.plant import Plant
from swingdamp.sim.process import ROOT, SimProcess
from swingdamp.sim.px4_protocol import M, Px4Protocol
from tests.sim_process import MavClient, flight_speed
from swingdamp.plan.flight_plan import DEFAULT_SAMPLE_TIME_S

KEY = hashlib.sha256(b"swingdamp test key").digest()
SHORT = {"name": "short", "identification": {"settle_s": 1.0, "steps": [[1.0, 3.0], [0.0, 3.0]]}}


def key_file(tmp_path, text="correct horse battery staple"):
    f = tmp_path / "key.txt"
    f.write_text(text + "\n")
    return f


def test_key_files_hold_hex_or_a_passphrase(tmp_path):
    assert read_key_file(key_file(tmp_path, KEY.hex())) == KEY
    assert read_key_file(key_file(tmp_path, "a passphrase")) == hashlib.sha256(b"a passphrase").digest()


def test_a_signed_companion_flies_a_signed_plant_in_lockstep(tmp_path):
    plan = plan_from_mapping(SHORT)
    vehicle = lockstep_vehicle(plan, Scenario(), signing_key=KEY)
    result = asyncio.run(run_mission(vehicle, plan, tmp_path, report=False))
    assert result.status is MissionStatus.OK, result.status_text
    assert vehicle.codec.signed_received > 1000 and vehicle.protocol.stats["bad_signature"] == 0
    assert vehicle.protocol.stats["received"] > 500


def test_a_wrong_key_gets_no_heartbeat(tmp_path):
    plan = plan_from_mapping(SHORT)
    plant = Plant(Scenario())
    vehicle = LockstepVehicle(plant, signing_key=bytes(32 * [7]), plant_signing_key=KEY, sample_time_s=DEFAULT_SAMPLE_TIME_S)

    async def run():
        async with vehicle:
            await vehicle.connect(timeout_s=2.0)
    with pytest.raises(NoHeartbeat, match="does the autopilot have this key"):
        asyncio.run(run())
    assert vehicle.protocol.stats["bad_signature"] > 0 and not plant.autopilot.armed
    del plan


def test_provisioning_a_key_with_setup_signing(tmp_path):
    plan = plan_from_mapping(SHORT)
    plant = Plant(Scenario())
    vehicle = LockstepVehicle(plant, signing_key=KEY, provision_signing=True, sample_time_s=DEFAULT_SAMPLE_TIME_S)  # the plant has no key yet
    result = asyncio.run(run_mission(vehicle, plan, tmp_path, report=False))
    assert result.status is MissionStatus.OK, result.status_text
    assert vehicle.protocol.signing_key == KEY
    # from now on an unsigned command is ignored
    unsigned = M.MAVLink(None, 255, 190)
    before = vehicle.protocol.stats["bad_signature"]
    assert vehicle.protocol.receive_datagram(
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(unsigned)) == []
    assert vehicle.protocol.stats["bad_signature"] == before + 1


def signed_arm_frame(codec: MavlinkCodec) -> bytes:
    return codec.encode(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))


def test_fuzzed_and_replayed_signed_frames_are_never_taken():
    plant = Plant(Scenario())
    proto = Px4Protocol(plant, signing_key=KEY)
    plant.advance_to(HEADING_STABLE_S + 0.1)
    codec = MavlinkCodec(245, 191)
    codec.sign(KEY)
    rng = random.Random(5)
    tried = 0
    while tried < 3000:
        original = signed_arm_frame(codec)
        frame = bytearray(original)
        for _ in range(rng.randint(1, 3)):
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
        if bytes(frame) == original:  # the same bit flipped twice: not a fuzzed frame
            continue
        tried += 1
        proto.receive_datagram(bytes(frame))
        assert not plant.autopilot.armed, bytes(frame).hex()
    # pymavlink alone would now refuse this good frame: a fuzzed frame with a large timestamp had
    # been recorded as the stream's latest before its signature was checked (mavsign.harden)
    good = signed_arm_frame(codec)
    replies = proto.receive_datagram(good)
    assert plant.autopilot.armed and replies  # an intact frame is taken (and answered, signed)
    assert plant.autopilot.disarm().ok
    assert proto.receive_datagram(good) == [] and not plant.autopilot.armed  # a replay is not


def test_over_udp_an_unsigned_client_cannot_arm_and_a_signed_companion_flies(tmp_path):
    kf = key_file(tmp_path)
    c = MavClient()
    with SimProcess(c.port, "--signing-key-file", str(kf), speed=flight_speed(10.0)) as sim:
        assert "signing required" in sim.banner
        c.wait(lambda m: m.get_type() == "HEARTBEAT", 10.0, "a heartbeat")  # parsed, not verified
        c.wait_vehicle_time(HEADING_STABLE_S + 0.5 - c.time_s)
        c.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        with pytest.raises(AssertionError):
            c.wait(lambda m: m.get_type() == "COMMAND_ACK", 2.0, "an answer")
        assert not c.latest["HEARTBEAT"].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        c.close()
    plan = tmp_path / "short.toml"
    plan.write_text('name = "short"\n[identification]\nsettle_s = 1.0\nsteps = [[1.0, 3.0], [0.0, 3.0]]\n')
    from swingdamp.sim.process import free_udp_port
    port = free_udp_port()
    with SimProcess(port, "--signing-key-file", str(kf), speed=flight_speed(10.0)):
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "swingdamp.cli", "fly", "--plan", str(plan), "--connect",
                            f"udpin://127.0.0.1:{port}", "--out", str(tmp_path / "out"), "--signing-key-file",
                            str(kf), "--json"], cwd=ROOT, capture_output=True, text=True, timeout=120,
                           env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1])["status"] == "ok" and time.monotonic() - t0 < 120
