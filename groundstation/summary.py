"""The end-of-run summary and the exit status that says what happened."""

from __future__ import annotations

import json
import signal
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from groundstation.vocabulary import EXIT_STATUS, Outcome


@dataclass
class RunSummary:
    outcome: Outcome
    reason: str = ""
    final_error_cm: float | None = None  # gear-to-target horizontal distance at attachment (truth)
    time_to_perch_s: float | None = None
    attempts: int = 0
    frames_seen: int = 0
    frames_dropped: int = 0
    frames_processed: int = 0
    setpoint_rate_hz: float = 0.0
    duration_s: float = 0.0
    seed: int | None = None
    uri: str = ""
    simulated: bool = False
    time_scale: float = 1.0
    min_battery_v: float | None = None
    phases: list[str] = field(default_factory=list)
    log_dir: str | None = None
    interrupted: bool = False  # Ctrl+C, a signal or a script's interrupt() ended the run
    signal: str | None = None  # the signal that did ("SIGTERM"), None for a call
    error: str | None = None  # an exception ended the run (after the safe exit)
    log_error: str | None = None  # the flight log could not be completed (the flight could)
    #: False: the link was lost for good before the drone's end state could be seen (the
    #: outcome says what the ground station did, not where the drone is).
    end_observed: bool = True

    @property
    def exit_status(self) -> int:
        if self.error is not None and self.outcome != Outcome.PERCHED:
            return EXIT_STATUS[Outcome.ERROR]
        try:
            return EXIT_STATUS[Outcome(self.outcome)]
        except ValueError:
            return EXIT_STATUS[Outcome.ERROR]

    @property
    def process_exit_status(self) -> int:
        """What ``groundstation fly`` exits with: 128 + the signal's number for a run a signal
        ended (130 for Ctrl+C) unless it perched, else :attr:`exit_status`."""
        if self.interrupted and self.outcome != Outcome.PERCHED:
            try:
                return 128 + int(signal.Signals[self.signal or "SIGINT"])
            except KeyError:
                return 128 + int(signal.SIGINT)
        return self.exit_status

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def write_json(self, path: Path) -> None:
        path.write_text(json.dumps(self.as_dict(), indent=2) + "\n", encoding="utf-8")
