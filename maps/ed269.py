"""UAS geographical zones in the EUROCAE ED-269 JSON format, as no-fly zones of a map.

An ED-269 file is an object with ``features``: each zone has an ``identifier``, a ``name``, a
``restriction`` (PROHIBITED, REQ_AUTHORISATION, CONDITIONAL, NO_RESTRICTION), optional
``applicability`` time windows and a list of ``geometry`` items, each with a
``horizontalProjection`` (a GeoJSON Polygon, or ``{"type": "Circle", "center": [lon, lat],
"radius": R}``), ``lowerLimit``/``upperLimit`` in ``uomDimensions`` (M or FT; a Circle's radius
too) and ``lowerVerticalReference``/``upperVerticalReference`` (AGL, AMSL or WGS84).

Each geometry item becomes one no-fly zone with its band in the map's frame (metres above the
ground): AGL limits as they are; AMSL limits less the ground's elevation above mean sea level
(``ground_amsl``), WGS84 ones less the ground's height above the ellipsoid (``ground_wgs84``),
which a zone needing them must be given (the error names the zone). A band that ends below the
ground is dropped; one that starts below it starts at 0. PROHIBITED zones are no-fly; zones that
need an authorisation (REQ_AUTHORISATION, CONDITIONAL) are listed, and no-fly only with
``authorisation_as_no_fly``; NO_RESTRICTION zones are listed and left out. A zone keeps its
``restriction`` and ``applicability`` as properties; the network treats every zone as always
active, which errs towards safety.

Bad input raises ``MapError`` with one line naming the file, the zone and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maps.frame import local_projection
from maps.geojson import read_json
from maps.model import MapError
from maps.units import FEET_M, number

NO_FLY = frozenset({"PROHIBITED"})
NEEDS_AUTHORISATION = frozenset({"REQ_AUTHORISATION", "CONDITIONAL"})
RESTRICTIONS = NO_FLY | NEEDS_AUTHORISATION | {"NO_RESTRICTION"}
_UNITS = {"M": 1.0, "FT": FEET_M}
_REFERENCES = ("AGL", "AMSL", "WGS84")
_CIRCLE_SIDES = 64


@dataclass
class Zones:
    """What an ED-269 file gave: no-fly zone features (GeoJSON, lon/lat) and the rest listed."""

    features: list[dict[str, Any]] = field(default_factory=list)
    authorisation: list[str] = field(default_factory=list)  # "id (RESTRICTION)" of such zones
    unrestricted: list[str] = field(default_factory=list)
    below_ground: list[str] = field(default_factory=list)
    timed: list[str] = field(default_factory=list)  # zones with applicability windows


def load_ed269(path: str | Path, *, ground_amsl: float | None = None,
               ground_wgs84: float | None = None,
               authorisation_as_no_fly: bool = False) -> Zones:
    """The zones of the ED-269 file ``path`` (see the module docstring)."""
    p = Path(path)
    if not p.exists():
        msg = f"{p}: ED-269 zones file not found"
        raise MapError(msg)
    raw = read_json(p, source=str(p), what="ED-269 JSON")
    return parse_ed269(raw, source=str(p), ground_amsl=ground_amsl, ground_wgs84=ground_wgs84,
                       authorisation_as_no_fly=authorisation_as_no_fly)


def parse_ed269(raw: object, *, source: str = "zones", ground_amsl: float | None = None,
                ground_wgs84: float | None = None,
                authorisation_as_no_fly: bool = False) -> Zones:
    """The zones of a parsed ED-269 object (see the module docstring)."""
    if not isinstance(raw, dict) or not isinstance(raw.get("features"), list):
        msg = f"{source}: not ED-269 zones: want an object with a 'features' list"
        raise MapError(msg)
    out = Zones()
    seen: set[str] = set()
    for i, zone in enumerate(raw["features"]):
        if not isinstance(zone, dict):
            msg = f"{source}: zone {i}: not an object"
            raise MapError(msg)
        zid = zone.get("identifier")
        if not isinstance(zid, str) or not zid:
            msg = f"{source}: zone {i}: field 'identifier' must be a non-empty string"
            raise MapError(msg)
        where = f"{source}: zone {zid!r}"
        if zid in seen:
            msg = f"{where}: duplicate 'identifier'"
            raise MapError(msg)
        seen.add(zid)
        restriction = zone.get("restriction")
        if restriction not in RESTRICTIONS:
            msg = f"{where}: field 'restriction' must be one of {', '.join(sorted(RESTRICTIONS))}"
            msg += f", got {restriction!r}"
            raise MapError(msg)
        applicability = zone.get("applicability", [])
        if applicability is None:
            applicability = []
        if not isinstance(applicability, list) or not all(
                isinstance(a, dict) for a in applicability):
            msg = f"{where}: field 'applicability' must be a list of objects"
            raise MapError(msg)
        geoms = zone.get("geometry")
        if not isinstance(geoms, list) or not geoms:
            msg = f"{where}: field 'geometry' must be a non-empty list"
            raise MapError(msg)
        name = zone.get("name")
        items = [_item(g, f"{where}: field 'geometry[{k}]", ground_amsl, ground_wgs84)
                 for k, g in enumerate(geoms)]
        if restriction == "NO_RESTRICTION":
            out.unrestricted.append(zid)
            continue
        if restriction in NEEDS_AUTHORISATION:
            out.authorisation.append(f"{zid} ({restriction})")
            if not authorisation_as_no_fly:
                continue
        if applicability:
            out.timed.append(zid)
        for k, (coords, floor, ceiling) in enumerate(items):
            fid = zid if len(items) == 1 else f"{zid}#{k + 1}"
            if ceiling <= 0:
                out.below_ground.append(fid)
                continue
            props: dict[str, Any] = {"id": fid, "kind": "no-fly", "restriction": restriction}
            if isinstance(name, str) and name:
                props["name"] = name
            if floor > 0:
                props["floor"] = round(floor, 3)
            if math.isfinite(ceiling):
                props["ceiling"] = round(ceiling, 3)
            if applicability:
                props["applicability"] = applicability
            out.features.append({"type": "Feature", "properties": props,
                                 "geometry": {"type": "Polygon", "coordinates": coords}})
    return out


def _item(g: object, where: str, ground_amsl: float | None,
          ground_wgs84: float | None) -> tuple[list[Any], float, float]:
    """(Polygon coordinates in lon/lat, floor, ceiling in metres above the ground)."""
    if not isinstance(g, dict):
        msg = f"{where}' must be an object"
        raise MapError(msg)
    uom = g.get("uomDimensions")
    if uom not in _UNITS:
        msg = f"{where}.uomDimensions' must be M or FT, got {uom!r}"
        raise MapError(msg)
    scale = _UNITS[str(uom)]
    limits = []
    for end in ("lower", "upper"):
        value = g.get(f"{end}Limit")
        if value is None and end == "upper":
            limits.append(math.inf)
            continue
        v = number(value)
        if v is None:
            msg = f"{where}.{end}Limit' must be a number, got {value!r}"
            raise MapError(msg)
        ref = g.get(f"{end}VerticalReference")
        if ref not in _REFERENCES:
            msg = f"{where}.{end}VerticalReference' must be AGL, AMSL or WGS84, got {ref!r}"
            raise MapError(msg)
        metres = v * scale
        if ref == "AMSL":
            if ground_amsl is None:
                msg = f"{where}.{end}VerticalReference' is AMSL: give the ground's elevation "
                msg += "(--ground-amsl M)"
                raise MapError(msg)
            metres -= ground_amsl
        elif ref == "WGS84":
            if ground_wgs84 is None:
                msg = f"{where}.{end}VerticalReference' is WGS84: give the ground's ellipsoid "
                msg += "height (--ground-wgs84 M)"
                raise MapError(msg)
            metres -= ground_wgs84
        limits.append(metres)
    floor, ceiling = max(limits[0], 0.0), limits[1]
    if not limits[0] < ceiling:
        msg = f"{where}.lowerLimit' must be below its upperLimit"
        raise MapError(msg)
    return _projection(g.get("horizontalProjection"), f"{where}.horizontalProjection'",
                       scale), floor, ceiling


def _projection(h: object, where: str, scale: float) -> list[Any]:
    if not isinstance(h, dict):
        msg = f"{where} must be an object"
        raise MapError(msg)
    kind = h.get("type")
    if kind == "Polygon":
        rings = h.get("coordinates")
        ok = isinstance(rings, list) and rings and all(
            isinstance(r, list) and len(r) >= 4 and all(
                isinstance(c, list) and len(c) >= 2 and all(number(v) is not None for v in c[:2])
                and abs(c[0]) <= 180 and abs(c[1]) <= 90 for c in r) for r in rings)
        if not ok:
            msg = f"{where} Polygon needs rings of [lon, lat] positions (at least 4 each)"
            raise MapError(msg)
        return [[[float(c[0]), float(c[1])] for c in r] for r in rings]  # type: ignore[union-attr]
    if kind == "Circle":
        centre, radius = h.get("center"), number(h.get("radius"))
        if not (isinstance(centre, list) and len(centre) >= 2
                and all(number(v) is not None for v in centre[:2])
                and abs(centre[0]) <= 180 and abs(centre[1]) <= 90):
            msg = f"{where} Circle field 'center' must be [lon, lat]"
            raise MapError(msg)
        if radius is None or radius <= 0:
            msg = f"{where} Circle field 'radius' must be a number > 0, got {h.get('radius')!r}"
            raise MapError(msg)
        return [_circle((float(centre[0]), float(centre[1])), radius * scale)]
    msg = f"{where} type must be Polygon or Circle, got {kind!r}"
    raise MapError(msg)


def _circle(centre: tuple[float, float], radius_m: float) -> list[list[float]]:
    """A ring (lon, lat) around ``centre`` that holds the circle (vertices on a circumscribed
    polygon, so the zone never shrinks)."""
    _, to_lonlat = local_projection(centre)
    t = np.linspace(0.0, 2 * np.pi, _CIRCLE_SIDES + 1)
    r = radius_m / math.cos(math.pi / _CIRCLE_SIDES)
    lon, lat = to_lonlat(r * np.cos(t), r * np.sin(t))
    ring = np.column_stack([lon, lat])
    ring[-1] = ring[0]
    return [[float(a), float(b)] for a, b in ring]
