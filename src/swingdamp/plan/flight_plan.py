"""Flight plans: TOML files that say how to connect, how to fly and within which limits.

A plan is validated completely before anything flies; every problem raises :class:`PlanError`
naming the dotted key and, when the plan came from a file, ``file:line``. The dataclasses below
are the schema (the shared loader :mod:`tomlschema`) and hold every default; the rules that
tie keys together (steps against the safety limits, horizons) are checked here.
``flightplans/reference.toml`` documents every key.

One home per plan fact: Ts's default is :data:`DEFAULT_SAMPLE_TIME_S` (everything else takes Ts
from the plan or a log's header), the payload-angle source is parsed once into
:class:`PayloadAngles`, the controllers' names are :data:`CONTROLLERS`, and ``[damping.mpc]`` is
the controller's own :class:`swingdamp.control.mpc_settings.MPCSettings`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swingdamp.control import defaults
from swingdamp.control.kinds import SPECS as CONTROLLER_SPECS, models_needed, spec_of
from swingdamp.control.mpc_settings import PLAN_DEFAULTS as PLAN_MPC_DEFAULTS, PLAN_KEYS as PLAN_MPC_KEYS, MPCSettings
from swingdamp.frames import heading_unit
from swingdamp._tomlschema import SchemaError, build, check_number, convert, load_toml, spec


class PlanError(ValueError):
    """A flight plan is invalid; the message names the key (and file line where known)."""


@dataclass(frozen=True)
class ConnectionSection:
    url: str = "udpin://0.0.0.0:14540"  # PX4 SITL's offboard port
    heartbeat_timeout_s: float = spec(10.0, ge=0.1, le=600.0)
    # MAVLink 2 signing: a file holding the key (64 hex digits or a passphrase), relative to the
    # plan's folder; "" = no signing. provision_signing: give the key to an autopilot that has none
    signing_key_file: str = ""
    provision_signing: bool = False


@dataclass(frozen=True)
class MqttSection:
    """Telemetry, status, events and commands over MQTT (:mod:`swingdamp.telemetry.mqtt`); "" = off."""

    url: str = ""  # mqtt://[user:pass@]host[:port] or mqtts://... (TLS)
    vehicle_id: str = "1"  # topics under swingdamp/<vehicle_id>/
    telemetry_hz: float = spec(10.0, gt=0.0, le=100.0)  # of vehicle time
    ca_file: str = ""  # TLS: trust this CA (PEM), relative to the plan; "" = the system's
    tls_insecure: bool = False  # TLS: do not check the broker's host name
    queue_size: int = spec(2000, ge=10)  # messages held while the broker is away; more are dropped


@dataclass(frozen=True)
class FoxgloveSection:
    """The live Foxglove view and the run's MCAP file (:mod:`swingdamp.telemetry.live_view`)."""

    listen: str = ""  # [HOST:]PORT of the live view's WebSocket server (0: any free port); "" = no server
    mcap: bool = True  # record the run as run.mcap beside the CSVs
    queue_size: int = spec(4096, ge=16)  # messages held per WebSocket client; its oldest are dropped past that


# Ts (s) of the control ticks and the logs when a plan does not say: the one default of Ts. Everything
# else takes Ts from the plan or from a log's header (swingdamp.logs.FlightLog.ts).
DEFAULT_SAMPLE_TIME_S = 0.03


@dataclass(frozen=True)
class FlightSection:
    takeoff_altitude_m: float = spec(2.5, ge=0.5, le=100.0)  # above home
    sample_time_s: float = spec(DEFAULT_SAMPLE_TIME_S, ge=0.005, le=0.1)  # Ts of the control ticks and logs
    payload_angles: str = "debug_vect:PAYLOAD"  # or "none", "estimated", "estimated+debug_vect:NAME", "position:SYSID"
    autopilot: str = "auto"  # "px4", "ardupilot", or "auto": the HEARTBEAT's autopilot field says (swingdamp.link.dialect)
    # with payload_angles = "position:SYSID": how far (s) the vehicle's reported position lags the
    # payload's (its EKF against the payload's GPS; ArduPilot SITL: 0.026); the payload's report at t
    # is compared with the vehicle's report of t + this (swingdamp.link.payload_position)
    payload_position_offset_s: float = spec(0.0, ge=-0.2, le=0.2)


@dataclass(frozen=True)
class SafetyLimits:
    max_horizontal_speed_mps: float = spec(3.0, gt=0.0)  # refuse steps above it; abort if flown 50 % above
    max_acceleration_mps2: float = spec(4.0, gt=0.0)  # bound on acceleration setpoints
    geofence_radius_m: float = spec(50.0, gt=0.0)  # horizontal distance from the offboard start
    altitude_min_m: float = spec(1.0, gt=0.0)  # above home
    altitude_max_m: float = spec(20.0, gt=0.0)
    max_swing_deg: float = spec(35.0, gt=0.0)  # payload angle beyond which a flight is aborted (hold, land)
    # a damping controller's measurement older than this is a controller failure (velocity hold, land)
    max_measurement_age_s: float = spec(0.2, gt=0.0)
    # a damping controller whose payload swing passes this hands the vehicle back to the
    # autopilot's velocity hold (before max_swing_deg aborts the flight); the run is degraded
    handback_swing_deg: float = spec(25.0, gt=0.0)


@dataclass(frozen=True)
class Step:
    v_n_mps: float
    v_e_mps: float
    dwell_s: float


@dataclass(frozen=True)
class GeneratedSteps:
    """Seeded random steps (:func:`generate_steps`)."""

    seed: int = spec(0, ge=0)
    count: int = spec(18, ge=1, le=500)
    amplitude_mps: float = spec(1.5, gt=0.0)
    dwell_min_s: float = spec(4.0, gt=0.0)
    dwell_max_s: float = spec(8.0, gt=0.0)


AXES = ("N", "E")


@dataclass(frozen=True)
class IdentificationPlan:
    axis: str = spec("N", choices=("N", "E", "both"))
    steps: tuple[Step, ...] = ()
    settle_s: float = spec(3.0, ge=0.0, le=60.0)  # hover in OFFBOARD before the first step and after the last
    gains: tuple[tuple[str, float], ...] = ()  # PX4 parameter overrides, restored afterwards
    generated: GeneratedSteps | None = None  # the generator settings the steps came from, if any


CONTROLLERS = tuple(CONTROLLER_SPECS)  # the names a plan can give, in the plan's order (swingdamp.control.kinds)
DEFAULT_CONTROLLERS = ("PID", "LQR", "MPC")


@dataclass(frozen=True)
class LQRSettings:
    Q: tuple[float, float, float, float] = spec(defaults.LQR_Q, ge=0.0)  # [integral, v, theta, theta_dot]
    R: float = spec(defaults.LQR_R, gt=0.0)
    model: str = spec("greybox", choices=("greybox", "whitebox"))  # where the planar model comes from


def _plan_mpc() -> MPCSettings:
    """The [damping.mpc] a plan without one flies: the controller's settings with the plan's slew bound."""
    return MPCSettings(**PLAN_MPC_DEFAULTS)


@dataclass(frozen=True)
class DampingPlan:
    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS
    axis: str = spec("N", choices=AXES)
    direction_deg: float = 0.0  # the steps' heading from North toward East (deg): 0 for axis N, 90 for E
    steps: tuple[Step, ...] = ()
    settle_s: float = spec(5.0, ge=0.0, le=60.0)  # hover flown by each controller before its steps
    reidentify: bool = True  # a payload change seen in flight: re-identify and re-design, without landing
    shaper_frequency_scale: float = spec(1.0, gt=0.0)  # PID+ZV/ZVD tuned to this times the identified frequency
    # the LQR's and MPC's weights are the design at a payload swinging at this frequency (Hz), rescaled
    # to the identified swing (swingdamp.design.swing_scaling); 0: the weights as given on any payload
    reference_swing_hz: float = spec(defaults.REFERENCE_SWING_HZ, ge=0.0, le=10.0)
    lqr: LQRSettings = field(default_factory=LQRSettings)
    # [damping.mpc] (swingdamp.control.mpc_settings: its keys are PLAN_MPC_KEYS; the |a| bound is
    # safety.max_acceleration_mps2, set by the design with the link's input delay)
    mpc: MPCSettings = field(default_factory=_plan_mpc)

    @property
    def unit(self) -> tuple[float, float]:
        """(N, E) unit vector of the steps' direction."""
        return heading_unit(self.direction_deg)


@dataclass(frozen=True)
class PayloadAngles:
    """Where the payload's swing angles come from (``flight.payload_angles``), parsed once by
    :meth:`parse`; ``str()`` gives the plan's text back. Nothing set: no angles ("none")."""

    vector: str | None = None  # the DEBUG_VECT name carrying a payload sensor's angles
    sysid: int | None = None  # the MAVLink system of a payload reporting its own position (swingdamp.link.payload_position)
    estimated: bool = False  # the controllers fly on the swing estimated from the IMU (a sensor, if named, is logged)

    @classmethod
    def parse(cls, value: str, key: str = "flight.payload_angles") -> "PayloadAngles":
        """'none', 'debug_vect:NAME' (a sensor), 'estimated' (from the IMU),
        'estimated+debug_vect:NAME' (from the IMU, the sensor logged beside the estimate) or
        'position:SYSID' (from the GLOBAL_POSITION_INT of the payload's own MAVLink system, 1-255,
        against the vehicle's); :class:`PlanError` naming ``key`` otherwise."""
        if value == "none":
            return cls()
        if value == "estimated":
            return cls(estimated=True)
        p = re.fullmatch(r"position:([0-9]{1,3})", value)
        if p and 1 <= int(p.group(1)) <= 255:
            return cls(sysid=int(p.group(1)))
        m = re.fullmatch(r"(estimated\+)?debug_vect:([A-Za-z0-9_]{1,10})", value)
        if not m:
            raise PlanError(f"{key}: expected 'none', 'debug_vect:NAME' (NAME up to 10 characters), 'estimated', "
                            f"'estimated+debug_vect:NAME' or 'position:SYSID' (SYSID 1-255), got {value!r}")
        return cls(vector=m.group(2), estimated=m.group(1) is not None)

    def __str__(self) -> str:
        if self.sysid is not None:
            return f"position:{self.sysid}"
        if self.vector is not None:
            return f"{'estimated+' if self.estimated else ''}debug_vect:{self.vector}"
        return "estimated" if self.estimated else "none"

    @property
    def any(self) -> bool:
        """Some source of angles: a sensor, the payload's position or the IMU's estimate."""
        return self.vector is not None or self.sysid is not None or self.estimated


@dataclass(frozen=True)
class FlightPlan:
    name: str = "plan"
    connection: str = ConnectionSection.url
    heartbeat_timeout_s: float = ConnectionSection.heartbeat_timeout_s
    signing_key_file: str = ConnectionSection.signing_key_file
    provision_signing: bool = ConnectionSection.provision_signing
    takeoff_altitude_m: float = FlightSection.takeoff_altitude_m
    sample_time_s: float = FlightSection.sample_time_s
    # the text of flight.payload_angles is parsed on construction (dataclasses.replace with a string too)
    payload_angles: PayloadAngles = field(default_factory=lambda: PayloadAngles.parse(FlightSection.payload_angles))
    autopilot: str = FlightSection.autopilot
    payload_position_offset_s: float = FlightSection.payload_position_offset_s
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    identification: IdentificationPlan | None = None
    damping: DampingPlan | None = None
    mqtt: MqttSection = field(default_factory=MqttSection)
    foxglove: FoxgloveSection = field(default_factory=FoxgloveSection)
    source: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.payload_angles, str):
            object.__setattr__(self, "payload_angles", PayloadAngles.parse(self.payload_angles))

    @property
    def payload_vector(self) -> str | None:
        """The DEBUG_VECT name carrying a payload sensor's swing angles, or None (no sensor)."""
        return self.payload_angles.vector

    @property
    def payload_sysid(self) -> int | None:
        """The MAVLink system of a payload that reports its own position (``position:SYSID``), or None."""
        return self.payload_angles.sysid

    @property
    def estimated_angles(self) -> bool:
        """The controllers fly on the swing estimated from the IMU (a sensor, if named, is logged)."""
        return self.payload_angles.estimated

    def as_dict(self) -> dict:
        """The plan as plain data (for the logs' sidecars): a broker password is never in it;
        ``payload_angles`` as the plan's text."""
        d = dataclasses.asdict(self)
        d["payload_angles"] = str(self.payload_angles)
        if self.damping is not None:  # the MPC's plan keys only (not the controller's constants)
            d["damping"]["mpc"] = self.damping.mpc.plan_dict()
        if self.mqtt.url:
            from swingdamp.telemetry.mqtt import MqttUrlError, parse_mqtt_url
            try:
                d["mqtt"]["url"] = parse_mqtt_url(self.mqtt.url).redacted_url()
            except MqttUrlError:
                d["mqtt"]["url"] = "(invalid)"
        return d

    def mqtt_settings(self):
        """The :class:`swingdamp.telemetry.mqtt.MqttSettings` of the plan's [mqtt] section, or None (off)."""
        from swingdamp.telemetry.mqtt import parse_mqtt_url

        m = self.mqtt
        if not m.url:
            return None
        return parse_mqtt_url(m.url, vehicle_id=m.vehicle_id, telemetry_hz=m.telemetry_hz,
                              ca_file=m.ca_file or None, tls_insecure=m.tls_insecure, queue_size=m.queue_size)


    def foxglove_settings(self):
        """The :class:`swingdamp.telemetry.live_view.FoxgloveSettings` of the plan's [foxglove] section."""
        from swingdamp.telemetry.live_view import FoxgloveSettings, parse_listen

        f = self.foxglove
        host, port = parse_listen(f.listen) if f.listen else (FoxgloveSettings.host, None)
        return FoxgloveSettings(host=host, port=port, mcap=f.mcap, queue_size=f.queue_size)


def not_flyable(plan: FlightPlan) -> str | None:
    """Why ``plan`` cannot fly as it is configured (checked before anything flies), or None."""
    if plan.identification is None and plan.damping is None:
        return "the plan has neither [identification] nor [damping]; nothing to fly"
    needs_angles = [c for c in (plan.damping.controllers if plan.damping else ()) if spec_of(c).needs_angles]
    if needs_angles and not plan.payload_angles.any:
        return (f"{' and '.join(needs_angles)} damping needs the payload's swing angles, but "
                f"flight.payload_angles is 'none' (no payload sensor): fly the PID only, give the angles' "
                f"source (debug_vect:NAME, or position:SYSID for a payload reporting its own position), or "
                f"estimate them from the IMU ('estimated')")
    return None


def needs_models(plan: FlightPlan) -> bool:
    """The plan's damping flies on fitted models (a controller's design or the swing estimator needs them)."""
    return plan.damping is not None and bool(models_needed(plan.damping.controllers, plan.payload_angles.estimated))


# ---------------------------------------------------------------------- loading

def load_plan(path: str | Path) -> FlightPlan:
    path = Path(path)
    return load_toml(path, lambda data: _build_plan(data, path.stem, str(path)), PlanError, "plan")


def plan_from_mapping(data: dict[str, Any], default_name: str = "plan", source: str | None = None) -> FlightPlan:
    """Validate a parsed plan; raises PlanError."""
    try:
        return _build_plan(data, default_name, source)
    except SchemaError as exc:
        raise PlanError(str(exc)) from None


_TOP = ("name", "connection", "flight", "safety", "identification", "damping", "mqtt", "foxglove")


def _only(d: dict, allowed, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            full = f"{prefix}.{k}" if prefix else k
            raise SchemaError(full, f"unknown key (expected one of {', '.join(sorted(allowed))})")


def _table(v, key: str) -> dict:
    if not isinstance(v, dict):
        raise SchemaError(key, "must be a table")
    return v


def _build_plan(data, default_name, source) -> FlightPlan:
    _only(_table(data, ""), _TOP, "")
    name = convert(str, data.get("name", default_name), "name")
    conn = build(ConnectionSection, data.get("connection", {}), "connection")
    from swingdamp.link.transports import ConnectionStringError, parse_connection
    try:
        parse_connection(conn.url)
    except ConnectionStringError as exc:
        raise SchemaError("connection.url", str(exc)) from None
    flight = build(FlightSection, data.get("flight", {}), "flight")
    try:
        angles = PayloadAngles.parse(flight.payload_angles)
    except PlanError as exc:
        raise SchemaError("flight.payload_angles", str(exc).split(": ", 1)[1]) from None
    from swingdamp.link.dialect import AUTOPILOTS
    if flight.autopilot not in AUTOPILOTS:
        raise SchemaError("flight.autopilot", f"must be one of {', '.join(AUTOPILOTS)}, got {flight.autopilot!r}")
    safety = build(SafetyLimits, data.get("safety", {}), "safety")
    if safety.altitude_min_m >= safety.altitude_max_m:
        raise SchemaError("safety.altitude_min_m", f"must be below safety.altitude_max_m ({safety.altitude_max_m})")
    alt = flight.takeoff_altitude_m
    if not safety.altitude_min_m <= alt <= safety.altitude_max_m:
        raise SchemaError("flight.takeoff_altitude_m", f"{alt} m is outside the safety altitude band "
                                                       f"[{safety.altitude_min_m}, {safety.altitude_max_m}] m")
    ident = _identification(data["identification"], safety) if "identification" in data else None
    damping = _damping(data["damping"], safety) if "damping" in data else None
    mqtt = build(MqttSection, data.get("mqtt", {}), "mqtt")
    if mqtt.url:
        from swingdamp.telemetry.mqtt import MqttUrlError, parse_mqtt_url
        try:
            parse_mqtt_url(mqtt.url, vehicle_id=mqtt.vehicle_id)
        except MqttUrlError as exc:
            raise SchemaError("mqtt.url", str(exc)) from None
    if mqtt.ca_file and source is not None and not Path(mqtt.ca_file).is_absolute():
        mqtt = dataclasses.replace(mqtt, ca_file=str(Path(source).parent / mqtt.ca_file))
    foxglove = build(FoxgloveSection, data.get("foxglove", {}), "foxglove")
    if foxglove.listen:
        from swingdamp.telemetry.live_view import LiveViewError, parse_listen
        try:
            parse_listen(foxglove.listen)
        except LiveViewError as exc:
            raise SchemaError("foxglove.listen", str(exc)) from None
    key_file = conn.signing_key_file
    if key_file and source is not None and not Path(key_file).is_absolute():
        key_file = str(Path(source).parent / key_file)
    return FlightPlan(name=name, connection=conn.url, heartbeat_timeout_s=conn.heartbeat_timeout_s,
                      signing_key_file=key_file, provision_signing=conn.provision_signing,
                      takeoff_altitude_m=alt, sample_time_s=flight.sample_time_s,
                      payload_angles=angles, autopilot=flight.autopilot,
                      payload_position_offset_s=flight.payload_position_offset_s, safety=safety,
                      identification=ident, damping=damping, mqtt=mqtt, foxglove=foxglove, source=source)


def _damping(d, safety: SafetyLimits) -> DampingPlan:
    _only(_table(d, "damping"), {"controllers", "axis", "direction_deg", "steps", "settle_s", "reidentify",
                                 "shaper_frequency_scale", "reference_swing_hz", "lqr", "mpc"}, "damping")
    ctl = d.get("controllers", list(DEFAULT_CONTROLLERS))
    if not isinstance(ctl, list) or not ctl or any(c not in CONTROLLERS for c in ctl) or len(set(ctl)) != len(ctl):
        raise SchemaError("damping.controllers", f"must be a list of distinct names from {', '.join(CONTROLLERS)}, "
                                                 f"got {ctl!r}")
    scalars = build(DampingPlan, {k: d[k] for k in ("axis", "settle_s", "reidentify", "shaper_frequency_scale",
                                                     "reference_swing_hz", "lqr") if k in d}, "damping")
    scalars = dataclasses.replace(scalars, mpc=_mpc(d.get("mpc", {})))
    if "direction_deg" in d:
        if "axis" in d:
            raise SchemaError("damping.direction_deg", "give either 'axis' or 'direction_deg', not both")
        direction = check_number(d["direction_deg"], "damping.direction_deg", ge=-360.0, le=360.0)
    else:
        direction = 0.0 if scalars.axis == "N" else 90.0
    c, s_ = heading_unit(direction)
    if "steps" not in d:
        raise SchemaError("damping", "needs 'steps': a list of [velocity_mps, dwell_s]")
    raw = d["steps"]
    if not isinstance(raw, list) or not raw:
        raise SchemaError("damping.steps", "must be a non-empty list of [velocity_mps, dwell_s]")
    steps = []
    for i, item in enumerate(raw):
        key = f"damping.steps[{i}]"
        if not isinstance(item, list) or len(item) != 2:
            raise SchemaError(key, f"must be a list of 2 numbers, got {item!r}")
        v, dwell = (check_number(x, key) for x in item)
        if not dwell > 0:
            raise SchemaError(key, f"dwell must be > 0 s, got {dwell}")
        if abs(v) > safety.max_horizontal_speed_mps:
            raise SchemaError(key, f"{abs(v):.2f} m/s is above safety.max_horizontal_speed_mps "
                                   f"= {safety.max_horizontal_speed_mps}")
        steps.append(Step(v * c, v * s_, dwell))
    reach = max_excursion(steps * len(ctl))  # the controllers fly the steps one after another
    if reach > safety.geofence_radius_m:
        raise SchemaError("damping.steps", f"the {len(ctl)} controllers' steps fly {reach:.1f} m from the start, "
                                           f"beyond safety.geofence_radius_m = {safety.geofence_radius_m} "
                                           f"(make the steps return to the start)")
    if scalars.mpc.Nc > scalars.mpc.Np:
        raise SchemaError("damping.mpc.Nc", f"the control horizon ({scalars.mpc.Nc}) cannot exceed the prediction "
                                            f"horizon ({scalars.mpc.Np})")
    return dataclasses.replace(scalars, controllers=tuple(ctl), steps=tuple(steps), direction_deg=direction)


def _mpc(table) -> MPCSettings:
    """[damping.mpc] as the controller's settings: only the plan's keys, named as the plan names them."""
    _only(_table(table, "damping.mpc"), PLAN_MPC_KEYS, "damping.mpc")
    fields = {PLAN_MPC_KEYS[k]: v for k, v in table.items()}
    try:
        return build(MPCSettings, {**PLAN_MPC_DEFAULTS, **fields}, "damping.mpc")
    except SchemaError as exc:  # the field's name back to the plan's key
        key = next((f"damping.mpc.{k}" for k, f in PLAN_MPC_KEYS.items() if exc.key == f"damping.mpc.{f}"), exc.key)
        raise SchemaError(key, exc.message) from None


def _identification(d, safety: SafetyLimits) -> IdentificationPlan:
    _only(_table(d, "identification"), {"axis", "steps", "generated", "settle_s", "gains"}, "identification")
    scalars = build(IdentificationPlan, {k: d[k] for k in ("axis", "settle_s") if k in d}, "identification")
    axis = scalars.axis
    if ("steps" in d) == ("generated" in d):
        raise SchemaError("identification", "give exactly one of 'steps' (a list) or '[identification.generated]'")
    generated = None
    if "steps" in d:
        steps = _listed_steps(d["steps"], axis)
    else:
        generated = build(GeneratedSteps, d["generated"], "identification.generated")
        if generated.dwell_max_s < generated.dwell_min_s:
            raise SchemaError("identification.generated.dwell_max_s", f"must be >= dwell_min_s "
                                                                      f"({generated.dwell_min_s})")
        amp = generated.amplitude_mps * (math.sqrt(2.0) if axis == "both" else 1.0)
        if amp > safety.max_horizontal_speed_mps + 1e-9:
            raise SchemaError("identification.generated.amplitude_mps",
                              f"steps up to {amp:.2f} m/s would exceed safety.max_horizontal_speed_mps "
                              f"= {safety.max_horizontal_speed_mps}")
        steps = generate_steps(generated.seed, generated.count, generated.amplitude_mps, generated.dwell_min_s,
                               generated.dwell_max_s, axis)
    for i, s in enumerate(steps):
        speed = math.hypot(s.v_n_mps, s.v_e_mps)
        if speed > safety.max_horizontal_speed_mps + 1e-9:
            key = "identification.steps" if generated is None else "identification.generated.amplitude_mps"
            raise SchemaError(key, f"step {i + 1} flies {speed:.2f} m/s, above safety.max_horizontal_speed_mps "
                                   f"= {safety.max_horizontal_speed_mps}")
    reach = max_excursion(steps)
    if reach > safety.geofence_radius_m:
        raise SchemaError("identification.steps" if generated is None else "identification.generated",
                          f"the steps fly {reach:.1f} m from the start, beyond safety.geofence_radius_m "
                          f"= {safety.geofence_radius_m}")
    checked = []
    for name, value in _table(d.get("gains", {}), "identification.gains").items():
        v = check_number(value, f"identification.gains.{name}")
        if not re.fullmatch(r"[A-Z][A-Z0-9_]{0,15}", name):
            raise SchemaError(f"identification.gains.{name}", "not a PX4 parameter name (upper case, at most "
                                                              "16 characters); the autopilot is asked before "
                                                              "flight whether it has it")
        checked.append((name, v))
    return dataclasses.replace(scalars, steps=tuple(steps), gains=tuple(checked), generated=generated)


def _listed_steps(raw, axis) -> list[Step]:
    if not isinstance(raw, list) or not raw:
        raise SchemaError("identification.steps", "must be a non-empty list of [velocity_mps, dwell_s] "
                                                  "(or [v_n, v_e, dwell_s] for axis 'both')")
    n = 3 if axis == "both" else 2
    steps = []
    for i, item in enumerate(raw):
        key = f"identification.steps[{i}]"
        if not isinstance(item, list) or len(item) != n:
            raise SchemaError(key, f"must be a list of {n} numbers, got {item!r}")
        vals = [check_number(v, key) for v in item]
        dwell = vals[-1]
        if not dwell > 0:
            raise SchemaError(key, f"dwell must be > 0 s, got {dwell}")
        if axis == "both":
            steps.append(Step(vals[0], vals[1], dwell))
        elif axis == "N":
            steps.append(Step(vals[0], 0.0, dwell))
        else:
            steps.append(Step(0.0, vals[0], dwell))
    return steps


def generate_steps(seed: int, count: int, amplitude_mps: float, dwell_min_s: float, dwell_max_s: float,
                   axis: str = "N") -> list[Step]:
    """Random velocity steps in [-A, A] with random dwell; every third step is chosen to bring
    the displacement back to zero (as the thesis's identification flights did)."""
    rng = np.random.default_rng(seed)

    def sequence():
        disp = 0.0
        out = []
        for i in range(count):
            dwell = float(rng.uniform(dwell_min_s, dwell_max_s))
            if (i + 1) % 3 == 0:
                v = -disp / dwell
                if abs(v) > amplitude_mps:
                    v = math.copysign(amplitude_mps, v)
                    dwell = abs(disp) / amplitude_mps
            else:
                v = float(rng.uniform(-amplitude_mps, amplitude_mps))
            disp += v * dwell
            out.append((v, dwell))
        return out

    if axis == "both":
        n_seq, e_seq = sequence(), sequence()
        # both axes change together; each step dwells as long as the longer of the two
        steps = [Step(vn, ve, max(dn, de)) for (vn, dn), (ve, de) in zip(n_seq, e_seq)]
    else:
        steps = [Step(v, 0.0, d) if axis == "N" else Step(0.0, v, d) for v, d in sequence()]
    return steps


def max_excursion(steps) -> float:
    """Largest horizontal distance (m) from the start if each step were flown exactly."""
    n = e = 0.0
    reach = 0.0
    for s in steps:
        n += s.v_n_mps * s.dwell_s
        e += s.v_e_mps * s.dwell_s
        reach = max(reach, math.hypot(n, e))
    return reach
