"""Flight plans: TOML files that say how to connect, how to fly and within which limits.

A plan is validated completely before anything flies; every problem raises :class:`PlanError`
naming the dotted key and, when the plan came from a file, ``file:line``. See
``flightplans/reference.toml`` for every key with its meaning and default.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


class PlanError(ValueError):
    """A flight plan is invalid; the message names the key (and file line where known)."""


@dataclass(frozen=True)
class SafetyLimits:
    max_horizontal_speed_mps: float = 3.0  # refuse steps above it; abort if flown 50 % above it
    max_acceleration_mps2: float = 4.0  # bound on acceleration setpoints
    geofence_radius_m: float = 50.0  # horizontal distance from the offboard start
    altitude_min_m: float = 1.0  # above home
    altitude_max_m: float = 20.0
    max_swing_deg: float = 35.0  # payload angle beyond which a flight is aborted (hold, land)


@dataclass(frozen=True)
class Step:
    v_n_mps: float
    v_e_mps: float
    dwell_s: float


@dataclass(frozen=True)
class IdentificationPlan:
    axis: str = "N"  # "N", "E" or "both"
    steps: tuple[Step, ...] = ()
    settle_s: float = 3.0  # hover in OFFBOARD before the first step and after the last
    gains: tuple[tuple[str, float], ...] = ()  # PX4 parameter overrides, restored afterwards
    generated: dict | None = None  # the generator settings the steps came from, if any


CONTROLLERS = ("PID", "LQR", "MPC")


@dataclass(frozen=True)
class LQRSettings:
    Q: tuple[float, float, float, float] = (0.1, 10.0, 0.0, 100.0)  # [integral, v, theta, theta_dot]
    R: float = 13.0
    model: str = "greybox"  # which fit the LQR's planar model comes from: "greybox" or "whitebox"


@dataclass(frozen=True)
class MPCPlanSettings:
    Np: int = 166
    Nc: int = 116
    w_y: tuple[float, float, float] = (2.0, 0.0, 10.0)
    w_u: float = 0.1
    w_du: float = 10.0
    b_ud: float = 0.1
    constrained: bool = True  # bound |a| by safety.max_acceleration_mps2 and the slew by slew_mps3
    slew_mps3: float = 20.0
    model: str = "dmdc"  # "dmdc" or "havok"


@dataclass(frozen=True)
class DampingPlan:
    controllers: tuple[str, ...] = CONTROLLERS
    axis: str = "N"
    steps: tuple[Step, ...] = ()
    settle_s: float = 5.0  # hover under the autopilot's PID before each controller's steps
    lqr: LQRSettings = field(default_factory=LQRSettings)
    mpc: MPCPlanSettings = field(default_factory=MPCPlanSettings)


@dataclass(frozen=True)
class FlightPlan:
    name: str = "plan"
    connection: str = "udpin://0.0.0.0:14540"
    heartbeat_timeout_s: float = 10.0
    takeoff_altitude_m: float = 2.5
    sample_time_s: float = 0.03
    payload_angles: str = "debug_vect:PAYLOAD"  # or "none"
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    identification: IdentificationPlan | None = None
    damping: DampingPlan | None = None
    source: str | None = None

    @property
    def payload_vector(self) -> str | None:
        """The DEBUG_VECT name carrying the swing angles, or None."""
        return None if self.payload_angles == "none" else self.payload_angles.split(":", 1)[1]

    def as_dict(self) -> dict:
        import dataclasses
        return dataclasses.asdict(self)


def parse_payload_source(value: str, key: str = "flight.payload_angles") -> str:
    if value == "none":
        return value
    m = re.fullmatch(r"debug_vect:([A-Za-z0-9_]{1,10})", value)
    if not m:
        raise PlanError(f"{key}: expected 'none' or 'debug_vect:NAME' (NAME up to 10 characters), got {value!r}")
    return value


# ---------------------------------------------------------------------- loading

def load_plan(path: str | Path) -> FlightPlan:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PlanError(f"{path}: cannot read plan: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"{path}: not valid TOML: {exc}") from None
    try:
        return plan_from_mapping(data, default_name=path.stem, source=str(path))
    except _KeyProblem as exc:
        line = _line_of(text, exc.key)
        where = f"{path}:{line}" if line else str(path)
        raise PlanError(f"{where}: {exc.key}: {exc.message}") from None


class _KeyProblem(Exception):
    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}")
        self.key, self.message = key, message


def _line_of(text: str, dotted: str) -> int | None:
    """Line number of the key (or its section) in TOML text, best effort."""
    parts = re.sub(r"\[\d+\]", "", dotted).split(".")
    section, key = ".".join(parts[:-1]), parts[-1]
    current = ""
    header_line = None
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        m = re.match(r"^\[+\s*([^\]]+?)\s*\]+", s)
        if m:
            current = m.group(1)
            if current == dotted or current == section:
                header_line = header_line or i
            continue
        if current == section and re.match(rf"^\s*{re.escape(key)}\s*=", line):
            return i
    return header_line


def plan_from_mapping(data: dict[str, Any], default_name: str = "plan", source: str | None = None) -> FlightPlan:
    """Validate a parsed plan. Raises PlanError (or, internally, _KeyProblem for line lookup)."""
    try:
        return _build_plan(data, default_name, source)
    except _KeyProblem as exc:
        if source is None:
            raise PlanError(str(exc)) from None
        raise


_TOP = {"name", "connection", "flight", "safety", "identification", "damping"}


def _build_plan(data, default_name, source) -> FlightPlan:
    _only(data, _TOP, "")
    name = _str(data.get("name", default_name), "name")
    conn = data.get("connection", {})
    _table(conn, "connection")
    _only(conn, {"url", "heartbeat_timeout_s"}, "connection")
    url = _str(conn.get("url", FlightPlan.connection), "connection.url")
    from companion.link import ConnectionStringError, parse_connection
    try:
        parse_connection(url)
    except ConnectionStringError as exc:
        raise _KeyProblem("connection.url", str(exc)) from None
    hb = _num(conn.get("heartbeat_timeout_s", FlightPlan.heartbeat_timeout_s), "connection.heartbeat_timeout_s",
              minimum=0.1, maximum=600)

    flight = data.get("flight", {})
    _table(flight, "flight")
    _only(flight, {"takeoff_altitude_m", "sample_time_s", "payload_angles"}, "flight")
    alt = _num(flight.get("takeoff_altitude_m", FlightPlan.takeoff_altitude_m), "flight.takeoff_altitude_m",
               minimum=0.5, maximum=100)
    ts = _num(flight.get("sample_time_s", FlightPlan.sample_time_s), "flight.sample_time_s", minimum=0.005,
              maximum=0.1)
    payload = flight.get("payload_angles", FlightPlan.payload_angles)
    try:
        payload = parse_payload_source(_str(payload, "flight.payload_angles"))
    except PlanError as exc:
        raise _KeyProblem("flight.payload_angles", str(exc).split(": ", 1)[1]) from None

    sdat = data.get("safety", {})
    _table(sdat, "safety")
    fields_ = SafetyLimits.__dataclass_fields__
    _only(sdat, set(fields_), "safety")
    safety = SafetyLimits(**{k: _num(sdat.get(k, f.default), f"safety.{k}", minimum=0.0, strict=True)
                             for k, f in fields_.items()})
    if safety.altitude_min_m >= safety.altitude_max_m:
        raise _KeyProblem("safety.altitude_min_m", f"must be below safety.altitude_max_m ({safety.altitude_max_m})")
    if not safety.altitude_min_m <= alt <= safety.altitude_max_m:
        raise _KeyProblem("flight.takeoff_altitude_m", f"{alt} m is outside the safety altitude band "
                                                       f"[{safety.altitude_min_m}, {safety.altitude_max_m}] m")
    ident = None
    if "identification" in data:
        ident = _identification(data["identification"], safety)
    damping = _damping(data["damping"], safety) if "damping" in data else None
    return FlightPlan(name=name, connection=url, heartbeat_timeout_s=hb, takeoff_altitude_m=alt, sample_time_s=ts,
                      payload_angles=payload, safety=safety, identification=ident, damping=damping, source=source)


def _damping(d, safety: SafetyLimits) -> DampingPlan:
    _table(d, "damping")
    _only(d, {"controllers", "axis", "steps", "settle_s", "lqr", "mpc"}, "damping")
    ctl = d.get("controllers", list(CONTROLLERS))
    if not isinstance(ctl, list) or not ctl or any(c not in CONTROLLERS for c in ctl) or len(set(ctl)) != len(ctl):
        raise _KeyProblem("damping.controllers", f"must be a list of distinct names from {', '.join(CONTROLLERS)}, "
                                                 f"got {ctl!r}")
    axis = _str(d.get("axis", "N"), "damping.axis")
    if axis not in ("N", "E"):
        raise _KeyProblem("damping.axis", f"must be 'N' or 'E', got {axis!r}")
    if "steps" not in d:
        raise _KeyProblem("damping", "needs 'steps': a list of [velocity_mps, dwell_s]")
    raw = d["steps"]
    if not isinstance(raw, list) or not raw:
        raise _KeyProblem("damping.steps", "must be a non-empty list of [velocity_mps, dwell_s]")
    steps = []
    for i, item in enumerate(raw):
        key = f"damping.steps[{i}]"
        if not isinstance(item, list) or len(item) != 2:
            raise _KeyProblem(key, f"must be a list of 2 numbers, got {item!r}")
        v, dwell = (_num(x, key) for x in item)
        if not dwell > 0:
            raise _KeyProblem(key, f"dwell must be > 0 s, got {dwell}")
        if abs(v) > safety.max_horizontal_speed_mps:
            raise _KeyProblem(key, f"{abs(v):.2f} m/s is above safety.max_horizontal_speed_mps "
                                   f"= {safety.max_horizontal_speed_mps}")
        steps.append(Step(v, 0.0, dwell) if axis == "N" else Step(0.0, v, dwell))
    reach = max_excursion(steps * len(ctl))  # the controllers fly the steps one after another
    if reach > safety.geofence_radius_m:
        raise _KeyProblem("damping.steps", f"the {len(ctl)} controllers' steps fly {reach:.1f} m from the start, "
                                           f"beyond safety.geofence_radius_m = {safety.geofence_radius_m} "
                                           f"(make the steps return to the start)")
    settle = _num(d.get("settle_s", 5.0), "damping.settle_s", minimum=0.0, maximum=60.0)
    lq = d.get("lqr", {})
    _table(lq, "damping.lqr")
    _only(lq, {"Q", "R", "model"}, "damping.lqr")
    Q = lq.get("Q", list(LQRSettings.Q))
    if not isinstance(Q, list) or len(Q) != 4:
        raise _KeyProblem("damping.lqr.Q", f"must be 4 weights [integral, v, theta, theta_dot], got {Q!r}")
    Q = tuple(_num(q, "damping.lqr.Q", minimum=0.0) for q in Q)
    R = _num(lq.get("R", LQRSettings.R), "damping.lqr.R", minimum=0.0, strict=True)
    lmodel = _str(lq.get("model", "greybox"), "damping.lqr.model")
    if lmodel not in ("greybox", "whitebox"):
        raise _KeyProblem("damping.lqr.model", f"must be 'greybox' or 'whitebox', got {lmodel!r}")
    mp = d.get("mpc", {})
    _table(mp, "damping.mpc")
    _only(mp, set(MPCPlanSettings.__dataclass_fields__), "damping.mpc")
    def pint(key, default):
        v = mp.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 1000:
            raise _KeyProblem(f"damping.mpc.{key}", f"must be an integer in 1..1000, got {v!r}")
        return v
    Np, Nc = pint("Np", 166), pint("Nc", 116)
    if Nc > Np:
        raise _KeyProblem("damping.mpc.Nc", f"the control horizon ({Nc}) cannot exceed the prediction horizon ({Np})")
    w_y = mp.get("w_y", list(MPCPlanSettings.w_y))
    if not isinstance(w_y, list) or len(w_y) != 3:
        raise _KeyProblem("damping.mpc.w_y", f"must be 3 weights [v, theta, theta_dot], got {w_y!r}")
    w_y = tuple(_num(w, "damping.mpc.w_y", minimum=0.0) for w in w_y)
    constrained = mp.get("constrained", True)
    if not isinstance(constrained, bool):
        raise _KeyProblem("damping.mpc.constrained", f"must be true or false, got {constrained!r}")
    mmodel = _str(mp.get("model", "dmdc"), "damping.mpc.model")
    if mmodel not in ("dmdc", "havok"):
        raise _KeyProblem("damping.mpc.model", f"must be 'dmdc' or 'havok', got {mmodel!r}")
    mpc = MPCPlanSettings(Np=Np, Nc=Nc, w_y=w_y, w_u=_num(mp.get("w_u", 0.1), "damping.mpc.w_u", minimum=0.0),
                          w_du=_num(mp.get("w_du", 10.0), "damping.mpc.w_du", minimum=0.0, strict=True),
                          b_ud=_num(mp.get("b_ud", 0.1), "damping.mpc.b_ud", minimum=0.0, strict=True),
                          constrained=constrained,
                          slew_mps3=_num(mp.get("slew_mps3", 20.0), "damping.mpc.slew_mps3", minimum=0.0, strict=True),
                          model=mmodel)
    return DampingPlan(controllers=tuple(ctl), axis=axis, steps=tuple(steps), settle_s=settle,
                       lqr=LQRSettings(Q=Q, R=R, model=lmodel), mpc=mpc)


def _identification(d, safety: SafetyLimits) -> IdentificationPlan:
    _table(d, "identification")
    _only(d, {"axis", "steps", "generated", "settle_s", "gains"}, "identification")
    axis = _str(d.get("axis", "N"), "identification.axis")
    if axis not in ("N", "E", "both"):
        raise _KeyProblem("identification.axis", f"must be 'N', 'E' or 'both', got {axis!r}")
    settle = _num(d.get("settle_s", 3.0), "identification.settle_s", minimum=0.0, maximum=60)
    if ("steps" in d) == ("generated" in d):
        raise _KeyProblem("identification", "give exactly one of 'steps' (a list) or '[identification.generated]'")
    generated = None
    if "steps" in d:
        steps = _listed_steps(d["steps"], axis)
    else:
        generated = d["generated"]
        steps = _generated_steps(generated, axis)
        amp = float(generated.get("amplitude_mps", 1.5)) * (math.sqrt(2.0) if axis == "both" else 1.0)
        if amp > safety.max_horizontal_speed_mps + 1e-9:
            raise _KeyProblem("identification.generated.amplitude_mps",
                              f"steps up to {amp:.2f} m/s would exceed safety.max_horizontal_speed_mps "
                              f"= {safety.max_horizontal_speed_mps}")
    for i, s in enumerate(steps):
        speed = math.hypot(s.v_n_mps, s.v_e_mps)
        if speed > safety.max_horizontal_speed_mps + 1e-9:
            key = "identification.steps" if generated is None else "identification.generated.amplitude_mps"
            raise _KeyProblem(key, f"step {i + 1} flies {speed:.2f} m/s, above safety.max_horizontal_speed_mps "
                                   f"= {safety.max_horizontal_speed_mps}")
    reach = max_excursion(steps)
    if reach > safety.geofence_radius_m:
        raise _KeyProblem("identification.steps" if generated is None else "identification.generated",
                          f"the steps fly {reach:.1f} m from the start, beyond safety.geofence_radius_m "
                          f"= {safety.geofence_radius_m}")
    gains = d.get("gains", {})
    _table(gains, "identification.gains")
    checked = []
    for name, value in gains.items():
        v = _num(value, f"identification.gains.{name}")
        if not re.fullmatch(r"[A-Z][A-Z0-9_]{0,15}", name):
            raise _KeyProblem(f"identification.gains.{name}", "not a PX4 parameter name (upper case, at most "
                                                              "16 characters); the autopilot is asked before "
                                                              "flight whether it has it")
        checked.append((name, v))
    return IdentificationPlan(axis=axis, steps=tuple(steps), settle_s=settle, gains=tuple(checked),
                              generated=generated)


def _listed_steps(raw, axis) -> list[Step]:
    if not isinstance(raw, list) or not raw:
        raise _KeyProblem("identification.steps", "must be a non-empty list of [velocity_mps, dwell_s] "
                                                  "(or [v_n, v_e, dwell_s] for axis 'both')")
    n = 3 if axis == "both" else 2
    steps = []
    for i, item in enumerate(raw):
        key = f"identification.steps[{i}]"
        if not isinstance(item, list) or len(item) != n:
            raise _KeyProblem(key, f"must be a list of {n} numbers, got {item!r}")
        vals = [_num(v, key) for v in item]
        dwell = vals[-1]
        if not dwell > 0:
            raise _KeyProblem(key, f"dwell must be > 0 s, got {dwell}")
        if axis == "both":
            steps.append(Step(vals[0], vals[1], dwell))
        elif axis == "N":
            steps.append(Step(vals[0], 0.0, dwell))
        else:
            steps.append(Step(0.0, vals[0], dwell))
    return steps


def _generated_steps(g, axis) -> list[Step]:
    _table(g, "identification.generated")
    _only(g, {"seed", "count", "amplitude_mps", "dwell_min_s", "dwell_max_s"}, "identification.generated")
    seed = g.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _KeyProblem("identification.generated.seed", f"must be a non-negative integer, got {seed!r}")
    count = g.get("count", 18)
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 500:
        raise _KeyProblem("identification.generated.count", f"must be an integer in 1..500, got {count!r}")
    amp = _num(g.get("amplitude_mps", 1.5), "identification.generated.amplitude_mps", minimum=0.0, strict=True)
    dmin = _num(g.get("dwell_min_s", 4.0), "identification.generated.dwell_min_s", minimum=0.0, strict=True)
    dmax = _num(g.get("dwell_max_s", 8.0), "identification.generated.dwell_max_s", minimum=0.0, strict=True)
    if dmax < dmin:
        raise _KeyProblem("identification.generated.dwell_max_s", f"must be >= dwell_min_s ({dmin})")
    return generate_steps(seed, count, amp, dmin, dmax, axis)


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


# ---------------------------------------------------------------------- small validators

def _table(v, key):
    if not isinstance(v, dict):
        raise _KeyProblem(key or "plan", "must be a table")


def _only(d: dict, allowed: set, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            full = f"{prefix}.{k}" if prefix else k
            raise _KeyProblem(full, f"unknown key (expected one of {', '.join(sorted(allowed))})")


def _str(v, key) -> str:
    if not isinstance(v, str):
        raise _KeyProblem(key, f"must be a string, got {v!r}")
    return v


def _num(v, key, minimum: float | None = None, maximum: float | None = None, strict: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _KeyProblem(key, f"must be a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise _KeyProblem(key, f"must be finite, got {v!r}")
    if minimum is not None and (f < minimum or (strict and f <= minimum)):
        raise _KeyProblem(key, f"must be {'>' if strict else '>='} {minimum:g}, got {v!r}")
    if maximum is not None and f > maximum:
        raise _KeyProblem(key, f"must be <= {maximum:g}, got {v!r}")
    return f
