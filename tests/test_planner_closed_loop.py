"""Whole perches in closed loop: the pure planner flying the kinematic point drone to PERCHED.

The drone follows position setpoints with a first-order lag; the estimate is computed from
geometry, either ideal (already predicted to now) or realistic (the error at capture time, with
noise and dropped frames, so the planner acts on a delayed, noisy signal).
"""

from __future__ import annotations

import numpy as np
import pytest
from planner_kit import DelayedNoisyWorld, World, fly

from groundstation import records
from groundstation.planner import Phase, Planner, PlannerSettings
from groundstation.vocabulary import PAPER_PHASES


def position_runs(commands) -> list[np.ndarray]:
    """Contiguous runs of position setpoints (interrupted by attitude/land/stop commands)."""
    runs, current = [], []
    for c in commands:
        if isinstance(c, records.PositionSetpoint):
            current.append((c.x_m, c.y_m, c.z_m))
        elif current:
            runs.append(np.array(current))
            current = []
    if current:
        runs.append(np.array(current))
    return runs


START_CASES = [
    # start position (m), start yaw, target yaw
    ((0.0, 0.0, 0.0), 0.0, 0.0),
    ((0.3, -0.2, 0.0), 150.0, -120.0),
    ((-0.25, 0.3, 0.0), -90.0, 45.0),
    ((0.1, 0.1, 0.0), 179.0, -179.0),
]


@pytest.mark.parametrize("start, yaw, target_yaw", START_CASES)
def test_whole_perch_with_setpoint_lag_reaches_perched(start, yaw, target_yaw):
    s = PlannerSettings()
    world = World(pos_m=np.array(start, float), yaw_deg=yaw, target_yaw_deg=target_yaw, tau_s=0.25)
    planner = Planner(s)
    fly(world, planner, 120.0)
    changes = [e for e in planner.drain_events() if isinstance(e, records.PhaseChange)]
    assert planner.outcome == "perched" and planner.attempt == 1
    assert [c.phase for c in changes] == [p.value for p in PAPER_PHASES] + ["perched"]
    assert world.attached and not world.motors_on
    assert world.horizontal_miss_m() <= s.perch_gate_cm / 100 + 0.005
    assert world.now_s < 40.0
    speed_mps = max(s.approach_speed_mps, s.approach_climb_speed_mps, s.align_speed_mps)
    for run in position_runs(world.commands):  # setpoints never jump
        if len(run) > 1:
            assert np.max(np.linalg.norm(np.diff(run, axis=0), axis=1)) <= (
                speed_mps * np.sqrt(2) / s.rate_hz + 1e-9
            )


def test_failed_attachment_retries_and_perches():
    world = World(pos_m=np.array([0.1, -0.1, 0.0]), tau_s=0.25, magnet_works=[False, True])
    planner = Planner(PlannerSettings())
    fly(world, planner, 120.0)
    phases = [e.phase for e in planner.drain_events() if isinstance(e, records.PhaseChange)]
    assert planner.outcome == "perched" and planner.attempt == 2 and world.contacts == 2
    i = phases.index("completion")
    assert phases[i + 1 : i + 6] == [
        "pose_estimation",
        "alignment",
        "ascend",
        "perch_execution",
        "completion",
    ]


@pytest.mark.parametrize("seed", range(6))
def test_whole_perch_on_a_delayed_noisy_estimate(seed):
    """0.3 cm / 0.5 deg noise, 80 ms old frames, 20% of frames lost, 0.3 s lag."""
    rng = np.random.default_rng(100 + seed)
    world = DelayedNoisyWorld(
        seed=seed,
        noise_cm=0.3,
        noise_deg=0.5,
        drop_rate=0.2,
        estimate_age_s=0.08,
        tau_s=0.3,
        pos_m=np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 0.0]),
        yaw_deg=float(rng.uniform(-180, 180)),
        target_yaw_deg=float(rng.uniform(-180, 180)),
    )
    planner = Planner(PlannerSettings())
    fly(world, planner, 120.0)
    assert planner.outcome == "perched", planner.reason
    assert world.horizontal_miss_m() <= 0.02
    assert planner.phase is Phase.PERCHED


def _wind_world() -> DelayedNoisyWorld:
    return DelayedNoisyWorld(
        seed=3,
        noise_cm=0.2,
        noise_deg=0.3,
        drop_rate=0.0,
        estimate_age_s=0.05,
        tau_s=0.3,
        wind_drift_mps=(0.05, 0.0),
        pos_m=np.array([0.2, 0.1, 0.0]),
    )


def test_integral_action_removes_the_steady_wind_offset():
    """A steady 5 cm/s drift against a lagging position loop leaves the drone ~1.5 cm short of
    its setpoint; the planner's integral on the visual error removes it."""
    world = _wind_world()
    planner = Planner(PlannerSettings(align_integral_gain_per_s=0.3))
    fly(world, planner, 120.0)
    assert planner.outcome == "perched"
    assert world.horizontal_miss_m() * 100 <= 0.7


def test_without_integral_the_wind_offset_keeps_the_perch_gate_shut():
    """Without the integral the drone settles 1-2 cm off in the same wind; the (low-passed)
    horizontal error then never meets the 1 cm perch gate, so it waits under the surface,
    centring, instead of pushing off target."""
    world = _wind_world()
    planner = Planner(PlannerSettings(align_integral_gain_per_s=0.0))
    fly(world, planner, 40.0)
    assert planner.phase is Phase.ASCEND, planner.reason
    assert 1.0 <= world.horizontal_miss_m() * 100 <= 2.0


@pytest.mark.parametrize("seed", [1, 3])
def test_low_passed_target_keeps_noisy_far_estimates_from_resetting_the_gates(seed):
    """1.2 cm of frame noise (a 150 mm marker at ~1 m with a noisy sensor) is the size of the
    alignment gate: acting on each frame, the gates keep resetting and the perch drags on with
    re-alignments; the low-passed target position in W passes them once and perches sooner."""

    def perch(tau_s: float):
        world = DelayedNoisyWorld(
            seed=seed,
            noise_cm=1.2,
            noise_deg=0.5,
            drop_rate=0.3,
            estimate_age_s=0.1,
            tau_s=0.3,
            pos_m=np.array([0.2, -0.1, 0.0]),
        )
        planner = Planner(PlannerSettings(target_filter_tau_s=tau_s))
        fly(world, planner, 120.0)
        changes = [e for e in planner.drain_events() if isinstance(e, records.PhaseChange)]
        alignments = sum(c.phase == Phase.ALIGNMENT.value for c in changes)
        return planner, world, alignments

    filtered, world, filtered_alignments = perch(0.3)
    _raw, raw_world, raw_alignments = perch(0.0)
    assert filtered.outcome == "perched", filtered.reason
    assert world.horizontal_miss_m() <= 0.02
    assert filtered_alignments < raw_alignments
    assert world.now_s < raw_world.now_s
