"""The profile: the model (``model``), loading with errors that name the key (``loading``),
overrides on top of a file (``overrides``), in-place edits (``editing``) and the JSON schema
(``schema``). Part of the composition layer: subsystems get their own section, never this."""

from groundstation.profile.editing import write_table
from groundstation.profile.loading import (
    ProfileError,
    find_profile,
    load_profile,
    profile_from_dict,
    read_toml,
)
from groundstation.profile.model import (
    DEFAULT_PROFILE,
    PROFILES_DIR,
    USER_PROFILES_DIR,
    GearSettings,
    Profile,
    shipped_profile_names,
)
from groundstation.profile.overrides import (
    apply_overrides,
    load_with_overrides,
    parse_assignment,
    parse_value,
    sim_table,
)
from groundstation.profile.schema import profile_schema, write_schema

__all__ = [
    "DEFAULT_PROFILE",
    "PROFILES_DIR",
    "USER_PROFILES_DIR",
    "GearSettings",
    "Profile",
    "ProfileError",
    "apply_overrides",
    "find_profile",
    "load_profile",
    "load_with_overrides",
    "parse_assignment",
    "parse_value",
    "profile_from_dict",
    "profile_schema",
    "read_toml",
    "shipped_profile_names",
    "sim_table",
    "write_schema",
    "write_table",
]
