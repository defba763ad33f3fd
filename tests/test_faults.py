"""Damping over a faulty link (DESIGN.md S8): the seeded fault line itself, and whole missions
in lockstep through it (sensor noise on): latency with jitter and loss, long latency, a blackout."""

import asyncio
import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from swingdamp.fit.model import ModelKind
from swingdamp.fit.pipeline import fit_logs
from swingdamp.logs import read_log
from swingdamp.mission import MissionStatus, run_mission
from swingdamp.plan.flight_plan import load_plan, plan_from_mapping
from swingdamp.sim.lockstep import LockstepVehicle
from swingdamp.sim.autopilot import NavState
from swingdamp.sim.faults import DelayLine, LinkFaults
from swingdamp.sim.params import PayloadParams, Scenario
from swingdamp.sim.plant import Plant
from swingdamp.sim.process import ROOT
from tests.id_flights import id_flight
from swingdamp.plan.flight_plan import DEFAULT_SAMPLE_TIME_S

MQ, G = 0.796, 9.80665


def period(mp, length):
    return 2 * math.pi / math.sqrt(G * (MQ + mp) / (MQ * length))


# ---------------------------------------------------------------------- the fault line

def run_line(faults, n=20000, dt=0.001):
    line = DelayLine(faults)
    out = []
    for i in range(n + int(1.0 / dt)):  # then a second more for the last ones to arrive
        if i < n:
            line.push(i.to_bytes(4, "little"), i * dt)
        out += [(i * dt, int.from_bytes(d, "little")) for d in line.due(i * dt)]
    return line, out


def test_loss_latency_and_jitter_are_as_asked_and_seeded():
    f = LinkFaults(latency_s=0.025, jitter_s=0.010, loss=0.2, seed=3)
    line, out = run_line(f)
    assert line.stats.lost / line.stats.pushed == pytest.approx(0.2, abs=0.015)
    lat = np.array(line.stats.latencies_s)
    assert 0.015 - 0.005 <= lat.min() and lat.max() <= 0.035 + 0.005 and np.median(lat) == pytest.approx(0.025, abs=0.002)
    order = [i for _, i in out]
    assert order != sorted(order)  # jitter reorders ...
    assert run_line(f)[1] == out  # ... the same way for the same seed
    _, kept = run_line(LinkFaults(latency_s=0.025, jitter_s=0.010, keep_order=True))
    assert [i for _, i in kept] == sorted(i for _, i in kept)


def test_bursty_loss_comes_in_bursts_of_the_asked_length():
    line, out = run_line(LinkFaults(loss=0.2, burst=5.0, seed=1), n=50000)
    got = sorted(i for _, i in out)
    gaps = np.diff(got) - 1
    bursts = gaps[gaps > 0]
    assert line.stats.lost / line.stats.pushed == pytest.approx(0.2, abs=0.03)
    assert bursts.mean() == pytest.approx(5.0, rel=0.15)


def test_blackouts_lose_everything_inside_them():
    line, out = run_line(LinkFaults(blackouts=((10.0, 2.0),)), n=4000, dt=0.005)
    times = [i * 0.005 for _, i in out]
    assert not any(10.0 <= t < 12.0 for t in times) and len(out) == 4000 - 400


@given(st.floats(0, 0.1), st.floats(0, 0.05), st.floats(0, 0.9), st.floats(1, 10), st.floats(0, 0.5),
       st.floats(0, 0.5), st.integers(0, 2 ** 16))
def test_the_line_accounts_for_every_datagram(latency, jitter, loss, burst, dup, corrupt, seed):
    f = LinkFaults(latency_s=latency, jitter_s=jitter, loss=loss, burst=burst, duplicate=dup, corrupt=corrupt,
                   seed=seed)
    line, out = run_line(f, n=300)
    s = line.stats
    assert s.delivered == len(out) == s.pushed - s.lost + s.duplicated
    assert all(x >= -1e-12 for x in s.latencies_s) and max(s.latencies_s, default=0) <= latency + jitter + 0.005


# ---------------------------------------------------------------------- missions through it

def faulty(latency, jitter, loss=0.0, blackouts=(), seed=1):
    return LinkFaults(latency_s=latency, jitter_s=jitter, loss=loss, blackouts=blackouts, seed=seed)


class Said:
    def __init__(self):
        self.lines: list[str] = []

    def say(self, text: str) -> None:
        self.lines.append(text)


PID_ONLY = {"name": "pid", "damping": {"controllers": ["PID"], "settle_s": 1.0, "steps": [[1.0, 3.0], [0.0, 3.0]]}}


def without_timesync_answers(vehicle, until_s: float = math.inf) -> None:
    """The plant answers no TIMESYNC of the companion's before vehicle time ``until_s``."""
    from pymavlink.dialects.v20 import common as mavlink
    receive, parse, plant = vehicle.protocol.receive_datagram, mavlink.MAVLink(None), vehicle.plant

    def answers(data):
        out = receive(data)
        if plant.time_s >= until_s:
            return out
        return [f for f in out if not any(m.get_type() == "TIMESYNC" for m in parse.parse_buffer(f) or [])]
    vehicle.protocol.receive_datagram = answers


def test_a_plan_without_identification_waits_for_the_links_round_trip_before_designing(tmp_path):
    """No identification: the design comes about 1.5 s of vehicle time after connecting (over UDP
    at 5x, 0.3 s of wall time: one or two of the session's 5 Hz TIMESYNCs). Here none is answered
    before 2 s; the mission waits for three round trips, so the 25 ms link is designed for as
    25 ms (before, as 0 ms: test_the_udp_fault_proxy_carries_a_real_flight_and_its_latency's
    failure under load)."""
    vehicle = LockstepVehicle(Plant(Scenario(seed=2)), faults=faulty(0.025, 0.0), sample_time_s=DEFAULT_SAMPLE_TIME_S)
    without_timesync_answers(vehicle, until_s=2.0)
    said = Said()
    result = asyncio.run(run_mission(vehicle, plan_from_mapping(PID_ONLY, "pid"), tmp_path, events=said,
                                     report=False))
    assert result.status is MissionStatus.OK, result.status_text
    assert abs(result.loop_latency_s - 0.025) <= 0.002, (result.loop_latency_s, said.lines)


def test_an_autopilot_that_answers_no_timesync_flies_with_its_latency_unknown_and_said(tmp_path):
    """The design's round trip is never made up: with no TIMESYNC answer at all the mission says
    so, designs for none, and reports the latency as unknown (null), not as 0 ms."""
    from swingdamp.mission import RTT_WAIT_S, json_clean

    vehicle = LockstepVehicle(Plant(Scenario(seed=2)), sample_time_s=DEFAULT_SAMPLE_TIME_S)
    without_timesync_answers(vehicle)
    said = Said()
    result = asyncio.run(run_mission(vehicle, plan_from_mapping(PID_ONLY, "pid"), tmp_path, events=said,
                                     report=False))
    assert result.status is MissionStatus.OK, result.status_text
    assert math.isnan(result.loop_latency_s) and json_clean(result.summary())["loop_latency_ms"] is None
    assert f"0 TIMESYNC round trip(s) measured in {RTT_WAIT_S:g} s (0 dropped across stalls of the companion's " \
           f"own loop)" in said.lines, said.lines
    assert any(line.startswith("warning: no TIMESYNC round trip measured") for line in said.lines), said.lines


def test_the_whole_mission_through_25_ms_jitter_and_20_percent_loss(tmp_path):
    plan = load_plan(ROOT / "flightplans" / "id_then_damp.toml")
    s1 = Scenario(payload=PayloadParams(mass_kg=0.3, cable_length_m=2.0), seed=4)
    vehicle = LockstepVehicle(Plant(s1), faults=faulty(0.025, 0.010, 0.2), sample_time_s=DEFAULT_SAMPLE_TIME_S)
    result = asyncio.run(run_mission(vehicle, plan, tmp_path, report=False))
    assert result.status is MissionStatus.OK, result.status_text
    # the latency the companion measured (TIMESYNC round trips) is the one injected
    assert abs(result.loop_latency_s - 0.025) <= 0.005, result.loop_latency_s
    c = result.controllers
    for name in ("LQR", "MPC"):
        assert c[name]["swing_settling_s"] <= 2 * period(0.3, 2.0), (name, c[name])
        assert c[name]["overshoot"] <= 0.20, (name, c[name])
    log = read_log(result.log)  # identification through the loss: on the grid, gaps filled and flagged
    assert np.allclose(np.diff(log["t"]), 0.03) and log["filled"].sum() > 10
    lag = log["t_meas"] - log["t"]  # the autopilot's own timestamps, kept: at or just after each tick
    assert np.all((lag >= -1e-9) & (lag < 0.1))
    assert result.fits["delay"].nmae < 0.04


@pytest.fixture(scope="module")
def default_models():
    log = id_flight(0.2, 1.0)
    return {ModelKind.DELAY: fit_logs([log], "dmdc")[0], ModelKind.PHYSICAL: fit_logs([log], "greybox")[0]}


DAMP = {"name": "faulty", "safety": {"max_horizontal_speed_mps": 2.5, "geofence_radius_m": 60.0},
        "damping": {"controllers": ["LQR", "MPC"], "settle_s": 5.0,
                    "steps": [[1.0, 15.0], [0.0, 10.0], [-1.0, 15.0], [0.0, 10.0]]}}


def test_the_default_payload_through_25_ms_and_20_percent_loss(tmp_path, default_models):
    vehicle = LockstepVehicle(Plant(Scenario(seed=5)), faults=faulty(0.025, 0.010, 0.2), sample_time_s=DEFAULT_SAMPLE_TIME_S)
    result = asyncio.run(run_mission(vehicle, plan_from_mapping(DAMP), tmp_path, models=default_models, report=False))
    assert result.status is MissionStatus.OK, result.status_text
    for name, fig in result.controllers.items():
        assert fig["swing_settling_s"] <= 2 * period(0.2, 1.0) and fig["overshoot"] <= 0.20, (name, fig)


def test_50_ms_with_jitter_still_settles_or_hands_back_never_aborts(tmp_path, default_models):
    vehicle = LockstepVehicle(Plant(Scenario(seed=6)), faults=faulty(0.050, 0.025), sample_time_s=DEFAULT_SAMPLE_TIME_S)
    result = asyncio.run(run_mission(vehicle, plan_from_mapping(DAMP), tmp_path, models=default_models, report=False))
    assert result.status in (MissionStatus.OK, MissionStatus.DEGRADED), result.status_text
    assert "safety" not in result.reason
    for r in result.damping:
        assert r.handed_back or result.controllers[r.name]["swing_settling_s"] <= 3 * period(0.2, 1.0), r


def test_a_2_s_blackout_mid_damping_the_companion_and_the_autopilot_agree(tmp_path, default_models):
    vehicle = LockstepVehicle(Plant(Scenario(seed=7)), faults=faulty(0.0, 0.0, blackouts=((40.0, 2.0),)), sample_time_s=DEFAULT_SAMPLE_TIME_S)
    plan = plan_from_mapping({**DAMP, "damping": {**DAMP["damping"], "controllers": ["MPC"]}})
    result = asyncio.run(run_mission(vehicle, plan, tmp_path, models=default_models, report=False))
    ap = vehicle.plant.autopilot
    assert result.status is MissionStatus.FAILED and result.reason.startswith("link lost")
    assert "the link came back: the autopilot was in RTL (its offboard-loss failsafe)" in result.reason
    assert ap.failsafe and ap.nav_state == NavState.AUTO_RTL
    assert any("offboard signal lost" in text for _, _, text in ap.events)
    log = read_log(result.damping[0].log)
    assert log["t"][-1] < 41.0  # the companion stopped commanding within the watchdog's 0.5 s


def test_the_udp_fault_proxy_carries_a_real_flight_and_its_latency(tmp_path):
    """`python -m swingdamp.sim.faults` between `python -m swingdamp.sim --speed 5` (or what the machine sustains)
    and `swingdamp fly`: 20 ms each way in vehicle time (4 ms of wall time at 5x) and 10 % loss; the flight completes and the
    companion measures at least the latency injected (loopback adds its own, and on a busy
    machine a scheduling hiccup of the three processes counts five times in vehicle time: the
    exact figure is checked in lockstep above)."""
    import json
    import os
    import subprocess
    import sys

    from swingdamp.sim.process import SimProcess, free_udp_port
    from tests.sim_process import flight_speed
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    speed = flight_speed(5.0)
    proxy_port, client_port = free_udp_port(), free_udp_port()
    proxy = subprocess.Popen([sys.executable, "-m", "swingdamp.sim.faults", "--autopilot-port", f"127.0.0.1:{proxy_port}",
                              "--client", f"127.0.0.1:{client_port}", "--speed", str(speed), "--latency-ms", "20",
                              "--loss", "0.1", "--seed", "3"], cwd=ROOT, stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert "relaying" in proxy.stdout.readline()
        plan = tmp_path / "pid.toml"
        plan.write_text('name = "pid"\n[damping]\ncontrollers = ["PID"]\nsettle_s = 1.0\n'
                        'steps = [[1.0, 4.0], [0.0, 4.0]]\n')
        with SimProcess(proxy_port, speed=speed):
            r = subprocess.run([sys.executable, "-m", "swingdamp.cli", "fly", "--plan", str(plan), "--connect",
                                f"udpin://127.0.0.1:{client_port}", "--out", str(tmp_path / "out"), "--json"],
                               cwd=ROOT, capture_output=True, text=True, timeout=180, env=env)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        summary = json.loads(r.stdout.strip().splitlines()[-1])
        assert summary["status"] == "ok", summary["status"]
        print("measured one-way latency ms:", summary["loop_latency_ms"])
        assert 18.0 <= summary["loop_latency_ms"] <= 150.0, summary["loop_latency_ms"]
    finally:
        proxy.terminate()
        proxy.wait(10)
