"""The airframe the simulator flies: mass, inertia, propellers, motors, and what follows.

The airframe is described by what one can weigh and look up (``SimSettings``: mass, propeller
type, arm length, motor lag); everything else is derived here, never assumed: the inertia
(a bare Crazyflie's plus the payload as a point mass above the centre), the thrust a command
means under battery compensation, the hover command, and the thrust/weight ratio at the
firmware's 65535 clamp and at what the battery can actually deliver.
"""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.sim.power import N_MOTORS, PROPELLERS, UINT16_MAX, Propeller
from groundstation.sim.settings import SimSettings

G_MPS2 = 9.81


@dataclass(frozen=True)
class Airframe:
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    arm_length_m: float
    propeller: Propeller
    motor_time_constant_s: float

    @classmethod
    def from_settings(cls, s: SimSettings) -> Airframe:
        ix, iy, iz = s.bare_inertia_kg_m2
        payload = max(s.mass_kg - s.bare_mass_kg, 0.0)
        h2 = s.payload_height_m**2
        return cls(
            mass_kg=s.mass_kg,
            inertia_kg_m2=(ix + payload * h2, iy + payload * h2, iz),
            arm_length_m=s.arm_length_m,
            propeller=PROPELLERS[s.propellers],
            motor_time_constant_s=s.motor_time_constant_s,
        )

    @property
    def weight_n(self) -> float:
        return self.mass_kg * G_MPS2

    def thrust_of_command_n(self, command: float) -> float:
        """Total thrust (N) a compensated thrust command gives, motors unsaturated."""
        return N_MOTORS * command / UINT16_MAX * self.propeller.thrust_max_n

    @property
    def hover_command(self) -> float:
        """The thrust command that holds the weight in free air (battery compensated)."""
        return self.weight_n / N_MOTORS / self.propeller.thrust_max_n * UINT16_MAX

    @property
    def thrust_to_weight_at_clamp(self) -> float:
        """Thrust/weight at the 65535 command (the most the compensation asks for)."""
        return N_MOTORS * self.propeller.thrust_max_n / self.weight_n

    def thrust_to_weight_at_voltage(self, battery_v: float) -> float:
        """Thrust/weight with every motor at full PWM on a battery at ``battery_v``."""
        return N_MOTORS * self.propeller.thrust_n(battery_v) / self.weight_n

    def command_for_thrust_to_weight(self, ratio: float) -> float:
        """The thrust command that gives ``ratio`` x weight (e.g. a perch push)."""
        return ratio * self.hover_command
