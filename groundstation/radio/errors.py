"""Typed radio errors: the pipeline decides what to do from the type, the operator from the text."""

from __future__ import annotations

from groundstation.errors import GroundStationError


class RadioError(GroundStationError, RuntimeError):
    """Base of every error the radio raises."""


class NotConnected(RadioError):
    """A command or stream was used before ``connect`` or after ``close``."""

    def __init__(self, uri: str, action: str):
        self.uri = uri
        self.action = action
        super().__init__(f"{uri}: cannot {action}: the radio is not connected")


class ConnectionFailed(RadioError):
    """cflib could not open the link or set it up (no dongle, no drone, no driver, TOC error)."""

    def __init__(self, uri: str, reason: str):
        self.uri = uri
        self.reason = reason
        super().__init__(f"{uri}: connection failed: {reason}")


class LinkLost(RadioError):
    """No packet from the drone for ``link_timeout_s``, or cflib reported the link gone.

    ``final`` once the radio gave up (the ride-out window passed, or cflib dropped the link
    with the ride-out off): the drone then levels out and its watchdog stops the motors, at
    the latest at ``motors_off_by_s`` (clock time, 2 s after the last setpoint it can have
    received); only ``reconnect()`` gets the link back.
    """

    def __init__(
        self,
        uri: str,
        silent_s: float | None = None,
        reason: str = "",
        *,
        final: bool = False,
        motors_off_by_s: float | None = None,
    ):
        self.uri = uri
        self.silent_s = silent_s
        self.reason = reason
        self.final = final
        self.motors_off_by_s = motors_off_by_s
        detail = reason or (f"no packet for {silent_s:.2f} s" if silent_s is not None else "lost")
        if final:
            by = f" by t={motors_off_by_s:.2f} s" if motors_off_by_s is not None else ""
            super().__init__(
                f"{uri}: link lost for good ({detail}): the drone levels out, then its "
                f"watchdog stops the motors{by}"
            )
        else:
            super().__init__(f"{uri}: link lost ({detail})")


class CommandTimeout(RadioError):
    """A command was sent but its effect was not seen in time (or it could not be sent)."""

    def __init__(self, uri: str, command: str, timeout_s: float, detail: str = ""):
        self.uri = uri
        self.command = command
        self.timeout_s = timeout_s
        suffix = f": {detail}" if detail else ""
        super().__init__(f"{uri}: {command} timed out after {timeout_s:.2f} s{suffix}")


class ArmRejected(RadioError):
    """The supervisor refused to arm (or never reported armed)."""

    def __init__(self, uri: str, reason: str):
        self.uri = uri
        self.reason = reason
        super().__init__(f"{uri}: arming rejected: {reason}")


class FirmwareLocked(RadioError):
    """The supervisor is in the locked state: only a power cycle of the Crazyflie clears it."""

    def __init__(self, uri: str, action: str):
        self.uri = uri
        self.action = action
        super().__init__(
            f"{uri}: cannot {action}: the Crazyflie is locked (setpoint watchdog or emergency "
            "stop); restart it"
        )


class LogConfigError(ConnectionFailed):
    """A log variable the radio needs is missing from the drone's TOC, or a block was refused."""

    def __init__(self, uri: str, detail: str):
        super().__init__(uri, f"log configuration: {detail}")


class ParamError(RadioError):
    """A parameter is unknown to the drone or its write was not confirmed."""

    def __init__(self, uri: str, name: str, detail: str):
        self.uri = uri
        self.name = name
        super().__init__(f"{uri}: parameter {name!r}: {detail}")
