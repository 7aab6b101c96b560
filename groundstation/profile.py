"""The profile: one TOML file that configures a flight, validated at load.

Each subsystem owns its section model (``<subsystem>/settings.py``); this module composes them,
loads TOML with errors that name the file, the dotted key, the bad value and a suggestion for a
misspelt key, and writes the JSON schema shipped for editors (``groundstation/profiles/profile.schema.json``).
"""

from __future__ import annotations

import difflib
import importlib.resources
import json
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError

from groundstation.dashboard.settings import DashboardSettings
from groundstation.errors import GroundStationError
from groundstation.estimation.settings import EstimationSettings
from groundstation.logbook.settings import LogbookSettings
from groundstation.planner.settings import PlannerSettings
from groundstation.radio.settings import RadioSettings
from groundstation.sim.settings import SimSettings
from groundstation.strict import StrictModel
from groundstation.vision.settings import (
    CameraSettings,
    DetectionSettings,
    TargetSettings,
)

#: The profiles and calibrations shipped with the package (package data, so an installed wheel
#: has them too). An operator's own profiles live anywhere, e.g. a ``profiles/`` folder.
PROFILES_DIR = Path(str(importlib.resources.files("groundstation") / "profiles"))
DEFAULT_PROFILE = PROFILES_DIR / "default.toml"
#: Where a bare profile name (``--profile sim_hard``) is looked for, in order.
USER_PROFILES_DIR = Path("profiles")


class GearSettings(StrictModel):
    position_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.035), description="Perch gear contact point G in the body frame B."
    )


class Profile(StrictModel):
    """A whole ground-station profile. Unknown keys are errors."""

    name: str = "default"
    target: TargetSettings = Field(default_factory=TargetSettings)
    camera: CameraSettings = Field(default_factory=CameraSettings)
    detection: DetectionSettings = Field(default_factory=DetectionSettings)
    gear: GearSettings = Field(default_factory=GearSettings)
    estimation: EstimationSettings = Field(default_factory=EstimationSettings)
    planner: PlannerSettings = Field(default_factory=PlannerSettings)
    radio: RadioSettings = Field(default_factory=RadioSettings)
    sim: SimSettings = Field(default_factory=SimSettings)
    dashboard: DashboardSettings = Field(default_factory=DashboardSettings)
    logbook: LogbookSettings = Field(default_factory=LogbookSettings)

    #: Folder of the file this profile came from; relative paths in it resolve against this.
    base_dir: Path = Field(PROFILES_DIR, exclude=True)

    def resolve(self, path: Path | str) -> Path:
        """A path from the profile, made absolute against the profile's folder."""
        p = Path(path).expanduser()
        return p if p.is_absolute() else (self.base_dir / p).resolve()

    @property
    def calibration_path(self) -> Path:
        return self.resolve(self.camera.calibration)


class ProfileError(GroundStationError, ValueError):
    """A profile that cannot be used; the message names the file, key, value and a fix."""

    def __init__(self, path: Path | str | None, problems: list[str]):
        self.path = path
        self.problems = problems
        where = str(path) if path else "<profile>"
        super().__init__(f"{where}: invalid profile\n" + "\n".join(f"  - {p}" for p in problems))


def _model_at(model: type[BaseModel], loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The pydantic model that owns the key at ``loc`` (for suggestions)."""
    current: Any = model
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return None
        field = current.model_fields.get(part)
        if field is None:
            return None
        current = _unwrap(field.annotation)
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def _unwrap(annotation: Any) -> Any:
    """list[X] / X | None -> X, enough to walk nested models."""
    args = getattr(annotation, "__args__", None)
    if args:
        for arg in args:
            inner = _unwrap(arg)
            if isinstance(inner, type) and issubclass(inner, BaseModel):
                return inner
    return annotation


def _format_errors(exc: ValidationError, model: type[BaseModel]) -> list[str]:
    problems = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        dotted = ".".join(str(p) if not isinstance(p, int) else f"[{p}]" for p in loc)
        dotted = dotted.replace(".[", "[")
        if err["type"] == "extra_forbidden":
            owner = _model_at(model, loc)
            known = sorted(owner.model_fields) if owner else []
            close = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.5)
            hint = (
                f"; did you mean {'.'.join(map(str, loc[:-1] + (close[0],)))!r}?" if close else ""
            )
            if known and not close:
                hint = f"; known keys here: {', '.join(known)}"
            problems.append(f"{dotted}: unknown key{hint}")
        else:
            value = err.get("input")
            shown = repr(value) if not isinstance(value, dict) else "a table"
            problems.append(f"{dotted} = {shown}: {err['msg']}")
    return problems


def profile_from_dict(
    data: dict[str, Any], path: Path | str | None = None, base_dir: Path | None = None
) -> Profile:
    data = dict(data)
    if base_dir is not None:
        data["base_dir"] = base_dir
    try:
        return Profile.model_validate(data)
    except ValidationError as exc:
        raise ProfileError(path, _format_errors(exc, Profile)) from None


def shipped_profile_names() -> list[str]:
    """Names of the profiles shipped with the package (``default``, ``sim_hard``, ...)."""
    return sorted(p.stem for p in PROFILES_DIR.glob("*.toml"))


def find_profile(path: Path | str | None) -> Path:
    """The file a ``--profile`` value means: a path, or a bare name of a profile in
    ``./profiles/`` or shipped with the package; the shipped default when None."""
    if path is None:
        return DEFAULT_PROFILE
    p = Path(path)
    if p.exists() or p.suffix or len(p.parts) != 1:
        return p
    for folder in (USER_PROFILES_DIR, PROFILES_DIR):
        candidate = folder / f"{p.name}.toml"
        if candidate.is_file():
            return candidate
    return p


def load_profile(path: Path | str | None = None) -> Profile:
    """Load and validate a TOML profile: a path or a bare name (see :func:`find_profile`)."""
    p = find_profile(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        shipped = ", ".join(shipped_profile_names())
        raise ProfileError(
            p, [f"file not found (shipped profiles, usable by name: {shipped})"]
        ) from None
    except IsADirectoryError:
        raise ProfileError(p, ["is a folder, not a TOML file"]) from None
    except UnicodeDecodeError as exc:
        raise ProfileError(p, [f"not a text file (byte {exc.start} is not UTF-8)"]) from None
    except OSError as exc:
        raise ProfileError(p, [f"cannot read: {exc.strerror}"]) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(p, [f"not valid TOML: {exc}"]) from None
    if "base_dir" in data:
        raise ProfileError(p, ["base_dir: unknown key (it is set from the file's location)"])
    return profile_from_dict(data, p, base_dir=p.resolve().parent)


def profile_schema() -> dict[str, Any]:
    schema = Profile.model_json_schema(mode="validation")
    schema["properties"].pop("base_dir", None)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "Perching ground station profile"
    return schema


def write_schema(path: Path) -> None:
    path.write_text(json.dumps(profile_schema(), indent=2) + "\n", encoding="utf-8")
