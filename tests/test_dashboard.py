"""Pilot-driven tests of the dashboard against a fake pipeline on a real TelemetryBus."""

from __future__ import annotations

import asyncio
import logging
import sys

import pytest
from dashboard_fake import FakePipeline
from textual.widgets import Static
from textual.widgets._footer import FooterKey

from groundstation.dashboard.app import DashboardApp
from groundstation.dashboard.run import run_dashboard
from groundstation.dashboard.view import Level
from groundstation.dashboard.widgets import EventLog, LinkHealthPanel, PhaseStrip
from groundstation.dashboard.widgets._util import LEVEL_STYLES
from groundstation.dashboard.widgets.pose_error import TopDownPlot
from groundstation.frames import PoseError
from groundstation.records import TrackStatus

SIZE = (130, 42)


def text_of(app: DashboardApp, selector: str) -> str:
    content = app.query_one(selector, Static).content
    return getattr(content, "plain", str(content))


def rendered(app: DashboardApp, widget) -> str:
    """What the widget shows on screen right now (its rendered lines, as plain text)."""
    lines = widget.render_lines(widget.content_region.reset_offset)
    return "\n".join("".join(seg.text for seg in line) for line in lines)


def painted_style(widget: Static, needle: str) -> str:
    """The style of the span painting ``needle`` in a Static holding Rich text."""
    text = widget.content
    start = text.plain.index(needle)
    styles = [str(sp.style) for sp in text.spans if sp.start <= start < sp.end]
    assert styles, f"{needle!r} is not styled"
    return styles[-1]


def footer_key(app: DashboardApp, action: str) -> FooterKey:
    keys = [k for k in app.query(FooterKey) if k.action == action]
    assert keys, f"no footer key for {action}"
    return keys[0]


async def settle(pilot, app: DashboardApp) -> None:
    app.refresh_view(all_figures=True)
    await pilot.pause()


async def test_disabled_keys_do_nothing_and_are_shown_disabled():
    fake = FakePipeline()
    app = DashboardApp(fake)
    async with app.run_test(size=SIZE) as pilot:
        await settle(pilot, app)
        for action in ("arm", "start", "hold", "land"):
            assert footer_key(app, action).has_class("-disabled"), action
        assert not footer_key(app, "connect").has_class("-disabled")
        assert not footer_key(app, "estop").has_class("-disabled")
        await pilot.press("a", "s", "h", "l")
        await settle(pilot, app)
        assert fake.requests == [] and fake.state == "disconnected"
        await pilot.press("c")
        await settle(pilot, app)
        assert fake.requests == ["connect"] and fake.state == "connected"
        # The footer follows the new state: connect is now the disabled one.
        assert footer_key(app, "connect").has_class("-disabled")
        assert not footer_key(app, "arm").has_class("-disabled")
        await pilot.press("c", "s")
        assert fake.requests == ["connect"]
        await pilot.press("a", "s")
        await settle(pilot, app)
        assert fake.requests == ["connect", "arm", "start"] and fake.state == "perching"
        await pilot.press("h")
        await settle(pilot, app)
        assert footer_key(app, "hold").has_class("-disabled")
        assert not footer_key(app, "resume").has_class("-disabled")
        texts = app.query_one(EventLog).texts
        assert "operator: start" in texts and "operator: hold" in texts
        fake.finish("landed", "test over")


@pytest.mark.parametrize("state", ["disconnected", "connected", "armed", "perching", "hold"])
async def test_emergency_stop_key_reaches_the_pipeline_from_every_state(state):
    fake = FakePipeline()
    if state == "hold":
        fake.go_to("perching")
        fake.set_phase("hold", "operator hold")
    else:
        fake.go_to(state)
    fake.motors_on = state in ("perching", "hold")
    app = DashboardApp(fake)
    async with app.run_test(size=SIZE) as pilot:
        await settle(pilot, app)
        assert app.check_action("estop", ()) is True
        assert not footer_key(app, "estop").has_class("-disabled")
        await pilot.press("e")  # one key, no confirmation
        await settle(pilot, app)
        assert fake.requests == ["estop"]
        # Accepted in every state, disconnected included (the pipeline's rule since 3ab0ef4):
        # the run ends as aborted with the motors off.
        assert fake.estops == 1 and not fake.motors_on
        for _ in range(50):
            if app.summary is not None:
                break
            await pilot.pause(0.02)
        assert app.summary is not None and app.summary.outcome == "aborted"


async def test_link_fault_shows_a_warning_style():
    fake = FakePipeline()
    fake.go_to("perching")
    app = DashboardApp(fake)
    async with app.run_test(size=SIZE) as pilot:
        fake.publish_link(connected=True, quality_pct=100.0)
        fake.publish_power(voltage_v=3.9)
        await settle(pilot, app)
        panel = app.query_one(LinkHealthPanel)
        assert panel.level("link") is Level.OK and not panel.has_class("-alarm")
        assert painted_style(panel, "100%") == LEVEL_STYLES[Level.OK]
        fake.publish_link(connected=True, quality_pct=40.0, latency_ms=200.0)
        await settle(pilot, app)
        assert panel.level("link") is Level.WARN and panel.level("latency") is Level.WARN
        assert painted_style(panel, "40%") == LEVEL_STYLES[Level.WARN]
        assert painted_style(panel, "200 ms") == LEVEL_STYLES[Level.WARN]
        assert panel.has_class("-alarm")
        fake.publish_link(connected=False, quality_pct=0.0)
        fake.publish_power(voltage_v=3.3, low=True, locked=True)
        await settle(pilot, app)
        assert panel.level("link") is Level.ERROR
        assert painted_style(panel, "LOST (0%)") == LEVEL_STYLES[Level.ERROR]
        assert panel.level("battery") is Level.WARN and panel.level("supervisor") is Level.ERROR
        assert painted_style(panel, "LOCKED") == LEVEL_STYLES[Level.ERROR]
        # The warning style goes away when the link is healthy again.
        fake.publish_link(connected=True, quality_pct=99.0)
        await settle(pilot, app)
        assert panel.level("link") is Level.OK
        assert painted_style(panel, "99%") == LEVEL_STYLES[Level.OK]
        fake.finish("landed", "test over")


async def test_widgets_show_phase_error_stage_and_tracks_from_bus_records():
    fake = FakePipeline()
    fake.go_to("perching")
    app = DashboardApp(fake)
    async with app.run_test(size=SIZE) as pilot:
        fake.set_phase("search", "reached the perching area", attempt=1)
        fake.set_phase("pose_estimation", "target found", attempt=2)
        err = PoseError(3.0, -1.5, 42.0, 7.5)
        fake.publish_tick("pose_estimation", 1.25, err, attempt=2)
        fake.publish_estimate(
            err, 2, {"large": TrackStatus.MEASURED, "small": TrackStatus.COASTING}
        )
        fake.clock.advance(0.04)
        await settle(pilot, app)
        strip = app.query_one(PhaseStrip)
        assert strip.current == "pose_estimation"
        assert strip.done == {"approach", "search"}
        assert (
            "1.2 s in phase" in strip.info
            and "attempt 2" in strip.info
            and "target found" in strip.info
        )
        assert "3 pose est." in rendered(app, strip)  # the strip is on screen
        figures = text_of(app, "#err-figures")
        rows = {line.split()[0]: line.split()[1:3] for line in figures.splitlines()[:4]}
        assert rows == {
            "e_x": ["+3.0", "cm"],
            "e_y": ["-1.5", "cm"],
            "e_z": ["+42.0", "cm"],
            "e_psi": ["+7.5", "deg"],
        }
        assert "2 (both merged)" in figures
        assert "large:measured" in figures and "small:coasting(2)" in figures
        assert "40 ms" in figures
        plot = app.query_one(TopDownPlot)
        gear_r, gear_c = plot.gear_cell
        centre_r, centre_c = plot.rows // 2, plot.rows - 1  # the plot is 2*(rows-1)+1 wide
        assert gear_r > centre_r and gear_c < centre_c  # target ahead and to the right
        # More estimates extend the sparkline history; a lost target blanks the figures.
        for k in range(5):
            fake.clock.advance(0.1)
            fake.publish_estimate(
                PoseError(3.0 - k * 0.5, -1.5, 40.0 - k, 7.5),
                2,
                {"large": TrackStatus.MEASURED, "small": TrackStatus.MEASURED},
                index=2 + k,
            )
            await settle(pilot, app)
        assert len(app.view.history_series()["x_cm"]) == 6
        spark = text_of(app, "#err-figures").splitlines()[0].split("cm", 1)[1].strip()
        assert len(spark) == 6 and spark[0] == "█" and spark[-1] != "█"  # |e_x| came down
        fake.set_phase("hold", "target lost 1.2 s")
        fake.publish_estimate(None, None, {"large": TrackStatus.LOST, "small": TrackStatus.LOST})
        await settle(pilot, app)
        figures = text_of(app, "#err-figures")
        assert figures.splitlines()[0].split()[:2] == ["e_x", "--"] and "no valid track" in figures
        assert strip.badge == "HOLD" and "HOLD" in rendered(app, strip)
        assert "target lost 1.2 s" in strip.info
        # The strip keeps the phase the flight had reached highlighted as done.
        assert "pose_estimation" in strip.done
        fake.finish("perched", "attached")
        await settle(pilot, app)
        assert strip.badge == "PERCHED" and "PERCHED" in rendered(app, strip)
        assert any("RUN ENDED: perched" in t for t in app.query_one(EventLog).texts)


async def test_the_timer_repaints_without_being_asked():
    fake = FakePipeline()
    app = DashboardApp(fake)
    async with app.run_test(size=SIZE) as pilot:
        fake.set_phase("approach", "operator start")
        strip = app.query_one(PhaseStrip)
        for _ in range(100):  # 10 Hz refresh; poll, do not assume a speed
            if strip.current:
                break
            await pilot.pause(0.05)
        assert strip.current == "approach"
        fake.finish("landed", "test over")


async def test_high_rate_records_are_coalesced_between_refreshes():
    fake = FakePipeline()
    app = DashboardApp(fake)
    async with app.run_test(size=SIZE) as pilot:
        await settle(pilot, app)
        ingested = []
        original = app.view.ingest
        app.view.ingest = lambda rec: (ingested.append(type(rec).__name__), original(rec))
        for k in range(500):
            fake.publish_tick("ascend", k * 0.02, PoseError(k, 0, 0, 0))
        await settle(pilot, app)
        assert ingested.count("PlannerTick") == 1
        assert app.view.tick.error.x_cm == 499
        app.view.ingest = original
        fake.finish("landed", "test over")


async def test_quit_while_flying_lands_first_then_closes():
    fake = FakePipeline()
    fake.go_to("perching")
    fake.motors_on = True
    app = DashboardApp(fake)
    async with app.run_test(size=SIZE) as pilot:
        await settle(pilot, app)
        await pilot.press("q")
        await settle(pilot, app)
        assert fake.requests == ["quit"] and fake.phase in ("landing", "landed")
        for _ in range(100):
            if app.return_value is not None:
                break
            await pilot.pause(0.02)
    assert app.return_value is not None and app.return_value.outcome == "landed"
    assert not fake.motors_on


async def test_run_dashboard_returns_the_pipeline_summary_and_keeps_logs_off_the_screen():
    fake = FakePipeline()
    console = logging.StreamHandler(sys.stderr)
    root = logging.getLogger()
    root.addHandler(console)
    seen: dict[str, object] = {}

    async def operator(pilot):
        for key in ("c", "a", "s"):
            await pilot.press(key)
            await pilot.pause()
        seen["console_attached"] = console in root.handlers
        logging.getLogger("groundstation.radio.test").warning("radio hiccup %d", 7)
        await pilot.pause(0.05)
        pilot.app.refresh_view()
        seen["texts"] = list(pilot.app.query_one(EventLog).texts)
        fake.set_phase("completion", "gear seated")
        fake.finish("perched", "attached")
        await pilot.pause(0.05)
        await pilot.press("q")

    try:
        summary = await asyncio.wait_for(
            run_dashboard(fake, headless=True, size=SIZE, auto_pilot=operator), timeout=20
        )
    finally:
        attached_after = console in root.handlers
        root.removeHandler(console)
    assert seen["console_attached"] is False and attached_after
    assert "groundstation.radio.test: radio hiccup 7" in seen["texts"]
    assert summary.outcome == "perched"
    assert fake.run_calls == [False]  # operator-driven: the pipeline waits for the keys
    assert fake.requests == ["connect", "arm", "start"]


async def test_read_only_figures_repaint_slowly_but_a_threshold_crossing_at_once():
    from groundstation.profile import apply_overrides, load_profile

    profile = apply_overrides(
        load_profile(None), {"dashboard.slow_refresh_hz": 0.01}
    )  # every 100 s
    fake = FakePipeline(profile)
    fake.go_to("perching")
    app = DashboardApp(fake)
    async with app.run_test(size=SIZE) as pilot:
        fake.publish_link(latency_ms=30.0)
        await settle(pilot, app)
        panel = app.query_one(LinkHealthPanel)
        assert "30 ms" in text_of(app, "#link")
        fake.publish_link(latency_ms=31.0)
        app.refresh_view()
        assert "31 ms" not in text_of(app, "#link")  # not due yet: the old figure stays
        fake.publish_link(latency_ms=300.0)
        app.refresh_view()
        assert "300 ms" in text_of(app, "#link") and panel.level("latency") is Level.WARN
        fake.finish("landed", "test over")


async def test_quit_before_flight_closes_at_once():
    fake = FakePipeline()
    app = DashboardApp(fake)
    async with app.run_test(size=SIZE) as pilot:
        await settle(pilot, app)
        await pilot.press("q")
        for _ in range(100):
            if app.return_value is not None:
                break
            await pilot.pause(0.02)
    assert fake.requests == ["quit"]
    assert app.return_value is not None and app.return_value.reason == "quit before flight"
    assert app.return_value.outcome == "never_flew"
