"""From a spec to runs: cells, seeds, the replay command and the validated profile of each run.

Every run's profile is built by ``groundstation fly``'s own argument parser and
``build_profile`` from the run's replay command line, so replaying a run with that command flies
the very same profile by construction (the test checks it). Seeds are unique in a campaign and
interleaved over the cells (``first_seed + i * cells + cell``), so raising ``runs_per_cell``
keeps the runs already done; the runs are ordered the same way, so a partial campaign covers
every cell evenly.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import os
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from groundstation.campaign.conditions import CONDITIONS, DECIMALS, resolve_conditions, stream
from groundstation.campaign.spec import CampaignSpec, CampaignSpecError
from groundstation.campaign.table import finish_row
from groundstation.profile import (
    PROFILES_DIR,
    Profile,
    ProfileError,
    find_profile,
    shipped_profile_names,
)

REPLAY_PROGRAM = "groundstation"


@dataclass(frozen=True)
class PlannedRun:
    key: str  # spec hash : cell : seed (what resume skips on)
    cell: int
    seed: int
    conditions: dict[str, Any]  # the varied values of this run (grid cell + random draws)
    argv: list[str]  # ``groundstation`` arguments that replay it
    profile: dict[str, Any] = field(repr=False)  # the validated profile (JSON form)
    base_dir: str = ""
    time_limit_s: float = 300.0

    @property
    def replay(self) -> str:
        return shlex.join([REPLAY_PROGRAM, *self.argv])

    def task(self) -> dict[str, Any]:
        """What a worker needs (plain data: it crosses processes and machines)."""
        return {
            "key": self.key,
            "seed": self.seed,
            "profile": self.profile,
            "base_dir": self.base_dir,
            "time_limit_s": self.time_limit_s,
        }

    def finish(self, raw: dict[str, Any], time_scale: float) -> dict[str, Any]:
        """The table row of this run from what its worker returned (``table.finish_row``)."""
        return finish_row(
            raw,
            cell=self.cell,
            conditions=self.conditions,
            replay=self.replay,
            time_scale=time_scale,
        )


@dataclass
class CampaignPlan:
    spec: CampaignSpec
    spec_hash: str
    cells: list[dict[str, Any]]
    runs: list[PlannedRun]

    def cell_label(self, cell: int) -> str:
        return ", ".join(f"{k}={_show(v)}" for k, v in self.cells[cell].items()) or "all runs"


def _show(value: Any) -> str:
    return json.dumps(value) if isinstance(value, list | dict | str) else str(value)


# ---- values as command-line text ---------------------------------------------------------------


def toml_value(value: Any) -> str:
    """A value as TOML text that ``fly --set`` parses back to exactly the same value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as a --set value")


def _profile_arg(spec: CampaignSpec, name: str, where: Path | str | None) -> tuple[str, Path]:
    """(text for the command line, file) of a spec's profile reference."""
    relative = spec.base_dir / name
    if relative.is_file():
        path = relative.resolve()
    else:
        path = find_profile(name)
        if not path.is_file():
            shipped = ", ".join(shipped_profile_names())
            raise CampaignSpecError(
                where, [f"profile {name!r}: no such file, nor a shipped profile ({shipped})"]
            )
        path = path.resolve()
        if path.parent == PROFILES_DIR.resolve() and not relative.exists():
            return path.stem, path  # a shipped profile: its name is the portable spelling
    try:
        text = os.path.relpath(path)
        if text.startswith(".."):
            text = str(path)
    except ValueError:
        text = str(path)
    return text, path


def _fly_parser() -> argparse.ArgumentParser:
    # Deferred: the CLI and the spec load on demand (the spec checker imports this module).
    from groundstation.commands import fly

    parser = argparse.ArgumentParser(prog=f"{REPLAY_PROGRAM} fly")
    fly.add_arguments(parser)
    return parser


def build_run_profile(argv: list[str], parser: argparse.ArgumentParser | None = None) -> Profile:
    """The profile ``groundstation <argv>`` would fly (argv starts with "fly")."""
    # Deferred: the CLI and the spec load on demand (the spec checker imports this module).
    from groundstation.commands.fly import profile_options
    from groundstation.profile import load_with_overrides

    if not argv or argv[0] != "fly":
        raise ValueError(f"not a fly command: {argv!r}")
    args = (parser or _fly_parser()).parse_args(argv[1:])
    profile: Profile = load_with_overrides(**profile_options(args))
    return profile


def _int_keys() -> set[str]:
    """Dotted profile keys whose values are integers (random draws are rounded for them)."""
    # Deferred: the CLI and the spec load on demand (the spec checker imports this module).
    from groundstation.campaign.spec import _unwrap_model, profile_leaf_keys

    out = set()
    for key in profile_leaf_keys():
        model: Any = Profile
        info = None
        for part in key.split("."):
            info = model.model_fields[part]
            model = _unwrap_model(info.annotation) or info.annotation
        if info is not None and info.annotation is int:
            out.add(key)
    return out


def _draw(seed: int, key: str, low: float, high: float, integer: bool) -> float | int:
    rng = stream(seed, key)
    if integer:
        return int(rng.integers(round(low), round(high), endpoint=True))
    return round(float(rng.uniform(low, high)), DECIMALS) + 0.0


def run_argv(spec: CampaignSpec, profile_text: str, sim_text: str | None, seed: int) -> list[str]:
    """The replay command of one run (after ``groundstation``)."""
    argv = ["fly", "--sim", "--headless", "--profile", profile_text]
    if sim_text is not None:
        argv += ["--sim-profile", sim_text]
    argv += ["--seed", str(seed), "--time-scale", repr(float(spec.time_scale))]
    return argv


def plan_campaign(spec: CampaignSpec, path: Path | str | None = None) -> CampaignPlan:
    """Every run of the campaign, each profile validated; errors name the cell and the key."""
    profile_text, _ = _profile_arg(spec, spec.profile, path)
    sim_text = _profile_arg(spec, spec.sim_profile, path)[0] if spec.sim_profile else None
    parser = _fly_parser()
    head = run_argv(spec, profile_text, sim_text, 0)
    try:
        base = build_run_profile(head, parser)
    except ProfileError as exc:
        raise CampaignSpecError(path, [str(exc)]) from None
    spec_hash = _spec_hash(spec, base)
    int_keys = _int_keys()
    keys = list(spec.grid)
    cells = [
        dict(zip(keys, combo, strict=True)) for combo in itertools.product(*spec.grid.values())
    ]
    runs: list[PlannedRun] = []
    problems: list[str] = []
    bad_cells: set[int] = set()
    for i in range(spec.runs_per_cell):
        for c, cell in enumerate(cells):
            if c in bad_cells:
                continue
            seed = spec.first_seed + i * len(cells) + c
            drawn = {
                k: _draw(seed, k, lo, hi, k in int_keys) for k, (lo, hi) in spec.random.items()
            }
            values = {**spec.fixed, **cell, **drawn}
            argv = run_argv(spec, profile_text, sim_text, seed)
            for key, value in _overrides(values, seed, base).items():
                argv += ["--set", f"{key}={toml_value(value)}"]
            try:
                profile = build_run_profile(argv, parser)
            except ProfileError as exc:
                bad_cells.add(c)
                label = ", ".join(f"{k}={_show(v)}" for k, v in {**cell, **drawn}.items())
                problems += [f"cell {c} ({label}), seed {seed}: {p}" for p in exc.problems]
                continue
            runs.append(
                PlannedRun(
                    key=f"{spec_hash}:{c}:{seed}",
                    cell=c,
                    seed=seed,
                    conditions={**cell, **drawn},
                    argv=argv,
                    profile=profile.model_dump(mode="json"),
                    base_dir=str(profile.base_dir),
                    time_limit_s=spec.time_limit_s,
                )
            )
    if problems:
        raise CampaignSpecError(path, problems)
    return CampaignPlan(spec, spec_hash, cells, runs)


def _overrides(values: dict[str, Any], seed: int, base: Profile) -> dict[str, object]:
    plain = {k: v for k, v in values.items() if k not in CONDITIONS}
    derived = {k: v for k, v in values.items() if k in CONDITIONS}
    return {**plain, **resolve_conditions(derived, seed, base)}


def _spec_hash(spec: CampaignSpec, base: Profile) -> str:
    """What makes two runs with the same cell and seed the same run (not the run count)."""
    data = {
        "profile": base.model_dump(mode="json"),
        "fixed": spec.fixed,
        "grid": spec.grid,
        "random": {k: list(v) for k, v in spec.random.items()},
        "time_scale": spec.time_scale,
        "time_limit_s": spec.time_limit_s,
        "first_seed": spec.first_seed,
    }
    text = json.dumps(data, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]
