"""Parts of the pipeline on their own: attitude at capture time, summary exit status, and the
control loop's side of the radio (land without a setpoint gap, link loss reaching the planner
once) against a recording stand-in."""

from types import SimpleNamespace

import pytest

from groundstation.bus import TelemetryBus
from groundstation.clock import ManualClock
from groundstation.pipeline import AttitudeHistory
from groundstation.pipeline.control import ControlLoop
from groundstation.pipeline.desk import OperatorDesk
from groundstation.pipeline.events import Events
from groundstation.pipeline.journal import Journal
from groundstation.planner import Planner
from groundstation.records import (
    AttitudeSetpoint,
    DroneState,
    Event,
    Land,
    LinkState,
    PositionSetpoint,
)
from groundstation.summary import RunSummary
from groundstation.vocabulary import Outcome, PipelineState


def test_attitude_interpolates_at_capture_time() -> None:
    h = AttitudeHistory()
    assert h.at(1.0) == (0.0, 0.0)  # level before any telemetry
    h.add(1.0, 0.0, 2.0)
    h.add(2.0, 4.0, -2.0)
    assert h.at(1.5) == pytest.approx((2.0, 0.0))
    assert h.at(0.5) == (0.0, 2.0)
    assert h.at(3.0) == (4.0, -2.0)


def test_attitude_history_forgets_beyond_horizon() -> None:
    h = AttitudeHistory(horizon_s=1.0)
    for i in range(50):
        h.add(i * 0.1, float(i), 0.0)
    assert h.at(0.0)[0] == pytest.approx(39.0)  # oldest kept is 1 s behind the newest


@pytest.mark.parametrize(
    "outcome, status", [("perched", 0), ("landed", 1), ("aborted", 2), ("crashed", 3), ("error", 4)]
)
def test_exit_status_is_zero_only_when_perched(outcome: str, status: int) -> None:
    assert RunSummary(outcome=Outcome(outcome)).exit_status == status


# ---- the control loop's radio side, against a recording stand-in --------------------------


class _RecordingRadio:
    """Records what the control loop asks of the radio (no link, no thread)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, object]] = []
        self.state: DroneState | None = DroneState(0.0, 0.1, 0.2, 1.1, 0, 0, 0, 0, 0, 30.0)
        self.link_state: LinkState | None = None
        self.battery_state = None
        self.supervisor_state = None
        self.riding_out = False  # an outage the radio is reconnecting through

    def set_setpoint(self, cmd: object) -> None:
        self.calls.append(("setpoint", cmd))

    async def land(self, *, height_m: float, duration_s: float, wait: bool) -> None:
        self.calls.append(("land", height_m))

    async def stop_motors(self) -> None:
        self.calls.append(("stop", None))


class _Estimator:
    def predict(self, now_s: float) -> None:
        return None


def _control(radio: _RecordingRadio) -> tuple[ControlLoop, list[Event]]:
    bus = TelemetryBus()
    events: list[Event] = []
    sub = bus.subscribe(Event, coalesce=False, max_events=100)
    planner = Planner()
    rig = SimpleNamespace(radio=radio, planner=planner, clock=ManualClock(), estimator=_Estimator())
    sink = Events(bus, rig.clock)
    loop = ControlLoop(rig, bus, Journal(), OperatorDesk(planner, sink), sink)  # type: ignore[arg-type]

    def drained() -> list[Event]:
        while (record := sub.get_nowait()) is not None:
            events.append(record)
        return events

    loop.drained = drained  # type: ignore[attr-defined]
    return loop, events


@pytest.mark.parametrize("before", ["position", "attitude"])
async def test_a_land_never_leaves_a_gap_in_the_setpoint_stream(before: str) -> None:
    """Without setpoints the firmware watchdog cuts the motors after 2 s, which it did while
    the radio readied the high-level commander for the land: the stream must run until the
    land itself is sent (the radio's land clears it)."""
    radio = _RecordingRadio()
    loop, _ = _control(radio)
    last = (
        PositionSetpoint(0.0, 0.1, 1.2, 30.0)
        if before == "position"
        else AttitudeSetpoint(0.0, 0.0, 30.0, 52000)
    )
    await loop._execute(last)
    await loop._execute(Land(height_m=0.0, duration_s=3.0))
    assert ("setpoint", None) not in radio.calls
    assert radio.calls[-1] == ("land", 0.0)
    streamed = [c for kind, c in radio.calls if kind == "setpoint"]
    if before == "attitude":  # a thrust push is not held while the land is readied: hover
        assert streamed[-1] == PositionSetpoint(0.1, 0.2, 1.1, 30.0)
    else:
        assert streamed == [last]


def test_a_lost_link_reaches_the_planner_once_and_is_announced_once_per_loss() -> None:
    radio = _RecordingRadio()
    loop, _ = _control(radio)
    loop.desk.state = PipelineState.PERCHING

    def link(connected: bool) -> LinkState:
        return LinkState(0.0, connected, 100.0, None, None, 50.0, 0.0)

    seen = []
    for connected in (True, False, False, True, False):
        radio.link_state = link(connected)
        seen.append(loop._inputs().link_ok)
    assert seen == [True, False, False, True, False]
    announced = [e.text for e in loop.drained() if "link lost" in e.text]  # type: ignore[attr-defined]
    assert announced == ["link lost", "link lost"]  # the two losses, not every tick


def test_an_outage_the_radio_rides_out_is_surfaced_once_and_reaches_the_planner() -> None:
    """While the radio reconnects within the firmware's window the planner holds its phase
    (planner/ride_out.py): the loop tells it so, and tells the operator at once, once."""
    radio = _RecordingRadio()
    loop, _ = _control(radio)
    loop.desk.state = PipelineState.PERCHING
    radio.link_state = LinkState(0.0, False, 0.0, None, None, 50.0, 0.4)
    radio.riding_out = True
    inputs = loop._inputs()
    assert not inputs.link_ok and inputs.link_riding_out
    loop._inputs()
    texts = [e.text for e in loop.drained() if "link lost" in e.text]  # type: ignore[attr-defined]
    assert texts == ["link lost: the radio is reconnecting"]
    radio.riding_out = False  # given up: the same loss, the planner's link rule lands
    inputs = loop._inputs()
    assert not inputs.link_ok and not inputs.link_riding_out
