"""Simulator fidelity: step responses and failure-mode figures to compare with firmware logs.

Flies the simulated Crazyflie (``SimWorld`` stepped synchronously, estimate noise off) through
fixed command sequences and prints, per scenario, the step metrics a flight log gives too:

- ``hover``: hover thrust command, thrust/weight at the 65535 clamp (derived) and at full PWM
  on the battery of the moment;
- ``x_step`` (0.3 m), ``z_step_up`` / ``z_step_down`` (0.3 m), ``yaw_step`` (90 deg),
  ``attitude_step`` (10 deg roll, z-distance setpoint), ``near_ceiling_*`` (from a 15 cm gear
  gap to 8, 6 and 4 cm: the ceiling effect pulls harder as the gap closes):
  rise time 10-90 %, overshoot %, settling time (2 % band), end error, peak tilt;
- ``ascent_*``: a planner-like climb (z setpoint ramped at 0.08 or 0.15 m/s from a 30 cm gear
  gap to 8 or 5 cm, then held): closest gear gap, ceiling contact time;
- ``climb_1p5``: a 1.5 m climb step under a 2 m ceiling: time at the thrust clamp, peak height,
  whether and how long the gear touches the ceiling;
- ``watchdog``: setpoints stop at 1 m: height lost during the level-out (0.5 s to 2 s) until
  the motors stop;
- ``outage_1s``: setpoints stop for 1 s and resume: the height dip;
- ``yaw_low_battery``: a 90 deg yaw step at 15 % charge: time the motors are capped and the
  height lost;
- ``perch_push``: RPYT thrust 54000 (``planner.perch_thrust``) from a hold with the gear 8 cm under the ceiling:
  thrust/weight in free air and with the ceiling effect, height change in 0.4 s.

Every scenario starts on the floor, climbs along a 0.25 m/s position ramp and holds 16 s before
its step, so its PIDs start settled, as a real flight's would. The scenarios are written against a small
``Vehicle`` interface; /work/ref (not in the repository) flies the firmware's own compiled
controller through the same code; docs/simulator.md gives both sets of figures.

    python benchmarks/sim_fidelity.py [--json] [--only x_step,z_step_up] [--reference FILE]

The table puts the firmware reference (``sim_fidelity_firmware_reference.json`` next to this
file, or ``--reference FILE``, e.g. figures from your own flight logs) beside each figure.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

REFERENCE = os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "sim_fidelity_firmware_reference.json"
)
SETPOINT_PERIOD_S = 0.02  # 50 Hz, as the ground station streams
SAMPLE_PERIOD_S = 0.01
SETTLE_S = 16.0
TAKEOFF_SPEED_MPS = 0.25
HOVER_Z_M = 1.0
CEILING_M = 2.0
GEAR_M = 0.035
SETTLING_BAND = 0.02
PUSH_GEAR_GAP_M = 0.08  # a gap the position hold keeps (closer ones snap up: see near_ceiling_*)
PUSH_THRUST = 54000  # planner.perch_thrust today
LOW_BATTERY_START = 0.22  # 20 s of take-off and hover drain ~7 %: 15 % left at the step


@dataclass(frozen=True)
class Sample:
    t_s: float
    x: float
    y: float
    z: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    thrust_cmd: float  # the controller's thrust command (0..65535)
    thrust_n: float  # sum of the rotors' free-air thrust
    ceiling_thrust_n: float  # ... with the ceiling effect
    capped: bool  # a motor hit 65535 and all were lowered
    state: str  # supervisor state name
    battery_v: float


class Vehicle(Protocol):
    weight_n: float

    def position(self, x: float, y: float, z: float, yaw_deg: float) -> None: ...
    def zdistance(
        self, roll_deg: float, pitch_deg: float, yaw_rate_dps: float, z: float
    ) -> None: ...
    def rpyt(
        self, roll_deg: float, pitch_legacy_deg: float, yaw_rate_dps: float, thrust: int
    ) -> None: ...
    def advance(self, seconds: float) -> None: ...
    def sample(self) -> Sample: ...


VehicleFactory = Callable[..., Vehicle]


# ---- the simulator as a Vehicle ---------------------------------------------------------


class SimVehicle:
    """A ``SimWorld`` whose controller reads the true state, like the reference's.

    Its ``groundstation`` imports are deferred on purpose: the firmware reference harness
    (outside the repository) imports this module for its scenarios and metrics alone.
    """

    def __init__(self, **settings: Any):
        from groundstation.sim.settings import SimSettings
        from groundstation.sim.world import SimWorld

        base: dict[str, Any] = {
            # The controller flies the true state, as the reference does: the flow-deck
            # estimator without drift or noise is the truth (a mocap world runs a Kalman
            # filter on a biased accelerometer).
            "estimator": "flow",
            "estimate_drift_m_per_sqrt_s": 0.0,
            "estimate_yaw_drift_deg_per_sqrt_s": 0.0,
            "estimate_position_noise_m": 0.0,
            "estimate_velocity_noise_mps": 0.0,
            "estimate_attitude_noise_deg": 0.0,
            "ceiling_height_m": CEILING_M,
            "target_position_m": (5.0, 5.0),  # the magnet is elsewhere: bare ceiling here
        }
        base.update(settings)
        self.world = SimWorld(SimSettings(**base))
        self.weight_n = self.world.drone.weight_n
        self._t0 = self.world.time_s

    def _send(self, port: int, channel: int, data: bytes) -> None:
        self.world.send_crtp(port, channel, data)

    def position(self, x: float, y: float, z: float, yaw_deg: float) -> None:
        from groundstation.sim import protocol as P

        self._send(
            P.Port.COMMANDER_GENERIC, P.GENERIC_CH_SETPOINT, P.encode_position(x, y, z, yaw_deg)
        )

    def zdistance(self, roll_deg: float, pitch_deg: float, yaw_rate_dps: float, z: float) -> None:
        from groundstation.sim import protocol as P

        data = struct.pack("<Bffff", P.GENERIC_ZDISTANCE, roll_deg, pitch_deg, yaw_rate_dps, z)
        self._send(P.Port.COMMANDER_GENERIC, P.GENERIC_CH_SETPOINT, data)

    def rpyt(
        self, roll_deg: float, pitch_legacy_deg: float, yaw_rate_dps: float, thrust: int
    ) -> None:
        from groundstation.sim import protocol as P

        self._send(
            P.Port.COMMANDER, 0, P.encode_rpyt(roll_deg, pitch_legacy_deg, yaw_rate_dps, thrust)
        )

    def advance(self, seconds: float) -> None:
        self.world.advance(seconds)

    def derived(self) -> dict[str, float]:
        a = self.world.drone.airframe
        return {
            "hover_thrust_cmd_derived": a.hover_command,
            "thrust_over_weight_at_clamp": a.thrust_to_weight_at_clamp,
            "thrust_over_weight_full_pwm_now": a.thrust_to_weight_at_voltage(
                self.world.battery.voltage_v
            ),
        }

    def sample(self) -> Sample:
        w = self.world
        b = w.drone.body
        stab = w.firmware.stabilizer
        return Sample(
            t_s=w.time_s - self._t0,
            x=b.x,
            y=b.y,
            z=b.z,
            roll_deg=b.roll_deg,
            pitch_deg=b.pitch_deg,
            yaw_deg=b.yaw_deg,
            thrust_cmd=stab.control.thrust,
            thrust_n=b.thrust_n,
            ceiling_thrust_n=b.thrust_n * b.ceiling_factor,
            capped=stab.power.capped,
            state=w.firmware.supervisor.state.name,
            battery_v=w.battery.voltage_v,
        )


# ---- flying -----------------------------------------------------------------------------


def fly(v: Vehicle, seconds: float, send: Callable[[], None] | None, log: list[Sample]) -> None:
    """Stream ``send`` at 50 Hz (or nothing) for ``seconds``, sampling at 100 Hz."""
    steps = round(seconds / SAMPLE_PERIOD_S)
    per = round(SETPOINT_PERIOD_S / SAMPLE_PERIOD_S)
    for k in range(steps):
        if send is not None and k % per == 0:
            send()
        v.advance(SAMPLE_PERIOD_S)
        log.append(v.sample())


def take_off(v: Vehicle, x: float = 0.0, y: float = 0.0, z: float = HOVER_Z_M, yaw: float = 0.0):
    """Climb along a 0.25 m/s ramp (a position step this long would wind the z integral up
    and pin the drone to the ceiling), then hold ``SETTLE_S`` for the integrals to settle."""
    log: list[Sample] = []
    ramp_s = z / TAKEOFF_SPEED_MPS
    t0 = v.sample().t_s

    def ramp() -> None:
        frac = min(1.0, (v.sample().t_s - t0) / ramp_s)
        v.position(x, y, z * frac, yaw)

    fly(v, ramp_s, ramp, log)
    fly(v, SETTLE_S, lambda: v.position(x, y, z, yaw), log)
    return log


def step_metrics(
    log: list[Sample], key: Callable[[Sample], float], start: float, target: float
) -> dict[str, float | None]:
    """Rise 10-90 %, overshoot %, settling (2 % band), end error, peak tilt of one step."""
    if not log:
        return {}
    t0 = log[0].t_s - SAMPLE_PERIOD_S
    step = target - start
    sign = 1.0 if step >= 0 else -1.0
    rel = [(s.t_s - t0, sign * (key(s) - start) / abs(step)) for s in log]
    t10 = next((t for t, r in rel if r >= 0.1), None)
    t90 = next((t for t, r in rel if r >= 0.9), None)
    peak = max(r for _, r in rel)
    outside = [t for t, r in rel if abs(r - 1.0) > SETTLING_BAND]
    settle = outside[-1] if outside else 0.0
    if outside and outside[-1] >= rel[-1][0] - 1e-9:
        settle = None  # never settled within the window
    return {
        "rise_s": None if t10 is None or t90 is None else t90 - t10,
        "overshoot_pct": max(0.0, 100.0 * (peak - 1.0)),
        "settling_s": settle,
        "end_error": abs(key(log[-1]) - target),
        "peak_tilt_deg": max(_tilt(s) for s in log),
    }


def _tilt(s: Sample) -> float:
    r, p = math.radians(s.roll_deg), math.radians(s.pitch_deg)
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p)))))


def _wrap(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


# ---- scenarios ----------------------------------------------------------------------------


def hover(make: VehicleFactory) -> dict[str, Any]:
    v = make()
    log = take_off(v)
    tail = log[-200:]  # the last 2 s
    cmd = sum(s.thrust_cmd for s in tail) / len(tail)
    thrust = sum(s.thrust_n for s in tail) / len(tail)
    vb = sum(s.battery_v for s in tail) / len(tail)
    out = {
        "hover_thrust_cmd": cmd,
        "hover_thrust_over_weight": thrust / v.weight_n,
        "battery_v": vb,
        "z_end_m": log[-1].z,
    }
    extra = getattr(v, "derived", None)
    if callable(extra):
        out.update(extra())
    return out


def _step(make: VehicleFactory, axis: str, start: dict, goal: dict, window_s: float) -> dict:
    v = make()
    take_off(v, **start)
    log: list[Sample] = []
    fly(v, window_s, lambda: v.position(goal["x"], goal["y"], goal["z"], goal["yaw"]), log)
    key: Callable[[Sample], float] = {
        "x": lambda s: s.x,
        "z": lambda s: s.z,
        "yaw": lambda s: s.yaw_deg,
    }[axis]
    return step_metrics(log, key, start[axis], goal[axis])


def x_step(make: VehicleFactory) -> dict:
    return _step(
        make, "x", {"x": 0.0, "z": 1.0, "yaw": 0.0}, {"x": 0.3, "y": 0.0, "z": 1.0, "yaw": 0.0}, 5.0
    )


def z_step_up(make: VehicleFactory) -> dict:
    return _step(make, "z", {"z": 1.0}, {"x": 0.0, "y": 0.0, "z": 1.3, "yaw": 0.0}, 12.0)


def z_step_down(make: VehicleFactory) -> dict:
    return _step(make, "z", {"z": 1.3}, {"x": 0.0, "y": 0.0, "z": 1.0, "yaw": 0.0}, 12.0)


def yaw_step(make: VehicleFactory) -> dict:
    return _step(make, "yaw", {"yaw": 0.0}, {"x": 0.0, "y": 0.0, "z": 1.0, "yaw": 90.0}, 8.0)


def _near_ceiling(make: VehicleFactory, gap_m: float) -> dict:
    """From a 15 cm gear gap up to ``gap_m``: the ceiling effect pulls harder as it closes."""
    z0 = CEILING_M - GEAR_M - 0.15
    z1 = CEILING_M - GEAR_M - gap_m
    v = make()
    take_off(v, z=z0)
    log: list[Sample] = []
    fly(v, 10.0, lambda: v.position(0.0, 0.0, z1, 0.0), log)
    out = step_metrics(log, lambda s: s.z, z0, z1)
    touching = [s for s in log if s.z + GEAR_M >= CEILING_M - 1e-4]
    out["ceiling_contact_s"] = SAMPLE_PERIOD_S * len(touching)
    out["min_gear_gap_m"] = CEILING_M - GEAR_M - max(s.z for s in log)
    return out


def near_ceiling_8cm(make: VehicleFactory) -> dict:
    return _near_ceiling(make, 0.08)


def near_ceiling_6cm(make: VehicleFactory) -> dict:
    return _near_ceiling(make, 0.06)


def near_ceiling_4cm(make: VehicleFactory) -> dict:
    return _near_ceiling(make, 0.04)


def _ascent(make: VehicleFactory, speed_mps: float, gap_m: float) -> dict:
    """A planner-like climb: the z setpoint ramps at ``speed_mps`` from a 30 cm gear gap to
    ``gap_m``, then holds 4 s. How close does the gear get, and does it touch?"""
    z0 = CEILING_M - GEAR_M - 0.30
    z1 = CEILING_M - GEAR_M - gap_m
    v = make()
    take_off(v, z=z0)
    t0 = v.sample().t_s
    ramp_s = (z1 - z0) / speed_mps
    log: list[Sample] = []

    def climb() -> None:
        frac = min(1.0, (v.sample().t_s - t0) / ramp_s)
        v.position(0.0, 0.0, z0 + (z1 - z0) * frac, 0.0)

    fly(v, ramp_s + 4.0, climb, log)
    return {
        "min_gear_gap_m": CEILING_M - GEAR_M - max(s.z for s in log),
        "ceiling_contact_s": SAMPLE_PERIOD_S
        * sum(1 for s in log if s.z + GEAR_M >= CEILING_M - 1e-4),
        "gear_gap_after_hold_m": CEILING_M - GEAR_M - log[-1].z,
    }


def ascent_0p08_to_8cm(make: VehicleFactory) -> dict:
    return _ascent(make, 0.08, 0.08)


def ascent_0p15_to_8cm(make: VehicleFactory) -> dict:
    return _ascent(make, 0.15, 0.08)


def ascent_0p08_to_5cm(make: VehicleFactory) -> dict:
    return _ascent(make, 0.08, 0.05)


def attitude_step(make: VehicleFactory) -> dict:
    v = make()
    log: list[Sample] = []
    t0 = v.sample().t_s
    ramp_s = HOVER_Z_M / TAKEOFF_SPEED_MPS
    fly(
        v,
        ramp_s,
        lambda: v.zdistance(0.0, 0.0, 0.0, HOVER_Z_M * min(1.0, (v.sample().t_s - t0) / ramp_s)),
        log,
    )
    fly(v, SETTLE_S, lambda: v.zdistance(0.0, 0.0, 0.0, HOVER_Z_M), log)
    log = []
    fly(v, 1.0, lambda: v.zdistance(10.0, 0.0, 0.0, HOVER_Z_M), log)
    return step_metrics(log, lambda s: s.roll_deg, 0.0, 10.0)


def climb_1p5(make: VehicleFactory) -> dict:
    v = make()
    take_off(v, z=0.3)
    log: list[Sample] = []
    z1 = 1.8
    fly(v, 8.0, lambda: v.position(0.0, 0.0, z1, 0.0), log)
    touching = [s for s in log if s.z + GEAR_M >= CEILING_M - 1e-4]
    out = step_metrics(log, lambda s: s.z, 0.3, z1)
    out.update(
        {
            "time_at_clamp_s": SAMPLE_PERIOD_S * sum(1 for s in log if s.thrust_cmd >= 65535 - 1),
            "peak_z_m": max(s.z for s in log),
            "ceiling_contact_s": SAMPLE_PERIOD_S * len(touching),
        }
    )
    return out


def watchdog(make: VehicleFactory) -> dict:
    v = make()
    take_off(v)
    z0 = v.sample().z
    log: list[Sample] = []
    fly(v, 3.0, None, log)
    level_out = next((s for s in log if s.state == "WARNING_LEVEL_OUT"), None)
    stopped = next((s for s in log if s.state in ("EXCEPT_FREE_FALL", "LOCKED")), None)
    out: dict[str, Any] = {
        "level_out_at_s": None
        if level_out is None
        else level_out.t_s - log[0].t_s + SAMPLE_PERIOD_S,
        "motors_off_at_s": None if stopped is None else stopped.t_s - log[0].t_s + SAMPLE_PERIOD_S,
    }
    if level_out is not None and stopped is not None:
        out["sag_before_motors_stop_m"] = level_out.z - stopped.z
        out["sag_from_last_setpoint_m"] = z0 - stopped.z
    out["final_state"] = log[-1].state
    return out


def outage_1s(make: VehicleFactory) -> dict:
    v = make()
    take_off(v)
    z0 = v.sample().z
    log: list[Sample] = []
    fly(v, 1.0, None, log)
    fly(v, 6.0, lambda: v.position(0.0, 0.0, HOVER_Z_M, 0.0), log)
    low = min(log, key=lambda s: s.z)
    return {
        "dip_m": z0 - low.z,
        "lowest_at_s": low.t_s - log[0].t_s + SAMPLE_PERIOD_S,
        "z_end_m": log[-1].z,
        "final_state": log[-1].state,
    }


def yaw_low_battery(make: VehicleFactory) -> dict:
    v = make(battery_start_fraction=LOW_BATTERY_START)  # ~15 % left when the step comes
    take_off(v)
    z0 = v.sample().z
    v_step = v.sample().battery_v
    log: list[Sample] = []
    fly(v, 3.0, lambda: v.position(0.0, 0.0, HOVER_Z_M, 90.0), log)
    out = step_metrics(log, lambda s: s.yaw_deg, 0.0, 90.0)
    out.update(
        {
            "capped_s": SAMPLE_PERIOD_S * sum(1 for s in log if s.capped),
            "height_loss_m": z0 - min(s.z for s in log),
            "battery_v_at_step": v_step,
            "battery_v_min": min(s.battery_v for s in log),
        }
    )
    return out


def perch_push(make: VehicleFactory) -> dict:
    v = make()
    z_hold = CEILING_M - GEAR_M - PUSH_GEAR_GAP_M
    take_off(v, z=z_hold)
    z0 = v.sample().z
    log: list[Sample] = []
    first = [True]

    def push() -> None:
        if first[0]:  # the RPYT thrust lock opens on a zero packet: the radio sends one
            first[0] = False  # back to back with the first attitude setpoint
            v.rpyt(0.0, 0.0, 0.0, 0)
        v.rpyt(0.0, 0.0, 0.0, PUSH_THRUST)

    fly(v, 0.4, push, log)
    tail = log[len(log) // 4 :]  # after the rotors have followed the command
    return {
        "push_thrust_over_weight": sum(s.thrust_n for s in tail) / len(tail) / v.weight_n,
        "push_thrust_over_weight_ceiling": sum(s.ceiling_thrust_n for s in tail)
        / len(tail)
        / v.weight_n,
        "dz_0p4s_m": log[-1].z - z0,
    }


SCENARIOS: dict[str, Callable[[VehicleFactory], dict]] = {
    "hover": hover,
    "x_step": x_step,
    "z_step_up": z_step_up,
    "z_step_down": z_step_down,
    "yaw_step": yaw_step,
    "attitude_step": attitude_step,
    "near_ceiling_8cm": near_ceiling_8cm,
    "near_ceiling_6cm": near_ceiling_6cm,
    "near_ceiling_4cm": near_ceiling_4cm,
    "ascent_0p08_to_8cm": ascent_0p08_to_8cm,
    "ascent_0p15_to_8cm": ascent_0p15_to_8cm,
    "ascent_0p08_to_5cm": ascent_0p08_to_5cm,
    "climb_1p5": climb_1p5,
    "watchdog": watchdog,
    "outage_1s": outage_1s,
    "yaw_low_battery": yaw_low_battery,
    "perch_push": perch_push,
}


def run(make: VehicleFactory, only: list[str] | None = None) -> dict[str, dict]:
    return {name: fn(make) for name, fn in SCENARIOS.items() if not only or name in only}


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--only", default="", help="comma-separated scenario names")
    ap.add_argument("--reference", default=REFERENCE, help="figures to print alongside")
    args = ap.parse_args(argv)
    only = [s for s in args.only.split(",") if s] or None
    unknown = [s for s in only or [] if s not in SCENARIOS]
    if unknown:
        ap.error(f"unknown scenario(s) {unknown}; choose from {sorted(SCENARIOS)}")
    reference: dict[str, dict] = {}
    if args.reference and os.path.exists(args.reference):
        with open(args.reference, encoding="utf-8") as f:
            reference = json.load(f).get("results", {})
    t0 = time.perf_counter()
    results = run(SimVehicle, only)
    meta = {
        "wall_s": time.perf_counter() - t0,
        "loadavg": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "settling_band": SETTLING_BAND,
    }
    if args.json:
        json.dump({"meta": meta, "results": results}, sys.stdout, indent=2)
        print()
        return 0
    print(f"  {'scenario / metric':52s} {'simulator':>11s} {'reference':>11s}")
    for name, metrics in results.items():
        print(f"{name}")
        ref = reference.get(name, {})
        for key, value in metrics.items():
            print(f"  {key:50s} {_fmt(value):>11s} {_fmt(ref.get(key)):>11s}")
    la = meta["loadavg"]
    print(f"wall {meta['wall_s']:.1f} s, load average {la}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
    raise SystemExit(main())
