"""Whether a campaign run completed: a different question from how its flight ended."""

from __future__ import annotations

import enum


class RunStatus(enum.StrEnum):
    """How one campaign run went as a job (the flight's own ending is its ``Outcome``)."""

    COMPLETED = "completed"  # the pipeline returned a summary (any outcome)
    TIMEOUT = "timeout"  # the per-run time limit ended it
    FAILED = "failed"  # the harness failed: an exception outside the flight, a dead process
