"""A map's health report: what ``skyway map check`` prints and ``map import`` ends with.

Counts every building (and by where its height came from), the estimated heights, the obstacle-
only roofs, the polygons repaired on load, the footprints drawn inside others (nested) and the
ones that overlap without nesting, the covered roofs (``maps.roofs``), the no-fly zones with
their bands, restrictions and time windows, and the pads: nodes, chargers, busy and mission
pads.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np
import shapely
from shapely import STRtree

from maps.heights import ESTIMATED
from maps.model import CityMap
from maps.roofs import roofs_of

_NESTED_SHARE = 0.9  # a footprint this much inside another is nested in it
_OVERLAP_M2 = 1.0  # overlaps smaller than this are drawing tolerance, not news


def map_health(city: CityMap, *, repaired: int = 0, refused: int = 0) -> dict[str, Any]:
    """The report as a JSON-ready dict (``repaired``/``refused``: counts seen while loading)."""
    blds = city.buildings
    sources = Counter(b.height_source or "given" for b in blds)
    nested, overlapping = _overlaps(city)
    roofs = roofs_of(city)
    nodes = [b for b, ok in zip(blds, roofs.node.tolist(), strict=True) if ok]
    zones = [
        {"id": z.id, "name": z.name, "floor": z.floor,
         "ceiling": z.ceiling if math.isfinite(z.ceiling) else None,
         "restriction": z.restriction, "time_windows": len(z.applicability)}
        for z in city.no_fly
    ]
    return {
        "name": city.name,
        "buildings": len(blds),
        "height_sources": dict(sorted(sources.items())),
        "estimated_heights": sum(1 for b in blds if b.height_source in ESTIMATED),
        "obstacle_only": sum(1 for b in blds if b.obstacle_only),
        "parts": sum(1 for b in blds if b.part_of is not None),
        "raised": sum(1 for b in blds if b.min_height > 0),
        "repaired_polygons": repaired,
        "refused_polygons": refused,
        "nested_footprints": nested,
        "overlapping_footprints": overlapping,
        "covered_roofs": int(roofs.covered.sum()),
        "roofs_inside_other_buildings": int(roofs.buried.sum()),
        "no_fly_zones": len(city.no_fly),
        "zones": zones,
        "pads": len(nodes),
        "chargers": sum(1 for b in nodes if b.pad.charger),
        "busy_pads": sum(1 for b in nodes if b.pad.busy),
        "mission_pads": sum(1 for b in nodes if b.mission_pad is not None),
    }


def _overlaps(city: CityMap) -> tuple[int, int]:
    """(footprints nested in another, pairs of footprints overlapping otherwise)."""
    fp = np.array([b.footprint for b in city.buildings], dtype=object)
    if len(fp) < 2:
        return 0, 0
    i, j = STRtree(fp).query(fp, predicate="intersects")
    keep = i < j
    i, j = i[keep], j[keep]
    if not len(i):
        return 0, 0
    inter = shapely.area(shapely.intersection(fp[i], fp[j]))
    area = shapely.area(fp)
    small = np.minimum(area[i], area[j])
    inner = np.where(area[i] <= area[j], i, j)
    is_nested = inter >= _NESTED_SHARE * small
    nested = len(np.unique(inner[is_nested]))
    overlapping = int((~is_nested & (inter >= _OVERLAP_M2)).sum())
    return nested, overlapping


def health_rows(report: dict[str, Any]) -> list[tuple[str, str]]:
    """The report as (label, value) rows for a table."""
    src = ", ".join(f"{k} {v}" for k, v in report["height_sources"].items())
    rows = [
        ("buildings", str(report["buildings"])),
        ("heights", src or "-"),
        ("estimated heights", str(report["estimated_heights"])),
        ("obstacles only (no pad)", str(report["obstacle_only"])),
        ("building parts", str(report["parts"])),
        ("raised (min_height > 0)", str(report["raised"])),
        ("repaired polygons", str(report["repaired_polygons"])),
        ("refused polygons", str(report["refused_polygons"])),
        ("nested footprints", str(report["nested_footprints"])),
        ("overlapping footprints", str(report["overlapping_footprints"])),
        ("covered roofs (moved)", str(report["covered_roofs"] - report[
            "roofs_inside_other_buildings"])),
        ("roofs inside other buildings", str(report["roofs_inside_other_buildings"])),
        ("no-fly zones", str(report["no_fly_zones"])),
    ]
    for z in report["zones"]:
        top = "unbounded" if z["ceiling"] is None else f"{z['ceiling']:g} m"
        extra = f", {z['restriction']}" if z["restriction"] else ""
        extra += f", {z['time_windows']} time window(s)" if z["time_windows"] else ""
        rows.append((f"  zone {z['id']}", f"{z['floor']:g} m - {top}{extra}"))
    rows += [
        ("pads (network nodes)", str(report["pads"])),
        ("chargers", str(report["chargers"])),
        ("busy pads", str(report["busy_pads"])),
        ("mission pads", str(report["mission_pads"])),
    ]
    return rows
