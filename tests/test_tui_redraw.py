"""What a screen update costs: a log line or a fleet-table change repaints its widget and does
not re-lay out the screen (a layout re-arranges and redraws every widget on it); the runner's
progress, tens of events a second at a high speedup, is drawn at the panels' own rate."""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import Callable
from typing import Any

from textual import messages
from textual.app import App, ComposeResult
from textual.message import Message
from textual.widget import Widget
from textual.widgets import DataTable, RichLog
from textual.widgets.data_table import ColumnKey

from gcs.cmd_map import network_from_args
from gcs.events import Delivered, Progress
from gcs.tui.app import GcsSetup, SkywayApp
from gcs.tui.base import SHOW_EVERY_S
from gcs.tui.battery import BatteryGauge
from gcs.tui.eventlog import EventLog
from gcs.tui.fleetview import upsert_row
from gcs.tui.telemetry import TelemetryPanel

LINES = 40  # more than the box holds, so the log scrolls


class _Box(App[None]):
    """One widget in a fixed box, as the ground station's stylesheet places its logs."""

    CSS = "#w { height: 10; width: 50; }"

    def __init__(self, make: Callable[[], Widget]) -> None:
        super().__init__()
        self.make = make

    def compose(self) -> ComposeResult:
        yield self.make()


def _run(make: Callable[[], Widget], body: Callable[[Any], Any]) -> list[Widget]:
    """Run ``body(widget)`` once the box is up; the widgets a screen layout was asked for."""
    asked: list[Widget] = []
    started = False

    def hook(message: Message) -> None:
        if started and isinstance(message, messages.Layout):
            asked.append(message.widget)

    async def go() -> None:
        nonlocal started
        app = _Box(make)
        async with app.run_test(size=(60, 14), message_hook=hook) as pilot:
            await pilot.pause()
            started = True
            widget = app.query_one("#w")
            for step in body(widget):
                step()
                await pilot.pause()
            await pilot.pause()

    asyncio.run(go())
    return asked


def _lines(log: Any) -> Any:
    for i in range(LINES):
        yield lambda i=i: (log.add(f"line {i}", time_s=float(i)) if isinstance(log, EventLog)
                           else log.write(f"line {i}"))


def test_a_log_line_repaints_the_log_and_never_lays_out_the_screen() -> None:
    seen: dict[str, Any] = {}

    def body(log: Any) -> Any:
        yield from _lines(log)

        def check() -> None:
            seen.update(height=log.virtual_size.height, y=log.scroll_y, max_y=log.max_scroll_y,
                        bar=log.vertical_scrollbar.window_virtual_size,
                        last=log.lines[-1].text if log.lines else "")
        yield check

    asked = _run(lambda: EventLog(id="w"), body)
    assert asked == []
    # It still scrolls as a log: every line is there, the newest at the bottom in view, and
    # the scrollbar knows the content's height.
    assert seen["height"] == LINES and seen["bar"] == LINES
    assert seen["max_y"] > 0 and seen["y"] == seen["max_y"]
    assert seen["last"].endswith("line 39")


def test_a_plain_rich_log_lays_out_the_screen_for_its_lines() -> None:
    # The control: the measure above sees layouts where Textual asks for them.
    asked = _run(lambda: RichLog(id="w"), lambda log: _lines(log))
    assert len(asked) >= 10


def test_fleet_table_columns_widen_for_a_wider_value_and_never_narrow() -> None:
    cols = ("drone", "state")
    widths: list[int] = []

    def body(table: Any) -> Any:
        def setup() -> None:
            for col in cols:
                table.add_column(col, key=col)
            upsert_row(table, "d1", ("d1", "idle"), cols)
        yield setup

        def width() -> None:
            widths.append(table.columns[ColumnKey("state")].content_width)
        yield width
        for state in ("charging", "stop", "flying", "standing", "idle"):
            yield lambda state=state: upsert_row(table, "d1", ("d1", state), cols)
            yield width
        yield lambda: upsert_row(table, "d1", ("d1", "charging and waiting"), cols)
        yield width

    asked = _run(lambda: DataTable(id="w"), body)
    assert widths[0] == len("state")  # the label, until a wider value comes
    assert widths[1:6] == [len("charging")] * 5  # grew once; "stop" and "idle" did not narrow it
    assert widths[6] == len("charging and waiting")
    # A layout for the new row and for each of the two growths, not one per update.
    assert 1 <= len([w for w in asked if isinstance(w, DataTable)]) <= 3, asked


def _progress(t: float, eta_s: float, soc: float) -> Progress:
    return Progress(t=t, frm="a", to="b", x=0.0, y=0.0, z=0.0, distance_left_m=10.0, soc=soc,
                    planned_soc=0.8, eta_s=eta_s, stops_ahead=())


def test_runner_progress_is_drawn_at_the_redraw_rate_and_in_order_with_other_events() -> None:
    city, graph, profile = network_from_args(argparse.Namespace(map="testbed", drone=None))
    app = SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=()))
    seen: dict[str, Any] = {}

    async def go() -> None:
        async with app.run_test(size=(150, 45)) as pilot:
            await pilot.pause()
            tel, battery = app.query_one(TelemetryPanel), app.query_one(BatteryGauge)
            battery.reset()
            # A burst, as the runner sends at a high speedup: one mission second apart.
            for k in range(50):
                app.missions.show(_progress(float(k), 100.0 + k, 1.0 - k / 100))
            seen["in the burst"] = tel.eta_s
            await pilot.pause(3 * SHOW_EVERY_S)
            seen["after a redraw"] = tel.eta_s
            seen["history"] = list(battery.history)
            # Another event draws what waits first, then itself: the delivery clears the ETA
            # and the progress before it never comes back over it.
            app.missions.show(_progress(50.0, 200.0, 0.5))
            app.missions.show(Delivered(t=51.0, node="b", soc=0.5, offset_m=0.0))
            seen["delivered"] = (tel.eta_s, tel.leg)
            await pilot.pause(3 * SHOW_EVERY_S)
            seen["later"] = tel.eta_s
            seen["last sample"] = battery.history[-1]

    asyncio.run(go())
    assert seen["in the burst"] is None  # nothing drawn per event
    assert seen["after a redraw"] == 149.0  # the latest progress, at the next redraw
    assert seen["history"] == [1.0 - k / 100 for k in range(50)]  # every SoC sample kept
    assert seen["delivered"] == (None, "delivered at b")
    assert seen["later"] is None
    assert seen["last sample"] == 0.5
