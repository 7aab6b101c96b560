"""Composition for recorded runs: a run's own profile, and replay with stages built from a
profile exactly as for a flight (the logbook receives the stages, it never builds them)."""

from __future__ import annotations

from collections.abc import Callable, Iterable

from groundstation.assembly.parts import build_estimator, build_perception
from groundstation.logbook import layout
from groundstation.logbook.reader import ContainmentError, RunLog
from groundstation.logbook.replay import ReplayError, ReplayReport, replay_run
from groundstation.profile import Profile, ProfileError, load_profile
from groundstation.records import EstimateRecord, Frame, FrameDetections


def run_profile(run: RunLog) -> Profile:
    """The profile ``run`` flew with (its copy in the run folder); ProfileError if unusable."""
    try:  # a profile.toml that is a symlink out of the run folder is not read
        path = run.inside(layout.PROFILE_FILE, layout.PROFILE_FILE)
    except ContainmentError as exc:
        raise ProfileError(run.profile_path, [str(exc)]) from None
    if not path.is_file():
        raise ProfileError(path, ["missing: this run folder has no copy of its profile"])
    profile = load_profile(path)
    try:  # the copy names the calibration copied next to it; never a file elsewhere
        run.inside(str(profile.calibration_path), "camera.calibration")
    except ContainmentError as exc:
        raise ProfileError(path, [str(exc)]) from None
    return profile


def run_profile_problem(run: RunLog) -> str | None:
    """Why the run's profile copy does not load, or None when it does."""
    try:
        run_profile(run)
    except ProfileError as exc:
        return str(exc)
    return None


def replay(
    run: RunLog,
    profile: Profile | None = None,
    *,
    frames: Iterable[Frame] | None = None,
    all_frames: bool = False,
    on_result: Callable[[FrameDetections, EstimateRecord], None] | None = None,
) -> tuple[list[FrameDetections], list[EstimateRecord], ReplayReport]:
    """Replay ``run`` with ``profile`` (default: the run's own, which reproduces it exactly)."""
    if profile is None:
        try:
            profile = run_profile(run)
        except ProfileError as exc:
            raise ReplayError(
                f"{run.path}: the run's profile does not load ({exc}); pass --profile"
            ) from None
    return replay_run(
        run,
        build_perception(profile),
        build_estimator(profile),
        profile_name=profile.name,
        frames=frames,
        all_frames=all_frames,
        on_result=on_result,
    )
