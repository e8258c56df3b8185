"""What the ground-station tests share."""

from __future__ import annotations

from collections.abc import Callable

from gcs.tui.app import SkywayApp


def logged(app: SkywayApp, line: str) -> Callable[[], bool]:
    """A condition: ``line`` is in the event log."""
    return lambda: line in app.event_log.lines_text
