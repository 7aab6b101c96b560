"""The dashboard's panels; each paints a slice of :class:`~groundstation.dashboard.view.TelemetryView`."""

from groundstation.dashboard.widgets.event_log import EventLog
from groundstation.dashboard.widgets.link_health import LinkHealthPanel
from groundstation.dashboard.widgets.phase_strip import PhaseStrip
from groundstation.dashboard.widgets.pose_error import PoseErrorPanel

__all__ = ["EventLog", "LinkHealthPanel", "PhaseStrip", "PoseErrorPanel"]
