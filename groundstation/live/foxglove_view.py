"""The live view: the telemetry bus streamed to Foxglove over its WebSocket protocol.

``LiveView(bus, profile, port)`` starts a ``foxglove-sdk`` WebSocket server and, as one bus
subscriber, logs every record on the same topics, in the same JSON schemas, as the MCAP export
(``logbook.export_mcap``): the camera (``/camera/image``, JPEG here, a live view needs no
lossless frame) with the detected markers (``/camera/annotations``), the estimates with truth
where known (``/estimates``), the drone and target in 3-D (``/tf/drone``, ``/target/...``),
phases, events and link figures (``/phases``, ``/telemetry/link_state``, ...).

It must not slow the control loop: it only reads the bus (a coalescing subscription, so a slow
client sees the newest record of each kind and publishing never waits), nothing flows back,
the image is encoded on a worker thread at most ``max_image_hz`` times a second and only while
a client is subscribed to it, and the server itself runs on the SDK's own threads.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import time
from typing import Any

import numpy as np

from groundstation.bus import TelemetryBus
from groundstation.errors import GroundStationError
from groundstation.logbook import foxglove_schemas as fx
from groundstation.logbook import layout
from groundstation.logbook.codec import RECORD_TYPES, encode, json_safe
from groundstation.logbook.export_mcap import (
    ANNOTATION_TOPIC,
    COMPRESSED_IMAGE_SCHEMA,
    IMAGE_ANNOTATIONS_SCHEMA,
    IMAGE_TOPIC,
    _annotations,
    json_schema_for,
    topic_for,
)
from groundstation.records import Frame, FrameDetections

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765


class LiveViewError(GroundStationError, RuntimeError):
    """The server could not start (port in use, foxglove-sdk missing)."""


class LiveView:
    """A Foxglove WebSocket server fed from the telemetry bus (see the module docstring)."""

    def __init__(
        self,
        bus: TelemetryBus,
        *,
        port: int = DEFAULT_PORT,
        host: str = "127.0.0.1",
        gear_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        max_image_hz: float = 15.0,
        jpeg_quality: int = 80,
    ):
        try:
            import foxglove
        except ImportError as exc:  # pragma: no cover - the extra is not installed
            raise LiveViewError(
                "the live view needs the foxglove-sdk package: pip install "
                "'crazyflie-perching-groundstation[live]'"
            ) from exc
        self._fox = foxglove
        self.bus = bus
        self.gear_b_m = tuple(float(v) for v in gear_b_m)
        self.max_image_hz = float(max_image_hz)
        self.jpeg_quality = int(jpeg_quality)
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name="groundstation", host=host, port=port, context=self.context
            )
        except Exception as exc:
            raise LiveViewError(
                f"cannot start the Foxglove server on {host}:{port}: {exc}"
            ) from exc
        self.port = int(self.server.port)
        self.host = host
        self._channels: dict[str, Any] = {}
        self._latest_state: dict[str, Any] | None = None
        self._last_image_s = 0.0
        self._image_busy = False
        self.sent: dict[str, int] = {}
        self.images_skipped = 0
        # Subscribed now, so that nothing published before the task first runs is missed.
        self._sub = bus.subscribe(max_events=2000)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # ---- channels -----------------------------------------------------------------------
    def _channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            fox = self._fox
            ch = fox.Channel(
                topic,
                schema=fox.Schema(
                    name=schema_name, encoding="jsonschema", data=json.dumps(schema).encode()
                ),
                message_encoding="json",
                context=self.context,
            )
            self._channels[topic] = ch
        return ch

    def _log(self, topic: str, schema_name: str, schema: dict[str, Any], msg: Any, ns: int) -> None:
        ch = self._channel(topic, schema_name, schema)
        if not ch.has_sinks():
            return
        payload = json.dumps(json_safe(msg), separators=(",", ":"), allow_nan=False)
        ch.log(payload.encode(), log_time=ns)
        self.sent[topic] = self.sent.get(topic, 0) + 1

    # ---- the task -------------------------------------------------------------------------
    async def run(self) -> None:
        """Stream the bus until it closes or the task is cancelled; then stop the server."""
        sub = self._sub
        try:
            async for record in sub:
                try:
                    self.publish(record)
                except Exception as exc:  # noqa: BLE001 - a bad record must not end the view
                    log.warning("live view: %s: %r", type(record).__name__, exc)
                if type(record) is Frame:
                    await self._maybe_image(record)
        finally:
            sub.close()
            self.close()

    def close(self) -> None:
        with contextlib.suppress(Exception):  # already stopped
            self.server.stop()

    def publish(self, record: Any) -> None:
        """Log one record on its topics (everything but the camera image)."""
        if type(record) is Frame:
            return
        if type(record) is FrameDetections and record.vision_state is not None:
            record = dataclasses.replace(record, vision_state=None)  # for replay, not viewers
        ns = time.time_ns()
        stamp = fx.time_msg(ns)
        data = encode(record)
        type_name = str(data.get("type", type(record).__name__))
        stream = layout.STREAM_OF.get(type(record), layout.OTHER_STREAM)
        cls = RECORD_TYPES.get(type_name)
        schema = json_schema_for(cls) if cls is not None else {"type": "object"}
        self._log(topic_for(stream, type_name), f"groundstation.{type_name}", schema, data, ns)
        if type_name == "FrameDetections":
            self._log(
                ANNOTATION_TOPIC,
                "foxglove.ImageAnnotations",
                IMAGE_ANNOTATIONS_SCHEMA,
                _annotations(data, stamp),
                ns,
            )
        elif type_name == "DroneState":
            self._latest_state = data
            if fx.finite_pose(data):  # a NaN attitude has no rotation (the record went out)
                tf = fx.drone_transform(data, stamp, fx.DRONE_FRAME)
                self._log(fx.TF_TOPIC, "foxglove.FrameTransform", fx.FRAME_TRANSFORM_SCHEMA, tf, ns)
        elif type_name == "SimTruth":
            if fx.finite_pose(data):
                tf = fx.drone_transform(data, stamp, fx.TRUTH_FRAME)
                self._log(
                    fx.TRUTH_TF_TOPIC, "foxglove.FrameTransform", fx.FRAME_TRANSFORM_SCHEMA, tf, ns
                )
            pose = fx.target_pose(data, data.get("error"), self.gear_b_m, stamp)
            if pose is not None:
                self._log(
                    fx.TARGET_TRUTH_TOPIC, "foxglove.PoseInFrame", fx.POSE_IN_FRAME_SCHEMA, pose, ns
                )
        elif type_name == "EstimateRecord" and self._latest_state is not None:
            pose = fx.target_pose(self._latest_state, data.get("merged"), self.gear_b_m, stamp)
            if pose is not None:
                self._log(
                    fx.TARGET_ESTIMATE_TOPIC,
                    "foxglove.PoseInFrame",
                    fx.POSE_IN_FRAME_SCHEMA,
                    pose,
                    ns,
                )

    async def _maybe_image(self, frame: Frame) -> None:
        ch = self._channel(IMAGE_TOPIC, "foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA)
        now = time.monotonic()
        if not ch.has_sinks():
            return
        if self._image_busy or now - self._last_image_s < 1.0 / self.max_image_hz:
            self.images_skipped += 1
            return
        self._last_image_s = now
        self._image_busy = True
        try:
            data = await asyncio.to_thread(_jpeg, frame.image, self.jpeg_quality)
        finally:
            self._image_busy = False
        if data is None:
            return
        import base64

        ns = time.time_ns()
        msg = {
            "timestamp": fx.time_msg(ns),
            "frame_id": "camera",
            "data": base64.b64encode(data).decode("ascii"),
            "format": "jpeg",
        }
        self._log(IMAGE_TOPIC, "foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA, msg, ns)


def _jpeg(image: np.ndarray, quality: int) -> bytes | None:
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else None
