"""Which ``sim://name`` URI means which SimWorld (process-wide, thread-safe).

A dry run builds its world, registers it and hands the URI to the radio; cflib's
``get_link_driver`` then reaches the simulated driver, which looks the world up here.
"""

from __future__ import annotations

import itertools
import threading
from typing import TYPE_CHECKING

from groundstation.errors import GroundStationError

if TYPE_CHECKING:
    from groundstation.sim.world import SimWorld

SCHEME = "sim://"
DEFAULT_NAME = "default"

_lock = threading.Lock()
_worlds: dict[str, SimWorld] = {}
_counter = itertools.count(1)


class UnknownWorldError(GroundStationError, LookupError):
    """A ``sim://`` URI names no registered world."""


def _name_of(uri: str) -> str:
    if not uri.startswith(SCHEME):
        raise ValueError(f"not a simulator URI: {uri!r} (expected sim://<name>)")
    name = uri[len(SCHEME) :].split("?", 1)[0].strip("/")
    return name


def register_world(world: SimWorld, name: str | None = None) -> str:
    """Make ``world`` reachable as ``sim://<name>`` and return that URI.

    Without a name the world keeps its own (``world.name``) or gets ``world<N>``. Registering
    a different world under a taken name is an error; re-registering the same one is not.
    """
    with _lock:
        if name is None:
            name = world.name or f"world{next(_counter)}"
        if not name or "/" in name or "?" in name:
            raise ValueError(f"invalid simulator world name {name!r}")
        existing = _worlds.get(name)
        if existing is not None and existing is not world:
            raise ValueError(f"a different world is already registered as {SCHEME}{name}")
        _worlds[name] = world
        world.name = name
    return SCHEME + name


def unregister_world(world_or_name: SimWorld | str) -> None:
    with _lock:
        if isinstance(world_or_name, str):
            _worlds.pop(world_or_name, None)
            return
        for key in [k for k, w in _worlds.items() if w is world_or_name]:
            del _worlds[key]


def get_world(uri: str, create_default: bool = True) -> SimWorld:
    """The world behind ``uri``; bare ``sim://`` gets (or creates) the default world."""
    name = _name_of(uri)
    with _lock:
        if name in _worlds:
            return _worlds[name]
        if name and name != DEFAULT_NAME:
            known = ", ".join(SCHEME + k for k in sorted(_worlds)) or "none"
            raise UnknownWorldError(
                f"no simulated world is registered as {uri!r} (registered: {known}); "
                "call groundstation.sim.registry.register_world(world, name) first"
            )
        if not create_default:
            raise UnknownWorldError(f"no default simulated world for {uri!r}")
    from groundstation.sim.world import SimWorld

    world = SimWorld(name=DEFAULT_NAME)
    with _lock:
        # Another thread may have created it meanwhile: keep the first.
        world = _worlds.setdefault(DEFAULT_NAME, world)
    return world


def registered_uris() -> list[str]:
    with _lock:
        return [SCHEME + name for name in sorted(_worlds)]
