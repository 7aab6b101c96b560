"""The last check before a position setpoint is streamed: finite, inside the room, clamped.

The phases compute goals from estimates, state and settings; any of them can be wrong in a
way no phase rule notices (NaN compares false, so a NaN goal passed every gate and climbed the
setpoint to z = 5.84 m in a 2 m room). So every setpoint passes here:

- a goal or setpoint that is not finite, or outside the room (below ``floor - landed_height_m``
  or above the ceiling), is not streamed: the setpoint stays where it was (the last accepted
  one, or where the drone was when position control restarted), with a warning; the safety
  rules land when that lasts ``max_state_age_s`` (``safety.py``);
- a setpoint inside the room but closer to the ceiling than position control ever aims
  (``ascend_setpoint_margin_cm``, the push does the last centimetres) is clamped to that, with
  a warning. The search's own bound (``min_ceiling_clearance_m``) is not this box's top: the
  ascent, the retries and the hold after a failed attempt fly above it on purpose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from groundstation.planner.ramp import Vec3
from groundstation.planner.transition import Note
from groundstation.vocabulary import EventLevel


@dataclass(frozen=True, slots=True)
class Room:
    """Heights (W, m) a setpoint is judged against."""

    floor_m: float  # the landing floor (floor.py)
    bottom_m: float  # below this: not a setpoint (floor - landed_height_m)
    top_m: float  # above this: clamped (ceiling - ascend_setpoint_margin_cm)
    ceiling_m: float  # above this: not a setpoint


def _problem(name: str, p: Vec3, yaw_deg: float, room: Room) -> str | None:
    x, y, z = (float(v) for v in p)
    if not all(math.isfinite(v) for v in (x, y, z, yaw_deg)):
        return f"{name} not finite ({x}, {y}, {z} m, {yaw_deg} deg)"
    if z < room.bottom_m:
        return f"{name} z {z:.2f} m below the floor ({room.floor_m:.2f} m)"
    if z > room.ceiling_m:
        return f"{name} z {z:.2f} m above the ceiling ({room.ceiling_m:.2f} m)"
    return None


class SetpointGuard:
    __slots__ = ("bad_since_s", "clamping", "problem")

    def __init__(self) -> None:
        self.bad_since_s: float | None = None
        self.problem = ""
        self.clamping = False

    def check(
        self,
        now_s: float,
        goal: tuple[Vec3, float],
        current: tuple[Vec3, float],
        candidate: tuple[Vec3, float],
        room: Room,
        notes: list[Note],
    ) -> tuple[Vec3, float]:
        """The setpoint to stream: ``candidate``, clamped, or ``current`` if it is bad."""
        problem = _problem("goal", *goal, room) or _problem("setpoint", *candidate, room)
        if problem is not None:
            if self.bad_since_s is None:
                self.bad_since_s = now_s
                sp = current[0]
                notes.append(
                    Note(
                        EventLevel.WARNING,
                        f"{problem}: setpoint held at ({sp[0]:.2f}, {sp[1]:.2f}, {sp[2]:.2f}) m",
                        {"problem": problem},
                    )
                )
            self.problem = problem
            return current[0].copy(), current[1]
        if self.bad_since_s is not None:
            notes.append(
                Note(
                    EventLevel.INFO,
                    f"setpoint good again after {now_s - self.bad_since_s:.2f} s ({self.problem})",
                )
            )
            self.bad_since_s = None
        sp, yaw = candidate
        if sp[2] > room.top_m:
            if not self.clamping:
                self.clamping = True
                notes.append(
                    Note(
                        EventLevel.WARNING,
                        f"setpoint z {sp[2]:.3f} m clamped to {room.top_m:.3f} m "
                        "(ceiling_height_m - ascend_setpoint_margin_cm)",
                        {"z_m": float(sp[2]), "top_m": room.top_m},
                    )
                )
            sp = sp.copy()
            sp[2] = room.top_m
        else:
            self.clamping = False
        return sp, yaw

    def bad_for_s(self, now_s: float) -> tuple[str, float] | None:
        """What is wrong and for how long, while setpoints are being held."""
        if self.bad_since_s is None:
            return None
        return self.problem, now_s - self.bad_since_s
