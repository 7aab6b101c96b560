"""Every campaign run in its own process: the process-global state of one run never reaches
the next, a run past its time limit is killed and recorded, a run that dies is recorded."""

import os
import signal
import time

import pytest

from groundstation.campaign import isolation
from groundstation.campaign.isolation import Template, fork_and_run
from groundstation.campaign.plan import plan_campaign
from groundstation.campaign.spec import spec_from_dict
from groundstation.campaign.status import RunStatus


def _double(task):
    return {"value": task["x"] * 2, "pid": os.getpid()}


def _hang(task):
    time.sleep(120)
    return {}


def _die(task):
    os.kill(os.getpid(), signal.SIGKILL)
    return {}


TASK = {"key": "k", "seed": 7, "x": 21}


def test_the_child_runs_in_another_process_and_its_row_comes_back():
    row = fork_and_run(_double, TASK, limit_s=30)
    assert row["value"] == 42 and row["key"] == "k" and row["seed"] == 7
    assert row["pid"] != os.getpid()


def test_a_run_past_its_time_limit_is_killed_and_recorded_as_a_timeout(monkeypatch):
    monkeypatch.setattr(isolation, "GRACE_S", 0.5)
    t0 = time.monotonic()
    row = fork_and_run(_hang, TASK, limit_s=0.5)
    assert row["status"] == RunStatus.TIMEOUT and "time limit" in row["reason"]
    assert row["key"] == "k" and row["seed"] == 7
    assert time.monotonic() - t0 < 30  # killed, not waited for


def test_a_run_whose_process_dies_is_recorded_as_failed():
    row = fork_and_run(_die, TASK, limit_s=30)
    assert row["status"] == RunStatus.FAILED and "SIGKILL" in row["error"]


def test_runs_do_not_inherit_dasks_malloc_setting():
    # Dask's nanny sets MALLOC_TRIM_THRESHOLD_ for its workers, which made every frame-sized
    # array a fresh mmap: 1.5x the CPU per frame (benchmark in docs/campaign.md).
    env = isolation.template_env({"MALLOC_TRIM_THRESHOLD_": "65536", "PATH": "/bin"})
    assert "MALLOC_TRIM_THRESHOLD_" not in env and env["PATH"] == "/bin"
    assert env["OPENBLAS_NUM_THREADS"] == "1"


@pytest.mark.slow
def test_two_runs_in_one_worker_share_no_process_state():
    """Each run leaves drivers in cflib's list (what the next run in a shared process would
    find; its world the composition layer forgets at close); each run nevertheless starts from
    the template's pristine state, with no event loop."""
    spec = spec_from_dict(
        {
            "runs_per_cell": 2,
            "time_scale": 4.0,
            "time_limit_s": 10.0,  # wall seconds: long enough to build a world on a loaded machine
            "fixed": {"start_below_m": 0.6},
        }
    )
    plan = plan_campaign(spec)
    template = Template()
    try:
        rows = [template.run(run.task()) for run in plan.runs]
    finally:
        template.close()
    pristine = template.pristine
    assert pristine["sim_worlds"] == [] and pristine["cflib_drivers"] == []
    assert pristine["event_loop"] is False and pristine["threads"] == 1
    for run, row in zip(plan.runs, rows, strict=True):
        assert row["key"] == run.key and row["status"] in set(RunStatus)
        assert row["isolated"] is True, row
        left = row["state_after"]
        assert left["sim_worlds"] == []  # the rig unregistered the world it built
        assert "SimDriver" in left["cflib_drivers"] and "RadioDriver" in left["cflib_drivers"]
    assert not template.alive()
