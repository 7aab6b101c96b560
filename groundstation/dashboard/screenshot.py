"""Export the dashboard as SVG during a simulated dry run (the picture in the README).

    python -m groundstation.dashboard.screenshot docs/dashboard.svg [--phase ascend] [--seed 0]

Flies the real pipeline on the simulator from the dashboard's own keys (connect, arm, start),
waits until the planner has spent ``--after`` seconds in ``--phase``, and saves the screen with
Textual's ``save_screenshot``. The run is then brought to its end (quit lands first).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path


async def capture(
    out: Path, *, phase: str, after_s: float, seed: int, size: tuple[int, int]
) -> str:
    from groundstation.commands.fly import apply_overrides
    from groundstation.dashboard.app import DashboardApp
    from groundstation.pipeline import Pipeline
    from groundstation.profile import load_profile

    profile = apply_overrides(load_profile(None), {"logbook.enabled": False, "sim.seed": seed})
    pipeline = Pipeline(profile, simulate=True, seed=seed)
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--phase", default="ascend")
    parser.add_argument("--after", type=float, default=2.0, help="seconds into the phase")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", default="120x36", help="terminal COLSxROWS")
    args = parser.parse_args(argv)
    cols, rows = (int(v) for v in args.size.lower().split("x"))
    print(
        asyncio.run(
            capture(
                args.out, phase=args.phase, after_s=args.after, seed=args.seed, size=(cols, rows)
            )
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
