"""The operator's dashboard: a view of the pipeline's telemetry bus plus its operator commands.

The app never awaits anything the control loop waits on. It drains its bus subscriptions on a
timer (``dashboard.refresh_rate_hz``, 10 Hz by default) and paints the newest coalesced records,
so the cost is per refresh, not per record, and a slow terminal only makes the picture older.
Keys map one-to-one to :class:`~groundstation.vocabulary.OperatorAction`; a key that makes no
sense in the pipeline's current state is disabled (greyed in the footer, pressing it does
nothing) through ``check_action``. The emergency stop and quit are never disabled.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import time
from typing import Any, ClassVar, Protocol

from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal
from textual.widgets import Footer, Header

from groundstation.bus import Subscription, TelemetryBus
from groundstation.clock import Clock
from groundstation.dashboard.view import TelemetryView
from groundstation.dashboard.widgets import EventLog, LinkHealthPanel, PhaseStrip, PoseErrorPanel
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
)
from groundstation.summary import RunSummary
from groundstation.vocabulary import EventLevel, OperatorAction, Outcome, PipelineState

log = logging.getLogger(__name__)


class PipelineLike(Protocol):
    """What the dashboard needs from :class:`groundstation.pipeline.Pipeline` (read-only)."""

    @property
    def bus(self) -> TelemetryBus: ...

    @property
    def state(self) -> PipelineState: ...

    @property
    def clock(self) -> Clock: ...

    @property
    def profile(self) -> Any: ...  # the dashboard, planner and camera sections are read

    def available_actions(self) -> frozenset[OperatorAction]: ...

    def request(self, action: OperatorAction) -> bool: ...

    async def run(self, *, autostart: bool = True) -> RunSummary: ...


#: Textual action name -> pipeline operator action (the action names are the values).
OPERATOR_ACTIONS: dict[str, OperatorAction] = {a.value: a for a in OperatorAction}
#: Pipeline states in which the drone may be in the air (quit lands first).
FLYING_STATES = frozenset({PipelineState.PERCHING})
#: Pipeline states with the camera open (a stale frame is a fault only then).
CAMERA_STATES = frozenset({PipelineState.CONNECTED, PipelineState.ARMED, PipelineState.PERCHING})
#: Pipeline states before take-off, when a short pause costs nothing.
PREFLIGHT_STATES = frozenset(
    {PipelineState.DISCONNECTED, PipelineState.CONNECTED, PipelineState.ARMED}
)
#: The records the panels paint; high-rate ones arrive coalesced (newest only).
VIEW_TYPES = (
    PhaseChange,
    PlannerTick,
    EstimateRecord,
    LinkState,
    BatteryState,
    SupervisorState,
    SimTruth,
    Event,
)


class DashboardApp(App[RunSummary | None]):
    """Shows one pipeline run and drives it with single keys."""

    TITLE = "perching ground station"
    ENABLE_COMMAND_PALETTE = False
    CSS = """
    Screen { layout: vertical; }
    #middle { height: 12; }
    #middle PoseErrorPanel { width: 1fr; }
    #middle LinkHealthPanel { width: 46; }
    EventLog { min-height: 5; }
    """
    BINDINGS: ClassVar[list[Binding | tuple[str, str] | tuple[str, str, str]]] = [
        Binding("c", "connect", "connect"),
        Binding("a", "arm", "arm"),
        Binding("s", "start", "start perch"),
        Binding("h", "hold", "hold"),
        Binding("r", "resume", "resume"),
        Binding("l", "land", "land"),
        Binding("e", "estop", "E-STOP", priority=True),
        Binding("q", "quit", "quit"),
        Binding("ctrl+c", "quit", "quit", show=False, priority=True),
    ]

    def __init__(self, pipeline: PipelineLike, *, autostart: bool = False):
        super().__init__()
        self.pipeline = pipeline
        self.autostart = autostart
        self.settings = pipeline.profile.dashboard
        self.clock = pipeline.clock
        self.view = TelemetryView(
            self.settings,
            planner_rate_hz=pipeline.profile.planner.rate_hz,
            camera_rate_hz=pipeline.profile.camera.frame_rate_hz,
            start_time_s=self.clock.now(),
        )
        self.summary: RunSummary | None = None
        self.pipeline_error: BaseException | None = None
        self.requests: list[tuple[str, bool]] = []  # every operator request and its answer
        self.refreshes = 0
        self._subs: list[Subscription] = []
        self._pipeline_task: asyncio.Task[None] | None = None
        self._quit_requested = False
        self._froze_gc = False
        self._shown_actions: frozenset[str] | None = None
        self._shown_state: str | None = None
        # Wall time at which the figures that are only read repaint next.
        self._slow_period_s = 1.0 / self.settings.slow_refresh_hz
        self._figures_due_s = float("-inf")
        self._panels: tuple[PhaseStrip, PoseErrorPanel, LinkHealthPanel, EventLog] | None = None

    # ---- layout --------------------------------------------------------------------------

    def compose(self) -> ComposeResult:
        yield Header(show_clock=False, icon="◎")
        yield PhaseStrip(id="phases")
        with Horizontal(id="middle"):
            yield PoseErrorPanel(id="pose")
            yield LinkHealthPanel(id="link")
        yield EventLog(max_lines=self.settings.event_log_lines, id="events")
        yield Footer()

    def on_mount(self) -> None:
        bus = self.pipeline.bus
        self._subs = [
            bus.subscribe(*VIEW_TYPES),
            # Rates need every processed frame: tiny records, drained each refresh.
            bus.subscribe(FrameDetections, coalesce=False, max_events=512),
        ]
        self.sub_title = getattr(self.pipeline, "uri", "") or ""
        self._panels = (
            self.query_one(PhaseStrip),
            self.query_one(PoseErrorPanel),
            self.query_one(LinkHealthPanel),
            self.query_one(EventLog),
        )
        self.set_interval(1.0 / self.settings.refresh_rate_hz, self.refresh_view)
        self.refresh_view()
        self._start_pipeline()

    def _start_pipeline(self) -> None:
        if self._pipeline_task is not None or self._quit_requested:
            return
        self._freeze_gc(collect=True)  # before the run starts: this pause costs nothing yet
        self._pipeline_task = asyncio.create_task(self._run_pipeline(), name="pipeline")

    def _freeze_gc(self, *, collect: bool) -> None:
        """Take what is alive now out of the collector's reach (see ``dashboard.freeze_gc``).

        Called at start-up and on reaching each pre-flight state (the pipeline builds its
        vision, simulator and radio on the way), never in flight: ``collect`` (a full pass
        first, ~50-100 ms) only at start-up.
        """
        if not self.settings.freeze_gc:
            return
        if collect:
            gc.collect()
        gc.freeze()
        self._froze_gc = True

    async def _run_pipeline(self) -> None:
        try:
            self.summary = await self.pipeline.run(autostart=self.autostart)
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # shown to the operator, re-raised by run_dashboard
            self.pipeline_error = exc
            log.exception("pipeline failed", exc_info=exc)
            self.view.note(
                self.clock.now(), EventLevel.ERROR, f"pipeline failed: {type(exc).__name__}: {exc}"
            )
        finally:
            self.refresh_view()
        if self.summary is not None:
            s = self.summary
            err = "--" if s.final_error_cm is None else f"{s.final_error_cm:.2f} cm"
            self.view.note(
                self.clock.now(),
                EventLevel.INFO if s.outcome == Outcome.PERCHED else EventLevel.WARNING,
                f"RUN ENDED: {s.outcome} ({s.reason}) final error {err}, attempts {s.attempts}; press q to quit",
            )
            self.refresh_view()
        if self._quit_requested:
            self.exit(self.summary)

    # ---- the refresh timer -------------------------------------------------------------------

    def refresh_view(self, all_figures: bool = False) -> None:
        """Drain the subscriptions, then paint every panel once from the newest records.

        The pose error repaints every time; link figures and the time in phase at
        ``slow_refresh_hz`` (or at once when a level or the phase changes); ``all_figures``
        repaints everything now.
        """
        view = self.view
        view.camera_expected = self.pipeline.state in CAMERA_STATES
        for sub in self._subs:
            while (rec := sub.get_nowait()) is not None:
                view.ingest(rec)
        now = self.clock.now()
        view.sample(now)
        self.refreshes += 1
        if not self._panels:
            return  # not composed yet, or shutting down
        phases, pose, link, events = self._panels
        wall_s = time.monotonic()  # a repaint cadence for eyes: wall time, whatever the clock
        due = all_figures or wall_s >= self._figures_due_s
        if due:
            self._figures_due_s = wall_s + self._slow_period_s
        phases.refresh_from(view, now, figures_due=due)
        pose.refresh_from(view, now)
        link.refresh_from(view, now, figures_due=due)
        for line in view.drain_log():
            events.add(line, view.start_time_s)
        events.paint()
        state = self.pipeline.state
        actions = frozenset(self.pipeline.available_actions())
        if actions != self._shown_actions or state != self._shown_state:
            if state != self._shown_state and state in PREFLIGHT_STATES:
                self._freeze_gc(collect=False)  # the pipeline built its parts: freeze those too
            self._shown_actions, self._shown_state = actions, state
            self.sub_title = f"{getattr(self.pipeline, 'uri', '')}  state: {state}"
            self.refresh_bindings()

    # ---- operator keys -----------------------------------------------------------------------

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        """Enabled (True), or shown greyed and inert (None) when the pipeline would refuse it."""
        op = OPERATOR_ACTIONS.get(action)
        if op is None or op in (OperatorAction.ESTOP, OperatorAction.QUIT):
            return True
        return True if op in self.pipeline.available_actions() else None

    def _request(self, action: OperatorAction) -> bool:
        ok = bool(self.pipeline.request(action))
        self.requests.append((action, ok))  # a refusal is logged by the pipeline as an Event
        self.refresh_view()
        return ok

    def action_connect(self) -> None:
        self._request(OperatorAction.CONNECT)

    def action_arm(self) -> None:
        self._request(OperatorAction.ARM)

    def action_start(self) -> None:
        self._request(OperatorAction.START)

    def action_hold(self) -> None:
        self._request(OperatorAction.HOLD)

    def action_resume(self) -> None:
        self._request(OperatorAction.RESUME)

    def action_land(self) -> None:
        self._request(OperatorAction.LAND)

    def action_estop(self) -> None:
        """Single key, no confirmation, every state: the pipeline stops the motors at once."""
        ok = self._request(OperatorAction.ESTOP)
        if not ok:
            self.view.note(
                self.clock.now(),
                EventLevel.ERROR,
                f"E-STOP refused by the pipeline while {self.pipeline.state}",
            )

    async def action_quit(self) -> None:
        """Quit; while flying, land first and leave when the run has ended."""
        if self._pipeline_task is None or self._pipeline_task.done():
            self._quit_requested = True  # (a run not started yet never starts)
            self.exit(self.summary)
            return
        state = self.pipeline.state
        if self._quit_requested:
            if state in FLYING_STATES:
                self.view.note(
                    self.clock.now(),
                    EventLevel.WARNING,
                    "still landing before quit; E for emergency stop",
                )
                return
            self._pipeline_task.cancel()  # not flying and the run did not end: stop it (safe exit runs)
            self.exit(self.summary)
            return
        self._quit_requested = True
        if state in FLYING_STATES:
            self.view.note(
                self.clock.now(),
                EventLevel.WARNING,
                "quit: landing first, the dashboard closes when down",
            )
        if not self._request(OperatorAction.QUIT) and state not in FLYING_STATES:
            self._pipeline_task.cancel()
            self.exit(self.summary)

    # ---- shutdown ------------------------------------------------------------------------------

    def on_unmount(self) -> None:
        self._panels = None
        if self._froze_gc:
            gc.unfreeze()
            self._froze_gc = False

    async def finish_pipeline(self, timeout_s: float = 30.0) -> RunSummary | None:
        """After the app closed: make sure the run has ended, landing it if it had not."""
        task = self._pipeline_task
        try:
            if task is not None and not task.done():
                if self.pipeline.state != PipelineState.FINISHED:
                    self.pipeline.request(OperatorAction.QUIT)  # lands first when flying
                try:
                    async with asyncio.timeout(timeout_s):
                        await asyncio.shield(task)
                except TimeoutError:
                    task.cancel()
                    await asyncio.wait([task])  # its safe exit runs; no error raised here
            elif task is not None:
                await asyncio.wait([task])
        finally:
            for sub in self._subs:
                sub.close()
        return self.summary
