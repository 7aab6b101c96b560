"""The Foxglove live view: a WebSocket client speaking the Foxglove protocol decodes what a
running dry run streams, in the MCAP export's schemas."""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

sys.path.insert(0, str(Path(__file__).parent))

from foxglove_client import FoxgloveClient

from groundstation.bus import TelemetryBus
from groundstation.live.foxglove_view import LiveView, LiveViewError
from groundstation.logbook.synthetic import synthetic_run


async def _stream(bus: TelemetryBus, records, wall_s: float) -> None:
    """Publish ``records`` spread over ``wall_s`` seconds, the way the pipeline would."""
    await asyncio.sleep(0.5)  # the client connects and subscribes to what is advertised
    step = wall_s / len(records)
    for i, record in enumerate(records):
        bus.publish(record)
        if i % 20 == 0:
            await asyncio.sleep(20 * step)
    await asyncio.sleep(0.3)
    bus.close()


async def test_synthetic_run_streams_every_topic_in_the_export_schemas():
    bus = TelemetryBus()
    view = LiveView(bus, port=0, gear_b_m=(0.0, 0.0, 0.035), max_image_hz=1000)
    client = FoxgloveClient(view.url)
    records = synthetic_run(duration_s=3.0, with_frames=True, image_shape=(48, 64))
    task = asyncio.create_task(view.run())
    await asyncio.gather(client.run(4.5), _stream(bus, records, 2.5))
    await task
    assert client.server_info is not None
    topics = set(client.messages)
    assert {
        "/estimates",
        "/detections",
        "/planner",
        "/phases",
        "/truth",
        "/telemetry/drone_state",
        "/telemetry/link_state",
        "/camera/image",
        "/camera/annotations",
        "/tf/drone",
        "/tf/drone_truth",
        "/target/estimate",
        "/target/truth",
    } <= topics
    assert client.schema_of("/camera/image") == "foxglove.CompressedImage"
    assert client.schema_of("/tf/drone") == "foxglove.FrameTransform"
    assert client.schema_of("/target/estimate") == "foxglove.PoseInFrame"
    assert client.schema_of("/estimates") == "groundstation.EstimateRecord"
    est = client.messages["/estimates"][-1]
    assert set(est) >= {"frame_index", "stage", "tracks", "merged", "truth"}
    link = client.messages["/telemetry/link_state"][-1]
    assert "link_quality_pct" in link and "setpoint_rate_hz" in link
    image = client.messages["/camera/image"][-1]
    assert image["format"] == "jpeg"
    decoded = cv2.imdecode(np.frombuffer(base64.b64decode(image["data"]), np.uint8), 0)
    assert decoded.shape == (48, 64)
    tf = client.messages["/tf/drone"][-1]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "drone")
    assert abs(math.hypot(*tf["rotation"].values()) - 1) < 1e-9


async def test_a_non_finite_attitude_streams_the_state_but_no_transform(caplog):
    """A NaN attitude in telemetry (a logged fault, a drone that tumbled) goes out on its
    record topic as null; the 3-D scene gets no transform for it, and nothing warns per record."""
    from groundstation.records import DroneState

    bus = TelemetryBus()
    view = LiveView(bus, port=0, gear_b_m=(0.0, 0.0, 0.035), max_image_hz=1000)
    client = FoxgloveClient(view.url)
    records = []
    bad = good = 0
    for record in synthetic_run(duration_s=2.0):
        if type(record) is DroneState:
            if (bad + good) % 2:
                record = dataclasses.replace(record, roll_deg=math.nan, yaw_deg=math.inf)
                bad += 1
            else:
                good += 1
        records.append(record)
    task = asyncio.create_task(view.run())
    with caplog.at_level("WARNING", logger="groundstation"):
        await asyncio.gather(client.run(3.5), _stream(bus, records, 1.5))
        await task
    states = client.messages["/telemetry/drone_state"]  # the bus may coalesce a few
    nulls = sum(s["roll_deg"] is None for s in states)
    assert bad > 10 and nulls > 5 and len(states) - nulls > 5
    # A transform per finite state only (the client may stop before the last one arrives).
    assert len(states) - nulls - 2 <= len(client.messages["/tf/drone"]) <= len(states) - nulls
    assert not [r for r in caplog.records if "live view" in r.getMessage()]


async def test_a_port_in_use_is_a_clear_error():
    bus = TelemetryBus()
    first = LiveView(bus, port=0)
    try:
        with pytest.raises(LiveViewError, match=str(first.port)):
            LiveView(bus, port=first.port)
    finally:
        first.close()


@pytest.mark.slow
async def test_live_view_during_a_dry_run(tmp_path):
    """A whole dry run with the live view attached: the client sees the camera with its
    markers, the estimates against truth, the drone and target in 3-D, phases and link."""
    from groundstation.assembly import build_pipeline
    from groundstation.profile import load_profile

    profile = load_profile()
    profile.logbook.enabled = False
    profile.sim.time_scale = 2.0
    pipeline = build_pipeline(profile, simulate=True, log_runs=False)
    view = LiveView(pipeline.bus, port=0, gear_b_m=profile.gear.position_m)
    client = FoxgloveClient(view.url)
    stop = asyncio.Event()
    live = asyncio.create_task(view.run())
    watcher = asyncio.create_task(client.run(120.0, stop))
    try:
        summary = await pipeline.run(autostart=True)
    finally:
        await asyncio.sleep(0.5)
        stop.set()
        await watcher
        live.cancel()
        try:
            await live
        except asyncio.CancelledError:
            pass
    assert summary.outcome is not None
    msgs = client.messages
    for topic in (
        "/camera/image",
        "/camera/annotations",
        "/estimates",
        "/tf/drone",
        "/tf/drone_truth",
        "/target/truth",
        "/phases",
        "/telemetry/link_state",
    ):
        assert msgs.get(topic), f"nothing on {topic}; got {sorted(msgs)}"
    image = msgs["/camera/image"][-1]
    frame = cv2.imdecode(np.frombuffer(base64.b64decode(image["data"]), np.uint8), 0)
    assert frame.shape == (480, 640)
    assert any(a["points"] for a in msgs["/camera/annotations"])  # markers drawn
    assert any(e["truth"] is not None for e in msgs["/estimates"])
    # The target where the truth puts it stays where the simulator put it (x, y, ceiling).
    truth = np.array([[m["pose"]["position"][k] for k in "xyz"] for m in msgs["/target/truth"]])
    assert np.allclose(truth, truth[0], atol=0.01)
    assert abs(truth[0][2] - profile.sim.ceiling_height_m) < 0.01
    if msgs.get("/target/estimate"):
        est = np.array(
            [[m["pose"]["position"][k] for k in "xyz"] for m in msgs["/target/estimate"]]
        )
        assert np.median(np.linalg.norm(est - truth[0], axis=1)) < 0.1
