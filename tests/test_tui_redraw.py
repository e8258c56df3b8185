"""What a screen update costs: a log line or a fleet-table change repaints its widget and does
not re-lay out the screen (a layout re-arranges and redraws every widget on it); the drone
moving repaints the map rows it left and entered, not the map; the runner's progress and a
vehicle's telemetry, tens a second at a high speedup, are drawn at the panels' own rate."""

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
from gcs.tui.mapview import Drone, MapView
from gcs.tui.scene import Scene
from gcs.tui.slots import LinkState, VehicleSlot
from gcs.tui.telemetry import TelemetryPanel
from links import LandedState, Telemetry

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


def _station() -> SkywayApp:
    """The ground station on the testbed map, with no vehicle yet."""
    city, graph, profile = network_from_args(argparse.Namespace(map="testbed", drone=None))
    return SkywayApp(GcsSetup(city=city, graph=graph, profile=profile, vehicles=()))


def _progress(t: float, eta_s: float, soc: float) -> Progress:
    return Progress(t=t, frm="a", to="b", x=0.0, y=0.0, z=0.0, distance_left_m=10.0, soc=soc,
                    planned_soc=0.8, eta_s=eta_s, stops_ahead=())


def test_runner_progress_is_drawn_at_the_redraw_rate_and_in_order_with_other_events() -> None:
    app = _station()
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


class _Map(MapView):
    """The map canvas, noting each row it is asked to draw."""

    def __init__(self, scene: Scene) -> None:
        super().__init__(scene, id="w")
        self.drawn: list[int] = []

    def render_line(self, y: int) -> Any:
        self.drawn.append(y)
        return super().render_line(y)


class _MapBox(App[None]):
    """The map in a bordered box, as the ground station shows it."""

    CSS = "#w { height: 16; width: 60; border: round white; }"

    def __init__(self, scene: Scene) -> None:
        super().__init__()
        self.scene = scene

    def compose(self) -> ComposeResult:
        yield _Map(self.scene)


def _cells(strips: list[Any]) -> list[list[tuple[str, Any]]]:
    return [[(seg.text, seg.style) for seg in strip] for strip in strips]


def test_the_drone_moving_redraws_the_map_rows_it_left_and_entered_only() -> None:
    city, graph, _ = network_from_args(argparse.Namespace(map="testbed", drone=None))
    scene = Scene(city, graph)
    seen: dict[str, Any] = {}

    async def go() -> None:
        app = _MapBox(scene)
        async with app.run_test(size=(70, 20)) as pilot:
            view = app.query_one(_Map)
            await pilot.pause()
            rows = view.view.rows
            # Two rooftops on different rows of the map.
            cell = {n: view.view.cell_of(*scene.position(n)) for n in graph.nodes}
            a, b = next((a, b) for a in graph.nodes for b in graph.nodes
                        if cell[a] and cell[b] and cell[a][1] != cell[b][1])
            view.path = (a, b)
            view.drone = Drone(*scene.position(a), 90.0)
            await pilot.pause()
            view.drawn.clear()
            view.drone = Drone(*scene.position(b), 90.0)
            await pilot.pause()
            seen["moved"] = set(view.drawn)
            seen["rows"] = {cell[a][1], cell[b][1]}
            shown = _cells(view.frame())
            seen["same as a full redraw"] = shown == _cells(view.redraw())
            seen["arrow"] = "".join(text for text, _ in shown[cell[b][1]])[cell[b][0]]
            view.drawn.clear()
            x, y = scene.position(b)
            view.drone = Drone(x + 1e-6, y, 90.0)  # within its cell, same heading
            await pilot.pause()
            seen["stayed"] = list(view.drawn)
            view.drawn.clear()
            view.path = (b, a)  # not the drone: the whole map
            await pilot.pause()
            seen["path"] = set(view.drawn) == set(range(rows))

    asyncio.run(go())
    assert seen["moved"] == seen["rows"], seen
    assert seen["same as a full redraw"]  # the row it left shows what was under it again
    assert seen["arrow"] == "→"
    assert seen["stayed"] == []
    assert seen["path"]


def _telemetry(t: float, x: float, soc: float) -> Telemetry:
    return Telemetry(time_s=t, x=x, y=0.0, z=10.0, lat=0.0, lon=0.0, alt=10.0, heading_deg=90.0,
                     speed_mps=5.0, soc=soc, voltage=16.0, armed=True, mode="GUIDED",
                     landed=LandedState.IN_AIR, gps_ok=True, ekf_ok=True, heartbeat_age_s=0.1)


def test_telemetry_faster_than_the_screen_is_drawn_once_a_redraw_with_the_latest() -> None:
    app = _station()
    seen: dict[str, Any] = {}

    async def go() -> None:
        async with app.run_test(size=(150, 45)) as pilot:
            await pilot.pause()
            # A vehicle over a socket, as its stream hands in each sample.
            slot = VehicleSlot(key="v1", url="udpin:127.0.0.1:14550",
                               state=LinkState.CONNECTED)
            app.slots[slot.key], app.selected = slot, slot.key
            tel, battery = app.query_one(TelemetryPanel), app.query_one(BatteryGauge)
            battery.reset()
            for k in range(30):  # a quarter of a vehicle second apart
                app.vehicle_links.take(slot, _telemetry(0.25 * k, float(k), 1.0 - k / 100))
            seen["in the burst"] = tel.telemetry
            await pilot.pause(3 * SHOW_EVERY_S)
            seen["after a redraw"] = (tel.telemetry.x if tel.telemetry else None,
                                      app.query_one(MapView).drone, battery.soc)
            seen["history"] = list(battery.history)

    asyncio.run(go())
    assert seen["in the burst"] is None  # nothing drawn per sample
    assert seen["after a redraw"] == (29.0, Drone(29.0, 0.0, 90.0), 0.71)
    # The gauge's SoC trace: one sample every half vehicle second, in order.
    assert seen["history"] == [1.0 - k / 100 for k in range(0, 30, 2)]


def test_the_telemetry_panel_aligns_its_values_and_cuts_a_long_one_with_an_ellipsis() -> None:
    app = _station()
    lines: list[str] = []

    async def go() -> None:
        async with app.run_test(size=(150, 45)) as pilot:
            panel = app.query_one(TelemetryPanel)
            panel.vehicle = "mavlink:udpin:127.0.0.1:14550?source_system=255&dialect=ardupilotmega"
            panel.telemetry = _telemetry(12.0, 3.5, 0.5)
            await pilot.pause()
            lines.extend("".join(seg.text for seg in panel.render_line(y)).rstrip()
                         for y in range(panel.content_size.height))

    asyncio.run(go())
    assert lines[0].startswith("vehicle mavlink:udpin:127.0.0.1:") and lines[0].endswith("…")
    labels = [ln.split(" ", 1)[0] for ln in lines if ln]
    assert labels == ["vehicle", "link", "speed", "pos", "alt", "speed", "mode", "leg", "ETA"]
    assert lines[3] == "pos     E     3.5  N     0.0 m"  # values in one column
