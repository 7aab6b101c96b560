"""The results table: one CSV row per run, appended (and synced) the moment a run finishes.

CSV, not Parquet: a row goes to disk on its own with one ``write`` + ``fsync``, so a campaign
killed at any point loses at most the runs in flight, and the file opens in anything. A row cut
off by the kill (no final newline) is dropped on the next start and its run done again. The
condition columns hold JSON values (numbers, lists), every other column a plain value.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

from groundstation.campaign.spec import CampaignSpecError
from groundstation.campaign.status import RunStatus
from groundstation.vocabulary import Outcome

#: Columns before the condition columns, and after them.
HEAD = ["key", "cell"]
TAIL = [
    "seed",
    "status",
    "outcome",
    "counted",  # counts towards the success rates: completed, with a healthy simulator
    "sim_ok",  # the simulator kept up with its clock (no lag skips)
    "sim_lag_skips",
    "load_start",
    "load_end",
    "final_error_cm",
    "time_to_perch_s",
    "attempts",
    "frames_seen",
    "frames_dropped",
    "setpoint_rate_hz",
    "duration_s",
    "wall_s",
    "real_time_factor",  # simulated s per wall s, over the clock's scale (1.0: kept up)
    "isolated",  # the run's process started from the pristine template state
    "worker",
    "reason",
    "error",
    "replay",
]
INT_COLUMNS = {"cell", "seed", "sim_lag_skips", "attempts", "frames_seen", "frames_dropped"}
FLOAT_COLUMNS = {
    "load_start",
    "load_end",
    "final_error_cm",
    "time_to_perch_s",
    "setpoint_rate_hz",
    "duration_s",
    "wall_s",
    "real_time_factor",
}
BOOL_COLUMNS = {"counted", "sim_ok", "isolated"}


def columns(condition_keys: list[str]) -> list[str]:
    clash = [k for k in condition_keys if k in HEAD or k in TAIL]
    if clash:
        raise ValueError(f"condition names clash with table columns: {clash}")
    return [*HEAD, *condition_keys, *TAIL]


def finish_row(
    raw: dict[str, Any],
    *,
    cell: int,
    conditions: dict[str, Any],
    replay: str,
    time_scale: float,
) -> dict[str, Any]:
    """A worker's raw row plus what the plan knows, and the derived health columns."""
    row = dict(raw)
    row.pop("state_after", None)
    row.pop("output_tail", None)
    row.update(conditions)
    row["cell"] = cell
    row["replay"] = replay
    skips = row.get("sim_lag_skips")
    row["sim_ok"] = skips == 0 if skips is not None else None
    row["counted"] = row.get("status") == RunStatus.COMPLETED and row["sim_ok"] is True
    duration, wall = row.get("duration_s"), row.get("wall_s")
    if duration and wall:
        row["real_time_factor"] = round(float(duration) / (float(wall) * time_scale), 3)
    return row


def perched(row: dict[str, Any]) -> bool:
    return bool(row.get("counted")) and row.get("outcome") == Outcome.PERCHED


# ---- the file ---------------------------------------------------------------------------------


def _cell_text(column: str, value: Any, conditions: set[str]) -> str:
    if value is None:
        return ""
    if column in conditions:
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parse(column: str, text: str, conditions: set[str]) -> Any:
    if text == "":
        return None
    if column in conditions:
        return json.loads(text)
    if column in INT_COLUMNS:
        return int(text)
    if column in FLOAT_COLUMNS:
        return float(text)
    if column in BOOL_COLUMNS:
        return text == "true"
    return text


class ResultsTable:
    """``results.csv`` of one campaign: resume-safe appends, typed reads."""

    def __init__(self, path: Path, condition_keys: list[str]):
        self.path = path
        self.conditions = set(condition_keys)
        self.columns = columns(condition_keys)

    def _repair(self) -> None:
        """Drop a last line cut off by a kill (the file must end with a newline)."""
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            cut = data.rfind(b"\n") + 1
            with self.path.open("r+b") as fh:
                fh.truncate(cut)

    def read(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        self._repair()
        with self.path.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                return []
            if header != self.columns:
                raise CampaignSpecError(
                    self.path,
                    [
                        (
                            "its columns are not this campaign's (another spec wrote it): "
                            "use another --out folder"
                        ),
                        f"columns: {', '.join(header)}",
                    ],
                )
            return [
                {c: _parse(c, t, self.conditions) for c, t in zip(header, line, strict=True)}
                for line in reader
                if len(line) == len(header)
            ]

    def append(self, row: dict[str, Any]) -> None:
        new = not self.path.exists() or self.path.stat().st_size == 0
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        if new:
            writer.writerow(self.columns)
        writer.writerow([_cell_text(c, row.get(c), self.conditions) for c in self.columns])
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, buf.getvalue().encode("utf-8"))
            os.fsync(fd)
        finally:
            os.close(fd)
