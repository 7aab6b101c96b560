"""Foxglove's 3-D messages built from logbook lines: shared by the MCAP export and the live view.

Both speak JSON with JSON Schemas titled with Foxglove's schema names, so the 3-D panel shows
them: ``foxglove.FrameTransform`` for the drone (``world`` -> ``drone`` from the state
estimate, ``world`` -> ``drone_truth`` from the simulator) and ``foxglove.PoseInFrame`` for the
target where the drone's estimate puts it (state estimate plus merged error, docs/frames.md)
and where it truly is. Inputs are the JSON shapes of the JSONL lines (``codec.encode``), so a
recorded line and a live record give the same message.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from groundstation.frames import PoseError, error_to_world_offset_m, rpy_to_matrix

WORLD_FRAME = "world"
DRONE_FRAME = "drone"
TRUTH_FRAME = "drone_truth"
TF_TOPIC = "/tf/drone"
TRUTH_TF_TOPIC = "/tf/drone_truth"
TARGET_ESTIMATE_TOPIC = "/target/estimate"
TARGET_TRUTH_TOPIC = "/target/truth"

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VEC3 = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in "xyz"},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in "xyzw"},
}

FRAME_TRANSFORM_SCHEMA = {
    "title": "foxglove.FrameTransform",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC3,
        "rotation": _QUAT,
    },
}
POSE_IN_FRAME_SCHEMA = {
    "title": "foxglove.PoseInFrame",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}},
    },
}


def time_msg(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def quaternion(roll_deg: float, pitch_deg: float, yaw_deg: float) -> dict[str, float]:
    """Unit quaternion of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (docs/frames.md)."""
    r, p, y = (math.radians(a) / 2 for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return {
        "x": sr * cp * cy - cr * sp * sy,
        "y": cr * sp * cy + sr * cp * sy,
        "z": cr * cp * sy - sr * sp * cy,
        "w": cr * cp * cy + sr * sp * sy,
    }


_POSE_KEYS = ("x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg")


def finite_pose(state: dict[str, Any]) -> bool:
    """True when a DroneState/SimTruth line has a finite position and attitude (a logged NaN
    or inf, or a huge value, has no place in a 3-D scene and no rotation)."""
    return all(isinstance(state.get(k), (int, float)) and abs(state[k]) < 1e12 for k in _POSE_KEYS)


def drone_transform(state: dict[str, Any], stamp: dict[str, int], child: str) -> dict[str, Any]:
    """``world`` -> ``child`` from a DroneState or SimTruth line (check ``finite_pose`` first:
    ``math.sin`` of an infinite angle raises)."""
    return {
        "timestamp": stamp,
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": child,
        "translation": {"x": state["x_m"], "y": state["y_m"], "z": state["z_m"]},
        "rotation": quaternion(state["roll_deg"], state["pitch_deg"], state["yaw_deg"]),
    }


def target_pose(
    state: dict[str, Any],
    error: dict[str, Any] | None,
    gear_b_m: Sequence[float],
    stamp: dict[str, int],
) -> dict[str, Any] | None:
    """Where ``error`` (seen from the drone in ``state``) puts the target, in ``world``.

    Target origin = gear contact point + R_WL e (``frames.error_to_world_offset_m``); its x
    axis at the drone's yaw plus e_psi, facing down (z_T = -z_W, as on a ceiling).
    """
    if (
        not error
        or not finite_pose(state)
        or any(
            not isinstance(error.get(k), (int, float)) or not abs(error[k]) < 1e12
            for k in ("x_cm", "y_cm", "z_cm", "psi_deg")
        )
    ):
        return None
    r_wb = rpy_to_matrix(state["roll_deg"], state["pitch_deg"], state["yaw_deg"])
    gear_w = np.array([state["x_m"], state["y_m"], state["z_m"]]) + r_wb @ np.asarray(gear_b_m)
    e = PoseError(error["x_cm"], error["y_cm"], error["z_cm"], error["psi_deg"])
    p = gear_w + error_to_world_offset_m(e, state["yaw_deg"])
    return {
        "timestamp": stamp,
        "frame_id": WORLD_FRAME,
        "pose": {
            "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
            # z_T points down: roll by 180 deg about x_T after the yaw.
            "orientation": quaternion(180.0, 0.0, state["yaw_deg"] + error["psi_deg"]),
        },
    }
