"""What the ground-station tests share."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest
from textual.widgets import Input

from gcs.tui.app import SkywayApp


def logged(app: SkywayApp, line: str) -> Callable[[], bool]:
    """A condition: ``line`` is in the event log."""
    return lambda: line in app.event_log.lines_text


async def submit(pilot: Any, selector: str, text: str, *, timeout: float = 10.0) -> None:
    """Enter ``text`` in the Input ``selector``, submitted by the Input's own action rather than
    an enter key: with a flight running the app never idles, and a pilot key press waits for
    idleness up to a second at a time. Returns once the app has taken it (it clears the field)."""
    field = pilot.app.query_one(selector, Input)
    field.focus()
    t0 = time.monotonic()
    while not field.has_focus:
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"{selector} never took the focus")
        await pilot.pause(0.05)
    field.value = text
    await field.action_submit()
    while field.value:
        if time.monotonic() - t0 > timeout:
            pytest.fail(f"{text!r} in {selector} was never taken; log: "
                        f"{pilot.app.event_log.lines_text[-5:]}")
        await pilot.pause(0.05)
