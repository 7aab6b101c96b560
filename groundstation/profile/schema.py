"""The profile's JSON schema, shipped for editors (``groundstation/profiles/profile.schema.json``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from groundstation.profile.model import Profile


def profile_schema() -> dict[str, Any]:
    schema = Profile.model_json_schema(mode="validation")
    schema["properties"].pop("base_dir", None)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "Perching ground station profile"
    return schema


def write_schema(path: Path) -> None:
    path.write_text(json.dumps(profile_schema(), indent=2) + "\n", encoding="utf-8")
