"""The signals an operator's system sends end a flight like the first Ctrl+C.

``kill`` and systemd send SIGTERM, docker SIGTERM then SIGKILL 10 s later, a dropped SSH
connection SIGHUP, Ctrl+\\ SIGQUIT. Each one lands the drone through the planner (or quits
before flight); a second signal of any of these is an emergency stop, as a second Ctrl+C is.
The exit status of a run a signal ended (unless perched) is 128 + the signal's number, the
shell's convention: 130 for SIGINT, 143 SIGTERM, 129 SIGHUP, 131 SIGQUIT.

``groundstation fly`` always installs these handlers. A script using ``GroundStation`` gets
them only for the signals it left at their default: a program that installed its own handler
keeps it, and is then responsible for calling ``Pipeline.interrupt``.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
from collections.abc import Callable, Iterator

#: Signals that end a flight safely, those this platform has.
FLIGHT_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name)
    for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT")
    if hasattr(signal, name)
)

#: Python-level handlers that mean "nobody chose one": ours may replace them.
_DEFAULTS = (signal.SIG_DFL, signal.default_int_handler)


def signal_reason(sig: signal.Signals) -> str:
    """The run's reason text for a signal (Ctrl+C is how an operator knows SIGINT)."""
    return "interrupted (Ctrl+C)" if sig == signal.SIGINT else f"{sig.name} received"


@contextlib.contextmanager
def landing_on_signals(
    interrupt: Callable[[str, signal.Signals], None], *, only_defaults: bool = False
) -> Iterator[tuple[signal.Signals, ...]]:
    """Route :data:`FLIGHT_SIGNALS` to ``interrupt(reason, sig)`` on the running loop while
    the block runs; yields the signals handled. ``only_defaults`` leaves alone every signal
    the program already handles. Outside the main thread (no signals there) it handles none."""
    loop = asyncio.get_running_loop()
    installed: list[signal.Signals] = []
    for sig in FLIGHT_SIGNALS:
        if only_defaults and signal.getsignal(sig) not in _DEFAULTS:
            continue
        try:
            loop.add_signal_handler(sig, interrupt, signal_reason(sig), sig)
        except (NotImplementedError, RuntimeError, ValueError):
            continue  # not the main thread, or a platform without loop signal handlers
        installed.append(sig)
    try:
        yield tuple(installed)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)  # back to the default (the only thing replaced)
