"""The help screen: every key binding of the app and the map, and the command-bar words
(MAVProxy's vehicle words and the ground station's ``pad busy`` / ``pad free``)."""

from __future__ import annotations

from typing import ClassVar

from rich.markup import escape
from rich.table import Table
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

from gcs.tui.commandbar import DEFAULT_BUSY_S, WORDS

# The ground station's own map words: NODE is a node id or a building name, as in the form.
PAD_WORDS = (
    ("pad busy NODE [SECONDS]",
     f"the pad cannot be landed on for SECONDS from now (default {DEFAULT_BUSY_S:g}); a flying "
     "mission replans at the next node if it would stop there, else the next plan avoids it"),
    ("pad free NODE", "the pad's busy windows are cleared; plans may stop there again"),
)


def _rows(bindings: list[BindingType]) -> list[tuple[str, str]]:
    out = []
    for b in bindings:
        if isinstance(b, Binding):
            out.append((b.key_display or b.key, b.description))
    return out


def help_table(sections: list[tuple[str, list[BindingType]]]) -> Table:
    """A table of keys by section."""
    table = Table(box=None, show_header=False, padding=(0, 2))
    table.add_column(style="bold cyan", no_wrap=True)
    table.add_column()
    for title, bindings in sections:
        table.add_row(f"[b u]{title}[/]", "")
        for key, desc in _rows(bindings):
            table.add_row(key, desc)
        table.add_row("", "")
    table.add_row("[b u]Command bar[/]", "")
    for word in WORDS:
        if not word.startswith("pad "):
            table.add_row(":", word)
    for usage, what in PAD_WORDS:
        table.add_row(":", f"{escape(usage)}\n  [dim]{escape(what)}[/]")
    return table


class HelpScreen(ModalScreen[None]):
    """Lists the keys; any of escape, q or ? closes it."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape,q,question_mark", "dismiss", "Close help"),
    ]

    def __init__(self, sections: list[tuple[str, list[BindingType]]]) -> None:
        super().__init__()
        self.sections = sections

    def compose(self) -> ComposeResult:
        with VerticalScroll(id="help-box"):
            yield Static("[b]Skyway ground station — keys[/b]\n", id="help-title")
            yield Static(help_table(self.sections), id="help-keys")

    async def action_dismiss(self, result: None = None) -> None:
        self.dismiss(None)
