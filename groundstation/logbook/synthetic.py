"""A hand-built, seeded perch as a list of records: for the logbook's tests and for trying
``logs``/``plot``/``export`` without flying. Not a simulator: the numbers only look plausible
(an approach, a search, tracking with camera dropouts, alignment, ascent, perch)."""

from __future__ import annotations

import math

import numpy as np

from groundstation.frames import PoseError
from groundstation.records import (
    AttitudeSetpoint,
    BatteryState,
    Command,
    DroneState,
    EstimateRecord,
    Event,
    Frame,
    FrameDetections,
    LinkState,
    MarkerMeasurement,
    PhaseChange,
    PlannerTick,
    PositionSetpoint,
    SimTruth,
    StopMotors,
    SupervisorState,
    TrackState,
    TrackStatus,
)
from groundstation.vocabulary import EventLevel, Phase

PHASES: tuple[tuple[Phase, float], ...] = (
    (Phase.APPROACH, 0.0),
    (Phase.SEARCH, 2.0),
    (Phase.POSE_ESTIMATION, 3.0),
    (Phase.ALIGNMENT, 4.0),
    (Phase.ASCEND, 6.0),
    (Phase.PERCH_EXECUTION, 9.0),
    (Phase.COMPLETION, 9.6),
)


def _phase_at(t_s: float) -> Phase:
    current = PHASES[0][0]
    for name, start in PHASES:
        if t_s >= start:
            current = name
    return current


def _truth_at(t_s: float) -> PoseError:
    """Target relative to the gear: 60 cm below and 20 cm off, converging by t = 9.6 s."""
    k = min(1.0, max(0.0, (t_s - 3.0) / 6.6))
    return PoseError(
        x_cm=20.0 * (1 - k) + 3.0 * math.sin(1.3 * t_s) * (1 - k),
        y_cm=-12.0 * (1 - k) + 2.0 * math.cos(0.9 * t_s) * (1 - k),
        z_cm=60.0 * (1 - k * 0.98) if t_s > 4.0 else 60.0,
        psi_deg=35.0 * (1 - min(1.0, max(0.0, (t_s - 3.0) / 3.0))),
    )


def synthetic_run(
    *,
    seed: int = 0,
    duration_s: float = 10.0,
    camera_rate_hz: float = 30.0,
    planner_rate_hz: float = 50.0,
    telemetry_rate_hz: float = 20.0,
    with_frames: bool = False,
    image_shape: tuple[int, ...] = (48, 64),
    simulated: bool = True,
    t0_s: float = 1000.0,
) -> list[object]:
    """Every record of one run, in publication (time) order."""
    rng = np.random.default_rng(seed)
    timed: list[tuple[float, int, object]] = []
    order = 0

    def add(t: float, record: object) -> None:
        nonlocal order
        timed.append((t, order, record))
        order += 1

    previous: Phase | None = None
    for name, start in PHASES:
        if start <= duration_s:
            add(t0_s + start, PhaseChange(t0_s + start, name, previous, f"entered {name}", 1))
            previous = name
    add(t0_s, Event(t0_s, EventLevel.INFO, "run started", {"seed": seed}))
    add(t0_s + 5.0, Event(t0_s + 5.0, EventLevel.WARNING, "frame burst dropped", {"frames": 12}))

    # Camera, detections and estimates.
    filt: dict[str, np.ndarray | None] = {"large": None, "small": None}
    missed = {"large": 0, "small": 0}
    n_frames = int(duration_s * camera_rate_hz)
    for i in range(1, n_frames + 1):
        t = t0_s + i / camera_rate_hz
        rel = t - t0_s
        truth = _truth_at(rel)
        roll, pitch = float(rng.normal(0, 2)), float(rng.normal(0, 2))
        visible = rel >= 2.5 and not (5.0 <= rel < 5.4)  # a dropout burst like the paper's
        measurements = []
        tracks = {}
        for marker, noise, seen in (
            ("large", 0.8, visible and truth.z_cm > 8.0),
            ("small", 0.3, visible and truth.z_cm < 35.0),
        ):
            raw = None
            if seen and rng.random() > 0.05:
                raw = PoseError.from_array(truth.as_array() + rng.normal(0, noise, 4))
                corners = np.array([[300, 200], [340, 200], [340, 240], [300, 240]], float)
                corners += rng.normal(0, 0.2, (4, 2))
                measurements.append(
                    MarkerMeasurement(
                        marker=marker,
                        dictionary="DICT_4X4_1000" if marker == "large" else "DICT_ARUCO_ORIGINAL",
                        id=997 if marker == "large" else 5,
                        corners_px=corners,
                        rvec=rng.normal(0, 0.05, 3),
                        tvec_m=np.array([0.01, -0.02, truth.z_cm / 100.0]),
                        reprojection_error_px=float(abs(rng.normal(0.3, 0.1))),
                        error=raw,
                        vision_tilt_deg=float(abs(rng.normal(0, 1.5))),
                        capture_time_s=t,
                    )
                )
            if raw is not None:
                missed[marker] = 0
                prev = filt[marker]
                filt[marker] = raw.as_array() if prev is None else 0.6 * prev + 0.4 * raw.as_array()
                status = TrackStatus.MEASURED
            elif filt[marker] is not None and missed[marker] < 8:
                missed[marker] += 1
                status = TrackStatus.COASTING
            else:
                filt[marker] = None
                status = TrackStatus.LOST
            f = filt[marker]
            tracks[marker] = TrackState(
                marker=marker,
                status=status,
                raw=raw,
                filtered=PoseError.from_array(f) if f is not None else None,
                missed_frames=missed[marker],
                rejected=0,
            )
        large, small = tracks["large"].filtered, tracks["small"].filtered
        if large is not None and small is not None:
            stage = 2
            merged = PoseError.from_array(0.3 * large.as_array() + 0.7 * small.as_array())
        elif large is not None:
            stage, merged = 1, large
        elif small is not None:
            stage, merged = 3, small
        else:
            stage, merged = None, None
        if with_frames:
            image = rng.integers(0, 256, image_shape, dtype=np.uint8)
            add(
                t,
                Frame(
                    image=image,
                    capture_time_s=t,
                    index=i,
                    source="synthetic",
                    truth=truth if simulated else None,
                ),
            )
        add(
            t + 0.004,
            FrameDetections(
                frame_index=i,
                capture_time_s=t,
                measurements=tuple(measurements),
                processing_time_s=0.004,
                truth=truth if simulated else None,
                roll_deg=roll,
                pitch_deg=pitch,
            ),
        )
        add(
            t + 0.005,
            EstimateRecord(
                frame_index=i,
                capture_time_s=t,
                stage=stage,
                tracks=tracks,
                merged=merged,
                truth=truth if simulated else None,
            ),
        )

    # Planner ticks with setpoints.
    for k in range(int(duration_s * planner_rate_hz)):
        rel = k / planner_rate_hz
        t = t0_s + rel
        phase = _phase_at(rel)
        start = dict(PHASES)[phase]
        if phase == "completion" and rel > 9.9:
            command: Command = StopMotors()
        elif phase in ("perch_execution", "completion"):
            command = AttitudeSetpoint(0.0, 0.0, 0.0, 52000)
        else:
            command = PositionSetpoint(0.2 * rel / 10, -0.1 * rel / 10, 1.2 + 0.05 * rel, 0.0)
        add(
            t,
            PlannerTick(
                time_s=t,
                phase=phase,
                time_in_phase_s=rel - start,
                attempt=1,
                command=command,
                error=_truth_at(rel) if rel >= 3.0 else None,
                estimate_age_s=0.02 if rel >= 3.0 else None,
            ),
        )

    # Telemetry and truth.
    for k in range(int(duration_s * telemetry_rate_hz)):
        rel = k / telemetry_rate_hz
        t = t0_s + rel
        e = _truth_at(rel)
        x, y, z = -e.x_cm / 100.0, -e.y_cm / 100.0, 1.965 - e.z_cm / 100.0
        add(
            t,
            DroneState(
                t,
                x,
                y,
                z,
                0.0,
                0.0,
                0.05,
                float(rng.normal(0, 1)),
                float(rng.normal(0, 1)),
                e.psi_deg,
            ),
        )
        add(t, BatteryState(t, 4.1 - 0.03 * rel, "battery", False))
        add(t, SupervisorState(t, True, True, False, True, rel > 0.5, False, False, False))
        add(t, LinkState(t, True, 98.0 - rng.random(), -60.0, 12.0, 50.0, 0.01))
        if simulated:
            add(t, SimTruth(t, x, y, z, 0.0, 0.0, e.psi_deg, e, attached=rel > 9.8, crashed=False))
    timed.sort(key=lambda item: (item[0], item[1]))
    return [record for _, _, record in timed]
