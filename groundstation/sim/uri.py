"""What a ``sim://`` URI means: which world, and for a new one, which settings.

The rule (docs/simulator.md, "URIs"):

- ``sim://`` and ``sim://default`` reach the default world, created from ``SimSettings()`` the
  first time it is asked for;
- ``sim://NAME`` reaches the world registered as NAME (``registry.register_world``) or one a
  URI created earlier; a plain unknown name is refused with the registered names;
- ``sim://NAME?key=value&...`` (a ``?``, even with nothing after it) creates world NAME with
  those settings, or reaches it again if an earlier URI created it with the same settings
  (a script that reconnects flies the same drone). Every key is a ``SimSettings`` field, or
  one with a unit suffix converted to the field's (``mass_g=34`` -> ``mass_kg=0.034``; ``_g``,
  ``_cm``, ``_mm``, ``_ms``); tuples are comma-separated (``start_position_m=1,0,0``), lists of
  tuples semicolon-separated (``radio_outages_s=5,1;12,0.5``). Unknown keys are refused by
  name with a suggestion; values are validated like a profile's (NaN and inf refused).
"""

from __future__ import annotations

import difflib
import types
import typing
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qsl

from pydantic import ValidationError

from groundstation.clock import Clock, MonotonicClock, ScaledClock
from groundstation.errors import GroundStationError
from groundstation.sim.registry import DEFAULT_NAME, SCHEME, lookup, register_new, split_uri
from groundstation.sim.settings import SimSettings
from groundstation.sim.world import SimWorld

#: Unit suffix a URI key may use -> (the field's suffix, factor to the field's unit).
UNIT_ALIASES: dict[str, tuple[str, float]] = {
    "_g": ("_kg", 1e-3),
    "_cm": ("_m", 1e-2),
    "_mm": ("_m", 1e-3),
    "_ms": ("_s", 1e-3),
}


class SimUriError(GroundStationError, ValueError):
    """A ``sim://`` URI whose settings cannot make a world (names the URI and the key)."""


@dataclass(frozen=True)
class SimUri:
    name: str
    #: None: the URI names a world; a dict (maybe empty): it configures one.
    overrides: dict[str, Any] | None

    @property
    def configures(self) -> bool:
        return self.overrides is not None


def _fields() -> dict[str, Any]:
    return {name: f.annotation for name, f in SimSettings.model_fields.items()}


def _unwrap_optional(annotation: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return annotation, False


def _split_value(annotation: Any, raw: str) -> Any:
    """Turn the URI text into what pydantic validates (numbers stay strings: pydantic parses)."""
    inner, optional = _unwrap_optional(annotation)
    if optional and raw.strip().lower() in ("none", "null", ""):
        return None
    origin = typing.get_origin(inner)
    if origin is tuple:
        return [p.strip() for p in raw.split(",")]
    if origin is list:
        (item,) = typing.get_args(inner) or (str,)
        if typing.get_origin(item) is tuple:
            return [[p.strip() for p in part.split(",")] for part in raw.split(";") if part]
        return [p.strip() for p in raw.split(",") if p.strip()]
    return raw.strip()


def _scaled(value: Any, factor: float, where: str) -> Any:
    if value is None:
        return None
    if isinstance(value, list):
        return [_scaled(v, factor, where) for v in value]
    try:
        return float(value) * factor
    except ValueError:
        raise SimUriError(f"{where}: {value!r} is not a number") from None


def parse(uri: str) -> SimUri:
    """Split a ``sim://`` URI into the world name and, if it has a query, the settings."""
    try:
        name, query = split_uri(uri)
    except ValueError as exc:
        raise SimUriError(str(exc)) from None
    name = name or DEFAULT_NAME
    if query is None:
        return SimUri(name, None)
    fields = _fields()
    overrides: dict[str, Any] = {}
    for key, raw in parse_qsl(query, keep_blank_values=True, strict_parsing=False):
        where = f"{uri}: {key}"
        target, factor = key, 1.0
        if key not in fields:
            for suffix, (field_suffix, scale) in UNIT_ALIASES.items():
                candidate = key[: -len(suffix)] + field_suffix
                if key.endswith(suffix) and candidate in fields:
                    target, factor = candidate, scale
                    break
            else:
                close = difflib.get_close_matches(key, list(fields), n=1, cutoff=0.6)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise SimUriError(f"{uri}: unknown simulator setting {key!r}{hint}")
        if target in overrides:
            raise SimUriError(f"{where}: given twice")
        value = _split_value(fields[target], raw)
        if factor != 1.0:
            value = _scaled(value, factor, where)
        overrides[target] = value
    return SimUri(name, overrides)


def settings_from(uri: str, base: SimSettings | None = None) -> SimSettings:
    """The settings a configuring URI asks for, on top of ``base`` (validated)."""
    parsed = parse(uri)
    data = (base or SimSettings()).model_dump()
    data.update(parsed.overrides or {})
    try:
        return SimSettings.model_validate(data)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            key = ".".join(str(p) for p in err["loc"]) or "settings"
            problems.append(f"{key}: {err['msg']} (got {err.get('input')!r})")
        raise SimUriError(f"{uri}: " + "; ".join(problems)) from None


def world_for_uri(uri: str, clock: Clock | None = None) -> SimWorld:
    """The world a ``sim://`` URI reaches, creating the default or a configured one."""
    parsed = parse(uri)
    if not parsed.configures:
        if parsed.name != DEFAULT_NAME:
            world = lookup(uri)
            assert isinstance(world, SimWorld)
            return world

        def create_default() -> SimWorld:
            world = SimWorld(clock=clock, name=DEFAULT_NAME)
            world.uri_settings = world.settings
            return world

        return register_new(DEFAULT_NAME, create_default, lambda w: None)
    settings = settings_from(uri)

    def same_settings(existing: SimWorld) -> None:
        if existing.uri_settings is None:
            raise SimUriError(
                f"{uri}: {SCHEME}{parsed.name} is a world the program registered; its settings "
                f"cannot be changed from a URI (connect to {SCHEME}{parsed.name} without '?')"
            )
        if existing.uri_settings != settings:
            ours, theirs = settings.model_dump(), existing.uri_settings.model_dump()
            diff = ", ".join(f"{k}={theirs[k]!r}" for k in sorted(ours) if ours[k] != theirs[k])
            raise SimUriError(
                f"{uri}: {SCHEME}{parsed.name} already exists with other settings ({diff}); "
                "give the new world another name"
            )

    def create() -> SimWorld:
        world_clock = clock
        if world_clock is None:
            scale = settings.time_scale
            world_clock = ScaledClock(scale) if scale != 1.0 else MonotonicClock()
        world = SimWorld(settings, clock=world_clock, name=parsed.name)
        world.uri_settings = settings
        return world

    return register_new(parsed.name, create, same_settings)
