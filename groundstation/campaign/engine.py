"""Run a planned campaign on Dask: a LocalCluster by default, an existing cluster by address.

One Dask task per run (``isolation.run_isolated``), submitted in plan order; rows are appended
to the table as the tasks finish, so a killed campaign loses only the runs in flight and a new
start skips every run already in the table (same spec hash, cell and seed). Workers run one
task at a time each (``threads_per_worker=1`` locally): a dry run is real-time work on one core,
and two side by side in one core would starve each other's clocks. Local workers are threads
of this process, each holding its own template process (the runs are forked from those).
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.campaign.plan import CampaignPlan, PlannedRun
from groundstation.campaign.progress import Progress
from groundstation.campaign.spec import CampaignSpecError
from groundstation.campaign.status import RunStatus
from groundstation.campaign.table import ResultsTable
from groundstation.vocabulary import Outcome

TABLE = "results.csv"
PLAN = "plan.json"
LOGS = "logs"


class CampaignInterrupted(KeyboardInterrupt):
    """Ctrl+C / SIGTERM during a campaign: the table holds every run that finished."""


@dataclass
class CampaignResult:
    rows: list[dict[str, Any]]  # every row of this campaign in the table (old and new)
    new_runs: int
    skipped: int  # already in the table at start
    wall_s: float
    workers: int  # distinct workers that ran the new runs


def table_for(plan: CampaignPlan, out: Path) -> ResultsTable:
    return ResultsTable(out / TABLE, plan.spec.varied_keys)


def existing_rows(plan: CampaignPlan, out: Path) -> list[dict[str, Any]]:
    """Rows of this plan already in ``out`` (an error if another spec wrote the table)."""
    rows = table_for(plan, out).read()
    foreign = [r["key"] for r in rows if not str(r["key"]).startswith(plan.spec_hash + ":")]
    if foreign:
        raise CampaignSpecError(
            out / TABLE,
            [
                (
                    f"{len(foreign)} rows come from another spec (hash {str(foreign[0]).split(':')[0]},"
                    f" this spec is {plan.spec_hash}): use another --out folder, or delete the table"
                ),
            ],
        )
    planned = {r.key for r in plan.runs}
    return [r for r in rows if r["key"] in planned]


@contextmanager
def dask_client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """A client on a new LocalCluster of ``workers`` processes, or on ``scheduler``."""
    from distributed import Client, LocalCluster

    for name in ("distributed", "tornado", "bokeh"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if scheduler is not None:
        with Client(scheduler, timeout="30s") as client:  # type: ignore[no-untyped-call]
            yield client
        return
    n = workers or os.cpu_count() or 1
    with (
        LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=n,
            threads_per_worker=1,
            # Workers as threads of this process: the runs are processes of their own anyway
            # (isolation.py), and worker processes would only add their start-up (importing
            # Dask and the package again) to every campaign.
            processes=False,
            dashboard_address=None,
            memory_limit=0,  # the runs live in child processes Dask does not see
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,  # type: ignore[no-untyped-call]
    ):
        yield client


def run_campaign(
    plan: CampaignPlan,
    out: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    show_progress: bool = True,
) -> CampaignResult:
    """Run every run of ``plan`` not yet in ``out/results.csv``; returns all of its rows."""
    # Deferred: Dask and the fork server load only when a campaign runs, not on --report-only.
    import time

    from distributed import as_completed

    from groundstation.campaign.isolation import abort_all, run_isolated

    out.mkdir(parents=True, exist_ok=True)
    table = table_for(plan, out)
    rows = existing_rows(plan, out)
    done = {r["key"] for r in rows}
    pending = [r for r in plan.runs if r.key not in done]
    _write_plan(plan, out)
    t0 = time.monotonic()
    if pending:
        progress = Progress(len(plan.runs), already=len(done))
        with dask_client(workers, scheduler) as client:
            by_key: dict[str, PlannedRun] = {}
            futures = []
            for run in pending:
                fut = client.submit(run_isolated, run.task(), key=f"dryrun-{run.key}", pure=False)
                by_key[fut.key] = run
                futures.append(fut)
            try:
                with progress if show_progress else _nothing():
                    for fut in as_completed(futures):  # type: ignore[no-untyped-call]
                        run = by_key[fut.key]
                        raw = _result(fut, run)
                        _keep_output(raw, run, out)
                        row = run.finish(raw, plan.spec.time_scale)
                        table.append(row)
                        rows.append(row)
                        if show_progress:
                            progress.update(row, plan.cell_label(run.cell))
            except KeyboardInterrupt:
                client.cancel(futures)
                abort_all()  # local workers' runs end now, not when they would have
                raise CampaignInterrupted(
                    f"{len(rows)} of {len(plan.runs)} runs are in {out / TABLE}; "
                    "run the same command again to finish the others"
                ) from None
    workers_used = {r.get("worker") for r in rows[len(done) :] if r.get("worker")}
    n_workers = len(workers_used)
    order = {r.key: i for i, r in enumerate(plan.runs)}
    rows.sort(key=lambda r: order.get(r["key"], 0))
    return CampaignResult(rows, len(pending), len(done), time.monotonic() - t0, n_workers)


def _result(fut: Any, run: PlannedRun) -> dict[str, Any]:
    try:
        return dict(fut.result())
    except Exception as exc:  # noqa: BLE001 - a lost worker is a recorded failure, never a lost run
        error = f"Dask task failed: {type(exc).__name__}: {exc}"
        return {
            "key": run.key,
            "seed": run.seed,
            "status": RunStatus.FAILED,
            "error": error,
            "reason": error,
        }


def _keep_output(raw: dict[str, Any], run: PlannedRun, out: Path) -> None:
    """The output of a run that did not perch goes to ``logs/seed-N.log`` next to the table."""
    text = raw.get("output_tail")
    if not text or (
        raw.get("status") == RunStatus.COMPLETED and raw.get("outcome") == Outcome.PERCHED
    ):
        return
    folder = out / LOGS
    folder.mkdir(exist_ok=True)
    (folder / f"seed-{run.seed}.log").write_text(f"{run.replay}\n\n{text}", encoding="utf-8")


@contextmanager
def _nothing() -> Iterator[None]:
    yield


def _write_plan(plan: CampaignPlan, out: Path) -> None:
    """What was asked, next to the table (the report reads the spec itself)."""
    data = {
        "spec_hash": plan.spec_hash,
        "spec": plan.spec.model_dump(mode="json"),
        "cells": plan.cells,
        "runs": len(plan.runs),
    }
    (out / PLAN).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
