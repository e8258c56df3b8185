"""Import OpenStreetMap extracts (.osm XML, .osm.pbf) into the Skyway map format with pyosmium.

Every building is an obstacle. Read: closed ways and multipolygon relations tagged ``building``
(not ``building=no``) or ``building:part``, assembled by libosmium's area handler, and
``type=building`` relations (which part belongs to which outline). Ids are "way/123" and
"relation/45". Heights follow ``maps.heights``: tagged, from levels, or estimated (with a
``height_source`` property); an estimated roof is ``obstacle_only`` (no landing pad) unless
``pads_on_estimated``. ``skip_untagged`` drops the estimated ones instead, as older versions
did: the network then ignores real buildings and is unsafe for flight, and a warning says so.

OSM's 3D buildings as mappers draw them (Simple 3D Buildings):

- a ``building:part`` is its own obstacle with its band [min_height, height] (``min_height``, or
  ``building:min_level`` x 3 m): a part above a flight line does not block it;
- an outline with parts: the parts give the shape. The outline's footprint left uncovered by its
  parts stays an obstacle at the outline's height (a remainder thinner than ``_SLIVER_M`` is
  dropped); an outline its parts cover is replaced by them. A part belongs to the outline that
  a ``type=building`` relation names, else to the smallest outline holding most of its area;
- a footprint drawn inside another building's (not a part) is recorded as ``part_of`` the outer
  one; ``maps.roofs`` decides its roof (a taller inner building stands on the outer roof, a lower
  one is inside the outer volume).

Polygons libosmium cannot build, or that ``make_valid`` cannot repair, are refused with a
warning; repaired ones are counted. The collection's "skyway" member carries an ``import``
summary of all these counts.
"""

from __future__ import annotations

import json
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely import STRtree

from maps.frame import local_projection, project_geometries
from maps.geojson import parse_collection, write_geojson
from maps.heights import (
    ESTIMATED,
    estimate,
    hinted_height,
    nearby_medians,
    tagged_height,
)
from maps.model import CityMap, MapError
from maps.units import parse_height

__all__ = ["ATTRIBUTION", "import_osm", "load_osm", "parse_height", "read_osm"]

ATTRIBUTION = "© OpenStreetMap contributors, ODbL 1.0"
_SLIVER_M = 0.25  # an outline remainder that vanishes when opened by this is a drawing sliver
_PART_SHARE = 0.5  # a part belongs to an outline that holds at least this share of its area
_NESTED_SHARE = 0.9  # a building this much inside another is drawn inside it


@dataclass
class _Raw:
    """The building areas of an extract as read, before heights and parts are resolved."""

    ids: list[str] = field(default_factory=list)
    tags: list[dict[str, str]] = field(default_factory=list)
    part: list[bool] = field(default_factory=list)
    wkb: list[bytes] = field(default_factory=list)
    outline_of: dict[str, str] = field(default_factory=dict)  # part id -> outline id
    refused: list[str] = field(default_factory=list)
    clipped: list[str] = field(default_factory=list)  # ways rebuilt from the nodes present


def _read(p: Path) -> _Raw:
    import osmium

    raw = _Raw()
    factory = osmium.geom.WKBFactory()
    keys = osmium.filter.KeyFilter("building", "building:part")
    kinds = osmium.osm.AREA | osmium.osm.RELATION | osmium.osm.WAY
    ways: list[int] = []  # building ways, to find those libosmium built no area for
    try:
        fp = (osmium.FileProcessor(str(p)).with_areas(keys)
              .with_filter(osmium.filter.EntityFilter(kinds))
              .with_filter(osmium.filter.KeyFilter("building", "building:part", "type")))
        for obj in fp:
            if isinstance(obj, osmium.osm.Relation):
                if obj.tags.get("type") == "building":
                    _building_relation(obj, raw)
                continue
            if isinstance(obj, osmium.osm.Way):
                t = obj.tags
                if t.get("building", "no") != "no" or t.get("building:part", "no") != "no":
                    ways.append(obj.id)
                continue
            if not isinstance(obj, osmium.osm.Area):
                continue
            tags = dict(obj.tags)
            is_building = _is_building(tags)
            if not is_building and not _is_part(tags):
                continue
            fid = f"{'way' if obj.from_way() else 'relation'}/{obj.orig_id()}"
            try:
                wkb = factory.create_multipolygon(obj)
            except RuntimeError as exc:  # libosmium could not build the rings
                warnings.warn(f"{p}: {fid}: refused, broken geometry ({exc})", stacklevel=3)
                raw.refused.append(fid)
                continue
            raw.ids.append(fid)
            raw.tags.append(tags)
            raw.part.append(not is_building)
            raw.wkb.append(bytes.fromhex(wkb) if isinstance(wkb, str) else wkb)
    except RuntimeError as exc:
        msg = f"{p}: not a readable OSM file ({exc})"
        raise MapError(msg) from exc
    built = {int(f[4:]) for f in (*raw.ids, *raw.refused) if f.startswith("way/")}
    missing = [w for w in ways if w not in built]
    if missing:
        _clipped_ways(p, missing, raw)
    return raw


def _is_building(tags: dict[str, str]) -> bool:
    return tags.get("building", "no") != "no"


def _is_part(tags: dict[str, str]) -> bool:
    return tags.get("building:part", "no") != "no"


def _clipped_ways(p: Path, missing: list[int], raw: _Raw) -> None:
    """Building ways libosmium built no area for (cut by the extract's edge, not closed, or
    broken rings): the convex hull of the nodes the extract has, at least 1 m across. A second
    pass reads just these ways, with node locations."""
    import osmium

    fp = (osmium.FileProcessor(str(p)).with_locations()
          .with_filter(osmium.filter.EntityFilter(osmium.osm.WAY))
          .with_filter(osmium.filter.IdFilter(missing)))
    for w in fp:
        if not isinstance(w, osmium.osm.Way):
            continue
        pts = [(n.location.lon, n.location.lat) for n in w.nodes if n.location.valid()]
        if not pts:
            continue
        hull = shapely.convex_hull(shapely.multipoints(pts))
        if hull.geom_type != "Polygon" or hull.area < 1e-10:  # under about 1 m2
            hull = shapely.buffer(hull, 1e-5)  # a point or a line: about a metre around it
        tags = dict(w.tags)
        raw.ids.append(f"way/{w.id}")
        raw.tags.append(tags)
        raw.part.append(not _is_building(tags))
        raw.wkb.append(shapely.to_wkb(hull))
        raw.clipped.append(f"way/{w.id}")


def _building_relation(rel: Any, raw: _Raw) -> None:
    """Record which parts a ``type=building`` relation puts on which outline."""
    prefix = {"w": "way", "r": "relation"}
    outline: str | None = None
    parts: list[str] = []
    for m in rel.members:
        if m.type not in prefix:
            continue
        mid = f"{prefix[m.type]}/{m.ref}"
        if m.role == "outline":
            outline = mid
        elif m.role == "part":
            parts.append(mid)
    if outline is not None:
        for q in parts:
            raw.outline_of.setdefault(q, outline)


def _single(geoms: np.ndarray) -> np.ndarray:
    """MultiPolygons of one polygon as Polygons."""
    one = shapely.get_num_geometries(geoms) == 1
    out = geoms.copy()
    out[one] = shapely.get_geometry(geoms[one], 0)
    return out


def read_osm(
    path: str | Path,
    *,
    default_height: float | None = None,
    pads_on_estimated: bool = False,
    skip_untagged: bool = False,
) -> dict[str, Any]:
    """The buildings of an OSM extract as a GeoJSON FeatureCollection (lon/lat)."""
    p = Path(path)
    if not p.exists():
        msg = f"{p}: OSM file not found"
        raise MapError(msg)
    raw = _read(p)
    stats: Counter[str] = Counter()
    stats["refused"] = len(raw.refused)
    stats["clipped"] = len(raw.clipped)
    n = len(raw.ids)
    ids = np.array(raw.ids, dtype=object)
    is_part = np.array(raw.part, dtype=bool)
    stats["building_areas"] = int((~is_part).sum())
    stats["parts"] = int(is_part.sum())
    geoms = _single(np.asarray(shapely.from_wkb(raw.wkb), dtype=object)) if n else np.empty(
        0, dtype=object)
    # Repair in lon/lat (topology only); a polygon with nothing left is refused.
    bad = ~shapely.is_valid(geoms) if n else np.zeros(0, dtype=bool)
    keep = np.ones(n, dtype=bool)
    for k in np.flatnonzero(bad).tolist():
        fixed = shapely.make_valid(geoms[k])
        polys = [g for g in shapely.get_parts(fixed)
                 if g.geom_type in ("Polygon", "MultiPolygon") and g.area > 0]
        if not polys:
            warnings.warn(f"{p}: {ids[k]}: refused, polygon cannot be repaired", stacklevel=2)
            stats["refused"] += 1
            keep[k] = False
            continue
        geoms[k] = polys[0] if len(polys) == 1 else shapely.union_all(polys)
        stats["repaired"] += 1
    ids, is_part, geoms = ids[keep], is_part[keep], geoms[keep]
    tags = [t for t, k in zip(raw.tags, keep.tolist(), strict=True) if k]
    n = len(ids)
    if not n:
        msg = f"{p}: no buildings in this OSM extract"
        raise MapError(msg)

    origin = _centroid(geoms[~is_part] if (~is_part).any() else geoms)
    to_local, _ = local_projection(origin)
    local = project_geometries(geoms, to_local)
    area = shapely.area(local)

    height = np.full(n, np.nan)
    source: list[str | None] = [None] * n
    min_h = np.zeros(n)
    for k, t in enumerate(tags):
        h, src, mh = tagged_height(t)
        min_h[k] = mh
        if h is not None:
            height[k], source[k] = h, src

    part_of = _assign_parts(ids, is_part, local, area, raw.outline_of)
    index = {fid: k for k, fid in enumerate(ids.tolist())}
    # Untagged parts take their outline's tagged height.
    for k in np.flatnonzero(is_part & np.isnan(height)).tolist():
        o = part_of[k]
        if o is not None and source[index[o]] == "tagged":
            height[k], source[k] = height[index[o]], "outline"
    # The rest are estimated from type and hints, then from tagged buildings nearby.
    todo = np.flatnonzero(np.isnan(height))
    if len(todo):
        known = np.flatnonzero(np.array([s in ("tagged", "levels") for s in source]))
        cen = shapely.get_coordinates(shapely.point_on_surface(local))
        near = nearby_medians(cen[todo], cen[known], height[known])
        for k, med in zip(todo.tolist(), near.tolist(), strict=True):
            if default_height is not None:
                height[k], source[k] = default_height, "default"
                continue
            height[k], source[k] = estimate(hinted_height(tags[k], float(min_h[k])), med)
    # A band needs its floor below its roof: a part floating without a height gets a level.
    low = min_h >= height
    height[low] = min_h[low] + 3.0

    drop = np.zeros(n, dtype=bool)
    footprint = geoms.copy()
    _, to_lonlat = local_projection(origin)
    _outline_remainders(ids, part_of, local, footprint, drop, stats, to_lonlat)
    nested = _nested(ids, is_part, local, area, part_of)
    stats["nested"] = nested
    features: list[dict[str, Any]] = []
    estimated = np.array([s in ESTIMATED for s in source])
    if skip_untagged:
        stats["skipped_untagged"] = int((estimated & ~drop).sum())
        drop |= estimated
    kept = np.flatnonzero(~drop)
    texts = shapely.to_geojson(footprint[kept]).tolist() if len(kept) else []
    for k, text in zip(kept.tolist(), texts, strict=True):
        props = _properties(ids[k], tags[k], float(height[k]), source[k], float(min_h[k]),
                            part_of[k], obstacle_only=bool(estimated[k]) and not pads_on_estimated)
        features.append({"type": "Feature", "properties": props, "geometry": json.loads(text)})
        stats[f"height_{source[k]}"] += 1
    features.sort(key=lambda f: _id_key(f["properties"]["id"]))
    stats["kept"] = len(features)
    stats["estimated"] = sum(1 for f in features
                             if f["properties"].get("height_source") in ESTIMATED)
    guessed = [str(ids[k]) for k in np.flatnonzero(estimated).tolist()]
    shown = ", ".join(guessed[:5]) + (", ..." if len(guessed) > 5 else "")
    if stats["estimated"] and not skip_untagged:
        use = "obstacles and landing pads" if pads_on_estimated else "obstacles, not pads"
        warnings.warn(f"{p}: {stats['estimated']} building(s) without a height or levels got an "
                      f"estimated height ({shown}; {use})", stacklevel=2)
    if stats["skipped_untagged"]:
        warnings.warn(f"{p}: skipped {stats['skipped_untagged']} building(s) with neither "
                      f"'height' nor 'building:levels' ({shown}): the network ignores them "
                      "and is UNSAFE for flight", stacklevel=2)
    name = p.name.split(".")[0]
    return {
        "type": "FeatureCollection",
        "skyway": {"name": name, "source": f"OpenStreetMap extract {p.name}",
                   "attribution": ATTRIBUTION, "origin": list(origin),
                   "import": dict(sorted(stats.items()))},
        "features": features,
    }


def _assign_parts(ids: np.ndarray, is_part: np.ndarray, local: np.ndarray, area: np.ndarray,
                  outline_of: dict[str, str]) -> list[str | None]:
    """Per area: the outline id its part belongs to (relation first, else geometry)."""
    out: list[str | None] = [None] * len(ids)
    known = set(ids[~is_part].tolist())
    outlines = np.flatnonzero(~is_part)
    parts = np.flatnonzero(is_part)
    if not len(parts):
        return out
    tree = STRtree(local[outlines])
    qi, qo = tree.query(local[parts], predicate="intersects")
    share = np.zeros(len(qi))
    if len(qi):
        inter = shapely.area(shapely.intersection(local[parts[qi]], local[outlines[qo]]))
        share = inter / np.maximum(area[parts[qi]], 1e-12)
    best: dict[int, tuple[float, int]] = {}
    for a, b, s in zip(qi.tolist(), qo.tolist(), share.tolist(), strict=True):
        if s >= _PART_SHARE:
            o = int(outlines[b])
            if a not in best or area[o] < best[a][0]:
                best[a] = (float(area[o]), o)
    for a, k in enumerate(parts.tolist()):
        rel = outline_of.get(ids[k])
        if rel is not None and rel in known:
            out[k] = rel
        elif a in best:
            out[k] = str(ids[best[a][1]])
    return out


def _outline_remainders(ids: np.ndarray, part_of: list[str | None], local: np.ndarray,
                        footprint: np.ndarray, drop: np.ndarray, stats: Counter[str],
                        to_lonlat: Any) -> None:
    """Outlines with parts: keep what the parts leave uncovered (lon/lat), or drop the outline."""
    parts_of: dict[str, list[int]] = {}
    for k, o in enumerate(part_of):
        if o is not None:
            parts_of.setdefault(o, []).append(k)
    index = {fid: k for k, fid in enumerate(ids.tolist())}
    for o, parts in sorted(parts_of.items()):
        k = index[o]
        rest = shapely.difference(local[k], shapely.union_all(local[parts]))
        opened = shapely.buffer(shapely.buffer(rest, -_SLIVER_M), _SLIVER_M)
        if shapely.is_empty(opened) or shapely.area(opened) < 1.0:
            drop[k] = True
            stats["outlines_replaced_by_parts"] += 1
            continue
        polys = [g for g in shapely.get_parts(rest) if g.geom_type == "Polygon" and g.area > 0]
        rest = polys[0] if len(polys) == 1 else shapely.multipolygons(polys)
        footprint[k] = project_geometries([rest], to_lonlat)[0]
        stats["outline_remainders"] += 1


def _nested(ids: np.ndarray, is_part: np.ndarray, local: np.ndarray, area: np.ndarray,
            part_of: list[str | None]) -> int:
    """Mark buildings drawn inside another building as ``part_of`` it; returns how many."""
    blds = np.flatnonzero(~is_part)
    if len(blds) < 2:
        return 0
    tree = STRtree(local[blds])
    qi, qo = tree.query(local[blds], predicate="intersects")
    ok = (qi != qo) & (area[blds[qo]] > area[blds[qi]])
    qi, qo = qi[ok], qo[ok]
    if not len(qi):
        return 0
    inter = shapely.area(shapely.intersection(local[blds[qi]], local[blds[qo]]))
    inside = inter >= _NESTED_SHARE * area[blds[qi]]
    count = 0
    best: dict[int, int] = {}
    for a, b in zip(qi[inside].tolist(), qo[inside].tolist(), strict=True):
        i, o = int(blds[a]), int(blds[b])
        if i not in best or area[o] < area[best[i]]:
            best[i] = o
    for i, o in best.items():
        part_of[i] = str(ids[o])
        count += 1
    return count


def _properties(fid: str, tags: dict[str, str], height: float, source: str | None,
                min_height: float, part_of: str | None, *, obstacle_only: bool
                ) -> dict[str, Any]:
    """Skyway properties of one building or part."""
    props: dict[str, Any] = {"id": fid, "height": round(height, 3)}
    if source == "levels":
        props["building:levels"] = float(tags["building:levels"].strip().replace(",", "."))
    if 0 < min_height < height:
        props["min_height"] = round(min_height, 3)
    name = tags.get("name")
    if name:
        props["name"] = name
    props["height_source"] = source
    if obstacle_only:
        props["obstacle_only"] = True
    if part_of is not None:
        props["part_of"] = part_of
    return props


def _centroid(geoms: np.ndarray) -> tuple[float, float]:
    """The area-weighted centroid (lon, lat) of the footprints: their union's centroid when
    they do not overlap, without the cost of the union."""
    area = shapely.area(geoms)
    c = shapely.get_coordinates(shapely.centroid(geoms))
    w = area / area.sum() if area.sum() > 0 else np.full(len(area), 1 / len(area))
    return float(w @ c[:, 0]), float(w @ c[:, 1])


def _id_key(fid: str) -> tuple[str, int]:
    kind, _, num = fid.partition("/")
    return kind, int(num)


def load_osm(path: str | Path, *, default_height: float | None = None,
             pads_on_estimated: bool = False, skip_untagged: bool = False) -> CityMap:
    """An OSM extract as a validated ``CityMap`` (origin: the centroid of its buildings)."""
    collection = read_osm(path, default_height=default_height,
                          pads_on_estimated=pads_on_estimated, skip_untagged=skip_untagged)
    return _parse(collection, path)


def _parse(collection: dict[str, Any], path: str | Path) -> CityMap:
    if not collection["features"]:
        msg = f"{path}: no buildings left in this OSM extract"
        raise MapError(msg)
    with warnings.catch_warnings():
        # Repairs were made and counted on import; the projection's rounding is no news.
        warnings.simplefilter("ignore")
        return parse_collection(collection, source=str(path))


def import_osm(
    src: str | Path, out: str | Path, *, default_height: float | None = None,
    pads_on_estimated: bool = False, skip_untagged: bool = False,
    extra_features: list[dict[str, Any]] | None = None,
) -> CityMap:
    """Convert an OSM extract to a Skyway GeoJSON map at ``out``; returns the loaded map.

    The file keeps OSM's own lon/lat and records the origin, so it loads back identical.
    ``extra_features`` (for example no-fly zones from ``maps.ed269``) are appended.
    """
    collection = read_osm(src, default_height=default_height,
                          pads_on_estimated=pads_on_estimated, skip_untagged=skip_untagged)
    collection["features"].extend(extra_features or [])
    city = _parse(collection, src)
    write_geojson(collection, out)
    return city


def import_summary(collection: dict[str, Any]) -> dict[str, int]:
    """The counts ``read_osm`` recorded in the collection's "skyway" member."""
    return dict(collection.get("skyway", {}).get("import", {}))
