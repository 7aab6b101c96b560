"""The simulated firmware's log and parameter tables of contents.

Every name and type comes from the firmware build in ``firmware_toc`` (the names a deck-less
Crazyflie running that release reports, deck drivers' groups included, as on the real one).
An entry means something when the simulator binds it: a getter for a log variable, a value
and a setter for a parameter (``SimFirmware`` binds the estimate, commander, supervisor,
power, radio and LED names; other modules add theirs through ``toc_log_vars()`` /
``toc_params()``, see ``SimFirmware``). Unbound log variables read 0, as a deck driver's
variables do when its deck is absent; unbound parameters keep the value they are set to, start
at the literal the firmware initialises them with (0 when that is not a plain literal) and
change nothing in the simulation.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from groundstation.sim import protocol as P
from groundstation.sim.firmware_toc import LOG, PARAM

PERSISTENT = 0x100


def _zero() -> float:
    return 0.0


@dataclass(frozen=True, slots=True)
class LogVar:
    group: str
    name: str
    type_id: int
    getter: Callable[[], float] = _zero

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"


@dataclass(slots=True)
class ParamVar:
    group: str
    name: str
    type_id: int
    value: float
    readonly: bool = False
    persistent: bool = False
    core: bool = True
    on_set: Callable[[float], None] | None = None
    default: float = field(init=False)
    stored: float | None = None

    def __post_init__(self) -> None:
        self.default = self.value

    @property
    def full_name(self) -> str:
        return f"{self.group}.{self.name}"

    @property
    def toc_type_byte(self) -> int:
        b = self.type_id
        if self.persistent:
            b |= P.PARAM_FLAG_EXTENDED
        if self.core:
            b |= P.PARAM_FLAG_CORE
        if self.readonly:
            b |= P.PARAM_FLAG_RO
        return b

    def pack(self) -> bytes:
        return struct.pack("<" + P.PARAM_TYPES[self.type_id], coerce(self.type_id, self.value))


def coerce(type_id: int, value: float) -> float | int:
    """A value as the firmware's variable of that type holds it (ints saturate, NaN -> 0)."""
    code = P.PARAM_TYPES.get(type_id) or P.LOG_TYPES[type_id][0]
    if code in "efd":
        return float(value)
    size = struct.calcsize(code)
    signed = code.islower()
    lo, hi = (
        (-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1)
        if signed
        else (0, (1 << (8 * size)) - 1)
    )
    if isinstance(value, float) and not math.isfinite(value):
        return 0
    return int(min(max(int(value), lo), hi))


def build_log_toc(bound: Iterable[LogVar]) -> list[LogVar]:
    """The firmware's log TOC with the simulator's getters; extra names are appended."""
    by_name = {v.full_name: v for v in bound}
    toc = []
    for group, name, type_id, _core in LOG:
        mine = by_name.pop(f"{group}.{name}", None)
        getter = mine.getter if mine is not None else _zero
        toc.append(LogVar(group, name, type_id, getter))
    toc.extend(by_name.values())  # names this build lacks (a simulator-only extension)
    return toc


def build_param_toc(bound: Iterable[ParamVar]) -> list[ParamVar]:
    """The firmware's parameter TOC; bound entries keep their value and setter."""
    by_name = {p.full_name: p for p in bound}
    toc = []
    for group, name, type_id, flags, initial in PARAM:
        mine = by_name.pop(f"{group}.{name}", None)
        readonly, persistent, core = (
            bool(flags & 0x40),
            bool(flags & PERSISTENT),
            bool(flags & 0x20),
        )
        if mine is not None:
            mine.type_id, mine.readonly, mine.persistent, mine.core = (
                type_id,
                readonly or mine.readonly,
                persistent,
                core,
            )
            toc.append(mine)
        else:
            value = initial if initial is not None and math.isfinite(initial) else 0.0
            toc.append(ParamVar(group, name, type_id, value, readonly, persistent, core))
    toc.extend(by_name.values())
    return toc


def toc_crc(entries: list[tuple[str, int]]) -> int:
    text = ";".join(f"{name}:{t}" for name, t in entries)
    return zlib.crc32(text.encode("ascii")) & 0xFFFFFFFF
