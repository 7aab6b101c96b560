"""The memory subsystem of a deck-less Crazyflie 2.1 (CRTP port 4), as firmware 2026.08 has it.

The firmware registers one handler per memory while it boots, and the order gives the ids
(``mem.c``, ``crtp_mem.c``): the configuration EEPROM (``eeprom.c``, from ``configblockInit``),
the high-level commander's trajectory memory (``crtp_commander_high_level.c``), the memory
tester (``mem.c``), the deck memory (``deck_memory.c``) and the DeckCtrl DFU memory
(``deckctrl_dfu_memory.c``). No deck means no 1-wire memories and an empty deck-memory info
section. The EEPROM and persistent parameters live in :class:`NonVolatile`, which the world keeps
across reboots, like the chip on the board.

Protocol (channel 0 info: count ``[1, n]``, details ``[2, id, type, size u32, serial 8+]``;
channel 1 read ``[id, addr u32, len]`` -> ``[id, addr, status, data...]``; channel 2 write
``[id, addr u32, data...]`` -> ``[id, addr, status]``; status 0 or EIO) re-derived from the
firmware's handling, not copied.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Protocol

EIO = 5
MAX_READ_LEN = 24  # what fits in a reply after the 6-byte header (cflib asks for <= 24)

# MemoryType_t (mem.h)
TYPE_EEPROM = 0x00
TYPE_TRAJ = 0x12
TYPE_TESTER = 0x15
TYPE_DECK_MEM = 0x19
TYPE_DECKCTRL_DFU = 0x20

EEPROM_SIZE = 0x1FFF
TRAJECTORY_MEMORY_SIZE = 4096  # 31 poly4d pieces of 132 bytes
TESTER_SIZE = 0x1000
DECK_MEM_SECTION_SIZE = 0x10000000
DECK_MAX_COUNT = 4
DECK_MEMORY_VERSION = 3
DECKCTRL_DFU_SIZE = 0x10000 + 0x8000

#: The configuration block a new Crazyflie ships with (configblockeeprom.c, version 1).
CONFIG_MAGIC = b"0xBC"
DEFAULT_RADIO_CHANNEL = 80
DEFAULT_RADIO_SPEED = 2  # 2 Mbit/s
DEFAULT_RADIO_ADDRESS = 0xE7E7E7E7E7


def config_block(
    channel: int = DEFAULT_RADIO_CHANNEL,
    speed: int = DEFAULT_RADIO_SPEED,
    pitch_trim: float = 0.0,
    roll_trim: float = 0.0,
    address: int = DEFAULT_RADIO_ADDRESS,
) -> bytes:
    body = CONFIG_MAGIC + struct.pack(
        "<BBBffBI", 1, channel, speed, pitch_trim, roll_trim, address >> 32, address & 0xFFFFFFFF
    )
    return body + bytes([sum(body) % 256])


@dataclass
class NonVolatile:
    """What survives a reboot: the EEPROM bytes and the stored persistent parameters."""

    eeprom: bytearray = field(
        default_factory=lambda: bytearray(config_block()).ljust(EEPROM_SIZE, b"\xff")
    )
    params: dict[str, float] = field(default_factory=dict)


class Memory(Protocol):
    type_id: int

    @property
    def size(self) -> int: ...

    def read(self, addr: int, length: int) -> bytes | None: ...

    def write(self, addr: int, data: bytes) -> bool: ...


class ByteMemory:
    """A plain block of bytes (EEPROM, trajectory memory): reads and writes must fit."""

    def __init__(self, type_id: int, data: bytearray):
        self.type_id = type_id
        self.data = data

    @property
    def size(self) -> int:
        return len(self.data)

    def read(self, addr: int, length: int) -> bytes | None:
        if addr + length > len(self.data):
            return None
        return bytes(self.data[addr : addr + length])

    def write(self, addr: int, data: bytes) -> bool:
        if addr + len(data) > len(self.data):
            return False
        self.data[addr : addr + len(data)] = data
        return True


class MemoryTester:
    """Reads give ``addr & 0xff``; writes count the bytes that differ from that pattern."""

    type_id = TYPE_TESTER
    size = TESTER_SIZE

    def __init__(self) -> None:
        self.write_errors = 0

    def read(self, addr: int, length: int) -> bytes | None:
        return bytes((addr + i) & 0xFF for i in range(length))

    def write(self, addr: int, data: bytes) -> bool:
        if any(b != (addr + i) & 0xFF for i, b in enumerate(data)):
            self.write_errors += 1
        return True


class DeckMemory:
    """The deck memory of a Crazyflie without decks: the info section holds only its version."""

    type_id = TYPE_DECK_MEM
    size = DECK_MEM_SECTION_SIZE * (DECK_MAX_COUNT + 1)

    def read(self, addr: int, length: int) -> bytes | None:
        if addr >= DECK_MEM_SECTION_SIZE:  # a deck's own section: there is no deck
            return None
        return bytes(DECK_MEMORY_VERSION if addr + i == 0 else 0 for i in range(length))

    def write(self, addr: int, data: bytes) -> bool:
        return addr < DECK_MEM_SECTION_SIZE  # commands to decks that are not there: ignored


class DeckCtrlDfuMemory:
    """DeckCtrl firmware updates: version 1, no DeckCtrl deck, nothing in DFU mode."""

    type_id = TYPE_DECKCTRL_DFU
    size = DECKCTRL_DFU_SIZE
    STATUS_CAN_ENABLE_DFU = 0x02

    def read(self, addr: int, length: int) -> bytes | None:
        if addr >= 0x10000:  # the DFU chip does not answer: no deck
            return None
        values = {0: 1, 1: 0, 2: self.STATUS_CAN_ENABLE_DFU}
        return bytes(values.get(addr + i, 0) for i in range(length))

    def write(self, addr: int, data: bytes) -> bool:
        return addr < 0x10000


class MemorySystem:
    """The registered memories and the CRTP memory port's requests."""

    CH_INFO, CH_READ, CH_WRITE = 0, 1, 2
    CMD_GET_NBR, CMD_GET_INFO = 1, 2

    def __init__(self, nonvolatile: NonVolatile, trajectory_memory: bytearray):
        self.eeprom = ByteMemory(TYPE_EEPROM, nonvolatile.eeprom)
        self.trajectories = ByteMemory(TYPE_TRAJ, trajectory_memory)
        self.tester = MemoryTester()
        self.mems: list[Memory] = [
            self.eeprom,
            self.trajectories,
            self.tester,
            DeckMemory(),
            DeckCtrlDfuMemory(),
        ]

    def handle(self, channel: int, data: bytes) -> bytes | None:
        """The reply to one memory-port packet (same channel), or None for no reply."""
        if channel == self.CH_INFO:
            if not data:
                return None
            if data[0] == self.CMD_GET_NBR:
                return bytes([self.CMD_GET_NBR, len(self.mems)])
            if data[0] == self.CMD_GET_INFO and len(data) >= 2 and data[1] < len(self.mems):
                mem = self.mems[data[1]]
                serial = bytes(8)  # the firmware pads a missing serial number to 8 bytes
                return bytes([self.CMD_GET_INFO, data[1], mem.type_id]) + (
                    struct.pack("<I", mem.size) + serial
                )
            return None
        if len(data) < 5 or data[0] >= len(self.mems):
            return None  # the firmware asserts on an unknown id; a simulator just stays quiet
        mem, (addr,) = self.mems[data[0]], struct.unpack("<I", data[1:5])
        if channel == self.CH_READ and len(data) >= 6:
            length = min(data[5], MAX_READ_LEN)
            content = mem.read(addr, length)
            status = 0 if content is not None else EIO
            return bytes(data[:5]) + bytes([status]) + (content or b"")
        if channel == self.CH_WRITE:
            ok = mem.write(addr, bytes(data[5:]))
            return bytes(data[:5]) + bytes([0 if ok else EIO])
        return None
