"""Radio and drone rows, read through the radio's facets over one cflib link.

Connect (bounded by ``connect_timeout_s``), then read what the firmware offers: the protocol
version from the handshake, battery and supervisor from the status log block, the decks and
estimator from the parameter table, and the state estimate held still for a few seconds to see
that the positioning source is alive and not drifting.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable

import numpy as np

from groundstation.preflight.bounded import DeadlineExceeded, call_bounded
from groundstation.preflight.report import CheckRow
from groundstation.radio import Radio, RadioError, drivers
from groundstation.records import DroneState
from groundstation.vocabulary import CheckStatus

DRONE_ROWS = (
    "link",
    "firmware",
    "battery",
    "supervisor",
    "positioning",
    "estimate drift",
    "parameters",
)
#: Lowest CRTP protocol version (firmware 2023.02 and later) this ground station flies with.
MIN_PROTOCOL = 6
LINK_WARN_PCT, LINK_FAIL_PCT = 90.0, 70.0
#: Spread of the estimate of a drone standing still (cm): more is a drifting source.
DRIFT_WARN_CM, DRIFT_FAIL_CM = 2.0, 5.0
#: Deck parameters that mean an on-board position source, and what they are.
POSITION_DECKS = {
    "deck.bcFlow2": "Flow deck v2",
    "deck.bcFlow": "Flow deck",
    "deck.bcLighthouse4": "Lighthouse deck",
    "deck.bcLoco": "Loco deck",
    "deck.bcDWM1000": "Loco deck (DWM1000)",
}
KALMAN = 2  # stabilizer.estimator
#: Firmware log variables the positioning row samples (name, cflib type).
EXTERNAL_VARIABLES = (
    ("locSrvZ.tick", "uint16_t"),
    ("kalman.varPX", "float"),
    ("kalman.varPY", "float"),
    ("kalman.varPZ", "float"),
)


async def radio_row(uri: str) -> CheckRow:
    """Is there a radio for ``uri``? A Crazyradio for ``radio://``; other schemes: cflib's."""
    if not uri.startswith("radio://"):
        scheme = uri.split("://", 1)[0]
        return CheckRow("radio", CheckStatus.PASS, f"{scheme}:// link (no Crazyradio needed)")
    try:
        serials, problem = await call_bounded(drivers.crazyradio_probe, 5.0, "USB scan")
    except DeadlineExceeded as exc:
        return CheckRow("radio", CheckStatus.FAIL, "USB scan hung", str(exc))
    if not serials:
        why = f" ({problem})" if problem else ""
        return CheckRow(
            "radio",
            CheckStatus.FAIL,
            f"no Crazyradio found{why}",
            "plug in the Crazyradio; on Linux install the udev rule (docs/radio.md)",
        )
    return CheckRow("radio", CheckStatus.PASS, f"Crazyradio {', '.join(serials)}")


async def _link_row(radio: Radio, window_s: float) -> CheckRow:
    await radio.clock.sleep(window_s)  # let the link statistics settle over a window
    link = radio.link_state
    latency = f", latency {link.latency_ms:.0f} ms" if link.latency_ms is not None else ""
    value = f"quality {link.link_quality_pct:.0f} %{latency}"
    if not link.connected or link.link_quality_pct < LINK_FAIL_PCT:
        return CheckRow("link", CheckStatus.FAIL, value, "move the radio closer or change channel")
    if link.link_quality_pct < LINK_WARN_PCT:
        return CheckRow("link", CheckStatus.WARN, value, "packets lost: try another channel")
    return CheckRow("link", CheckStatus.PASS, value)


async def _firmware_row(radio: Radio) -> CheckRow:
    version = radio.protocol_version
    revision = await radio.get_param("firmware.revision0")
    modified = await radio.get_param("firmware.modified")
    rev = f", revision {int(revision):08x}" if revision is not None else ""
    rev += " (modified)" if modified else ""
    if version is None:
        return CheckRow("firmware", CheckStatus.WARN, f"protocol unknown{rev}", "")
    value = f"protocol {version}{rev}"
    if version < MIN_PROTOCOL:
        return CheckRow(
            "firmware",
            CheckStatus.FAIL,
            value,
            f"protocol below {MIN_PROTOCOL}: flash a 2023 or newer firmware (cfclient)",
        )
    return CheckRow("firmware", CheckStatus.PASS, value)


async def _battery_row(radio: Radio) -> CheckRow:
    battery = radio.battery_state
    if battery is None:
        return CheckRow("battery", CheckStatus.FAIL, "no battery data", "no status log block")
    value = f"{battery.voltage_v:.2f} V ({battery.power_state})"
    if battery.low or battery.power_state in ("low_power", "shutdown"):
        return CheckRow("battery", CheckStatus.FAIL, value, "charge or swap the battery")
    if battery.power_state in ("charging", "charged"):
        return CheckRow("battery", CheckStatus.WARN, value, "on the charger: unplug before flight")
    if battery.voltage_v < 3.7:
        return CheckRow("battery", CheckStatus.WARN, value, "a short flight only: charge it")
    return CheckRow("battery", CheckStatus.PASS, value)


async def _supervisor_row(radio: Radio) -> CheckRow:
    sup = radio.supervisor_state
    if sup is None:
        return CheckRow("supervisor", CheckStatus.FAIL, "no supervisor data", "")
    bad = [n for n in ("locked", "tumbled", "crashed") if getattr(sup, n)]
    flags = ", ".join(bad) if bad else "not locked, not tumbled"
    where = "flying" if sup.flying else "on the ground"
    value = f"{flags}, {where}, can arm: {'yes' if sup.can_arm else 'no'}"
    if bad:
        fix = "restart the Crazyflie (locked needs a power cycle)" if sup.locked else "set it level"
        return CheckRow("supervisor", CheckStatus.FAIL, value, fix)
    if sup.flying:
        return CheckRow("supervisor", CheckStatus.WARN, value, "it reports flying: land it first")
    return CheckRow("supervisor", CheckStatus.PASS, value)


async def _positioning_row(radio: Radio, window_s: float) -> CheckRow:
    """The on-board sources from the deck parameters; external pose (motion capture) from the
    firmware's ``locSrvZ.tick`` (time of the last external position) advancing over a window,
    and the Kalman filter's position variances."""
    decks = [label for name, label in POSITION_DECKS.items() if await radio.get_param(name)]
    samples = await radio.sample_log(EXTERNAL_VARIABLES, window_s, rate_hz=10.0)
    ticks = [s["locSrvZ.tick"] for s in samples if "locSrvZ.tick" in s]
    external = len(set(ticks)) > 1
    sources = list(dict.fromkeys(decks)) + (["external pose (motion capture)"] if external else [])
    std_cm = [
        100.0 * float(np.sqrt(max(s[k], 0.0)))
        for s in samples[-1:]
        for k in ("kalman.varPX", "kalman.varPY", "kalman.varPZ")
        if k in s
    ]
    spread = f", Kalman position std {max(std_cm):.2f} cm" if std_cm else ""
    if sources:
        return CheckRow("positioning", CheckStatus.PASS, " + ".join(sources) + spread)
    return CheckRow(
        "positioning",
        CheckStatus.WARN,
        f"no positioning deck, no external pose in {window_s:g} s{spread}",
        "only motion capture (external pose) can position it: start streaming it",
    )


async def _drift_row(radio: Radio, window_s: float) -> CheckRow:
    samples: list[DroneState] = []
    clock = radio.clock

    async def collect() -> None:
        async for state in radio.state_estimates():
            samples.append(state)

    task = asyncio.create_task(collect())
    try:
        await clock.sleep(window_s)
    finally:
        task.cancel()
        await asyncio.wait([task])
    expected = window_s * radio.settings.telemetry_rate_hz
    if len(samples) < 2:
        return CheckRow(
            "estimate drift", CheckStatus.FAIL, f"{len(samples)} estimates in {window_s:g} s", ""
        )
    xyz_cm = np.array([(s.x_m, s.y_m, s.z_m) for s in samples]) * 100.0
    if not np.all(np.isfinite(xyz_cm)):
        return CheckRow("estimate drift", CheckStatus.FAIL, "non-finite estimate", "")
    spread = np.linalg.norm(xyz_cm - np.median(xyz_cm, axis=0), axis=1)
    drift_cm = float(np.max(spread))
    travel_cm = float(np.linalg.norm(xyz_cm[-1] - xyz_cm[0]))
    rate_hz = len(samples) / window_s
    value = (
        f"{drift_cm:.2f} cm spread, {travel_cm:.2f} cm travel over {window_s:g} s "
        f"({rate_hz:.0f} Hz)"
    )
    if drift_cm >= DRIFT_FAIL_CM:
        return CheckRow(
            "estimate drift", CheckStatus.FAIL, value, "the estimate drifts: check the source"
        )
    if len(samples) < expected / 2:
        return CheckRow("estimate drift", CheckStatus.WARN, value, "estimates arrive slowly")
    if drift_cm >= DRIFT_WARN_CM:
        return CheckRow("estimate drift", CheckStatus.WARN, value, "the estimate wanders")
    return CheckRow("estimate drift", CheckStatus.PASS, value)


async def _parameters_row(radio: Radio) -> CheckRow:
    estimator = await radio.get_param("stabilizer.estimator")
    high_level = await radio.get_param("commander.enHighLevel")
    tumble = await radio.get_param("supervisor.tmblChckEn")
    parts = [f"stabilizer.estimator={_fmt(estimator)}"]
    if high_level is not None:
        parts.append(f"commander.enHighLevel={_fmt(high_level)}")
    parts.append(f"supervisor.tmblChckEn={_fmt(tumble)}")
    value = ", ".join(parts)
    if estimator is None or int(estimator) != KALMAN:
        return CheckRow(
            "parameters",
            CheckStatus.FAIL,
            value,
            "position setpoints need the Kalman estimator: set stabilizer.estimator=2",
        )
    if tumble is not None and not tumble:
        return CheckRow("parameters", CheckStatus.WARN, value, "the tumble check is off")
    detail = "the radio enables it before takeoff" if high_level == 0 else ""
    return CheckRow("parameters", CheckStatus.PASS, value, detail)


def _fmt(value: float | None) -> str:
    return "absent" if value is None else f"{value:g}"


async def drone_rows(
    radio: Radio, *, link_window_s: float, drift_window_s: float, row_timeout_s: float
) -> list[CheckRow]:
    """Connect (bounded), then each row under its own deadline; the link is closed after."""
    started = time.monotonic()
    try:
        async with asyncio.timeout(radio.settings.connect_timeout_s + 5.0):
            await radio.connect()
    except (RadioError, TimeoutError, OSError) as exc:
        why = str(exc) or f"no connection within {radio.settings.connect_timeout_s:.0f} s"
        row = CheckRow("link", CheckStatus.FAIL, "not connected", why, time.monotonic() - started)
        return [row] + [CheckRow.skipped(n, "no link") for n in DRONE_ROWS[1:]]
    rows: list[CheckRow] = []
    steps: list[tuple[str, Callable[[], Awaitable[CheckRow]], float]] = [
        ("link", lambda: _link_row(radio, link_window_s), link_window_s),
        ("firmware", lambda: _firmware_row(radio), 0.0),
        ("battery", lambda: _battery_row(radio), 0.0),
        ("supervisor", lambda: _supervisor_row(radio), 0.0),
        ("positioning", lambda: _positioning_row(radio, link_window_s), link_window_s),
        ("estimate drift", lambda: _drift_row(radio, drift_window_s), drift_window_s),
        ("parameters", lambda: _parameters_row(radio), 0.0),
    ]
    try:
        for name, step, window_s in steps:
            row_start = time.monotonic()
            budget_s = window_s / radio.clock.scale + row_timeout_s
            try:
                async with asyncio.timeout(budget_s):
                    row = await step()
            except TimeoutError:
                row = CheckRow(name, CheckStatus.FAIL, f"no answer within {budget_s:.1f} s", "")
            except RadioError as exc:
                row = CheckRow(name, CheckStatus.FAIL, "radio error", str(exc))
            rows.append(
                CheckRow(row.name, row.status, row.value, row.detail, time.monotonic() - row_start)
            )
    finally:
        try:
            async with asyncio.timeout(row_timeout_s):
                await radio.close()
        except (RadioError, TimeoutError):
            pass  # nothing flew: a link that will not close cleanly is cflib's to drop
    return rows
