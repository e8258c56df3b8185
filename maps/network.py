"""The line-of-sight skyway network over a city's rooftops (design.md section 1).

A node is a building's rooftop: x, y = ``point_on_surface`` of its footprint, z = its height. Two
rooftops a, b are joined when the straight 3D segment between them is flyable by a drone of width
``w`` with vertical clearance ``c``:

1. its corridor (the xy segment buffered by w/2 with flat caps, i.e. the w-wide rectangle from a to
   b) meets no no-fly zone whose closed band [floor, ceiling] overlaps the flight line's heights
   over the part of the corridor that meets the zone;
2. no other building whose footprint meets the corridor reaches the flight line there: with s the
   fraction along the segment and z(s) = za + (zb - za) s, a building blocks when its extent
   [min_height - c, height + c] holds z(s) strictly inside for some s where its footprint meets
   the corridor. For an ordinary building (``min_height`` 0) this is exactly "height + c > z(s)";
   a raised structure (a bridge, an overhang with ``min_height`` above the line) does not block a
   line that passes under it;
3. its 3D length is at most ``max_range_m`` when one is set.

"Where the footprint meets the corridor" is computed exactly: the intersection of footprint and
corridor is split into connected parts, each part's vertices are projected onto the segment to
get the interval [s_min, s_max] (clamped to [0, 1]) that the part covers, and since z is linear
in s the heights over that interval run from z(s_min) to z(s_max).

Everything runs vectorised over arrays of candidate pairs with shapely 2 and STRtree, in chunks,
never pair by pair in Python:

- candidate pairs come from a k-d tree (scipy's cKDTree) range query on the 3D roof points, the
  exact 3D distance deciding;
- a first pass without geometry settles most blocked pairs: seen from a segment's lower roof, a
  taller convex building nearby casts a "shadow" (the bearings it spans, within its farthest
  vertex); a segment whose bearing is strictly inside it crosses the building at a height the
  building surely exceeds. Segments are sorted by (lower roof, bearing), so each shadow finds
  its segments by binary search. Discs inside the no-fly zones are tested the same way;
- the rest walk each corridor in pieces from the lower end, one piece per round, dropping a
  segment once blocked. Each round queries STRtrees pruned by height first (only a building whose
  top + c is above the piece's lowest point can block it, so a piece queries a tree holding just
  the buildings tall enough); cheap bounds drop most bounding-box hits; an obstacle whose band
  holds the line over all the s it could cover blocks as soon as it meets the piece, and only
  borderline hits need the exact intersection and projection. Whether an obstacle meets a piece
  is mostly settled without GEOS, by certificates with margins computed in numpy from the
  obstacles' boundary edges (the piece's centre line crossing an edge: they meet, and the flight
  height at the crossing may already show a block; every vertex beyond one side of the piece:
  they miss); a prepared ``intersects`` decides the rest;
- the graph is filled straight into networkx's adjacency dicts (``_add_edges``), the same graph
  ``add_edges_from`` builds at a fraction of its per-edge cost.

Where the time goes (1,000-building synthetic city, range 500 m, ~0.25 s on an idle 2-core
machine): the corridor-piece pass (tree queries, bounds, certificates) about half, the shadow
pass a quarter, the rest candidate pairs, piece geometry and the graph.

Every shortcut is conservative (it settles only what the exact rule would), so the result is
the exact rule's; ``tests/test_network_property.py`` and ``bench/network.py`` check that.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import time
from dataclasses import dataclass

import networkx as nx
import numpy as np
import numpy.typing as npt
import shapely
from scipy.spatial import cKDTree
from shapely import STRtree

from maps.model import CityMap, MapError, Pad

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
GeomArray = npt.NDArray[np.object_]

# Roof points closer than this in xy are treated as one point (a vertical segment).
_DEGENERATE_XY_M = 1e-9
# How many tiers of height-pruned STRtrees the buildings are split into.
_HEIGHT_TIERS = 8
# The first pass looks for shadows of the taller buildings this close (roof to roof) to the
# lower roof: a tuning knob, it does not change the result.
_NEAR_M = 220.0


@dataclass(frozen=True, slots=True)
class _Obstacles:
    """Obstacles of one kind as arrays: geometry, a bounding disc and the band they occupy."""

    geoms: GeomArray  # prepared
    cx: FloatArray  # bounding disc: every vertex is within r of (cx, cy)
    cy: FloatArray
    r: FloatArray
    lo: FloatArray  # band floor (may be -inf)
    hi: FloatArray  # band ceiling (may be +inf)
    strict: BoolArray  # True: open band (buildings), False: closed band (no-fly zones)
    edges: FloatArray  # (E, 4): x0, y0, x1, y1 of every boundary edge, obstacle by obstacle
    edge_start: IntArray  # (n + 1,): obstacle k's edges are edges[edge_start[k]:edge_start[k+1]]

    @classmethod
    def of(cls, geoms: GeomArray, lo: FloatArray, hi: FloatArray, *, strict: bool) -> _Obstacles:
        """Obstacles from their geometry and band, with bounding discs from their bounds."""
        shapely.prepare(geoms)
        b = shapely.bounds(geoms).reshape(-1, 4)
        cx, cy = (b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2
        r = np.hypot(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]) / 2
        # Boundary edges: consecutive vertices of each ring (rings are closed).
        lines, owner = shapely.get_parts(shapely.boundary(geoms), return_index=True)
        coords, line = shapely.get_coordinates(lines, return_index=True)
        same = line[1:] == line[:-1]
        edges = np.column_stack([coords[:-1][same], coords[1:][same]]).reshape(-1, 4)
        count = np.bincount(owner[line[1:][same]], minlength=len(geoms)) if len(owner) else (
            np.zeros(len(geoms), dtype=np.int64))
        edge_start = np.concatenate([[0], np.cumsum(count)]).astype(np.int64)
        return cls(geoms=geoms, cx=cx, cy=cy, r=r, lo=lo, hi=hi,
                   strict=np.full(len(geoms), strict, dtype=bool), edges=edges,
                   edge_start=edge_start)

    def __add__(self, other: _Obstacles) -> _Obstacles:
        """Both kinds in one set of arrays: ``other``'s indices follow ours."""
        fields = ("geoms", "cx", "cy", "r", "lo", "hi", "strict", "edges")
        joined = {f: np.concatenate([getattr(self, f), getattr(other, f)]) for f in fields}
        return _Obstacles(**joined, edge_start=np.concatenate(
            [self.edge_start[:-1], other.edge_start + len(self.edges)]))


@dataclass(frozen=True, slots=True)
class _Segments:
    """A chunk of candidate segments as arrays (indices into the building arrays)."""

    a: IntArray
    b: IntArray
    ax: FloatArray
    ay: FloatArray
    dx: FloatArray
    dy: FloatArray
    length: FloatArray  # xy length
    za: FloatArray
    zb: FloatArray
    width_m: float


@dataclass(frozen=True, slots=True)
class _Pieces:
    """Pieces [s0, s1] of some segments, with their corridor pieces and height ranges."""

    seg: IntArray  # position of each piece's segment in ``_Segments``
    s0: FloatArray
    s1: FloatArray
    zlo: FloatArray
    zhi: FloatArray
    geoms: GeomArray


def build_network(
    city: CityMap,
    *,
    width_m: float,
    clearance_m: float = 0.0,
    max_range_m: float | None = None,
    chunk_pairs: int = 100_000,
    piece_m: float = 400.0,
    shadow_m: float = _NEAR_M,
) -> nx.Graph:
    """The skyway network of ``city`` for a drone ``width_m`` wide (design.md section 1).

    Nodes are building ids with ``x, y, z, name, pad, mission_pad, building``; edges carry
    ``length`` (3D metres, the weight) and ``length_xy``. Graph attributes: ``name``, ``origin``,
    ``width_m``, ``clearance_m``, ``max_range_m``, ``no_fly``, ``candidate_pairs`` (pairs within
    range that were tested) and ``build_s`` (seconds this construction took).

    Tuning knobs that do not change the result: ``chunk_pairs`` bounds memory, ``piece_m`` is
    the length of the corridor pieces tested per round, ``shadow_m`` how far from a lower roof
    the first pass looks for shadowing buildings.
    """
    t0 = time.perf_counter()
    _check_options(width_m=width_m, clearance_m=clearance_m, max_range_m=max_range_m,
                   chunk_pairs=chunk_pairs, piece_m=piece_m, shadow_m=shadow_m)
    # Millions of short-lived, acyclic shapely objects and edge dicts: the cyclic garbage
    # collector would rescan the whole heap again and again for nothing.
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        G = _build(city, width_m=width_m, clearance_m=clearance_m, max_range_m=max_range_m,
                   chunk_pairs=chunk_pairs, piece_m=piece_m, shadow_m=shadow_m)
    finally:
        if was_enabled:
            gc.enable()
    G.graph["build_s"] = time.perf_counter() - t0
    return G


def without_chargers(G: nx.Graph) -> nx.Graph:
    """A copy of ``G`` on which no pad charges: the network as a vehicle that cannot charge on
    a pad sees it (a Tello that needs a battery swap, SITL that cannot reset its estimate).

    Landing, waiting and busy windows stay as they are; only ``pad.charger`` turns False, so
    every planner back-end (they all honour ``charger``) plans without charging stops.
    """
    H = G.copy()
    for _, data in H.nodes(data=True):
        pad: Pad = data.get("pad") or Pad()
        data["pad"] = dataclasses.replace(pad, charger=False)
    H.graph["charging"] = False
    return H


def _build(
    city: CityMap,
    *,
    width_m: float,
    clearance_m: float,
    max_range_m: float | None,
    chunk_pairs: int,
    piece_m: float,
    shadow_m: float,
) -> nx.Graph:
    """``build_network`` without the timing and the option checks."""
    buildings = city.buildings
    footprints = np.array([b.footprint for b in buildings], dtype=object)
    heights = np.array([b.height for b in buildings], dtype=np.float64)
    min_heights = np.array([b.min_height for b in buildings], dtype=np.float64)
    xy = (shapely.get_coordinates(shapely.point_on_surface(footprints)) if len(buildings)
          else np.empty((0, 2)))

    G = nx.Graph(name=city.name, origin=tuple(city.origin), width_m=float(width_m),
                 clearance_m=float(clearance_m),
                 max_range_m=None if max_range_m is None else float(max_range_m),
                 no_fly=tuple(city.no_fly))
    for n, bld in enumerate(buildings):
        G.add_node(bld.id, x=float(xy[n, 0]), y=float(xy[n, 1]), z=float(bld.height),
                   name=bld.name, pad=bld.pad, mission_pad=bld.mission_pad, building=bld.id)

    pa, pb = candidate_pairs(xy, heights, max_range_m=max_range_m)
    G.graph["candidate_pairs"] = len(pa)
    if not len(pa):
        return G

    # Buildings as obstacles: the open band (min_height - c, height + c); one standing on the
    # ground has no lower limit, so no clearance ever lets a line pass under it.
    lo = np.where(min_heights > 0.0, min_heights - clearance_m, -np.inf)
    houses = _Obstacles.of(footprints, lo, heights + clearance_m, strict=True)
    tiers = _HeightTiers(houses)
    zones = _Obstacles.of(
        np.array([z.polygon for z in city.no_fly], dtype=object),
        np.array([z.floor for z in city.no_fly], dtype=np.float64),
        np.array([z.ceiling for z in city.no_fly], dtype=np.float64),
        strict=False,
    )
    zone_tree = STRtree(zones.geoms) if len(zones.geoms) else None
    all_zones = np.arange(len(zones.geoms), dtype=np.int64)
    # One index space for the exact pass: buildings first, then zones.
    obstacles = houses + zones
    zone_members = len(buildings) + all_zones

    # For the geometry-free first pass: building shadows, and discs inside the zones.
    near = _near_taller(xy, heights, houses.hi, footprints, pa, pb, near_m=shadow_m)
    zone_pts = shapely.point_on_surface(zones.geoms)
    zone_xy = shapely.get_coordinates(zone_pts).reshape(-1, 2)
    zone_r = shapely.distance(zone_pts, shapely.boundary(zones.geoms))

    names = np.array([b.id for b in buildings], dtype=object)
    for start in range(0, len(pa), chunk_pairs):
        seg = _segments(pa[start:start + chunk_pairs], pb[start:start + chunk_pairs], xy,
                        heights, width_m)
        # A cheap exact first pass without geometry: the shadows of the taller convex buildings
        # near each segment's lower roof (``_shadowed``), and discs inside the no-fly zones.
        blocked = _shadowed(seg, near, houses)
        if len(zones.geoms):
            open_ = np.flatnonzero(~blocked)  # only what the shadows left open
            sub = _Segments(a=seg.a[open_], b=seg.b[open_], ax=seg.ax[open_], ay=seg.ay[open_],
                            dx=seg.dx[open_], dy=seg.dy[open_], length=seg.length[open_],
                            za=seg.za[open_], zb=seg.zb[open_], width_m=seg.width_m)
            for k in range(len(zones.geoms)):
                wit = _witnessed(sub, float(zone_xy[k, 0]), float(zone_xy[k, 1]),
                                 float(zone_r[k]), float(zones.lo[k]), float(zones.hi[k]),
                                 strict=False)
                blocked[open_[wit]] = True
        n_pieces = np.maximum(1, np.ceil(seg.length / piece_m)).astype(np.int64)
        # Rounds walk each corridor up from its lower end, one piece per round: most blockers
        # stand near the lower roof, and a blocked segment drops out of later rounds.
        for rnd in range(int(n_pieces.max())):
            alive = np.flatnonzero(~blocked & (n_pieces > rnd))
            if not len(alive):
                break
            pcs = _pieces(seg, alive, rnd / n_pieces[alive], (rnd + 1) / n_pieces[alive])
            queries = tiers.split(pcs.zlo)
            if zone_tree is not None:
                queries.append((zone_members, zone_tree, np.arange(len(alive))))
            blocked[alive[_piece_hits(seg, pcs, queries, obstacles)]] = True
        keep = np.flatnonzero(~blocked)
        lxy = seg.length[keep]
        _add_edges(G, names[seg.a[keep]].tolist(), names[seg.b[keep]].tolist(),
                   np.hypot(lxy, seg.zb[keep] - seg.za[keep]).tolist(), lxy.tolist())
    return G


def _add_edges(G: nx.Graph, u: list[str], v: list[str], length: list[float],
               length_xy: list[float]) -> None:
    """Add new edges u-v between existing nodes, as ``G.add_edges_from`` would, only faster.

    ``add_edges_from`` costs a few microseconds per edge (type checks, node checks, two dict
    updates); tens of thousands of edges made that a quarter of the build. Writing the shared
    edge dict into networkx's adjacency (a dict of dicts of edge dicts) both ways gives the
    same graph, with the same iteration order. Only valid for node pairs not yet joined, which
    candidate pairs (each once, i < j) are.
    """
    adj = G._adj
    for a, b, l3, l2 in zip(u, v, length, length_xy, strict=True):
        adj[a][b] = adj[b][a] = {"length": l3, "length_xy": l2}
    cache = getattr(G, "__networkx_cache__", None)  # networkx >= 3.3 caches some results
    if cache:
        cache.clear()


def candidate_pairs(
    xy: FloatArray, z: FloatArray, *, max_range_m: float | None
) -> tuple[IntArray, IntArray]:
    """Index pairs ``i < j`` of roof points whose 3D distance is within ``max_range_m``.

    Without a range every pair is a candidate. Pairs come sorted by (i, j) so that the network's
    edge order is deterministic.
    """
    n = len(xy)
    if max_range_m is None:
        i, j = np.triu_indices(n, k=1)
        return i.astype(np.int64), j.astype(np.int64)
    # A k-d tree over the 3D roof points finds the pairs within range directly; its radius is
    # rounded outwards and the exact 3D distance below decides, so the set does not depend on
    # the tree's own rounding.
    found = cKDTree(np.column_stack([xy, z])).query_pairs(
        max_range_m * (1 + 1e-9) + 1e-9, output_type="ndarray")
    i, j = found[:, 0].astype(np.int64), found[:, 1].astype(np.int64)
    i, j = np.minimum(i, j), np.maximum(i, j)
    d3 = np.sqrt(np.sum((xy[j] - xy[i]) ** 2, axis=1) + (z[j] - z[i]) ** 2)
    ok = d3 <= max_range_m
    i, j = i[ok], j[ok]
    order = np.argsort(i * n + j)
    return i[order].astype(np.int64), j[order].astype(np.int64)


@dataclass(frozen=True, slots=True)
class _Near:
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


def _near_taller(xy: FloatArray, z: FloatArray, tops: FloatArray, footprints: GeomArray,
                 pa: IntArray, pb: IntArray, *, near_m: float) -> _Near:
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
    return _Near(start=start, count=count, source=i, index=j, theta=theta, ang_lo=ang_lo,
                 ang_hi=ang_hi, dmax=dmax)


def _shadowed(seg: _Segments, near: _Near, houses: _Obstacles) -> BoolArray:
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


def _witnessed(
    seg: _Segments,
    wx: float,
    wy: float,
    wr: float,
    lo: float,
    hi: float,
    *,
    strict: bool,
) -> BoolArray:
    """Per segment: does it surely meet the obstacle holding the disc (wx, wy, wr)?

    The disc lies inside the obstacle. When its centre projects at s in [0, 1] and lies within
    w/2 + wr of the centre line, the point of the disc straight across from the line is inside
    both the corridor and the obstacle, at flight height z(s); if z(s) is inside the band
    [lo, hi], that point is a witness that the segment is blocked. Margins make the test err
    towards "not sure" (the exact test then decides). One disc against every segment at once:
    whole-array arithmetic, no gathers.
    """
    length = seg.length
    ok = length > _DEGENERATE_XY_M
    safe = np.where(ok, length, 1.0)
    rx, ry = wx - seg.ax, wy - seg.ay
    s = (rx * seg.dx + ry * seg.dy) / (safe * safe)
    across = np.abs(rx * seg.dy - ry * seg.dx) / safe
    z = seg.za + (seg.zb - seg.za) * s
    eps = 1e-7
    ok &= (s >= 0.0) & (s <= 1.0) & (across <= seg.width_m / 2 + wr * (1 - 1e-9) - eps)
    if strict:
        ok &= (z > lo + eps) & (z < hi - eps)
    else:
        ok &= (z >= lo + eps) & (z <= hi - eps)
    return np.asarray(ok)


def _check_options(
    *, width_m: float, clearance_m: float, max_range_m: float | None, chunk_pairs: int,
    piece_m: float, shadow_m: float,
) -> None:
    """Reject option values that make no sense, naming the option."""
    if not (math.isfinite(width_m) and width_m >= 0):
        msg = f"network option width_m must be a finite number >= 0, got {width_m}"
        raise MapError(msg)
    if not (math.isfinite(clearance_m) and clearance_m >= 0):
        msg = f"network option clearance_m must be a finite number >= 0, got {clearance_m}"
        raise MapError(msg)
    if max_range_m is not None and not max_range_m > 0:
        msg = f"network option max_range_m must be > 0, got {max_range_m}"
        raise MapError(msg)
    if chunk_pairs < 1:
        msg = f"network option chunk_pairs must be >= 1, got {chunk_pairs}"
        raise MapError(msg)
    if not (math.isfinite(piece_m) and piece_m > 0):
        msg = f"network option piece_m must be a finite number > 0, got {piece_m}"
        raise MapError(msg)
    if not (math.isfinite(shadow_m) and shadow_m >= 0):
        msg = f"network option shadow_m must be a finite number >= 0, got {shadow_m}"
        raise MapError(msg)


def _segments(a: IntArray, b: IntArray, xy: FloatArray, z: FloatArray, width_m: float) -> _Segments:
    """Arrays describing the segments a-b."""
    ax, ay = xy[a, 0], xy[a, 1]
    dx, dy = xy[b, 0] - ax, xy[b, 1] - ay
    return _Segments(a=a, b=b, ax=ax, ay=ay, dx=dx, dy=dy, length=np.hypot(dx, dy), za=z[a],
                     zb=z[b], width_m=width_m)


def _pieces(seg: _Segments, idx: IntArray, u0: FloatArray, u1: FloatArray) -> _Pieces:
    """The corridor pieces of segments ``idx`` between fractions u0 and u1 from the LOWER end.

    A piece of the corridor (the xy segment buffered by w/2 with flat caps) is the w-wide
    rectangle over [s0, s1]; the pieces of a segment tile its corridor exactly, sharing corners.
    """
    za, zb = seg.za[idx], seg.zb[idx]
    up = za <= zb
    s0 = np.where(up, u0, 1.0 - u1)
    s1 = np.where(up, u1, 1.0 - u0)
    ax, ay, dx, dy = seg.ax[idx], seg.ay[idx], seg.dx[idx], seg.dy[idx]
    x0, y0, x1, y1 = ax + dx * s0, ay + dy * s0, ax + dx * s1, ay + dy * s1
    length = seg.length[idx]
    degenerate = length <= _DEGENERATE_XY_M
    half = seg.width_m / 2
    if half > 0:
        safe = np.where(degenerate, 1.0, length)
        ux, uy = -dy / safe * half, dx / safe * half
        k = len(idx)
        ring = np.empty((k, 5, 2))
        ring[:, 0, 0], ring[:, 0, 1] = x0 + ux, y0 + uy
        ring[:, 1, 0], ring[:, 1, 1] = x1 + ux, y1 + uy
        ring[:, 2, 0], ring[:, 2, 1] = x1 - ux, y1 - uy
        ring[:, 3, 0], ring[:, 3, 1] = x0 - ux, y0 - uy
        ring[:, 4] = ring[:, 0]
        step = np.arange(k + 1, dtype=np.int64)
        geoms = shapely.from_ragged_array(shapely.GeometryType.POLYGON, ring.reshape(-1, 2),
                                          (step * 5, step))
        if degenerate.any():
            # Roofs at the same xy: the drone climbs straight up; its corridor is its disc.
            geoms[degenerate] = shapely.buffer(shapely.points(ax[degenerate], ay[degenerate]),
                                               half)
    else:
        geoms = shapely.linestrings(np.stack([np.stack([x0, y0], axis=1),
                                              np.stack([x1, y1], axis=1)], axis=1))
        if degenerate.any():
            geoms[degenerate] = shapely.points(ax[degenerate], ay[degenerate])
    z0, z1 = za + (zb - za) * s0, za + (zb - za) * s1
    return _Pieces(seg=idx, s0=s0, s1=s1, zlo=np.minimum(z0, z1), zhi=np.maximum(z0, z1),
                   geoms=geoms)


def _take(p: _Pieces, sel: IntArray) -> _Pieces:
    """The pieces at positions ``sel``."""
    return _Pieces(seg=p.seg[sel], s0=p.s0[sel], s1=p.s1[sel], zlo=p.zlo[sel], zhi=p.zhi[sel],
                   geoms=p.geoms[sel])


class _HeightTiers:
    """STRtrees over the buildings tall enough to block pieces whose lower end is high.

    Tier k holds the buildings whose top (height + c) exceeds threshold t_k; a piece whose lowest
    point is at zlo >= t_k queries tier k, since no building with top <= zlo can block it.
    """

    def __init__(self, houses: _Obstacles) -> None:
        tops = houses.hi
        qs: FloatArray = np.quantile(tops, np.linspace(0.0, 1.0, _HEIGHT_TIERS + 1)[1:-1])
        self.thresholds = np.concatenate([[-np.inf], np.unique(qs)])
        self.houses = houses
        self._trees: dict[int, tuple[IntArray, STRtree]] = {}

    def _tier(self, k: int) -> tuple[IntArray, STRtree]:
        if k not in self._trees:
            members = np.flatnonzero(self.houses.hi > self.thresholds[k]).astype(np.int64)
            self._trees[k] = (members, STRtree(self.houses.geoms[members]))
        return self._trees[k]

    def split(self, zlo: FloatArray) -> list[tuple[IntArray, STRtree, IntArray]]:
        """Per tier used: (member building indices, its tree, positions in ``zlo`` that use it)."""
        tier = np.searchsorted(self.thresholds, zlo, side="right") - 1
        out = []
        for k in np.unique(tier).tolist():
            members, tree = self._tier(k)
            if len(members):
                out.append((members, tree, np.flatnonzero(tier == k)))
        return out


def _overlaps(zl: FloatArray, zh: FloatArray, lo: FloatArray, hi: FloatArray,
              strict: BoolArray) -> BoolArray:
    """Does the height range [zl, zh] meet the band (lo, hi) (strict) or [lo, hi] (not)?"""
    return np.where(strict, (zl < hi) & (zh > lo), (zl <= hi) & (zh >= lo))


def _piece_hits(
    seg: _Segments,
    pcs: _Pieces,
    queries: list[tuple[IntArray, STRtree, IntArray]],
    obs: _Obstacles,
) -> BoolArray:
    """Which corridor pieces an obstacle blocks (the LoS rule, exactly).

    ``queries`` are (obstacle indices of the tree's items, tree, pieces to query it with).
    Candidates come from the trees' bounding boxes; cheap conservative bounds (the obstacle's
    bounding disc projected onto the segment gives a superset of the s it can cover) drop most
    of them. An obstacle whose band holds the flight line over that whole superset blocks as
    soon as it meets the piece (one prepared ``intersects``); the rest get the exact
    intersection and projection. Each step runs once over all candidates.
    """
    out = np.zeros(len(pcs.seg), dtype=bool)
    found = []
    for members, tree, sel in queries:
        q_loc, q_ob = tree.query(pcs.geoms[sel])
        found.append((sel[q_loc], members[q_ob]))
    if not found:
        return out
    q_pc = np.concatenate([f[0] for f in found])
    ob = np.concatenate([f[1] for f in found])
    si = pcs.seg[q_pc]
    # Most bounding-box hits of a long diagonal piece are far from its centre line: drop them
    # first, on the fewest gathers (the obstacle's bounding disc against the corridor).
    length = seg.length[si]
    degenerate = length <= _DEGENERATE_XY_M
    safe = np.where(degenerate, 1.0, length)
    rx, ry = obs.cx[ob] - seg.ax[si], obs.cy[ob] - seg.ay[si]
    dx, dy = seg.dx[si], seg.dy[si]
    across = np.abs(rx * dy - ry * dx) / safe
    if degenerate.any():
        across[degenerate] = np.hypot(rx[degenerate], ry[degenerate])
    reach = obs.r[ob] * (1 + 1e-9) + 1e-9  # bounding disc radius, rounded outwards
    idx = np.flatnonzero(across <= reach + seg.width_m / 2)
    q_pc, ob, si = q_pc[idx], ob[idx], si[idx]
    length, degenerate, safe = length[idx], degenerate[idx], safe[idx]
    rx, ry, dx, dy, reach = rx[idx], ry[idx], dx[idx], dy[idx], reach[idx]
    strict = obs.strict[ob]
    ok = _overlaps(pcs.zlo[q_pc], pcs.zhi[q_pc], obs.lo[ob], obs.hi[ob], strict)
    ok &= (ob != seg.a[si]) & (ob != seg.b[si])  # a roof's own building never blocks it
    idx = np.flatnonzero(ok)
    q_pc, ob, si, strict = q_pc[idx], ob[idx], si[idx], strict[idx]
    length, degenerate, safe = length[idx], degenerate[idx], safe[idx]
    rx, ry, dx, dy, reach = rx[idx], ry[idx], dx[idx], dy[idx], reach[idx]

    along = (rx * dx + ry * dy) / safe
    s_lo = np.where(degenerate, 0.0, np.maximum(pcs.s0[q_pc], (along - reach) / safe))
    s_hi = np.where(degenerate, 1.0, np.minimum(pcs.s1[q_pc], (along + reach) / safe))
    za, dz = seg.za[si], seg.zb[si] - seg.za[si]
    z1, z2 = za + dz * s_lo, za + dz * s_hi
    zl, zh = np.minimum(z1, z2), np.maximum(z1, z2)
    lo, hi = obs.lo[ob], obs.hi[ob]
    keep = (s_lo <= s_hi) & _overlaps(zl, zh, lo, hi, strict)
    holds = np.where(strict, (lo < zl) & (hi > zh), (lo <= zl) & (hi >= zh))
    sure = np.flatnonzero(keep & holds)
    if len(sure):
        out[q_pc[sure[_meets(seg, pcs, q_pc[sure], ob[sure], obs, band=False)[0]]]] = True
    rest = np.flatnonzero(keep & ~holds)
    rest = rest[~out[q_pc[rest]]]
    if len(rest):
        meets, inside = _meets(seg, pcs, q_pc[rest], ob[rest], obs)
        out[q_pc[rest[inside]]] = True
        rest = rest[meets & ~inside]
        rest = rest[~out[q_pc[rest]]]
        # Tighter bounds: the obstacle's vertices project onto the segment over a range that
        # holds every s where it meets the piece.
        v_lo, v_hi = _vertex_range(seg, si[rest], obs.geoms[ob[rest]])
        v_lo = np.maximum(v_lo, pcs.s0[q_pc[rest]])
        v_hi = np.minimum(v_hi, pcs.s1[q_pc[rest]])
        z1, z2 = za[rest] + dz[rest] * v_lo, za[rest] + dz[rest] * v_hi
        zl, zh = np.minimum(z1, z2), np.maximum(z1, z2)
        lo_r, hi_r, st_r = lo[rest], hi[rest], strict[rest]
        flat = degenerate[rest]
        holds = ~flat & np.where(st_r, (lo_r < zl) & (hi_r > zh), (lo_r <= zl) & (hi_r >= zh))
        out[q_pc[rest[holds]]] = True
        rest = rest[~holds & (flat | _overlaps(zl, zh, lo_r, hi_r, st_r))]
        rest = rest[~out[q_pc[rest]]]
        hit = _exact_hits(seg, _take(pcs, q_pc[rest]), obs.geoms[ob[rest]], lo[rest], hi[rest],
                          strict[rest])
        out[q_pc[rest[hit]]] = True
    return out


def _meets(seg: _Segments, pcs: _Pieces, q_pc: IntArray, ob: IntArray, obs: _Obstacles, *,
           band: bool = True) -> tuple[BoolArray, BoolArray]:
    """Per (piece ``q_pc``, obstacle ``ob``): do they meet, and does the line surely enter the band?

    Most meetings have a cheap witness: the piece's centre line (inside the piece) properly
    crosses one of the obstacle's boundary edges, which takes a few orientation tests per edge
    in numpy. Most misses have one too: every vertex lies beyond one side of the piece. Each
    certificate counts only when it clears a margin, so it is never a rounding artefact; the
    pairs with neither go to a prepared ``intersects``, which decides them exactly.

    The second array marks pairs where a crossing point (in both the obstacle and the piece)
    has its flight height inside the obstacle's band by a margin: such a pair blocks under the
    exact rule, whatever the rest of the intersection looks like (all False unless ``band``).
    """
    out = np.zeros(len(q_pc), dtype=bool)
    inside = np.zeros(len(q_pc), dtype=bool)
    if not len(q_pc):
        return out, inside
    si = pcs.seg[q_pc]
    s0, s1 = pcs.s0[q_pc], pcs.s1[q_pc]
    ax, ay, dx, dy = seg.ax[si], seg.ay[si], seg.dx[si], seg.dy[si]
    start = obs.edge_start[ob]
    cnt = obs.edge_start[ob + 1] - start
    cnt[seg.length[si] <= _DEGENERATE_XY_M] = 0  # a vertical segment has no centre line
    row = np.repeat(np.arange(len(q_pc)), cnt)
    e = obs.edges[np.repeat(start - np.cumsum(cnt) + cnt, cnt) + np.arange(int(cnt.sum()))]
    px, py = (ax + dx * s0)[row], (ay + dy * s0)[row]
    ux, uy = (dx * (s1 - s0))[row], (dy * (s1 - s0))[row]  # centre line: p + t u, t in [0, 1]
    vx, vy = e[:, 2] - e[:, 0], e[:, 3] - e[:, 1]  # edge: q + t v
    qx, qy = e[:, 0] - px, e[:, 1] - py  # q relative to p
    o1 = ux * qy - uy * qx  # side of q0 from the centre line
    o2 = ux * (qy + vy) - uy * (qx + vx)  # side of q1
    o3 = vx * qy - vy * qx  # side of p from the edge (sign flipped: p - q = -q)
    o4 = vx * (qy - uy) - vy * (qx - ux)  # side of p + u from the edge (flipped)
    ulen2 = ux * ux + uy * uy
    tol2 = 1e-14 * ulen2 * (vx * vx + vy * vy)  # |o| > 1e-7 |u| |v|, squared
    cross = ((o1 * o2 < 0) & (o3 * o4 < 0) & (o1 * o1 > tol2) & (o2 * o2 > tol2)
             & (o3 * o3 > tol2) & (o4 * o4 > tol2))
    out[row[cross]] = True
    if band and cross.any():
        r = row[cross]
        t_c = o3[cross] / (o3[cross] - o4[cross])  # where the centre line crosses the edge
        sc = s0[r] + (s1[r] - s0[r]) * t_c
        z_c = seg.za[si[r]] + (seg.zb[si[r]] - seg.za[si[r]]) * sc
        m_z = 1e-6 * (1.0 + np.abs(z_c))
        inside[r[(obs.lo[ob[r]] < z_c - m_z) & (obs.hi[ob[r]] > z_c + m_z)]] = True
    # And most non-meetings have one too: all the obstacle's vertices (the edges' starts) lie
    # strictly beyond one side of the piece, a convex rectangle, so the obstacle misses it.
    missed = np.zeros(len(q_pc), dtype=bool)
    if len(row):
        t = (qx * ux + qy * uy) / ulen2  # fraction along the piece
        c = o1 / np.sqrt(ulen2)  # metres across it
        first = np.flatnonzero(np.r_[True, row[1:] != row[:-1]])
        grp = row[first]
        t_lo, t_hi = np.minimum.reduceat(t, first), np.maximum.reduceat(t, first)
        c_lo, c_hi = np.minimum.reduceat(c, first), np.maximum.reduceat(c, first)
        m_t, m_c = 1e-9, seg.width_m / 2 + 1e-7 * (1.0 + seg.width_m)
        missed[grp] = (t_hi < -m_t) | (t_lo > 1 + m_t) | (c_hi < -m_c) | (c_lo > m_c)
    rest = np.flatnonzero(~out & ~missed)
    if len(rest):
        out[rest] = shapely.intersects(obs.geoms[ob[rest]], pcs.geoms[q_pc[rest]])
    return out, inside


def _vertex_range(seg: _Segments, si: IntArray, geoms: GeomArray) -> tuple[FloatArray, FloatArray]:
    """Per row: the range of s over which the vertices of ``geoms[row]`` project on its segment."""
    coords, row = shapely.get_coordinates(geoms, return_index=True)
    lo = np.full(len(si), np.inf)
    hi = np.full(len(si), -np.inf)
    if not len(coords):
        return lo, hi
    sr = si[row]
    length = seg.length[sr]
    l2 = np.where(length > _DEGENERATE_XY_M, length * length, 1.0)
    s = ((coords[:, 0] - seg.ax[sr]) * seg.dx[sr] + (coords[:, 1] - seg.ay[sr]) * seg.dy[sr]) / l2
    starts = np.flatnonzero(np.r_[True, row[1:] != row[:-1]])
    grp = row[starts]
    lo[grp] = np.minimum.reduceat(s, starts)
    hi[grp] = np.maximum.reduceat(s, starts)
    return lo, hi


def _exact_hits(
    seg: _Segments,
    pcs: _Pieces,
    geoms: GeomArray,
    lo: FloatArray,
    hi: FloatArray,
    strict: BoolArray,
) -> BoolArray:
    """Per (piece, obstacle) pair: does the flight line enter the band where they meet?

    Intersects each piece with its obstacle, splits the intersection into connected parts,
    projects each part's vertices onto the segment to get [s_min, s_max] (clamped to the piece)
    and compares the heights z(s_min), z(s_max) with the band.

    When only the band's top matters (its floor is below the whole piece), the intersection is
    done in the piece's own frame, where the piece is the square [0, 1] x [-1, 1], by the fast
    rectangle clip; there a vertex's x is directly its fraction along the piece.
    """
    result = np.zeros(len(pcs.seg), dtype=bool)
    rest = np.arange(len(pcs.seg))
    if seg.width_m > 0:
        floor_below = np.where(strict, lo < pcs.zlo, lo <= pcs.zlo)
        quick = np.flatnonzero(floor_below & (seg.length[pcs.seg] > _DEGENERATE_XY_M))
        done = _clipped_hits(seg, _take(pcs, quick), geoms[quick], hi[quick], strict[quick])
        result[quick] = done == 1
        rest = np.flatnonzero(np.isin(rest, quick[done >= 0], invert=True))
    if not len(rest):
        return result
    sub = _take(pcs, rest)
    inter = shapely.intersection(sub.geoms, geoms[rest])
    parts, part_hit = shapely.get_parts(inter, return_index=True)
    coords, coord_part = shapely.get_coordinates(parts, return_index=True)
    if not len(coords):
        return result
    hit = part_hit[coord_part]
    si = sub.seg[hit]
    length = seg.length[si]
    vertical = length <= _DEGENERATE_XY_M
    l2 = np.where(vertical, 1.0, length * length)
    proj = ((coords[:, 0] - seg.ax[si]) * seg.dx[si] + (coords[:, 1] - seg.ay[si]) * seg.dy[si])
    s = np.clip(proj / l2, sub.s0[hit], sub.s1[hit])
    starts = np.flatnonzero(np.r_[True, coord_part[1:] != coord_part[:-1]])
    s_min = np.minimum.reduceat(s, starts)
    s_max = np.maximum.reduceat(s, starts)
    grp = hit[starts]
    # A vertical segment covers all of its heights at its one xy point.
    s_min = np.where(vertical[starts], 0.0, s_min)
    s_max = np.where(vertical[starts], 1.0, s_max)
    gs = sub.seg[grp]
    za, dz = seg.za[gs], seg.zb[gs] - seg.za[gs]
    z1, z2 = za + dz * s_min, za + dz * s_max
    r = rest[grp]
    meets = _overlaps(np.minimum(z1, z2), np.maximum(z1, z2), lo[r], hi[r], strict[r])
    result[r[meets]] = True
    return result


def _clipped_hits(
    seg: _Segments, pcs: _Pieces, geoms: GeomArray, hi: FloatArray, strict: BoolArray
) -> IntArray:
    """Per pair: 1 blocked, 0 clear, -1 undecided (the clip came out empty: a mere touch).

    Moves each obstacle into its piece's frame (x along the piece scaled to [0, 1], y across
    it scaled to [-1, 1]) and clips it to that square; the lowest flight height over the clip
    is at its smallest or largest x, compared with the band's top.
    """
    out = np.full(len(pcs.seg), -1, dtype=np.int64)
    if not len(pcs.seg):
        return out
    _, row = shapely.get_coordinates(geoms, return_index=True)
    si = pcs.seg
    length = seg.length[si]
    ux, uy = seg.dx[si] / length, seg.dy[si] / length
    ox, oy = seg.ax[si] + seg.dx[si] * pcs.s0, seg.ay[si] + seg.dy[si] * pcs.s0
    sx = 1.0 / (length * (pcs.s1 - pcs.s0))
    sy = 2.0 / seg.width_m

    def to_piece(xy: FloatArray) -> FloatArray:
        rx, ry = xy[:, 0] - ox[row], xy[:, 1] - oy[row]
        return np.column_stack([(rx * ux[row] + ry * uy[row]) * sx[row],
                                (ry * ux[row] - rx * uy[row]) * sy])

    local = shapely.transform(geoms, to_piece)
    clipped = shapely.clip_by_rect(local, 0.0, -1.0, 1.0, 1.0)
    coords, crow = shapely.get_coordinates(clipped, return_index=True)
    if not len(coords):
        return out
    starts = np.flatnonzero(np.r_[True, crow[1:] != crow[:-1]])
    grp = crow[starts]
    x = np.clip(coords[:, 0], 0.0, 1.0)
    f_min, f_max = np.minimum.reduceat(x, starts), np.maximum.reduceat(x, starts)
    s0, s1 = pcs.s0[grp], pcs.s1[grp]
    gs = si[grp]
    za, dz = seg.za[gs], seg.zb[gs] - seg.za[gs]
    z1 = za + dz * (s0 + (s1 - s0) * f_min)
    z2 = za + dz * (s0 + (s1 - s0) * f_max)
    zl = np.minimum(z1, z2)
    out[grp] = np.where(np.where(strict[grp], hi[grp] > zl, hi[grp] >= zl), 1, 0)
    return out
