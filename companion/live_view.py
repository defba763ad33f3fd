"""The flight live in Foxglove, and every run as one MCAP file (issue 28).

A :class:`LiveView` is the :data:`companion.logs.ROW_SINK` of a run: every row a flight stage
writes to its CSV log is handed to it as the CSV's own text, column for column, and becomes one
JSON message on each row channel, stamped with the row's vehicle time (``t``), logged through one
``foxglove.Context`` to its sinks: a Foxglove WebSocket server (``--foxglove [HOST:]PORT``) and
``run.mcap`` beside the CSVs. The live values are the CSV's values, row for row, by
construction (the numbers are the same text), and ``swingdamp export RUN_DIR --mcap``
(:mod:`companion.mcap_export`) makes the same row messages from an older run's CSVs.

Channels (JSON, units in the field names; NED, SI, radians; ``null`` where the log has NaN):

==================  =======  ===========================================================
topic               rate     fields
==================  =======  ===========================================================
/vehicle/state      1/Ts     t_s, t_meas_s, p_*_m, v_*_mps, roll/pitch/yaw_rad, thrust_norm,
                             f_*_mps2 (body FRD specific force), mode, filled
/swing              1/Ts     theta_n_rad, theta_e_rad (what the controllers had) and, under
                             the IMU estimator, sensor_theta_*_rad (measured), est_sd_*_rad,
                             pseudo_theta_*_rad, payload_probability; ``source``
/setpoints          1/Ts     sent_v_*_mps, sent_a_*_mps2, sent_p_d_m (what the companion sent),
                             echo_a_*_mps2 (the autopilot's own acceleration setpoint)
/controller         changes  stage, controller, step, log: at each log's start and when the
                             stage or the step changes
/controller/state   1/Ts     the controller's logged internal values (the CSV's extra columns),
                             for the controllers that have them (LQR, MPC)
/reference          changes  v_ref_*_mps, step, steps, stage: the step schedule's reference
                             when it changes (live and run.mcap only: the CSVs do not hold it)
/scene              10 Hz    foxglove.SceneUpdate: the vehicle, the cable and the payload in
                             frame ``nwu`` (x north, y west, z up)
/stage              events   the mission's stage as it starts, then its final status
/events             events   foxglove.Log: every line the companion says
==================  =======  ===========================================================

Nothing here waits: each message goes into the MCAP writer's chunk in memory, written out
(flushed) once per second of vehicle time, so a killed run keeps its MCAP up to the last second;
while a WebSocket client is subscribed it also goes into a bounded queue (``queue_size``; the
oldest dropped and counted when full, as the MQTT bridge drops) that a task hands to the server
every 100 ms of wall time, where each client has a bounded queue of its own (the SDK drops a slow
client's oldest messages). Building a
message is string formatting of the CSV's text (no float is formatted twice); the scene is built
at 10 Hz. The encoding (:class:`RowEncoder`) is plain code, tested on values.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import json
import math
import operator
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from companion.logs import COLUMNS

DEFAULT_HOST = "127.0.0.1"
MCAP_NAME = "run.mcap"
SCENE_HZ = 10.0
LINGER_S = 0.5  # at the end, how long the server stays up for its clients' queues to drain
FRAME = "nwu"


class LiveViewError(ValueError):
    """A Foxglove address that cannot be used, or a server that cannot listen (one line)."""


@dataclass(frozen=True)
class FoxgloveSettings:
    """Where the live view listens (``port`` None: no server; 0: any free port) and whether the
    run is recorded to ``run.mcap``; ``queue_size`` messages per WebSocket client."""

    host: str = DEFAULT_HOST
    port: int | None = None
    mcap: bool = True
    queue_size: int = 4096

    @property
    def serving(self) -> bool:
        return self.port is not None


def parse_listen(value: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host defaults to 127.0.0.1, port 0 = any free one.
    IPv6 hosts in brackets: ``[::1]:8765``."""
    text = value.strip()
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = DEFAULT_HOST, text
    host = host.strip("[]") if host.startswith("[") and host.endswith("]") else host
    if sep and not host:
        raise LiveViewError(f"{value!r}: no host before ':' (expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765)")
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise LiveViewError(f"{value!r}: expected [HOST:]PORT with PORT a number from 0 to 65535 (0: any free "
                            f"port), e.g. 8765 or 0.0.0.0:8765")
    return host, int(port_text)


# ---------------------------------------------------------------------- channels (plain data)

def _unit(col: str) -> str:
    return COLUMNS.get(col, "as in the flight log's sidecar")


# (json field, CSV column); the field names carry the units
STATE_FIELDS = (("t_s", "t"), ("t_meas_s", "t_meas"), ("p_n_m", "p_n"), ("p_e_m", "p_e"), ("p_d_m", "p_d"),
                ("v_n_mps", "v_n"), ("v_e_mps", "v_e"), ("v_d_mps", "v_d"), ("roll_rad", "roll"),
                ("pitch_rad", "pitch"), ("yaw_rad", "yaw"), ("thrust_norm", "thrust"), ("f_x_mps2", "f_x"),
                ("f_y_mps2", "f_y"), ("f_z_mps2", "f_z"), ("mode", "mode"), ("filled", "filled"))
SWING_FIELDS = (("t_s", "t"), ("theta_n_rad", "theta_n"), ("theta_e_rad", "theta_e"))
ESTIMATE_FIELDS = (("sensor_theta_n_rad", "sensor_theta_n"), ("sensor_theta_e_rad", "sensor_theta_e"),
                   ("est_sd_n_rad", "est_sd_n"), ("est_sd_e_rad", "est_sd_e"),
                   ("pseudo_theta_n_rad", "pseudo_theta_n"), ("pseudo_theta_e_rad", "pseudo_theta_e"),
                   ("payload_probability", "payload_probability"))
SETPOINT_FIELDS = (("t_s", "t"), ("sent_v_n_mps", "sp_v_n"), ("sent_v_e_mps", "sp_v_e"),
                   ("sent_a_n_mps2", "sp_a_n"), ("sent_a_e_mps2", "sp_a_e"), ("sent_p_d_m", "sp_p_d"),
                   ("echo_a_n_mps2", "a_n_sp"), ("echo_a_e_mps2", "a_e_sp"), ("echo_a_d_mps2", "a_d_sp"))
CONTROLLER_FIELDS = (("t_s", "t"), ("stage", "stage"), ("step", "step"))
TEXT = {"mode", "stage"}
INTEGER = {"step", "filled"}
ROW_TOPICS = ("/vehicle/state", "/swing", "/setpoints", "/controller", "/controller/state")


def _prop(col: str) -> dict:
    if col in TEXT:
        return {"type": "string", "description": _unit(col)}
    if col in INTEGER:
        return {"type": "number", "description": _unit(col) + " (a whole number)"}
    return {"type": ["number", "null"], "description": _unit(col)}


def _object(title: str, fields, extra: dict | None = None) -> dict:
    props = {name: _prop(col) for name, col in fields}
    props.update(extra or {})
    return {"title": title, "type": "object", "properties": props, "required": [fields[0][0]]}


_ESTIMATE_UNITS = {"sensor_theta_n": "rad (the payload sensor's, beside the estimate)", "est_sd_n": "rad (1 sigma)",
                   "pseudo_theta_n": "rad (the swing the accelerometer alone gives)",
                   "payload_probability": "0-1 (the estimator's belief that a payload hangs)"}


def channel_specs(ts_s: float) -> dict[str, dict]:
    """topic -> {schema_name, schema, rate_hz, encoding} of every channel (plain data)."""
    tick = round(1.0 / ts_s, 3)
    swing_extra = {name: {"type": ["number", "null"],
                          "description": _ESTIMATE_UNITS.get(col.replace("_e", "_n"), "rad")}
                   for name, col in ESTIMATE_FIELDS}
    swing_extra["source"] = {"type": "string", "description": "sensor: theta_* measured; estimated: theta_* "
                             "estimated from the IMU (sensor_theta_* measured, if a sensor is named)"}
    ctl_extra = {"controller": {"type": "string"}, "log": {"type": "string", "description": "the CSV file"}}
    state_schema = {"title": "swingdamp.ControllerState", "type": "object", "description": (
        "the controller's internal values: the flight log's extra columns, named as there (units in the "
        "controller's docstring)"), "properties": {"t_s": {"type": "number", "description": "s (vehicle time)"},
                                                   "controller": {"type": "string"}},
        "additionalProperties": {"type": ["number", "null", "string"]}}
    ref = {"t_s": {"type": "number", "description": "s (vehicle time)"},
           "v_ref_n_mps": {"type": ["number", "null"]}, "v_ref_e_mps": {"type": ["number", "null"]},
           "step": {"type": "integer"}, "steps": {"type": "integer"}, "stage": {"type": "string"}}
    time_schema = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
    return {
        "/vehicle/state": {"schema_name": "swingdamp.VehicleState", "rate_hz": tick,
                           "schema": _object("swingdamp.VehicleState", STATE_FIELDS)},
        "/swing": {"schema_name": "swingdamp.Swing", "rate_hz": tick,
                   "schema": _object("swingdamp.Swing", SWING_FIELDS, swing_extra)},
        "/setpoints": {"schema_name": "swingdamp.Setpoints", "rate_hz": tick,
                       "schema": _object("swingdamp.Setpoints", SETPOINT_FIELDS)},
        "/controller": {"schema_name": "swingdamp.Controller", "rate_hz": 0.0,
                        "schema": _object("swingdamp.Controller", CONTROLLER_FIELDS, ctl_extra)},
        "/controller/state": {"schema_name": "swingdamp.ControllerState", "rate_hz": tick, "schema": state_schema},
        "/reference": {"schema_name": "swingdamp.Reference", "rate_hz": 0.0,
                       "schema": {"title": "swingdamp.Reference", "type": "object", "properties": ref}},
        "/scene": {"schema_name": "foxglove.SceneUpdate", "rate_hz": SCENE_HZ, "schema": SCENE_SCHEMA},
        "/stage": {"schema_name": "swingdamp.Stage", "rate_hz": 0.0,
                   "schema": {"title": "swingdamp.Stage", "type": "object",
                              "properties": {"t_s": {"type": "number"}, "stage": {"type": "string"}}}},
        "/events": {"schema_name": "foxglove.Log", "rate_hz": 0.0,
                    "schema": {"title": "foxglove.Log", "type": "object", "properties": {
                        "timestamp": time_schema, "level": {"type": "integer", "description": "1 debug, 2 info, "
                                                            "3 warning, 4 error, 5 fatal"},
                        "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
                        "line": {"type": "integer"}}}},
    }


_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_POSE = {"type": "object", "properties": {"position": _VEC, "orientation": {
    "type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
SCENE_SCHEMA = {
    "title": "foxglove.SceneUpdate", "type": "object", "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
            "frame_id": {"type": "string"}, "id": {"type": "string"},
            "cubes": {"type": "array", "items": {"type": "object", "properties": {"pose": _POSE, "size": _VEC,
                                                                                  "color": _COLOR}}},
            "spheres": {"type": "array", "items": {"type": "object", "properties": {"pose": _POSE, "size": _VEC,
                                                                                    "color": _COLOR}}},
            "lines": {"type": "array", "items": {"type": "object", "properties": {
                "type": {"type": "integer"}, "pose": _POSE, "thickness": {"type": "number"},
                "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": _VEC},
                "color": _COLOR}}}}}}}}


# ---------------------------------------------------------------------- encoding (plain code)

@functools.lru_cache(maxsize=256)
def _quote(text: str) -> str:
    return json.dumps(text)


def _template(parts) -> str:
    """A %-template from (json field, placeholder or constant JSON text) pairs."""
    return "{" + ",".join(f"{json.dumps(k)}:{v}" for k, v in parts) + "}"


def _esc(json_text: str) -> str:
    return json_text.replace("%", "%%")


class RowEncoder:
    """One flight log's rows (their CSV text cells) -> the row channels' JSON messages.

    Built once per log from its columns and sidecar; :meth:`encode` is string formatting only:
    the numbers are the CSV's own text ('nan' -> null), the text columns are JSON-quoted."""

    def __init__(self, columns: list[str], meta: dict, log_name: str):
        idx = {c: i for i, c in enumerate(columns)}
        self.columns = list(columns)
        self.t_index = idx["t"]
        self.text = [idx[c] for c in TEXT if c in idx]
        core = set(COLUMNS)
        estimate_cols = {col for _, col in ESTIMATE_FIELDS}
        self.estimated = "payload_probability" in idx
        state_cols = [c for c in columns if c not in core and c not in estimate_cols]
        self._state_cols = state_cols
        self._state_text: set[int] | None = None  # which extra columns hold text (decided on the first row)
        self.controller = str(meta.get("controller") or "autopilot velocity PID")
        self.log_name = log_name
        self.cable_m = cable_length_of(meta)

        def fields(pairs):
            keep = [(name, col) for name, col in pairs if col in idx]
            return [(name, "%s") for name, _ in keep], [idx[col] for _, col in keep]

        swing = list(SWING_FIELDS) + (list(ESTIMATE_FIELDS) if self.estimated else [])
        specs = []
        for topic, pairs, const in (
                ("/vehicle/state", STATE_FIELDS, []),
                ("/swing", swing, [("source", _esc(_quote("estimated" if self.estimated else "sensor")))]),
                ("/setpoints", SETPOINT_FIELDS, [])):
            parts, cols = fields(pairs)
            specs.append((topic, _template(parts + const), cols))
        self.specs = [(topic, tmpl, _getter(cols)) for topic, tmpl, cols in specs]
        parts, cols = fields(CONTROLLER_FIELDS)
        const = [("controller", _esc(_quote(self.controller))), ("log", _esc(_quote(log_name)))]
        self._ctl = (_template(parts + const), _getter(cols))
        self._ctl_key = _getter([idx["stage"], idx["step"]])
        self._last_ctl = None
        self._state_idx = [idx[c] for c in state_cols]
        self._state = (_template([("t_s", "%s"), ("controller", _esc(_quote(self.controller)))]
                                 + [(c, "%s") for c in state_cols]), _getter([self.t_index] + self._state_idx)) \
            if state_cols else None
        self._scene_idx = [idx.get(c) for c in ("p_n", "p_e", "p_d", "roll", "pitch", "yaw", "theta_n", "theta_e")]

    def values(self, cells: list[str]) -> list[str]:
        """The cells with the text columns JSON-quoted (the numbers stay the CSV's text; 'nan' and
        'inf' become null in :meth:`encode`)."""
        vals = list(cells)
        for i in self.text:
            vals[i] = _quote(cells[i])
        if self._state_idx:
            if self._state_text is None:
                self._state_text = {i for i in self._state_idx if not _is_number(cells[i])}
            for i in self._state_text:
                vals[i] = _quote(cells[i])
        return vals

    def t_ns(self, cells: list[str]) -> int:
        return round(float(cells[self.t_index]) * 1e9)

    def encode(self, cells: list[str]) -> list[tuple[str, str]]:
        """[(topic, JSON text)] of one row: /vehicle/state, /swing, /setpoints; /controller when
        the stage or the step changed (and on a log's first row); /controller/state when the
        controller logs internal values."""
        vals = self.values(cells)
        out = [(topic, _null(tmpl % get(vals))) for topic, tmpl, get in self.specs]
        key = self._ctl_key(cells)
        if key != self._last_ctl:
            self._last_ctl = key
            out.append(("/controller", _null(self._ctl[0] % self._ctl[1](vals))))
        if self._state is not None:
            out.append(("/controller/state", _null(self._state[0] % self._state[1](vals))))
        return out

    def scene(self, cells: list[str]) -> str:
        """The 3D scene of this row (foxglove.SceneUpdate JSON): the vehicle, and where the swing
        angles are known the cable and the payload ``cable_m`` below the attachment point."""
        g = [float(cells[i]) if i is not None else math.nan for i in self._scene_idx]
        return scene_json(self.t_ns(cells), *g, cable_m=self.cable_m)


def _null(text: str) -> str:
    """JSON's null for the CSV's non-finite numbers (every number in a template follows a ':')."""
    text = text.replace(":nan", ":null")
    return text.replace(":inf", ":null").replace(":-inf", ":null") if "inf" in text else text


def _getter(cols):
    if len(cols) == 1:
        i = cols[0]
        return lambda v: (v[i],)
    return operator.itemgetter(*cols)


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def cable_length_of(meta: dict) -> float:
    """The cable length (m) to draw: the plant's scenario's, else from the swing period the
    damping was designed for (a pendulum: l = g (T / 2 pi)^2), else 1 m."""
    scen = meta.get("scenario")
    if isinstance(scen, dict):
        length = (scen.get("payload") or {}).get("cable_length_m")
        if isinstance(length, (int, float)) and length > 0:
            return float(length)
    period = meta.get("swing_period_s")
    if isinstance(period, (int, float)) and math.isfinite(period) and period > 0:
        return 9.80665 * (period / (2 * math.pi)) ** 2
    return 1.0


def _rgba(r, g, b, a=1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def quaternion_nwu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the body (FLU) in the NWU frame, from PX4's roll/pitch/yaw (FRD in NED):
    the NED/FRD quaternion conjugated by the half turn about north."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return x, -y, -z, w


def payload_offset_ned(theta_n: float, theta_e: float, cable_m: float) -> tuple[float, float, float]:
    """The payload relative to the attachment point (NED, m) from the projected swing angles
    (DESIGN.md section 3: theta_N = atan2(p_N, p_D), theta_E = atan2(p_E, p_D))."""
    tn, te = math.tan(theta_n), math.tan(theta_e)
    p_d = cable_m / math.sqrt(1.0 + tn * tn + te * te)
    return p_d * tn, p_d * te, p_d


def _scene_templates() -> tuple[str, str]:
    """The SceneUpdate JSON of (the vehicle alone, the vehicle with cable and payload) as
    %-templates: the numbers are filled in per message, the rest is built once."""
    m = lambda name: f"@@{name}@@"  # noqa: E731
    stamp = {"sec": m("sec"), "nsec": m("nsec")}
    ident = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    vpos = {"x": m("vx"), "y": m("vy"), "z": m("vz")}
    ppos = {"x": m("px"), "y": m("py"), "z": m("pz")}

    def entity(eid, **prims):
        return {"timestamp": stamp, "frame_id": FRAME, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
                "frame_locked": False, "metadata": [], **prims}

    vehicle = entity("vehicle", cubes=[{"pose": {"position": vpos, "orientation": {
        "x": m("qx"), "y": m("qy"), "z": m("qz"), "w": m("qw")}}, "size": {"x": 0.45, "y": 0.45, "z": 0.12},
        "color": _rgba(0.2, 0.4, 0.9)}])
    cable = entity("cable", lines=[{"type": 0, "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                                                        "orientation": ident},
                                    "thickness": 0.01, "scale_invariant": False, "points": [vpos, ppos],
                                    "color": _rgba(0.1, 0.1, 0.1), "colors": [], "indices": []}])
    payload = entity("payload", spheres=[{"pose": {"position": ppos, "orientation": ident},
                                          "size": {"x": 0.12, "y": 0.12, "z": 0.12}, "color": _rgba(0.9, 0.3, 0.1)}])

    def template(entities):
        text = json.dumps({"deletions": [], "entities": entities}, separators=(",", ":")).replace("%", "%%")
        fmt = lambda m: f"%({m[1]}){'d' if m[1] in ('sec', 'nsec') else '.6f' if m[1][0] == 'q' else '.4f'}"  # noqa: E731
        return re.sub(r'"@@(\w+)@@"', fmt, text)
    return template([vehicle]), template([vehicle, cable, payload])


_SCENE_VEHICLE, _SCENE_ALL = _scene_templates()
_EMPTY_SCENE = '{"deletions":[],"entities":[]}'


def scene_json(t_ns: int, p_n, p_e, p_d, roll, pitch, yaw, theta_n, theta_e, cable_m: float = 1.0) -> str:
    """foxglove.SceneUpdate (JSON) with entities ``vehicle``, ``cable`` and ``payload`` in frame
    ``nwu`` (x north, y west, z up); positions in m to 0.1 mm. Without the swing angles, the
    vehicle alone; without a position, no entity."""
    if not (math.isfinite(p_n) and math.isfinite(p_e) and math.isfinite(p_d)):
        return _EMPTY_SCENE
    att = [v if math.isfinite(v) else 0.0 for v in (roll, pitch, yaw)]
    qx, qy, qz, qw = quaternion_nwu(*att)
    v = {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000, "vx": p_n, "vy": -p_e, "vz": -p_d,
         "qx": qx, "qy": qy, "qz": qz, "qw": qw}
    if not (math.isfinite(theta_n) and math.isfinite(theta_e)):
        return _SCENE_VEHICLE % v
    dn, de, dd = payload_offset_ned(theta_n, theta_e, cable_m)
    v["px"], v["py"], v["pz"] = p_n + dn, -(p_e + de), -(p_d + dd)
    return _SCENE_ALL % v


def _num(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else "null"


def reference_json(p) -> str:
    """A :class:`companion.stages.common.Progress` as the /reference message."""
    return (f'{{"t_s":{_num(p.t_s)},"v_ref_n_mps":{_num(p.v_sp[0])},"v_ref_e_mps":{_num(p.v_sp[1])},'
            f'"step":{int(p.step)},"steps":{int(p.steps)},"stage":{_quote(p.stage)}}}')


LOG_LEVEL = {"info": 2, "warning": 3, "failure": 4}


def event_level(text: str) -> int:
    """foxglove.Log's level of a line the companion says (2 info, 3 warning, 4 error)."""
    from companion.mqtt import event_kind

    return LOG_LEVEL.get(event_kind(text), 2)


# ---------------------------------------------------------------------- the sinks

class LiveView:
    """The run's Foxglove channels, its WebSocket server (if ``settings.serving``) and its
    ``run.mcap`` (if ``settings.mcap``), fed by the flight logs (a :data:`companion.logs.ROW_SINK`)
    and by the mission's ``say``, ``stage`` and ``progress`` callbacks. Each message is encoded
    once; the recording's channels (a ``foxglove.Context`` of their own, the MCAP writer) take it
    at once, the server's only while a client is subscribed, through a bounded queue that
    :meth:`pump` empties every ``PUMP_S`` of wall time (a burst costs the SDK's sending thread one
    wake-up instead of one per message; past ``settings.queue_size`` the oldest are dropped and
    counted). ``with`` (MCAP only) or ``await start()`` / ``await stop()`` (with the server and its
    pump task); :class:`LiveViewError` when the server cannot listen."""

    PUMP_S = 0.1

    def __init__(self, settings: FoxgloveSettings, out_dir: str | Path | None, ts_s: float = 0.03,
                 mcap_path: str | Path | None = None):
        self.settings = settings
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.ts_s = ts_s
        self.mcap_path = Path(mcap_path) if mcap_path is not None else (
            self.out_dir / MCAP_NAME if self.out_dir is not None and settings.mcap else None)
        self.published: dict[str, int] = dict.fromkeys(channel_specs(ts_s), 0)
        self.dropped = 0  # live messages the full queue dropped (the recording drops none)
        self.port: int | None = None
        self._server = self._writer = None
        self._contexts: list = []
        self._record: dict[str, object] = {}  # topic -> the recording's channel
        self._live: dict[str, object] = {}  # topic -> the server's channel
        self._pending: collections.deque = collections.deque()
        self._live_on = False  # a client is subscribed: queue for the server
        self._pump_task: asyncio.Task | None = None
        self._files: dict[int, RowEncoder] = {}
        self._t_ns = 0
        self._last_reference = None
        self.clock: Callable[[], float] | None = None  # the vehicle's time (s) for events between rows
        self._next_scene_ns = 0
        self._next_flush_ns = 0
        self._scene_period_ns = round(1e9 / SCENE_HZ)

    @property
    def url(self) -> str | None:
        if self._server is None:
            return None
        host = self.settings.host
        return f"ws://{f'[{host}]' if ':' in host else host}:{self.port}"

    def _channels(self, ctx) -> dict[str, object]:
        import foxglove

        self._contexts.append(ctx)  # kept alive as long as its sinks
        out = {}
        for topic, spec in channel_specs(self.ts_s).items():
            out[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=spec["schema_name"], encoding="jsonschema",
                                              data=json.dumps(spec["schema"]).encode()),
                message_encoding="json", context=ctx,
                metadata={"rate_hz": f"{spec['rate_hz']:g}", "source": "swingdamp"}).base
        return out

    def __enter__(self) -> "LiveView":
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self._pending = collections.deque(maxlen=self.settings.queue_size)
        if self.mcap_path is not None:
            ctx = foxglove.Context()
            self._record = self._channels(ctx)
            self.mcap_path.parent.mkdir(parents=True, exist_ok=True)
            # LZ4 chunks (the cheapest on the tick), written out once per second of vehicle time (flush())
            # or at 1 MiB
            self._writer = foxglove.open_mcap(self.mcap_path, allow_overwrite=True, context=ctx,
                                              writer_options=MCAPWriteOptions(compression=MCAPCompression.Lz4))
        if self.settings.serving:
            ctx = foxglove.Context()
            self._live = self._channels(ctx)
            try:
                self._server = foxglove.start_server(name="swingdamp", host=self.settings.host,
                                                     port=self.settings.port, context=ctx,
                                                     message_backlog_size=self.settings.queue_size)
            except RuntimeError as exc:
                self.close()
                why = str(exc).removeprefix("FoxgloveError: ")
                raise LiveViewError(f"--foxglove / foxglove.listen {self.settings.host}:{self.settings.port}: "
                                    f"cannot listen: {why}") from None
            self.port = self._server.port
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    async def start(self) -> "LiveView":
        """Open the recording and the server, and start the pump (on the running loop)."""
        self.__enter__()
        if self._server is not None:
            self._pump_task = asyncio.create_task(self._pump_loop(), name="foxglove-pump")
        return self

    async def stop(self, linger_s: float = LINGER_S) -> None:
        """The last messages to the clients (``linger_s`` for them to be sent), then close."""
        try:
            if self._pump_task is not None:
                self._pump_task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await self._pump_task
                self._pump_task = None
                self.pump(limit=None)
                if self._live_on:
                    await asyncio.sleep(linger_s)
        finally:
            self.close()

    async def _pump_loop(self) -> None:
        while True:
            await asyncio.sleep(self.PUMP_S)
            self.pump()

    def pump(self, limit: int | None = 2000) -> int:
        """Hand the queued messages (at most ``limit``) to the server; returns how many."""
        pending, live = self._pending, self._live
        n = len(pending) if limit is None else min(limit, len(pending))
        for _ in range(n):
            topic, data, t_ns = pending.popleft()
            live[topic].log(data, t_ns)
        self._live_on = any(ch.has_sinks() for ch in live.values())
        return n

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        for ch in (*self._record.values(), *self._live.values()):
            ch.close()
        self._record, self._live, self._contexts = {}, {}, []

    def _log(self, topic: str, text: str, t_ns: int) -> None:
        data = text.encode()
        ch = self._record.get(topic)
        if ch is not None:
            ch.log(data, t_ns)
        if self._live_on:
            pending = self._pending
            if len(pending) == pending.maxlen:
                self.dropped += 1
            pending.append((topic, data, t_ns))
        self.published[topic] += 1

    # ------------------------------------------------------------ the row sink (on the tick)

    def opened(self, path: Path, columns: list[str], meta: dict) -> int:
        key = len(self._files)
        self._files[key] = RowEncoder(columns, meta, Path(path).name)
        self._watched()
        return key

    def row(self, key: int, cells: list[str]) -> None:
        enc = self._files[key]
        t_ns = self._t_ns = enc.t_ns(cells)
        for topic, text in enc.encode(cells):
            self._log(topic, text, t_ns)
        if t_ns >= self._next_scene_ns:
            self._next_scene_ns = max(self._next_scene_ns + self._scene_period_ns, t_ns)
            self._log("/scene", enc.scene(cells), t_ns)
        if t_ns >= self._next_flush_ns:
            self._next_flush_ns = t_ns + 1_000_000_000
            self.flush()

    def closed(self, key: int, status: str) -> None:
        self.flush()

    def flush(self) -> None:
        """The MCAP's current chunk written out (what a killed run keeps)."""
        if self._writer is not None:
            self._writer.flush()

    # ------------------------------------------------------------ the mission's callbacks

    def progress(self, p) -> None:
        """The step reference, when it changes (it is piecewise constant: plot it as steps)."""
        key = (p.v_sp, p.step, p.stage)
        if key != self._last_reference:
            self._last_reference = key
            self._log("/reference", reference_json(p), round(p.t_s * 1e9))

    def _watched(self) -> None:
        """Whether a client is subscribed now (checked at each log's start and each event: rare)."""
        if self._live:
            self._live_on = any(ch.has_sinks() for ch in self._live.values())

    def _now_ns(self) -> int:
        """The vehicle time of an event: the clock's (the session's latest telemetry), never before
        the last row's."""
        t = self.clock() if self.clock is not None else math.nan
        return max(self._t_ns, round(t * 1e9)) if isinstance(t, (int, float)) and math.isfinite(t) else self._t_ns

    def stage(self, name: str) -> None:
        self._watched()
        t = self._now_ns()
        self._log("/stage", f'{{"t_s":{t / 1e9!r},"stage":{_quote(name)}}}', t)
        self.flush()

    def say(self, text: str, level: int | None = None) -> None:
        self._watched()
        t = self._now_ns()
        self._log("/events", json.dumps({"timestamp": {"sec": t // 1_000_000_000, "nsec": t % 1_000_000_000},
                                         "level": event_level(text) if level is None else level,
                                         "message": text, "name": "swingdamp", "file": "", "line": 0}), t)

    def summary(self) -> dict:
        """Messages published per topic, live drops, the server's URL and the MCAP file."""
        return {"published": dict(self.published), "dropped": self.dropped, "url": self.url,
                "mcap": str(self.mcap_path) if self.mcap_path is not None else None}


def write_rows_mcap(logs: list[tuple[Path, list[str], dict, Callable]], path: Path, ts_s: float) -> dict:
    """Row channels and the scene of ``logs`` (each: its path, columns, sidecar and an iterator of
    its rows' CSV cells), in order, into the MCAP file ``path``; returns messages per topic."""
    with LiveView(FoxgloveSettings(mcap=True), None, ts_s=ts_s, mcap_path=path) as live:
        for log_path, columns, meta, rows in logs:
            key = live.opened(log_path, columns, meta)
            for cells in rows():
                live.row(key, cells)
            live.closed(key, "ok")
        return {k: v for k, v in live.published.items() if v}


def foxglove_layout() -> str:
    """The shipped Foxglove layout (``docs/foxglove-layout.json``) as JSON: the swing, the step
    response and the 3D view, with the event lines beside them (``foxglove.layouts``)."""
    import foxglove.layouts as fl

    def plot(title, series):
        return fl.PlotPanel(title=title, config=fl.PlotConfig(show_legend=True, paths=[
            fl.PlotSeries(value=path, label=label,
                          line_interpolation="step" if path.startswith("/reference") else None)
            for path, label in series]))

    swing = plot("swing (rad)", [("/swing.theta_n_rad", "theta N"), ("/swing.theta_e_rad", "theta E"),
                                 ("/swing.sensor_theta_n_rad", "theta N (sensor, under the estimator)"),
                                 ("/swing.payload_probability", "payload probability")])
    step = plot("step response (m/s)", [("/reference.v_ref_n_mps", "v ref N"), ("/vehicle/state.v_n_mps", "v N"),
                                        ("/reference.v_ref_e_mps", "v ref E"), ("/vehicle/state.v_e_mps", "v E"),
                                        ("/setpoints.sent_a_n_mps2", "a sent N (m/s^2)"),
                                        ("/setpoints.echo_a_n_mps2", "a PX4 N (m/s^2)")])
    scene = fl.ThreeDeePanel(title="vehicle, cable, payload (x north, y west, z up)", config=fl.ThreeDeeConfig(
        follow_tf=FRAME, topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        layers={"grid": fl.BaseRendererGridLayerSettings(frame_id=FRAME, size=20, divisions=20)}))
    log = fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/events"))
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=swing), fl.SplitItem(content=step)])),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2, content=scene), fl.SplitItem(proportion=1, content=log)]))]))
    return json.dumps(json.loads(layout.to_json()), indent=1) + "\n"
