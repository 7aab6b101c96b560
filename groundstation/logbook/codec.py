"""Records <-> JSON-ready dicts, driven by the dataclasses' own type hints.

One generic codec instead of a hand-written function per record type, so a field added to
``groundstation/records.py`` is logged (and read back) without touching the logbook. The shape
is the dataclass itself: a top-level line is ``{"type": "<ClassName>", <field>: <value>, ...}``;
``PoseError`` is ``{"x_cm", "y_cm", "z_cm", "psi_deg"}``; numpy arrays are nested lists; enums
are their values; a field whose type is a union of several dataclasses (``PlannerTick.command``)
carries its own ``"type"`` tag. Decoding ignores unknown keys and fills missing ones from the
field defaults, so logs written by an older or newer version still load.

Decoding is also the readers' one type check (a log is outside input): :func:`loads` parses a
line (a number too large for a float, such as ``1e400``, and nesting too deep to parse are
refused; the writer writes a non-finite float as ``NaN``/``Infinity``, never as an overflowing
literal), and :func:`decode_as` takes each field only in its declared JSON type: a float is a
JSON number (not a string, not a bool), an int a JSON integer within int64, a bool a bool, a
str a string, an object an object, an array an array of numbers. Time stamps (``time_s`` and
``*_time_s``), which the readers order and align records by, must be finite; other floats keep
the NaN/inf the writer wrote (an unmeasured quality, an age before the first packet). Anything
else is a :class:`CodecError` naming the record type and the field, and the reader skips and
counts that line like a truncated one.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import json
import math
import types
import typing
from typing import Any

import numpy as np

from groundstation import records
from groundstation.errors import GroundStationError
from groundstation.frames import PoseError

__all__ = [
    "ARRAY_SHAPES",
    "MAX_NESTING",
    "RECORD_TYPES",
    "CodecError",
    "check_nesting",
    "decode",
    "decode_as",
    "encode",
    "encode_value",
    "json_safe",
    "loads",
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

_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


def _parse_float(text: str) -> float:
    value = float(text)
    if math.isinf(value):
        raise CodecError(f"number out of range: {text[:40]}")
    return value


def loads(raw: str | bytes) -> Any:
    """One JSON document (a line, meta.json...), refusing what ``json.loads`` lets through or
    crashes on: numeric literals that overflow a float, nesting too deep (RecursionError)."""
    try:
        return json.loads(raw, parse_float=_parse_float)
    except CodecError:
        raise
    except RecursionError:
        raise CodecError("not JSON: nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, too many digits
        raise CodecError(f"not JSON: {exc}") from None


#: Array fields and the shape records.py documents for them (anything else is refused).
ARRAY_SHAPES: dict[str, tuple[int, ...]] = {
    "corners_px": (4, 2),
    "velocity_px": (4, 2),
    "rvec": (3,),
    "tvec_m": (3,),
    "covariance": (4, 4),
}


#: Deepest nesting accepted in a free-form value (``Event.data``, meta.json): far beyond what
#: the writer writes, far below what would overflow the stack of an encoder or a viewer.
MAX_NESTING = 32


def check_nesting(value: Any, limit: int = MAX_NESTING) -> Any:
    """``value`` if its lists/objects nest at most ``limit`` deep (walked without recursion)."""
    stack = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (dict, list)):
            if depth >= limit:
                raise CodecError(f"nested deeper than {limit} levels")
            children = item.values() if isinstance(item, dict) else item
            stack.extend((child, depth + 1) for child in children)
    return value


def _is_time_field(name: str) -> bool:
    return name == "time_s" or name.endswith("_time_s")


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CodecError(f"{value!r:.60}: expected a number")
    try:
        return float(value)
    except OverflowError:  # an integer beyond float range
        raise CodecError(f"{value!r:.60}: number out of range") from None


def _integer(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise CodecError(f"{value!r:.60}: expected an integer")
    if not _INT64_MIN <= value <= _INT64_MAX:
        raise CodecError(f"{value!r:.60}: integer out of range")
    return value


def _of_type(value: Any, kind: type, what: str) -> Any:
    if not isinstance(value, kind) or (kind is not bool and isinstance(value, bool)):
        raise CodecError(f"{value!r:.60}: expected {what}")
    return value


def _array(value: Any) -> np.ndarray:
    """A JSON array of numbers (nested, rectangular) as a float array."""
    if not isinstance(value, list):
        raise CodecError(f"{value!r:.60}: expected an array of numbers")
    try:
        out = np.asarray(value)
    except (ValueError, TypeError, RecursionError) as exc:
        raise CodecError(f"not a rectangular array of numbers ({exc})") from None
    if out.dtype.kind not in "iuf" or (out.size == 0 and out.ndim > 1):
        raise CodecError(f"{value!r:.60}: expected an array of numbers")
    if out.dtype.kind in "iu":
        return out
    return out.astype(float)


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
            value = _decode_value(hints[f.name], data[f.name])
        except CodecError as exc:
            raise CodecError(f"{cls.__name__}.{f.name}: {exc}") from None
        except (TypeError, ValueError, OverflowError, RecursionError) as exc:
            raise CodecError(f"{cls.__name__}.{f.name} = {data[f.name]!r:.60}: {exc}") from None
        if isinstance(value, float) and not math.isfinite(value) and _is_time_field(f.name):
            raise CodecError(f"{cls.__name__}.{f.name} = {value}: a time must be finite")
        shape = ARRAY_SHAPES.get(f.name)
        if isinstance(value, np.ndarray) and shape is not None and value.shape != shape:
            raise CodecError(f"{cls.__name__}.{f.name}: shape {value.shape}, expected {shape}")
        kwargs[f.name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CodecError(f"{cls.__name__}: {exc}") from None


def _decode_value(hint: Any, value: Any) -> Any:
    origin = typing.get_origin(hint)
    if hint is typing.Any:
        return check_nesting(value)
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
            is_bool = isinstance(value, bool)
            if (
                isinstance(option, type)
                and isinstance(value, option)
                and (option is bool) >= is_bool
            ):
                return value
        raise CodecError(f"{value!r:.60} matches none of {_names(options)}")
    if value is None:
        raise CodecError("null not allowed")
    if hint is float:
        return _number(value)
    if hint is int:
        return _integer(value)
    if hint is bool:
        return _of_type(value, bool, "true or false")
    if hint is str:
        return _of_type(value, str, "a string")
    if hint is np.ndarray:
        return _array(value)
    if origin is tuple:
        args = typing.get_args(hint)
        _of_type(value, list, "an array")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_decode_value(args[0], v) for v in value)
        if len(value) != len(args):
            raise CodecError(f"expected {len(args)} items, got {len(value)}")
        return tuple(_decode_value(a, v) for a, v in zip(args, value, strict=True))
    if origin is list:
        (arg,) = typing.get_args(hint)
        return [_decode_value(arg, v) for v in _of_type(value, list, "an array")]
    if origin is dict:
        _, arg = typing.get_args(hint)
        return {k: _decode_value(arg, v) for k, v in _of_type(value, dict, "an object").items()}
    if hint is dict:
        return _of_type(value, dict, "an object")
    if hint is list:
        return _of_type(value, list, "an array")
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        if not isinstance(value, (str, int)) or isinstance(value, bool):
            raise CodecError(f"{value!r:.60}: expected one of {[m.value for m in hint]}")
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
