"""The preflight's rows, its table and its JSON; the exit status is 0 only when nothing fails."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

from groundstation.vocabulary import CheckStatus


@dataclass(frozen=True, slots=True)
class CheckRow:
    """One measured item: ``value`` is what was read, ``detail`` what to do about it."""

    name: str
    status: CheckStatus
    value: str
    detail: str = ""
    elapsed_s: float = 0.0

    @classmethod
    def skipped(cls, name: str, because: str) -> CheckRow:
        return cls(name, CheckStatus.SKIP, f"not measured: {because}")


@dataclass
class PreflightReport:
    uri: str | None
    profile: str | None
    rows: list[CheckRow] = field(default_factory=list)

    @property
    def failed(self) -> list[CheckRow]:
        return [r for r in self.rows if r.status is CheckStatus.FAIL]

    @property
    def exit_status(self) -> int:
        return 1 if self.failed else 0

    def counts(self) -> dict[str, int]:
        return {s.value: sum(r.status is s for r in self.rows) for s in CheckStatus}

    def as_dict(self) -> dict[str, Any]:
        rows = [{**asdict(r), "status": r.status.value} for r in self.rows]
        for row in rows:
            row["elapsed_s"] = round(row["elapsed_s"], 3)
        return {
            "ok": not self.failed,
            "exit_status": self.exit_status,
            "uri": self.uri,
            "profile": self.profile,
            "counts": self.counts(),
            "rows": rows,
        }

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), indent=2)

    def table(self) -> str:
        """A plain-text table: a row per check, what to do under each warn and fail."""
        name_w = max(len("check"), *(len(r.name) for r in self.rows))
        lines = [f"{'check':<{name_w}}  status  measured", f"{'-' * name_w}  ------  --------"]
        for r in self.rows:
            lines.append(f"{r.name:<{name_w}}  {r.status.value:<6}  {r.value}")
            if r.detail and r.status in (CheckStatus.WARN, CheckStatus.FAIL):
                lines.append(f"{'':<{name_w}}          -> {r.detail}")
        c = self.counts()
        verdict = "ready to fly" if not self.failed else "NOT ready: fix the failed rows"
        lines.append(
            f"{c['pass']} pass, {c['warn']} warn, {c['fail']} fail, {c['skip']} skipped: {verdict}"
        )
        return "\n".join(lines)
