"""Simulated drones for the radio tests: a SimWorld registered as ``sim://<test>``.

Each rig has its own world and clock (ScaledClock) and builds radios on its URI with a TOC
cache in the test's tmp folder. Durations and limits are clock seconds.
"""

from __future__ import annotations

import atexit
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from groundstation.clock import ScaledClock
from groundstation.radio import Radio, RadioSettings
from groundstation.sim.driver import install_sim_driver
from groundstation.sim.registry import register_world, unregister_world
from groundstation.sim.settings import SimSettings
from groundstation.sim.world import SimWorld

SCALE = 4.0
HOVER_M = (0.0, 0.0, 0.6)


#: One TOC cache for the whole test session: every world serves the same firmware TOC, and
#: downloading it (hundreds of items, one round trip each) on every test would dominate the
#: suite. A test about the download itself passes its own folder.
_SHARED_TOC_CACHE = Path(tempfile.mkdtemp(prefix="groundstation-test-toc-"))
atexit.register(shutil.rmtree, _SHARED_TOC_CACHE, ignore_errors=True)
#: Wall seconds: a loaded CI machine downloads a fresh TOC slowly.
CONNECT_TIMEOUT_S = 60.0


class Rig:
    def __init__(
        self,
        name: str,
        toc_cache_dir: Path | None = None,
        clock: ScaledClock | None = None,
        **sim,
    ):
        self.clock = clock or ScaledClock(SCALE)
        self.world = SimWorld(SimSettings(seed=3, **sim), clock=self.clock)
        self.uri = register_world(self.world, name)
        self.settings = RadioSettings(
            toc_cache_dir=toc_cache_dir or _SHARED_TOC_CACHE, connect_timeout_s=CONNECT_TIMEOUT_S
        )

    def radio(self, **settings) -> Radio:
        s = self.settings.model_copy(update=settings) if settings else self.settings
        return Radio(self.uri, s, self.clock)

    def truth(self):
        return self.world.truth()

    async def until(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> float:
        """Wait (clock seconds) for ``predicate``; returns the clock time it became true."""
        deadline = self.clock.now() + timeout_s
        while not predicate():
            if self.clock.now() > deadline:
                raise AssertionError(f"not within {timeout_s} s: {what}")
            await self.clock.sleep(0.02)
        return self.clock.now()


@contextmanager
def rig_maker(test_name: str) -> Iterator[Callable[..., Rig]]:
    """``make(clock=None, toc_cache_dir=None, **sim) -> Rig``; every world is closed and
    unregistered after."""
    install_sim_driver()  # what the composition layer does before a sim:// connect
    rigs: list[Rig] = []
    base = re.sub(r"[^A-Za-z0-9_-]", "-", test_name)

    def make(clock: ScaledClock | None = None, toc_cache_dir: Path | None = None, **sim) -> Rig:
        rig = Rig(f"{base}-{len(rigs)}", toc_cache_dir, clock, **sim)
        rigs.append(rig)
        return rig

    try:
        yield make
    finally:
        for rig in rigs:
            rig.world.close()
            unregister_world(rig.world)


def near(state, x: float, y: float, z: float, tol_m: float) -> bool:
    return (
        state is not None
        and np.hypot(np.hypot(state.x_m - x, state.y_m - y), state.z_m - z) < tol_m
    )
