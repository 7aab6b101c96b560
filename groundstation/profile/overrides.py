"""Overrides on top of a profile file: ``--set KEY=VALUE``, a sim profile's ``[sim]`` table and
the flags that stand for dotted keys, all applied through the same validation as the file, so an
override's error names its key and value like a file's does."""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from groundstation.profile.loading import (
    ProfileError,
    find_profile,
    load_profile,
    profile_from_dict,
    read_toml,
)
from groundstation.profile.model import Profile

#: Where an override that did not come from a file is said to come from in errors.
COMMAND_LINE = "command line"


def parse_value(text: str) -> Any:
    """A value in TOML syntax (``5``, ``true``, ``[0, 0, 1]``, ``"x"``); ``a,b,c`` is a list
    and anything else is a string, so ``--set camera.source=0`` and ``--start 0,0,1`` work."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if "," in text:
            return [parse_value(t) for t in text.split(",")]
        return text


def parse_assignment(item: str) -> tuple[str, Any]:
    """``KEY=VALUE`` -> (dotted key, parsed value)."""
    if "=" not in item:
        raise ProfileError(COMMAND_LINE, [f"--set {item!r}: expected KEY=VALUE"])
    key, value = item.split("=", 1)
    return key.strip(), parse_value(value.strip())


def sim_table(path: Path | str) -> dict[str, Any]:
    """The ``[sim]`` table of a sim profile (a path or a shipped name) as ``sim.*`` overrides."""
    p = find_profile(path)
    table = read_toml(p).get("sim", {})
    if not isinstance(table, dict):
        raise ProfileError(p, ["sim: expected a table"])
    return {f"sim.{k}": v for k, v in table.items()}


def apply_overrides(profile: Profile, overrides: Mapping[str, object]) -> Profile:
    """A new profile with dotted-key overrides applied, validated like a file (errors name the
    key and value)."""
    data = profile.model_dump(mode="json")
    for key, value in overrides.items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        if (
            isinstance(node.get(parts[-1]), str)
            and isinstance(value, int | float)
            and not isinstance(value, bool)
        ):
            value = str(value)  # a text setting given a number: `--set camera.source=0`
        node[parts[-1]] = value
    return profile_from_dict(data, COMMAND_LINE, base_dir=profile.base_dir)


def load_with_overrides(
    path: Path | str | None = None,
    *,
    sim_profile: Path | str | None = None,
    assignments: Iterable[str] = (),
    overrides: Mapping[str, object] | None = None,
) -> Profile:
    """A profile file, then a sim profile's ``[sim]`` table, then ``KEY=VALUE`` assignments
    (text, TOML syntax), then already-typed ``overrides``: later ones win."""
    profile = load_profile(path)
    merged: dict[str, object] = {}
    if sim_profile is not None:
        merged.update(sim_table(sim_profile))
    merged.update(parse_assignment(item) for item in assignments)
    merged.update(overrides or {})
    return apply_overrides(profile, merged) if merged else profile
