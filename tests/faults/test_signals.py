"""Signals sent to a real ``groundstation fly --sim`` process (issue 12, item 2).

Each test starts the command as an operator's system would run it, waits for a phase in its
progress lines, sends the signal with ``os.kill`` and checks what the operator is left with:
the exit status (128 + the signal's number), the summary on stdout and in ``--summary-json``,
the drone's end state, and a complete flight log (summary.json written by the logbook).
"""

from __future__ import annotations

import asyncio
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from groundstation.vocabulary import Phase

pytestmark = pytest.mark.slow

#: Wall seconds a run may take to reach a phase, and to end after the signal (a landing from
#: the ceiling at 0.3 m/s plus the firmware's settle, on a loaded 2-core machine).
PHASE_WALL_S = 120.0
END_WALL_S = 90.0


class Fly:
    """``groundstation fly --sim --headless`` in a subprocess, its stdout read line by line."""

    def __init__(self, tmp_path: Path, seed: int, *extra: str) -> None:
        self.summary_path = tmp_path / "out" / "summary.json"  # "out" does not exist yet
        self.logs = tmp_path / "logs"
        cmd = [
            sys.executable, "-m", "groundstation", "fly", "--sim", "--headless",
            "--seed", str(seed), "--time-scale", "1.5",
            "--summary-json", str(self.summary_path),
            "--set", f"logbook.directory={json.dumps(str(self.logs))}",
            "--set", "logbook.record_frames=false",
            *extra,
        ]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._q.put(line.rstrip("\n"))
        self._q.put(None)

    def wait_for(self, text: str, timeout_s: float = PHASE_WALL_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._q.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                raise AssertionError(f"ended before {text!r}:\n" + "\n".join(self.lines[-30:]))
            self.lines.append(line)
            if text in line:
                return
        self.kill()
        raise AssertionError(f"no {text!r} within {timeout_s} s:\n" + "\n".join(self.lines[-30:]))

    def finish(self, timeout_s: float = END_WALL_S) -> int:
        try:
            rc = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError("still running after the signal:\n" + "\n".join(self.lines[-30:]))
        while (line := self._q.get(timeout=5)) is not None:
            self.lines.append(line)
        return rc

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()

    def send(self, sig: signal.Signals) -> None:
        os.kill(self.proc.pid, sig)

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def summary(self) -> dict:
        return json.loads(self.summary_path.read_text())

    def log_summary(self) -> dict:
        (run,) = list(self.logs.iterdir())
        return json.loads((run / "summary.json").read_text())


@pytest.mark.parametrize(
    ("sig", "phase", "seed"),
    [
        (signal.SIGTERM, "pose_estimation", 41),
        (signal.SIGHUP, "ascend", 42),
        (signal.SIGQUIT, "approach", 43),
    ],
    ids=lambda v: getattr(v, "name", str(v)),
)
def test_a_signal_in_flight_lands_and_exits_128_plus_its_number(tmp_path, sig, phase, seed):
    fly = Fly(tmp_path, seed)
    fly.wait_for(f"-> {phase}:")
    fly.send(sig)
    rc = fly.finish()
    assert rc == 128 + sig, fly.output
    out = fly.output
    assert f"{sig.name} received: landing" in out, out
    assert "outcome          landed" in out, out
    summary = fly.summary()
    assert summary["outcome"] == "landed" and summary["signal"] == sig.name
    assert summary["interrupted"] and summary["error"] is None
    assert summary["phases"][-2:] == ["landing", "landed"], summary["phases"]
    logged = fly.log_summary()  # the logbook closed the run: a complete log
    assert logged["outcome"] == "landed" and logged["signal"] == sig.name
    assert logged["logbook"]["write_errors"] == 0


def test_a_second_signal_is_an_emergency_stop(tmp_path):
    fly = Fly(tmp_path, 44)
    fly.wait_for("-> alignment:")
    fly.send(signal.SIGTERM)
    fly.wait_for("SIGTERM received: landing")
    fly.send(signal.SIGHUP)
    rc = fly.finish()
    assert rc == 128 + signal.SIGTERM, fly.output
    summary = fly.summary()
    assert summary["outcome"] in ("aborted", "crashed"), summary
    assert "SIGHUP received, twice" in summary["reason"] or "twice" in fly.output
    assert fly.log_summary()["outcome"] == summary["outcome"]


def test_a_signal_while_connecting_ends_at_once_and_never_flew(tmp_path):
    """SIGTERM before take-off: nothing to land; the run says it never flew."""
    # A slow link (150 ms: the TOC download alone takes ~40 s) keeps the set-up going long
    # enough to be interrupted in it, however fast the machine.
    fly = Fly(tmp_path, 45, "--set", "sim.radio_latency_ms=150", "--set",
              f"radio.toc_cache_dir={json.dumps(str(tmp_path / 'toc'))}")  # fmt: skip
    # The first progress line comes from inside the signal handlers; on a loaded machine the
    # interpreter alone can take seconds to get there, so a fixed sleep can signal too early.
    fly.wait_for("] idle")
    fly.send(signal.SIGTERM)
    rc = fly.finish(timeout_s=30.0)
    assert rc == 128 + signal.SIGTERM, fly.output
    summary = fly.summary()
    assert summary["outcome"] == "never_flew", summary
    assert summary["signal"] == "SIGTERM"


#: Every flying phase of the paper's seven, each with one of the signals, delivered by the OS
#: to this process while ``landing_on_signals`` routes them (the handlers ``fly`` installs).
SIGNAL_IN_PHASE = [
    (Phase.APPROACH, signal.SIGTERM),
    (Phase.SEARCH, signal.SIGHUP),
    (Phase.POSE_ESTIMATION, signal.SIGQUIT),
    (Phase.ALIGNMENT, signal.SIGINT),
    (Phase.ASCEND, signal.SIGTERM),
    (Phase.PERCH_EXECUTION, signal.SIGHUP),
    (Phase.COMPLETION, signal.SIGQUIT),
]


@pytest.mark.parametrize(
    ("phase", "sig"), SIGNAL_IN_PHASE, ids=lambda v: str(getattr(v, "name", v))
)
async def test_a_signal_in_each_flying_phase_ends_in_a_defined_state(phase, sig):
    """A signal in any phase lands (or, once the gear has caught, ends perched with the motors
    off): never left flying, never motors cut in the air, the summary names the signal."""
    from sim_kit import HOVERING_UNDER_TARGET, motors_off

    from groundstation.assembly import build_pipeline
    from groundstation.pipeline.signals import landing_on_signals
    from groundstation.profile import apply_overrides, load_profile
    from groundstation.records import PhaseChange

    overrides = {**HOVERING_UNDER_TARGET, "sim.time_scale": 1.5, "logbook.enabled": False}
    if phase == Phase.APPROACH:
        overrides["planner.approach_position_m"] = [0.0, 0.0, 1.0]
    pipeline = build_pipeline(
        apply_overrides(load_profile(), overrides),
        simulate=True,
        seed=60 + SIGNAL_IN_PHASE.index((phase, sig)),
    )
    phases: list[str] = []
    sent = asyncio.Event()
    sub = pipeline.bus.subscribe(PhaseChange)

    async def watch() -> None:
        async for rec in sub:
            phases.append(rec.phase)
            if rec.phase == phase and not sent.is_set():
                sent.set()
                os.kill(os.getpid(), sig)

    with landing_on_signals(pipeline.interrupt):
        watcher = asyncio.create_task(watch())
        try:
            async with asyncio.timeout(PHASE_WALL_S + END_WALL_S):
                summary = await pipeline.run(autostart=True)
        finally:
            watcher.cancel()
            sub.close()
    assert sent.is_set(), f"never reached {phase}: {phases}"
    world = pipeline.world
    assert summary.signal == sig.name and summary.interrupted, summary
    assert summary.process_exit_status == (0 if summary.outcome == "perched" else 128 + sig)
    if phase in (Phase.PERCH_EXECUTION, Phase.COMPLETION):  # the catch may complete first
        assert summary.outcome in ("landed", "perched"), summary
    else:
        assert summary.outcome == "landed", summary
    if summary.outcome == "perched":
        assert world.attached
    else:
        assert phases[-2:] == ["landing", "landed"], phases
        assert world.drone.body.z < 0.05
    assert motors_off(world) and not world.crashed
