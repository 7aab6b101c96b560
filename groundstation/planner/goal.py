"""The streamed setpoint and the goal it follows (W, metres and degrees), as one object.

Every position phase moves a goal; the setpoint follows it at the phase's speed limits
(``ramp.py``), so it never jumps. Phases hand both to each other: a phase freezes the goal
where the setpoint is, a retry after the attitude-controlled push restarts the setpoint at the
drone. ``None`` as the setpoint means position control is off (push, landing, terminal).
"""

from __future__ import annotations

import numpy as np

from groundstation import records
from groundstation.planner.ramp import Vec3, at_goal, step_toward, step_yaw_toward


class SetpointRamp:
    __slots__ = (
        "frozen_for_loss",
        "goal",
        "goal_yaw_deg",
        "sp",
        "sp_yaw_deg",
        "speed_xy_mps",
        "speed_z_mps",
        "yaw_rate_dps",
    )

    def __init__(self, speed_mps: float, yaw_rate_dps: float) -> None:
        self.sp: Vec3 | None = None
        self.sp_yaw_deg = 0.0
        self.goal: Vec3 = np.zeros(3)
        self.goal_yaw_deg = 0.0
        self.speed_xy_mps = speed_mps
        self.speed_z_mps = speed_mps
        self.yaw_rate_dps = yaw_rate_dps
        #: The goal was frozen because the target was lost (once per loss; tracking clears it).
        self.frozen_for_loss = False

    def restart_at(self, d: records.DroneState) -> None:
        self.sp = np.array([d.x_m, d.y_m, d.z_m])
        self.sp_yaw_deg = d.yaw_deg

    def ensure_position_mode(self, d: records.DroneState | None) -> None:
        """Coming back from attitude control: the setpoint restarts where the drone is."""
        if self.sp is None:
            if d is not None:
                self.restart_at(d)
            else:
                self.sp = self.goal.copy()

    def release(self) -> None:
        """Position control ends (push, landing, terminal)."""
        self.sp = None

    def set_speeds(self, xy_mps: float, z_mps: float) -> None:
        self.speed_xy_mps, self.speed_z_mps = xy_mps, z_mps

    def freeze(self) -> None:
        """The goal becomes the setpoint: it stops moving (the drone closes any lag)."""
        if self.sp is not None:
            self.goal = self.sp.copy()
            self.goal_yaw_deg = self.sp_yaw_deg

    def stop_here(self) -> None:
        """Stop moving the setpoint (the climb stops; a lagging drone still closes the at most
        ``ascend_max_lead_m`` to it, which never aims the gear closer to the surface than
        ``ascend_setpoint_margin_cm``). Freezing at the drone's height instead was tried: in
        gusts that throw the error in and out of the gate, it undid every climb and the perch
        time ran out (6/20 perched against 20/20 in benchmarks/planner_kinematic.py "hard")."""
        self.freeze()
        self.frozen_for_loss = True

    def hover_at(self, point_m: tuple[float, float, float]) -> None:
        """A new hover point at the current setpoint heading (the retry point)."""
        self.goal = np.array(point_m, dtype=float)
        self.goal_yaw_deg = self.sp_yaw_deg

    def at_goal(self) -> bool:
        return self.sp is not None and at_goal(self.sp, self.goal)

    def candidate(self, dt_s: float) -> tuple[Vec3, float]:
        """This tick's setpoint, one rate-limited step toward the goal (not yet accepted)."""
        assert self.sp is not None  # callers check position mode first
        sp = step_toward(self.sp, self.goal, self.speed_xy_mps * dt_s, self.speed_z_mps * dt_s)
        yaw = step_yaw_toward(self.sp_yaw_deg, self.goal_yaw_deg, self.yaw_rate_dps * dt_s)
        return sp, yaw

    def accept(self, sp: Vec3, yaw_deg: float) -> records.PositionSetpoint:
        self.sp, self.sp_yaw_deg = sp, yaw_deg
        return records.PositionSetpoint(float(sp[0]), float(sp[1]), float(sp[2]), float(yaw_deg))
