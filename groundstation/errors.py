"""The root of the project's own errors.

Every error the ground station raises on purpose (bad profile, calibration, radio, camera,
planner misuse, log format...) derives from :class:`GroundStationError`, so a flight script or
the CLI can tell "the ground station refused or failed, with a message for a person" from a bug.
"""

from __future__ import annotations


class GroundStationError(Exception):
    """Base class of every error the ground station raises on purpose."""
