"""The planner's phases as objects, one module per phase or family, and the sets rules use.

``registry.behaviours()`` builds one object per phase for a flight; the sets (terminal,
position, push, timed) are re-exported here because rules everywhere are written in them.
"""

from groundstation.planner.phases.sets import (
    POSITION_PHASES,
    PUSH_PHASES,
    TERMINAL_PHASES,
    TIMED_PHASES,
)

__all__ = ["POSITION_PHASES", "PUSH_PHASES", "TERMINAL_PHASES", "TIMED_PHASES"]
