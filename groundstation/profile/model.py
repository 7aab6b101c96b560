"""The profile model: one TOML file that configures a flight, composed of each subsystem's section.

Each subsystem owns its section model (``<subsystem>/settings.py``); the profile only composes
them. That makes this package the composition layer's: subsystems never import it (they get
their own section), which import-linter checks.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

from pydantic import Field

from groundstation.dashboard.settings import DashboardSettings
from groundstation.estimation.settings import EstimationSettings
from groundstation.logbook.settings import LogbookSettings
from groundstation.mocap.settings import MocapSettings
from groundstation.planner.settings import PlannerSettings
from groundstation.radio.settings import RadioSettings
from groundstation.sim.settings import SimSettings
from groundstation.strict import StrictModel
from groundstation.vision.settings import CameraSettings, DetectionSettings, TargetSettings

#: The profiles and calibrations shipped with the package (package data, so an installed wheel
#: has them too). An operator's own profiles live anywhere, e.g. a ``profiles/`` folder.
PROFILES_DIR = Path(str(importlib.resources.files("groundstation") / "profiles"))
DEFAULT_PROFILE = PROFILES_DIR / "default.toml"
#: Where a bare profile name (``--profile sim_hard``) is looked for first.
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
    mocap: MocapSettings = Field(default_factory=MocapSettings)

    #: Folder of the file this profile came from; relative paths in it resolve against this.
    base_dir: Path = Field(PROFILES_DIR, exclude=True)

    def resolve(self, path: Path | str) -> Path:
        """A path from the profile, made absolute against the profile's folder."""
        p = Path(path).expanduser()
        return p if p.is_absolute() else (self.base_dir / p).resolve()

    @property
    def calibration_path(self) -> Path:
        return self.resolve(self.camera.calibration)


def shipped_profile_names() -> list[str]:
    """Names of the profiles shipped with the package (``default``, ``sim_hard``, ...)."""
    return sorted(p.stem for p in PROFILES_DIR.glob("*.toml"))
