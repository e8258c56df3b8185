"""The battery gauge: SoC as a bar, a sparkline of SoC over the flight, and the planned SoC."""

from __future__ import annotations

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.reactive import reactive
from textual.widgets import Label, ProgressBar, Sparkline

HISTORY = 240  # SoC samples kept for the sparkline


class BatteryGauge(Vertical):
    """Measured SoC (bar and history) beside the plan's predicted SoC."""

    soc: reactive[float | None] = reactive(None)
    planned: reactive[float | None] = reactive(None)

    def __init__(self, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.history: list[float] = []
        self._shown: tuple[str, str] | None = None  # the figures the label shows

    def compose(self) -> ComposeResult:
        yield Label("SoC -", id="battery-label")
        yield ProgressBar(total=100, show_eta=False, id="battery-bar")
        yield Sparkline([], id="battery-spark")

    def record(self, *socs: float) -> None:
        """Add measured SoC samples (0..1), oldest first."""
        if not socs:
            return
        self.history.extend(socs)
        del self.history[:-HISTORY]
        self.soc = socs[-1]
        self.query_one("#battery-spark", Sparkline).data = list(self.history)

    def reset(self) -> None:
        """Forget the history (a new flight or vehicle)."""
        self.history.clear()
        self.query_one("#battery-spark", Sparkline).data = []

    def watch_soc(self) -> None:
        self._relabel()
        if self.soc is not None:
            self.query_one("#battery-bar", ProgressBar).update(progress=round(self.soc * 100, 1))

    def watch_planned(self) -> None:
        self._relabel()

    def _relabel(self) -> None:
        measured = "-" if self.soc is None else f"{self.soc * 100:.0f}%"
        planned = "-" if self.planned is None else f"{self.planned * 100:.0f}%"
        if (measured, planned) != self._shown:  # a redraw only when a figure shown changes
            self._shown = (measured, planned)
            self.query_one("#battery-label", Label).update(  # its size is fixed (app.tcss)
                Text.assemble("SoC ", (f"{measured}   ", "bold"), f"planned {planned}"),
                layout=False)
        self.set_class(self.soc is not None and self.planned is not None
                       and self.soc < self.planned - 0.05, "-below-plan")
