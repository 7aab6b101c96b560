"""Shared by the whole-dry-run tests (test_pipeline_sim, test_api, tests/faults): the start that
makes a flight short, and the simulator's truth about the motors."""

from __future__ import annotations

from typing import Any

#: Hovering 1.25 m up, a few cm off and turned 30 deg from the target: a flight from here
#: reaches every phase in one short run.
HOVERING_UNDER_TARGET: dict[str, Any] = {
    "sim.start_flying": True,
    "sim.start_position_m": [0.06, -0.04, 1.25],
    "sim.start_yaw_deg": 30.0,
    "planner.approach_position_m": None,
}


def motors_off(world: Any) -> bool:
    """Commanded off by the firmware and spun down (no thrust left)."""
    return bool(world.drone.body.thrust_cmd == 0 and world.drone.body.thrust_n < 0.02)


async def motors_stop(world: Any, within_s: float = 0.3) -> bool:
    """The motors are off within ``within_s`` simulated seconds: the stop reaches the firmware
    one radio hop later, and the rotors spin down with the motor time constant. Once the run
    has stopped the world's physics the rotors no longer move: the firmware's command says."""
    deadline_s = world.clock.now() + within_s
    while not motors_off(world):
        if not world.running:
            return bool(world.drone.body.thrust_cmd == 0)
        if world.clock.now() > deadline_s:
            return False
        await world.clock.sleep(0.01)
    return True
