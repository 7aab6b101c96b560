"""Plain cflib scripts (tests/sim_scripts, written in Bitcraze's example style) run unchanged
against ``sim://`` through ``python -m groundstation.sim.run``, in a process of their own, as a
user would run them. Each asserts what the script did, from its own output and the runner's
``--report`` of what the simulated drone did."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).parent / "sim_scripts"

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("scripts")  # shared ./cache: later connects skip the TOCs


def run(workdir: Path, script: str, *runner_args: str, timeout_s: float = 150) -> str:
    env = dict(os.environ)
    env.pop("CFLIB_URI", None)
    proc = subprocess.run(
        [sys.executable, "-m", "groundstation.sim.run", "--report", *runner_args, SCRIPTS / script],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    return out


def numbers(line: str) -> list[float]:
    return [float(v) for v in re.findall(r"-?\d+\.\d+", line)]


def found(pattern: str, text: str) -> str:
    match = re.search(pattern, text)
    assert match is not None, f"no {pattern!r} in:\n{text}"
    return match.group(1)


def line_of(out: str, prefix: str) -> str:
    lines = [ln for ln in out.splitlines() if ln.startswith(prefix)]
    assert lines, f"no line starting with {prefix!r} in:\n{out}"
    return lines[-1]


def test_logging_parameters_and_unknown_names(workdir: Path) -> None:
    out = run(workdir, "log_and_params.py", "--uri", "sim://")
    log = line_of(out, "log ")
    vbat = float(found(r"pm\.vbat=([\d.]+)", log))
    assert 3.0 < vbat < 4.3
    groups = numbers(line_of(out, "toc").replace(" ", " 0.0 ")) or [0]
    assert "toc" in out and int(found(r"toc (\d+)", out)) > 40
    assert line_of(out, "led.bitmask").endswith("129")
    assert "not in param TOC" in line_of(out, "unknown param:")
    assert line_of(out, "stored") == "stored [True]"
    assert groups


def test_memories_eeprom_config_and_no_decks(workdir: Path) -> None:
    out = run(workdir, "memories.py", "--uri", "sim://mems?")
    types = [ln.split()[2] for ln in out.splitlines() if ln.startswith("mem ")]
    assert types == ["0x0", "0x12", "0x15", "0x19", "0x20"]  # EEPROM, trajectory, tester, decks
    eeprom = line_of(out, "eeprom valid")
    assert eeprom.startswith("eeprom valid True") and "'radio_channel': 80" in eeprom
    assert f"'radio_address': {0xE7E7E7E7E7}" in eeprom
    assert line_of(out, "decks") == "decks 0"
    assert line_of(out, "bcFlow2") == "bcFlow2 0"


def test_uploaded_poly4d_and_compressed_trajectories_and_a_spiral_are_flown(workdir: Path) -> None:
    out = run(workdir, "trajectories.py", "--uri", "sim://traj?")
    x1, _, z1, _ = numbers(line_of(out, "after poly4d"))
    x2, y2, z2, _ = numbers(line_of(out, "after compressed"))
    # The firmware's PID cascade on the 42 g default airframe (thrustBase 36000 against a
    # ~56 000 hover command) winds up its z integrators on the floor and overshoots the 0.6 m
    # take-off by ~8 cm, settling over seconds, as a real heavy Crazyflie does.
    assert x1 == pytest.approx(0.5, abs=0.05) and z1 == pytest.approx(0.64, abs=0.06)
    assert x2 == pytest.approx(x1 + 0.3, abs=0.06)
    # Half a turn left about a centre 0.25 m to the left: 0.5 m further left, facing back.
    x3, y3, z3, yaw3 = numbers(line_of(out, "after spiral"))
    assert (x3, y3, z3) == pytest.approx((x2, y2 + 0.5, z2 + 0.2), abs=0.05)
    assert abs(yaw3) == pytest.approx(180.0, abs=8.0)
    assert numbers(line_of(out, "landed"))[2] < 0.05
    assert "end: on the floor" in out and "crashed" not in out
    # Landed by the high-level commander and closed right away: cflib's parting zero setpoint
    # never leaves the radio, so the drone is not locked; it settles ready to fly again.
    report = line_of(out, "[sim] sim://traj")
    assert "supervisor ready_to_fly" in report and "console: SUP: Locked" not in out


def test_motion_and_position_commanders(workdir: Path) -> None:
    out = run(workdir, "commanders.py", "--uri", "sim://cmd?")
    assert "motion commander done" in out and "position commander done" in out
    x, y, z = numbers(line_of(out, "reached"))
    assert (x, y, z) == pytest.approx((0.4, 0.2, 0.6), abs=0.02)
    report = line_of(out, "[sim] sim://cmd")
    assert "end: on the floor" in report
    # PositionHlCommander lands as soon as its go-to's duration is over; the firmware's PID
    # position controller has no velocity feed-forward, so the drone trails the setpoint by a
    # few cm and peaks just under 0.6 m.
    assert float(found(r"max height ([\d.]+) m", report)) == pytest.approx(0.6, abs=0.04)


def test_extpos_is_fused_and_initial_position_applied_on_reset(workdir: Path) -> None:
    out = run(workdir, "extpos.py", "--uri", "sim://ext?extpos_source=radio")
    reset = dict(re.findall(r"(\S+)=(-?[\d.]+)", line_of(out, "reset")))
    fed = dict(re.findall(r"(\S+)=(-?[\d.]+)", line_of(out, "fed")))
    unfed = dict(re.findall(r"(\S+)=(-?[\d.]+)", line_of(out, "unfed")))
    assert float(reset["kalman.stateX"]) == pytest.approx(0.3, abs=0.01)  # kalman.initialX
    assert float(fed["kalman.stateX"]) == pytest.approx(1.0, abs=0.01)  # pulled to the mocap
    assert float(fed["kalman.stateY"]) == pytest.approx(0.5, abs=0.01)
    assert float(fed["locSrv.x"]) == pytest.approx(1.0)
    assert float(fed["kalman.varPX"]) < 1e-3
    assert float(unfed["kalman.varPX"]) > 10 * float(fed["kalman.varPX"])  # no feed: it grows


def test_console_prints_the_lock_and_a_low_stop_is_a_hard_landing(workdir: Path) -> None:
    out = run(workdir, "console_lock.py", "--uri", "sim://console?")
    assert "console: SUP: Locked, reboot required" in out
    assert "hard landing" in out and "crashed" not in out
    assert line_of(out, "supervisor locked") == "supervisor locked True"


def test_swarm_of_radio_uris_in_radio_mode(workdir: Path) -> None:
    out = run(workdir, "swarm.py", "--radio", timeout_s=240)
    assert "swarm done 2" in out
    reports = [ln for ln in out.splitlines() if ln.startswith("[sim] sim://radio-")]
    assert len(reports) == 2
    for report in reports:
        assert "max height 0.5" in report and "end: on the floor" in report


def test_scan_lists_the_default_world_and_bad_uris_are_refused(
    workdir: Path, tmp_path: Path
) -> None:
    script = tmp_path / "scan.py"
    script.write_text(
        "import cflib.crtp\ncflib.crtp.init_drivers()\n"
        "print([u for u, _ in cflib.crtp.scan_interfaces()])\n"
    )
    out = subprocess.run(
        [sys.executable, "-m", "groundstation.sim.run", script],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    ).stdout
    assert "sim://default" in out
    bad = subprocess.run(
        [sys.executable, "-m", "groundstation.sim.run", "--uri", "sim://x?estimatr=flow", script],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert bad.returncode == 2 and "did you mean 'estimator'" in bad.stderr
