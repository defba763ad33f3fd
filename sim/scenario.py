"""Scenario files: TOML with defaults for everything, validated before anything starts.

Sections mirror the dataclasses of :mod:`sim.params` (``[vehicle]``, ``[payload]``, ``[wind]``
with ``[[wind.steps]]``, ``[noise]``, ``[initial]``, ``[home]``, ``[px4]``) plus top-level
``name``, ``seed`` and ``physics_rate_hz``. Any bad entry raises :class:`ScenarioError` naming
the dotted key, e.g. ``payload.mass_kg: must be > 0, got -0.2``.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import tomllib
import typing
from pathlib import Path
from typing import Any

from sim import px4_params
from sim.params import (HomeParams, InitialState, NoiseParams, PayloadKind, PayloadParams, Scenario,
                        VehicleParams, WindParams, WindStep)


class ScenarioError(ValueError):
    """A scenario file or mapping is invalid; the message names the key."""


# Fields that must be strictly positive / non-negative (by field name).
_POSITIVE = {"mass_kg", "mass2_kg", "cable_length_m", "length2_m", "arm_length_m", "inertia_kgm2",
             "motor_time_constant_s", "max_thrust_per_motor_n", "air_density_kgpm3",
             "turbulence_length_m", "physics_rate_hz", "yaw_moment_per_thrust_m"}
_NON_NEGATIVE = {"cable_damping_nms", "damping2_nms", "drag_area_m2", "turbulence_mps", "t_s"}

_SECTIONS = {"vehicle": VehicleParams, "payload": PayloadParams, "wind": WindParams,
             "noise": NoiseParams, "initial": InitialState, "home": HomeParams}


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    try:
        return scenario_from_mapping(data, default_name=path.stem)
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from None


def scenario_from_mapping(data: dict[str, Any], default_name: str = "default") -> Scenario:
    """Build a validated :class:`Scenario` from a nested mapping (parsed TOML)."""
    if not isinstance(data, dict):
        raise ScenarioError("scenario must be a table")
    allowed = set(_SECTIONS) | {"px4", "seed", "physics_rate_hz", "name"}
    for key in data:
        if key not in allowed:
            raise ScenarioError(f"{key}: unknown key (expected one of {', '.join(sorted(allowed))})")
    kwargs: dict[str, Any] = {}
    for section, cls in _SECTIONS.items():
        if section in data:
            kwargs[section] = _build(cls, data[section], section)
    if "px4" in data:
        table = data["px4"]
        if not isinstance(table, dict):
            raise ScenarioError("px4: must be a table of PX4 parameter = value")
        overrides = []
        for name, value in table.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ScenarioError(f"px4.{name}: must be a number, got {value!r}")
            try:
                overrides.append((name, px4_params.check_value(name, value)))
            except (KeyError, ValueError) as exc:
                raise ScenarioError(f"px4.{name}: {exc.args[0]}") from None
        kwargs["px4"] = tuple(overrides)
    if "seed" in data:
        kwargs["seed"] = _int(data["seed"], "seed", minimum=0)
    if "physics_rate_hz" in data:
        rate = _int(data["physics_rate_hz"], "physics_rate_hz", minimum=1)
        if rate % 500:
            raise ScenarioError(f"physics_rate_hz: must be a multiple of 500 (the rate loop), got {rate}")
        kwargs["physics_rate_hz"] = rate
    name = data.get("name", default_name)
    if not isinstance(name, str):
        raise ScenarioError(f"name: must be a string, got {name!r}")
    kwargs["name"] = name
    scenario = Scenario(**kwargs)
    _check_consistency(scenario)
    return scenario


def _check_consistency(s: Scenario) -> None:
    total = s.vehicle.mass_kg + s.payload.total_mass_kg
    hover = total * 9.80665 / (4 * s.vehicle.max_thrust_per_motor_n)
    if hover > 0.8:
        raise ScenarioError(f"payload.mass_kg: vehicle cannot hover with {total:.3f} kg "
                            f"(needs {hover:.0%} of maximum thrust; at most 80 % is flyable)")


def _int(value: Any, key: str, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(f"{key}: must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ScenarioError(f"{key}: must be >= {minimum}, got {value}")
    return value


def _float(value: Any, key: str, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{key}: must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v) or math.isinf(v):
        raise ScenarioError(f"{key}: must be finite, got {value!r}")
    if name in _POSITIVE and not v > 0:
        raise ScenarioError(f"{key}: must be > 0, got {value!r}")
    noise_sigma = key.startswith("noise.") and "bias" not in name
    if (name in _NON_NEGATIVE or noise_sigma) and v < 0:
        raise ScenarioError(f"{key}: must be >= 0, got {value!r}")
    return v


def _build(cls, table: Any, prefix: str):
    if not isinstance(table, dict):
        raise ScenarioError(f"{prefix}: must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in table.items():
        full = f"{prefix}.{key}"
        if key not in fields:
            raise ScenarioError(f"{full}: unknown key (expected one of {', '.join(fields)})")
        kwargs[key] = _convert(hints[key], value, full, key)
    return cls(**kwargs)


def _convert(hint, value: Any, key: str, name: str):
    origin = typing.get_origin(hint)
    if hint is float:
        return _float(value, key, name)
    if hint is int:
        return _int(value, key)
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{key}: must be true or false, got {value!r}")
        return value
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        if hint is PayloadKind:
            names = [k.name.lower() for k in PayloadKind]
            if not isinstance(value, str) or value.lower() not in names:
                raise ScenarioError(f"{key}: must be one of {', '.join(names)}, got {value!r}")
            return PayloadKind[value.upper()]
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise ScenarioError(f"{key}: must be an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            if args[0] is WindStep:
                return tuple(_build(WindStep, v, f"{key}[{i}]") for i, v in enumerate(value))
            return tuple(_convert(args[0], v, f"{key}[{i}]", name) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"{key}: must have {len(args)} entries, got {len(value)}")
        return tuple(_convert(a, v, f"{key}[{i}]", name) for i, (a, v) in enumerate(zip(args, value)))
    raise TypeError(f"scenario schema has no converter for {hint!r} ({key})")


def with_overrides(s: Scenario, payload_mass_kg: float | None = None, cable_length_m: float | None = None,
                   wind_mps: tuple[float, float, float] | None = None, seed: int | None = None) -> Scenario:
    """The command line's quick overrides, validated like file entries."""
    payload = s.payload
    if payload_mass_kg is not None:
        payload = dataclasses.replace(payload, mass_kg=_float(payload_mass_kg, "--payload-mass", "mass_kg"))
    if cable_length_m is not None:
        payload = dataclasses.replace(payload, cable_length_m=_float(cable_length_m, "--cable-length",
                                                                      "cable_length_m"))
    wind = s.wind
    if wind_mps is not None:
        wind = dataclasses.replace(wind, constant_mps=tuple(_float(v, "--wind", "wind") for v in wind_mps))
    out = dataclasses.replace(s, payload=payload, wind=wind, seed=s.seed if seed is None else seed)
    _check_consistency(out)
    return out
