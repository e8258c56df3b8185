"""The optional capabilities of a vehicle, as typed members of ``Vehicle`` (docs/links.md).

As MAVSDK gives a drone plugins (``drone.mission``, ``drone.geofence``), a ``Vehicle`` has one
member per optional capability: ``fence``, ``missions``, ``sim`` and ``mission_pads``. A backend
fills the members it supports and leaves the others None, so a caller asks
``if vehicle.fence is not None:`` instead of probing for a method by name. Each capability is a
small protocol here; the backends' own classes satisfy them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

from links.simclock import LoopClock


@dataclass(frozen=True, slots=True)
class MissionItem:
    """A mission item in the local frame: ``command`` (MAV_CMD), position, params 1-4."""

    command: int
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0  # metres up from the origin's altitude (sent as AMSL)
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0


class Geofence(Protocol):
    """An autopilot's geofence: no-fly polygons it refuses to fly into (MAVLink)."""

    async def upload_fence(
        self, polygons_local: Sequence[Sequence[tuple[float, float]]], *,
        bands: Sequence[tuple[float, float]] | None = None,
    ) -> None:
        """Replace the fence with exclusion polygons (local xy metres); ``bands[i]`` =
        (floor, ceiling) metres closes polygon i only in that band, where the autopilot keeps
        bands (ArduPilot's fence is 2D and closes the whole column)."""

    async def download_fence(self) -> list[list[tuple[float, float]]]:
        """The vehicle's exclusion polygons, in the local frame."""


class Missions(Protocol):
    """An autopilot's stored mission (MAVLink's mission protocol), flown in AUTO."""

    async def upload_mission(self, items: Sequence[MissionItem]) -> None:
        """Replace the vehicle's mission with ``items`` (local frame)."""

    async def download_mission(self) -> list[MissionItem]:
        """The vehicle's mission, in the local frame."""


class SimControls(Protocol):
    """A simulator's run-time knobs: what a test or a demo changes mid-flight.

    ``drain_factor`` multiplies the energy model's drain (1 = as planned; 1.5 plays a
    headwind); ``payload_kg`` is the parcel carried (drain grows with mass**1.5). ``clock`` is
    the in-process simulator's clock (its ``speedup`` is the playback speed), None for a
    simulator behind a link, whose clock the ground station cannot reach.
    """

    @property
    def drain_factor(self) -> float:
        """Multiplier on the energy model's drain."""

    @drain_factor.setter
    def drain_factor(self, value: float) -> None: ...

    @property
    def payload_kg(self) -> float:
        """The parcel carried, kilograms."""

    @payload_kg.setter
    def payload_kg(self, value: float) -> None: ...

    @property
    def clock(self) -> LoopClock | None:
        """The in-process simulator's clock, or None."""


class MissionPads(Protocol):
    """Navigation by the map's mission pads (a Tello EDU re-centres over the pad it sees)."""

    def set_mission_pads(self, pads: Mapping[int, tuple[float, float, float]]) -> None:
        """The mission pads on the map: id -> local (x, y, z) metres of the pad's centre."""
