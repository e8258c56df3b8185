"""The event log: mission events, connections and command results, stamped with vehicle time."""

from __future__ import annotations

from rich.text import Text
from textual.geometry import Size
from textual.reactive import Reactive
from textual.widgets import RichLog

from gcs.tui.plantable import clock

LEVEL_STYLE = {"info": "", "good": "green", "warn": "yellow", "error": "bold red"}


class BoxedLog(RichLog):
    """A RichLog in a box the stylesheet sizes: lines wrap at the box's width and the vertical
    scrollbar is always there, so a new line moves the scrollbar and repaints the log, and
    never re-lays out the screen (a plain RichLog does, for every line it is given)."""

    DEFAULT_CSS = """
    BoxedLog {
        overflow-x: hidden;
        overflow-y: scroll;
    }
    """

    virtual_size: Reactive[Size] = Reactive(Size(0, 0), layout=False)

    def __init__(self, *, id: str | None = None, max_lines: int | None = None) -> None:
        super().__init__(id=id, wrap=True, markup=False, min_width=1, max_lines=max_lines)

    def watch_virtual_size(self, size: Size) -> None:
        bar = self.vertical_scrollbar
        bar.window_virtual_size = size.height
        bar.window_size = self.scrollable_content_region.height


class EventLog(BoxedLog):
    """A scrolling log; times are vehicle seconds (never the wall clock, so runs replay alike)."""

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id, max_lines=2000)
        self.lines_text: list[str] = []

    def add(self, text: str, *, time_s: float | None = None, level: str = "info") -> None:
        """Log one line at ``level`` (info, good, warn, error)."""
        stamp = "  --  " if time_s is None else f"{clock(time_s):>6}"
        self.lines_text.append(text)
        self.write(Text.assemble((stamp, "dim"), " ", (text, LEVEL_STYLE.get(level, ""))))
