"""The flight pipeline: one asyncio TaskGroup from camera frames to radio setpoints.

    camera thread -> [newest frame] -> vision (worker thread) -> estimation -> [newest estimate]
    planner clock (50 Hz) -> predict estimate to now -> planner -> setpoint sender thread -> cflib

Stages are joined by latest-value slots, so a slow stage drops stale frames instead of queueing
them. Every record keeps its frame's capture time; the planner acts on the estimate predicted to
the tick's time, and knows its age. Everything is published on the telemetry bus, which never
blocks. However the run ends (done, operator, exception, Ctrl+C, lost link, lost target, low
battery) ``run`` finishes with a defined safe action and a :class:`RunSummary`.
"""

from __future__ import annotations

import asyncio
import bisect
import dataclasses
import logging
from collections import deque
from dataclasses import dataclass, field

from groundstation.bus import TelemetryBus
from groundstation.clock import Clock, MonotonicClock, ScaledClock
from groundstation.profile import Profile
from groundstation.radio.errors import LinkLost
from groundstation.records import (
    AttitudeSetpoint,
    EstimateRecord,
    Event,
    Land,
    PositionSetpoint,
    StopMotors,
)
from groundstation.summary import RunSummary
from groundstation.vocabulary import (
    EXIT_PHASES,
    LOG_LEVEL,
    EventLevel,
    OperatorAction,
    Outcome,
    Phase,
    PipelineState,
    available_actions,
)

log = logging.getLogger(__name__)

#: The Crazyflie firmware cuts the motors when no setpoint arrived for this long.
WATCHDOG_CUTOFF_S = 2.0


class AttitudeHistory:
    """Recent (time, roll, pitch) from the state estimate, to take "up" at a frame's capture time."""

    def __init__(self, horizon_s: float = 2.0):
        self._t: deque[float] = deque()
        self._rp: deque[tuple[float, float]] = deque()
        self._horizon_s = horizon_s

    def add(self, time_s: float, roll_deg: float, pitch_deg: float) -> None:
        if self._t and time_s < self._t[-1]:
            return
        self._t.append(time_s)
        self._rp.append((roll_deg, pitch_deg))
        while self._t and self._t[0] < time_s - self._horizon_s:
            self._t.popleft()
            self._rp.popleft()

    def at(self, time_s: float) -> tuple[float, float]:
        """Linear interpolation; level (0, 0) before any telemetry arrived."""
        if not self._t:
            return 0.0, 0.0
        ts = list(self._t)
        i = bisect.bisect_left(ts, time_s)
        if i <= 0:
            return self._rp[0]
        if i >= len(ts):
            return self._rp[-1]
        t0, t1 = ts[i - 1], ts[i]
        (r0, p0), (r1, p1) = self._rp[i - 1], self._rp[i]
        a = 0.0 if t1 == t0 else (time_s - t0) / (t1 - t0)
        return r0 + a * (r1 - r0), p0 + a * (p1 - p0)


@dataclass
class RunStats:
    frames_seen: int = 0
    frames_processed: int = 0
    setpoints_sent: int = 0
    first_tick_s: float | None = None
    last_tick_s: float | None = None
    ticks: int = 0
    min_battery_v: float | None = None
    phases: list[str] = field(default_factory=list)


class Pipeline:
    """Wires camera, vision, estimation, planner and radio for one flight.

    Use ``await Pipeline(...).run(autostart=True)`` headless, or drive it with the operator
    methods (connect/arm/start_perch/hold/resume/land/emergency_stop/quit) from the dashboard.
    """

    def __init__(
        self,
        profile: Profile,
        *,
        uri: str | None = None,
        simulate: bool = False,
        seed: int | None = None,
        clock: Clock | None = None,
        bus: TelemetryBus | None = None,
        log_runs: bool | None = None,
    ):
        self.profile = profile
        self.simulate = simulate or (uri or "").startswith("sim://")
        self.seed = profile.sim.seed if seed is None else seed
        if clock is None:
            scale = profile.sim.time_scale if self.simulate else 1.0
            clock = MonotonicClock() if scale == 1.0 else ScaledClock(scale)
        self.clock = clock
        self.bus = bus or TelemetryBus()
        self.uri = uri or ("sim://" if self.simulate else profile.radio.uri)
        self.log_runs = profile.logbook.enabled if log_runs is None else log_runs
        self.stats = RunStats()
        self.attitude = AttitudeHistory()
        self.state = PipelineState.DISCONNECTED  # -> connected -> armed -> perching -> finished
        self.world = None  # SimWorld in dry runs
        self.radio = None
        self.source = None
        self.planner = None
        self.estimator = None
        self.perception = None
        self.writer = None
        self.latest_estimate: EstimateRecord | None = None
        self._actions: asyncio.Queue[OperatorAction] = asyncio.Queue()
        self._start_time_s: float | None = None
        self._perched_time_s: float | None = None
        self._outcome: Outcome | None = None
        self._reason = ""
        self._last_command = None
        self._done = asyncio.Event()
        self._interrupts = 0
        self._link_lost = False
        self._exit_reason = ""
        self.interrupted = False

    # ---- operator API (call on the event loop) -----------------------------------------

    def available_actions(self) -> frozenset[OperatorAction]:
        return available_actions(self.state, holding=self._holding)

    @property
    def _holding(self) -> bool:
        return bool(self.planner is not None and self.planner.phase == Phase.HOLD)

    def request(self, action: OperatorAction | str) -> bool:
        """Queue an operator action; False (and an event) when it makes no sense now."""
        try:
            action = OperatorAction(action)
        except ValueError:
            self._event(EventLevel.WARNING, f"unknown operator action {str(action)!r}")
            return False
        if action not in self.available_actions():
            self._event(
                EventLevel.WARNING, f"action {str(action)!r} not available while {self.state}"
            )
            return False
        self._event(EventLevel.INFO, f"operator: {action}")
        if action == OperatorAction.ESTOP:
            # Emergency stop bypasses the queue: acted on at once.
            asyncio.get_running_loop().create_task(self.emergency_stop("operator emergency stop"))
            return True
        self._actions.put_nowait(action)
        return True

    def interrupt(self, reason: str = "interrupted (Ctrl+C)") -> None:
        """First Ctrl+C: land (or quit before flight); a second one: emergency stop."""
        self.interrupted = True
        if self._interrupts > 0:
            asyncio.get_running_loop().create_task(self.emergency_stop(f"{reason}, twice"))
            return
        self._interrupts += 1
        self._reason = reason
        self._event(EventLevel.WARNING, f"{reason}: landing")
        if self.state == PipelineState.PERCHING and self.planner is not None:
            self.planner.request_land(reason)
        else:
            self._actions.put_nowait(OperatorAction.QUIT)

    async def emergency_stop(self, reason: str) -> None:
        """Cut the motors now, from any state; the run then ends as "aborted"."""
        if self.state == PipelineState.FINISHED:
            self._event(
                EventLevel.INFO, f"emergency stop ({reason}): run already finished, nothing to stop"
            )
            return
        if self.planner is not None and self.planner.phase is not None:
            self.planner.emergency_stop(reason)
        self._outcome = self._outcome or Outcome.ABORTED
        self._reason = self._reason or reason
        if self.radio is not None and self.state != PipelineState.DISCONNECTED:
            try:
                await self.radio.emergency_stop()
            except Exception as exc:  # noqa: BLE001 - the link may be gone: the watchdog stops the motors
                self._event(
                    EventLevel.ERROR,
                    f"emergency stop not sent ({exc}): firmware watchdog cuts the motors",
                )
        self._event(EventLevel.ERROR, f"emergency stop: {reason}")
        self._done.set()
        self._actions.put_nowait(
            OperatorAction.ESTOP
        )  # wakes a control loop waiting for the operator

    # ---- building blocks ---------------------------------------------------------------

    def _event(self, level: EventLevel, text: str, **data) -> None:
        self.bus.publish(Event(self.clock.now(), level, text, data))
        log.log(LOG_LEVEL[level], "%s", text)

    def _build(self) -> None:
        from groundstation.estimation.estimator import Estimator
        from groundstation.planner.machine import Planner
        from groundstation.radio.radio import Radio
        from groundstation.vision.perception import Perception

        p = self.profile
        self.perception = Perception(p)
        self.perception.warm_up()  # compile the vision hot loops before the link is up
        names = tuple(m.name for m in p.target.markers)
        self.estimator = Estimator(
            p.estimation, marker_names=names if len(names) == 2 else (names[0], "")
        )
        self.planner = Planner(p.planner)
        if self.simulate:
            from groundstation.sim.camera import SimCamera
            from groundstation.sim.driver import install_sim_driver
            from groundstation.sim.registry import register_world
            from groundstation.sim.world import SimWorld

            install_sim_driver()  # the radio knows only cflib: sim:// needs the sim's driver

            self.world = SimWorld.from_profile(p, clock=self.clock, seed=self.seed)
            self.uri = register_world(self.world)
            self.source = SimCamera.from_profile(self.world, p)
        else:
            from groundstation.video.capture import open_source

            self.source = open_source(p.camera.source, self.clock)
        self.radio = Radio(self.uri, p.radio, clock=self.clock)

    # ---- the run -----------------------------------------------------------------------

    async def run(self, *, autostart: bool = True) -> RunSummary:
        """Fly once. Returns the summary; never leaves the drone without a defined state."""
        self._build()
        self._start_time_s = self.clock.now()
        error: BaseException | None = None
        try:
            if self.writer is None and self.log_runs:
                self._open_log()
            if self.world is not None:
                self.world.start()
            if autostart:
                await self._connect()
                await self._arm()
                self._start_perch()
            async with asyncio.TaskGroup() as tg:
                aux = [
                    tg.create_task(self._telemetry_task(), name="telemetry"),
                    tg.create_task(self._vision_task(), name="vision"),
                    tg.create_task(self._link_watch_task(), name="link-watch"),
                ]
                if self.world is not None:
                    aux.append(tg.create_task(self._truth_task(), name="sim-truth"))
                if self.writer is not None:
                    aux.append(tg.create_task(self.writer.run(self._log_sub), name="logbook"))
                control = tg.create_task(self._control_task(), name="control")
                await control
                for task in aux:
                    task.cancel()
        except* asyncio.CancelledError:
            self._reason = self._reason or "cancelled (Ctrl+C)"
            error = asyncio.CancelledError()
        except* Exception as group:
            error = group.exceptions[0]
            self._reason = self._reason or f"error: {type(error).__name__}: {error}"
            log.exception("pipeline task failed", exc_info=error)
        finally:
            summary = await asyncio.shield(self._safe_exit(error))
        if isinstance(error, asyncio.CancelledError):
            raise error
        return summary

    async def _connect(self) -> None:
        await self.radio.__aenter__()
        await self.source.__aenter__()
        self.state = PipelineState.CONNECTED
        self._event(EventLevel.INFO, f"connected to {self.uri}")

    async def _arm(self) -> None:
        await self.radio.arm()
        self.state = PipelineState.ARMED
        self._event(EventLevel.INFO, "armed")

    def _start_perch(self) -> None:
        from groundstation.planner.machine import PlannerInputs

        self.state = PipelineState.PERCHING
        tick = self.planner.start(self._inputs(PlannerInputs))
        self._publish_tick(tick)

    def _inputs(self, cls):
        now = self.clock.now()
        radio = self.radio
        est = self.estimator.predict(now) if self.estimator is not None else None
        link = radio.link_state
        return cls(
            now_s=now,
            drone=radio.state,
            estimate=est,
            battery=radio.battery_state,
            supervisor=radio.supervisor_state,
            link_ok=bool(link is None or link.connected),
        )

    def _publish_tick(self, tick) -> None:
        self.bus.publish(tick)
        for ev in self.planner.drain_events():
            self.bus.publish(ev)
            if getattr(ev, "phase", None):
                self.stats.phases.append(ev.phase)
                # Why the flight ended is the reason of its first step out of the perch.
                if ev.phase in EXIT_PHASES and not self._exit_reason:
                    self._exit_reason = f"{ev.phase}: {ev.reason}"

    async def _control_task(self) -> None:
        """The planner and setpoint clock: fixed rate, independent of the camera."""
        from groundstation.planner.machine import PlannerInputs

        period_s = 1.0 / self.profile.planner.rate_hz
        # Operator-driven: wait for connect / arm / start.
        while self.state != PipelineState.PERCHING:
            action = await self._actions.get()
            if action == OperatorAction.ESTOP or self._done.is_set():
                return
            if action == OperatorAction.QUIT:
                self._outcome = self._outcome or Outcome.LANDED
                self._reason = "quit before flight"
                return
            if action == OperatorAction.CONNECT:
                await self._connect()
            elif action == OperatorAction.ARM:
                await self._arm()
            elif action == OperatorAction.START:
                self._start_perch()
        next_tick = self.clock.now()
        while not self.planner.done and not self._done.is_set():
            while not self._actions.empty():
                self._apply_action(self._actions.get_nowait())
            tick = self.planner.step(self._inputs(PlannerInputs))
            self._publish_tick(tick)
            try:
                await self._execute(tick.command)
            except LinkLost as exc:
                # Nothing more can be sent; the safe exit waits out the firmware watchdog.
                self._reason = self._reason or f"link lost: {exc}"
                self._link_lost = True
                break
            self.stats.ticks += 1
            now = self.clock.now()
            self.stats.first_tick_s = self.stats.first_tick_s or now
            self.stats.last_tick_s = now
            next_tick += period_s
            delay = next_tick - self.clock.now()
            if delay < -period_s:  # fell behind: do not burst to catch up
                next_tick = self.clock.now()
                delay = 0.0
            await self.clock.sleep(delay)
        if self.planner.outcome == Outcome.PERCHED:
            self._perched_time_s = self.clock.now()

    def _apply_action(self, action: OperatorAction) -> None:
        a = OperatorAction
        if action == a.HOLD:
            self.planner.request_hold("operator hold")
        elif action == a.RESUME:
            self.planner.request_resume()
        elif action in (a.LAND, a.QUIT):
            self.planner.request_land(f"operator {action}")

    async def _execute(self, command) -> None:
        radio = self.radio
        if command is None:
            return
        if isinstance(command, (PositionSetpoint, AttitudeSetpoint)):
            radio.set_setpoint(command)
        elif isinstance(command, StopMotors):
            if not isinstance(self._last_command, StopMotors):
                await radio.stop_motors()
        elif isinstance(command, Land) and not isinstance(self._last_command, Land):
            radio.set_setpoint(None)
            # The planner's landing phase watches the descent; the loop keeps ticking.
            await radio.land(height_m=command.height_m, duration_s=command.duration_s, wait=False)
        self._last_command = command

    async def _vision_task(self) -> None:
        """Newest frame -> detection + pose in a worker thread -> filters -> merge."""
        last_index = 0
        while True:
            try:
                frame = await self.source.next_frame(last_index)
            except EOFError:
                self._event(EventLevel.WARNING, "camera stream ended")
                return
            self.stats.frames_seen += frame.index - last_index
            last_index = frame.index
            roll, pitch = self.attitude.at(frame.capture_time_s)
            self.bus.publish(frame)  # the logbook records it (replay needs the very frames)
            detections = await asyncio.to_thread(self.perception.process, frame, roll, pitch)
            if detections.roll_deg is None:  # logged so that replay levels with the same attitude
                detections = dataclasses.replace(detections, roll_deg=roll, pitch_deg=pitch)
            self.stats.frames_processed += 1
            self.bus.publish(detections)
            self.latest_estimate = self.estimator.update(detections)
            self.bus.publish(self.latest_estimate)

    async def _telemetry_task(self) -> None:
        async def forward(stream, on=None):
            async for record in stream:
                if on is not None:
                    on(record)
                self.bus.publish(record)

        def on_state(s):
            self.attitude.add(s.time_s, s.roll_deg, s.pitch_deg)

        def on_battery(b):
            v = self.stats.min_battery_v
            self.stats.min_battery_v = b.voltage_v if v is None else min(v, b.voltage_v)

        async with asyncio.TaskGroup() as tg:
            tg.create_task(forward(self.radio.state_estimates(), on_state))
            tg.create_task(forward(self.radio.battery(), on_battery))
            tg.create_task(forward(self.radio.supervisor()))
            tg.create_task(forward(self.radio.link()))

    async def _link_watch_task(self) -> None:
        """A lost link is surfaced to the planner (land) and logged; the firmware watchdog is
        the last line of defence when nothing can be sent any more."""
        was_ok = True
        while True:
            link = self.radio.link_state if self.radio is not None else None
            ok = link is None or link.connected
            if (
                was_ok
                and not ok
                and self.planner is not None
                and self.state == PipelineState.PERCHING
            ):
                self._event(EventLevel.ERROR, "link lost")
                self.planner.link_lost()
            was_ok = ok
            await self.clock.sleep(0.05)

    async def _truth_task(self) -> None:
        while True:
            self.bus.publish(self.world.truth())
            await self.clock.sleep(0.02)

    def _open_log(self) -> None:
        from groundstation.logbook.writer import RunWriter

        meta = {
            "uri": self.uri,
            "simulated": self.simulate,
            "seed": self.seed,
            "time_scale": self.clock.scale,
            "clock_start_s": self.clock.now(),
        }
        self.writer = RunWriter(
            self.profile.logbook.directory,
            self.profile,
            meta=meta,
            record_frames=self.profile.logbook.record_frames,
        )
        self.writer.open()
        self._log_sub = self.writer.subscribe(self.bus)  # every record, bounded by the profile

    # ---- the way out -------------------------------------------------------------------

    async def _safe_exit(self, error: BaseException | None) -> RunSummary:
        """Whatever happened, leave the drone landed, perched with motors off, or stopped."""
        outcome = self._outcome or (self.planner.outcome if self.planner else None)
        radio = self.radio
        try:
            if outcome is None and radio is not None and self.state == PipelineState.PERCHING:
                outcome = await self._emergency_landing()
            elif outcome == Outcome.PERCHED and radio is not None:
                await _quietly(radio.stop_motors(), "stop motors")
            if radio is not None:
                # Never "lands" a perched drone off the ceiling; lands one still flying.
                await _quietly(radio.close(perched=outcome == Outcome.PERCHED), "close radio")
            if self.source is not None:
                await _quietly(self.source.__aexit__(None, None, None), "close camera")
        finally:
            if self.world is not None:
                crashed = bool(self.world.crashed)
                if crashed:
                    outcome = Outcome.CRASHED
                self.world.stop()
        if outcome is None:
            outcome = Outcome.LANDED  # never took off, or was put down by the safe exit
        summary = self._summary(outcome)
        if error is not None and not isinstance(error, asyncio.CancelledError):
            summary.error = f"{type(error).__name__}: {error}"
        self._event(
            EventLevel.INFO if outcome == Outcome.PERCHED else EventLevel.WARNING,
            f"run ended: {outcome} ({summary.reason})",
        )
        if self.writer is not None:
            self.writer.close(summary.as_dict())
            summary.log_dir = str(self.writer.path)
        self.state = PipelineState.FINISHED
        return summary

    async def _emergency_landing(self) -> Outcome:
        """The run stopped mid-flight (exception, Ctrl+C): hold, then land where it is; if the
        drone is already attached, stop the motors instead."""
        radio = self.radio
        if (
            self.planner is not None
            and self.planner.phase is not None
            and self.planner.phase == Phase.PERCHED
        ):
            await _quietly(radio.stop_motors(), "stop motors")
            return Outcome.PERCHED
        state = radio.state
        link = radio.link_state
        if self._link_lost or (link is not None and not link.connected):
            # Nothing can be sent: the firmware watchdog levels out after 0.5 s and cuts the
            # motors after 2 s. Wait that out so the run ends with the motors known stopped.
            self._event(
                EventLevel.ERROR, "link lost: the firmware watchdog stops the motors within 2 s"
            )
            await self.clock.sleep(WATCHDOG_CUTOFF_S + 0.5)
            self._reason = self._reason or "link lost"
            return Outcome.ABORTED
        if state is not None:
            radio.set_setpoint(PositionSetpoint(state.x_m, state.y_m, state.z_m, state.yaw_deg))
            await self.clock.sleep(0.5)
        radio.set_setpoint(None)
        ok = await _quietly(radio.land(height_m=0.0, duration_s=_land_duration_s(state)), "land")
        if not ok:
            await _quietly(radio.stop_motors(), "stop motors")
            return Outcome.ABORTED
        return Outcome.LANDED

    def _summary(self, outcome: Outcome) -> RunSummary:
        st = self.stats
        missed = int(getattr(self.source, "frames_missed", 0) or 0)  # camera's own drops
        rate = self._setpoint_rate_hz()
        final_error = None  # simulator truth only: a real flight has no ground truth
        if self.world is not None and self.world.attach_error_cm is not None:
            final_error = float(self.world.attach_error_cm)
        now = self.clock.now()
        return RunSummary(
            outcome=outcome,
            reason=self._reason
            or self._exit_reason
            or (self.planner.reason if self.planner else ""),
            final_error_cm=final_error,
            time_to_perch_s=(self._perched_time_s - self._start_time_s)
            if (self._perched_time_s and self._start_time_s is not None)
            else None,
            attempts=int(getattr(self.planner, "attempt", 0) or 0),
            # Both over the camera's frame slots: frames it delivered plus those it dropped
            # itself (a dropped frame takes no index, so st.frames_seen alone misses it and the
            # dropped share came out (missed + unprocessed) / delivered, e.g. 48 % for 32 %).
            frames_seen=st.frames_seen + missed,
            frames_dropped=max(0, st.frames_seen - st.frames_processed) + missed,
            frames_processed=st.frames_processed,
            setpoint_rate_hz=round(rate, 2),
            duration_s=round(now - (self._start_time_s or now), 3),
            seed=self.seed if self.simulate else None,
            uri=self.uri,
            simulated=self.simulate,
            time_scale=self.clock.scale,
            min_battery_v=st.min_battery_v,
            phases=st.phases,
            interrupted=self.interrupted,
        )

    def _setpoint_rate_hz(self) -> float:
        """Setpoints the sender thread actually sent per clock second while streaming."""
        import numpy as np

        if self.radio is None:
            return 0.0
        intervals = np.asarray(self.radio.setpoint_intervals_s, dtype=float)
        # Streaming pauses (landing, stop) are not part of the rate: use the median interval.
        if intervals.size == 0 or float(np.median(intervals)) <= 0:
            return 0.0
        return 1.0 / float(np.median(intervals))


def _land_duration_s(state) -> float:
    if state is None:
        return 3.0
    return max(1.5, min(6.0, state.z_m / 0.3))


async def _quietly(awaitable, what: str) -> bool:
    """Run a cleanup step; a failure is logged, never hides the original outcome."""
    try:
        async with asyncio.timeout(10.0):
            await awaitable
        return True
    except asyncio.CancelledError:
        raise
    except Exception as exc:  # noqa: BLE001 - cleanup must go on
        log.warning("%s failed during safe exit: %s", what, exc)
        return False
