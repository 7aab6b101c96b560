"""What a floor impact does to a Crazyflie: a landing, a hard landing, a tip-over or a crash.

A Crazyflie 2.1 is light (27 g bare, 42 g with camera and gear) and lands on four plastic
motor mounts that flex. The usual end of a Bitcraze script, a stop setpoint at 10-20 cm,
drops it at 1.4-2 m/s: it bounces and sits there, upright and working, and nothing about it
is a crash. What does break it is a fall from 0.8 m or more (a motor mount or a prop, at
``floor_crash_speed_mps``, 4 m/s by default), and what lays it on its side is
touching down tilted or sliding fast (``floor_tip_over_tilt_deg``,
``floor_tip_over_speed_mps``): then it is tumbled, as the supervisor's tumble check sees it,
but not broken; a person sets it upright (``world.place``). A fall with broken props always
ends as a crash.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from groundstation.sim.settings import SimSettings


class Touchdown(enum.Enum):
    LANDED = "landed"  # a soft touchdown
    HARD_LANDING = "hard landing"  # bounced, upright, unharmed
    TIPPED_OVER = "tipped over"  # on its side, unharmed
    CRASHED = "crashed"  # broken


@dataclass(frozen=True, slots=True)
class Impact:
    outcome: Touchdown
    description: str


def floor_impact(
    down_speed_mps: float,
    horizontal_speed_mps: float,
    tilt_deg: float,
    broken: bool,
    s: SimSettings,
) -> Impact:
    """The outcome of touching the floor at these speeds and this tilt (degrees from level)."""
    speed = f"{down_speed_mps:.2f} m/s"
    if broken:
        return Impact(Touchdown.CRASHED, f"fell with broken props and hit the floor at {speed}")
    if down_speed_mps > s.floor_crash_speed_mps:
        return Impact(Touchdown.CRASHED, f"hit the floor at {speed}")
    hard = down_speed_mps > s.floor_hard_landing_speed_mps
    if hard and (
        abs(tilt_deg) > s.floor_tip_over_tilt_deg
        or horizontal_speed_mps > s.floor_tip_over_speed_mps
    ):
        return Impact(
            Touchdown.TIPPED_OVER,
            f"touched down at {speed}, {abs(tilt_deg):.0f} deg tilted, "
            f"{horizontal_speed_mps:.2f} m/s sideways, and tipped over",
        )
    if hard:
        return Impact(Touchdown.HARD_LANDING, f"hard landing at {speed}")
    return Impact(Touchdown.LANDED, f"landed at {speed}")


def tilt_deg(roll_deg: float, pitch_deg: float) -> float:
    """Angle between the body z axis and the vertical."""
    c = math.cos(math.radians(roll_deg)) * math.cos(math.radians(pitch_deg))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))
