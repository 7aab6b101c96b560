"""Records <-> JSON-ready dicts, driven by the dataclasses' own type hints.

One generic codec instead of a hand-written function per record type, so a field added to
``groundstation/records.py`` is logged (and read back) without touching the logbook. The shape
is the dataclass itself: a top-level line is ``{"type": "<ClassName>", <field>: <value>, ...}``;
``PoseError`` is ``{"x_cm", "y_cm", "z_cm", "psi_deg"}``; numpy arrays are nested lists; enums
are their values; a field whose type is a union of several dataclasses (``PlannerTick.command``)
carries its own ``"type"`` tag. Decoding ignores unknown keys and fills missing ones from the
field defaults, so logs written by an older or newer version still load.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import types
import typing
from typing import Any

import numpy as np

from groundstation import records
from groundstation.errors import GroundStationError
from groundstation.frames import PoseError

__all__ = [
    "RECORD_TYPES",
    "CodecError",
    "decode",
    "decode_as",
    "encode",
    "encode_value",
    "json_safe",
]


class CodecError(GroundStationError, ValueError):
    """A dict that cannot be turned back into a record (the message names type and field)."""


def _record_types() -> dict[str, type]:
    found: dict[str, type] = {"PoseError": PoseError}
    for name, obj in vars(records).items():
        if (
            isinstance(obj, type)
            and dataclasses.is_dataclass(obj)
            and obj.__module__ == records.__name__
        ):
            found[name] = obj
    return found


#: Every dataclass the codec knows by name (all of groundstation.records, plus PoseError).
RECORD_TYPES: dict[str, type] = _record_types()


# ---- encoding ---------------------------------------------------------------------------


def encode(record: Any) -> dict[str, Any]:
    """A record as a JSON-ready dict with its ``"type"`` name first."""
    if not dataclasses.is_dataclass(record) or isinstance(record, type):
        raise CodecError(f"cannot encode {type(record).__name__}: not a dataclass record")
    out: dict[str, Any] = {"type": type(record).__name__}
    out.update(_encode_fields(record))
    return out


def _encode_fields(obj: Any) -> dict[str, Any]:
    cls: type = type(obj)
    return {f.name: encode_value(getattr(obj, f.name)) for f in _fields(cls)}


def encode_value(value: Any) -> Any:
    """Any field value as JSON-ready data (dataclasses tagged only where a union needs it)."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value
    if isinstance(value, enum.Enum):
        return encode_value(value.value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = _encode_fields(value)
        if type(value) in _TAGGED:
            return {"type": type(value).__name__, **fields}
        return fields
    if isinstance(value, dict):
        return {str(k): encode_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [encode_value(v) for v in value]
    # Free-form payloads (Event.data) may hold anything: keep the log writable.
    return str(value)


def json_safe(value: Any) -> Any:
    """Encoded data with NaN/inf replaced by None, for strict JSON consumers (MCAP, Foxglove)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [json_safe(v) for v in value]
    return value


# ---- decoding ---------------------------------------------------------------------------


def decode(data: dict[str, Any]) -> Any:
    """A top-level dict (with ``"type"``) back into its record."""
    if not isinstance(data, dict):
        raise CodecError(f"expected a JSON object, got {type(data).__name__}")
    name = data.get("type")
    cls = RECORD_TYPES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise CodecError(f"unknown record type {name!r} (known: {', '.join(sorted(RECORD_TYPES))})")
    return decode_as(cls, data)


def decode_as(cls: type, data: dict[str, Any]) -> Any:
    """``data`` as an instance of the dataclass ``cls`` (extra keys ignored, defaults filled)."""
    if not isinstance(data, dict):
        raise CodecError(f"{cls.__name__}: expected an object, got {type(data).__name__}")
    hints = _hints(cls)
    kwargs = {}
    for f in _fields(cls):
        if f.name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise CodecError(f"{cls.__name__}.{f.name}: missing")
            continue
        try:
            kwargs[f.name] = _decode_value(hints[f.name], data[f.name])
        except CodecError as exc:
            raise CodecError(f"{cls.__name__}.{f.name}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise CodecError(f"{cls.__name__}.{f.name} = {data[f.name]!r}: {exc}") from None
    return cls(**kwargs)


def _decode_value(hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    if hint is typing.Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None:
            if type(None) in args:
                return None
            raise CodecError("null not allowed")
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:
            return _decode_value(options[0], value)
        if isinstance(value, dict) and "type" in value:
            cls = RECORD_TYPES.get(value["type"])
            if cls is None or cls not in options:
                raise CodecError(f"type {value['type']!r} is not one of {_names(options)}")
            return decode_as(cls, value)
        for option in options:  # plain scalars in a scalar union (int | float)
            if isinstance(option, type) and isinstance(value, option):
                return value
        raise CodecError(f"{value!r} matches none of {_names(options)}")
    if value is None:
        raise CodecError("null not allowed")
    if hint is float:
        return float(value)
    if hint is int:
        return int(value)
    if hint is bool or hint is str:
        return value
    if hint is np.ndarray:
        return np.asarray(value)
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_decode_value(args[0], v) for v in value)
        return tuple(_decode_value(a, v) for a, v in zip(args, value, strict=True))
    if origin is list:
        (arg,) = typing.get_args(hint)
        return [_decode_value(arg, v) for v in value]
    if origin is dict:
        _, arg = typing.get_args(hint)
        return {k: _decode_value(arg, v) for k, v in value.items()}
    if hint is dict or hint is list:
        return value
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return hint(value)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return decode_as(hint, value)
    raise CodecError(f"no decoder for type {hint!r}")


def _names(options: list[Any]) -> str:
    return ", ".join(getattr(o, "__name__", str(o)) for o in options)


@functools.cache
def _fields(cls: type) -> tuple[dataclasses.Field[Any], ...]:
    return dataclasses.fields(cls)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    module = __import__(cls.__module__, fromlist=["_"])
    return typing.get_type_hints(cls, globalns=vars(module))


def _tagged_types() -> frozenset[type]:
    """Dataclasses that appear inside a union of several dataclasses: they need a tag."""
    tagged: set[type] = set()
    for cls in RECORD_TYPES.values():
        for hint in _hints(cls).values():
            options = [
                a
                for a in _flatten_union(hint)
                if isinstance(a, type) and dataclasses.is_dataclass(a)
            ]
            if len(options) > 1:
                tagged.update(options)
    return frozenset(tagged)


def _flatten_union(hint: Any) -> list[Any]:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        out: list[Any] = []
        for a in typing.get_args(hint):
            out.extend(_flatten_union(a))
        return out
    return [hint]


_TAGGED = _tagged_types()
