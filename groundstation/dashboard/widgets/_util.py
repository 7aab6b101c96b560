"""Small helpers shared by the panels.

Each panel is ONE Static painted with a Rich renderable rather than a tree of small widgets:
Textual's cost per refresh grows with the number of widgets it has to re-render and
composite, and this app repaints ten times a second in the control loop's event loop.
"""

from __future__ import annotations

from textual.visual import VisualType
from textual.widgets import Static

from groundstation.dashboard.view import Level

#: How a figure is painted at each level (Rich styles, so one Static can hold many figures).
LEVEL_STYLES = {
    Level.IDLE: "grey50",
    Level.OK: "green3",
    Level.WARN: "bold black on dark_orange",
    Level.ERROR: "bold white on red3",
}


def set_text(widget: Static, content: VisualType, key: object | None = None) -> bool:
    """Update only when the content changed: no repaint for an unchanged figure.

    ``key`` is what is compared (defaults to the content). Every panel has a fixed size, so a
    new text never needs a new layout (the costly part of a Textual update); only the widget
    itself is repainted. Returns True when it repainted.
    """
    key = content if key is None else key
    if getattr(widget, "_last_key", None) == key:
        return False
    widget._last_key = key  # type: ignore[attr-defined]
    widget.update(content, layout=False)
    return True
