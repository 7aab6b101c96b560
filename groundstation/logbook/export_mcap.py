"""A run folder as one MCAP file that opens in Foxglove: JSON channels plus the camera.

Every stream becomes JSON-encoded channels with a JSON Schema generated from the record's
dataclass (one channel per record type, e.g. ``/telemetry/drone_state``); recorded frames
become ``/camera/image`` as ``foxglove.CompressedImage`` (the PNG bytes as written, base64 in
JSON) and the detections become ``/camera/annotations`` (``foxglove.ImageAnnotations``) with
the same timestamps, so the Image panel draws the markers on the frames; the drone's state
estimate and the simulator's truth become ``foxglove.FrameTransform`` (``/tf/drone``,
``/tf/drone_truth``) and the target where the estimate and the truth put it
``foxglove.PoseInFrame`` (``/target/estimate``, ``/target/truth``), for the 3-D panel
(``foxglove_schemas``, shared with the live view). Message log times are
wall-clock nanoseconds: the run's start time plus the pipeline-clock offset. The profile and
calibration are attached; meta.json and summary.json are MCAP metadata records.

Only what the reader accepts is exported: each line is decoded by the checked codec and
re-encoded (a line of the wrong shape is skipped and counted in ``RunLog.problems``), and every
file embedded (frames, profile, calibration) must resolve inside the run folder. The output's
folder must exist: the export never creates folders.
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import functools
import heapq
import json
import math
import re
import types
import typing
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.errors import GroundStationError
from groundstation.logbook import foxglove_schemas, layout

# _hints: one type-hint cache for codec and schema; _TAGGED: the records tagged with their type.
from groundstation.logbook.codec import _TAGGED, RECORD_TYPES, _hints, encode, json_safe
from groundstation.logbook.reader import ContainmentError, RunLog

__all__ = [
    "ANNOTATION_TOPIC",
    "IMAGE_TOPIC",
    "ExportError",
    "export_mcap",
    "json_schema_for",
    "topic_for",
]


class ExportError(GroundStationError, OSError):
    """The export file cannot be written (the message names the path and why)."""


_MAX_LOG_NS = float(2**63)  # MCAP times are uint64 ns; keep far from its end
IMAGE_TOPIC = "/camera/image"
ANNOTATION_TOPIC = "/camera/annotations"
_MARKER_RGBA = {"large": (0.1, 0.8, 0.1, 1.0), "small": (1.0, 0.55, 0.0, 1.0)}


def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def topic_for(stream: str, type_name: str) -> str:
    """``/estimates``, ``/planner``, ... and one topic per type inside mixed streams."""
    if stream in ("telemetry", layout.OTHER_STREAM):
        short = _snake(type_name).removesuffix("_record")
        return f"/{stream}/{short}"
    return f"/{stream}"


# ---- JSON Schema from the dataclasses -------------------------------------------------------


@functools.cache
def json_schema_for(cls: type) -> dict[str, Any]:
    """A JSON Schema (draft 2020-12) describing ``codec.encode(record)`` of a dataclass."""
    schema = _object_schema(cls, top=True)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = f"groundstation.{cls.__name__}"
    return schema


def _object_schema(cls: type, top: bool = False) -> dict[str, Any]:
    hints = _hints(cls)
    props: dict[str, Any] = {}
    if top:
        props["type"] = {"const": cls.__name__}
    for f in dataclasses.fields(cls):
        props[f.name] = _type_schema(hints[f.name])
    required = [
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    doc = (cls.__doc__ or "").strip().splitlines()
    out: dict[str, Any] = {"type": "object", "properties": props, "required": required}
    if doc:
        out["description"] = doc[0]
    return out


def _type_schema(hint: Any) -> dict[str, Any]:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [_type_schema(a) for a in typing.get_args(hint)]
        return options[0] if len(options) == 1 else {"anyOf": options}
    if hint is type(None):
        return {"type": "null"}
    if hint is float:
        return {"type": "number"}
    if hint is int:
        return {"type": "integer"}
    if hint is bool:
        return {"type": "boolean"}
    if hint is str:
        return {"type": "string"}
    if hint is np.ndarray:
        return {"type": "array", "items": {}}
    if origin in (tuple, list):
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        return {"type": "array", "items": _type_schema(args[0]) if args else {}}
    if origin is dict:
        return {"type": "object", "additionalProperties": _type_schema(typing.get_args(hint)[1])}
    if hint is dict:
        return {"type": "object"}
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return {"type": "string", "enum": [m.value for m in hint]}
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        schema = _object_schema(hint)
        if hint in _TAGGED:
            schema["properties"] = {"type": {"const": hint.__name__}, **schema["properties"]}
        return schema
    return {}


_TIME_SCHEMA = {
    "type": "object",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_COLOR_SCHEMA = {
    "type": "object",
    "properties": {k: {"type": "number", "minimum": 0, "maximum": 1} for k in "rgba"},
}
_POINT2_SCHEMA = {
    "type": "object",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}},
}

#: foxglove.CompressedImage, JSON encoding (bytes as base64).
COMPRESSED_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": _TIME_SCHEMA,
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}

#: foxglove.ImageAnnotations with the points and texts this export uses.
IMAGE_ANNOTATIONS_SCHEMA = {
    "title": "foxglove.ImageAnnotations",
    "type": "object",
    "properties": {
        "circles": {"type": "array", "items": {"type": "object"}},
        "points": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "timestamp": _TIME_SCHEMA,
                    "type": {"type": "integer"},
                    "points": {"type": "array", "items": _POINT2_SCHEMA},
                    "outline_color": _COLOR_SCHEMA,
                    "outline_colors": {"type": "array", "items": _COLOR_SCHEMA},
                    "fill_color": _COLOR_SCHEMA,
                    "thickness": {"type": "number"},
                },
            },
        },
        "texts": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "timestamp": _TIME_SCHEMA,
                    "position": _POINT2_SCHEMA,
                    "text": {"type": "string"},
                    "font_size": {"type": "number"},
                    "text_color": _COLOR_SCHEMA,
                    "background_color": _COLOR_SCHEMA,
                },
            },
        },
    },
}


# ---- export ---------------------------------------------------------------------------------


def _time_msg(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _colour(name: str) -> dict[str, float]:
    r, g, b, a = _MARKER_RGBA.get(name, (0.2, 0.6, 1.0, 1.0))
    return {"r": r, "g": g, "b": b, "a": a}


def _annotations(data: dict[str, Any], stamp: dict[str, int]) -> dict[str, Any]:
    points, texts = [], []
    for m in data.get("measurements", []):
        corners = m.get("corners_px") or []
        pts = [{"x": float(c[0]), "y": float(c[1])} for c in corners]
        if not pts:
            continue
        points.append(
            {
                "timestamp": stamp,
                "type": 2,
                "points": pts,
                "outline_color": _colour(m["marker"]),
                "outline_colors": [],
                "fill_color": {"r": 0, "g": 0, "b": 0, "a": 0},
                "thickness": 2.0,
            }
        )
        e = m.get("error") or {}
        label = m["marker"]
        if e:
            label += f" z={e.get('z_cm', float('nan')):.1f}cm"
        texts.append(
            {
                "timestamp": stamp,
                "position": pts[0],
                "text": label,
                "font_size": 12.0,
                "text_color": _colour(m["marker"]),
                "background_color": {"r": 0, "g": 0, "b": 0, "a": 0.5},
            }
        )
    return {"circles": [], "points": points, "texts": texts}


def _emit_3d(
    emit: Any,
    stream: str,
    type_name: str,
    data: dict[str, Any],
    t: float,
    log_ns: Any,
    latest: dict[str, dict[str, Any]],
    gear: tuple[float, ...],
) -> None:
    """The 3-D panel's messages (drone frames, target poses) a line implies."""
    fx = foxglove_schemas
    stamp = _time_msg(log_ns(t))
    if type_name in ("DroneState", "SimTruth") and not fx.finite_pose(data):
        return  # a logged NaN/inf state is on its /telemetry or /truth topic, not in the scene
    if type_name == "DroneState":
        latest["state"] = data
        tf = fx.drone_transform(data, stamp, fx.DRONE_FRAME)
        emit(fx.TF_TOPIC, "foxglove.FrameTransform", fx.FRAME_TRANSFORM_SCHEMA, t, tf)
    elif type_name == "SimTruth":
        tf = fx.drone_transform(data, stamp, fx.TRUTH_FRAME)
        emit(fx.TRUTH_TF_TOPIC, "foxglove.FrameTransform", fx.FRAME_TRANSFORM_SCHEMA, t, tf)
        pose = fx.target_pose(data, data.get("error"), gear, stamp)
        if pose is not None:
            emit(fx.TARGET_TRUTH_TOPIC, "foxglove.PoseInFrame", fx.POSE_IN_FRAME_SCHEMA, t, pose)
    elif type_name == "EstimateRecord" and "state" in latest:
        pose = fx.target_pose(latest["state"], data.get("merged"), gear, stamp)
        if pose is not None:
            emit(fx.TARGET_ESTIMATE_TOPIC, "foxglove.PoseInFrame", fx.POSE_IN_FRAME_SCHEMA, t, pose)


def _timed_lines(run: RunLog, stream: str) -> Iterator[tuple[float, int, str, dict[str, Any]]]:
    """(time, order, stream, JSON-ready record) of every line the checked decoder accepts."""
    if stream == "frames":
        for n, entry in enumerate(run.frame_files()):
            yield entry.capture_time_s, n, stream, {"type": "Frame", "path": entry.path}
        return
    for n, record in enumerate(run.records(stream)):
        t = layout.time_of(record)
        if t is not None:
            yield t, n, stream, encode(record)


def _writable(out_path: Path) -> Path:
    out_path = Path(out_path)
    if not out_path.parent.is_dir():
        raise ExportError(f"{out_path}: no folder {out_path.parent} (create it first)")
    if out_path.is_dir():
        raise ExportError(f"{out_path}: is a folder, give a file name")
    return out_path


def export_mcap(
    run: RunLog,
    out_path: Path,
    *,
    images: bool = True,
    gear_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> dict[str, int]:
    """Write ``out_path``; returns messages per topic. Streams are merged in time order.

    ``gear_b_m``: the run's perch gear in the body frame (its profile's ``gear.position_m``,
    which the caller reads: the logbook does not load profiles), to place the target estimate.
    """
    from mcap.well_known import MessageEncoding, SchemaEncoding
    from mcap.writer import Writer

    start_unix_s = float(run.meta.get("start_time_unix_s") or 0.0)
    sources = [s for s in run.streams() if s != "frames"]
    firsts = []
    for s in sources + (["frames"] if run.has_frames else []):
        first = next(_timed_lines(run, s), None)
        if first is not None:
            firsts.append(first[0])
    clock_start_s = run.meta.get("clock_start_s")
    t0 = float(clock_start_s) if clock_start_s is not None else min(firsts, default=0.0)

    def log_ns(t: float) -> int:
        ns = (start_unix_s + (t - t0)) * 1e9  # finite times, but a crafted one may be huge
        return round(min(max(ns, 0.0), _MAX_LOG_NS)) if math.isfinite(ns) else 0

    counts: Counter[str] = Counter()
    out_path = _writable(out_path)
    try:
        fh = open(out_path, "wb")  # noqa: SIM115 - closed in the finally below
    except OSError as exc:
        raise ExportError(f"{out_path}: cannot write: {exc.strerror or exc}") from None
    with fh:
        writer = Writer(fh)
        writer.start(profile="", library="groundstation-logbook")
        channels: dict[str, int] = {}

        def channel(topic: str, schema_name: str, schema: dict[str, Any]) -> int:
            if topic not in channels:
                sid = writer.register_schema(
                    schema_name, SchemaEncoding.JSONSchema, json.dumps(schema).encode()
                )
                channels[topic] = writer.register_channel(topic, MessageEncoding.JSON, sid)
            return channels[topic]

        def emit(topic: str, schema_name: str, schema: dict[str, Any], t: float, msg: Any) -> None:
            cid = channel(topic, schema_name, schema)
            ns = log_ns(t)
            payload = json.dumps(json_safe(msg), separators=(",", ":"), allow_nan=False).encode()
            writer.add_message(
                cid, log_time=ns, data=payload, publish_time=ns, sequence=counts[topic]
            )
            counts[topic] += 1

        gear = tuple(float(v) for v in gear_b_m)
        latest: dict[str, dict[str, Any]] = {}  # newest DroneState, for the target estimate
        iterators = [_timed_lines(run, s) for s in sources]
        if images and run.has_frames:
            iterators.append(_timed_lines(run, "frames"))
        for t, _, stream, data in heapq.merge(
            *iterators, key=lambda item: (item[0], item[2], item[1])
        ):
            type_name = str(data.get("type", stream))
            if stream == "frames":
                path = data["path"]
                if path.suffix != ".png":
                    continue
                stamp = _time_msg(log_ns(t))
                emit(
                    IMAGE_TOPIC,
                    "foxglove.CompressedImage",
                    COMPRESSED_IMAGE_SCHEMA,
                    t,
                    {
                        "timestamp": stamp,
                        "frame_id": "camera",
                        "data": base64.b64encode(path.read_bytes()).decode("ascii"),
                        "format": "png",
                    },
                )
                continue
            cls = RECORD_TYPES.get(type_name)
            schema = json_schema_for(cls) if cls is not None else {"type": "object"}
            emit(topic_for(stream, type_name), f"groundstation.{type_name}", schema, t, data)
            _emit_3d(emit, stream, type_name, data, t, log_ns, latest, gear)
            if stream == "detections":
                emit(
                    ANNOTATION_TOPIC,
                    "foxglove.ImageAnnotations",
                    IMAGE_ANNOTATIONS_SCHEMA,
                    t,
                    _annotations(data, _time_msg(log_ns(t))),
                )
        writer.add_metadata(
            "meta", {k: json.dumps(v) if not isinstance(v, str) else v for k, v in run.meta.items()}
        )
        if run.summary is not None:
            writer.add_metadata(
                "summary",
                {k: json.dumps(v) if not isinstance(v, str) else v for k, v in run.summary.items()},
            )
        now_ns = log_ns(t0)
        try:
            profile: Path | None = run.inside(layout.PROFILE_FILE, layout.PROFILE_FILE)
        except ContainmentError:
            profile = None  # not embedded; run_profile reports it
        calibration = run.attachment("calibration_file")
        for file, media in ((profile, "application/toml"), (calibration, "application/yaml")):
            if file is not None and file.is_file():
                name = file.relative_to(run.path.resolve()).as_posix()
                writer.add_attachment(now_ns, now_ns, name, media, file.read_bytes())
        writer.finish()  # type: ignore[no-untyped-call]  # mcap's Writer.finish has no hints
    return dict(counts)
