"""The Skyway map format: a GeoJSON FeatureCollection in lon/lat, parsed, validated and written.

``parse_collection`` checks every feature, names the culprit of each problem (source, feature
index and id, field) and projects the geometry to the local east-north-up frame in metres
around the map's origin (``maps.frame``); ``map_to_geojson`` writes a ``CityMap`` back in the
same format. The format is described in docs/maps.md.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import mapping, shape
from shapely.geometry.base import BaseGeometry

from maps.frame import local_projection, project_geometries
from maps.model import FLIGHT_DEFAULTS, Building, CityMap, MapError, NoFlyZone, Pad
from maps.units import height_value as _height_value
from maps.units import number as _number

LEVEL_HEIGHT_M = 3.0  # height falls back to building:levels x 3 m (docs/maps.md)
MISSION_PADS = range(1, 9)  # Tello EDU mission pads carry ids 1..8
HEIGHT_SOURCES = ("tagged", "levels", "outline", "estimated-type", "estimated-nearby", "floor",
                  "default")


def read_json(path: Path, *, source: str, what: str) -> Any:
    """The parsed JSON of ``path``; a ``MapError`` naming ``source`` if unreadable or not JSON."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        msg = f"{source}: cannot read {what} file ({exc.strerror})"
        raise MapError(msg) from exc
    except UnicodeDecodeError as exc:
        msg = f"{source}: not {what} (not UTF-8 text)"
        raise MapError(msg) from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        msg = f"{source}: not {what} (invalid JSON at line {exc.lineno} column {exc.colno})"
        raise MapError(msg) from exc








def _meta(raw: Mapping[str, Any], source: str) -> dict[str, Any]:
    meta = raw.get("skyway", {})
    if meta is None:
        return {}
    if not isinstance(meta, dict):
        msg = f"{source}: member 'skyway' must be an object"
        raise MapError(msg)
    if "name" in meta and not isinstance(meta["name"], str):
        msg = f"{source}: skyway.name must be a string"
        raise MapError(msg)
    if "origin" in meta:
        o = meta["origin"]
        ok = isinstance(o, list) and len(o) == 2 and all(_number(v) is not None for v in o)
        if not ok or not (-180 <= o[0] <= 180 and -90 <= o[1] <= 90):
            msg = f"{source}: skyway.origin must be [lon, lat] in degrees, got {o!r}"
            raise MapError(msg)
    if "drone" in meta and not isinstance(meta["drone"], str):
        msg = f"{source}: skyway.drone must be a drone profile name"
        raise MapError(msg)
    for key, least, strict in (("max_range_m", 0.0, True), ("fly_clearance_m", 0.0, False),
                               ("arrive_tolerance_m", 0.0, True), ("pad_radius_m", 0.0, True)):
        if key in meta:
            r = _number(meta[key])
            if r is None or r < least or (strict and r == least):
                msg = (f"{source}: skyway.{key} must be a number {'>' if strict else '>='} "
                       f"{least:g}, got {meta[key]!r}")
                raise MapError(msg)
    return meta


def parse_pad(value: object, where: str) -> Pad:
    """A ``pad`` property (docs/maps.md), validated; errors name ``where``."""
    if value is None or value is True:
        return Pad()
    if value is False:
        return Pad(charger=False)
    if not isinstance(value, dict):
        msg = f"{where}: field 'pad' must be true, false or an object, got {value!r}"
        raise MapError(msg)
    unknown = sorted(set(value) - {"charge_per_s", "busy", "charger", "slots"})
    if unknown:
        msg = f"{where}: field 'pad' has unknown key {unknown[0]!r}"
        raise MapError(msg)
    charger = value.get("charger", True)
    if not isinstance(charger, bool):
        msg = f"{where}: field 'pad.charger' must be true or false"
        raise MapError(msg)
    rate: float | None = None
    if "charge_per_s" in value:
        rate = _number(value["charge_per_s"])
        if rate is None or rate <= 0:
            msg = f"{where}: field 'pad.charge_per_s' must be a number > 0, got "
            msg += repr(value["charge_per_s"])
            raise MapError(msg)
    busy_raw = value.get("busy", [])
    if not isinstance(busy_raw, list):
        msg = f"{where}: field 'pad.busy' must be a list of [t0, t1] windows"
        raise MapError(msg)
    busy: list[tuple[float, float]] = []
    for k, w in enumerate(busy_raw):
        pair = [_number(t) for t in w] if isinstance(w, list) and len(w) == 2 else None
        if pair is None or pair[0] is None or pair[1] is None:
            msg = f"{where}: field 'pad.busy[{k}]' must be [t0, t1] in seconds, got {w!r}"
            raise MapError(msg)
        if not pair[0] < pair[1]:
            msg = f"{where}: field 'pad.busy[{k}]' must have t0 < t1, got {w!r}"
            raise MapError(msg)
        busy.append((pair[0], pair[1]))
    slots = value.get("slots", 1)
    if isinstance(slots, bool) or not isinstance(slots, int) or slots < 1:
        msg = f"{where}: field 'pad.slots' must be an integer >= 1, got {slots!r}"
        raise MapError(msg)
    return Pad(charger=charger, charge_per_s=rate, busy=tuple(sorted(busy)), slots=slots)


def _lonlat_geometry(feature: Mapping[str, Any], where: str) -> BaseGeometry:
    geom = feature.get("geometry")
    if not isinstance(geom, dict):
        msg = f"{where}: missing or invalid 'geometry'"
        raise MapError(msg)
    kind = geom.get("type")
    if kind not in ("Polygon", "MultiPolygon"):
        msg = f"{where}: geometry must be a Polygon or MultiPolygon, got {kind!r}"
        raise MapError(msg)
    try:
        g = shape(geom)
    except (ValueError, TypeError, IndexError, AttributeError, shapely.errors.GEOSException) as e:
        msg = f"{where}: malformed {kind} coordinates ({e})"
        raise MapError(msg) from e
    if g.is_empty:
        msg = f"{where}: empty {kind}"
        raise MapError(msg)
    coords = shapely.get_coordinates(g)
    if not np.isfinite(coords).all() or (np.abs(coords[:, 0]) > 180).any() or (
        np.abs(coords[:, 1]) > 90
    ).any():
        msg = f"{where}: coordinates must be [lon, lat] in WGS84 degrees (RFC 7946)"
        raise MapError(msg)
    return g


def _repair(geom: BaseGeometry, where: str) -> BaseGeometry:
    """``geom`` if valid, else its polygonal repair by shapely.make_valid (with a warning)."""
    if geom.is_valid and geom.area > 0:
        return geom
    reason = shapely.is_valid_reason(geom)
    fixed = shapely.make_valid(geom)
    polys = [
        p for p in shapely.get_parts(fixed)
        if p.geom_type in ("Polygon", "MultiPolygon") and p.area > 0
    ]
    if not polys:
        msg = f"{where}: invalid polygon that cannot be repaired ({reason})"
        raise MapError(msg)
    repaired = polys[0] if len(polys) == 1 else shapely.union_all(polys)
    warnings.warn(f"{where}: invalid polygon ({reason}) repaired with make_valid", stacklevel=3)
    return repaired


def parse_collection(raw: object, *, source: str = "map") -> CityMap:
    """Validate a GeoJSON FeatureCollection (lon/lat) and build the ``CityMap`` in local metres."""
    if not isinstance(raw, dict) or raw.get("type") != "FeatureCollection":
        msg = f"{source}: not GeoJSON: want a FeatureCollection object"
        raise MapError(msg)
    features = raw.get("features")
    if not isinstance(features, list):
        msg = f"{source}: FeatureCollection member 'features' must be a list"
        raise MapError(msg)
    meta = _meta(raw, source)
    if meta.get("kind") == "network":
        msg = f"{source}: a saved skyway network (skyway map build --out), not a map"
        raise MapError(msg)

    seen: dict[str, int] = {}
    mission: dict[int, str] = {}
    b_rows: list[dict[str, Any]] = []
    z_rows: list[dict[str, Any]] = []
    for i, feat in enumerate(features):
        where = f"{source}: feature {i}"
        if not isinstance(feat, dict) or feat.get("type") != "Feature":
            msg = f"{where}: not a GeoJSON Feature"
            raise MapError(msg)
        props = feat.get("properties") or {}
        if not isinstance(props, dict):
            msg = f"{where}: 'properties' must be an object"
            raise MapError(msg)
        fid = props.get("id", feat.get("id"))
        kind = props.get("kind")
        if kind not in (None, "building", "no-fly"):
            msg = f"{where}" + (f" ({fid!r})" if fid is not None else "")
            msg += f": unknown kind {kind!r} (want 'no-fly' or none for a building)"
            raise MapError(msg)
        if kind == "no-fly" and fid is None:
            fid = f"no-fly-{len(z_rows) + 1}"
        if not isinstance(fid, str) or not fid:
            msg = f"{where}: field 'id' must be a non-empty string, got {fid!r}"
            raise MapError(msg)
        where = f"{source}: feature {i} ({fid!r})"
        if fid in seen:
            msg = f"{where}: duplicate id {fid!r} (first used by feature {seen[fid]})"
            raise MapError(msg)
        seen[fid] = i
        name = props.get("name")
        if name is not None and not isinstance(name, str):
            msg = f"{where}: field 'name' must be a string"
            raise MapError(msg)
        geom = _lonlat_geometry(feat, where)
        if kind == "no-fly":
            z_rows.append(_zone_row(props, fid, name, geom, where))
        else:
            row = _building_row(props, fid, name, geom, where)
            mp = row["mission_pad"]
            if mp is not None:
                if mp in mission:
                    msg = f"{where}: mission_pad {mp} already on {mission[mp]!r}"
                    raise MapError(msg)
                mission[mp] = fid
            b_rows.append(row)
    if not b_rows:
        msg = f"{source}: the map has no buildings"
        raise MapError(msg)

    if "origin" in meta:
        origin = (float(meta["origin"][0]), float(meta["origin"][1]))
    else:
        # make_valid: an invalid footprint (repaired below) must not break the union.
        c = shapely.union_all(shapely.make_valid([r["geom"] for r in b_rows])).centroid
        origin = (float(c.x), float(c.y))
    to_local, _ = local_projection(origin)
    rows = b_rows + z_rows
    local = project_geometries([r["geom"] for r in rows], to_local)
    for r, g in zip(rows, local, strict=True):
        r["geom"] = _repair(g, r["where"])

    buildings = tuple(
        Building(
            id=r["id"], footprint=r["geom"], height=r["height"], name=r["name"],
            min_height=r["min_height"], pad=r["pad"], mission_pad=r["mission_pad"],
            height_source=r["height_source"], obstacle_only=r["obstacle_only"],
            part_of=r["part_of"],
        )
        for r in b_rows
    )
    zones = tuple(
        NoFlyZone(id=r["id"], polygon=r["geom"], floor=r["floor"], ceiling=r["ceiling"],
                  name=r["name"], restriction=r["restriction"],
                  applicability=r["applicability"])
        for r in z_rows
    )
    name = meta.get("name") or Path(source).stem
    return CityMap(
        name=str(name), origin=origin, buildings=buildings, no_fly=zones, source=source,
        drone=meta.get("drone"), max_range_m=_number(meta.get("max_range_m")),
        fly_clearance_m=_number(meta.get("fly_clearance_m")),
        arrive_tolerance_m=_number(meta.get("arrive_tolerance_m")),
        pad_radius_m=_number(meta.get("pad_radius_m")),
    )


def _building_row(
    props: Mapping[str, Any], fid: str, name: str | None, geom: BaseGeometry, where: str
) -> dict[str, Any]:
    height: float | None
    if "height" in props and props["height"] is not None:
        height = _height_value(props["height"])
        if height is None:
            msg = f"{where}: field 'height' must be a number of metres, got {props['height']!r}"
            raise MapError(msg)
    elif props.get("building:levels") is not None:
        levels = _height_value(props["building:levels"])
        if levels is None:
            msg = f"{where}: field 'building:levels' must be a number, got "
            msg += repr(props["building:levels"])
            raise MapError(msg)
        height = levels * LEVEL_HEIGHT_M
    else:
        msg = f"{where}: missing field 'height' (and no 'building:levels' to estimate it)"
        raise MapError(msg)
    if height < 0:
        msg = f"{where}: field 'height' must be >= 0, got {height!r}"
        raise MapError(msg)
    min_height = 0.0
    if props.get("min_height") is not None:
        mh = _height_value(props["min_height"])
        if mh is None or mh < 0 or mh >= height:
            msg = f"{where}: field 'min_height' must be in [0, height), got {props['min_height']!r}"
            raise MapError(msg)
        min_height = mh
    mission = props.get("mission_pad")
    if mission is not None and (
        isinstance(mission, bool) or not isinstance(mission, int) or mission not in MISSION_PADS
    ):
        msg = f"{where}: field 'mission_pad' must be an integer in 1..8, got {mission!r}"
        raise MapError(msg)
    source = props.get("height_source")
    if source is not None and source not in HEIGHT_SOURCES:
        msg = f"{where}: field 'height_source' must be one of {', '.join(HEIGHT_SOURCES)}, "
        msg += f"got {source!r}"
        raise MapError(msg)
    obstacle_only = props.get("obstacle_only", False)
    if not isinstance(obstacle_only, bool):
        msg = f"{where}: field 'obstacle_only' must be true or false, got {obstacle_only!r}"
        raise MapError(msg)
    part_of = props.get("part_of")
    if part_of is not None and not isinstance(part_of, str):
        msg = f"{where}: field 'part_of' must be a building id, got {part_of!r}"
        raise MapError(msg)
    return {
        "id": fid, "name": name, "geom": geom, "where": where, "height": float(height),
        "min_height": min_height, "pad": parse_pad(props.get("pad"), where),
        "mission_pad": mission, "height_source": source, "obstacle_only": obstacle_only,
        "part_of": part_of,
    }


def _zone_row(
    props: Mapping[str, Any], fid: str, name: str | None, geom: BaseGeometry, where: str
) -> dict[str, Any]:
    floor = 0.0
    ceiling = math.inf
    if props.get("floor") is not None:
        f = _number(props["floor"])
        if f is None or f < 0:
            msg = f"{where}: field 'floor' must be a number >= 0, got {props['floor']!r}"
            raise MapError(msg)
        floor = f
    if props.get("ceiling") is not None:
        c = _number(props["ceiling"])
        if c is None:
            msg = f"{where}: field 'ceiling' must be a number of metres, got {props['ceiling']!r}"
            raise MapError(msg)
        ceiling = c
    if not floor < ceiling:
        msg = f"{where}: no-fly floor {floor:g} m is not below its ceiling {ceiling:g} m"
        raise MapError(msg)
    restriction = props.get("restriction")
    if restriction is not None and not isinstance(restriction, str):
        msg = f"{where}: field 'restriction' must be a string, got {restriction!r}"
        raise MapError(msg)
    applicability = props.get("applicability", [])
    if not isinstance(applicability, list) or not all(
            isinstance(a, dict) for a in applicability):
        msg = f"{where}: field 'applicability' must be a list of objects"
        raise MapError(msg)
    return {"id": fid, "name": name, "geom": geom, "where": where, "floor": floor,
            "ceiling": ceiling, "restriction": restriction,
            "applicability": tuple(applicability)}


def _round_coords(obj: Any, ndigits: int) -> Any:
    if isinstance(obj, float):
        return round(obj, ndigits)
    if isinstance(obj, list | tuple):
        return [_round_coords(v, ndigits) for v in obj]
    return obj


def map_to_geojson(
    city: CityMap, *, extra: Mapping[str, Any] | None = None, ndigits: int | None = None
) -> dict[str, Any]:
    """The map as a GeoJSON FeatureCollection in lon/lat, properties as docs/maps.md names them.

    ``extra`` adds keys to the collection's "skyway" member (for example a "note");
    ``ndigits`` rounds the coordinates (8 decimal places of a degree are about 1 mm).
    """
    _, to_lonlat = local_projection(city.origin)
    geoms = project_geometries(
        [b.footprint for b in city.buildings] + [z.polygon for z in city.no_fly], to_lonlat
    )
    features: list[dict[str, Any]] = []
    for b, g in zip(city.buildings, geoms[: len(city.buildings)], strict=True):
        props: dict[str, Any] = {"id": b.id, "height": b.height}
        if b.name is not None:
            props["name"] = b.name
        if b.min_height:
            props["min_height"] = b.min_height
        if b.pad != Pad():
            props["pad"] = b.pad.to_json()
        if b.mission_pad is not None:
            props["mission_pad"] = b.mission_pad
        if b.height_source is not None:
            props["height_source"] = b.height_source
        if b.obstacle_only:
            props["obstacle_only"] = True
        if b.part_of is not None:
            props["part_of"] = b.part_of
        features.append(_feature(g, props, ndigits))
    for z, g in zip(city.no_fly, geoms[len(city.buildings):], strict=True):
        zp: dict[str, Any] = {"id": z.id, "kind": "no-fly"}
        if z.name is not None:
            zp["name"] = z.name
        if z.floor:
            zp["floor"] = z.floor
        if math.isfinite(z.ceiling):
            zp["ceiling"] = z.ceiling
        if z.restriction is not None:
            zp["restriction"] = z.restriction
        if z.applicability:
            zp["applicability"] = [dict(a) for a in z.applicability]
        features.append(_feature(g, zp, ndigits))
    meta: dict[str, Any] = {"name": city.name, "origin": list(city.origin)}
    if city.drone is not None:
        meta["drone"] = city.drone
    for key in ("max_range_m", *FLIGHT_DEFAULTS):
        if getattr(city, key) is not None:
            meta[key] = getattr(city, key)
    meta.update(extra or {})
    return {"type": "FeatureCollection", "skyway": meta, "features": features}


def _feature(geom: BaseGeometry, props: dict[str, Any], ndigits: int | None) -> dict[str, Any]:
    g = mapping(geom)
    coords = _round_coords(g["coordinates"], ndigits) if ndigits is not None else _lists(
        g["coordinates"]
    )
    return {"type": "Feature", "properties": props,
            "geometry": {"type": g["type"], "coordinates": coords}}


def _lists(obj: Any) -> Any:
    if isinstance(obj, list | tuple):
        return [_lists(v) for v in obj]
    return obj




def write_geojson(collection: Mapping[str, Any], path: str | Path) -> None:
    """Write a GeoJSON object compactly, one feature per line, UTF-8."""
    head = {k: v for k, v in collection.items() if k != "features"}
    lines = [json.dumps(f, ensure_ascii=False, separators=(",", ":"))
             for f in collection.get("features", [])]
    body = json.dumps(head, ensure_ascii=False, separators=(",", ":"))[:-1]
    text = body + ',"features":[\n' + ",\n".join(lines) + "\n]}\n"
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as exc:
        msg = f"{path}: cannot write ({exc.strerror})"
        raise MapError(msg) from exc
