"""Which ``sim://name`` URI means which simulated world (process-wide, thread-safe).

A dry run builds its world, registers it and hands the URI to the radio; cflib's
``get_link_driver`` then reaches the simulated driver, which looks the world up here (through
``sim.uri.world_for_uri``, which also creates the default and URI-configured worlds). The
registry is only a map of names: it imports no world, so ``sim.world`` can import it.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable
from typing import Protocol, TypeVar

from groundstation.errors import GroundStationError

SCHEME = "sim://"
DEFAULT_NAME = "default"


class Registrable(Protocol):
    """What the registry needs from a world: a name it can set."""

    name: str | None


W = TypeVar("W", bound=Registrable)

_lock = threading.Lock()
_worlds: dict[str, Registrable] = {}
_counter = itertools.count(1)


class UnknownWorldError(GroundStationError, LookupError):
    """A ``sim://`` URI names no registered world."""


def split_uri(uri: str) -> tuple[str, str | None]:
    """``sim://name?query`` -> (name, query); query is None without a ``?``."""
    if not isinstance(uri, str) or not uri.startswith(SCHEME):
        raise ValueError(f"not a simulator URI: {uri!r} (expected sim://<name>)")
    rest = uri[len(SCHEME) :]
    name, sep, query = rest.partition("?")
    return name.strip("/"), (query if sep else None)


def check_name(name: str) -> str:
    if not name or "/" in name or "?" in name or "&" in name or name != name.strip():
        raise ValueError(f"invalid simulator world name {name!r}")
    return name


def register_world(world: Registrable, name: str | None = None) -> str:
    """Make ``world`` reachable as ``sim://<name>`` and return that URI.

    Without a name the world keeps its own (``world.name``) or gets ``world<N>``. Registering
    a different world under a taken name is an error; re-registering the same one is not.
    """
    with _lock:
        if name is None:
            name = world.name or f"world{next(_counter)}"
        check_name(name)
        existing = _worlds.get(name)
        if existing is not None and existing is not world:
            raise ValueError(f"a different world is already registered as {SCHEME}{name}")
        _worlds[name] = world
        world.name = name
    return SCHEME + name


def register_new(name: str, factory: Callable[[], W], accept: Callable[[W], None]) -> W:
    """The world registered as ``name``, or a new one from ``factory`` (atomically).

    ``accept(existing)`` is called on an already registered world and may raise to refuse it
    (a URI that asks for other settings than the world has).
    """
    check_name(name)
    with _lock:
        existing = _worlds.get(name)
    if existing is not None:
        accept(existing)  # type: ignore[arg-type]
        return existing  # type: ignore[return-value]
    world = factory()  # outside the lock: building a world takes a while
    with _lock:
        winner = _worlds.setdefault(name, world)
        winner.name = name
    if winner is not world:  # another thread created it meanwhile: keep the first
        accept(winner)  # type: ignore[arg-type]
    return winner  # type: ignore[return-value]


def unregister_world(world_or_name: Registrable | str) -> None:
    with _lock:
        if isinstance(world_or_name, str):
            _worlds.pop(world_or_name, None)
            return
        for key in [k for k, w in _worlds.items() if w is world_or_name]:
            del _worlds[key]


def lookup(uri: str) -> Registrable:
    """The world registered under the URI's name (bare ``sim://`` means ``default``)."""
    name = split_uri(uri)[0] or DEFAULT_NAME
    with _lock:
        world = _worlds.get(name)
        known = ", ".join(SCHEME + k for k in sorted(_worlds)) or "none"
    if world is None:
        raise UnknownWorldError(
            f"no simulated world is registered as {uri!r} (registered: {known}); "
            "call groundstation.sim.registry.register_world(world, name) first, or configure "
            f"a new one in the URI: {SCHEME}{name}?<setting>=<value>&... (see docs/simulator.md)"
        )
    return world


def registered_uris() -> list[str]:
    with _lock:
        return [SCHEME + name for name in sorted(_worlds)]
