"""Per-cell figures of a campaign: success rate with a confidence interval, errors, times."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.campaign.status import RunStatus
from groundstation.campaign.table import perched

Z_95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (sound at 0 %, 100 % and small n)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


@dataclass
class CellFigures:
    runs: int = 0  # rows recorded
    counted: int = 0  # completed with a healthy simulator
    perched: int = 0
    flagged: int = 0  # the simulator fell behind: not counted
    timeouts: int = 0
    failed: int = 0  # harness failures
    outcomes: dict[str, int] = field(default_factory=dict)
    errors_cm: list[float] = field(default_factory=list)
    times_s: list[float] = field(default_factory=list)

    @property
    def rate(self) -> float | None:
        return self.perched / self.counted if self.counted else None

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.perched, self.counted)

    def add(self, row: dict[str, Any]) -> None:
        self.runs += 1
        status = row.get("status")
        if status == RunStatus.TIMEOUT:
            self.timeouts += 1
        elif status == RunStatus.FAILED:
            self.failed += 1
        elif not row.get("sim_ok"):
            self.flagged += 1
        if row.get("counted"):
            self.counted += 1
            outcome = str(row.get("outcome"))
            self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1
        if perched(row):
            self.perched += 1
            if row.get("final_error_cm") is not None:
                self.errors_cm.append(float(row["final_error_cm"]))
            if row.get("time_to_perch_s") is not None:
                self.times_s.append(float(row["time_to_perch_s"]))

    def error_pct(self, q: float) -> float | None:
        return _pct(self.errors_cm, q)

    def time_pct(self, q: float) -> float | None:
        return _pct(self.times_s, q)


def figures(rows: list[dict[str, Any]]) -> CellFigures:
    out = CellFigures()
    for row in rows:
        out.add(row)
    return out


def by_cell(rows: list[dict[str, Any]]) -> dict[int, CellFigures]:
    cells: dict[int, CellFigures] = {}
    for row in rows:
        cells.setdefault(int(row["cell"]), CellFigures()).add(row)
    return cells


def by_axes(
    rows: list[dict[str, Any]], x: str, y: str | None
) -> dict[tuple[Any, Any], CellFigures]:
    """Figures per (x, y) value pair, pooled over every other grid key."""
    out: dict[tuple[Any, Any], CellFigures] = {}
    for row in rows:
        k = (_hashable(row.get(x)), _hashable(row.get(y)) if y else None)
        out.setdefault(k, CellFigures()).add(row)
    return out


def _hashable(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value
