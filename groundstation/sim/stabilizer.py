"""The firmware's stabilizer loop: supervisor, setpoint override, controller, motors.

Written from the order of ``stabilizerTask`` in the Crazyflie firmware's ``stabilizer.c``
(release 2026.08); no code copied. The firmware ticks at 1 kHz; the simulator's physics step
(2 ms by default) covers whole ticks, and everything that runs at a lower rate runs on its own
ticks: the attitude and rate PIDs on even ticks (500 Hz), the position and velocity PIDs every
tenth (100 Hz), the supervisor every fortieth (25 Hz). Per tick, as onboard:

1. can the drone fly (supervisor state *before* this tick's update)? If not, the controller
   gets a null setpoint whatever the commander holds;
2. the supervisor updates its conditions (setpoint age, motors, accelerometer) at 25 Hz;
3. it overrides the setpoint: a level-out keeps only z (roll/pitch 0, yaw rate 0), any
   not-allowed state gives a null setpoint;
4. the PID controller runs (``sim/controller.py``);
5. if the supervisor allows the motors: mixer, battery compensation and cap
   (``sim/power.py``); otherwise the motors stop.
"""

from __future__ import annotations

from groundstation.sim.controller import MAIN_LOOP_HZ, PidController
from groundstation.sim.drone import ControlOutput, ControlTarget, DroneModel, Estimate, Mode
from groundstation.sim.power import ControlCommand, PowerDistribution
from groundstation.sim.settings import SimSettings
from groundstation.sim.supervisor import RATE_HZ as SUPERVISOR_HZ
from groundstation.sim.supervisor import State, Supervisor
from groundstation.sim.toc import LogVar, ParamVar

TICK_S = 1.0 / MAIN_LOOP_HZ
_SUPERVISOR_TICKS = MAIN_LOOP_HZ // SUPERVISOR_HZ
_NEVER_S = 1e9  # the age of a setpoint that was never given


class Stabilizer:
    """One drone's stabilizer loop. ``step`` runs the ticks of one physics step."""

    def __init__(self, settings: SimSettings, supervisor: Supervisor, drone: DroneModel):
        self.supervisor = supervisor
        self.drone = drone
        self.controller = PidController()
        self.power = PowerDistribution(
            drone.airframe.propeller, compensated=settings.thrust_battery_compensation
        )
        self.tick = 0
        self.target = ControlTarget()  # the setpoint the controller flew (after override)
        self.control = ControlCommand()
        self.output = ControlOutput(0.0, 0.0, 0.0, 0.0)
        self._null = ControlTarget(source="cannot-fly")
        self._level_out_of: ControlTarget | None = None
        self._level_out = self._null

    def boot_hovering(
        self, now_s: float, target: ControlTarget, est: Estimate, battery_v: float
    ) -> None:
        """Start life flying ``target`` in hover (a world that boots in the air): supervisor
        armed and flying, PIDs trimmed for hover, supply-voltage filter settled."""
        sup = self.supervisor
        sup.state, sup.armed = State.FLYING, True
        sup.update(now_s, 0.0, True, (0.0, 0.0, 1.0))
        self.controller.preset_hover(target, est, self.drone.airframe.hover_command)
        self.power.supply_v = battery_v

    def step(
        self,
        now_s: float,
        dt: float,
        setpoint: ControlTarget,
        est: Estimate,
        battery_v: float,
        battery_shutdown: bool = False,
    ) -> list[int]:
        """Run the firmware ticks in ``dt``; returns the PWM ratios for the motors.

        ``battery_shutdown``: the power manager has shut the system down (critical battery);
        the simulator stops the motors through an emergency stop.
        """
        sup, drone, ctl = self.supervisor, self.drone, self.controller
        n = max(1, round(dt / TICK_S))
        gyro = drone.gyro_dps()
        acc = drone.accelerometer_g()
        for _ in range(n):
            self.tick += 1
            tick = self.tick
            can_fly = sup.can_fly
            sp = setpoint if can_fly else self._null_like(setpoint)
            if tick % _SUPERVISOR_TICKS == 0:
                age = now_s - sp.timestamp_s if can_fly else _NEVER_S
                sup.update(now_s, age, drone.body.motors_running, acc)
                if battery_shutdown:
                    sup.request_emergency_stop()
            sp = self._override(sp)
            self.control = ctl.update(sp, est, gyro, acc[2], tick)
            self.target = sp
        self.power.filter_supply(battery_v, n)
        pwm = self.power.run(self.control) if sup.motors_allowed else self.power.stop()
        self.output = ControlOutput(
            ctl.roll_des, -ctl.pitch_des, ctl.yaw_rate_des, self.control.thrust
        )
        return pwm

    def _null_like(self, sp: ControlTarget, source: str = "cannot-fly") -> ControlTarget:
        """A null setpoint (motors off) with ``sp``'s timestamp; reused while nothing changes."""
        cached = self._null
        if cached.timestamp_s != sp.timestamp_s or cached.source != source:
            cached = self._null = ControlTarget(timestamp_s=sp.timestamp_s, source=source)
        return cached

    def _override(self, sp: ControlTarget) -> ControlTarget:
        state = self.supervisor.state
        if state in (State.ARMING, State.READY_TO_FLY, State.LANDED, State.FLYING):
            return sp
        if state == State.WARNING_LEVEL_OUT:
            if self._level_out_of is not sp:  # one levelled copy per commander setpoint
                t = sp.copy()
                t.mode_x = t.mode_y = Mode.DISABLE
                t.mode_roll = t.mode_pitch = Mode.ABS
                t.mode_yaw = Mode.VELOCITY
                t.roll_deg = t.pitch_deg = t.yaw_rate_dps = 0.0
                t.source = "level-out"
                self._level_out_of, self._level_out = sp, t
            return self._level_out
        return self._null_like(sp, source=f"supervisor-{state.name.lower()}")

    # ---- TOC hook ---------------------------------------------------------------------

    def toc_params(self) -> list[ParamVar]:
        """The firmware TOC hook: the controller's, power distribution's and supervisor's."""
        ctl, power, sup = self.controller, self.power, self.supervisor
        return ctl.toc_params() + power.toc_params() + sup.toc_params()

    def toc_log_vars(self) -> list[LogVar]:
        ctl, power, sup = self.controller, self.power, self.supervisor
        return ctl.toc_log_vars() + power.toc_log_vars() + sup.toc_log_vars()
