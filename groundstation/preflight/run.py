"""The preflight put together: profile, calibration, then camera and drone side by side.

Parts come from the composition layer (perception, radio, the simulated world and camera for a
``sim://`` URI); the camera and the drone are checked concurrently, each row bounded, so the
whole check takes about the longest window (the 5 s drift watch) plus the connect.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from pathlib import Path

from groundstation.assembly import build_perception, build_radio, build_sim_camera
from groundstation.assembly.mocap import build_mocap, sim_profile_for_mocap
from groundstation.assembly.simulation import forget_world, is_sim_uri, reach_world
from groundstation.clock import Clock, MonotonicClock, ScaledClock
from groundstation.errors import GroundStationError
from groundstation.preflight.camera import CAMERA_ROWS, camera_rows
from groundstation.preflight.drone import DRONE_ROWS, drone_rows, radio_row
from groundstation.preflight.mocap import beside_mocap
from groundstation.preflight.report import CheckRow, PreflightReport
from groundstation.profile import PROFILES_DIR, Profile, ProfileError, load_with_overrides
from groundstation.sim.world import SimWorld
from groundstation.video.capture import open_source
from groundstation.video.source import FrameSource, FrameSourceError
from groundstation.vision.calibration import CalibrationError, CameraCalibration, load_calibration
from groundstation.vocabulary import CheckStatus


@dataclass(frozen=True)
class PreflightOptions:
    """Windows in clock seconds (a simulator's scaled clock shortens them on the wall)."""

    camera_window_s: float = 2.0
    link_window_s: float = 1.0
    drift_window_s: float = 5.0
    #: Wall seconds any one row may wait for hardware beyond its window (connect included).
    row_timeout_s: float = 8.0
    seed: int | None = None


async def run_preflight(
    profile_path: Path | str | None,
    *,
    uri: str | None = None,
    assignments: tuple[str, ...] = (),
    options: PreflightOptions | None = None,
) -> PreflightReport:
    options = options or PreflightOptions()
    started = time.monotonic()
    try:
        profile = load_with_overrides(profile_path, assignments=assignments)
    except ProfileError as exc:
        report = PreflightReport(uri, str(profile_path) if profile_path else None)
        detail = "; ".join(exc.problems) or str(exc)
        report.rows.append(CheckRow("profile", CheckStatus.FAIL, "invalid", detail))
        for name in ("calibration", *CAMERA_ROWS, "radio", *DRONE_ROWS):
            report.rows.append(CheckRow.skipped(name, "no profile"))
        return report
    uri = uri or profile.radio.uri
    report = PreflightReport(uri, profile.name)
    where = "shipped" if profile.base_dir == PROFILES_DIR else str(profile.base_dir)
    value = f"{profile.name}: valid ({where})"
    report.rows.append(CheckRow("profile", CheckStatus.PASS, value, "", _since(started)))
    calibration = _calibration_row(profile, report)
    simulate = is_sim_uri(uri)
    clock: Clock = _clock(profile) if simulate else MonotonicClock()
    world: SimWorld | None = None
    owned = False
    try:
        no_world = ""
        seed = None
        if simulate:
            profile = sim_profile_for_mocap(profile)
            seed = profile.sim.seed if options.seed is None else options.seed
            try:
                world, uri, owned = reach_world(uri, profile, clock, seed)
            except GroundStationError as exc:
                no_world = str(exc)
            else:
                clock = world.clock
                world.start()
        source, unavailable = _camera(profile, clock, world, calibration)
        unavailable = no_world or unavailable
        perception = build_perception(profile, calibration) if calibration else None
        if perception is not None:
            await asyncio.to_thread(perception.warm_up)  # compile before any timed window
        radio_check = (
            CheckRow("radio", CheckStatus.FAIL, "no simulated world", no_world)
            if no_world
            else await radio_row(uri)
        )
        settings = profile.radio.model_copy(
            update={
                "connect_timeout_s": min(profile.radio.connect_timeout_s, options.row_timeout_s)
            }
        )
        radio = build_radio(profile.model_copy(update={"radio": settings}), uri, clock)
        markers = tuple(m.name for m in profile.target.markers)
        camera_task = camera_rows(
            source,
            clock,
            perception,
            calibration,
            rate_hz=profile.camera.frame_rate_hz,
            window_s=options.camera_window_s,
            open_timeout_s=options.row_timeout_s,
            marker_names=markers,
            unavailable=unavailable,
        )
        mocap_row = None
        if radio_check.status is CheckStatus.FAIL:
            cam = await camera_task
            drone = [CheckRow.skipped(n, "no radio") for n in DRONE_ROWS]
            if profile.mocap.system != "none":
                mocap_row = CheckRow.skipped("motion capture", "no radio")
        else:
            try:  # motion capture, when configured, feeds the drone while its rows measure
                bridge = build_mocap(profile, radio.extpos, clock, world, seed)
            except GroundStationError as exc:
                bridge = None
                mocap_row = CheckRow("motion capture", CheckStatus.FAIL, "cannot use", str(exc))
            (cam, drone), measured = await beside_mocap(
                bridge,
                asyncio.gather(
                    camera_task,
                    drone_rows(
                        radio,
                        link_window_s=options.link_window_s,
                        drift_window_s=options.drift_window_s,
                        row_timeout_s=options.row_timeout_s,
                    ),
                ),
                options.row_timeout_s,
            )
            mocap_row = mocap_row or measured
        report.rows += [*cam, radio_check, *drone]
        if mocap_row is not None:
            report.rows.append(mocap_row)
    finally:
        if world is not None:
            world.stop()
            if owned:
                forget_world(world)
    return report


def _since(start_s: float) -> float:
    return time.monotonic() - start_s


def _clock(profile: Profile) -> Clock:
    scale = profile.sim.time_scale
    return MonotonicClock() if scale == 1.0 else ScaledClock(scale)


def _calibration_row(profile: Profile, report: PreflightReport) -> CameraCalibration | None:
    path = profile.calibration_path
    try:
        calibration = load_calibration(path)
    except (CalibrationError, OSError) as exc:
        report.rows.append(
            CheckRow(
                "calibration",
                CheckStatus.FAIL,
                f"cannot use {path.name}",
                f"{exc} (groundstation calibrate writes one)",
            )
        )
        return None
    value = f"{path.name}: {calibration.width_px}x{calibration.height_px} px, {calibration.model}"
    report.rows.append(CheckRow("calibration", CheckStatus.PASS, value))
    return calibration


def _camera(
    profile: Profile,
    clock: Clock,
    world: SimWorld | None,
    calibration: CameraCalibration | None,
) -> tuple[FrameSource | None, str]:
    """The profile's camera: the simulated one inside a simulated world, else camera.source."""
    spec = profile.camera.source.strip()
    if spec == "sim":
        if world is None:
            return None, (
                "camera.source = 'sim' is the simulator's camera: set camera.source to your "
                "camera (a device index, a /dev/video path), e.g. --set camera.source=0"
            )
        if calibration is None:
            return None, "the simulated camera renders through the calibration, which failed"
        return build_sim_camera(world, profile, calibration), ""
    try:
        return open_source(spec, clock), ""
    except FrameSourceError as exc:
        return None, str(exc)
