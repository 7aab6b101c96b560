"""Whole campaigns from the command line: killed and resumed, and on a separately started Dask
scheduler with two workers (all on localhost, torn down at the end)."""

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from groundstation.campaign.status import RunStatus

pytestmark = pytest.mark.slow

SPEC = """
name = "ci"
runs_per_cell = 2
time_scale = 5.0
time_limit_s = 8

[fixed]
start_below_m = 0.4

[grid]
"sim.radio_latency_ms" = [0.0, 20.0]
"""
RUNS = 4
QUIET = {"capture_output": True, "text": True}
CAMPAIGN = [sys.executable, "-m", "groundstation", "campaign"]
DASK = str(Path(sys.executable).parent / "dask")


def _rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(timeout=30)


def test_a_killed_campaign_finishes_on_the_next_start_without_repeating_runs(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    table = out / "results.csv"
    argv = [*CAMPAIGN, str(spec), "--workers", "1", "--out", str(out)]
    log = (tmp_path / "first.log").open("w")
    first = subprocess.Popen(argv, stdout=log, stderr=log, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while len(_rows(table)) < 1 and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
    finally:
        _stop(first)  # SIGKILL to the whole campaign: cluster, workers, runs
    before = table.read_text().splitlines()
    done = len(before) - 1
    assert 1 <= done < RUNS, (tmp_path / "first.log").read_text()
    second = subprocess.run(
        [*argv[:-4], "--workers", "2", *argv[-2:]], check=False, **QUIET, timeout=280
    )
    assert second.returncode == 0, second.stderr
    assert f"({done} already done)" in second.stderr
    after = table.read_text().splitlines()
    assert after[: len(before)] == before  # the runs done before the kill are kept as they were
    rows = _rows(table)
    assert len(rows) == RUNS and len({r["key"] for r in rows}) == RUNS
    assert all(r["status"] in set(RunStatus) for r in rows)
    assert (out / "report.md").is_file() and (out / "report.png").is_file()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_same_spec_runs_on_a_separately_started_scheduler_and_two_workers(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = (tmp_path / "dask.log").open("w")
    procs = [
        subprocess.Popen(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=logs,
            stderr=logs,
            start_new_session=True,
        )
    ]
    try:
        for _ in range(2):
            worker = [DASK, "worker", address, "--nthreads", "1", "--no-dashboard"]
            worker += ["--memory-limit", "0", "--host", "127.0.0.1"]
            procs.append(subprocess.Popen(worker, stdout=logs, stderr=logs, start_new_session=True))
        from distributed import Client

        with Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=120)
        out = tmp_path / "out"
        result = subprocess.run(
            [*CAMPAIGN, str(spec), "--scheduler", address, "--out", str(out)],
            check=False,
            **QUIET,
            timeout=240,
        )
        assert result.returncode == 0, result.stderr + (tmp_path / "dask.log").read_text()
        assert "on 2 workers" in result.stderr
        rows = _rows(out / "results.csv")
        assert len(rows) == RUNS and len({r["key"] for r in rows}) == RUNS
        assert len({r["worker"] for r in rows}) == 2  # both workers flew
        assert all(r["status"] in set(RunStatus) for r in rows)
        assert all(r["isolated"] == "true" for r in rows if r["status"] != RunStatus.TIMEOUT)
    finally:
        for proc in reversed(procs):
            _stop(proc)
