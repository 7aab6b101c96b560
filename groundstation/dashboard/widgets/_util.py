"""Small helpers shared by the panels."""

from __future__ import annotations

from textual.widget import Widget
from textual.widgets import Static

from groundstation.dashboard.view import Level

LEVEL_CLASSES = {level: f"-{level.value}" for level in Level}


def set_level(widget: Widget, level: Level) -> None:
    """Exactly one of -idle/-ok/-warn/-error on the widget (the CSS paints them)."""
    for lv, cls in LEVEL_CLASSES.items():
        widget.set_class(lv is level, cls)


def set_text(widget: Static, text: object) -> None:
    """Update only when the content changed: no repaint for an unchanged figure.

    Every panel's cells have a fixed size, so a new text never needs a new layout (the costly
    part of a Textual update); only the widget itself is repainted.
    """
    if getattr(widget, "_last_text", None) != text:
        widget._last_text = text  # type: ignore[attr-defined]
        widget.update(text, layout=False)
