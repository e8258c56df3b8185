"""Geometry the vehicle links and simulators share: the local ENU frame and geofence zones.

``LocalFrame`` maps east-north-up metres around the map's origin to WGS84 and back (pyproj's
azimuthal equidistant projection); ``FenceZone`` is one geofence zone in local metres, and
``PreparedZone`` the same with its polygon prepared for fast point queries (shapely 2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from links.vehicle import Origin, PadSpec


class LocalFrame:
    """East-north-up metres around an origin <-> WGS84, by an azimuthal equidistant projection."""

    def __init__(self, origin: Origin) -> None:
        from pyproj import Transformer

        self.origin = origin
        proj = (
            f"+proj=aeqd +lat_0={origin.lat} +lon_0={origin.lon} +datum=WGS84 +units=m +no_defs"
        )
        self._to_geo = Transformer.from_crs(proj, "EPSG:4326", always_xy=True)
        self._to_local = Transformer.from_crs("EPSG:4326", proj, always_xy=True)

    def to_geodetic(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) of local (x, y, z)."""
        lon, lat = self._to_geo.transform(x, y)
        return float(lat), float(lon), self.origin.alt + z

    def to_local(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        """Local (x, y, z) of (lat, lon, alt AMSL)."""
        x, y = self._to_local.transform(lon, lat)
        return float(x), float(y), alt - self.origin.alt


def nearest_pad(pads: Sequence[PadSpec], x: float, y: float) -> PadSpec | None:
    """The pad nearest to (x, y) in the plane, or None when there are none."""
    if not pads:
        return None
    return min(pads, key=lambda p: (p.x - x) ** 2 + (p.y - y) ** 2)


@dataclass(frozen=True, slots=True)
class FenceZone:
    """One geofence zone in local metres: a polygon (``ring``) or a circle (``centre``,
    ``radius_m``) with an altitude band [``floor``, ``ceiling``] (local z).

    An exclusion zone (the default) closes its band to flight: a no-fly zone of the map
    (docs/maps.md). Inclusion zones are where flight may go; as on ArduPilot the vehicle must be
    inside every inclusion zone at once (and within its band).
    """

    ring: tuple[tuple[float, float], ...] = ()
    centre: tuple[float, float] | None = None
    radius_m: float = 0.0
    floor: float = 0.0
    ceiling: float = math.inf
    inclusion: bool = False

    def __post_init__(self) -> None:
        if self.centre is None and len(self.ring) < 3:
            msg = f"fence polygon needs at least 3 vertices, got {len(self.ring)}"
            raise ValueError(msg)
        if self.centre is not None and not self.radius_m > 0:
            msg = f"fence circle needs a radius > 0, got {self.radius_m}"
            raise ValueError(msg)
        if not self.ceiling > self.floor:
            msg = f"fence band: ceiling {self.ceiling} must be above floor {self.floor}"
            raise ValueError(msg)


class PreparedZone:
    """A ``FenceZone`` with its polygon prepared for fast point queries."""

    __slots__ = ("poly", "zone")

    def __init__(self, zone: FenceZone) -> None:
        self.zone = zone
        self.poly: object = None
        if zone.centre is None:
            import shapely
            from shapely.geometry import Polygon

            self.poly = Polygon(zone.ring)
            shapely.prepare(self.poly)

    def covers(self, x: float, y: float, z: float | None) -> bool:
        """Whether (x, y) is in the area and z (None: any height) in the band."""
        zn = self.zone
        if z is not None and not zn.floor <= z <= zn.ceiling:
            return False
        if zn.centre is not None:
            return math.hypot(x - zn.centre[0], y - zn.centre[1]) <= zn.radius_m
        import shapely

        return bool(shapely.intersects_xy(self.poly, x, y))
