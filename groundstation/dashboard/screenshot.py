"""Save the dashboard as SVG during a dry run (the picture in the README and docs).

``capture`` flies the pipeline it is given from the dashboard's own keys (connect, arm, start),
waits until the planner has spent ``after_s`` seconds in ``phase``, and saves the screen with
Textual's ``save_screenshot``; the run is then brought to its end (quit lands first). The
command that builds the pipeline is ``groundstation screenshot`` (the dashboard builds nothing).
"""

from __future__ import annotations

import time
from pathlib import Path

from groundstation.dashboard.app import DashboardApp, PipelineLike


async def capture(
    pipeline: PipelineLike, out: Path, *, phase: str, after_s: float, size: tuple[int, int]
) -> str:
    app = DashboardApp(pipeline)
    async with app.run_test(size=size) as pilot:
        for key, action, state in (
            ("c", "connect", "connected"),
            ("a", "arm", "armed"),
            ("s", "start", "perching"),
        ):
            while app.check_action(action, ()) is not True:
                await pilot.pause(0.05)
            await pilot.press(key)
            while pipeline.state != state:
                await pilot.pause(0.05)
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and app.summary is None:
            tip = app.view.time_in_phase_s(pipeline.clock.now()) or 0.0
            if app.view.phase == phase and tip >= after_s:
                break
            await pilot.pause(0.05)
        else:
            raise RuntimeError(f"the run never spent {after_s} s in {phase!r}")
        app.refresh_view(all_figures=True)
        await pilot.pause(0.2)
        path = app.save_screenshot(out.name, path=str(out.parent))
        await pilot.press("q")  # lands first
    await app.finish_pipeline()
    return path
