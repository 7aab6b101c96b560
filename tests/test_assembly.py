"""The assembly builds a typed rig from a profile: each part gets its own sections, a dry run
gets its world, camera and the simulator's CRTP driver, and a rig that cannot work is refused
before anything starts."""

from __future__ import annotations

from pathlib import Path

import cflib.crtp
import numpy as np
import pytest

from groundstation.assembly import build_pipeline, build_rig
from groundstation.errors import GroundStationError
from groundstation.pipeline import Pipeline, Rig
from groundstation.profile import Profile, ProfileError, apply_overrides, load_profile
from groundstation.sim.camera import SimCamera
from groundstation.sim.driver import SimDriver
from groundstation.sim.registry import registered_uris
from groundstation.sim.world import SimWorld


def _profile() -> Profile:
    return apply_overrides(
        load_profile(),
        {
            "planner.rate_hz": 40.0,
            "sim.time_scale": 2.0,
            "gear.position_m": [0.0, 0.01, 0.04],
            "logbook.enabled": False,
        },
    )


def test_a_dry_run_rig_gets_its_world_camera_driver_and_own_sections() -> None:
    profile = _profile()
    rig = build_rig(profile, simulate=True, seed=5)
    try:
        world, camera = rig.world, rig.source
        assert isinstance(world, SimWorld) and isinstance(camera, SimCamera)
        assert isinstance(rig, Rig) and rig.simulated and rig.seed == 5
        assert rig.uri in registered_uris() and rig.uri == f"sim://{world.name}"
        assert any(cls is SimDriver for cls in cflib.crtp.CLASSES)  # the assembly installed it
        assert rig.clock.scale == 2.0 and world.clock is rig.clock
        assert rig.control_rate_hz == 40.0
        assert rig.estimator.marker_names == ("large", "small")
        assert rig.estimator.settings == profile.estimation
        assert rig.radio.settings == profile.radio and rig.radio.uri == rig.uri
        assert [m.name for m in rig.perception.target.markers] == ["large", "small"]
        assert np.allclose(rig.perception.gear_b_m, [0.0, 0.01, 0.04])
        assert np.allclose(world.geometry.gear_b_m, [0.0, 0.01, 0.04])
        assert camera.world is world
        assert camera.frame_rate_hz == profile.camera.frame_rate_hz
        assert rig.writer is None  # logbook.enabled = false
        assert rig.profile is profile  # for the operator surfaces only
    finally:
        rig.release()
    assert rig.uri not in registered_uris()  # the world it registered is forgotten


def test_the_log_writer_is_built_but_not_opened(tmp_path: Path) -> None:
    profile = apply_overrides(
        _profile(), {"logbook.enabled": True, "logbook.directory": str(tmp_path)}
    )
    rig = build_rig(profile, simulate=True, seed=6)
    try:
        assert rig.writer is not None and rig.writer.path is None
        assert rig.writer.profile.name == profile.name
        assert rig.writer.meta_in == {
            "uri": rig.uri,
            "simulated": True,
            "seed": 6,
            "time_scale": 2.0,
            "frame_color": "grey",  # frames stored as vision's grey image
        }
        assert rig.writer.store_frame is not None
        assert list(tmp_path.iterdir()) == []
    finally:
        rig.release()


def test_a_real_radio_with_the_simulated_camera_is_refused_naming_the_key() -> None:
    with pytest.raises(ProfileError, match=r"camera.source = 'sim'.*--set camera.source=0"):
        build_rig(load_profile(), uri="radio://0/80/2M/E7E7E7E7E7")


def test_an_unknown_sim_world_is_refused() -> None:
    with pytest.raises(GroundStationError, match="sim://nowhere"):
        build_rig(_profile(), uri="sim://nowhere")


def test_build_pipeline_wraps_the_rig() -> None:
    pipeline = build_pipeline(_profile(), simulate=True, seed=7)
    try:
        assert isinstance(pipeline, Pipeline)
        assert pipeline.world is pipeline.rig.world and pipeline.clock is pipeline.rig.clock
        assert pipeline.state == "disconnected"
    finally:
        pipeline.rig.release()
