"""Plain data types of a city map: buildings with rooftop pads, and no-fly zones.

Geometry is in the map's local east-north-up frame, in metres around ``CityMap.origin``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from shapely.geometry.base import BaseGeometry


class MapError(ValueError):
    """A map, or a feature in it, is invalid; the message names the culprit."""


@dataclass(frozen=True, slots=True)
class Pad:
    """A rooftop landing pad (docs/maps.md).

    ``charger`` False means the drone may land but not charge. ``charge_per_s`` None means the
    drone profile's own rate. ``busy`` holds ``(t0, t1)`` windows in seconds after the plan's
    epoch during which the pad cannot be landed on. ``slots`` is how many drones it holds at
    once (a fleet shares it; a single delivery never needs more than one).
    """

    charger: bool = True
    charge_per_s: float | None = None
    busy: tuple[tuple[float, float], ...] = ()
    slots: int = 1

    def to_json(self) -> bool | dict[str, object]:
        """The ``pad`` property as docs/maps.md writes it."""
        if self.charge_per_s is None and not self.busy and self.slots == 1:
            return self.charger
        out: dict[str, object] = {"busy": [list(w) for w in self.busy]}
        if not self.charger:
            out["charger"] = False
        if self.charge_per_s is not None:
            out["charge_per_s"] = self.charge_per_s
        if self.slots != 1:
            out["slots"] = self.slots
        return out


@dataclass(frozen=True, slots=True)
class Building:
    """A building footprint (local metres) with its roof height and pad.

    ``height_source`` says where the height came from when the map records it ("tagged",
    "levels", "outline", "estimated-type", "estimated-nearby", "floor", "default"; see
    ``maps.heights``).
    ``obstacle_only`` True: the building blocks lines of sight but its roof is no network node
    (an estimated roof is not a landing pad). ``part_of`` names the building whose part this
    one is (an OSM ``building:part``, or a footprint drawn inside another).
    """

    id: str
    footprint: BaseGeometry
    height: float
    name: str | None = None
    min_height: float = 0.0
    pad: Pad = field(default_factory=Pad)
    mission_pad: int | None = None
    height_source: str | None = None
    obstacle_only: bool = False
    part_of: str | None = None


@dataclass(frozen=True, slots=True)
class NoFlyZone:
    """A polygon (local metres) closed to flight between ``floor`` and ``ceiling`` metres.

    Zones imported from airspace data (``maps.ed269``) keep their ``restriction`` (for example
    "PROHIBITED", "REQ_AUTHORISATION") and ``applicability`` (the time windows the zone is
    active in, as the source wrote them; empty: always). The network treats every zone as
    always active.
    """

    id: str
    polygon: BaseGeometry
    floor: float = 0.0
    ceiling: float = float("inf")
    name: str | None = None
    restriction: str | None = None
    applicability: tuple[Mapping[str, Any], ...] = field(default=(), compare=False)


# The map-level flight defaults (CityMap fields, "skyway" members and network graph
# attributes of these names; docs/maps.md).
FLIGHT_DEFAULTS = ("fly_clearance_m", "arrive_tolerance_m", "pad_radius_m")


@dataclass(frozen=True, slots=True)
class CityMap:
    """A loaded, validated map in its local frame."""

    name: str
    origin: tuple[float, float]  # (lon, lat) of the local frame's (0, 0)
    buildings: tuple[Building, ...]
    no_fly: tuple[NoFlyZone, ...] = ()
    source: str = ""  # file or bundled name it came from, for messages
    drone: str | None = None  # the map's default drone profile ("skyway": {"drone": ...})
    max_range_m: float | None = None  # the map's default network range ("skyway" member)
    # How a vehicle flies it by default, where its scale is not a city's (docs/maps.md): the
    # height above the roofs, how near a rooftop's fly point counts as there, and the radius
    # of the pad disc around a rooftop's node point that the simulators land on.
    fly_clearance_m: float | None = None
    arrive_tolerance_m: float | None = None
    pad_radius_m: float | None = None
