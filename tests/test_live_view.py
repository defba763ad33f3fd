"""The live Foxglove view and run.mcap (issue 28): a WebSocket client subscribed during a lockstep
and a UDP flight sees every channel advertised with its schema, messages at the stated rates and
the CSV log's values row for row (same vehicle time); run.mcap read back with ``mcap`` equals the
CSVs, and is readable up to its last flushed second when the run is killed; ``swingdamp export
--mcap`` makes the same row messages from the CSVs; a client that connects and stalls changes
nothing in the flight log (sha256); bad addresses are one line."""

from __future__ import annotations

import asyncio
import csv
import dataclasses
import hashlib
import io
import json
import math
import shutil
import socket
import time
import tomllib

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Channel as McapChannel, Message as McapMessage

from swingdamp.cli import fly, main
from swingdamp.telemetry.live_view import (ESTIMATE_FIELDS, ROW_TOPICS, SETPOINT_FIELDS, STATE_FIELDS, SWING_FIELDS,
                                 FoxgloveSettings, LiveView, LiveViewError, RowEncoder, channel_specs,
                                 parse_listen, payload_offset_ned, quaternion_nwu)
from swingdamp.logs import COLUMNS, ROW_SINK, read_log
from swingdamp.telemetry.mcap_export import run_logs
from swingdamp.mission import MissionStatus
from swingdamp.sim.lockstep import lockstep_vehicle
from swingdamp.plan.flight_plan import PlanError, plan_from_mapping
from swingdamp.sim.params import Scenario
from swingdamp.sim.process import ROOT, SimProcess, free_udp_port
from tests.sim_process import flight_speed, mission_why
from tests.foxglove_client import FoxgloveClient
from tests.id_flights import short_id_plan

SEED = 5
TOPICS = set(channel_specs(0.03))
FIELDS = {"/vehicle/state": STATE_FIELDS, "/swing": SWING_FIELDS, "/setpoints": SETPOINT_FIELDS}


def short_plan(count: int = 3, listen: str = "", connection: str | None = None):
    return short_id_plan(count, connection, **({"foxglove": {"listen": listen}} if listen else {}))


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sha256(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def fly_lockstep(out, client_of=None, **plan_kw):
    """The short identification flight in lockstep; ``client_of(port)`` -> a client connected and
    subscribed before the vehicle exists (so that it misses nothing)."""
    port = free_tcp_port() if client_of is not None else None
    plan = short_plan(listen=f"127.0.0.1:{port}" if port else "", **plan_kw)
    client = client_of(port) if client_of is not None else None

    async def make():
        if client is not None:
            await asyncio.to_thread(client.start)
            # start() returns once the subscription is sent: wait until the server's thread has
            # seen it on every channel, or the first stage's message can go out before (under load)
            live, deadline = ROW_SINK.get(), time.monotonic() + 30.0
            while len(live.joined_s) < len(client.channels) and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
        return lockstep_vehicle(plan, Scenario(seed=SEED))
    result = asyncio.run(fly(make, plan, out, quiet=True))
    if client is not None:
        client.stop()
    assert result.status is MissionStatus.OK, result.status_text
    return result, client


def csv_rows(run_dir):
    """[(log name, {column: text})] of every row of the run's flight logs, in flight order."""
    out = []
    for path in run_logs(run_dir):
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                out.append((path.name, row))
    return out


def value(text: str):
    f = float(text)
    return f if math.isfinite(f) else None


def expected(topic: str, row: dict) -> dict:
    return {name: (row[col] if col in ("mode", "stage") else value(row[col])) for name, col in FIELDS[topic]}


def mcap_messages(path) -> list[tuple[str, int, dict]]:
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, json.loads(m.data)) for _, ch, m in make_reader(f).iter_messages()]


def check_rows_equal_csv(messages: dict[str, list[tuple[int, dict]]], rows) -> None:
    """Every row channel has one message per CSV row, at its vehicle time, with its values."""
    for topic in FIELDS:
        got = messages[topic]
        assert len(got) == len(rows), (topic, len(got), len(rows))
        for (t_ns, msg), (_, row) in zip(got, rows):
            assert t_ns == round(float(row["t"]) * 1e9)
            assert {k: msg[k] for k, _ in FIELDS[topic]} == expected(topic, row)
    changes = [(name, r) for i, (name, r) in enumerate(rows)
               if i == 0 or (name, r["stage"], r["step"]) != (rows[i - 1][0], rows[i - 1][1]["stage"],
                                                               rows[i - 1][1]["step"])]
    assert [(t_ns, m["stage"], m["step"], m["log"]) for t_ns, m in messages["/controller"]] == [
        (round(float(r["t"]) * 1e9), r["stage"], float(r["step"]), name) for name, r in changes]
    assert not messages["/controller/state"]  # the autopilot's PID flew these logs: no internal values


@pytest.fixture(scope="module")
def watched(tmp_path_factory):
    """The flight with a reading client subscribed to every channel."""
    out = tmp_path_factory.mktemp("live-watched")
    result, client = fly_lockstep(out, lambda port: FoxgloveClient(f"ws://127.0.0.1:{port}", TOPICS))
    assert client.error is None, client.error
    return out, result, client


@pytest.fixture(scope="module")
def unwatched(tmp_path_factory):
    out = tmp_path_factory.mktemp("live-unwatched")
    fly_lockstep(out)
    return out


# ---------------------------------------------------------------- plain values

def test_listen_addresses():
    assert parse_listen("8765") == ("127.0.0.1", 8765)
    assert parse_listen("0.0.0.0:0") == ("0.0.0.0", 0)
    assert parse_listen("[::1]:9000") == ("::1", 9000)
    for bad in ("", "abc", "host:", ":80", "1:65536", "-1", "8765x"):
        with pytest.raises(LiveViewError):
            parse_listen(bad)
    with pytest.raises(PlanError, match="foxglove.listen"):
        plan_from_mapping({**tomllib.loads((ROOT / "flightplans" / "id_only.toml").read_text()),
                           "foxglove": {"listen": "nowhere"}})
    assert short_plan(listen="0").foxglove_settings() == FoxgloveSettings(port=0)
    assert not short_plan().foxglove_settings().serving


def test_a_bad_foxglove_value_and_a_port_in_use_are_one_line(tmp_path, capsys):
    code = main(["fly", "--plan", "id_only.toml", "--out", str(tmp_path / "a"), "--foxglove", "nope:x"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and err.startswith("swingdamp fly: --foxglove:"), err
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code = main(["demo", "--plant", "inprocess", "--plan", "id_only.toml", "--out", str(tmp_path / "b"),
                     "--foxglove", f"127.0.0.1:{port}"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "cannot listen" in err and "in use" in err, err


def test_the_encoder_gives_the_csv_text_as_json_values():
    columns = list(COLUMNS) + ["d_hat", "qp", "sensor_theta_n", "sensor_theta_e", "est_sd_n", "est_sd_e",
                               "pseudo_theta_n", "pseudo_theta_e", "payload_probability"]
    cells = [repr(0.1 * i + 1e-7) for i in range(len(columns))]
    idx = {c: i for i, c in enumerate(columns)}
    cells[idx["mode"]], cells[idx["stage"]] = 'OFF"BOARD', "damping-MPC"
    cells[idx["theta_e"]], cells[idx["d_hat"]] = "nan", "-inf"
    enc = RowEncoder(columns, {"controller": "MPC", "swing_period_s": 2.0}, "damping-MPC.csv")
    msgs = dict(enc.encode(cells))
    assert list(msgs) == list(ROW_TOPICS)
    assert [t for t, _ in enc.encode(cells)] == [t for t in ROW_TOPICS if t != "/controller"]  # no change
    decoded = {t: json.loads(m) for t, m in msgs.items()}
    row = dict(zip(columns, cells))
    for topic in FIELDS:
        assert {k: decoded[topic][k] for k, _ in FIELDS[topic]} == expected(topic, row)
    swing = decoded["/swing"]
    assert swing["source"] == "estimated"
    assert all(swing[name] == float(row[col]) for name, col in ESTIMATE_FIELDS)
    ctl, state = decoded["/controller"], decoded["/controller/state"]
    assert (ctl["controller"], ctl["log"], ctl["stage"], ctl["step"]) == ("MPC", "damping-MPC.csv", "damping-MPC",
                                                                          float(row["step"]))
    assert state == {"t_s": float(row["t"]), "controller": "MPC", "d_hat": None, "qp": float(row["qp"])}
    for topic, spec in channel_specs(0.03).items():  # every field a message has is in its schema
        if topic in decoded and "additionalProperties" not in spec["schema"]:
            assert set(decoded[topic]) <= set(spec["schema"]["properties"]), topic
    scene = json.loads(enc.scene(cells))
    assert [e["id"] for e in scene["entities"]] == ["vehicle"]  # no theta_e: no cable, no payload
    assert enc.cable_m == pytest.approx(9.80665 / math.pi ** 2)  # from the swing period, a pendulum


def test_the_scene_geometry_against_closed_forms():
    # theta_N = atan2(p_N, p_D): a payload 30 deg north of the vertical on 2 m
    n, e, d = payload_offset_ned(math.radians(30), 0.0, 2.0)
    assert (n, e, d) == pytest.approx((2 * math.sin(math.radians(30)), 0.0, 2 * math.cos(math.radians(30))))
    n, e, d = payload_offset_ned(0.3, -0.2, 1.5)
    assert math.hypot(n, e, d) == pytest.approx(1.5) and math.atan2(n, d) == pytest.approx(0.3)
    assert math.atan2(e, d) == pytest.approx(-0.2)
    # heading east (yaw 90 deg in NED) is the body's x along -y in NWU
    x, y, z, w = quaternion_nwu(0.0, 0.0, math.pi / 2)
    fwd = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    assert fwd == pytest.approx((0.0, -1.0, 0.0), abs=1e-12)
    # pitch up (nose up in FRD) is the body's x with +z in NWU
    x, y, z, w = quaternion_nwu(0.0, 0.2, 0.0)
    assert 2 * (x * z - w * y) == pytest.approx(math.sin(0.2))


# ---------------------------------------------------------------- flights

def test_every_channel_is_advertised_with_its_schema(watched):
    _, _, client = watched
    assert client.server_info["name"] == "swingdamp"
    by_topic = {c["topic"]: c for c in client.channels.values()}
    assert set(by_topic) == TOPICS
    specs = channel_specs(0.03)
    for topic, ch in by_topic.items():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema", ch
        assert ch["schemaName"] == specs[topic]["schema_name"]
        assert json.loads(ch["schema"]) == specs[topic]["schema"]


def test_live_values_equal_the_csv_row_for_row_at_the_stated_rates(watched):
    out, result, client = watched
    rows = csv_rows(out)
    assert len(rows) == result.rows > 500
    got = {t: client.of(t) for t in TOPICS}
    check_rows_equal_csv(got, rows)  # none lost: one message per row on every row channel
    t = [float(r["t"]) for _, r in rows]
    span = t[-1] - t[0]
    assert len(rows) / span == pytest.approx(1 / 0.03, rel=0.02)  # 33 Hz of vehicle time
    scene = got["/scene"]
    assert len(scene) / span == pytest.approx(10.0, rel=0.05)
    by_t = {round(float(r["t"]) * 1e9): r for _, r in rows}
    for t_ns, msg in scene:
        r, veh = by_t[t_ns], msg["entities"][0]["cubes"][0]["pose"]["position"]
        assert (veh["x"], veh["y"], veh["z"]) == pytest.approx((float(r["p_n"]), -float(r["p_e"]),
                                                                -float(r["p_d"])), abs=1e-4)
    # the identification's reference is its velocity setpoint: one message where it (or the step) changes
    key = lambda r: (r["sp_v_n"], r["sp_v_e"], r["step"])  # noqa: E731
    flown = [r for _, r in rows if r["filled"] == "0.0"]
    changes = [r for i, r in enumerate(flown) if i == 0 or key(r) != key(flown[i - 1])]
    ref = got["/reference"]
    assert [t_ns for t_ns, _ in ref] == [round(float(r["t"]) * 1e9) for r in changes]
    assert [(m["v_ref_n_mps"], m["v_ref_e_mps"], m["step"]) for _, m in ref] == [
        (value(r["sp_v_n"]), value(r["sp_v_e"]), int(float(r["step"]))) for r in changes]
    assert 3 <= len(ref) < len(rows) / 20
    stages = [m["stage"] for _, m in got["/stage"]]
    assert stages[:2] == ["connecting", "identification"] and stages[-1] == "ok", stages
    texts = [m["message"] for _, m in got["/events"]]
    assert "landed and disarmed" in texts and all(m["level"] in (2, 3, 4) for _, m in got["/events"])
    assert client.of("/events")[-1][0] >= round(t[-1] * 1e9)  # events on the vehicle's clock


def test_run_mcap_read_back_equals_the_csvs_and_the_live_messages(watched):
    out, result, client = watched
    msgs = mcap_messages(out / "run.mcap")
    by_topic = {t: [(ts, m) for tp, ts, m in msgs if tp == t] for t in TOPICS}
    check_rows_equal_csv(by_topic, csv_rows(out))
    live = {t: client.of(t) for t in TOPICS}
    for t in TOPICS:  # the same messages, every channel, the events and the stages too
        recorded = by_topic[t]
        if t in ("/events", "/stage") and live[t]:
            # what was said before the server's thread took the subscription (on a loaded
            # machine, after the first line or two) is in run.mcap only
            assert live[t][0] in recorded[:3], (t, recorded[:3], live[t][:1])
            recorded = recorded[recorded.index(live[t][0]):]
        assert recorded == live[t], t


def test_a_stalled_client_changes_nothing_in_the_flight_log(watched, unwatched, tmp_path):
    result, client = fly_lockstep(tmp_path, lambda port: FoxgloveClient(f"ws://127.0.0.1:{port}", TOPICS,
                                                                         stall=True))
    watched_out = watched[0]
    assert sha256(tmp_path / "identification.csv") == sha256(unwatched / "identification.csv") \
        == sha256(watched_out / "identification.csv")
    rows = csv_rows(tmp_path)
    check_rows_equal_csv({t: [(ts, m) for tp, ts, m in mcap_messages(tmp_path / "run.mcap") if tp == t]
                          for t in TOPICS}, rows)  # the recording lost nothing either
    assert result.live.published["/vehicle/state"] == len(rows)


def test_export_makes_the_same_row_messages_from_the_csvs(watched, tmp_path, capsys):
    out = watched[0]
    for p in out.glob("*.csv"):
        shutil.copy(p, tmp_path)
        shutil.copy(p.with_suffix(".json"), tmp_path)
    assert main(["export", str(tmp_path), "--mcap"]) == 0
    assert "run.mcap" in capsys.readouterr().out
    exported = mcap_messages(tmp_path / "run.mcap")
    recorded = mcap_messages(out / "run.mcap")
    states = [m for tp, _, m in recorded if tp == "/vehicle/state"]
    assert states and all(m["armed"] is True for m in states)  # the session's, in flight
    recorded = [(tp, ts, {**m, "armed": None} if tp == "/vehicle/state" else m)  # the CSVs do not hold it
                for tp, ts, m in recorded]
    for topic in list(ROW_TOPICS) + ["/scene"]:
        assert [m for m in exported if m[0] == topic] == [m for m in recorded if m[0] == topic], topic
    assert main(["export", str(tmp_path), "--mcap"]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "nothing"), "--mcap"]) == 2


def readable_prefix(data: bytes) -> list[McapMessage]:
    """The messages of an MCAP file cut anywhere (a killed writer): up to the last whole record."""
    topics, msgs = {}, []
    try:
        for rec in StreamReader(io.BytesIO(data), emit_chunks=False).records:
            if isinstance(rec, McapChannel):
                topics[rec.id] = rec.topic
            elif isinstance(rec, McapMessage):
                msgs.append((topics[rec.channel_id], rec))
    except (McapError, EOFError, ValueError):
        pass
    return msgs


def test_a_killed_run_keeps_its_mcap_up_to_the_last_second(watched, tmp_path):
    """What is on disk while the writer is open is what a kill -9 leaves (the process's buffers
    are lost, the file's written bytes are not): read as a writer killed mid-flight left it."""
    out = watched[0]
    log = out / "identification.csv"
    with open(log, newline="") as f:
        reader = csv.reader(f)
        columns, rows = next(reader), list(reader)
    path = tmp_path / "run.mcap"
    with LiveView(FoxgloveSettings(), None, ts_s=read_log(log).ts, mcap_path=path) as live:
        key = live.opened(log, columns, {})
        for cells in rows[:400]:  # 12 s of flight
            live.row(key, cells)
        on_disk = path.read_bytes()  # the writer is still open: no summary, no footer
        t_last = float(rows[399][0])
    msgs = [m for topic, m in readable_prefix(on_disk) if topic == "/vehicle/state"]
    assert msgs, "nothing readable in the unfinished file"
    assert msgs[-1].log_time >= round((t_last - 1.0) * 1e9)  # at most the last second missing
    assert [json.loads(m.data)["t_s"] for m in msgs] == [float(r[0]) for r in rows[:len(msgs)]]


def test_a_udp_flight_live_equals_its_csv(tmp_path):
    udp, port = free_udp_port(), free_tcp_port()
    plan = short_plan(count=2, listen=f"127.0.0.1:{port}", connection=f"udpin://127.0.0.1:{udp}")
    from swingdamp.cli import link_vehicle
    client = FoxgloveClient(f"ws://127.0.0.1:{port}", TOPICS)
    make_link = link_vehicle(plan)

    async def make():
        await asyncio.to_thread(client.start)
        return await make_link()
    with SimProcess(udp, "--seed", str(SEED), speed=flight_speed(10.0)):
        result = asyncio.run(fly(make, plan, tmp_path, quiet=True))
    client.stop()
    assert result.status is MissionStatus.OK, mission_why(result)
    assert client.error is None and {c["topic"] for c in client.channels.values()} == TOPICS
    check_rows_equal_csv({t: client.of(t) for t in TOPICS}, csv_rows(tmp_path))
    assert dataclasses.asdict(result.live.settings)["port"] == port


def test_the_shipped_layout_is_the_generated_one_and_names_our_channels():
    from swingdamp.telemetry.live_view import foxglove_layout

    text = (ROOT / "docs" / "foxglove-layout.json").read_text()
    assert text == foxglove_layout()
    panels = json.dumps(json.loads(text))
    specs = channel_specs(0.03)
    for path in ("/swing.theta_n_rad", "/vehicle/state.v_n_mps", "/reference.v_ref_n_mps", '"/scene"',
                 "/model/one_step.predicted_v_n_mps", "/model/one_step.measured_theta_n_rad",
                 "/mpc/prediction.t_pred_s[:]", "/mpc/prediction.theta_n_rad[:]"):
        topic, _, field = path.strip('"').removesuffix("[:]").partition(".")
        assert path in panels and topic in specs
        assert not field or field in specs[topic]["schema"]["properties"]


# ---------------------------------------------------------------- the MPC's predictions (a damping flight)

PRED_TOPICS = ("/mpc/prediction", "/model/one_step")


def damping_plan(listen: str = "", mcap: bool = True, controllers=("MPC",)):
    """flightplans/id_then_damp.toml cut short (12 identification steps, the MPC alone, one step
    and back), in lockstep."""
    data = tomllib.loads((ROOT / "flightplans" / "id_then_damp.toml").read_text())
    data["identification"]["generated"]["count"] = 12
    data["damping"].update(controllers=list(controllers), settle_s=3.0, steps=[[1.0, 8.0], [0.0, 5.0]])
    data["foxglove"] = {"listen": listen, "mcap": mcap}
    return plan_from_mapping(data, "short_damp")


def fly_plan(plan, out, client=None):
    async def make():
        if client is not None:
            await asyncio.to_thread(client.start)
        return lockstep_vehicle(plan, Scenario(seed=SEED))
    result = asyncio.run(fly(make, plan, out, quiet=True, report=False))
    if client is not None:
        client.stop(quiet_s=0.3)
    assert result.status is MissionStatus.OK, result.status_text
    return result


@pytest.fixture(scope="module")
def damped(tmp_path_factory):
    """The short damping mission with a client subscribed to every channel, and the same mission
    flown without any live view or recording."""
    out = tmp_path_factory.mktemp("live-damped")
    port = free_tcp_port()
    client = FoxgloveClient(f"ws://127.0.0.1:{port}", TOPICS)
    result = fly_plan(damping_plan(f"127.0.0.1:{port}"), out, client)
    assert client.error is None, client.error
    bare = tmp_path_factory.mktemp("damped-bare")
    fly_plan(damping_plan(mcap=False), bare)
    assert not (bare / "run.mcap").exists()
    return out, result, client, bare


def test_the_predictions_leave_the_flight_logs_byte_identical(damped):
    out, _, _, bare = damped
    for name in ("identification.csv", "damping-MPC.csv"):
        assert sha256(out / name) == sha256(bare / name), name


def test_mpc_predictions_are_published_at_10_hz_during_the_damping(damped):
    out, result, client, _ = damped
    specs = channel_specs(0.03)
    by_topic = {c["topic"]: c for c in client.channels.values()}
    for topic in PRED_TOPICS:
        assert json.loads(by_topic[topic]["schema"]) == specs[topic]["schema"]
        assert specs[topic]["rate_hz"] == 10.0
    rows = [r for name, r in csv_rows(out) if name == "damping-MPC.csv"]
    stepped = [float(r["t"]) for r in rows if r["filled"] == "0.0"]
    pred = client.of("/mpc/prediction")
    assert pred == [(ts, m) for tp, ts, m in mcap_messages(out / "run.mcap") if tp == "/mpc/prediction"]
    t = [m["t_s"] for _, m in pred]
    assert [ts for ts, _ in pred] == [round(x * 1e9) for x in t] and set(t) <= set(stepped)
    span = stepped[-1] - stepped[0]
    assert len(pred) / span == pytest.approx(10.0, rel=0.03)
    assert all(0.089 < b - a < 0.121 for a, b in zip(t, t[1:]))  # every 3 or 4 ticks of 30 ms
    for _, m in pred:
        d = m["delay_ticks"]
        assert d >= 1 and m["controller"] == "MPC"
        n = len(m["t_pred_s"])
        assert n == math.ceil(166 / 3) and all(len(m[k]) == n for k in ("v_n_mps", "theta_n_rad", "v_e_mps",
                                                                         "theta_e_rad"))
        assert m["t_pred_s"][0] == pytest.approx(m["t_s"] + (d + 1) * 0.03)
        assert m["t_pred_s"][1] - m["t_pred_s"][0] == pytest.approx(0.09)
    assert result.live.published["/mpc/prediction"] == len(pred)


def replayed_mpc(out, plan):
    """The flight's MPC built again from the run's model and fed the damping log's measurements
    and the step references (the /reference channel of run.mcap), tick by tick; yields (row,
    the controller, the reference) after each tick, with the setpoint it computed checked against
    the log's (the same controller, bit for bit)."""
    from swingdamp.control.base import Measurement
    from swingdamp.design.factory import build_controller
    from swingdamp.fit.model import LinearModel, ModelKind

    ctl = build_controller("MPC", {ModelKind.DELAY: LinearModel.load(out / "model-dmdc.json")}, plan, 0.0)
    refs = [(ts, (m["v_ref_n_mps"], m["v_ref_e_mps"])) for tp, ts, m in mcap_messages(out / "run.mcap")
            if tp == "/reference" and m["stage"] == "damping MPC"]
    ctl.reset()
    for _, r in (x for x in csv_rows(out) if x[0] == "damping-MPC.csv"):
        t_ns = round(float(r["t"]) * 1e9)
        ref = [v for ts, v in refs if ts <= t_ns][-1]
        m = Measurement(float(r["t"]), float(r["v_n"]), float(r["v_e"]), float(r["theta_n"]), float(r["theta_e"]))
        if r["filled"] != "0.0":
            ctl.observe(m, ref)
            continue
        a = ctl.step(m, ref)
        assert (repr(a[0]), repr(a[1])) == (r["sp_a_n"], r["sp_a_e"]), r["t"]
        yield r, ctl, ref


def test_mpc_predictions_equal_the_controllers_at_the_same_vehicle_time(damped):
    out, _, client, _ = damped
    pred = {m["t_s"]: m for _, m in client.of("/mpc/prediction")}
    seen = 0
    for r, ctl, ref in replayed_mpc(out, damping_plan()):
        m = pred.get(float(r["t"]))
        if m is None:
            continue
        seen += 1
        for axis, v_sp, name in ((ctl.north, ref[0], "n"), (ctl.east, ref[1], "e")):
            d, v, theta = axis.prediction(v_sp)
            assert d == m["delay_ticks"]
            assert m[f"v_{name}_mps"] == pytest.approx(v[::3], abs=0.51e-4)  # published to 4 decimals
            assert m[f"theta_{name}_rad"] == pytest.approx(theta[::3], abs=0.51e-4)
    assert seen == len(pred) > 50


def test_one_step_predictions_beside_what_was_measured_at_the_next_tick(damped):
    out, _, client, _ = damped
    rows = {float(r["t"]): r for name, r in csv_rows(out) if name == "damping-MPC.csv"}
    times = sorted(rows)
    one = [(t, m) for t, m in client.of("/model/one_step") if m["controller"] == "MPC"]
    pred_t = [m["t_s"] for _, m in client.of("/mpc/prediction")]
    assert len(one) >= len(pred_t) - 2 and len(one) > 50
    at = {m["predicted_at_s"] for _, m in one}
    assert at <= set(pred_t)
    errors = []
    for t_ns, m in one:
        r = rows[m["t_s"]]
        assert t_ns == round(m["t_s"] * 1e9)
        assert times[times.index(m["t_s"]) - 1] == m["predicted_at_s"]  # the next tick
        for q, unit, col in (("v", "mps", "v"), ("theta", "rad", "theta")):
            for a in "ne":
                assert m[f"measured_{q}_{a}_{unit}"] == value(r[f"{col}_{a}"])  # the log's row, exactly
        errors.append(abs(m["predicted_v_n_mps"] - m["measured_v_n_mps"]))
    assert m["model"] == "dmdc"
    # the fitted model one tick ahead: centimetres per second at most (the sensor's noise is 0.02 m/s)
    assert sorted(errors)[len(errors) // 2] < 0.03, sorted(errors)[len(errors) // 2]
    # and the value equals the replayed controller's own one-step prediction
    replay = {float(r["t"]): (ctl.north.one_step(), ctl.east.one_step()) for r, ctl, _ in
              replayed_mpc(out, damping_plan()) if float(r["t"]) in at}
    for _, m in one:
        (pv_n, pth_n), (pv_e, pth_e) = replay[m["predicted_at_s"]]
        assert (m["predicted_v_n_mps"], m["predicted_theta_n_rad"], m["predicted_v_e_mps"],
                m["predicted_theta_e_rad"]) == (pv_n, pth_n, pv_e, pth_e)


def test_the_lqrs_planar_model_one_tick_ahead_beside_what_was_measured(tmp_path):
    """The LQR records its grey box's one-step prediction (no horizon) at 10 Hz of its damping,
    beside the log's own measurement at the next stepped tick."""
    out = tmp_path
    fly_plan(damping_plan(controllers=("LQR",)), out)
    msgs = mcap_messages(out / "run.mcap")
    rows = {float(r["t"]): r for name, r in csv_rows(out) if name == "damping-LQR.csv"}
    times = sorted(rows)
    one = [m for tp, _, m in msgs if tp == "/model/one_step"]
    assert not [m for tp, _, m in msgs if tp == "/mpc/prediction"] and {m["controller"] for m in one} == {"LQR"}
    span = times[-1] - times[0]
    assert len(one) / span == pytest.approx(10.0, rel=0.05)
    errors = []
    for m in one:
        assert m["model"] == "physical"
        r = rows[m["t_s"]]
        assert times[times.index(m["t_s"]) - 1] == m["predicted_at_s"]
        for q, unit, col in (("v", "mps", "v"), ("theta", "rad", "theta")):
            for a in "ne":
                assert m[f"measured_{q}_{a}_{unit}"] == value(r[f"{col}_{a}"])
        errors.append(abs(m["predicted_v_n_mps"] - m["measured_v_n_mps"]))
    assert sorted(errors)[len(errors) // 2] < 0.03, sorted(errors)[len(errors) // 2]


def test_the_lqrs_one_step_is_its_planar_model_from_the_measured_state():
    """AxisLQR.one_step: Ad [v, theta - trim, theta_dot, a_f] + Bd u with the tick's measurement,
    its filtered theta_dot, the lag state before this tick and the setpoint that acts next (the
    one sent ``delay_steps`` ticks ago), written out with numpy; stepping is unchanged by it."""
    import numpy as np

    from swingdamp.control.lqr import AxisLQR
    from swingdamp.fit.physical import PendulumParams

    params = PendulumParams(1.2, 0.2, 1.0, c_theta=0.01, c_air=0.3, lag_s=0.08)
    for delay in (0, 2):
        a, b = AxisLQR(params, 0.03, theta_trim=0.01, delay_steps=delay), AxisLQR(params, 0.03, theta_trim=0.01,
                                                                                 delay_steps=delay)
        sent = []
        rng = np.random.default_rng(3)
        for k in range(60):
            v, th, v_sp = 0.02 * k + rng.normal(0, 0.01), 0.05 * math.sin(k / 7) + 0.01, 1.0
            a_f = a.a_f
            thd_prev, th_prev = a.theta_dot, a.theta_prev
            u = a.step(v, th, v_sp)
            assert u == b.step(v, th, v_sp)
            sent.append(u)
            thd = thd_prev + a.alpha * ((th - 0.01 - th_prev) / 0.03 - thd_prev) if th_prev is not None else thd_prev
            acting = sent[-1 - delay] if len(sent) > delay else 0.0
            x = a.Ad @ np.array([v, th - 0.01, thd, a_f]) + a.Bd[:, 0] * acting
            assert a.one_step() == pytest.approx((x[0], x[1] + 0.01), abs=1e-12)


def test_the_prediction_is_the_augmented_models_rollout_and_changes_nothing(damped):
    """AxisMPC.prediction (Phi X + Gamma U, condensed) against the augmented model stepped tick by
    tick from the same estimate with the unconstrained law's moves written out (-H^-1 f), and
    the law's outputs the same to the last bit with and without predictions."""
    import dataclasses as dc

    import numpy as np

    from swingdamp.control.mpc import AxisMPC
    from swingdamp.control.qp import blocking_matrix
    from swingdamp.fit.model import LinearModel

    out = damped[0]
    model = LinearModel.load(out / "model-dmdc.json")
    rows = [r for name, r in csv_rows(out) if name == "damping-MPC.csv" and r["filled"] == "0.0"]
    for settings in (dc.replace(AxisMPC(model).settings, input_delay_steps=2),
                     dc.replace(AxisMPC(model).settings, input_delay_steps=1, move_blocks=None, Nc=40)):
        a, b = AxisMPC(model, settings), AxisMPC(model, settings)
        d, T = settings.input_delay_steps, blocking_matrix(a.blocks)
        checked = 0
        for i, r in enumerate(rows[:400]):
            v, th, v_sp = float(r["v_n"]), float(r["theta_n"]), 1.0 if i > 100 else 0.0
            assert a.step(v, th, v_sp) == b.step(v, th, v_sp)
            if i % 37:
                continue
            _, v_pred, th_pred = a.prediction(v_sp)
            x, ap = a.kalman.x.copy(), list(a._applied)
            X = x
            for u in ap[:d]:
                X = a.Aa @ X + a.Ba[:, 0] * u
            r_dev = v_sp - a.y_trim[0]
            U = -a._Hinv @ a.linear_term(X, r_dev, a.m_r * r_dev + a.m_d * X[-2], ap[-2])
            assert U[0] == pytest.approx(ap[-1], abs=1e-12)
            U[0] = ap[-1]
            moves = T @ U
            Y = []
            for j in range(settings.Np):
                X = a.Aa @ X + a.Ba[:, 0] * moves[min(j, len(moves) - 1)]
                Y.append(a.Cc[:2] @ X)
            Y = np.array(Y)
            assert v_pred == pytest.approx(Y[:, 0] + a.y_trim[0], abs=1e-9)
            assert th_pred == pytest.approx(Y[:, 1] + a.y_trim[1] + x[-1], abs=1e-9)
            assert a.one_step()[0] == pytest.approx(float(a.Cm[0] @ (a.Aa @ x + a.Ba[:, 0] * ap[0])) + a.y_trim[0])
            checked += 1
        assert checked > 5
        assert (a.kalman.x == b.kalman.x).all() and a.state() == b.state()


def test_armed_comes_from_the_session_and_a_campaign_point_records_run_mcap(tmp_path):
    from swingdamp.sim.campaign import run_point

    plan = short_plan(count=2)
    record = run_point(plan, Scenario(seed=SEED), str(tmp_path / "p"), "p", {}, "x", report=False)
    assert record["status"].startswith("ok"), record["status"]
    out = tmp_path / "p"
    msgs = mcap_messages(out / "run.mcap")
    rows = csv_rows(out)
    by_topic = {t: [(ts, m) for tp, ts, m in msgs if tp == t] for t in TOPICS}
    check_rows_equal_csv(by_topic, rows)
    armed = [m["armed"] for _, m in by_topic["/vehicle/state"]]
    assert all(a is True for a in armed), armed  # every logged row was flown armed
    stages = [m["stage"] for _, m in by_topic["/stage"]]
    assert stages[0] == "connecting" and stages[-1] == "ok"
    assert any(m["message"] == "landed and disarmed" for _, m in by_topic["/events"])
    # the session's state as it is at each row (false too), and unknown without a session (an exported run)
    with LiveView(FoxgloveSettings(), None, ts_s=read_log(out / "identification.csv").ts,
                  mcap_path=tmp_path / "armed.mcap") as live:
        key = live.opened(out / "identification.csv", list(rows[0][1]), {})
        for i, (_, r) in enumerate(rows[:4]):
            live.armed = None if i == 3 else (lambda i=i: i != 1)
            live.row(key, list(r.values()))
    assert [m["armed"] for tp, _, m in mcap_messages(tmp_path / "armed.mcap") if tp == "/vehicle/state"] == [
        True, False, True, None]


def test_a_client_connecting_mid_step_gets_every_tick_from_the_next_one_on(tmp_path):
    """Subscribed while a log is being written (no log starts and no event comes before the end of
    its step): it has every /vehicle/state message from the tick after the subscription on (or
    earlier), none missing after its first."""
    port = free_tcp_port()
    plan = short_plan(count=3, listen=f"127.0.0.1:{port}")
    client = FoxgloveClient(f"ws://127.0.0.1:{port}", TOPICS)

    async def make():
        vehicle = lockstep_vehicle(plan, Scenario(seed=SEED))
        live = ROW_SINK.get()

        async def connect_later():
            """Three vehicle seconds into the identification, with the vehicle's clock stopped (the
            lockstep plant runs on this loop, which waits here) until the server's thread has
            seen the subscription: mid-log on any machine, however slow the connection."""
            state = vehicle.telemetry.state
            while state.mode_name != "OFFBOARD":
                await asyncio.sleep(0.001)
            t_start = state.t_s
            while state.t_s < t_start + 3.0:
                await asyncio.sleep(0.001)
            client.start()
            deadline = time.monotonic() + 30.0
            while not live.joined_s and time.monotonic() < deadline:
                time.sleep(0.005)
        tasks.append(asyncio.get_running_loop().create_task(connect_later()))
        return vehicle
    tasks: list = []
    result = asyncio.run(fly(make, plan, tmp_path, quiet=True, report=False))
    client.stop(quiet_s=0.3)
    assert result.status is MissionStatus.OK, result.status_text
    assert client.error is None, client.error
    rows = [r for _, r in csv_rows(tmp_path)]
    got = client.of("/vehicle/state")
    joined = result.live.joined_s
    assert joined and got
    t_rows = [round(float(r["t"]) * 1e9) for r in rows]
    first = t_rows.index(got[0][0])
    assert 0 < first < len(rows) - 100, (first, len(rows))  # mid-log, well before its end
    assert [t for t, _ in got] == t_rows[first:]  # none lost from the first on
    # from the tick after the subscription at the latest (the rows not yet encoded when it came
    # in, up to a pump's worth, go to the new client too)
    assert got[0][0] <= min(t for t in t_rows if t > round(joined[0] * 1e9))
