"""The mission runner's vocabulary: every event it reports, a flown stop, how a mission ended.

Events are frozen dataclasses; ``t`` is mission seconds after the plan's epoch (on the vehicle
clock), and ``to_json`` is the flight-log record (docs/flightlog.md). Subscribers (callbacks,
asyncio queues, the ground station's Textual messages) match them by class.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from planners.plan import Plan


class MissionError(RuntimeError):
    """A mission cannot start (the plan fails verification, the vehicle is not ready)."""


# --------------------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class Event:
    """Base of every runner event; ``t`` is mission seconds after the plan's epoch."""

    kind: ClassVar[str] = "event"
    t: float

    def to_json(self) -> dict[str, Any]:
        """The event as a flight-log record."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = round(v, 4) if isinstance(v, float) else v
        return out


@dataclass(frozen=True, slots=True)
class LegStarted(Event):
    """Lift-off or departure over ``frm`` towards ``to`` (leg ``leg`` of ``legs``)."""

    kind: ClassVar[str] = "leg_started"
    frm: str
    to: str
    leg: int
    legs: int
    length_m: float
    soc: float
    planned_soc: float


@dataclass(frozen=True, slots=True)
class Progress(Event):
    """Where the vehicle is on the current leg."""

    kind: ClassVar[str] = "progress"
    frm: str
    to: str
    x: float
    y: float
    z: float
    distance_left_m: float
    soc: float
    planned_soc: float
    eta_s: float
    stops_ahead: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class StopReached(Event):
    """Touchdown (or hover, by policy) at a stop."""

    kind: ClassVar[str] = "stop_reached"
    node: str
    soc: float
    planned_soc: float
    x: float
    y: float
    z: float
    offset_m: float  # horizontal distance from the rooftop point


@dataclass(frozen=True, slots=True)
class Charging(Event):
    """Charging (or, on a vehicle that cannot, waiting) at a stop."""

    kind: ClassVar[str] = "charging"
    node: str
    soc: float
    target: float
    eta_s: float
    simulated: bool = False  # True: the vehicle cannot charge; the runner waits the plan's time


@dataclass(frozen=True, slots=True)
class Deviation(Event):
    """The vehicle's state departs from the plan (reported, then acted on)."""

    kind: ClassVar[str] = "deviation"
    node: str
    soc: float
    planned_soc: float
    reason: str


@dataclass(frozen=True, slots=True)
class Replanned(Event):
    """A new plan from ``at``; ``divert`` when it lands somewhere the old plan did not."""

    kind: ClassVar[str] = "replanned"
    why: str
    at: str
    soc: float
    divert: bool
    plan: dict[str, Any]
    solve_wall_s: float = 0.0  # wall seconds the replan took (the vehicle hovers or waits)


@dataclass(frozen=True, slots=True)
class BusyPad(Event):
    """Arrived over ``node`` and found its pad taken: ``action`` hold (hover until
    ``until_s``), divert (to ``to``) or land (no other choice); see
    ``gcs.decide.busy_pad_choice``."""

    kind: ClassVar[str] = "busy_pad"
    node: str
    action: str
    until_s: float
    to: str | None
    soc: float
    soc_after: float
    reason: str


@dataclass(frozen=True, slots=True)
class LinkLostEvent(Event):
    """The link went silent."""

    kind: ClassVar[str] = "link_lost"
    heartbeat_age_s: float
    x: float
    y: float
    z: float


@dataclass(frozen=True, slots=True)
class LinkRestored(Event):
    """The link came back after ``outage_s`` wall seconds."""

    kind: ClassVar[str] = "link_restored"
    outage_s: float


@dataclass(frozen=True, slots=True)
class Delivered(Event):
    """The package is at the destination."""

    kind: ClassVar[str] = "delivered"
    node: str
    soc: float
    offset_m: float


@dataclass(frozen=True, slots=True)
class Aborted(Event):
    """The mission ended without delivery; ``cause`` is user, link, battery, plan or vehicle."""

    kind: ClassVar[str] = "aborted"
    reason: str
    cause: str
    node: str | None
    soc: float


# Keep the spec's name available; the class is suffixed so it does not shadow links' LinkLost.
LinkLostEv = LinkLostEvent


@dataclass(frozen=True, slots=True)
class FlownStop:
    """A stop as flown, in mission time (the ``skyway fly --json`` summary, docs/flightlog.md)."""

    node: str
    arrive_s: float
    soc_arrive: float
    soc_depart: float
    depart_s: float

    def to_json(self) -> dict[str, Any]:
        """The stop object of ``skyway fly --json``."""
        return {
            "node": self.node, "arrive_s": round(self.arrive_s, 3),
            "soc_arrive": round(self.soc_arrive, 4), "soc_depart": round(self.soc_depart, 4),
            "depart_s": round(self.depart_s, 3),
        }


@dataclass(frozen=True, slots=True)
class MissionResult:
    """How a mission ended."""

    delivered: bool
    outcome: str  # delivered, aborted, link-lost
    reason: str
    path: tuple[str, ...]  # nodes flown over, as flown
    stops: tuple[FlownStop, ...]
    events: int
    plan: Plan  # the plan in force at the end
    replans: int
    soc: float
    min_soc: float
    node: str | None  # where it ended (None: between nodes)
    flown_s: float


Subscriber = Callable[[Event], None]
