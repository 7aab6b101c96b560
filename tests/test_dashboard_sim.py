"""Pilot-driven tests of the dashboard flying the real pipeline on the simulator.

The simulated clock runs at x2 (the simulator, cflib and the pipeline all read it), so a whole
perch takes a few wall seconds; the dashboard's own refresh timer stays on the wall clock.
"""

from __future__ import annotations

import time

import pytest
from textual.widgets import Static

from groundstation.assembly import build_pipeline
from groundstation.dashboard.app import DashboardApp
from groundstation.dashboard.view import SEVEN_PHASES, Level
from groundstation.dashboard.widgets import EventLog, LinkHealthPanel, PhaseStrip
from groundstation.pipeline import Pipeline
from groundstation.profile import apply_overrides, load_profile

pytestmark = pytest.mark.slow
SIZE = (130, 42)
WALL_TIMEOUT_S = 120.0


def sim_pipeline(seed: int = 0, **overrides) -> Pipeline:
    profile = apply_overrides(
        load_profile(None),
        {"sim.time_scale": 1.5, "logbook.enabled": False, "sim.seed": seed, **overrides},
    )
    return build_pipeline(profile, simulate=True, seed=seed)


def text_of(app: DashboardApp, selector: str) -> str:
    content = app.query_one(selector, Static).content
    return getattr(content, "plain", str(content))


async def wait_for(pilot, condition, what: str, timeout_s: float = WALL_TIMEOUT_S) -> None:
    t0 = time.monotonic()
    while not condition():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out waiting for {what}")
        await pilot.pause(0.05)


async def take_off(pilot, app: DashboardApp, pipeline: Pipeline) -> None:
    """Connect, arm and start from the keys, each once the footer enables it."""
    for key, state in (("c", "connected"), ("a", "armed"), ("s", "perching")):
        await wait_for(
            pilot,
            lambda k=key: (
                app.check_action({"c": "connect", "a": "arm", "s": "start"}[k], ()) is True
            ),
            f"key {key} enabled",
            30,
        )
        await pilot.press(key)
        await wait_for(pilot, lambda s=state: pipeline.state == s, f"state {state}", 30)


async def test_a_whole_perch_from_the_keys_reaches_perched_on_the_widgets():
    pipeline = sim_pipeline(seed=0)
    app = DashboardApp(pipeline)
    seen = {"error_shown": False, "stage_shown": False, "time_in_phase": 0.0, "link_ok": False}

    async with app.run_test(size=SIZE) as pilot:
        await take_off(pilot, app, pipeline)

        def watch() -> bool:
            figures = text_of(app, "#err-figures").splitlines()
            if figures and figures[0].split()[1] != "--":
                seen["error_shown"] = True
            if any(line.startswith(("stage  1", "stage  2")) for line in figures):
                seen["stage_shown"] = True
            tip = app.view.time_in_phase_s(pipeline.clock.now())
            seen["time_in_phase"] = max(seen["time_in_phase"], tip or 0.0)
            link = app.query_one(LinkHealthPanel)
            if link.readings and link.level("link") is Level.OK:
                seen["link_ok"] = True
            return app.summary is not None

        await wait_for(pilot, watch, "the run to end")
        app.refresh_view()
        await pilot.pause()
        summary = app.summary
        assert summary.outcome == "perched", summary
        strip = app.query_one(PhaseStrip)
        assert strip.badge == "PERCHED" and strip.current == "perched"
        assert strip.done == set(SEVEN_PHASES)
        texts = app.query_one(EventLog).texts
        for phase in (*SEVEN_PHASES[1:], "perched"):
            assert any(f"-> {phase}" in t for t in texts), phase
        assert any(t.startswith("RUN ENDED: perched") for t in texts)
        assert seen["error_shown"] and seen["stage_shown"] and seen["link_ok"]
        assert seen["time_in_phase"] > 0.5
        # Finished: only quit makes sense now, and the footer says so.
        assert app.check_action("start", ()) is None and app.check_action("quit", ()) is True
        await pilot.press("q")
    assert app.return_value is summary


async def test_the_emergency_stop_key_stops_the_motors_in_the_simulator():
    pipeline = sim_pipeline(seed=1)
    app = DashboardApp(pipeline)
    async with app.run_test(size=SIZE) as pilot:
        await take_off(pilot, app, pipeline)
        body = pipeline.world.drone.body
        await wait_for(
            pilot,
            lambda: app.view.phase in ("pose_estimation", "alignment", "ascend") and body.z > 0.5,
            "the drone to be up and tracking",
        )
        assert body.thrust_cmd > 0
        await pilot.press("e")  # one key, no confirmation
        await wait_for(pilot, lambda: body.thrust_cmd == 0.0, "the simulated motors to stop", 10)
        await wait_for(pilot, lambda: app.summary is not None, "the run to end", 30)
        assert app.summary.outcome in ("aborted", "crashed")
        app.refresh_view()
        await pilot.pause()
        assert ("estop", True) in app.requests
        texts = app.query_one(EventLog).texts
        assert "operator: estop" in texts and any("emergency stop" in t for t in texts)
        await pilot.press("q")
