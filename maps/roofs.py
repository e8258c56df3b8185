"""Where each building's rooftop node stands, and which roofs are no node at all.

A node's x, y is ``point_on_surface`` of its footprint, except where another building covers
that point at the roof's height: a footprint drawn inside another (nested footprints, as OSM
mappers draw a tower on a podium or a duplicate outline) or an OSM building part stacked on
another. Building j covers building i's roof when their footprints overlap and j's band holds
i's roof height: ``min_height_j <= height_i < height_j`` (equal heights: the one listed first
covers the other, so duplicates give one roof). Then i's roof is the part of its footprint that
no such j covers, and its node stands on ``point_on_surface`` of that part; a roof covered all
over is no node (it is inside another building's volume), and stays an obstacle.

So the inner one of two nested footprints is a part or roof on the outer one: a taller inner
building stands on the outer roof, which keeps its uncovered ring as its own roof; a lower
inner building is inside the outer one's volume and has no roof of its own. Two roofs never
end up at the same xy point by accident.

``obstacle_only`` buildings (estimated heights) are never nodes either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from shapely import STRtree

from maps.model import CityMap

# A roof whose uncovered part is smaller than this (square metres, or this share of the
# footprint) is covered all over: slivers left by drawing tolerance are not a roof.
_MIN_ROOF_M2 = 0.5
_MIN_ROOF_SHARE = 1e-3


@dataclass(frozen=True, slots=True)
class Roofs:
    """Per building (the map's order): its node's xy, whether it is a node, whether covered.

    ``covered`` counts buildings whose roof another building covers in part or all over;
    ``buried`` those covered all over (so no node).
    """

    xy: npt.NDArray[np.float64]
    node: npt.NDArray[np.bool_]
    covered: npt.NDArray[np.bool_]
    buried: npt.NDArray[np.bool_]


def roofs_of(city: CityMap) -> Roofs:
    """The rooftop nodes of ``city`` (see the module docstring)."""
    blds = city.buildings
    n = len(blds)
    if not n:
        empty = np.zeros(0, dtype=bool)
        return Roofs(xy=np.empty((0, 2)), node=empty, covered=empty, buried=empty)
    fp = np.array([b.footprint for b in blds], dtype=object)
    h = np.array([b.height for b in blds], dtype=np.float64)
    lo = np.array([b.min_height for b in blds], dtype=np.float64)
    pts = shapely.point_on_surface(fp)
    xy = shapely.get_coordinates(pts)
    tree = STRtree(fp)
    # Which footprints hold each roof point (touching counts: the exact step below decides).
    i, j = tree.query(pts, predicate="intersects")
    first = _covers(i, j, h, lo)
    suspects = np.unique(i[first])
    covered = np.zeros(n, dtype=bool)
    buried = np.zeros(n, dtype=bool)
    if len(suspects):
        si, sj = tree.query(fp[suspects], predicate="intersects")
        si = suspects[si]
        keep = _covers(si, sj, h, lo)
        si, sj = si[keep], sj[keep]
        for k in np.unique(si).tolist():
            others = fp[sj[si == k]]
            own = fp[k]
            overlap = shapely.intersection(own, shapely.union_all(others))
            if shapely.area(overlap) <= 0.0:
                continue  # only touching: the roof point was on a shared wall
            covered[k] = True
            rest = shapely.difference(own, overlap)
            area = float(shapely.area(rest))
            if area < max(_MIN_ROOF_M2, _MIN_ROOF_SHARE * float(shapely.area(own))):
                buried[k] = True
                continue
            p = shapely.point_on_surface(rest)
            xy[k] = shapely.get_coordinates(p)[0]
    obstacle_only = np.array([b.obstacle_only for b in blds], dtype=bool)
    return Roofs(xy=xy, node=~buried & ~obstacle_only, covered=covered, buried=buried)


def _covers(i: npt.NDArray[np.int64], j: npt.NDArray[np.int64], h: npt.NDArray[np.float64],
            lo: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """Per pair: does building j's band hold building i's roof height (ties: j listed first)?"""
    return (i != j) & (lo[j] <= h[i]) & ((h[i] < h[j]) | ((h[i] == h[j]) & (j < i)))
