"""The Skyway ground station: a Textual app that plans, flies and watches deliveries.

The app wires widgets to the public faces of ``planners`` (registry), ``links`` (open_vehicle,
Vehicle) and the mission runner (``gcs.runner``). Planning runs in thread workers; vehicle links
and missions run in async workers on the event loop (every Vehicle command is a coroutine), so the
UI never blocks. Widgets only show state; decisions stay in the planners and the runner.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from textual import on, work
from textual.app import App, ComposeResult, SystemCommand
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.screen import Screen
from textual.widgets import Footer, Header, Input, TabbedContent, TabPane

from gcs.simworld import SimWorld
from gcs.tui.base import SHOW_EVERY_S, GcsSetup
from gcs.tui.battery import BatteryGauge
from gcs.tui.commandbar import (
    CommandBar,
    CommandError,
    PadCommand,
    SpeedCommand,
    VehicleCommand,
    parse_command,
)
from gcs.tui.eventlog import EventLog
from gcs.tui.form import DeliveryForm, FormError, FormValues
from gcs.tui.help import HelpScreen
from gcs.tui.links import VehicleLinks
from gcs.tui.mapview import MapView
from gcs.tui.mission import MissionControl, MissionEnded, MissionEvent
from gcs.tui.pads import PadDispatch
from gcs.tui.planning import PlannerCache
from gcs.tui.plantable import CompareTable, PlanTable, clock
from gcs.tui.scene import Scene
from gcs.tui.slots import VehicleSlot
from gcs.tui.telemetry import TelemetryPanel
from planners import (
    Infeasible,
    Plan,
    PlanResult,
    Request,
    RequestError,
    default_planner,
)

if TYPE_CHECKING:
    from gcs.tui.vehicles import VehiclesPanel



def node_names(graph: Any) -> dict[str, str]:
    """Every typed form of a node (its id and its building name) to its id."""
    names: dict[str, str] = {}
    for node, attrs in graph.nodes(data=True):
        name = attrs.get("name")
        if name and str(name) not in names:
            names[str(name)] = str(node)
    for node in graph.nodes:
        names[str(node)] = str(node)
    return names


class SkywayApp(App[None]):
    """Plan a delivery on the map, fly it on a connected vehicle, and watch it."""

    CSS_PATH = Path(__file__).with_name("app.tcss")
    TITLE = "Skyway ground station"

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("p", "plan", "Plan"),
        Binding("c", "compare", "Compare"),
        Binding("f", "fly", "Fly"),
        Binding("a", "abort", "Abort"),
        Binding("l", "land_now", "Land now"),
        Binding("v", "vehicles", "Vehicles"),
        Binding("m", "focus_map", "Map"),
        Binding("d", "delivery", "Delivery", show=False),
        Binding("right_square_bracket", "speed(2.0)", "Faster", key_display="]", show=False),
        Binding("left_square_bracket", "speed(0.5)", "Slower", key_display="[", show=False),
        Binding("colon", "command_bar", "Command", key_display=":"),
        Binding("question_mark,f1", "help", "Help", key_display="?"),
        Binding("ctrl+q", "quit", "Quit"),
    ]
    ACTIONS: ClassVar[list[tuple[str, str, str]]] = [
        ("plan", "Plan delivery", "Plan the request in the form with the chosen back-end"),
        ("compare", "Compare back-ends", "Run the request through every planner back-end"),
        ("fly", "Fly mission", "Fly the current plan on the selected vehicle"),
        ("abort", "Abort mission", "Land at the nearest pad reachable with reserve"),
        ("land_now", "Land now", "Stop the mission and land where the vehicle is"),
        ("vehicles", "Vehicles", "Connect to sim[:resets|drains], mavlink:<conn> or tello:<ip>"),
        ("focus_map", "Focus map", "Zoom and pan the map with the keys"),
        ("command_bar", "Command bar",
         "Type MAVProxy words (mode, arm throttle, takeoff, land) or pad busy/free NODE"),
        ("help", "Help", "List every key"),
    ]

    def __init__(self, setup: GcsSetup) -> None:
        super().__init__()
        self.setup = setup
        self.graph = setup.graph
        self.profile = setup.profile
        self.scene = Scene(setup.city, setup.graph)
        self.names = node_names(setup.graph)
        self.slots: dict[str, VehicleSlot] = {}
        self.selected: str | None = None
        self.plan: Plan | None = None
        self.request: Request | None = None
        self.planner_name: str = ""
        self.result: Any = None  # the last MissionResult
        self.runner: Any = None  # the MissionRunner in flight
        self.runner_world: SimWorld | None = None  # where it flies (None: on this loop)
        # The in-process sims and the runners flying them: one paced virtual clock
        self.world = SimWorld(setup.speedup)
        self.speedup = setup.speedup  # the in-process simulated vehicles' playback speed
        self.flight_log: Path | None = None  # the last mission's JSON Lines log
        self.planners = PlannerCache(setup.profile)
        self._next_pick = "source"
        self.pads = PadDispatch(self)
        self.missions = MissionControl(self)
        self.vehicle_links = VehicleLinks(self)
        from planners import backends

        self.backend_names = [b.name for b in backends()]

    # ------------------------------------------------------------------------------- layout
    def compose(self) -> ComposeResult:
        yield Header(show_clock=False, icon="✈")
        with Horizontal(id="main"):
            map_view = MapView(self.scene, id="map")
            map_view.border_title = f"map {self.setup.city.name}"
            yield map_view
            with TabbedContent(id="side", initial="tab-delivery"):
                with TabPane("Delivery", id="tab-delivery"):
                    yield DeliveryForm(self.names, self.backend_names, source=self.setup.source,
                                       destination=self.setup.destination,
                                       planner=self.setup.planner, id="form")
                    yield PlanTable(id="plan")
                with TabPane("Compare", id="tab-compare"):
                    yield CompareTable(id="compare")
                with TabPane("Vehicles", id="tab-vehicles"):
                    from gcs.tui.vehicles import VehiclesPanel

                    yield VehiclesPanel(id="vehicles")
        with Horizontal(id="status"):
            telemetry = TelemetryPanel(id="telemetry")
            telemetry.border_title = "telemetry"
            yield telemetry
            with Vertical(id="battery-box"):
                yield BatteryGauge(id="battery")
            log = EventLog(id="log")
            log.border_title = "events"
            yield log
        yield CommandBar(names=self.names, id="command")
        yield Footer()

    def on_mount(self) -> None:
        self.query_one("#battery-box").border_title = "battery"
        self.query_one(MapView).focus()
        self.log_event(f"map {self.setup.city.name}: {self.graph.number_of_nodes()} nodes, "
                       f"{self.graph.number_of_edges()} edges; drone {self.profile.name}")
        self._sync_map_marks()
        if self.setup.fleet is not None:  # a fleet to fly: the fleet view's tabs
            from gcs.tui.fleetview import mount_fleet

            mount_fleet(self)
        for url in self.setup.vehicles:
            self.connect_vehicle(url)
        self.set_interval(0.25, self.vehicle_links.check_links)
        self.set_interval(0.5, self.pads.sync)
        self.set_interval(SHOW_EVERY_S, self._show_live)
        self._prepare_job(self.setup.planner or default_planner())

    def _show_live(self) -> None:
        """Redraw the live panels once for what came since the last time: the selected
        vehicle's telemetry, then the mission's progress (one rate for both, whatever the
        speed or the telemetry rate)."""
        self.vehicle_links.paint()
        self.missions.flush()

    # ------------------------------------------------------------------------------- helpers
    @property
    def form(self) -> DeliveryForm:
        return self.query_one(DeliveryForm)

    @property
    def event_log(self) -> EventLog:
        return self.query_one(EventLog)

    def log_event(self, text: str, *, time_s: float | None = None, level: str = "info") -> None:
        """Add a line to the event log."""
        self.event_log.add(text, time_s=time_s, level=level)

    def leg_length(self, a: str, b: str) -> float:
        """An edge's length in metres (0 when the network lacks it)."""
        data = self.graph.get_edge_data(a, b) or {}
        return float(data.get("length", 0.0))

    def _sync_map_marks(self) -> None:
        view = self.query_one(MapView)
        try:
            view.source = self.names.get(self.query_one("#source", Input).value.strip())
            view.destination = self.names.get(self.query_one("#destination", Input).value.strip())
        except Exception:
            return

    def _form_request(self) -> tuple[FormValues, Request] | None:
        """The form's request, or None with the reason shown in the form."""
        try:
            values = self.form.values()
            request = Request(source=values.source, destination=values.destination,
                              payload_kg=values.payload_kg, soc=values.soc,
                              depart_s=values.depart_s)
        except (FormError, RequestError) as exc:
            self.form.show_error(str(exc))
            return None
        if values.source == values.destination:
            self.form.show_error("destination: must differ from the source")
            return None
        self.form.show_error("")
        return values, request

    # ------------------------------------------------------------------------------- planning
    def action_plan(self) -> None:
        """Plan the form's request with the chosen back-end (in a thread worker)."""
        got = self._form_request()
        if got is not None:
            values, request = got
            self.form.show_error(f"planning with {values.planner}…")
            self._plan_job(values.planner, request)

    @on(DeliveryForm.Submitted)
    def _form_submitted(self) -> None:
        self.action_plan()

    @on(Input.Changed, "#source, #destination")
    def _nodes_changed(self) -> None:
        self._sync_map_marks()

    @work(thread=True, exclusive=True, group="prepare")
    def _prepare_job(self, name: str) -> None:
        """The back-end's once-per-network work, done as the map loads and off the screen's
        thread, so that the first plan need not wait for it (one asked meanwhile waits only
        for the rest)."""
        with contextlib.suppress(KeyError):  # an unknown back-end: the form says so on use
            self.planners.prepare(self.graph, name)

    @work(thread=True, exclusive=True, group="plan")
    def _plan_job(self, planner: str, request: Request) -> None:
        graph = self.graph
        try:
            result: PlanResult = self.planners.get(graph, planner, request.payload_kg).plan(
                request)
        except (KeyError, ValueError) as exc:  # unknown back-end or node, named in the message
            result = Infeasible(planner=planner, reason=str(exc).strip("'\""),
                                source=request.source, destination=request.destination)
        self.call_from_thread(self._planned, graph, planner, result, request)

    def _planned(self, graph: Any, planner: str, result: PlanResult, request: Request) -> None:
        """Show a plan made on ``graph``; one made before a pad changed is planned again."""
        if graph is not self.graph:
            self._plan_job(planner, request)
            return
        self.show_result(result, request)

    def show_result(self, result: PlanResult, request: Request) -> None:
        """Show a plan (table, map, planned SoC) or an infeasible request's reason in the form."""
        view = self.query_one(MapView)
        if isinstance(result, Infeasible):
            self.plan = None
            self.form.show_error(f"infeasible ({result.planner}): {result.reason}")
            self.query_one(PlanTable).show(None)
            view.path, view.stops = (), ()
            self.log_event(f"infeasible {request.source} → {request.destination}: "
                           f"{result.reason}", level="warn")
            return
        self.plan, self.request, self.planner_name = result, request, result.planner
        self.form.show_error("")
        self.query_one(PlanTable).show(result, request.soc, self.leg_length,
                                       show_timings=self.setup.show_timings)
        view.path = tuple(result.path)
        view.stops = tuple(s.node for s in result.stops)
        self.query_one(BatteryGauge).planned = request.soc
        self.log_event(f"plan {result.planner}: {' → '.join(result.path)}; "
                       f"{len(result.stops)} stop(s), arrive {clock(result.arrive_s)}"
                       + (f", solve {result.solve_ms:.1f} ms" if self.setup.show_timings else ""),
                       time_s=result.depart_s, level="good")

    def action_compare(self) -> None:
        """Run the form's request through every back-end and show them side by side."""
        got = self._form_request()
        if got is not None:
            self.form.show_error(f"comparing {len(self.backend_names)} back-ends…")
            self._compare_job(got[1])

    @work(thread=True, exclusive=True, group="plan")
    def _compare_job(self, request: Request) -> None:
        graph = self.graph
        results: list[PlanResult] = []
        for name in self.backend_names:
            try:
                results.append(self.planners.get(graph, name, request.payload_kg).plan(request))
            except (KeyError, ValueError) as exc:
                results.append(Infeasible(planner=name, reason=str(exc)))
        self.call_from_thread(self._show_compare, results)

    def _show_compare(self, results: list[PlanResult]) -> None:
        self.form.show_error("")
        self.query_one(CompareTable).show(results)
        self.query_one(TabbedContent).active = "tab-compare"
        best = [r for r in results if isinstance(r, Plan)]
        self.log_event(f"compare: {len(best)}/{len(results)} back-ends found a plan")

    @on(MapView.Picked)
    def _picked(self, event: MapView.Picked) -> None:
        """A click on the map fills the source, then the destination, then the source again."""
        if self.query_one("#source", Input).has_focus:
            field = "source"
        elif self.query_one("#destination", Input).has_focus:
            field = "destination"
        else:
            field = self._next_pick
        self.form.set_node(field, event.node)
        self._next_pick = "source" if field == "destination" else "destination"
        self.log_event(f"picked {field} {event.node}")

    # ------------------------------------------------------------------------------- vehicles
    def connect_vehicle(self, url: str) -> VehicleSlot:
        """Add a vehicle slot for ``url`` and connect it (``gcs.tui.links``)."""
        return self.vehicle_links.connect(url)

    def select_vehicle(self, key: str) -> None:
        """Fly missions with the vehicle in slot ``key``."""
        self.vehicle_links.select(key)

    @property
    def vehicle_slot(self) -> VehicleSlot | None:
        """The selected vehicle's slot."""
        return self.slots.get(self.selected) if self.selected else None

    @on(Input.Submitted, "#vehicle-url")
    def _url_submitted(self) -> None:
        pass  # handled by the panel's Connect message

    def on_vehicles_panel_connect(self, message: VehiclesPanel.Connect) -> None:
        slot = self.connect_vehicle(message.url)
        self.select_vehicle(slot.key)

    def on_vehicles_panel_selected(self, message: VehiclesPanel.Selected) -> None:
        self.select_vehicle(message.key)

    # ------------------------------------------------------------------------------- missions
    def action_fly(self) -> None:
        """Fly the current plan on the selected vehicle (``gcs.tui.mission``)."""
        self.missions.fly()

    def action_abort(self) -> None:
        """Ask the runner to land at the nearest pad reachable with reserve."""
        self.missions.abort()

    def action_land_now(self) -> None:
        """Stop the mission and land where the vehicle is."""
        self.missions.land_now()

    def on_mission_event(self, message: MissionEvent) -> None:
        self.missions.show(message.event)

    def on_mission_ended(self, message: MissionEnded) -> None:
        self.missions.ended(message)

    # ------------------------------------------------------------------------------- command bar
    @on(Input.Submitted, "#command")
    def _command_submitted(self, event: Input.Submitted) -> None:
        event.input.value = ""
        try:
            command = parse_command(event.value, names=self.names)
        except CommandError as exc:
            self.log_event(f"command: {exc}", level="error")
            return
        if isinstance(command, PadCommand):
            self.run_pad_command(command)
        elif isinstance(command, SpeedCommand):
            self.set_speed(command.speedup)
        else:
            self.run_vehicle_command(command)

    # ------------------------------------------------------------------------------- speed
    def action_speed(self, factor: float) -> None:
        """``]`` / ``[``: play the simulated vehicles twice / half as fast."""
        self.set_speed(self.speedup * factor)

    def set_speed(self, speedup: float) -> None:
        """Play the in-process simulated vehicles at ``speedup`` times real time from now on."""
        self.vehicle_links.set_speed(speedup)

    # ------------------------------------------------------------------------------- pads
    def run_pad_command(self, command: PadCommand) -> None:
        """Mark a pad busy for a while, or free it again (``gcs.tui.pads``)."""
        self.pads.run(command)

    def set_graph(self, graph: Any) -> None:
        """Plan on ``graph`` from now on: the planner cache drops the old network's planners
        when the first plan asks for this one's."""
        self.graph = graph

    def replan_shown(self) -> None:
        """Plan the request of the plan shown again, on the current network."""
        if self.request is not None and self.planner_name:
            self.form.show_error(f"planning with {self.planner_name}…")
            self._plan_job(self.planner_name, self.request)

    def cancel_workers(self, group: str) -> None:
        """Cancel the app's workers of ``group`` (a mission, say)."""
        self.workers.cancel_group(self, group)

    def in_flight(self, fn: Callable[..., Any], *args: Any,
                  done: Callable[[], None] | None = None) -> None:
        """Call a method of the runner in flight on the loop it flies on; then ``done`` here."""
        if self.runner_world is None:
            fn(*args)
            if done is not None:
                done()
            return
        here = asyncio.get_running_loop()

        def call() -> None:
            fn(*args)
            if done is not None:
                here.call_soon_threadsafe(done)

        self.runner_world.call(call)

    def run_vehicle_command(self, command: VehicleCommand) -> None:
        """Send a command to the selected vehicle (in a worker); refusals are logged."""
        self.vehicle_links.command(command)

    # ------------------------------------------------------------------------------- navigation
    def action_vehicles(self) -> None:
        self.query_one(TabbedContent).active = "tab-vehicles"
        self.query_one("#vehicle-url", Input).focus()

    def action_delivery(self) -> None:
        self.query_one(TabbedContent).active = "tab-delivery"
        self.query_one("#source", Input).focus()

    def action_focus_map(self) -> None:
        self.query_one(MapView).focus()

    def action_command_bar(self) -> None:
        self.query_one(CommandBar).focus()

    def action_help(self) -> None:
        self.push_screen(HelpScreen([("Ground station", list(self.BINDINGS)),
                                     ("Map (when focused)", list(MapView.BINDINGS))]))

    def get_system_commands(self, screen: Screen[Any]) -> Iterable[SystemCommand]:
        """The command palette: every action of the ground station, then Textual's own."""
        for action, title, help_text in self.ACTIONS:
            yield SystemCommand(title, help_text, getattr(self, f"action_{action}"))
        yield from super().get_system_commands(screen)

    async def on_unmount(self) -> None:
        await self.vehicle_links.close_all()
