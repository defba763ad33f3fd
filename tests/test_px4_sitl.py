"""The plant as PX4 SITL's external simulator (issue 17): the simulator_mavlink protocol over a
real TCP socket against a stand-in for PX4 (it answers every HIL_SENSOR with motor outputs, as
PX4's mixer does in lockstep), and real PX4 when a build is there ($PX4_SITL_DIR)."""

import asyncio
import math
import os
import socket
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from swingdamp.sim.hil import FIELDS_IMU_MAG_BARO, GPS_HZ, STEP_US, HilSimulator, pressure_hpa, px4_parameters
from swingdamp.sim.params import GRAVITY_MPS2
from swingdamp.sim.px4_sitl import LockstepStats, serve_px4
from swingdamp.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
IRIS = load_scenario(ROOT / "scenarios" / "px4_iris.toml")
M = mavlink


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_sensors_are_the_plant_at_rest_on_the_ground():
    sim = HilSimulator(IRIS)
    sensor, gps = sim.sensor_messages()
    assert sensor.get_type() == "HIL_SENSOR" and gps.get_type() == "HIL_GPS"
    assert sensor.fields_updated == FIELDS_IMU_MAG_BARO and sensor.id == 0
    assert sensor.zacc == pytest.approx(-GRAVITY_MPS2, abs=0.5) and abs(sensor.xacc) < 0.5
    assert sensor.abs_pressure == pytest.approx(pressure_hpa(IRIS.home.alt_m), abs=0.1)
    assert math.hypot(sensor.xmag, sensor.ymag) == pytest.approx(0.217, abs=0.02)  # heading north: field along x
    assert gps.fix_type == 3 and gps.lat == pytest.approx(IRIS.home.lat_deg * 1e7, abs=20)
    for _ in range(int(1e6 / GPS_HZ / STEP_US) - 1):  # the next GPS fix is 100 ms later
        sim.step()
        assert [m.get_type() for m in sim.sensor_messages()] == ["HIL_SENSOR"]
    sim.step()
    assert [m.get_type() for m in sim.sensor_messages()] == ["HIL_SENSOR", "HIL_GPS"]


def test_px4_parameters_place_the_rotors_of_the_plant():
    p = px4_parameters(IRIS)
    a = IRIS.vehicle.arm_length_m / math.sqrt(2)
    assert (p["CA_ROTOR0_PX"], p["CA_ROTOR0_PY"], p["CA_ROTOR2_PY"]) == pytest.approx((a, a, -a))
    assert p["CA_ROTOR0_KM"] > 0 > p["CA_ROTOR2_KM"] and p["THR_MDL_FAC"] == 0.0
    assert 0.3 < p["MPC_THR_HOVER"] < 0.7


def test_lockstep_over_tcp_with_a_stand_in_for_px4():
    """A client in PX4's place: HEARTBEAT, then one HIL_ACTUATOR_CONTROLS per HIL_SENSOR (armed,
    every motor at 0.62). Time advances one step per answer and the vehicle climbs."""
    port, payload_port = free_port(), free_port()

    async def run():
        stop = asyncio.Event()
        stats = LockstepStats()
        server = asyncio.create_task(serve_px4(IRIS, port, payload_port, say=lambda m: None, stop=stop, stats=stats))
        for _ in range(100):
            try:
                reader, writer = await asyncio.open_connection("127.0.0.1", port)
                break
            except OSError:
                await asyncio.sleep(0.05)
        mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        writer.write(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0, 3).pack(mav))
        parser = M.MAVLink(None)
        times, gps = [], 0
        while len(times) < 1000:
            for m in parser.parse_buffer(await reader.read(4096)) or []:
                if m.get_type() == "HIL_GPS":
                    gps += 1
                if m.get_type() != "HIL_SENSOR":
                    continue
                times.append(m.time_usec)
                last = m
                ctl = M.MAVLink_hil_actuator_controls_message(m.time_usec, [0.62] * 4 + [0.0] * 12,
                                                                M.MAV_MODE_FLAG_SAFETY_ARMED, 1)
                writer.write(ctl.pack(mav))
            await writer.drain()
        stop.set()
        writer.close()
        await server
        return times, gps, last, stats

    times, gps, last, stats = asyncio.run(asyncio.wait_for(run(), 60))
    assert all(b - a == STEP_US for a, b in zip(times, times[1:]))  # lockstep: one step per answer
    assert stats.answered >= len(times) - 2 and 35 <= gps <= 45  # 4 s of vehicle time, GPS at 10 Hz
    assert last.pressure_alt > IRIS.home.alt_m + 1.0  # 0.62 > hover (0.49): it climbed


PX4_DIR = os.environ.get("PX4_SITL_DIR")
needs_px4 = pytest.mark.skipif(not PX4_DIR or not (Path(PX4_DIR) / "build/px4_sitl_default/bin/px4").is_file(),
                               reason="real PX4 SITL is not built here: set PX4_SITL_DIR to a PX4 tree with "
                                      "build/px4_sitl_default (../shared/PX4-SITL.md says how)")


@needs_px4
def test_real_px4_boots_on_the_plant_and_answers_in_lockstep(tmp_path):
    from swingdamp.sim.px4_sitl import start_px4, stop

    proc = start_px4(PX4_DIR, tmp_path, IRIS, speed=1.0)
    try:
        stats = LockstepStats()

        async def run():
            ev = asyncio.Event()
            asyncio.get_running_loop().call_later(20.0, ev.set)
            await serve_px4(IRIS, say=lambda m: None, stop=ev, stats=stats)
        asyncio.run(run())
    finally:
        stop(proc)
    assert stats.answered > 1000, (stats.answered, (tmp_path / "px4.log").read_text()[-2000:])


@needs_px4
def test_real_px4_a_ground_stations_hold_is_a_takeover(tmp_path):
    """Real PX4 SITL (its SIH quadrotor, 1x): while `swingdamp fly` identifies in OFFBOARD, a
    second client on PX4's ground-station link (it sends to UDP 14550, listens on 18570)
    commands Hold, as in the issue "The pilot stays in charge". PX4 accepts it at once; the
    companion notices it in HEARTBEAT / CURRENT_MODE, sends nothing more and ends with exit code 4."""
    import json
    import subprocess

    from swingdamp.mission import TAKEN_OVER_EXIT_CODE
    from swingdamp.sim.px4_sitl import stop
    from tests.sim_process import MavClient
    from tests.test_takeover_flights import fly_until_a_ground_station_holds

    binary = Path(PX4_DIR) / "build" / "px4_sitl_default" / "bin" / "px4"
    env = dict(os.environ, PX4_SIMULATOR="sihsim", PX4_SIM_MODEL="sihsim_quadx", HEADLESS="1")
    px4 = subprocess.Popen([str(binary), "-d", "-i", "0", "-w", str(tmp_path), str(binary.parent.parent / "etc")],
                           cwd=tmp_path, env=env, stdout=open(tmp_path / "px4.log", "w"), stderr=subprocess.STDOUT,
                           start_new_session=True)
    gcs = MavClient(14550)
    plan = tmp_path / "id.toml"
    plan.write_text('name = "id"\n[flight]\npayload_angles = "none"\n[identification]\nsettle_s = 2.0\n'
                    'steps = [[1.0, 5.0], [0.0, 5.0], [-1.0, 5.0], [0.0, 5.0], [1.0, 5.0], [0.0, 5.0]]\n'
                    '[identification.gains]\nMPC_XY_VEL_P_ACC = 1.5\n')
    try:
        code, out, err = fly_until_a_ground_station_holds(plan, "udpin://0.0.0.0:14540", tmp_path / "out", gcs)
    finally:
        gcs.close()
        stop(px4)
    assert code == TAKEN_OVER_EXIT_CODE, out[-2000:] + err[-2000:]
    summary = json.loads(out.strip().splitlines()[-1])
    print(summary["status"], summary["taken_over"])
    assert summary["status"].startswith("interrupted: taken over (PX4 now in HOLD"), summary["status"]
    assert any("MPC_XY_VEL_P_ACC" in w and "not restored" in w for w in summary["warnings"]), summary["warnings"]
