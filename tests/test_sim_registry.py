"""sim:// URIs: registration, lookup errors, the default world and cflib driver installation."""

from __future__ import annotations

import cflib.crtp
import pytest
from cflib.crtp.exceptions import WrongUriType

from groundstation.sim.driver import SimDriver, install_sim_driver
from groundstation.sim.registry import (
    UnknownWorldError,
    register_world,
    registered_uris,
    unregister_world,
)
from groundstation.sim.settings import SimSettings
from groundstation.sim.uri import world_for_uri
from groundstation.sim.world import SimWorld


def test_install_is_idempotent_and_first():
    install_sim_driver()
    install_sim_driver()
    assert cflib.crtp.CLASSES[0] is SimDriver
    assert sum(cls is SimDriver for cls in cflib.crtp.CLASSES) == 1


def test_register_lookup_unregister():
    world = SimWorld()
    uri = register_world(world, "reg-a")
    try:
        assert uri == "sim://reg-a" and world.name == "reg-a"
        assert world_for_uri("sim://reg-a") is world
        assert register_world(world, "reg-a") == uri  # same world again is fine
        with pytest.raises(ValueError, match="already registered"):
            register_world(SimWorld(), "reg-a")
        assert uri in registered_uris()
        assert [uri, "simulated Crazyflie"] in SimDriver().scan_interface()
    finally:
        unregister_world(world)
    with pytest.raises(UnknownWorldError, match="sim://reg-a"):
        world_for_uri("sim://reg-a")


def test_unnamed_worlds_get_distinct_names():
    a, b = SimWorld(), SimWorld()
    try:
        assert register_world(a) != register_world(b)
    finally:
        unregister_world(a)
        unregister_world(b)


def test_bare_uri_creates_one_default_world():
    try:
        first = world_for_uri("sim://")
        assert world_for_uri("sim://") is first and world_for_uri("sim://default") is first
        assert isinstance(first.settings, SimSettings)
    finally:
        unregister_world("default")


def test_unknown_name_lists_what_is_registered():
    world = SimWorld()
    register_world(world, "reg-known")
    try:
        with pytest.raises(UnknownWorldError) as info:
            world_for_uri("sim://reg-typo")
        assert "sim://reg-known" in str(info.value) and "register_world" in str(info.value)
    finally:
        unregister_world(world)


def test_driver_rejects_other_uris():
    with pytest.raises(WrongUriType):
        SimDriver().connect("radio://0/80/2M/E7E7E7E7E7", None, None)


def test_bad_names_are_rejected():
    with pytest.raises(ValueError, match="invalid"):
        register_world(SimWorld(), "a/b")
    with pytest.raises(ValueError, match="not a simulator URI"):
        world_for_uri("radio://0/80/2M")
