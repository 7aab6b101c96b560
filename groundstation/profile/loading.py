"""Loading a profile: TOML in, a validated :class:`Profile` out, or an error that names the
file, the dotted key, the bad value and a suggestion for a misspelt key."""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from groundstation.errors import GroundStationError
from groundstation.profile.model import (
    DEFAULT_PROFILE,
    PROFILES_DIR,
    USER_PROFILES_DIR,
    Profile,
    shipped_profile_names,
)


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


def _settable_keys(model: type[BaseModel]) -> list[str]:
    """Keys a file may set (``base_dir`` is excluded: it comes from the file's location)."""
    return sorted(k for k, f in model.model_fields.items() if not f.exclude)


def format_errors(exc: ValidationError, model: type[BaseModel]) -> list[str]:
    """Each validation error as "dotted.key: message", with a suggestion for a mistyped key."""
    problems = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        dotted = ".".join(str(p) if not isinstance(p, int) else f"[{p}]" for p in loc)
        dotted = dotted.replace(".[", "[")
        if err["type"] == "extra_forbidden":
            owner = _model_at(model, loc)
            known = _settable_keys(owner) if owner else []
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
        raise ProfileError(path, format_errors(exc, Profile)) from None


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


def read_toml(p: Path) -> dict[str, Any]:
    """The TOML table of a profile file (or a sim profile), or a ProfileError naming the file."""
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
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(p, [f"not valid TOML: {exc}"]) from None


def load_profile(path: Path | str | None = None) -> Profile:
    """Load and validate a TOML profile: a path or a bare name (see :func:`find_profile`)."""
    p = find_profile(path)
    data = read_toml(p)
    if "base_dir" in data:
        raise ProfileError(p, ["base_dir: unknown key (it is set from the file's location)"])
    return profile_from_dict(data, p, base_dir=p.resolve().parent)
