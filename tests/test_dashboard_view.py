"""The dashboard's judgement (levels, rates, plot geometry) without any UI."""

import pytest

from groundstation.dashboard.settings import DashboardSettings
from groundstation.dashboard.view import (
    Level,
    TelemetryView,
    plot_span_cm,
    topdown_grid,
)
from groundstation.frames import PoseError
from groundstation.records import (
    BatteryState,
    EstimateRecord,
    FrameDetections,
    LinkState,
    PhaseChange,
    PlannerTick,
    SupervisorState,
)


def make_view(**settings) -> TelemetryView:
    return TelemetryView(DashboardSettings(**settings), planner_rate_hz=50.0, camera_rate_hz=30.0)


def levels(view: TelemetryView, now_s: float = 0.0) -> dict[str, Level]:
    return {r.key: r.level for r in view.link_health(now_s)}


def link(connected=True, q=100.0, rssi=-50.0, lat=10.0, rate=50.0, age=0.01, t=0.0):
    return LinkState(t, connected, q, rssi, lat, rate, age)


def test_no_data_is_idle_not_ok():
    assert set(levels(make_view()).values()) == {Level.IDLE}


def test_link_thresholds_follow_the_profile():
    view = make_view(warn_link_quality_pct=80.0, warn_latency_ms=60.0)
    view.ingest(PhaseChange(0.0, "alignment", "pose_estimation", "", 1))
    view.ingest(link(q=90.0, lat=20.0))
    lv = levels(view)
    assert lv["link"] is Level.OK and lv["latency"] is Level.OK and lv["setpoint_rate"] is Level.OK
    view.ingest(link(q=70.0, lat=90.0, rssi=-95.0, rate=30.0, age=0.8))
    lv = levels(view)
    for key in ("link", "latency", "rssi", "setpoint_rate", "packet_age"):
        assert lv[key] is Level.WARN, key
    view.ingest(link(connected=False, q=0.0))
    assert levels(view)["link"] is Level.ERROR
    # The same figure is fine under a laxer profile.
    lax = make_view(warn_link_quality_pct=60.0, warn_latency_ms=100.0)
    lax.ingest(link(q=70.0, lat=90.0))
    assert levels(lax)["link"] is Level.OK and levels(lax)["latency"] is Level.OK


def test_setpoint_rate_only_warns_while_streaming():
    view = make_view()
    view.ingest(link(rate=0.0))
    assert levels(view)["setpoint_rate"] is Level.IDLE  # on the ground, nothing streamed yet
    view.ingest(PhaseChange(0.0, "ascend", "alignment", "", 1))
    assert levels(view)["setpoint_rate"] is Level.WARN


def test_battery_and_supervisor_faults():
    view = make_view(warn_battery_v=3.5)
    view.ingest(BatteryState(0.0, 3.7, "battery", False))
    view.ingest(SupervisorState(0.0, True, True, False, True, True, False, False, False))
    assert levels(view)["battery"] is Level.OK and levels(view)["supervisor"] is Level.OK
    view.ingest(BatteryState(0.0, 3.4, "battery", False))
    view.ingest(SupervisorState(0.0, False, False, False, False, False, False, True, False))
    assert levels(view)["battery"] is Level.WARN and levels(view)["supervisor"] is Level.ERROR
    assert "LOCKED" in {r.key: r.value for r in view.link_health(0.0)}["supervisor"]


def test_camera_rate_counts_skipped_frames_and_detection_rate_warns_when_tracking():
    view = make_view(rate_window_s=2.0, warn_detection_rate_pct=50.0)
    view.ingest(PhaseChange(0.0, "search", "approach", "", 1))
    # The camera runs at 30 fps but vision only processes every second frame, a third detected.
    for k in range(31):
        view.ingest(FrameDetections(2 * k, k / 15.0, (object(),) if k % 3 == 0 else ()))
    view.sample(2.0)
    readings = {r.key: r for r in view.link_health(2.0)}
    assert readings["camera_rate"].value.startswith("30.0")
    assert readings["camera_rate"].level is Level.OK
    assert readings["detection_rate"].level is Level.OK  # searching: not expected yet
    view.ingest(PhaseChange(2.0, "alignment", "pose_estimation", "", 1))
    assert levels(view, 2.0)["detection_rate"] is Level.WARN
    assert levels(view, 2.1)["frame_age"] is Level.OK
    assert levels(view, 2.5)["frame_age"] is Level.WARN


def test_phase_time_and_reason():
    view = make_view()
    view.ingest(PhaseChange(10.0, "search", "approach", "reached the perching area", 1))
    assert view.time_in_phase_s(11.5) == pytest.approx(1.5)
    view.ingest(PlannerTick(12.0, "search", 2.0, 1, None, None, None))
    assert view.time_in_phase_s(99.0) == pytest.approx(2.0)
    # A tick of a new phase before its PhaseChange still moves the strip.
    view.ingest(PlannerTick(13.0, "pose_estimation", 0.2, 2, None, None, None))
    assert view.phase == "pose_estimation" and view.attempt == 2
    log = view.drain_log()
    assert [line.level for line in log] == ["phase"]
    assert "approach -> search" in log[0].text and "reached the perching area" in log[0].text


def test_history_takes_each_estimate_once_and_forgets_old_ones():
    view = make_view(history_s=5.0)
    for k in range(10):
        view.ingest(EstimateRecord(k, float(k), 1, {}, PoseError(k, 0, 0, 0)))
        view.sample(float(k))
        view.sample(float(k) + 0.05)  # no new estimate: no new sample
    xs = view.history_series()["x_cm"]
    assert xs == [5.0, 6.0, 7.0, 8.0, 9.0]  # last sample at 9.05 s keeps 5 s


def _find(grid, role):
    return [(r, c) for r, row in enumerate(grid) for c, (_, ro) in enumerate(row) if ro == role]


def test_topdown_plot_places_the_gear_opposite_the_error():
    rows = 11
    # Target 4 cm ahead of the gear: the gear is drawn below the target.
    grid = topdown_grid(PoseError(4.0, 0.0, 10.0, 0.0), rows=rows, span_cm=5.0, ring_cm=2.0)
    ((tr, tc),) = _find(grid, "target")
    ((gr, gc),) = _find(grid, "gear")
    assert (tr, tc) == (5, 10)
    assert gc == tc and gr == tr + 4
    # Target to the left (y_L > 0): the gear is to the right of it.
    grid = topdown_grid(PoseError(0.0, 2.5, 0.0, 0.0), rows=rows, span_cm=5.0, ring_cm=2.0)
    ((gr, gc),) = _find(grid, "gear")
    assert gr == tr and gc == tc + 5
    assert _find(grid, "ring")


def test_topdown_plot_clamps_a_far_gear_to_the_edge_and_picks_a_span():
    grid = topdown_grid(PoseError(-80.0, 0.0, 0.0, 0.0), rows=11, span_cm=10.0, ring_cm=2.0)
    assert _find(grid, "gear") == [] and _find(grid, "edge") == [(0, 10)]
    spans = (5.0, 10.0, 50.0)
    assert plot_span_cm(None, spans) == 5.0
    assert plot_span_cm(PoseError(3.0, 4.0, 0, 0), spans) == 10.0
    assert plot_span_cm(PoseError(300.0, 0, 0, 0), spans) == 50.0


def test_a_closed_camera_is_not_a_fault():
    view = make_view()
    view.ingest(PhaseChange(0.0, "ascend", "alignment", "", 1))
    view.ingest(FrameDetections(1, 0.0, ()))
    view.ingest(FrameDetections(2, 0.1, ()))
    assert levels(view, 5.0)["frame_age"] is Level.WARN
    view.camera_expected = False  # run over, or not connected yet
    lv = levels(view, 5.0)
    assert lv["frame_age"] is Level.IDLE and lv["detection_rate"] is Level.IDLE


def test_sparkline_scales_buckets_and_right_aligns():
    from groundstation.dashboard.view import sparkline

    assert sparkline([], 5) == ""
    assert sparkline([0.0, 4.0, 8.0], 5) == "  ▁▅█"
    # 8 values into 4 columns: each column keeps its bucket's peak.
    assert sparkline([0, 8, 0, 0, 0, 0, 4, 0], 4) == "█▁▁▅"
    assert sparkline([0.0, 0.0], 2) == "▁▁"


def test_sparkline_full_scale_floor_keeps_noise_flat():
    from groundstation.dashboard.view import sparkline

    assert sparkline([0.02, 0.05, 0.01], 3, full_scale_min=1.0) == "▁▁▁"
    assert sparkline([0.5, 2.0], 2, full_scale_min=1.0) == "▃█"
