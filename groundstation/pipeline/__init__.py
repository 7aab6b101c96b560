"""The flight pipeline (``Pipeline``) over a built rig (``Rig``): one object per concern.

``rig`` the parts of one flight; ``desk`` the operator's state and actions; ``control`` the
bring-up and the planner/setpoint loop; ``feeds`` vision, telemetry and truth; ``safe_exit`` the
way out and the summary; ``journal`` what the run decided and counted; ``attitude`` the recent
attitude for vision. Flight code: it never imports the simulator or the profile.
"""

from groundstation.pipeline.attitude import AttitudeHistory
from groundstation.pipeline.journal import RunStats
from groundstation.pipeline.pipeline import Pipeline, PipelineError
from groundstation.pipeline.rig import Rig, SimulatedWorld
from groundstation.pipeline.safe_exit import WATCHDOG_CUTOFF_S, run_to_completion

__all__ = [
    "WATCHDOG_CUTOFF_S",
    "AttitudeHistory",
    "Pipeline",
    "PipelineError",
    "Rig",
    "RunStats",
    "SimulatedWorld",
    "run_to_completion",
]
