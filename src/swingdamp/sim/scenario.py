"""Scenario files: TOML with defaults for everything, validated before anything starts.

Sections mirror the dataclasses of :mod:`swingdamp.sim.params` (``[vehicle]``, ``[payload]``, ``[wind]``
with ``[[wind.steps]]`` and ``[payload]`` with ``[[payload.mass_steps]]``, ``[noise]``, ``[initial]``, ``[home]``, ``[px4]``) plus top-level
``name``, ``seed``, ``physics_rate_hz`` and ``has_rc``, and ``[[events]]``
(:class:`swingdamp.sim.params.PilotEvent`: ``kind`` and a trigger, either ``at_s`` or ``after_mode`` with
optional ``count`` and ``after_s``; ``mode``, ``level`` and ``fence`` only for the kinds they
belong to; RC events need ``has_rc``). The dataclasses are the schema (the shared loader
:mod:`tomlschema`); any bad entry raises :class:`ScenarioError` naming the dotted key (and, from
a file, its line), e.g. ``bad.toml:3: payload.mass_kg: must be > 0, got -0.2``.
"""

from __future__ import annotations

import dataclasses
import enum
from pathlib import Path
from typing import Any

from swingdamp.sim import px4_params
from swingdamp.sim.params import EventKind, PayloadParams, PilotEvent, Scenario
from swingdamp._tomlschema import SchemaError, build, convert, load_toml


class ScenarioError(ValueError):
    """A scenario file or mapping is invalid; the message names the key."""


_SECTIONS = ("vehicle", "payload", "wind", "noise", "initial", "home")


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (errors name ``file:line: key``)."""
    path = Path(path)
    return load_toml(path, lambda data: _from_mapping(data, path.stem), ScenarioError, "scenario file")


def scenario_from_mapping(data: dict[str, Any], default_name: str = "default") -> Scenario:
    """Build a validated :class:`Scenario` from a nested mapping (parsed TOML)."""
    try:
        return _from_mapping(data, default_name)
    except SchemaError as exc:
        raise ScenarioError(str(exc)) from None


def _from_mapping(data: Any, default_name: str) -> Scenario:
    if not isinstance(data, dict):
        raise SchemaError("", "scenario must be a table")
    table = dict(data)
    px4 = table.pop("px4", None)
    events = table.pop("events", None)
    table.setdefault("name", default_name)
    scenario = build(Scenario, table)
    if px4 is not None:
        scenario = dataclasses.replace(scenario, px4=_px4_overrides(px4))
    if events is not None:
        scenario = dataclasses.replace(scenario, events=_events(events, scenario.has_rc))
    if scenario.physics_rate_hz % 500:
        raise SchemaError("physics_rate_hz", f"must be a multiple of 500 (the rate loop), got "
                                             f"{scenario.physics_rate_hz}")
    _check_consistency(scenario)
    return scenario


def _px4_overrides(table: Any) -> tuple[tuple[str, float], ...]:
    if not isinstance(table, dict):
        raise SchemaError("px4", "must be a table of PX4 parameter = value")
    overrides = []
    for name, value in table.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SchemaError(f"px4.{name}", f"must be a number, got {value!r}")
        try:
            overrides.append((name, px4_params.check_value(name, value)))
        except (KeyError, ValueError) as exc:
            raise SchemaError(f"px4.{name}", exc.args[0]) from None
    return tuple(overrides)


# the fields only some kinds of event have
_KIND_FIELDS = {"mode": (EventKind.RC_MODE_SWITCH, EventKind.GCS_MODE), "level": (EventKind.BATTERY_LOW,),
                "fence": (EventKind.GEOFENCE_BREACH,)}


def _events(raw: Any, has_rc: bool) -> tuple[PilotEvent, ...]:
    """``[[events]]``: each a kind and exactly one trigger (``at_s``, or ``after_mode`` with
    ``count`` / ``after_s``), only the fields of its kind, RC events only with ``has_rc``."""
    if not isinstance(raw, list):
        raise SchemaError("events", "must be an array of tables ([[events]])")
    out = []
    for i, table in enumerate(raw):
        key = f"events[{i}]"
        if not isinstance(table, dict):
            raise SchemaError(key, "must be a table")
        if "kind" not in table:
            raise SchemaError(f"{key}.kind", "missing (one of " + ", ".join(k.value for k in EventKind) + ")")
        ev = build(PilotEvent, table, key)
        if "at_s" in table and "after_mode" in table:
            raise SchemaError(f"{key}.after_mode", "give at_s or after_mode, not both")
        if "at_s" not in table and "after_mode" not in table:
            raise SchemaError(key, "needs a trigger: at_s = vehicle time (s), or after_mode = a PX4 mode name")
        for name in ("count", "after_s"):
            if name in table and "after_mode" not in table:
                raise SchemaError(f"{key}.{name}", "only with after_mode")
        for name, kinds in _KIND_FIELDS.items():
            if name in table and ev.kind not in kinds:
                raise SchemaError(f"{key}.{name}", f"not a field of a {ev.kind.value} event "
                                                   f"(only {', '.join(k.value for k in kinds)})")
        if ev.kind in (EventKind.RC_MODE_SWITCH, EventKind.RC_LOSS) and not has_rc:
            raise SchemaError(f"{key}.kind", f"{ev.kind.value} needs has_rc = true (a vehicle without an "
                                             f"RC link has no pilot's switch to flip and no RC to lose)")
        out.append(ev)
    return tuple(out)


def _check_consistency(s: Scenario) -> None:
    heaviest = max([s.payload.mass_kg] + [m.mass_kg for m in s.payload.mass_steps])
    total = s.vehicle.mass_kg + s.payload.total_mass_kg - s.payload.mass_kg + heaviest
    hover = total * 9.80665 / (4 * s.vehicle.max_thrust_per_motor_n)
    if hover > 0.8:
        raise SchemaError("payload.mass_kg", f"vehicle cannot hover with {total:.3f} kg "
                                             f"(needs {hover:.0%} of maximum thrust; at most 80 % is flyable)")


def _field_meta(cls, name: str) -> dict:
    return dict(next(f for f in dataclasses.fields(cls) if f.name == name).metadata)


def with_overrides(s: Scenario, payload_mass_kg: float | None = None, cable_length_m: float | None = None,
                   wind_mps: tuple[float, float, float] | None = None, seed: int | None = None) -> Scenario:
    """The command line's quick overrides, validated like file entries."""
    try:
        payload = s.payload
        if payload_mass_kg is not None:
            payload = dataclasses.replace(payload, mass_kg=convert(float, payload_mass_kg, "--payload-mass",
                                                                   _field_meta(PayloadParams, "mass_kg")))
        if cable_length_m is not None:
            payload = dataclasses.replace(payload, cable_length_m=convert(
                float, cable_length_m, "--cable-length", _field_meta(PayloadParams, "cable_length_m")))
        wind = s.wind
        if wind_mps is not None:
            wind = dataclasses.replace(wind, constant_mps=tuple(convert(float, v, "--wind") for v in wind_mps))
        if seed is not None:
            seed = convert(int, seed, "--seed", _field_meta(Scenario, "seed"))
        out = dataclasses.replace(s, payload=payload, wind=wind, seed=s.seed if seed is None else seed)
        _check_consistency(out)
    except SchemaError as exc:
        raise ScenarioError(str(exc)) from None
    return out


def with_setting(s: Scenario, key: str, value: Any) -> Scenario:
    """``s`` with one numeric entry set by its dotted key (``payload.mass_kg``), validated like a
    file entry (bounds, the vehicle able to hover); ScenarioError otherwise."""
    parts = key.split(".")
    try:
        def set_in(obj, path, prefix):
            if not dataclasses.is_dataclass(obj):
                raise SchemaError(prefix, "is not a table")
            names = {f.name for f in dataclasses.fields(obj)}
            if path[0] not in names:
                raise SchemaError(".".join(filter(None, (prefix, path[0]))),
                                  f"unknown key (expected one of {', '.join(sorted(names))})")
            full = ".".join(filter(None, (prefix, path[0])))
            cur = getattr(obj, path[0])
            if len(path) > 1:
                return dataclasses.replace(obj, **{path[0]: set_in(cur, path[1:], full)})
            if isinstance(cur, bool) or not isinstance(cur, (int, float)):
                raise SchemaError(full, "is not a number (only numbers can be varied)")
            new = convert(type(cur) if not isinstance(cur, enum.Enum) else int, value, full,
                          _field_meta(type(obj), path[0]))
            return dataclasses.replace(obj, **{path[0]: type(cur)(new) if isinstance(cur, enum.Enum) else new})
        out = set_in(s, parts, "")
        _check_consistency(out)
    except SchemaError as exc:
        raise ScenarioError(str(exc)) from None
    return out
