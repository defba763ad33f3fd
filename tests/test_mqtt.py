"""MQTT with a real mosquitto: telemetry, status, events and the result arrive in order and at
rate; ``abort`` over MQTT lands the vehicle (over UDP); a broker that is down at the start or
killed mid-flight changes nothing in the flight log (lockstep: byte for byte); an
unauthenticated client's command is refused by the broker; pause/resume hold the step schedule;
the bounded queue counts its drops."""

import asyncio
import hashlib
import json
import math
import tomllib

import aiomqtt
import pytest
from hypothesis import given, strategies as st

from swingdamp.cli import link_vehicle, fly
from swingdamp.mission import MissionStatus
from swingdamp.sim.lockstep import lockstep_vehicle
from swingdamp.telemetry.mqtt import COMMANDS, MqttBridge, MqttUrlError, parse_command, parse_mqtt_url, telemetry_payload
from swingdamp.plan.flight_plan import PlanError, plan_from_mapping
from swingdamp.flights.common import AbortRequest, Progress
from swingdamp.sim.params import Scenario
from swingdamp.sim.process import ROOT, SimProcess, free_udp_port
from tests.sim_process import flight_speed, mission_why
from tests.id_flights import short_id_plan
from tests.mqtt_broker import OPENSSL, Broker, free_tcp_port, needs_mosquitto

SEED = 5


def short_plan(mqtt_url: str | None = None, count: int = 8, connection: str | None = None):
    return short_id_plan(count, connection, **({"mqtt": {"url": mqtt_url}} if mqtt_url else {}))


def lockstep_factory(plan):
    async def make():
        return lockstep_vehicle(plan, Scenario(seed=SEED))
    return make


def sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class Subscriber:
    """A test client on ``swingdamp/1/#`` keeping every message as (topic suffix, payload)."""

    def __init__(self, port: int, on_message=None, **auth):
        self.port, self.auth, self.on_message = port, auth, on_message
        self.messages: list[tuple[str, bytes]] = []
        self.ready = asyncio.Event()
        self.client = None

    async def run(self):
        async with aiomqtt.Client("127.0.0.1", self.port, **self.auth) as c:
            self.client = c
            await c.subscribe("swingdamp/1/#", qos=1)
            self.ready.set()
            async for m in c.messages:
                item = (str(m.topic).split("/", 2)[2], bytes(m.payload))
                self.messages.append(item)
                if self.on_message is not None:
                    await self.on_message(self, *item)

    def of(self, suffix: str) -> list[bytes]:
        return [p for t, p in self.messages if t == suffix]

    async def wait_for(self, suffix: str, timeout_s: float = 10.0) -> bytes:
        for _ in range(int(timeout_s / 0.05)):
            if self.of(suffix):
                return self.of(suffix)[-1]
            await asyncio.sleep(0.05)
        raise AssertionError(f"no {suffix} message within {timeout_s} s: {self.messages[-5:]}")


async def retained_result(port: int, timeout_s: float = 10.0, **auth) -> dict:
    sub = Subscriber(port, **auth)
    task = asyncio.create_task(sub.run())
    try:
        return json.loads(await sub.wait_for("result", timeout_s))
    finally:
        task.cancel()


async def fly_watched(port: int, factory, plan, out, on_message=None, **auth):
    """The mission flown with a subscriber on the broker from before takeoff until the result."""
    sub = Subscriber(port, on_message=on_message, **auth)
    task = asyncio.create_task(sub.run())
    await sub.ready.wait()
    result = await fly(factory, plan, out, quiet=True)
    await sub.wait_for("result")
    task.cancel()
    return result, sub


def fly_over_udp(broker, plan, port: int, out, on_message):
    """The mission against the plant as its own process (10x, or what the machine sustains) over
    UDP, watched on ``broker``, which is stopped afterwards."""
    try:
        with SimProcess(port, "--seed", str(SEED), speed=flight_speed(10.0)):
            return asyncio.run(fly_watched(broker.port, link_vehicle(plan), plan, out, on_message))
    finally:
        broker.stop()


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    """The same short identification flight in lockstep without MQTT: the reference log."""
    out = tmp_path_factory.mktemp("mqtt-baseline")
    plan = short_plan()
    result = asyncio.run(fly(lockstep_factory(plan), plan, out, quiet=True))
    assert result.status is MissionStatus.OK, result.status_text
    return sha256(out / "identification.csv")


# ---------------------------------------------------------------- plain values


def test_broker_urls():
    s = parse_mqtt_url("mqtt://pilot:p%40ss@broker.local:1999")
    assert (s.host, s.port, s.username, s.password, s.tls) == ("broker.local", 1999, "pilot", "p@ss", False)
    assert parse_mqtt_url("mqtts://h").port == 8883 and parse_mqtt_url("mqtt://h").port == 1883
    assert s.redacted_url() == "mqtt://pilot:***@broker.local:1999"
    for bad in ("http://h", "mqtt://", "mqtt://h:99999", "mqtt://h/topic", "h:1883"):
        with pytest.raises(MqttUrlError):
            parse_mqtt_url(bad)
    with pytest.raises(MqttUrlError):
        parse_mqtt_url("mqtt://h", vehicle_id="a/b")


def test_a_plan_never_logs_the_broker_password():
    plan = short_plan("mqtt://pilot:s3cret@127.0.0.1:1883")
    assert "s3cret" not in json.dumps(plan.as_dict()) and plan.mqtt_settings().password == "s3cret"
    with pytest.raises(PlanError, match="mqtt.url"):
        short_plan("mqtt://127.0.0.1:notaport")


@given(st.binary(max_size=64))
def test_any_command_payload_parses_to_a_command_or_none(payload):
    assert parse_command(payload) in (*COMMANDS, None)


def test_command_forms():
    assert parse_command(b" ABORT\n") == "abort" and parse_command(b'{"command": "pause"}') == "pause"
    assert parse_command(b"land now") is None and parse_command(b'{"cmd": 1}') is None


def test_telemetry_is_strict_json():
    p = Progress("damping LQR", 2, 4, 12.3456, (1.0, math.nan), (0.98, 0.01), (3.2, -0.1), "OFFBOARD")
    d = json.loads(telemetry_payload(p, 7))
    assert d["v_sp_mps"] == [1.0, None] and d["seq"] == 7 and d["mode"] == "OFFBOARD"


def test_the_bounded_queue_counts_what_it_drops():
    """No broker at all: nothing waits, the queue holds queue_size messages and counts the rest."""
    warnings = []

    async def main():
        settings = parse_mqtt_url(f"mqtt://127.0.0.1:{free_tcp_port()}", queue_size=10)
        bridge = MqttBridge(settings, warn=warnings.append)
        bridge.FLUSH_S = 0.2
        async with bridge:
            for i in range(100):
                bridge.progress(Progress("identification", 1, 8, i * 0.1, (0, 0), (0, 0), (0, 0), "OFFBOARD"))
            await asyncio.sleep(0.3)
            assert bridge.dropped == 100 - 8  # the 'online' and 'identification' statuses hold two places
        return bridge
    bridge = asyncio.run(main())
    assert any("unreachable" in w for w in warnings) and bridge.published == 0


# ---------------------------------------------------------------- a real broker


@needs_mosquitto
def test_telemetry_status_events_and_result_arrive_in_order_and_at_rate(tmp_path):
    broker = Broker(tmp_path / "broker").start()
    plan = short_plan(broker.url)
    try:
        result, sub = asyncio.run(fly_watched(broker.port, lockstep_factory(plan), plan, tmp_path / "run"))
    finally:
        broker.stop()
    assert result.status is MissionStatus.OK
    tel = [json.loads(p) for p in sub.of("telemetry")]
    assert [d["seq"] for d in tel] == list(range(1, len(tel) + 1))  # in order, none lost
    t = [d["t_s"] for d in tel]
    assert all(b > a for a, b in zip(t, t[1:]))
    rate = (len(t) - 1) / (t[-1] - t[0])
    assert 9.7 <= rate <= 10.3, rate  # 10 Hz of vehicle time
    assert len(tel) >= 10 * result.identification.flown_s * 0.95
    status = [p.decode() for p in sub.of("status")]
    order = ["online", "connecting", "identification", "report", "ok", "offline"]
    it = iter(status)
    assert all(any(s == want for s in it) for want in order), status
    texts = [json.loads(p)["text"] for p in sub.of("events")]
    assert any("arming" in x for x in texts) and any("landed and disarmed" in x for x in texts)
    summary = json.loads(sub.of("result")[-1])
    assert summary["status"] == "ok" and summary["mqtt"]["dropped"] == 0 and summary["rows"] == result.rows


@needs_mosquitto
def test_abort_over_mqtt_lands_the_vehicle_over_udp(tmp_path):
    broker = Broker(tmp_path / "broker").start()
    port = free_udp_port()
    plan = short_plan(broker.url, count=12, connection=f"udpin://127.0.0.1:{port}")
    sent = []

    async def on_message(sub, topic, payload):
        if topic == "telemetry" and not sent and json.loads(payload)["step"] >= 2:
            sent.append(json.loads(payload)["t_s"])
            await sub.client.publish("swingdamp/1/cmd", b"abort", qos=1)
    result, sub = fly_over_udp(broker, plan, port, tmp_path / "run", on_message)
    assert sent, "the flight never reached step 2"
    assert result.status is MissionStatus.INTERRUPTED and "aborted over MQTT" in result.reason, mission_why(result)
    assert result.identification is None or result.identification.flown_s < 40.0
    texts = [json.loads(p)["text"] for p in sub.of("events")]
    assert any("abort" in x for x in texts) and any("landed and disarmed" in x for x in texts), texts
    assert json.loads(sub.of("result")[-1])["status"].startswith("interrupted")


@needs_mosquitto
def test_a_broker_killed_mid_flight_changes_nothing_in_the_flight_log(tmp_path, baseline, capfd):
    broker = Broker(tmp_path / "broker").start()
    plan = short_plan(broker.url)
    killed = []

    async def on_message(sub, topic, payload):
        if topic == "telemetry" and not killed and json.loads(payload)["step"] >= 3:
            killed.append(json.loads(payload)["t_s"])
            broker.kill()
            await asyncio.sleep(0.3)
            broker.start()  # back on the same port: the bridge reconnects with backoff

    async def main():
        sub = Subscriber(broker.port, on_message=on_message)
        task = asyncio.create_task(sub.run())
        await sub.ready.wait()
        result = await fly(lockstep_factory(plan), plan, tmp_path / "run", quiet=True)
        task.cancel()
        return result, await retained_result(broker.port)
    try:
        result, summary = asyncio.run(main())
    finally:
        broker.stop()
    assert killed and result.status is MissionStatus.OK
    assert sha256(tmp_path / "run" / "identification.csv") == baseline
    assert summary["status"] == "ok" and result.mqtt.connects >= 2  # the result came through the new broker
    err = capfd.readouterr().err
    assert "unreachable" in err and "reconnected" in err


@needs_mosquitto
def test_a_broker_down_at_the_start_changes_nothing_in_the_flight_log(tmp_path, baseline, capfd):
    broker = Broker(tmp_path / "broker")
    plan = short_plan(broker.url)

    async def main():
        async def later():
            await asyncio.sleep(1.0)
            broker.start()
        starter = asyncio.create_task(later())
        result = await fly(lockstep_factory(plan), plan, tmp_path / "run", quiet=True)
        await starter
        return result, await retained_result(broker.port)
    try:
        result, summary = asyncio.run(main())
    finally:
        broker.stop()
    assert result.status is MissionStatus.OK
    assert sha256(tmp_path / "run" / "identification.csv") == baseline
    assert summary["status"] == "ok"
    assert "unreachable" in capfd.readouterr().err


@needs_mosquitto
def test_an_unauthenticated_clients_command_is_refused_by_the_broker(tmp_path):
    broker = Broker(tmp_path / "broker", users={"pilot": "s3cret"}).start()
    plan = short_plan(f"mqtt://pilot:s3cret@127.0.0.1:{broker.port}")
    refusals = []

    async def intruder(**auth):
        try:
            async with aiomqtt.Client("127.0.0.1", broker.port, timeout=5, **auth) as c:
                await c.publish("swingdamp/1/cmd", b"abort", qos=1)
        except aiomqtt.MqttError as exc:
            refusals.append(str(exc))

    async def main():
        sub = Subscriber(broker.port, username="pilot", password="s3cret")
        task = asyncio.create_task(sub.run())
        await sub.ready.wait()
        flight = asyncio.create_task(fly(lockstep_factory(plan), plan, tmp_path / "run", quiet=True))
        await sub.wait_for("telemetry")
        await intruder()
        await intruder(username="pilot", password="wrong")
        result = await flight
        await sub.wait_for("result")
        task.cancel()
        return result
    try:
        result = asyncio.run(main())
    finally:
        broker.stop()
    assert len(refusals) == 2 and all("authori" in r.lower() for r in refusals), refusals
    assert result.status is MissionStatus.OK and result.mqtt.commands == []


@needs_mosquitto
def test_pause_and_resume_over_mqtt_hold_the_step_schedule(tmp_path):
    """Over UDP (in lockstep the plant outruns the broker's round trip by tens of vehicle seconds)."""
    broker = Broker(tmp_path / "broker").start()
    port = free_udp_port()
    plan = short_plan(broker.url, connection=f"udpin://127.0.0.1:{port}")
    marks = {}

    async def on_message(sub, topic, payload):
        if topic != "telemetry":
            return
        d = json.loads(payload)
        if "pause" not in marks and d["step"] >= 2:
            marks["pause"] = d["t_s"]
            await sub.client.publish("swingdamp/1/cmd", b"pause", qos=1)
        elif "pause" in marks and "resume" not in marks and d["stage"].endswith("(paused)") and \
                d["t_s"] >= marks.setdefault("held", d["t_s"]) + 3.0:
            marks["resume"] = d["t_s"]
            await sub.client.publish("swingdamp/1/cmd", json.dumps({"command": "resume"}).encode(), qos=1)
    result, sub = fly_over_udp(broker, plan, port, tmp_path / "run", on_message)
    assert result.status is MissionStatus.OK and result.mqtt.commands == ["pause", "resume"], mission_why(result)
    paused = [json.loads(p) for p in sub.of("telemetry") if json.loads(p)["stage"].endswith("(paused)")]
    assert paused and all(d["v_sp_mps"] == [0.0, 0.0] for d in paused)  # hovering while paused
    held = paused[-1]["t_s"] - paused[0]["t_s"]
    assert held >= 3.0
    # the schedule resumed where it stood: every step was flown, the flight took the pause longer
    assert result.identification.planned_s <= result.identification.flown_s <= result.identification.planned_s + 1.0
    log_s = result.rows * plan.sample_time_s
    assert log_s >= result.identification.planned_s + held - 0.5


@needs_mosquitto
@pytest.mark.skipif(OPENSSL is None, reason="openssl is not installed (it makes the test broker's certificate)")
def test_mqtt_over_tls_with_the_brokers_ca(tmp_path):
    import ssl

    broker = Broker(tmp_path / "broker", tls=True).start()
    data = tomllib.loads((ROOT / "flightplans" / "id_only.toml").read_text())
    data["identification"]["generated"]["count"] = 6
    data["mqtt"] = {"url": broker.url, "ca_file": str(broker.ca_file)}
    plan = plan_from_mapping(data, "tls")
    ctx = ssl.create_default_context(cafile=str(broker.ca_file))

    async def main():
        sub = Subscriber(broker.port, tls_context=ctx)
        task = asyncio.create_task(sub.run())
        await sub.ready.wait()
        result = await fly(lockstep_factory(plan), plan, tmp_path / "run", quiet=True)
        summary = json.loads(await sub.wait_for("result"))
        task.cancel()
        plain = None
        try:  # a client that does not speak TLS gets nowhere
            async with aiomqtt.Client("127.0.0.1", broker.port, timeout=3):
                pass
        except aiomqtt.MqttError as exc:
            plain = exc
        return result, summary, plain
    try:
        result, summary, plain = asyncio.run(main())
    finally:
        broker.stop()
    assert result.status is MissionStatus.OK and summary["status"] == "ok"
    assert summary["mqtt"]["connects"] == 1 and plain is not None
