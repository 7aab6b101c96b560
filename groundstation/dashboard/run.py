"""``run_dashboard``: what ``groundstation fly`` calls when a terminal is attached."""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator
from typing import Any

from groundstation.dashboard.app import DashboardApp, PipelineLike
from groundstation.summary import RunSummary
from groundstation.vocabulary import Outcome

#: Loggers whose messages already reach the dashboard as bus events.
ON_THE_BUS = ("groundstation.pipeline",)


class _EventLogHandler(logging.Handler):
    """Warnings from other modules (radio, cflib threads) go to the event log, thread-safely."""

    def __init__(self, app: DashboardApp):
        super().__init__(level=logging.WARNING)
        self.app = app

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith(ON_THE_BUS):
            return
        try:
            text = f"{record.name}: {record.getMessage()}"
            level = "error" if record.levelno >= logging.ERROR else "warning"
            loop = getattr(self.app, "_loop", None)
            if loop is not None and not loop.is_closed():
                loop.call_soon_threadsafe(self.app.view.note, self.app.clock.now(), level, text)
        except Exception:  # noqa: BLE001 - a log line must never break the flight
            self.handleError(record)


@contextlib.contextmanager
def _logs_into(app: DashboardApp) -> Iterator[None]:
    """While the app owns the terminal, console log handlers would scribble over it."""
    root = logging.getLogger()
    console = [
        h
        for h in root.handlers
        if isinstance(h, logging.StreamHandler)
        and getattr(h, "stream", None) in (sys.stderr, sys.stdout, sys.__stderr__, sys.__stdout__)
    ]
    handler = _EventLogHandler(app)
    for h in console:
        root.removeHandler(h)
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        for h in console:
            root.addHandler(h)


async def run_dashboard(
    pipeline: PipelineLike, *, autostart: bool = False, **run_options: Any
) -> RunSummary:
    """Run the pipeline under the dashboard and return its summary.

    The pipeline runs in the same event loop as the app (a task the app starts on mount). When
    the operator quits, or the app stops for any other reason, the run is brought to its safe
    end (quit lands first) before this returns. ``run_options`` go to ``App.run_async``
    (tests pass ``headless``, ``size`` and ``auto_pilot``).
    """
    app = DashboardApp(pipeline, autostart=autostart)
    try:
        with _logs_into(app):
            await app.run_async(**run_options)
    finally:
        summary = await app.finish_pipeline()
    if app.pipeline_error is not None:
        raise app.pipeline_error
    if summary is None:
        return RunSummary(outcome=Outcome.ABORTED, reason="dashboard closed before the run ended")
    return summary
