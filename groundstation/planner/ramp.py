"""Rate-limited setpoints: the commanded point moves toward its goal at a bounded speed.

The planner never makes a setpoint jump; it moves a goal (a world point) and the streamed
setpoint follows it at the phase's speed limit, horizontal and vertical limited separately.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from groundstation.frames import wrap_deg

#: A point in W (x, y, z metres): the setpoint and goal type of the whole planner.
Vec3 = npt.NDArray[np.float64]


def step_toward(current_m: Vec3, goal_m: Vec3, max_xy_m: float, max_z_m: float) -> Vec3:
    """One step of ``current`` toward ``goal``: at most ``max_xy_m`` across, ``max_z_m`` up/down."""
    out: Vec3 = np.array(current_m, dtype=float)
    d_xy = np.asarray(goal_m[:2], float) - out[:2]
    dist_xy = float(math.hypot(d_xy[0], d_xy[1]))
    if dist_xy <= max_xy_m:
        out[:2] = goal_m[:2]
    else:
        out[:2] += d_xy * (max_xy_m / dist_xy)
    d_z = float(goal_m[2]) - out[2]
    out[2] = float(goal_m[2]) if abs(d_z) <= max_z_m else out[2] + math.copysign(max_z_m, d_z)
    return out


def step_yaw_toward(current_deg: float, goal_deg: float, max_step_deg: float) -> float:
    """One step of a heading toward another along the shorter way round."""
    d = wrap_deg(goal_deg - current_deg)
    if abs(d) <= max_step_deg:
        return wrap_deg(goal_deg)
    return wrap_deg(current_deg + math.copysign(max_step_deg, d))


def at_goal(current_m: Vec3, goal_m: Vec3, eps_m: float = 1e-9) -> bool:
    return bool(np.all(np.abs(np.asarray(current_m) - np.asarray(goal_m)) <= eps_m))
