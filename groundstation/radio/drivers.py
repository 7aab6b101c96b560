"""cflib's link drivers: initialised once per process, and the scan over them.

The radio knows only cflib. Which drivers exist is cflib's business (Crazyradio, USB, UDP...)
plus whatever the composition layer added to ``cflib.crtp.CLASSES`` before connecting: a dry
run installs the simulator's CRTP driver there, and only then do ``sim://`` URIs connect and
simulated worlds show up in a scan.
"""

from __future__ import annotations

import threading

import cflib.crtp

SIM_SCHEME = "sim://"

_lock = threading.Lock()
_ready = False


def init_drivers() -> None:
    """cflib's ``init_drivers`` appends to a global list, so call it once per process."""
    global _ready
    with _lock:
        if not _ready:
            cflib.crtp.init_drivers()
            _ready = True


def scan(address: int | None = None, include_sim: bool = True) -> list[str]:
    """URIs every installed driver answers for (blocking: call it in a thread)."""
    init_drivers()
    found = cflib.crtp.scan_interfaces(address)
    uris = [entry[0] if isinstance(entry, (list, tuple)) else str(entry) for entry in found]
    return [uri for uri in uris if include_sim or not uri.startswith(SIM_SCHEME)]


def crazyradio_probe() -> tuple[tuple[str, ...], str | None]:
    """The plugged-in Crazyradios' serials, and why none could be listed (None: no problem)."""
    try:
        from cflib.drivers import crazyradio

        return tuple(str(s) for s in crazyradio.get_serials()), None
    except Exception as exc:  # noqa: BLE001 - pyusb raises backend-specific errors
        return (), f"{type(exc).__name__}: {exc}"


def no_driver_hint(uri: str) -> str:
    """What to say when no installed driver takes ``uri``."""
    if uri.startswith(SIM_SCHEME):
        return (
            "no cflib driver takes sim:// URIs in this process: the simulator's driver is "
            "installed by the composition layer (groundstation.sim.driver.install_sim_driver) "
            "before connecting"
        )
    return "no cflib driver takes this URI (is it radio://, usb://, udp://?)"
