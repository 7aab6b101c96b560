"""The firmware's console (CRTP port 0): text the firmware prints, as cflib's console sees it.

The firmware's ``DEBUG_PRINT`` prefixes a module tag (``SUP: Locked, reboot required``) and
the console module sends the text in packets of up to 30 bytes, flushing at each newline.
Nothing is kept for a client that connects later, as on the real drone (Bitcraze's console
example says to restart the Crazyflie to see its boot text). The simulated firmware prints
what the real one prints at boot and on the supervisor events a ground station cares about.
"""

from __future__ import annotations

from collections.abc import Callable

PORT = 0x00
CHANNEL = 0
MAX_TEXT = 30


class Console:
    def __init__(self, send: Callable[[int, int, bytes], bool]):
        self._send = send
        self.history: list[str] = []  # everything printed (for tests and the run summary)

    def print(self, module: str, text: str) -> None:
        """``DEBUG_PRINT`` from a module: ``MODULE: text``."""
        line = f"{module}: {text}" if module else text
        self.history.append(line)
        data = line.encode("ascii", "replace")
        for i in range(0, len(data), MAX_TEXT):
            self._send(PORT, CHANNEL, data[i : i + MAX_TEXT])
