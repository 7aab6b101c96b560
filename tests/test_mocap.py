"""Motion capture: quaternions, the bridge (rate, truth, staleness), the motioncapture library's
own mock system behind the same interface, the radio's extpos facet, and a mocap-sourced dry run
whose log fits weights."""

from __future__ import annotations

import asyncio
import math
from types import SimpleNamespace

import numpy as np
import pytest

from groundstation.clock import ManualClock, MonotonicClock
from groundstation.frames import (
    Pose,
    ceiling_target_pose,
    matrix_to_quaternion,
    quaternion_to_matrix,
    rpy_to_matrix,
    true_error,
)
from groundstation.mocap.bridge import MocapBridge
from groundstation.mocap.library import LibrarySource
from groundstation.mocap.settings import MocapSettings
from groundstation.mocap.source import BodyPose, MocapError, MocapFrame
from groundstation.mocap.truth_fed import TruthFedSource
from groundstation.records import SimTruth
from groundstation.vocabulary import EventLevel, TruthSource

GEAR_M = (0.0, 0.0, 0.035)
TARGET = ceiling_target_pose(0.0, 0.0, 2.0, 15.0)


class RecordingSink:
    def __init__(self, accept: bool = True) -> None:
        self.accept = accept
        self.sent: list[tuple[tuple[float, ...], tuple[float, ...] | None]] = []

    def send(self, position_m, quaternion_xyzw=None) -> bool:
        if self.accept:
            self.sent.append((tuple(position_m), quaternion_xyzw and tuple(quaternion_xyzw)))
        return self.accept


class Events:
    def __init__(self) -> None:
        self.seen: list[tuple[EventLevel, str]] = []

    def __call__(self, level, text, **data) -> None:
        self.seen.append((level, text))

    def texts(self, level: EventLevel) -> list[str]:
        return [t for lv, t in self.seen if lv is level]


def moving(t_s: float) -> Pose:
    """0.1 m/s along x at 1.2 m, yawed 30 deg, slightly tilted."""
    return Pose(np.array([0.1 * t_s, -0.05, 1.2]), rpy_to_matrix(2.0, -1.0, 30.0))


# ---- quaternions (frames.py) ------------------------------------------------------------------


def test_quaternions_round_trip_and_follow_the_x_y_z_w_order():
    rng = np.random.default_rng(3)
    for _ in range(200):
        r = rpy_to_matrix(*rng.uniform(-179, 179, 3) * np.array([1, 0.49, 1]))
        q = matrix_to_quaternion(r)
        assert q[3] >= 0 and math.isclose(float(np.linalg.norm(q)), 1.0, rel_tol=1e-12)
        assert np.allclose(quaternion_to_matrix(*q), r, atol=1e-12)
    s = math.sin(math.radians(45))
    assert np.allclose(matrix_to_quaternion(rpy_to_matrix(0, 0, 90)), (0, 0, s, s))
    assert np.allclose(quaternion_to_matrix(0, 0, 2 * s, 2 * s), rpy_to_matrix(0, 0, 90))  # norm
    assert np.isnan(quaternion_to_matrix(0, 0, 0, 0)).all()
    assert np.isnan(quaternion_to_matrix(math.nan, 0, 0, 1)).all()


# ---- the bridge -------------------------------------------------------------------------------


async def _feed(bridge: MocapBridge, source, n: int, publish, events) -> list[MocapFrame]:
    frames = source.frames()
    seen = []
    for _ in range(n):
        frame = await anext(frames)
        seen.append(frame)
        bridge.on_frame(frame, publish, events)
    await frames.aclose()
    return seen


async def test_the_bridge_sends_at_its_rate_and_knows_the_truth_between_captures():
    clock = ManualClock(10.0)
    source = TruthFedSource(
        moving, clock, drone_body="cf", target=TARGET, noise_m=0.0, noise_deg=0.0, latency_s=0.01
    )
    sink = RecordingSink()
    settings = MocapSettings(system="sim", send_rate_hz=50.0)
    bridge = MocapBridge(source, settings, GEAR_M, clock, sink, target_body="target")
    published: list[SimTruth] = []
    frames = await _feed(bridge, source, 100, published.append, Events())
    # 100 captures at 100 Hz, forwarded at 50 Hz: every other one, exactly as captured.
    assert len(sink.sent) == bridge.stats.sent == 50
    first = frames[0]
    assert sink.sent[0][0] == pytest.approx(tuple(moving(first.time_s).position_m))
    assert np.allclose(quaternion_to_matrix(*sink.sent[0][1]), moving(0).rotation, atol=1e-12)
    # The error at any time inside the history: what frames.true_error gives from the truth.
    for t_s in np.linspace(frames[3].time_s, frames[-1].time_s, 17):
        want = true_error(moving(float(t_s)), TARGET, np.array(GEAR_M))
        got = bridge.error_at(float(t_s))
        assert got is not None
        assert np.allclose(got.as_array(), want.as_array(), atol=1e-9)
    assert bridge.error_at(frames[0].time_s - 0.5) is None  # before the history
    assert bridge.error_at(frames[-1].time_s + 1.0) is None  # long after the newest capture
    # Ground truth for the log: mocap-sourced, at most every 20 ms, the same error.
    assert published and all(p.source is TruthSource.MOCAP for p in published)
    gaps = np.diff([p.time_s for p in published])
    assert gaps.min() >= 0.02 - 1e-9 and len(published) >= 45
    p = published[-1]
    want = true_error(moving(p.time_s), TARGET, np.array(GEAR_M))
    assert np.allclose(p.error.as_array(), want.as_array(), atol=1e-9)
    assert p.yaw_deg == pytest.approx(30.0) and p.x_m == pytest.approx(0.1 * p.time_s)


async def test_noise_and_lag_are_what_the_settings_say():
    clock = ManualClock()
    source = TruthFedSource(
        moving, clock, drone_body="cf", noise_m=0.002, noise_deg=0.5, latency_s=0.03, seed=4
    )
    frames = source.frames()
    errors_m, lags_s = [], []
    for _ in range(400):
        frame = await anext(frames)
        lags_s.append(clock.now() - frame.time_s)
        errors_m.append(np.array(frame.bodies["cf"].position_m) - moving(frame.time_s).position_m)
    assert np.median(lags_s) == pytest.approx(0.03, abs=1e-9)
    assert np.std(np.array(errors_m)) == pytest.approx(0.002, rel=0.1)


def test_a_drone_the_system_stops_seeing_is_one_warning_and_its_return_is_noted():
    clock = ManualClock()
    sink = RecordingSink()
    settings = MocapSettings(system="mock", stale_s=0.25)
    bridge = MocapBridge(object(), settings, GEAR_M, clock, sink, fixed_target=TARGET)  # type: ignore[arg-type]
    events = Events()
    drone = BodyPose((0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
    bridge.on_frame(MocapFrame(clock.now(), {"cf": drone}), lambda r: None, events)
    for _ in range(40):  # 0.4 s of frames without the drone (occluded)
        clock.advance(0.01)
        bridge.on_frame(MocapFrame(clock.now(), {"other": drone}), lambda r: None, events)
    warnings = events.texts(EventLevel.WARNING)
    assert len(warnings) == 1 and "'cf' unseen for 0.25" in warnings[0]
    assert bridge.stats.without_drone == 40 and bridge.stats.stale_spells == 1
    bridge.on_frame(MocapFrame(clock.now(), {"cf": drone}), lambda r: None, events)
    assert any("sees the drone again after 0.40 s" in t for t in events.texts(EventLevel.INFO))
    # A body with a non-finite number is not the drone: never sent.
    bad = BodyPose((math.nan, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
    clock.advance(0.1)
    bridge.on_frame(MocapFrame(clock.now(), {"cf": bad}), lambda r: None, events)
    assert all(math.isfinite(v) for pos, _ in sink.sent for v in pos)


def test_a_pose_the_radio_refuses_is_counted_not_lost_track_of():
    clock = ManualClock()
    bridge = MocapBridge(
        object(),  # type: ignore[arg-type]
        MocapSettings(system="mock"),
        GEAR_M,
        clock,
        RecordingSink(accept=False),
    )
    for _ in range(5):
        clock.advance(0.02)
        pose = BodyPose((0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))
        bridge.on_frame(MocapFrame(clock.now(), {"cf": pose}), lambda r: None, Events())
    assert bridge.stats.sent == 0 and bridge.stats.not_sent == 5
    assert bridge.pose_at(clock.now()) is not None  # the truth is still kept
    assert bridge.error_at(clock.now()) is None  # ... but without a target there is no error


class SilentSource:
    name = "silent test system"

    def __init__(self) -> None:
        self.closed = False

    async def frames(self):
        await asyncio.Event().wait()
        yield  # pragma: no cover - never reached

    async def aclose(self) -> None:
        self.closed = True


async def test_run_warns_about_a_silent_system_and_closes_it_when_cancelled():
    source = SilentSource()
    settings = MocapSettings(system="mock", stale_s=0.05)
    bridge = MocapBridge(source, settings, GEAR_M, MonotonicClock(), RecordingSink())
    events = Events()
    task = asyncio.create_task(bridge.run(lambda r: None, events))
    await asyncio.sleep(0.3)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert source.closed
    warnings = events.texts(EventLevel.WARNING)
    assert any("no target pose" in w for w in warnings)
    assert sum("'cf' never seen" in w for w in warnings) == 1


# ---- the motioncapture library ----------------------------------------------------------------


async def test_the_library_s_mock_system_arrives_as_frames_of_bodies():
    pytest.importorskip("motioncapture")
    # The library's mock reads "name(x,y,z,qw,qx,qy,qz)": w first; it reports x, y, z, w.
    options = {"rigid_bodies": "cf(0.1,0.2,0.3,1,0,0,0);target(0,0,2,0,1,0,0)"}
    source = LibrarySource("mock", options, MonotonicClock())
    frames = source.frames()
    try:
        frame = await asyncio.wait_for(anext(frames), 5.0)
    finally:
        await frames.aclose()
        await source.aclose()
    assert set(frame.bodies) == {"cf", "target"}
    assert frame.bodies["cf"].position_m == pytest.approx((0.1, 0.2, 0.3))
    assert frame.bodies["cf"].quaternion_xyzw == pytest.approx((0.0, 0.0, 0.0, 1.0))
    assert frame.bodies["target"].quaternion_xyzw == pytest.approx((1.0, 0.0, 0.0, 0.0))


async def test_an_unknown_system_type_is_a_mocap_error_naming_it():
    pytest.importorskip("motioncapture")
    source = LibrarySource("nonsense", {"hostname": "10.0.0.9"}, MonotonicClock())
    frames = source.frames()
    with pytest.raises(MocapError, match="nonsense at 10.0.0.9.*[Uu]nknown"):
        await asyncio.wait_for(anext(frames), 5.0)
    await source.aclose()


async def test_without_the_library_the_error_says_how_to_install_it(monkeypatch):
    from groundstation.mocap import library

    def missing(name):
        raise ImportError(f"No module named {name!r}")

    monkeypatch.setattr(library.importlib, "import_module", missing)
    frames = LibrarySource("vicon", {}, MonotonicClock()).frames()
    with pytest.raises(MocapError, match=r"\[mocap\]"):
        await anext(frames)


# ---- the radio's extpos facet -----------------------------------------------------------------


def test_extpos_forwards_to_cflib_only_over_a_usable_link():
    from groundstation.radio.extpos import ExternalPose

    calls = []
    extpos = SimpleNamespace(
        send_extpose=lambda *a: calls.append(("pose", a)),
        send_extpos=lambda *a: calls.append(("pos", a)),
    )
    connection = SimpleNamespace(
        health=SimpleNamespace(can_send=True),
        session=SimpleNamespace(cf=SimpleNamespace(extpos=extpos)),
    )
    facet = ExternalPose(None, connection)  # type: ignore[arg-type]
    assert facet.send((1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    assert facet.send((1.0, 2.0, 3.0))
    assert calls == [("pose", (1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0)), ("pos", (1.0, 2.0, 3.0))]
    assert not facet.send((math.inf, 2.0, 3.0))
    connection.health.can_send = False
    assert not facet.send((1.0, 2.0, 3.0))
    assert facet.sent == 2 and facet.not_sent == 2 and len(calls) == 2


# ---- composition ------------------------------------------------------------------------------


def test_simulated_mocap_on_a_real_drone_is_refused_naming_the_key():
    from groundstation.assembly import build_rig
    from groundstation.profile import ProfileError, apply_overrides, load_profile

    profile = apply_overrides(load_profile(), {"mocap.system": "sim", "camera.source": "0"})
    with pytest.raises(ProfileError, match=r"mocap.system = 'sim'.*--set mocap.system=vicon"):
        build_rig(profile, uri="radio://0/80/2M/E7E7E7E7E7")


@pytest.mark.slow
async def test_a_mocap_sourced_dry_run_perches_and_its_log_fits_weights(tmp_path, capsys):
    from sim_kit import HOVERING_UNDER_TARGET

    from groundstation.assembly import build_pipeline
    from groundstation.cli import main
    from groundstation.estimation.fit import read_inputs
    from groundstation.logbook.reader import RunLog
    from groundstation.profile import apply_overrides, load_profile

    overrides = {
        **HOVERING_UNDER_TARGET,
        "sim.time_scale": 1.5,
        "mocap.system": "sim",
        "logbook.enabled": True,
        "logbook.directory": str(tmp_path / "logs"),
        "logbook.record_frames": False,
    }
    profile = apply_overrides(load_profile(), overrides)
    pipeline = build_pipeline(profile, simulate=True, seed=31)
    world = pipeline.rig.world
    assert world is not None and world.settings.extpos_source == "radio"  # mocap feeds it
    async with asyncio.timeout(240):
        summary = await pipeline.run(autostart=True)
    assert summary.outcome == "perched", summary.reason
    bridge = pipeline.rig.mocap
    assert bridge is not None and bridge.stats.stale_spells == 0 and bridge.stats.frames > 200
    # 100 Hz system, 100 Hz to the drone (refused only while the link was not yet up).
    assert bridge.stats.sent + bridge.stats.not_sent >= 0.95 * bridge.stats.frames
    run = RunLog(summary.log_dir)
    said = [e.text for e in run.records("events")]
    receives = said.index("motion capture: the drone receives its pose")
    assert receives < said.index("armed")  # its estimator had a pose before take-off
    truths = list(run.records("truth"))
    assert truths and all(t.source is TruthSource.MOCAP for t in truths)
    estimates = list(run.records("estimates"))
    with_truth = [e for e in estimates if e.truth is not None]
    assert len(with_truth) > 0.8 * len(estimates)
    samples, _ = read_inputs([tmp_path / "logs"])
    assert len(samples) > 30
    out = tmp_path / "fitted.toml"
    assert main(["fit-weights", str(tmp_path / "logs"), "--out", str(out)]) == 0
    assert "weights" in capsys.readouterr().out.lower()


async def test_a_drone_the_system_does_not_see_never_takes_off(tmp_path):
    """Before, the mocap stream began with the perch: a drone whose body the system does not
    see took off on dead reckoning. Now no pose before arming means no take-off."""
    from sim_kit import motors_off

    from groundstation.assembly import build_pipeline
    from groundstation.profile import apply_overrides, load_profile

    class Blind:
        """A system that runs but sees only another body (the drone's markers covered)."""

        name = "blind test system"

        async def frames(self):
            t_s = 0.0
            while True:
                await asyncio.sleep(0.01)
                t_s += 0.01
                yield MocapFrame(t_s, {"wand": BodyPose((0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.0))})

        async def aclose(self) -> None:
            pass

    overrides = {
        "sim.start_flying": False,
        "sim.start_position_m": [0.0, 0.0, 0.0],
        "sim.time_scale": 1.5,
        "mocap.system": "sim",
        "mocap.arm_wait_s": 1.0,
        "logbook.enabled": False,
    }
    pipeline = build_pipeline(apply_overrides(load_profile(), overrides), simulate=True, seed=32)
    assert pipeline.rig.mocap is not None
    pipeline.rig.mocap.source = Blind()
    async with asyncio.timeout(60):
        summary = await pipeline.run(autostart=True)
    assert summary.outcome == "never_flew", summary
    assert "never seen" in summary.reason and "mocap.arm_wait_s" in summary.reason
    assert summary.phases == [] and pipeline.world.drone.body.z < 0.05
    assert motors_off(pipeline.world)
