"""Profile section owned by the radio.

Rates and timeouts are in pipeline-clock seconds (a ScaledClock makes them simulated seconds)
except ``connect_timeout_s``, which bounds cflib's own connection set-up: cflib retries TOC
requests on wall-clock timers, so that one is wall seconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Self

from pydantic import Field, model_validator

from groundstation.strict import StrictModel

#: The firmware stops the motors this long after the last setpoint it received
#: (COMMANDER_WDT_TIMEOUT_SHUTDOWN); the ride-out window must end before it.
FIRMWARE_CUTOFF_S = 2.0


class RadioSettings(StrictModel):
    uri: str = Field("radio://0/80/2M/E7E7E7E7E7", description="cflib URI; sim:// for dry runs.")
    setpoint_rate_hz: float = Field(
        50.0,
        ge=10,
        le=200,
        description="Rate the sender thread streams the newest setpoint at (firmware watchdog: "
        "level-out after 0.5 s, motor cut-off after 2 s without setpoints).",
    )
    telemetry_rate_hz: float = Field(
        50.0,
        ge=1,
        le=100,
        description="State-estimate log block rate; cflib periods are 10 ms multiples.",
    )
    status_rate_hz: float = Field(
        10.0, ge=1, le=100, description="Battery + supervisor log block rate."
    )
    toc_cache_dir: Path = Field(
        Path("~/.cache/groundstation/toc"),
        description="cflib read-write TOC cache: a reconnect to the same firmware skips the "
        "TOC download.",
    )
    link_timeout_s: float = Field(0.5, gt=0, le=1.0, description="No packet for this long = lost.")
    reconnect_window_s: float = Field(
        1.7,
        ge=0,
        le=1.8,
        description="How long after the last packet from the drone the radio keeps trying to "
        "get the link back by itself (reconnecting with the TOC cache and streaming the last "
        "setpoint again at once). It must end before the firmware's 2 s motor cut-off, with "
        "time left for the resumed setpoint to arrive; 0 turns the ride-out off (a lost link "
        "then stays lost until reconnect()).",
    )
    command_timeout_s: float = Field(
        2.0, gt=0, description="Extra time a command may take beyond its own duration."
    )
    connect_timeout_s: float = Field(
        20.0,
        gt=0,
        description="Wall seconds allowed for link set-up and TOC download (cflib's timers are "
        "wall-clock); a TOC download still answering then may go on up to connect_max_s.",
    )
    connect_max_s: float = Field(
        600.0,
        gt=0,
        description="Wall seconds a progressing TOC download may take in all: cflib fetches one "
        "item per round trip (~880 on firmware 2026.08), so a cold TOC cache on a slow link "
        "takes items x round trip; later connects read the cache.",
    )
    notify_remain_valid_ms: int = Field(
        100,
        ge=0,
        le=1500,
        description="How long the last streamed setpoint stays valid after notify-setpoint-stop "
        "(firmware: the watchdog is set back by 2000 ms minus this), so the high-level commander "
        "takes over before the 2 s cut-off can trigger; 0 (cflib's default) makes the old "
        "setpoint look 2 s old at once.",
    )
    low_battery_v: float = Field(
        3.3,
        gt=2.5,
        lt=4.3,
        description="Battery voltage below which BatteryState.low is set (the firmware's "
        "pm.state low-power also sets it).",
    )
    takeoff_tolerance_m: float = Field(
        0.10, gt=0, description="Height error accepted as 'takeoff/land reached'."
    )
    landed_height_m: float = Field(
        0.05,
        gt=0,
        description="Height above the land target under which a drone counts as landed when "
        "the supervisor does not say so.",
    )

    @model_validator(mode="after")
    def _window_after_the_loss_is_seen(self) -> Self:
        window_s = self.reconnect_window_s
        if window_s != 0 and not window_s > self.link_timeout_s:
            raise ValueError(
                f"radio.reconnect_window_s ({window_s:g} s) must be longer than "
                f"radio.link_timeout_s ({self.link_timeout_s:g} s), or 0 to turn the ride-out "
                "off: the window counts from the last packet, and a loss is only seen after "
                "link_timeout_s"
            )
        return self
