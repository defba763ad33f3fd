"""The flight live in Foxglove, and every run as one MCAP file (issue 28).

A :class:`LiveView` is the :data:`swingdamp.logs.ROW_SINK` of a run: every row a flight stage
writes to its CSV log is handed to it as the CSV's own text, column for column, and becomes one
JSON message on each row channel, stamped with the row's vehicle time (``t``), logged through one
``foxglove.Context`` to its sinks: a Foxglove WebSocket server (``--foxglove [HOST:]PORT``) and
``run.mcap`` beside the CSVs. The live values are the CSV's values, row for row, by
construction (the numbers are the same text), and ``swingdamp export RUN_DIR --mcap``
(:mod:`swingdamp.telemetry.mcap_export`) makes the same row messages from an older run's CSVs. It is also
the damping stage's prediction sink (:func:`swingdamp.logs.prediction_sink`): the MPC's horizon
and its model's one-step prediction, computed only for it, at 10 Hz of vehicle time
(:class:`Predictions`), never changing the controller (the logs are byte-identical with and
without it).

Channels (JSON, units in the field names; NED, SI, radians; ``null`` where the log has NaN):

==================  =======  ===========================================================
topic               rate     fields
==================  =======  ===========================================================
/vehicle/state      1/Ts     t_s, t_meas_s, p_*_m, v_*_mps, roll/pitch/yaw_rad, thrust_norm,
                             f_*_mps2 (body FRD specific force), mode, filled, armed (the
                             session's, not a CSV column: null in an exported run)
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
/mpc/prediction     10 Hz    during an MPC's damping: t_pred_s (every third tick of its horizon,
                             from when the move acts), v_n/v_e_mps, theta_n/theta_e_rad (to 4
                             decimals), delay_ticks, controller
/model/one_step     10 Hz    the controller's model's (MPC, LQR, MinTime) prediction of the next tick's measurement,
                             beside it: predicted_/measured_ v_*_mps and theta_*_rad, predicted_at_s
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
client's oldest messages). A row's messages are one join of constant texts with the CSV's cells
(:class:`Joined`: no float is formatted twice, no dict is built), the scene's numbers formatted
once at 10 Hz. A client that subscribes is queued for from the tick after (the server's listener
tells). The encoding (:class:`RowEncoder`) is plain code, tested on values.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import functools
import itertools
import json
import math
import operator
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from swingdamp.logs import COLUMNS

DEFAULT_HOST = "127.0.0.1"
MCAP_NAME = "run.mcap"
SCENE_HZ = 10.0
PREDICTION_HZ = 10.0
PREDICTION_STRIDE = 3  # every third tick of the MPC's horizon in /mpc/prediction
PREDICTION_DECIMALS = 4  # 0.1 mm/s and 0.1 mrad: below the sensors' noise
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
                           "schema": _object("swingdamp.VehicleState", STATE_FIELDS, {"armed": {
                               "type": ["boolean", "null"], "description": "the session's armed state (PX4's "
                               "HEARTBEAT, SAFETY_ARMED) at the row; null where unknown (an exported run)"}})},
        "/swing": {"schema_name": "swingdamp.Swing", "rate_hz": tick,
                   "schema": _object("swingdamp.Swing", SWING_FIELDS, swing_extra)},
        "/setpoints": {"schema_name": "swingdamp.Setpoints", "rate_hz": tick,
                       "schema": _object("swingdamp.Setpoints", SETPOINT_FIELDS)},
        "/controller": {"schema_name": "swingdamp.Controller", "rate_hz": 0.0,
                        "schema": _object("swingdamp.Controller", CONTROLLER_FIELDS, ctl_extra)},
        "/controller/state": {"schema_name": "swingdamp.ControllerState", "rate_hz": tick, "schema": state_schema},
        "/reference": {"schema_name": "swingdamp.Reference", "rate_hz": 0.0,
                       "schema": {"title": "swingdamp.Reference", "type": "object", "properties": ref}},
        "/mpc/prediction": {"schema_name": "swingdamp.MPCPrediction", "rate_hz": PREDICTION_HZ,
                            "schema": PREDICTION_SCHEMA},
        "/model/one_step": {"schema_name": "swingdamp.OneStepPrediction", "rate_hz": PREDICTION_HZ,
                            "schema": ONE_STEP_SCHEMA},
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


def _series(description: str) -> dict:
    return {"type": "array", "items": {"type": "number"}, "description": description}


PREDICTION_SCHEMA = {
    "title": "swingdamp.MPCPrediction", "type": "object", "description": (
        "what the MPC planned at t_s (Y = Phi X + Gamma U from its estimate and the block moves of that tick), "
        "every third tick of its horizon, to 4 decimals"), "required": ["t_s"], "properties": {
        "t_s": {"type": "number", "description": "s (vehicle time of the tick that planned it)"},
        "controller": {"type": "string"},
        "delay_ticks": {"type": "integer", "description": "ticks until the move acts (the horizon starts one after)"},
        "t_pred_s": _series("s (vehicle time of each predicted point)"),
        "v_n_mps": _series("m/s, NED north"), "theta_n_rad": _series("rad (as the sensor reads it: bias included)"),
        "v_e_mps": _series("m/s, NED east"), "theta_e_rad": _series("rad (as the sensor reads it: bias included)")}}
ONE_STEP_SCHEMA = {
    "title": "swingdamp.OneStepPrediction", "type": "object", "description": (
        "the controller's model's prediction, one tick earlier, of this tick's measurement, beside the measurement "
        "(the values the controller had, as in the flight log's row)"), "required": ["t_s"], "properties": {
        "t_s": {"type": "number", "description": "s (vehicle time of the measurement)"},
        "predicted_at_s": {"type": "number", "description": "s (vehicle time of the prediction: the tick before)"},
        "controller": {"type": "string"}, "model": {"type": "string", "description": "the model's method"},
        **{f"{w}_{q}_{a}_{u}": {"type": ["number", "null"], "description": unit}
           for q, u, unit in (("v", "mps", "m/s"), ("theta", "rad", "rad")) for a in "ne"
           for w in ("predicted", "measured")}}}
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


SLOT = None  # a field whose value is a cell of the row (in :class:`Joined`)
SEP = "\n"  # between the messages of one row's joined text: never inside a JSON text (json.dumps escapes it)


class Joined:
    """Several JSON messages as one list of constant texts with the cells' slots between them:
    ``text(cells)`` fills every slot from the row in one ``"".join`` (no float is formatted, no
    dict is built) and the messages come apart at ``SEP``.

    ``messages``: one [(json field, SLOT or a constant JSON text)] per message; ``cols``: the
    cell index of each slot, in order."""

    def __init__(self, messages: list[list[tuple[str, str | None]]], cols: list[int]):
        consts, cur = [], ""
        for m, fields in enumerate(messages):
            cur += SEP if m else ""
            for f, (name, v) in enumerate(fields):
                cur += ("{" if f == 0 else ",") + json.dumps(name) + ":"
                if v is SLOT:
                    consts.append(cur)
                    cur = ""
                else:
                    cur += v
            cur += "}"
        consts.append(cur)
        if len(consts) - 1 != len(cols):
            raise ValueError(f"{len(consts) - 1} slots for {len(cols)} cells")
        self._parts = [None] * (2 * len(consts) - 1)
        self._parts[0::2] = consts
        self._get = _getter(cols)
        self.n = len(messages)

    def text(self, cells: list[str]) -> str:
        parts = self._parts.copy()
        parts[1::2] = self._get(cells)
        return _null("".join(parts))

    def data(self, cells: list[str]) -> list[bytes]:
        """The messages' UTF-8 JSON, one per message."""
        return self.text(cells).encode().split(SEP.encode()) if self.n > 1 else [self.text(cells).encode()]


class RowEncoder:
    """One flight log's rows (their CSV text cells) -> the row channels' JSON messages.

    Built once per log from its columns and sidecar; encoding is one join of constant texts and
    the row's cells: the numbers are the CSV's own text ('nan', 'inf' -> null), the text columns
    JSON-quoted. The channels every row has (``row_topics``: /vehicle/state, /swing,
    /setpoints, and /controller/state for a controller with internal values) are one
    :class:`Joined`; /controller is its own, when the stage or the step changes. /vehicle/state's
    ``armed`` is the one value a row's cells do not hold: the caller appends its JSON text
    (``true``, ``false`` or ``null``) to the cells (:meth:`data`)."""

    def __init__(self, columns: list[str], meta: dict, log_name: str):
        idx = {c: i for i, c in enumerate(columns)}
        self.columns = list(columns)
        self.width = len(columns)
        self.t_index = idx["t"]
        self.text = [idx[c] for c in TEXT if c in idx]
        core = set(COLUMNS)
        estimate_cols = {col for _, col in ESTIMATE_FIELDS}
        self.estimated = "payload_probability" in idx
        state_cols = [c for c in columns if c not in core and c not in estimate_cols]
        self._state_cols = state_cols
        self._state_idx = [idx[c] for c in state_cols]
        self._quoted: list[int] | None = None  # the cells to JSON-quote (the extra text columns: on the first row)
        self.controller = str(meta.get("controller") or "autopilot velocity PID")
        self.log_name = log_name
        self.cable_m = cable_length_of(meta)

        def fields(pairs):
            keep = [(name, col) for name, col in pairs if col in idx]
            return [(name, SLOT) for name, _ in keep], [idx[col] for _, col in keep]

        swing = list(SWING_FIELDS) + (list(ESTIMATE_FIELDS) if self.estimated else [])
        messages, cols = [], []
        for pairs, const in ((STATE_FIELDS, []),
                             (swing, [("source", _quote("estimated" if self.estimated else "sensor"))]),
                             (SETPOINT_FIELDS, [])):
            parts, c = fields(pairs)
            if pairs is STATE_FIELDS:  # armed: the session's, appended to the cells by the caller
                parts, c = parts + [("armed", SLOT)], c + [self.width]
            messages.append(parts + const)
            cols += c
        self.row_topics = ["/vehicle/state", "/swing", "/setpoints"]
        if state_cols:
            messages.append([("t_s", SLOT), ("controller", _quote(self.controller))] + [(c, SLOT) for c in state_cols])
            cols += [self.t_index] + self._state_idx
            self.row_topics.append("/controller/state")
        self._rows = Joined(messages, cols)
        parts, c = fields(CONTROLLER_FIELDS)
        self._ctl = Joined([parts + [("controller", _quote(self.controller)), ("log", _quote(log_name))]], c)
        self._ctl_key = _getter([idx["stage"], idx["step"]])
        self._last_ctl = None
        self._scene_idx = [idx.get(c) for c in ("p_n", "p_e", "p_d", "roll", "pitch", "yaw", "theta_n", "theta_e")]

    def t_ns(self, cells: list[str]) -> int:
        return round(float(cells[self.t_index]) * 1e9)

    def data(self, cells: list[str]) -> tuple[list[bytes], bytes | None]:
        """(the ``row_topics``' messages, the /controller message or None when neither the stage
        nor the step changed) of one row: ``cells`` is its CSV text with the armed JSON text
        appended, and is changed in place (the text cells JSON-quoted)."""
        quoted = self._quoted
        if quoted is None:
            quoted = self._quoted = self.text + [i for i in self._state_idx if not _is_number(cells[i])]
        for i in quoted:
            cells[i] = _quote(cells[i])
        out = self._rows.data(cells)
        key = self._ctl_key(cells)
        if key == self._last_ctl:
            return out, None
        self._last_ctl = key
        return out, self._ctl.data(cells)[0]

    def encode(self, cells: list[str], armed: str = "null") -> list[tuple[str, str]]:
        """[(topic, JSON text)] of one row (its CSV cells, left as they are): /vehicle/state,
        /swing, /setpoints; /controller when the stage or the step changed (and on a log's first
        row); /controller/state when the controller logs internal values."""
        rows, ctl = self.data(list(cells) + [armed])
        out = [(t, d.decode()) for t, d in zip(self.row_topics[:3], rows)]
        if ctl is not None:
            out.append(("/controller", ctl.decode()))
        out += [(t, d.decode()) for t, d in zip(self.row_topics[3:], rows[3:])]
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
        text = json.dumps({"deletions": [], "entities": entities}, separators=(",", ":"))
        pieces = re.split(r'"@@(\w+)@@"', text)  # constants at even places, the slots' names between
        return _SceneTemplate(pieces[0::2], pieces[1::2])
    return template([vehicle]), template([vehicle, cable, payload])


SCENE_NUMBERS = ("sec", "nsec", "vx", "vy", "vz", "qx", "qy", "qz", "qw", "px", "py", "pz")
_SCENE_FORMAT = " ".join("%d" if n in ("sec", "nsec") else "%.6f" if n[0] == "q" else "%.4f" for n in SCENE_NUMBERS)


class _SceneTemplate:
    """A SceneUpdate's JSON as its constant texts and the slots between them: the numbers are
    formatted once each (one ``%`` of a tuple: positions to 0.1 mm, the quaternion to 1e-6) and
    joined in (a position appears twice: the cable's ends are the vehicle and the payload)."""

    def __init__(self, consts: list[str], slots: list[str]):
        self._parts = [None] * (2 * len(consts) - 1)
        self._parts[0::2] = consts
        self._get = operator.itemgetter(*(SCENE_NUMBERS.index(n) for n in slots))
        self._n = max(SCENE_NUMBERS.index(n) for n in slots) + 1
        self._format = " ".join(_SCENE_FORMAT.split(" ")[:self._n])

    def fill(self, numbers: tuple) -> str:
        parts = self._parts.copy()
        parts[1::2] = self._get((self._format % numbers[:self._n]).split(" "))
        return "".join(parts)


_SCENE_VEHICLE, _SCENE_ALL = _scene_templates()
_EMPTY_SCENE = '{"deletions":[],"entities":[]}'


def scene_json(t_ns: int, p_n, p_e, p_d, roll, pitch, yaw, theta_n, theta_e, cable_m: float = 1.0) -> str:
    """foxglove.SceneUpdate (JSON) with entities ``vehicle``, ``cable`` and ``payload`` in frame
    ``nwu`` (x north, y west, z up); positions in m to 0.1 mm. Without the swing angles, the
    vehicle alone; without a position, no entity."""
    isfinite = math.isfinite
    if not (isfinite(p_n) and isfinite(p_e) and isfinite(p_d)):
        return _EMPTY_SCENE
    qx, qy, qz, qw = quaternion_nwu(roll if isfinite(roll) else 0.0, pitch if isfinite(pitch) else 0.0,
                                    yaw if isfinite(yaw) else 0.0)
    sec, nsec = divmod(t_ns, 1_000_000_000)
    if not (isfinite(theta_n) and isfinite(theta_e)):
        return _SCENE_VEHICLE.fill((sec, nsec, p_n, -p_e, -p_d, qx, qy, qz, qw))
    dn, de, dd = payload_offset_ned(theta_n, theta_e, cable_m)
    return _SCENE_ALL.fill((sec, nsec, p_n, -p_e, -p_d, qx, qy, qz, qw, p_n + dn, -(p_e + de), -(p_d + dd)))


def _num(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else "null"


def reference_json(p) -> str:
    """A :class:`swingdamp.flights.common.Progress` as the /reference message."""
    return (f'{{"t_s":{_num(p.t_s)},"v_ref_n_mps":{_num(p.v_sp[0])},"v_ref_e_mps":{_num(p.v_sp[1])},'
            f'"step":{int(p.step)},"steps":{int(p.steps)},"stage":{_quote(p.stage)}}}')


LOG_LEVEL = {"info": 2, "warning": 3, "failure": 4}


def event_level(text: str) -> int:
    """foxglove.Log's level of a line the companion says (2 info, 3 warning, 4 error)."""
    from swingdamp.telemetry.mqtt import event_kind

    return LOG_LEVEL.get(event_kind(text), 2)


# ---------------------------------------------------------------------- the sinks

class _Subscriptions:
    """The server's listener: counts the clients' subscriptions as they come (on the SDK's
    thread), so that the tick after a client subscribes is already queued for it."""

    def __init__(self, live: "LiveView"):
        self._live = live

    def on_subscribe(self, client, channel) -> None:
        self._live._subscribed()

    def on_unsubscribe(self, client, channel) -> None:  # the pump's has_sinks() tells when none is left
        pass


class LiveView:
    """The run's Foxglove channels, its WebSocket server (if ``settings.serving``) and its
    ``run.mcap`` (if ``settings.mcap``), fed by the flight logs (a :data:`swingdamp.logs.ROW_SINK`),
    the damping controllers' predictions (:data:`swingdamp.logs.PREDICTION_SINK`) and by the
    mission's ``say``, ``stage`` and ``progress`` callbacks. Each message is encoded once; the
    recording's channels (a ``foxglove.Context`` of their own, the MCAP writer) take it at once,
    the server's only while a client is subscribed (known from the tick after its subscription:
    the server's listener), through a bounded queue that :meth:`pump` empties every ``PUMP_S`` of
    wall time (a burst costs the SDK's sending thread one wake-up instead of one per message;
    past ``settings.queue_size`` the oldest are dropped and counted). ``with`` (MCAP only) or
    ``await start()`` / ``await stop()`` (with the server and its pump task);
    :class:`LiveViewError` when the server cannot listen.

    ``clock`` (the vehicle's time, s) stamps the events between rows and ``armed`` (the session's
    armed state, a bool) fills /vehicle/state's ``armed``: set them to callables reading the
    vehicle's session (None: the last row's time; ``null``)."""

    PUMP_S = 0.1

    def __init__(self, settings: FoxgloveSettings, out_dir: str | Path | None, ts_s: float,
                 mcap_path: str | Path | None = None):
        self.settings = settings
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.ts_s = ts_s
        self.mcap_path = Path(mcap_path) if mcap_path is not None else (
            self.out_dir / MCAP_NAME if self.out_dir is not None and settings.mcap else None)
        self._counts: dict[str, int] = dict.fromkeys(channel_specs(ts_s), 0)  # besides the row channels'
        self.dropped = 0  # live messages the full queue dropped (the recording drops none)
        self.port: int | None = None
        self._server = self._writer = None
        self._contexts: list = []
        self._record: dict[str, object] = {}  # topic -> the recording's channel
        self._live: dict[str, object] = {}  # topic -> the server's channel
        self._pending: collections.deque = collections.deque()  # (live channel, data, t_ns)
        self._live_on = False  # a client is subscribed: queue for the server
        self._subscriptions = 0  # subscriptions the listener has seen (the SDK's thread counts them)
        self._subscriptions_seen = 0
        self.joined_s: list[float] = []  # the last row's vehicle time (s) at each subscription
        self._pump_task: asyncio.Task | None = None
        self._files: dict[int, _OpenLog] = {}
        self._later: list[tuple[Callable, tuple]] = []  # what to encode and log at the next drain(), in order
        self._t_ns = 0
        self._last_reference = None
        self.clock: Callable[[], float] | None = None  # the vehicle's time (s) for events between rows
        self.armed: Callable[[], bool] | None = None  # the session's armed state, for /vehicle/state
        self._next_scene_ns = -1  # none yet: the first row's
        self._next_flush_ns = 0
        self._scene_period_ns = round(1e9 / SCENE_HZ)

    @property
    def url(self) -> str | None:
        if self._server is None:
            return None
        host = self.settings.host
        return f"ws://{f'[{host}]' if ':' in host else host}:{self.port}"

    @property
    def published(self) -> dict[str, int]:
        """Messages published per topic (recorded, and queued for the clients while one is subscribed)."""
        out = dict(self._counts)
        for f in self._files.values():
            for topic in f.encoder.row_topics:
                out[topic] += f.rows
        return out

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
                                                     server_listener=_Subscriptions(self),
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
        """Encode what came since the last time (:meth:`drain`) and hand the queued messages (at
        most ``limit``) to the server; returns how many."""
        self.drain()
        pending = self._pending
        n = len(pending) if limit is None else min(limit, len(pending))
        popleft = pending.popleft
        for _ in range(n):
            ch, data, t_ns = popleft()
            ch.log(data, t_ns)
        self._watched()
        return n

    def close(self) -> None:
        self.drain()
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
        self._later.append((self._log_text, (topic, text, t_ns)))

    def _log_made(self, topic: str, make: Callable[..., str | None], args: tuple, t_ns: int) -> None:
        """``make(*args)`` (the message's JSON text, or None for none) logged on ``topic`` when the
        pending messages are encoded."""
        self._later.append((self._log_text_of, (topic, make, args, t_ns)))

    def drain(self) -> None:
        """Encode and log what came since the last time, in the order it came: the rows and
        messages of up to a second of vehicle time at once (run from :meth:`flush` once per
        second, and from :meth:`pump` every ``PUMP_S`` while serving). In one burst the
        encoding and the SDK's calls run on a warm cache: one at a time between the plant's
        ticks each cost several times as much."""
        while self._later:
            later, self._later = self._later, []
            for fn, args in later:
                fn(*args)

    def _log_text(self, topic: str, text: str, t_ns: int) -> None:
        self._log_data(topic, text.encode(), t_ns)

    def _log_text_of(self, topic: str, make, args: tuple, t_ns: int) -> None:
        text = make(*args)
        if text is not None:
            self._log_data(topic, text.encode(), t_ns)

    # ------------------------------------------------------------ the row sink (on the tick)

    def opened(self, path: Path, columns: list[str], meta: dict) -> int:
        key = len(self._files)
        enc = RowEncoder(columns, meta, Path(path).name)
        self._files[key] = _OpenLog(enc, [self._record[t] for t in enc.row_topics] if self._record else [],
                                    [self._live[t] for t in enc.row_topics] if self._live else [])
        self._watched()
        return key

    def row(self, key: int, cells: list[str]) -> None:
        """One row of a flight log (its CSV cells, which this keeps and changes: the writer is done
        with them): its time and the session's armed state now, its messages at the next
        :meth:`drain` (within a second of vehicle time)."""
        f = self._files[key]
        t_ns = self._t_ns = round(float(cells[f.encoder.t_index]) * 1e9)
        armed = self.armed
        cells.append("null" if armed is None else "true" if armed() else "false")
        f.rows += 1
        self._later.append((self._encode_row, (f, cells, t_ns)))
        if t_ns >= self._next_flush_ns:
            self._next_flush_ns = t_ns + 1_000_000_000
            self.flush()

    def _encode_row(self, f: "_OpenLog", cells: list[str], t_ns: int) -> None:
        enc = f.encoder
        rows, ctl = enc.data(cells)
        for ch, data in zip(f.record, rows):
            ch.log(data, t_ns)
        if self._live_on:
            pending = self._pending
            over = len(pending) + len(rows) - pending.maxlen
            if over > 0:
                self.dropped += over
            pending.extend(zip(f.live, rows, itertools.repeat(t_ns, len(rows))))
        if ctl is not None:
            self._log_data("/controller", ctl, t_ns)
        if t_ns >= self._next_scene_ns:
            self._next_scene_ns = _next_due(self._next_scene_ns, t_ns, self._scene_period_ns)
            self._log_text("/scene", enc.scene(cells), t_ns)

    def _log_data(self, topic: str, data: bytes, t_ns: int) -> None:
        ch = self._record.get(topic)
        if ch is not None:
            ch.log(data, t_ns)
        if self._live_on:
            pending = self._pending
            if len(pending) == pending.maxlen:
                self.dropped += 1
            pending.append((self._live[topic], data, t_ns))
        self._counts[topic] += 1

    def closed(self, key: int, status: str) -> None:
        self.flush()

    def flush(self) -> None:
        """Everything so far encoded (:meth:`drain`) and the MCAP's current chunk written out
        (what a killed run keeps)."""
        self.drain()
        if self._writer is not None:
            self._writer.flush()

    # ------------------------------------------------------------ the prediction sink (on the tick)

    def controller(self, name: str, ctl) -> "Predictions | None":
        """A :data:`swingdamp.logs.PREDICTION_SINK`: the feed of one controller's flight (called on
        its stepped ticks by the damping stage), or None when ``ctl`` predicts nothing (its axes
        have no ``one_step``: the shapers and the PID). The MPC's axes also predict their horizon
        (``prediction``); the LQR's (and MinTime's) give their planar model's one step."""
        north, east = getattr(ctl, "north", None), getattr(ctl, "east", None)
        if not all(hasattr(a, "one_step") for a in (north, east)):
            return None
        model = getattr(getattr(north, "model", None), "method", "") or ("physical" if hasattr(north, "params") else "")
        return Predictions(self, name, north, east, self.ts_s, str(model))

    # ------------------------------------------------------------ the mission's callbacks

    def progress(self, p) -> None:
        """The step reference, when it changes (it is piecewise constant: plot it as steps)."""
        key = (p.v_sp, p.step, p.stage)
        if key != self._last_reference:
            self._last_reference = key
            self._log("/reference", reference_json(p), round(p.t_s * 1e9))

    def _subscribed(self) -> None:
        """A client subscribed (the server's listener, on its thread): queue from the next tick on."""
        self._subscriptions += 1
        self.joined_s.append(self._t_ns / 1e9)
        if self._live:
            self._live_on = True

    def _watched(self) -> None:
        """Whether a client is subscribed now (at each log's start, each event and each pump);
        one that subscribed since the last look stays counted until its sink is in place."""
        if self._live:
            seen, self._subscriptions_seen = self._subscriptions_seen, self._subscriptions
            self._live_on = seen != self._subscriptions or any(ch.has_sinks() for ch in self._live.values())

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

    def link_lost(self, reason: str) -> None:
        self.say(f"link lost: {reason}; stopped commanding, asked for Hold", level=4)

    def summary(self) -> dict:
        """Messages published per topic, live drops, the server's URL and the MCAP file."""
        return {"published": self.published, "dropped": self.dropped, "url": self.url,
                "mcap": str(self.mcap_path) if self.mcap_path is not None else None}


@dataclass
class _OpenLog:
    """A flight log the live view is fed: its encoder, the row channels (recording, server)."""

    encoder: RowEncoder
    record: list
    live: list
    rows: int = 0


def _next_due(due_ns: int, t_ns: int, period_ns: int) -> int:
    """The next time a ``period_ns`` channel is due after one published at ``t_ns`` (due at
    ``due_ns``; -1: the first): one period on, or a period after ``t_ns`` after a gap longer than a
    period (the first, or a pause in the rows)."""
    nxt = due_ns + period_ns
    return nxt if due_ns >= 0 and nxt > t_ns else t_ns + period_ns


class Predictions:
    """One damping controller's predictions, on its stepped ticks (``feed(t_s, measurement,
    reference)``, the damping stage's hook): at ``PREDICTION_HZ`` of vehicle time, for the MPC
    /mpc/prediction (each axis's :meth:`swingdamp.control.mpc.AxisMPC.prediction` over the
    horizon), and for the MPC, the LQR and MinTime the model's one-step prediction
    (:meth:`~swingdamp.control.mpc.AxisMPC.one_step`, :meth:`~swingdamp.control.lqr.AxisLQR.one_step`), published on
    /model/one_step at the next tick beside what was measured there (when that tick was stepped:
    a missed one in between drops it). Nothing is computed on the other ticks."""

    def __init__(self, live: LiveView, name: str, north, east, ts_s: float, model: str):
        self.live, self.north, self.east, self.ts_s = live, north, east, ts_s
        self._period_ns = round(1e9 / PREDICTION_HZ)
        self._next_ns = -1  # none yet: the first stepped tick's
        self._one_step = None  # (t_s, (v_n, theta_n), (v_e, theta_e)) predicted for the next tick
        self._head = f'"controller":{_quote(name)}'
        self._model = f'"model":{_quote(model)}'
        self._horizon = hasattr(north, "prediction")  # the MPC's: /mpc/prediction too

    def __call__(self, t_s: float, m, reference) -> None:
        pend = self._one_step
        if pend is not None:
            self._one_step = None
            if t_s - pend[0] < 1.5 * self.ts_s:
                self.live._log_made("/model/one_step", one_step_json, (t_s, pend, m, self._head, self._model),
                                    round(t_s * 1e9))
        t_ns = round(t_s * 1e9)
        if t_ns < self._next_ns:
            return
        self._next_ns = _next_due(self._next_ns, t_ns, self._period_ns)
        n, e = self.north, self.east
        if self._horizon:
            d, v_n, th_n = n.prediction(reference[0])
            _, v_e, th_e = e.prediction(reference[1])
            self.live._log_made("/mpc/prediction", prediction_json,
                                (t_s, d, self.ts_s, v_n, th_n, v_e, th_e, self._head), t_ns)
        self._one_step = (t_s, n.one_step(), e.one_step())


def prediction_json(t_s: float, d: int, ts_s: float, v_n, theta_n, v_e, theta_e, head: str) -> str | None:
    """/mpc/prediction's JSON: the horizon's vehicle times (every ``PREDICTION_STRIDE`` th tick from
    d + 1 ticks after ``t_s``) and the predicted v (m/s) and theta (rad) per axis, to
    ``PREDICTION_DECIMALS`` decimals (one ``%`` of one template for the five series: a third of
    what rounding and ``json.dumps`` of each cost); None when a prediction is not finite."""
    import numpy as np

    k = PREDICTION_STRIDE
    ticks = np.arange(d + 1, d + 1 + len(v_n), k)
    Y = np.vstack([t_s + ticks * ts_s, v_n[::k], theta_n[::k], v_e[::k], theta_e[::k]])
    if not np.isfinite(Y).all():
        return None
    series = _series_template(Y.shape[1]) % tuple(Y.ravel().tolist())
    return f'{{"t_s":{t_s!r},{head},"delay_ticks":{d},{series}}}'


@functools.lru_cache(maxsize=8)
def _series_template(n: int) -> str:
    numbers = "[" + ",".join([f"%.{PREDICTION_DECIMALS}f"] * n) + "]"
    return ",".join(f'"{name}":{numbers}' for name in ("t_pred_s", "v_n_mps", "theta_n_rad", "v_e_mps",
                                                         "theta_e_rad"))


def one_step_json(t_s: float, pend, m, head: str, model: str) -> str:
    """/model/one_step's JSON: what the model predicted at ``pend[0]`` for this tick, beside the
    measurement ``m`` here (the controllers' :class:`swingdamp.control.base.Measurement`)."""
    (t0, (pv_n, pth_n), (pv_e, pth_e)) = pend
    return (f'{{"t_s":{t_s!r},"predicted_at_s":{t0!r},{head},{model},'
            f'"predicted_v_n_mps":{_num(pv_n)},"measured_v_n_mps":{_num(m.v_n)},'
            f'"predicted_theta_n_rad":{_num(pth_n)},"measured_theta_n_rad":{_num(m.theta_n)},'
            f'"predicted_v_e_mps":{_num(pv_e)},"measured_v_e_mps":{_num(m.v_e)},'
            f'"predicted_theta_e_rad":{_num(pth_e)},"measured_theta_e_rad":{_num(m.theta_e)}}}')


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
    response and the 3D view, with the model's one-step prediction against the measurement, the
    MPC's latest horizon and the event lines beside them (``foxglove.layouts``)."""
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
    one_step = plot("the model one tick ahead (damping)", [
        ("/model/one_step.predicted_v_n_mps", "v N predicted (m/s)"), ("/model/one_step.measured_v_n_mps", "v N"),
        ("/model/one_step.predicted_theta_n_rad", "theta N predicted (rad)"),
        ("/model/one_step.measured_theta_n_rad", "theta N (rad)")])
    horizon = fl.PlotPanel(title="the MPC's latest prediction over its horizon (x: vehicle time, s)",
                           config=fl.PlotConfig(show_legend=True, x_axis_val="currentCustom",
                                                x_axis_path=fl.PlotXAxisPath(value="/mpc/prediction.t_pred_s[:]"),
                                                paths=[fl.PlotSeries(value=f"/mpc/prediction.{f}[:]", label=label)
                                                       for f, label in (("v_n_mps", "v N (m/s)"),
                                                                        ("theta_n_rad", "theta N (rad)"),
                                                                        ("v_e_mps", "v E (m/s)"),
                                                                        ("theta_e_rad", "theta E (rad)"))]))
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=swing), fl.SplitItem(content=step), fl.SplitItem(content=one_step)])),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2, content=scene), fl.SplitItem(proportion=1, content=horizon),
            fl.SplitItem(proportion=1, content=log)]))]))
    return json.dumps(json.loads(layout.to_json()), indent=1) + "\n"
