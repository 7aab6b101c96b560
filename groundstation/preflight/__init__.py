"""The preflight check (``groundstation check``): is this rig ready to leave the floor?

Each row measures one thing (profile, calibration, camera, target, radio, drone) and says pass,
warn or fail with the value it read; every row runs in bounded time, so an unplugged rig fails
clearly instead of hanging. Composition level: it builds its parts through
``groundstation.assembly`` and talks to the drone only through the radio's facets.
``report`` the rows and their table; ``bounded`` blocking calls with a deadline; ``camera``
and ``drone`` the rows; ``run`` puts them together.
"""

from groundstation.preflight.report import CheckRow, PreflightReport
from groundstation.preflight.run import PreflightOptions, run_preflight

__all__ = ["CheckRow", "PreflightOptions", "PreflightReport", "run_preflight"]
