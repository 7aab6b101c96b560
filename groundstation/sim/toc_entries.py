"""Bind the flight modules' live attributes as TOC entries (``toc_params()``/``toc_log_vars()``).

The controller, the power distribution and the supervisor publish their firmware names through
the firmware's TOC hook (``SimFirmware._provided``); these helpers make the entries. A getter
reads the live object and a setter writes it, so a parameter write changes the running
controller exactly as on the real drone. Names, types and flags are then taken from the
firmware build (``sim/toc.py``), so the ``type_id`` given here only matters for names the build
lacks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from groundstation.sim import protocol as P
from groundstation.sim.toc import LogVar, ParamVar


def float_log(group: str, name: str, obj: Any, attr: str) -> LogVar:
    return LogVar(group, name, P.LOG_FLOAT, lambda: float(getattr(obj, attr)))


def log(group: str, name: str, type_id: int, getter: Callable[[], float]) -> LogVar:
    return LogVar(group, name, type_id, getter)


def param(
    group: str,
    name: str,
    type_id: int,
    getter: Callable[[], float],
    setter: Callable[[float], None] | None,
    persistent: bool = False,
) -> ParamVar:
    """A parameter whose value starts as ``getter()`` and whose writes call ``setter``."""
    return ParamVar(
        group,
        name,
        type_id,
        getter(),
        readonly=setter is None,
        persistent=persistent,
        on_set=setter,
    )


def float_param(group: str, name: str, obj: Any, attr: str) -> ParamVar:
    """A float parameter that is ``obj.attr`` (the firmware's PID gains are persistent)."""
    return param(
        group,
        name,
        P.PARAM_FLOAT,
        lambda: float(getattr(obj, attr)),
        lambda v: setattr(obj, attr, float(v)),
        persistent=True,
    )


def uint16_param(group: str, name: str, obj: Any, attr: str) -> ParamVar:
    return param(
        group,
        name,
        P.PARAM_UINT16,
        lambda: float(getattr(obj, attr)),
        lambda v: setattr(obj, attr, float(int(v) & 0xFFFF)),
        persistent=True,
    )


def stored_param(group: str, name: str, type_id: int, value: float) -> ParamVar:
    """A parameter the firmware only reads at boot: it keeps what is written, no effect."""
    return ParamVar(group, name, type_id, float(value), persistent=True)
