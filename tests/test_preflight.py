"""``groundstation check``: the preflight against the simulator, and against a missing rig.

The simulator rows run the real radio over cflib into the simulated Crazyflie and the simulated
camera through the flight's perception; the missing-hardware rows use a ``radio://`` URI with
no Crazyradio and a camera device that does not exist, as an operator with an unplugged rig
would.
"""

from __future__ import annotations

import asyncio
import json
import threading
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from groundstation.cli import main
from groundstation.clock import MonotonicClock
from groundstation.preflight import CheckRow, PreflightOptions, PreflightReport, run_preflight
from groundstation.preflight.bounded import DeadlineExceeded, call_bounded
from groundstation.preflight.camera import camera_rows, clipped_fraction
from groundstation.radio import drivers
from groundstation.video.source import FrameSource
from groundstation.vocabulary import CheckStatus

QUICK = PreflightOptions(camera_window_s=1.0, link_window_s=0.5, drift_window_s=1.5, seed=3)


def rows_by_name(report: PreflightReport) -> dict[str, CheckRow]:
    return {row.name: row for row in report.rows}


def check(
    *assignments: str, uri: str = "sim://", options: PreflightOptions = QUICK
) -> PreflightReport:
    return asyncio.run(run_preflight(None, uri=uri, assignments=assignments, options=options))


def test_simulated_rig_passes_every_row_and_reads_the_target_distance() -> None:
    # The room's motion capture positions it (the simulated Flow deck drifts as a real one).
    report = check("sim.estimator=mocap", "sim.extpos_source=world")
    rows = rows_by_name(report)
    assert report.exit_status == 0, report.table()
    for name, row in rows.items():
        assert row.status is CheckStatus.PASS, f"{name}: {row}"
    assert "640x480" in rows["camera"].value
    # The target hangs 2.0 m up; the drone stands on the floor with its gear 3.5 cm up.
    distance_cm = float(rows["target"].value.split(" cm above")[0].rsplit(" ", 1)[1])
    assert 190.0 < distance_cm < 200.0
    assert "protocol 12" in rows["firmware"].value
    assert "stabilizer.estimator=2" in rows["parameters"].value


def test_room_motion_capture_counts_as_positioning() -> None:
    rows = rows_by_name(check("sim.estimator=mocap", "sim.extpos_source=world"))
    assert rows["positioning"].status is CheckStatus.PASS
    assert "external pose (motion capture)" in rows["positioning"].value
    assert "Flow deck" not in rows["positioning"].value


def test_no_deck_and_no_external_pose_is_a_warning() -> None:
    rows = rows_by_name(check("sim.estimator=mocap", "sim.extpos_source=radio"))
    assert rows["positioning"].status is CheckStatus.WARN, rows["positioning"]
    assert "no external pose" in rows["positioning"].value
    assert "motion capture" in rows["positioning"].detail


def test_flat_battery_fails() -> None:
    report = check("sim.battery_start_fraction=0.0", "sim.estimator=flow")
    rows = rows_by_name(report)
    assert rows["battery"].status is CheckStatus.FAIL, rows["battery"]
    assert report.exit_status == 1
    assert rows["positioning"].status is CheckStatus.PASS
    assert "Flow deck v2" in rows["positioning"].value


def test_drifting_estimate_fails() -> None:
    rows = rows_by_name(check("sim.estimate_position_noise_m=0.05", "sim.estimator=flow"))
    assert rows["estimate drift"].status is CheckStatus.FAIL, rows["estimate drift"]


def test_invalid_profile_fails_first_and_skips_the_rest(capsys: pytest.CaptureFixture[str]) -> None:
    status = main(["check", "--sim", "--set", "estimation.alpah=0.9"])
    out = capsys.readouterr().out
    assert status == 1
    assert "estimation.alpah: unknown key; did you mean 'estimation.alpha'?" in out
    assert "0 pass, 0 warn, 1 fail, 13 skipped" in out


def test_unplugged_rig_fails_clearly_with_json(capsys: pytest.CaptureFixture[str]) -> None:
    if drivers.crazyradio_probe()[0]:
        pytest.skip("a Crazyradio is plugged in here")
    status = main(
        [
            "check",
            "--uri",
            "radio://0/80/2M/E7E7E7E7E7",
            "--set",
            "camera.source='/dev/video99'",
            "--json",
            "--timeout-s",
            "3",
        ]
    )
    data = json.loads(capsys.readouterr().out)
    rows = {row["name"]: row for row in data["rows"]}
    assert status == 1 and data["exit_status"] == 1 and data["ok"] is False
    assert rows["camera"]["status"] == "fail"
    assert "/dev/video99" in rows["camera"]["detail"]
    assert rows["radio"]["status"] == "fail"
    assert "no Crazyradio found" in rows["radio"]["value"]
    assert rows["link"]["status"] == "skip" and rows["target"]["status"] == "skip"
    assert rows["profile"]["status"] == rows["calibration"]["status"] == "pass"


def test_simulated_drone_with_a_missing_camera_device() -> None:
    report = check("camera.source='/dev/video99'")
    rows = rows_by_name(report)
    assert rows["camera"].status is CheckStatus.FAIL
    assert rows["link"].status is CheckStatus.PASS
    assert report.exit_status == 1


def test_camera_size_not_the_calibrations_fails(tmp_path: Path) -> None:
    for i in range(40):
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), np.full((240, 320), 128, np.uint8))
    rows = rows_by_name(check(f"camera.source='{tmp_path}'"))
    assert rows["camera"].status is CheckStatus.FAIL
    assert "320x240" in rows["camera"].value
    assert "calibration is for 640x480" in rows["camera"].detail
    assert rows["target"].status is CheckStatus.SKIP


def test_unknown_simulated_world_fails_the_radio_row() -> None:
    rows = rows_by_name(check(uri="sim://nosuch"))
    assert rows["radio"].status is CheckStatus.FAIL
    assert "sim://nosuch" in rows["radio"].detail
    assert rows["link"].status is CheckStatus.SKIP


def test_simulated_camera_needs_the_simulator() -> None:
    if drivers.crazyradio_probe()[0]:
        pytest.skip("a Crazyradio is plugged in here")
    rows = rows_by_name(check(uri="radio://0/80/2M/E7E7E7E7E7"))
    assert rows["camera"].status is CheckStatus.FAIL
    assert "camera.source" in rows["camera"].detail


class WedgedCamera(FrameSource):
    """A capture driver that never returns from open (test-only)."""

    name = "wedged"

    def __init__(self) -> None:
        super().__init__(MonotonicClock())
        self.release = threading.Event()

    def _open(self) -> None:
        self.release.wait()

    def _grab(self) -> Any:
        return None


def test_a_wedged_camera_driver_fails_its_row_instead_of_hanging() -> None:
    async def scenario() -> list[CheckRow]:
        camera = WedgedCamera()
        try:
            return await camera_rows(
                camera,
                camera.clock,
                None,
                None,
                rate_hz=30.0,
                window_s=0.5,
                open_timeout_s=0.3,
                marker_names=("large", "small"),
            )
        finally:
            camera.release.set()

    rows = asyncio.run(scenario())
    assert rows[0].status is CheckStatus.FAIL
    assert "no answer within" in rows[0].detail
    assert all(r.status is CheckStatus.SKIP for r in rows[1:])


def test_call_bounded_returns_raises_and_abandons() -> None:
    async def scenario() -> None:
        assert await call_bounded(lambda: 41 + 1, 1.0, "sum") == 42
        with pytest.raises(ZeroDivisionError):
            await call_bounded(lambda: 1 / 0, 1.0, "divide")
        stuck = threading.Event()
        with pytest.raises(DeadlineExceeded, match="stuck: no answer"):
            await call_bounded(stuck.wait, 0.05, "stuck")
        stuck.set()

    asyncio.run(scenario())


def test_clipped_fraction_counts_blown_out_pixels() -> None:
    gray = np.full((10, 10), 128, np.uint8)
    assert clipped_fraction(gray) == 0.0
    gray[:5] = 255
    assert clipped_fraction(gray) == pytest.approx(0.5)


def test_simulated_motion_capture_feeds_the_drone_and_has_its_own_row() -> None:
    rows = rows_by_name(check("mocap.system=sim"))
    assert rows["motion capture"].status is CheckStatus.PASS, rows["motion capture"]
    assert "drone body 'cf' in" in rows["motion capture"].value
    # The bridge's poses are what the drone's estimator sees (sim.extpos_source = radio).
    assert rows["positioning"].status is CheckStatus.PASS, rows["positioning"]
    assert "external pose (motion capture)" in rows["positioning"].value


def test_a_motion_capture_system_that_is_not_there_fails_its_row() -> None:
    pytest.importorskip("motioncapture")
    rows = rows_by_name(check("mocap.system=mock", "mocap.drone_body=nobody"))
    assert rows["motion capture"].status is CheckStatus.FAIL, rows["motion capture"]
    assert "mocap.drone_body" in rows["motion capture"].detail
