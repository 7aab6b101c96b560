"""Campaign conditions: the few sweep axes that are not one profile key.

A wind speed needs a direction and a start distance needs a bearing; each is drawn from the
run's seed on its own stream (named, so adding an axis to a spec never changes the others'
draws), and every condition ends up as plain dotted profile keys, which is what the replay
command (``groundstation fly --sim --set ...``) carries. Values are rounded to a micrometre
(or a micrometre per second) *before* the run, so the replay gives the run the very same numbers.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Where the gear starts below the ceiling when only ``start_offset_m`` is given (m).
DEFAULT_START_BELOW_M = 0.75
DECIMALS = 6


@dataclass(frozen=True)
class Condition:
    name: str
    writes: tuple[str, ...]
    help: str


CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        Condition(
            "wind_speed_mps",
            ("sim.wind_mean_mps",),
            "steady horizontal wind speed (m/s), blowing from a direction drawn from the seed",
        ),
        Condition(
            "start_below_m",
            ("sim.start_position_m", "sim.start_flying", "planner.approach_position_m"),
            "the drone starts hovering with its gear this far below the ceiling (m) and searches "
            "where it is",
        ),
        Condition(
            "start_offset_m",
            ("sim.start_position_m", "sim.start_flying", "planner.approach_position_m"),
            "... this far to the side of the target (m), on a bearing drawn from the seed",
        ),
    )
}
#: Condition -> the profile keys it sets (a spec may not set those too).
CONDITION_KEYS: dict[str, tuple[str, ...]] = {c.name: c.writes for c in CONDITIONS.values()}


def stream(seed: int, name: str) -> np.random.Generator:
    """The run's random stream for one named quantity (independent of every other name)."""
    return np.random.default_rng([seed, zlib.crc32(name.encode("utf-8"))])


def _r(x: float) -> float:
    return round(float(x), DECIMALS) + 0.0  # + 0.0: no "-0.0" in a command line


def resolve_conditions(values: dict[str, Any], seed: int, profile: Any) -> dict[str, object]:
    """Condition values of one run -> the dotted profile overrides that realise them."""
    out: dict[str, object] = {}
    if "wind_speed_mps" in values:
        speed = float(values["wind_speed_mps"])
        a = stream(seed, "wind_direction").uniform(-math.pi, math.pi)
        out["sim.wind_mean_mps"] = [_r(speed * math.cos(a)), _r(speed * math.sin(a)), 0.0]
    if "start_below_m" in values or "start_offset_m" in values:
        below = float(values.get("start_below_m", DEFAULT_START_BELOW_M))
        offset = float(values.get("start_offset_m", 0.0))
        a = stream(seed, "start_bearing").uniform(-math.pi, math.pi)
        tx, ty = profile.sim.target_position_m
        z = profile.sim.ceiling_height_m - below - profile.gear.position_m[2]
        start = [_r(tx + offset * math.cos(a)), _r(ty + offset * math.sin(a)), _r(z)]
        out["sim.start_position_m"] = start
        out["sim.start_flying"] = True
        out["planner.approach_position_m"] = start  # search where it starts
    return out
