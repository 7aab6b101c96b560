"""What the dashboard shows, computed from bus records without any UI code.

The Textual widgets only paint what this module decides: which phase is current, the error and
its history, and every link-health figure with its warning level. Keeping the judgement here
(pure Python, no textual import) lets it be tested record by record, and keeps the widgets thin.
The app feeds records in as they are drained from the bus and calls :meth:`TelemetryView.sample`
once per refresh, so the cost is per refresh, never per record.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

from groundstation.dashboard.settings import DashboardSettings
from groundstation.frames import PoseError
from groundstation.records import (
    BatteryState,
    EstimateRecord,
    Event,
    FrameDetections,
    LinkState,
    PhaseChange,
    PlannerTick,
    SimTruth,
    SupervisorState,
    TrackStatus,
)
from groundstation.vocabulary import OTHER_PHASES, PAPER_PHASES, EventLevel, Phase

#: The paper's seven phases, in flight order (the strip).
SEVEN_PHASES: tuple[Phase, ...] = PAPER_PHASES
#: Phases in which the camera is expected to see the target (detection rate matters).
TRACKING_PHASES = frozenset({Phase.POSE_ESTIMATION, Phase.ALIGNMENT, Phase.ASCEND})


def phase_names() -> tuple[tuple[Phase, ...], tuple[Phase, ...]]:
    """(strip phases, other phases): the paper's seven, then the safety and terminal ones."""
    return PAPER_PHASES, OTHER_PHASES


PHASE_LABELS: dict[str, str] = {
    Phase.APPROACH: "1 approach",
    Phase.SEARCH: "2 search",
    Phase.POSE_ESTIMATION: "3 pose est.",
    Phase.ALIGNMENT: "4 align",
    Phase.ASCEND: "5 ascend",
    Phase.PERCH_EXECUTION: "6 perch",
    Phase.COMPLETION: "7 complete",
}


class Level(str, enum.Enum):
    """How a figure is painted: no data yet, fine, past a warning threshold, or a fault."""

    IDLE = "idle"
    OK = "ok"
    WARN = "warn"
    ERROR = "error"


@dataclass(frozen=True, slots=True)
class Reading:
    key: str
    label: str
    value: str
    level: Level


class LogKind(enum.StrEnum):
    """Event-log lines that are not pipeline events of some level."""

    PHASE = "phase"  # a phase change
    OPERATOR = "operator"  # an operator request


@dataclass(frozen=True, slots=True)
class LogLine:
    time_s: float
    level: EventLevel | LogKind
    text: str


class WindowCounter:
    """Processed frames (and how many had a detection) over the last ``window_s`` seconds."""

    def __init__(self, window_s: float):
        self.window_s = window_s
        self._items: deque[tuple[float, int, bool]] = deque()

    def add(self, time_s: float, frame_index: int, detected: bool) -> None:
        self._items.append((time_s, frame_index, detected))

    def trim(self, now_s: float) -> None:
        while self._items and self._items[0][0] < now_s - self.window_s:
            self._items.popleft()

    def camera_rate_hz(self) -> float | None:
        """Camera frames per second from the frame counter (counts frames vision skipped too)."""
        if len(self._items) < 2:
            return None
        (t0, i0, _), (t1, i1, _) = self._items[0], self._items[-1]
        return (i1 - i0) / (t1 - t0) if t1 > t0 else None

    def processed_rate_hz(self) -> float | None:
        if len(self._items) < 2:
            return None
        t0, t1 = self._items[0][0], self._items[-1][0]
        return (len(self._items) - 1) / (t1 - t0) if t1 > t0 else None

    def detection_pct(self) -> float | None:
        if not self._items:
            return None
        return 100.0 * sum(1 for _, _, d in self._items if d) / len(self._items)


class TelemetryView:
    """The newest value of everything the dashboard shows, plus short histories."""

    def __init__(
        self,
        settings: DashboardSettings,
        *,
        planner_rate_hz: float,
        camera_rate_hz: float,
        start_time_s: float = 0.0,
    ):
        self.settings = settings
        self.planner_rate_hz = planner_rate_hz
        self.camera_rate_hz = camera_rate_hz
        self.start_time_s = start_time_s
        self.phase: str | None = None
        self.previous_phase: str | None = None
        self.reason = ""
        self.attempt = 0
        self.phase_since_s: float | None = None
        self.tick: PlannerTick | None = None
        self.estimate: EstimateRecord | None = None
        self.link: LinkState | None = None
        self.battery: BatteryState | None = None
        self.supervisor: SupervisorState | None = None
        self.truth: SimTruth | None = None
        self.last_frame_time_s: float | None = None
        self.frames = WindowCounter(settings.rate_window_s)
        self.history: deque[tuple[float, PoseError]] = deque()
        self._last_sampled_capture_s: float | None = None
        self.pending_log: list[LogLine] = []
        #: Set by the app: the camera is open and frames are due (stale frames only warn then).
        self.camera_expected = True

    # ---- input ---------------------------------------------------------------------------

    def ingest(self, record: object) -> None:
        if isinstance(record, PlannerTick):
            self.tick = record
            if self.phase is None or record.phase != self.phase:
                # Ticks may arrive before (or without) the PhaseChange on a coalesced stream.
                self.phase = record.phase
                self.phase_since_s = record.time_s - record.time_in_phase_s
            self.attempt = record.attempt
        elif isinstance(record, PhaseChange):
            self.previous_phase = record.previous
            self.phase = record.phase
            self.reason = record.reason
            self.attempt = record.attempt
            self.phase_since_s = record.time_s
            arrow = f"{record.previous} -> " if record.previous else ""
            reason = f": {record.reason}" if record.reason else ""
            self.pending_log.append(
                LogLine(record.time_s, LogKind.PHASE, f"{arrow}{record.phase}{reason}")
            )
        elif isinstance(record, EstimateRecord):
            self.estimate = record
        elif isinstance(record, FrameDetections):
            self.frames.add(record.capture_time_s, record.frame_index, bool(record.measurements))
            if self.last_frame_time_s is None or record.capture_time_s > self.last_frame_time_s:
                self.last_frame_time_s = record.capture_time_s
        elif isinstance(record, LinkState):
            self.link = record
        elif isinstance(record, BatteryState):
            self.battery = record
        elif isinstance(record, SupervisorState):
            self.supervisor = record
        elif isinstance(record, SimTruth):
            self.truth = record
        elif isinstance(record, Event):
            level = LogKind.OPERATOR if record.text.startswith("operator") else record.level
            self.pending_log.append(LogLine(record.time_s, level, record.text))

    def note(self, time_s: float, level: EventLevel, text: str) -> None:
        """A line from the dashboard itself (e.g. a refused key)."""
        self.pending_log.append(LogLine(time_s, level, text))

    def drain_log(self) -> list[LogLine]:
        lines, self.pending_log = self.pending_log, []
        return lines

    def sample(self, now_s: float) -> None:
        """Once per refresh: extend the error history with a fresh estimate, trim windows."""
        self.frames.trim(now_s)
        est = self.estimate
        if (
            est is not None
            and est.merged is not None
            and est.capture_time_s != self._last_sampled_capture_s
        ):
            self._last_sampled_capture_s = est.capture_time_s
            self.history.append((est.capture_time_s, est.merged))
        while self.history and self.history[0][0] < now_s - self.settings.history_s:
            self.history.popleft()

    # ---- derived figures -------------------------------------------------------------------

    def time_in_phase_s(self, now_s: float) -> float | None:
        if self.tick is not None and self.tick.phase == self.phase:
            return self.tick.time_in_phase_s
        if self.phase_since_s is not None:
            return max(0.0, now_s - self.phase_since_s)
        return None

    def error(self) -> PoseError | None:
        """The merged estimate; the planner's own (predicted) error when no estimate came yet."""
        if self.estimate is not None:
            return self.estimate.merged
        return self.tick.error if self.tick is not None else None

    def estimate_age_s(self, now_s: float) -> float | None:
        if self.estimate is not None:
            return max(0.0, now_s - self.estimate.capture_time_s)
        return self.tick.estimate_age_s if self.tick is not None else None

    def tracks(self) -> list[tuple[str, TrackStatus, int]]:
        if self.estimate is None:
            return []
        return [(name, t.status, t.missed_frames) for name, t in self.estimate.tracks.items()]

    def history_series(self) -> dict[str, list[float]]:
        errs = [e for _, e in self.history]
        return {
            "x_cm": [e.x_cm for e in errs],
            "y_cm": [e.y_cm for e in errs],
            "z_cm": [e.z_cm for e in errs],
            "psi_deg": [e.psi_deg for e in errs],
        }

    def flying(self) -> bool:
        return self.phase is not None and self.phase not in (
            "landed",
            "perched",
            "aborted",
            "crashed",
        )

    def link_health(self, now_s: float) -> list[Reading]:
        """Every link-health figure with its level against the profile's thresholds."""
        s = self.settings
        out: list[Reading] = []
        link = self.link
        if link is None:
            for key, label in (
                ("link", "link"),
                ("rssi", "uplink RSSI"),
                ("latency", "latency"),
                ("packet_age", "last packet"),
                ("setpoint_rate", "setpoint rate"),
            ):
                out.append(Reading(key, label, "--", Level.IDLE))
        else:
            if not link.connected:
                out.append(
                    Reading("link", "link", f"LOST ({link.link_quality_pct:.0f}%)", Level.ERROR)
                )
            else:
                q = link.link_quality_pct
                out.append(
                    Reading(
                        "link",
                        "link",
                        f"{q:.0f}%",
                        Level.WARN if q < s.warn_link_quality_pct else Level.OK,
                    )
                )
            r = link.uplink_rssi_dbm
            out.append(
                Reading(
                    "rssi",
                    "uplink RSSI",
                    "--" if r is None else f"{r:.0f} dBm",
                    Level.IDLE
                    if r is None
                    else Level.WARN
                    if r < s.warn_uplink_rssi_dbm
                    else Level.OK,
                )
            )
            lat = link.latency_ms
            out.append(
                Reading(
                    "latency",
                    "latency",
                    "--" if lat is None else f"{lat:.0f} ms",
                    Level.IDLE
                    if lat is None
                    else Level.WARN
                    if lat > s.warn_latency_ms
                    else Level.OK,
                )
            )
            age = link.last_packet_age_s
            out.append(
                Reading(
                    "packet_age",
                    "last packet",
                    f"{age * 1000:.0f} ms",
                    Level.WARN if age > s.warn_packet_age_s else Level.OK,
                )
            )
            rate = link.setpoint_rate_hz
            target = s.warn_setpoint_rate_fraction * self.planner_rate_hz
            streaming = self.flying() and self.phase not in ("landing",)
            level = (
                Level.WARN if streaming and rate < target else Level.OK if rate > 0 else Level.IDLE
            )
            out.append(
                Reading(
                    "setpoint_rate",
                    "setpoint rate",
                    f"{rate:.1f}/{self.planner_rate_hz:.0f} Hz",
                    level,
                )
            )
        b = self.battery
        if b is None:
            out.append(Reading("battery", "battery", "--", Level.IDLE))
        else:
            bad = (
                b.low
                or b.voltage_v < s.warn_battery_v
                or b.power_state in ("low_power", "shutdown")
            )
            out.append(
                Reading(
                    "battery",
                    "battery",
                    f"{b.voltage_v:.2f} V {b.power_state}",
                    Level.WARN if bad else Level.OK,
                )
            )
        sup = self.supervisor
        if sup is None:
            out.append(Reading("supervisor", "supervisor", "--", Level.IDLE))
        else:
            flags = [
                name
                for name, on in (
                    ("CRASHED", sup.crashed),
                    ("TUMBLED", sup.tumbled),
                    ("LOCKED", sup.locked),
                    ("armed", sup.armed),
                    ("flying", sup.flying),
                    ("can fly", sup.can_fly and not sup.flying),
                )
                if on
            ]
            fault = sup.crashed or sup.tumbled or sup.locked
            out.append(
                Reading(
                    "supervisor",
                    "supervisor",
                    " ".join(flags) or "idle",
                    Level.ERROR if fault else Level.OK,
                )
            )
        cam = self.frames.camera_rate_hz()
        out.append(
            Reading(
                "camera_rate",
                "camera",
                "--" if cam is None else f"{cam:.1f}/{self.camera_rate_hz:.0f} fps",
                Level.IDLE
                if cam is None or not self.camera_expected
                else Level.WARN
                if cam < s.warn_camera_rate_fraction * self.camera_rate_hz
                else Level.OK,
            )
        )
        pct = self.frames.detection_pct()
        proc = self.frames.processed_rate_hz()
        expecting = self.phase in TRACKING_PHASES
        out.append(
            Reading(
                "detection_rate",
                "detections",
                "--" if pct is None else f"{pct:.0f}% of {proc or 0:.0f} fps",
                Level.IDLE
                if pct is None or not self.camera_expected
                else Level.WARN
                if expecting and pct < s.warn_detection_rate_pct
                else Level.OK,
            )
        )
        if self.last_frame_time_s is None:
            out.append(Reading("frame_age", "frame age", "--", Level.IDLE))
        else:
            fa = max(0.0, now_s - self.last_frame_time_s)
            level = (
                Level.IDLE
                if not self.camera_expected
                else Level.WARN
                if fa > s.warn_frame_age_s
                else Level.OK
            )
            out.append(Reading("frame_age", "frame age", f"{fa * 1000:.0f} ms", level))
        return out


# ---- the top-down plot ------------------------------------------------------------------------

#: Terminal cells are about twice as tall as wide: two columns per row for a round plot.
CELL_ASPECT = 2.0


def plot_span_cm(error: PoseError | None, spans_cm: tuple[float, ...]) -> float:
    """The smallest configured half-width that still shows the gear (with a margin)."""
    need = 0.0 if error is None else error.horizontal_cm * 1.15
    for span in sorted(spans_cm):
        if span >= need:
            return span
    return max(spans_cm)


def topdown_grid(
    error: PoseError | None,
    *,
    rows: int,
    span_cm: float,
    ring_cm: float,
) -> list[list[tuple[str, str]]]:
    """A (char, role) grid seen from above: target at the centre, drone forward (x_L) up.

    The gear sits at -e in the level frame (e is the target seen from the gear), so it is drawn
    ``-e_x`` up and ``e_y`` right of the target (y_L points left). Roles: "axis", "ring",
    "target", "gear", "edge" (gear off the plot, clamped to the border).
    """
    rows = max(3, rows | 1)  # odd: the target sits on a cell
    cols = round((rows - 1) * CELL_ASPECT) + 1
    cr, cc = rows // 2, cols // 2
    per_row_cm = span_cm / cr
    grid = [[(" ", "") for _ in range(cols)] for _ in range(rows)]
    for c in range(cols):
        grid[cr][c] = ("·", "axis")
    for r in range(rows):
        grid[r][cc] = ("·", "axis")
    ring_rows = ring_cm / per_row_cm
    if ring_rows >= 0.75:
        steps = max(16, int(ring_rows * 12))
        for k in range(steps):
            a = 2 * math.pi * k / steps
            r = cr - round(ring_rows * math.cos(a))
            c = cc + round(ring_rows * CELL_ASPECT * math.sin(a))
            if 0 <= r < rows and 0 <= c < cols:
                grid[r][c] = ("∘", "ring")
    grid[cr][cc] = ("+", "target")
    if error is not None:
        up = -error.x_cm / per_row_cm
        right = error.y_cm / per_row_cm * CELL_ASPECT
        r = cr - round(up)
        c = cc + round(right)
        inside = 0 <= r < rows and 0 <= c < cols
        r = min(rows - 1, max(0, r))
        c = min(cols - 1, max(0, c))
        grid[r][c] = ("●", "gear") if inside else ("◆", "edge")
    return grid


# ---- sparklines -------------------------------------------------------------------------------

SPARK_BARS = "▁▂▃▄▅▆▇█"


def sparkline(values: list[float], width: int, full_scale_min: float = 0.0) -> str:
    """The last values as block characters, newest at the right, scaled 0..max.

    More values than columns are bucketed (each column shows its bucket's largest value, so a
    spike is never averaged away); fewer leave the left empty. The full scale is at least
    ``full_scale_min``, so sub-millimetre noise around a converged error stays flat.
    """
    if width <= 0 or not values:
        return ""
    if len(values) > width:
        n = len(values)
        buckets = [values[i * n // width : (i + 1) * n // width] for i in range(width)]
        values = [max(b) for b in buckets if b]
    top = max(max(values), full_scale_min)
    if top <= 0:
        bars = SPARK_BARS[0] * len(values)
    else:
        last = len(SPARK_BARS) - 1
        bars = "".join(SPARK_BARS[min(last, round(v / top * last))] for v in values)
    return bars.rjust(width)
