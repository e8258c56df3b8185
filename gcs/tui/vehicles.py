"""The vehicles panel: connect to ``sim``, ``mavlink:<conn>`` or ``tello:<ip>``, see each link's
state, and choose the one that flies the mission."""

from __future__ import annotations

from collections.abc import Iterable

from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.widgets import Button, DataTable, Input

from gcs.tui.slots import LinkState, VehicleSlot

STATE_STYLE = {LinkState.CONNECTING: "yellow", LinkState.CONNECTED: "green",
               LinkState.LOST: "bold red", LinkState.FAILED: "red", LinkState.CLOSED: "dim"}


class VehiclesPanel(Vertical):
    """A URL input with Connect, and a table of vehicles; selecting a row picks the vehicle."""

    class Connect(Message):
        """Connect to ``url``."""

        def __init__(self, url: str) -> None:
            self.url = url
            super().__init__()

    class Selected(Message):
        """Fly missions with the vehicle in slot ``key``."""

        def __init__(self, key: str) -> None:
            self.key = key
            super().__init__()

    def compose(self) -> ComposeResult:
        with Horizontal(classes="row"):
            yield Input(placeholder="sim | mavlink:udpin:127.0.0.1:14550 | tello:IP",
                        id="vehicle-url")
            yield Button("Connect", id="vehicle-connect", variant="primary")
        table: DataTable[str | Text] = DataTable(id="vehicle-rows", cursor_type="row")
        table.add_columns("", "vehicle", "state", "SoC", "mode", "detail")
        yield table

    @on(Button.Pressed, "#vehicle-connect")
    @on(Input.Submitted, "#vehicle-url")
    def _connect(self, event: Button.Pressed | Input.Submitted) -> None:
        event.stop()
        url_input = self.query_one("#vehicle-url", Input)
        url = url_input.value.strip()
        if url:
            url_input.value = ""
            self.post_message(self.Connect(url))

    @on(DataTable.RowSelected, "#vehicle-rows")
    def _selected(self, event: DataTable.RowSelected) -> None:
        event.stop()
        if event.row_key.value is not None:
            self.post_message(self.Selected(event.row_key.value))

    def show(self, slots: Iterable[VehicleSlot], selected: str | None) -> None:
        """Redraw the table from the slots."""
        table = self.query_one("#vehicle-rows", DataTable)
        cursor = table.cursor_row
        table.clear()
        for slot in slots:
            t = slot.telemetry
            style = STATE_STYLE.get(slot.state, "")
            table.add_row(
                "▶" if slot.key == selected else "", slot.url,
                Text(slot.state.value, style=style),
                "" if t is None else f"{t.soc * 100:.0f}%", "" if t is None else t.mode,
                slot.detail, key=slot.key,
            )
        if table.row_count:
            table.move_cursor(row=min(max(cursor, 0), table.row_count - 1), animate=False)
