"""The ground station as a fleet view: every drone, every order, every busy pad, while they fly.

``mount_fleet(app)`` (the app's hook when it opens on a fleet) adds three tabs to the side
panel and starts a ``gcs.fleet_session.FleetSession``: the fleet flies on its own thread and
simulated clock, paced at the ground station's speed (``]``, ``[``, ``speed K`` change it),
and the view reads its snapshots four times a second.

- **Fleet**: the fleet table (drone, state, order, SoC, ETA, where) and the selected drone's
  events. Selecting a drone (cursor or click) shows it in the single-vehicle panels: the
  telemetry panel, the battery gauge, its arrow (the drone's colour) and the leg it flies on
  the map. Every drone is on the map as an arrow of its heading with its label.
- **Orders**: the orders queue (order, from, to, drone, state, ETA) and a field for new orders,
  planned in while the fleet flies: ``SRC DST [KG]``, an order's JSON line, or ``load FILE``
  (JSON Lines, as ``--orders``).
- **Pads**: occupancy over time, a strip per busy pad (``gcs.tui.occupancy``).

Every drone's events also go to the event log, prefixed by the drone.
"""

from __future__ import annotations

import contextlib
import json
from typing import Any

from rich.cells import cell_len
from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.css.query import NoMatches
from textual.widget import Widget
from textual.widgets import DataTable, Input, RichLog, Static, TabbedContent, TabPane
from textual.widgets.data_table import ColumnKey

from gcs.fleet_session import DroneRow, FleetSession, FleetSetup, FleetSnapshot
from gcs.tui.battery import BatteryGauge
from gcs.tui.eventlog import LEVEL_STYLE, BoxedLog
from gcs.tui.mapview import Drone, FleetMark, MapView
from gcs.tui.occupancy import OccupancyStrips
from gcs.tui.plantable import clock
from gcs.tui.telemetry import TelemetryPanel
from planners.fleet_model import FleetError, Order, parse_orders, read_lines

REFRESH_S = 0.25
LEG_CHARS = 26  # what the telemetry panel's leg row holds
DRONE_COLS = ("drone", "state", "order", "SoC", "ETA", "where")
ORDER_COLS = ("order", "from", "to", "drone", "state", "ETA")
STATE_STYLE = {"delivered": "green", "rejected": "red", "failed": "bold red",
               "aborted": "bold red", "flying": "bold cyan", "loaded": "bold cyan",
               "to pickup": "cyan", "stop": "yellow", "charging": "yellow"}


def mount_fleet(app: Any) -> None:
    """Add the fleet view's tabs to the side panel and start flying ``app.setup.fleet``."""
    tabs = app.query_one("#side", TabbedContent)
    panel = FleetPanel(app.setup.fleet, id="fleet")
    tabs.add_pane(TabPane("Fleet", panel, id="tab-fleet"), before="tab-delivery")
    tabs.add_pane(TabPane("Orders", OrdersPanel(id="fleet-orders-panel"), id="tab-orders"),
                  after="tab-fleet")
    tabs.add_pane(TabPane("Pads", OccupancyStrips(id="fleet-pads"), id="tab-pads"),
                  after="tab-orders")
    tabs.active = "tab-fleet"


def _eta(t: float | None) -> str:
    return "-" if t is None else clock(t)


def _styled(state: str) -> Text:
    return Text(state, style=STATE_STYLE.get(state, ""))


def drone_cells(d: DroneRow) -> tuple[Any, ...]:
    """A fleet table row."""
    soc = "-" if d.soc is None else f"{d.soc:.0%}"
    return (d.id, _styled(d.state), d.order or "-", soc, _eta(d.eta_s), d.where)


class OrdersPanel(Vertical):
    """The orders queue and the new-order field."""

    def compose(self) -> ComposeResult:
        with Horizontal(classes="row"):
            yield Input(placeholder="new order: SRC DST [KG] | {json} | load FILE",
                        id="fleet-order")
        yield Static("", id="fleet-order-note")
        table: DataTable[Any] = DataTable(id="fleet-orders", cursor_type="row")
        for col in ORDER_COLS:
            table.add_column(col, key=col)
        yield table

    @on(Input.Submitted, "#fleet-order")
    def _submitted(self, event: Input.Submitted) -> None:
        """Hand the typed orders to the fleet."""
        event.stop()
        note = self.app.query_one(FleetPanel).submit(event.value)
        event.input.value = ""
        self.query_one("#fleet-order-note", Static).update(note)


class FleetPanel(Widget):
    """The fleet table and the selected drone's events; owns the flying session."""

    def __init__(self, setup: FleetSetup, *, id: str | None = None) -> None:
        super().__init__(id=id)
        self.fleet = setup
        self.session: FleetSession | None = None
        self.selected: str | None = setup.drones[0].id if setup.drones else None
        self.snap: FleetSnapshot | None = None
        self._shown_lines: dict[str, int] = {}  # per drone, its events already in the app log
        self._fleet_lines = 0
        self._panel_lines = 0  # the selected drone's events shown in the panel
        self._seq = 0  # typed orders so far
        self._sampled = -1.0  # vehicle time of the selected drone's last SoC sample

    def compose(self) -> ComposeResult:
        table: DataTable[Any] = DataTable(id="fleet-drones", cursor_type="row")
        for col in DRONE_COLS:
            table.add_column(col, key=col)
        yield table
        log = BoxedLog(id="fleet-events", max_lines=500)
        log.border_title = "drone events"
        yield log

    def on_mount(self) -> None:
        from gcs.flightlog import data_dir, flights_dir, new_flight_id

        app: Any = self.app
        self.session = FleetSession(
            app.graph, self.fleet, speedup=app.speedup, flights=flights_dir(),
            fleet_log=data_dir() / "fleets" / f"{new_flight_id('fleet', 'gcs')}.jsonl")
        self.session.start()
        n = sum(1 for a in self.fleet.plan.assignments if a.order is not None)
        app.log_event(f"fleet {self.fleet.name}: {len(self.fleet.drones)} drones, {n} orders "
                      f"assigned ({self.fleet.plan.strategy}), "
                      f"{len(self.fleet.plan.rejected)} rejected; flying at {app.speedup:g}x")
        for r in self.fleet.plan.rejected:
            app.log_event(f"order {r.order or f'line {r.line}'} rejected: {r.reason}",
                          level="warn")
        self.set_interval(REFRESH_S, self.tick)

    def on_unmount(self) -> None:
        if self.session is not None:
            self.session.stop(timeout_s=5.0)

    # -- refresh -------------------------------------------------------------------------
    def tick(self) -> None:
        """Ask for a fresh snapshot and show the last one (and keep the speed in step)."""
        s = self.session
        if s is None:
            return
        app: Any = self.app
        if s.speedup != app.speedup:
            s.set_speedup(app.speedup)
        s.request()
        snap = s.snapshot()
        if snap is not None and snap is not self.snap:
            self.snap = snap
            with contextlib.suppress(NoMatches):  # the app is closing down
                self.show(snap)

    def show(self, snap: FleetSnapshot) -> None:
        """Render ``snap`` in every part of the fleet view."""
        app: Any = self.app
        table = self.query_one("#fleet-drones", DataTable)
        for d in snap.drones:
            upsert_row(table, d.id, drone_cells(d), DRONE_COLS)
        orders = app.query_one("#fleet-orders", DataTable)
        for o in snap.orders:
            cells = (o.id, o.source, o.destination, o.drone or "-", _styled(o.state),
                     _eta(o.eta_s))
            upsert_row(orders, o.id, cells, ORDER_COLS)
        app.query_one("#fleet-pads", OccupancyStrips).show(snap)
        view = app.query_one(MapView)
        view.fleet = tuple(FleetMark(d.id, d.telemetry.x, d.telemetry.y,
                                     d.telemetry.heading_deg)
                           for d in snap.drones if d.telemetry is not None)
        self._log_lines(snap)
        self._show_selected(snap)
        if snap.error:
            app.log_event(f"fleet: {snap.error}", level="error")

    def _log_lines(self, snap: FleetSnapshot) -> None:
        app: Any = self.app
        for line in snap.fleet_lines[self._fleet_lines:]:
            app.log_event(line.text, time_s=line.t, level=line.level)
        self._fleet_lines = len(snap.fleet_lines)
        for did, lines in snap.events.items():
            seen = self._shown_lines.get(did, 0)
            for line in lines[seen:]:
                app.log_event(f"{did}: {line.text}", time_s=line.t, level=line.level)
            self._shown_lines[did] = len(lines)

    def _show_selected(self, snap: FleetSnapshot) -> None:
        """The selected drone in the single-vehicle panels and in the drone events."""
        app: Any = self.app
        row = next((d for d in snap.drones if d.id == self.selected), None)
        if row is None:
            return
        panel = app.query_one(TelemetryPanel)
        panel.vehicle = f"{row.id} (fleet, sim)"
        panel.link_state = "connected"
        panel.speedup = app.speedup
        panel.telemetry = row.telemetry
        leg = f"{row.order + ' ' if row.order else ''}{row.where}"
        panel.leg = leg if len(leg) <= LEG_CHARS else leg[:LEG_CHARS - 1] + "…"
        panel.eta_s = row.eta_s
        view = app.query_one(MapView)
        if row.telemetry is not None:
            battery = app.query_one(BatteryGauge)
            battery.soc = row.telemetry.soc
            if row.telemetry.armed and row.telemetry.time_s > self._sampled:  # its SoC trace
                self._sampled = row.telemetry.time_s
                battery.record(row.telemetry.soc)
            view.drone = Drone(row.telemetry.x, row.telemetry.y, row.telemetry.heading_deg)
        view.path, view.stops = row.path, row.stops
        log = self.query_one("#fleet-events", RichLog)
        lines = snap.events.get(row.id, ())
        for line in lines[self._panel_lines:]:
            stamp = f"{clock(line.t):>6}"
            log.write(Text.assemble((stamp, "dim"), " ",
                                    (line.text, LEVEL_STYLE.get(line.level, ""))))
        self._panel_lines = len(lines)
        log.border_title = f"{row.id} events"

    def select(self, did: str) -> None:
        """Show drone ``did`` in the single-vehicle panels."""
        if did == self.selected:
            return
        self.selected = did
        self._panel_lines = 0
        self._sampled = -1.0
        app: Any = self.app
        with contextlib.suppress(NoMatches):
            self.query_one("#fleet-events", RichLog).clear()
            app.query_one(BatteryGauge).reset()
            if self.snap is not None:
                self.show(self.snap)

    @on(DataTable.RowHighlighted, "#fleet-drones")
    def _highlighted(self, event: DataTable.RowHighlighted) -> None:
        if event.row_key.value is not None:
            self.select(str(event.row_key.value))

    # -- new orders ----------------------------------------------------------------------
    def submit(self, text: str) -> str:
        """Hand the orders of one typed line to the fleet; what to tell the user."""
        app: Any = self.app
        text = text.strip()
        if not text:
            return ""
        if text.startswith("load "):
            try:
                lines = read_lines(text[5:].strip(), lambda: "")
            except FleetError as exc:
                return str(exc).replace("--orders ", "load ")
        elif text.startswith("{"):
            lines = [text]
        else:
            parts = text.split()
            if len(parts) not in (2, 3):
                return "type SRC DST [KG], an order's JSON line, or load FILE"
            self._seq += 1
            taken = {o.id for o in self.snap.orders} if self.snap else set()
            while f"n{self._seq}" in taken:
                self._seq += 1
            raw: dict[str, Any] = {"id": f"n{self._seq}", "source": app.names.get(parts[0],
                                                                                   parts[0]),
                                   "destination": app.names.get(parts[1], parts[1])}
            if len(parts) == 3:
                try:
                    raw["payload_kg"] = float(parts[2])
                except ValueError:
                    return f"payload: not a number: {parts[2]!r}"
            lines = [json.dumps(raw)]
        orders, rejected, _n = parse_orders(lines, app.graph)
        for r in rejected:
            app.log_event(f"order {r.order or f'line {r.line}'}: rejected: {r.reason}",
                          level="error")
        for o in orders:
            self.add_order(o)
        names = ", ".join(o.id for o in orders)
        return (f"handed to the fleet: {names}" if orders else "no order") + (
            f"; {len(rejected)} line(s) rejected" if rejected else "")

    def add_order(self, order: Order) -> None:
        """Plan ``order`` into the flying fleet (the answer comes with a later snapshot)."""
        if self.session is not None:
            self.session.add_order(order)


def upsert_row(table: DataTable[Any], key: str, cells: tuple[Any, ...],
               cols: tuple[str, ...]) -> None:
    """Add row ``key`` or update the cells of it that changed, in place (the cursor stays
    where it is, and a row that did not change costs no redraw). A column widens for a value
    wider than any before it and never narrows: the table does not jitter as states and
    ETAs change length, and an update that fits costs a repaint, not a screen layout."""
    if key not in table.rows:
        table.add_row(*cells, key=key)
        return
    for col, value in zip(cols, cells, strict=True):
        text = str(value)
        if str(table.get_cell(key, col)) != text:
            wider = cell_len(text) > table.columns[ColumnKey(col)].content_width
            table.update_cell(key, col, value, update_width=wider)

