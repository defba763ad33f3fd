"""The one flight loop end to end: the whole mission in lockstep is deterministic (byte-identical
logs and models from two runs with the same seed), and a crash in the link
vehicle's reader task ends a UDP flight with that exception's own message."""

import asyncio
import hashlib
import json
import os
import subprocess
import sys

from swingdamp.link.transports import open_link
from swingdamp.mission import MissionStatus, run_mission
from swingdamp.plan.flight_plan import load_plan
from swingdamp.link.vehicle import LinkVehicle
from swingdamp.sim.process import ROOT, SimProcess, free_udp_port
from tests.plant_helpers import short_plan_file
from tests.sim_process import flight_speed

LOGS = ("identification.csv", "damping-PID.csv", "damping-LQR.csv", "damping-MPC.csv")
MODELS = ("model-dmdc.json", "model-greybox.json")


def sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_the_whole_mission_in_lockstep_is_deterministic(tmp_path):
    """Every stage (identification, fits, PID / LQR / MPC damping) on a shortened id_then_damp:
    determinism is a property of the mechanism, not of the plan's length. The whole id_then_damp
    in lockstep is flown by test_faults.py (through a faulty link) and test_reidentification.py
    (S6), its 30-step identification by test_payloads.py on eleven payloads, and over UDP by
    test_demo.py."""
    outs = [tmp_path / "a", tmp_path / "b"]
    plan = short_plan_file(tmp_path)
    procs = [subprocess.Popen([sys.executable, "-m", "swingdamp.cli", "demo", "--plant", "inprocess", "--seed", "11",
                               "--plan", str(plan), "--out", str(out), "--json"], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
             for out in outs]  # side by side: the machine's load must not matter
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, out[-3000:] + err[-3000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["status"] == "ok" and set(summary["controllers"]) == {"PID", "LQR", "MPC"}
    for name in LOGS:
        assert sha256(outs[0] / name) == sha256(outs[1] / name), name
    for name in MODELS:  # the same model; only the path of the log it names differs
        a, b = (json.loads((o / name).read_text()) for o in outs)
        a.pop("provenance"), b.pop("provenance")
        assert a == b, name


def test_a_crash_in_the_reader_task_ends_the_flight_with_its_own_message(tmp_path):
    plan = load_plan(ROOT / "flightplans" / "id_only.toml")
    port = free_udp_port()

    async def fly():
        link = await open_link(f"udpin://127.0.0.1:{port}")
        vehicle = LinkVehicle(link, sample_time_s=plan.sample_time_s)
        feed = vehicle.session.on_message
        count = 0

        def crashing(msg, now):
            nonlocal count
            count += 1
            if count == 3000:  # some seconds into the flight
                raise RuntimeError("injected reader crash")
            return feed(msg, now)
        vehicle.session.on_message = crashing
        return await run_mission(vehicle, plan, tmp_path, report=False)

    with SimProcess(port, speed=flight_speed(10.0)):
        result = asyncio.run(asyncio.wait_for(fly(), 120))
    assert result.status is MissionStatus.FAILED
    assert result.reason == "RuntimeError: injected reader crash", result.reason
    assert "injected reader crash" in (tmp_path / "traceback.txt").read_text()


def test_ticks_missed_on_the_link_are_filled_from_the_autopilots_samples(tmp_path):
    """LOCAL_POSITION_NED lost for 0.1 s mid-flight: the log stays on the Ts grid, the missed
    ticks are interpolated from the samples around them and flagged, and the fit takes the log."""
    import numpy as np

    from swingdamp.logs import read_log
    from swingdamp.sim.lockstep import lockstep_vehicle
    from swingdamp.plan.flight_plan import plan_from_mapping
    from swingdamp.sim.params import Scenario

    plan = plan_from_mapping({"name": "lossy", "identification": {
        "settle_s": 1.0, "steps": [[1.0, 4.0], [0.0, 4.0], [-1.0, 4.0], [0.0, 4.0]]}})
    vehicle = lockstep_vehicle(plan, Scenario())
    deliver = vehicle._deliver
    lost = []

    def lossy(frames):  # the plant's frames; LOCAL_POSITION_NED vanishes for 0.1 s at t = 12 s
        if 12.0 <= vehicle.plant.time_s < 12.1:
            kept = [f for f in frames if f[7] != 32]  # MAVLink 2 msgid low byte: 32 = LOCAL_POSITION_NED
            lost.extend(f for f in frames if f[7] == 32)
            frames = kept
        deliver(frames)
    vehicle._deliver = lossy
    result = asyncio.run(run_mission(vehicle, plan, tmp_path, report=False))
    assert result.status is MissionStatus.OK and len(lost) >= 3  # 0.1 s of positions at 1/Ts
    log = read_log(result.log)
    assert np.allclose(np.diff(log["t"]), 0.03) and 3 <= log["filled"].sum() <= 4
    assert result.identification.filled == log["filled"].sum()
    filled = log["filled"] == 1
    assert np.all(np.abs(np.diff(log["v_n"])[filled[1:]]) < 0.1)  # interpolated, not held or zero
