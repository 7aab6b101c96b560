"""Errors before take-off and a disk that fails: one clear line, the right exit status, the
flight's own outcome kept (issue 12, items 5, 6, 10).

Exit statuses (README): 0 perched, 1 landed, 2 aborted or bad input, 3 crashed, 4 error or
environment, 5 never flew, 128 + N a signal.
"""

from __future__ import annotations

import errno
import json
import subprocess
import sys

import pytest
from sim_kit import HOVERING_UNDER_TARGET

from groundstation.assembly import build_pipeline
from groundstation.profile import apply_overrides, load_profile

pytestmark = pytest.mark.slow


def _fly(*argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "groundstation", "fly", "--headless", *argv],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def test_a_negative_seed_is_refused_in_one_line():
    out = _fly("--sim", "--seed", "-3")
    assert out.returncode == 2
    assert "--seed" in out.stderr and "-3 is not in 0" in out.stderr
    assert "Traceback" not in out.stderr + out.stdout


def test_a_negative_sim_seed_names_the_key():
    out = _fly("--sim", "--set", "sim.seed=-3", "--no-log")
    assert out.returncode == 2
    assert "sim.seed" in out.stderr and "Traceback" not in out.stderr


def test_an_unusable_logs_directory_never_flies_and_names_the_key(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    out = _fly("--sim", "--set", f"logbook.directory={json.dumps(str(blocker / 'logs'))}")
    assert out.returncode == 4, out.stdout + out.stderr
    assert "logbook.directory" in out.stderr
    assert "outcome          never_flew" in out.stdout
    assert "Traceback" not in out.stdout + out.stderr


def test_a_missing_crazyradio_is_one_line_not_tracebacks():
    out = _fly("--uri", "radio://0/80/2M/E7E7E7E7E7", "--no-log", "--set", "camera.source=0")
    text = out.stdout + out.stderr
    assert out.returncode == 4, text
    assert "Traceback" not in text
    assert "Crazyradio" in out.stderr
    assert "outcome          never_flew" in out.stdout


async def test_a_full_disk_when_the_log_closes_keeps_the_perch_and_its_summary(
    monkeypatch, tmp_path
):
    """ENOSPC while the logbook finishes: before, the exception replaced the perched summary
    (exit 1, nothing printed). Now the flight's outcome stands and log_error says what broke."""
    profile = apply_overrides(
        load_profile(),
        {
            **HOVERING_UNDER_TARGET,
            "sim.time_scale": 1.5,
            "logbook.directory": str(tmp_path / "logs"),
            "logbook.record_frames": False,
        },
    )
    pipeline = build_pipeline(profile, simulate=True, seed=11)
    writer = pipeline.rig.writer
    assert writer is not None

    def full(*_a: object, **_k: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(writer, "close", full)
    summary = await pipeline.run(autostart=True)
    assert summary.outcome == "perched" and summary.exit_status == 0, summary
    assert summary.log_error is not None and "No space left" in summary.log_error
    assert summary.log_dir is not None
