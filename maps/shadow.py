"""The geometry-free first pass of the network build: shadows of taller convex buildings.

Seen from a segment's lower roof, a taller convex building nearby spans a range of bearings
within its farthest vertex; a segment whose bearing is strictly inside that span crosses the
building at a height the building surely exceeds, so it is blocked without any geometry.
Segments are sorted by (lower roof, bearing) so that each shadow finds its segments by binary
search. Only ever a shortcut: it settles what the exact rule (``maps.los``) would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from maps.los import BoolArray, FloatArray, GeomArray, IntArray, Obstacles, Segments


@dataclass(frozen=True, slots=True)
class Near:
    """For each building i, the taller buildings k near it (CSR), with k's shadow seen from i.

    Seen from roof point i outside a convex footprint k, k spans the bearings
    ``theta[e] + [ang_lo[e], ang_hi[e]]`` and lies within ``dmax[e]`` of i; any ray from i at a
    bearing strictly inside that span crosses k's footprint within ``dmax[e]``. Entries where
    this does not hold (k not convex, or i not outside it) have ``ang_lo`` = +inf.
    """

    start: IntArray
    count: IntArray
    source: IntArray
    index: IntArray
    theta: FloatArray
    ang_lo: FloatArray
    ang_hi: FloatArray
    dmax: FloatArray


def _wrap(a: FloatArray) -> FloatArray:
    """Angles to [-pi, pi)."""
    return np.asarray((a + np.pi) % (2 * np.pi) - np.pi)


def near_taller(xy: FloatArray, z: FloatArray, tops: FloatArray, footprints: GeomArray,
                 pa: IntArray, pb: IntArray, *, near_m: float) -> Near:
    """For each building, the candidate pairs' other ends within ``near_m`` (roof to roof, xy)
    whose top is above its roof (a subset is fine: a shadow is only ever a shortcut)."""
    pts = shapely.points(xy)
    close = np.hypot(xy[pb, 0] - xy[pa, 0], xy[pb, 1] - xy[pa, 1]) <= near_m
    i, j = np.concatenate([pa[close], pb[close]]), np.concatenate([pb[close], pa[close]])
    ok = (i != j) & (tops[j] > z[i])
    i, j = i[ok], j[ok]
    order = np.lexsort((j, i))
    i, j = i[order].astype(np.int64), j[order].astype(np.int64)
    count = np.bincount(i, minlength=len(xy)).astype(np.int64)
    start = (np.cumsum(count) - count).astype(np.int64)
    m = len(i)
    theta = np.zeros(m)
    ang_lo = np.full(m, np.inf)
    ang_hi = np.full(m, -np.inf)
    dmax = np.full(m, np.inf)
    e = np.empty(0, dtype=np.int64)
    if m:
        polygon = shapely.get_type_id(footprints) == shapely.GeometryType.POLYGON
        area = shapely.area(footprints)
        convex = polygon & np.isclose(area, shapely.area(shapely.convex_hull(footprints)),
                                      rtol=1e-12, atol=1e-9) & (area > 0)
        e = np.flatnonzero(convex[j])
        # Roof i must lie outside footprint k: surely so beyond k's bounding disc, else GEOS.
        b = shapely.bounds(footprints)
        cx, cy = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
        r = np.hypot(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]) / 2
        ie, je = i[e], j[e]
        close_by = np.hypot(xy[ie, 0] - cx[je], xy[ie, 1] - cy[je]) <= r[je] * (1 + 1e-9) + 1e-3
        outside = np.ones(len(e), dtype=bool)
        outside[close_by] = shapely.distance(pts[ie[close_by]], footprints[je[close_by]]) > 1e-6
        e = e[outside]
    if len(e):
        # Centres and vertices once per building, then gathered per entry.
        centre = shapely.get_coordinates(shapely.centroid(footprints))
        ie, je = i[e], j[e]
        theta[e] = np.arctan2(centre[je, 1] - xy[ie, 1], centre[je, 0] - xy[ie, 0])
        verts, owner = shapely.get_coordinates(footprints, return_index=True)
        n_verts = np.bincount(owner, minlength=len(footprints))
        first = np.cumsum(n_verts) - n_verts
        cnt = n_verts[je]
        ce = np.repeat(np.arange(len(e)), cnt)
        coords = verts[np.repeat(first[je] - np.cumsum(cnt) + cnt, cnt) + np.arange(cnt.sum())]
        rx, ry = coords[:, 0] - xy[ie[ce], 0], coords[:, 1] - xy[ie[ce], 1]
        rel = _wrap(np.arctan2(ry, rx) - theta[e][ce])
        starts = np.flatnonzero(np.r_[True, ce[1:] != ce[:-1]])
        grp = e[ce[starts]]
        lo_a, hi_a = np.minimum.reduceat(rel, starts), np.maximum.reduceat(rel, starts)
        narrow = hi_a - lo_a < np.pi - 1e-6
        ang_lo[grp[narrow]], ang_hi[grp[narrow]] = lo_a[narrow], hi_a[narrow]
        dmax[grp] = np.maximum.reduceat(np.hypot(rx, ry), starts)
    return Near(start=start, count=count, source=i, index=j, theta=theta, ang_lo=ang_lo,
                 ang_hi=ang_hi, dmax=dmax)


def shadowed(seg: Segments, near: Near, houses: Obstacles) -> BoolArray:
    """Segments surely blocked by a taller convex building near their lower roof.

    From the lower roof l the segment is a ray of length L at bearing t towards the higher roof.
    When t is strictly inside the span of a nearby convex building k and L >= dmax, the centre
    line (inside the corridor) crosses k within dmax of l, where the line is no higher than
    z_low + (z_high - z_low) * dmax / L; if k's band holds that whole height range, k blocks.
    The segments are sorted by (lower roof, bearing), so each shadow finds the segments in its
    span with two binary searches. Margins make the test err towards "not sure" (the exact
    test then decides).
    """
    blocked = np.zeros(len(seg.a), dtype=bool)
    up = seg.za <= seg.zb
    low = np.where(up, seg.a, seg.b)
    sign = np.where(up, 1.0, -1.0)
    bearing = np.arctan2(sign * seg.dy, sign * seg.dx)
    # One sorted key: lower roof, then bearing (shifted to [0, 2 pi) < 8).
    key = low * 8.0 + (bearing + np.pi)
    order = np.argsort(key)  # ties (same roof, same bearing) fall in the same windows
    key = key[order]
    present = np.zeros(len(near.count), dtype=bool)
    present[low] = True
    e = np.flatnonzero(np.isfinite(near.ang_lo))
    src = near.source[e]
    e, src = e[present[src]], src[present[src]]
    if not len(e):
        return blocked
    margin = 1e-9
    w_lo = _wrap(near.theta[e] + near.ang_lo[e] + margin)
    w_hi = w_lo + (near.ang_hi[e] - near.ang_lo[e] - 2 * margin)
    # A span across the bearing -pi/pi seam becomes two windows.
    seam = w_hi >= np.pi
    ents = np.concatenate([e, e[seam]])
    base = np.concatenate([src, src[seam]]) * 8.0 + np.pi
    lo_b = np.concatenate([w_lo, np.full(int(seam.sum()), -np.pi)])
    hi_b = np.concatenate([np.minimum(w_hi, np.pi), w_hi[seam] - 2 * np.pi])
    first = np.searchsorted(key, base + lo_b, side="right")
    last = np.searchsorted(key, base + hi_b, side="left")
    cnt = np.maximum(last - first, 0)
    ent = np.repeat(ents, cnt)
    pair = order[np.repeat(first - np.cumsum(cnt) + cnt, cnt) + np.arange(int(cnt.sum()))]
    k = near.index[ent]
    dmax = near.dmax[ent]
    length = seg.length[pair]
    eps = 1e-7
    # k is never the lower roof (a building is not near itself), so only the higher one counts.
    high = np.where(up, seg.b, seg.a)
    hit = np.flatnonzero((length >= dmax + eps) & (k != high[pair]))
    pair, k, dmax, length = pair[hit], k[hit], dmax[hit], length[hit]
    z_low = np.minimum(seg.za, seg.zb)[pair]
    z_high = np.maximum(seg.za, seg.zb)[pair]
    z_top = z_low + (z_high - z_low) * np.minimum(dmax / length, 1.0)
    hit = (houses.hi[k] > z_top + eps) & (houses.lo[k] < z_low - eps)
    blocked[pair[hit]] = True
    return blocked
