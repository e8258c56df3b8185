"""What a fleet run returns (docs/fleet.md, "Flying a fleet"): each leg as flown against its
plan, each drone's run, and the fleet's figures (the ``skyway fleet run --json`` object)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.fleet_live import Flown

DONE = ("delivered", "reassigned")  # a leg that ended well: flown to its end, or given away


@dataclass(frozen=True, slots=True)
class LegFlown:
    """One leg as flown against its plan."""

    order: str | None
    source: str
    destination: str
    planned_depart_s: float
    depart_s: float
    planned_touchdown_s: float
    touchdown_s: float | None  # None: not reached
    outcome: str  # delivered (the leg's end reached), aborted, link-lost, not-flown, or
    # reassigned (not flown: its order was given to another drone)
    reason: str
    replans: int
    waited_s: float  # how long it waited its turn before lifting off

    def to_json(self) -> dict[str, Any]:
        return {"order": self.order, "source": self.source, "destination": self.destination,
                "planned_depart_s": round(self.planned_depart_s, 3),
                "depart_s": round(self.depart_s, 3),
                "planned_touchdown_s": round(self.planned_touchdown_s, 3),
                "touchdown_s": None if self.touchdown_s is None else round(self.touchdown_s, 3),
                "outcome": self.outcome, "reason": self.reason, "replans": self.replans,
                "waited_s": round(self.waited_s, 3)}


@dataclass
class DroneRun:
    """One drone's run: its legs as flown and its flight log."""

    drone: str
    legs: list[LegFlown] = field(default_factory=list)
    log: Path | None = None

    @property
    def ok(self) -> bool:
        return all(g.outcome in DONE for g in self.legs)

    def to_json(self) -> dict[str, Any]:
        return {"drone": self.drone, "ok": self.ok, "flight_log": str(self.log or ""),
                "legs": [g.to_json() for g in self.legs]}


@dataclass
class FleetRun:
    """What a fleet run returns: per-drone runs, the flown landed intervals and the checks."""

    drones: list[DroneRun]
    flown: Flown
    conflicts: list[dict[str, Any]]
    assigned: list[str]  # orders the plan assigned
    delivered: list[str]  # of those, delivered as flown
    replanned: list[str]  # drones that replanned (waited their turn or replanned in flight)
    reservation_changes: int
    fleet_log: Path | None = None
    # orders given to another drone while flying: order, from, to, t, touchdown_s, instead_of_s
    reassigned: list[dict[str, Any]] = field(default_factory=list)

    @property
    def touchdown_error_s(self) -> list[float]:
        """Flown minus planned touchdown of every leg flown to its end."""
        return [g.touchdown_s - g.planned_touchdown_s for d in self.drones for g in d.legs
                if g.touchdown_s is not None]

    @property
    def aborted(self) -> bool:
        return any(not d.ok for d in self.drones)

    def summary(self) -> dict[str, Any]:
        """The ``skyway fleet run --json`` object."""
        err = self.touchdown_error_s
        return {
            "orders_assigned": len(self.assigned), "delivered": len(self.delivered),
            "undelivered": sorted(set(self.assigned) - set(self.delivered)),
            "legs": sum(len(d.legs) for d in self.drones), "touchdowns": len(err),
            "touchdown_late_mean_s": round(sum(err) / len(err), 3) if err else 0.0,
            "touchdown_late_max_s": round(max(err), 3) if err else 0.0,
            "touchdown_early_max_s": round(-min(err), 3) if err else 0.0,
            "conflicts": len(self.conflicts), "conflict_list": self.conflicts[:20],
            "replanned": self.replanned, "reservation_changes": self.reservation_changes,
            "reassigned": self.reassigned,
            "landed": [iv.to_json() for iv in self.flown.intervals],
            "drones": [d.to_json() for d in self.drones],
            "fleet_log": str(self.fleet_log or ""),
        }
