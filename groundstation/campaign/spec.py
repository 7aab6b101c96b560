"""The campaign spec: one TOML file, validated like a profile before any run starts.

    profile = "default"            # a path (relative to this file) or a shipped profile's name
    sim_profile = "sim_hard"       # optional: its [sim] table overrides the profile's
    runs_per_cell = 4              # seeded runs in every cell of the grid
    time_scale = 3.0               # simulated seconds per wall second, each run
    time_limit_s = 300             # wall seconds per run; past it the run is recorded as a timeout

    [fixed]                        # the same in every run (dotted profile keys or conditions)
    "sim.camera_drop_burst_rate" = 0.03

    [grid]                         # every combination is a cell
    wind_speed_mps = [0.0, 0.1, 0.2, 0.3]
    "sim.radio_latency_ms" = [0, 50, 100, 150, 200]

    [random]                       # drawn per run from its seed, uniform in [low, high]
    "sim.camera_noise_sigma" = [1.5, 4.0]

    [report]
    axes = ["wind_speed_mps", "sim.radio_latency_ms"]   # the heat map's x and y

Unknown keys are refused by name with a suggestion, NaN and inf are refused everywhere, and
every key is checked against the profile's schema (or the campaign's own conditions,
:mod:`.conditions`) here; :func:`groundstation.campaign.plan.plan_campaign` then validates every
cell's values against the profile itself.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError, field_validator, model_validator

from groundstation.campaign.conditions import CONDITION_KEYS, CONDITIONS
from groundstation.errors import GroundStationError
from groundstation.profile import Profile
from groundstation.profile.loading import format_errors
from groundstation.strict import StrictModel

#: Keys the spec sets through its own fields (or that only the campaign may set).
RESERVED_KEYS = {
    "sim.seed": "each run's seed comes from first_seed (runs get their own seeds)",
    "sim.time_scale": "set time_scale at the top of the spec",
}


class CampaignSpecError(GroundStationError, ValueError):
    """A spec that cannot be run; the message names the file, the key and a fix."""

    def __init__(self, path: Path | str | None, problems: list[str]):
        self.path = path
        self.problems = problems
        where = str(path) if path else "<campaign spec>"
        super().__init__(
            f"{where}: invalid campaign spec\n" + "\n".join(f"  - {p}" for p in problems)
        )


class ReportSettings(StrictModel):
    axes: list[str] | None = Field(
        None,
        description="The two grid keys of the heat maps (x, then y); default: the first two.",
        min_length=2,
        max_length=2,
    )


class CampaignSpec(StrictModel):
    """A whole campaign. Unknown keys are errors; numbers are finite."""

    name: str = Field("campaign", min_length=1)
    profile: str = Field("default", min_length=1, description="Profile path or shipped name.")
    sim_profile: str | None = Field(
        None, description="A profile path or name whose [sim] table overrides the profile's."
    )
    runs_per_cell: int = Field(1, ge=1, le=100_000)
    first_seed: int = Field(1, ge=0, le=2**31)
    time_scale: float = Field(3.0, gt=0, le=50)
    time_limit_s: float = Field(300.0, gt=0, le=86_400, description="Wall seconds per run.")
    fixed: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    random: dict[str, tuple[float, float]] = Field(default_factory=dict)
    report: ReportSettings = Field(default_factory=ReportSettings)

    #: Folder of the spec file: a relative profile path resolves against it.
    base_dir: Path = Field(Path("."), exclude=True)

    @field_validator("grid")
    @classmethod
    def _grid_values(cls, grid: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in grid.items():
            if not values:
                raise ValueError(f"grid key {key!r} has no values")
        return grid

    @field_validator("random")
    @classmethod
    def _ranges(cls, ranges: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
        for key, (low, high) in ranges.items():
            if low > high:
                raise ValueError(f"random range {key!r} = [{low}, {high}]: low is above high")
        return ranges

    @model_validator(mode="after")
    def _keys(self) -> CampaignSpec:
        problems = check_keys(self)
        if problems:
            raise ValueError("\n".join(problems))
        return self

    @property
    def axes(self) -> list[str]:
        """The heat map's two axes (x, y): the report's, else the first two grid keys."""
        if self.report.axes is not None:
            return list(self.report.axes)
        return list(self.grid)[:2]

    @property
    def varied_keys(self) -> list[str]:
        """Every key whose value differs between runs (the table's condition columns)."""
        return [*self.grid, *self.random]


# ---- keys ------------------------------------------------------------------------------------


def _unwrap_model(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()) or ():
        inner = _unwrap_model(arg)
        if inner is not None:
            return inner
    return None


def profile_leaf_keys(model: type[BaseModel] = Profile, prefix: str = "") -> list[str]:
    """Every dotted key a ``--set`` can reach (leaves of the profile's section models)."""
    keys: list[str] = []
    for name, info in model.model_fields.items():
        if info.exclude:
            continue
        sub = _unwrap_model(info.annotation)
        dotted = f"{prefix}{name}"
        if sub is not None and not _is_list_of_models(info.annotation):
            keys.extend(profile_leaf_keys(sub, dotted + "."))
        else:
            keys.append(dotted)
    return keys


def _is_list_of_models(annotation: Any) -> bool:
    origin = getattr(annotation, "__origin__", None)
    return origin in (list, tuple) and _unwrap_model(annotation) is not None


def check_keys(spec: CampaignSpec) -> list[str]:
    """Problems with the spec's keys (unknown, reserved, set twice, clashing), each named."""
    leaves = set(profile_leaf_keys())
    known = sorted(leaves | set(CONDITIONS))
    problems: list[str] = []
    seen: dict[str, str] = {}
    for table, keys in (("fixed", spec.fixed), ("grid", spec.grid), ("random", spec.random)):
        for key in keys:
            where = f"{table}.{key!r}" if "." in key else f"{table}.{key}"
            if key in RESERVED_KEYS:
                problems.append(f"{where}: not settable here ({RESERVED_KEYS[key]})")
            elif key not in leaves and key not in CONDITIONS:
                close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                problems.append(
                    f"{where}: not a profile key nor a campaign condition{hint} "
                    "(conditions: " + ", ".join(sorted(CONDITIONS)) + ")"
                )
            if key in seen:
                problems.append(f"{where}: also in [{seen[key]}]; a key goes in one table")
            seen.setdefault(key, table)
    for name in seen:
        for written in CONDITION_KEYS.get(name, ()):
            if written in seen:
                problems.append(
                    f"{name} and {written!r} both set: the condition {name} sets {written!r}"
                )
    for axis in spec.axes:
        if axis not in spec.grid:
            problems.append(f"report.axes: {axis!r} is not a grid key")
    return problems


# ---- loading ---------------------------------------------------------------------------------


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"sim": {"radio_latency_ms": [..]}}`` -> ``{"sim.radio_latency_ms": [..]}``."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, dotted + "."))
        else:
            out[dotted] = value
    return out


def _non_finite(value: Any, where: str) -> list[str]:
    if isinstance(value, float) and not math.isfinite(value):
        return [f"{where} = {value!r}: not a finite number"]
    if isinstance(value, list | tuple):
        return [p for i, v in enumerate(value) for p in _non_finite(v, f"{where}[{i}]")]
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _non_finite(v, f"{where}.{k}")]
    return []


def spec_from_dict(data: dict[str, Any], path: Path | str | None = None) -> CampaignSpec:
    data = dict(data)
    for table in ("fixed", "grid", "random"):
        if isinstance(data.get(table), dict):
            data[table] = _flatten(data[table])
    problems = _non_finite(data, "")
    if problems:
        raise CampaignSpecError(path, [p.lstrip(".") for p in problems])
    if path is not None:
        data["base_dir"] = Path(path).resolve().parent
    try:
        return CampaignSpec.model_validate(data)
    except ValidationError as exc:
        raise CampaignSpecError(path, _spec_errors(exc)) from None


def _spec_errors(exc: ValidationError) -> list[str]:
    problems = []
    for line in format_errors(exc, CampaignSpec):
        # Our own cross-key checks come back as one "Value error, a; b" on the whole spec.
        if " = a table: Value error, " in line and line.startswith(" = a table"):
            problems.extend(line.split("Value error, ", 1)[1].split("\n"))
        else:
            problems.append(line.lstrip(" ="))
    return problems


def load_spec(path: Path | str) -> CampaignSpec:
    """Read and validate a campaign spec (errors name the file and the key)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CampaignSpecError(p, ["file not found"]) from None
    except IsADirectoryError:
        raise CampaignSpecError(p, ["is a folder, not a TOML file"]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignSpecError(p, [f"cannot read: {exc}"]) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignSpecError(p, [f"not valid TOML: {exc}"]) from None
    if "base_dir" in data:
        raise CampaignSpecError(p, ["base_dir: unknown key (it is the spec file's folder)"])
    return spec_from_dict(data, p)
