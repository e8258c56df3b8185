"""What the ground station's parts see of the app: ``GcsSetup`` and the ``GroundStation`` face.

The controllers (links in gcs.tui.links, missions in gcs.tui.mission, pad dispatch in
gcs.tui.pads) are given the app as a ``GroundStation``: the state they read and set, the few
app methods they call, and the Textual calls they make (queries, workers, messages). This module
sits below them and below ``gcs.tui.app``, so none of them imports the app.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, overload

from gcs.fleet_session import FleetSetup
from gcs.simworld import SimWorld
from gcs.tui.commandbar import VehicleCommand
from gcs.tui.form import DeliveryForm
from gcs.tui.scene import Scene
from gcs.tui.slots import VehicleSlot
from maps import CityMap
from planners import DroneProfile, Plan, Request

SHOW_EVERY_S = 0.1  # wall seconds between redraws of live state (telemetry, a runner's progress)
SAMPLE_EVERY_S = 0.5  # vehicle seconds between the battery gauge's SoC samples

if TYPE_CHECKING:
    from textual.css.query import DOMQuery, QueryType
    from textual.message import Message
    from textual.widget import Widget
    from textual.worker import ResultType, Worker, WorkType


def sample_due(last: float | None, t: float) -> bool:
    """Whether a SoC sample at vehicle time ``t`` goes into the battery gauge's history after the
    one taken at ``last``: every ``SAMPLE_EVERY_S``, and at once when time went back (a new
    flight), so the same flight draws the same history at any playback speed."""
    return last is None or t - last >= SAMPLE_EVERY_S or t < last


@dataclass(frozen=True, slots=True)
class GcsSetup:
    """What the ground station opens on."""

    city: CityMap
    graph: Any  # nx.Graph of the skyway network
    profile: DroneProfile
    vehicles: tuple[str, ...] = ("sim",)
    speedup: float = 1.0
    source: str = ""
    destination: str = ""
    planner: str | None = None
    connect_timeout_s: float = 90.0  # an ArduPilot cold boot waits for its GPS and EKF
    show_timings: bool = True  # solve times in the plan summary (off for snapshot tests)
    fleet: FleetSetup | None = None  # a fleet to fly and watch (gcs.tui.fleetview)


class PadMarks(Protocol):
    """The pad dispatch as mission control uses it."""

    def carry_marks(self, end_t: float) -> None: ...


class GroundStation(Protocol):
    """The app as its controllers use it (``gcs.tui.app.SkywayApp`` is one)."""

    # state the controllers set
    selected: str | None  # the key of the selected vehicle slot
    runner: Any  # the MissionRunner in flight
    runner_world: SimWorld | None  # the world it flies in (None: on the app's own loop)
    result: Any  # the last MissionResult
    speedup: float  # the in-process simulated vehicles' playback speed
    flight_log: Path | None  # the last mission's JSON Lines log

    # state they read
    @property
    def setup(self) -> GcsSetup: ...
    @property
    def graph(self) -> Any: ...
    @property
    def profile(self) -> DroneProfile: ...
    @property
    def names(self) -> dict[str, str]: ...
    @property
    def scene(self) -> Scene: ...
    @property
    def slots(self) -> dict[str, VehicleSlot]: ...
    @property
    def plan(self) -> Plan | None: ...
    @property
    def request(self) -> Request | None: ...
    @property
    def planner_name(self) -> str: ...
    @property
    def pads(self) -> PadMarks: ...
    @property
    def form(self) -> DeliveryForm: ...
    @property
    def vehicle_slot(self) -> VehicleSlot | None: ...
    @property
    def world(self) -> SimWorld: ...

    # the app's own calls
    def log_event(self, text: str, *, time_s: float | None = None,
                  level: str = "info") -> None: ...
    def leg_length(self, a: str, b: str) -> float: ...
    def set_graph(self, graph: Any) -> None: ...
    def replan_shown(self) -> None: ...
    def run_vehicle_command(self, command: VehicleCommand) -> None: ...
    def cancel_workers(self, group: str) -> None: ...
    def in_flight(self, fn: Callable[..., Any], *args: Any,
                  done: Callable[[], None] | None = None) -> None: ...

    # Textual's calls (as textual.app.App declares them)
    @overload
    def query_one(self, selector: str) -> Widget: ...
    @overload
    def query_one(self, selector: type[QueryType]) -> QueryType: ...
    @overload
    def query_one(self, selector: str, expect_type: type[QueryType]) -> QueryType: ...
    @overload
    def query(self, selector: str | None = None) -> DOMQuery[Widget]: ...
    @overload
    def query(self, selector: type[QueryType]) -> DOMQuery[QueryType]: ...
    def run_worker(
        self, work: WorkType[ResultType], name: str | None = "", group: str = "default",
        description: str = "", exit_on_error: bool = True, start: bool = True,
        exclusive: bool = False, thread: bool = False,
    ) -> Worker[ResultType]: ...
    def post_message(self, message: Message) -> bool: ...


__all__ = ["GcsSetup", "GroundStation", "PadMarks"]
