"""Campaign progress: a bar on a terminal (runs done, success so far, time left), plain lines
otherwise (CI logs, a pipe), one per finished run."""

from __future__ import annotations

import sys
import time
from typing import Any, Self, TextIO

from groundstation.campaign.table import perched


class Progress:
    def __init__(self, total: int, already: int = 0, stream: TextIO | None = None):
        self.stream = stream or sys.stderr
        self.total = total
        self.done = already
        self.already = already
        self.counted = 0
        self.perched = 0
        self.flagged = 0
        self.t0 = time.monotonic()
        self._tty = False

    def __enter__(self) -> Self:
        self._tty = self.stream.isatty()
        if self._tty:
            self._draw()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._tty:
            print(file=self.stream, flush=True)

    def _draw(self) -> None:
        """One terminal line, redrawn in place: bar, runs done, success so far, time left."""
        width = 30
        filled = round(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        line = (
            f"dry runs [{bar}] {self.done}/{self.total} | {self._success()} "
            f"| left ~{_duration(self.eta_s())}"
        )
        print("\r" + line + "\x1b[K", end="", file=self.stream, flush=True)

    def _success(self) -> str:
        if not self.counted:
            return "success -"
        text = f"success {self.perched}/{self.counted} ({100 * self.perched / self.counted:.0f} %)"
        return text + (f", {self.flagged} flagged" if self.flagged else "")

    def eta_s(self) -> float | None:
        new = self.done - self.already
        if new <= 0:
            return None
        return (time.monotonic() - self.t0) / new * (self.total - self.done)

    def update(self, row: dict[str, Any], label: str) -> None:
        self.done += 1
        if row.get("counted"):
            self.counted += 1
            self.perched += perched(row)
        elif row.get("sim_ok") is False:
            self.flagged += 1
        if self._tty:
            self._draw()
            return
        eta = self.eta_s()
        err = row.get("final_error_cm")
        what = row.get("outcome") or row.get("status")
        if row.get("sim_ok") is False:
            what = f"{what} (flagged: sim behind)"
        print(
            f"[{self.done:{len(str(self.total))}d}/{self.total}] seed {row.get('seed')} {label}: "
            f"{what}"
            + (f" {err:.2f} cm" if isinstance(err, float) else "")
            + f" | {self._success()} | left ~{_duration(eta)}",
            file=self.stream,
            flush=True,
        )


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"
