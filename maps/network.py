"""The line-of-sight skyway network over a city's rooftops (docs/maps.md).

A node is a building's rooftop: x, y = ``point_on_surface`` of its footprint, z = its height
(``maps.roofs``: a roof that another building covers stands on its uncovered part, or is no node;
an ``obstacle_only`` building, such as one with an estimated height, is no node). Every building
is an obstacle, node or not. Two rooftops a, b are joined when the straight 3D segment between
them is flyable by a drone of width ``w`` with vertical clearance ``c``:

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

Where the time goes (``bench/network.py`` measures it): the corridor-piece pass (tree queries,
bounds, certificates) about half, the shadow pass a quarter, the rest candidate pairs, piece
geometry and the graph. The array passes live in ``maps.los`` and ``maps.shadow``.

Every shortcut is conservative (it settles only what the exact rule would), so the result is
the exact rule's; ``tests/test_network_property.py`` and ``bench/network.py`` check that.
"""

from __future__ import annotations

import gc
import math
import time

import networkx as nx
import numpy as np
import shapely
from shapely import STRtree

from maps.los import (
    FloatArray,
    HeightTiers,
    IntArray,
    Obstacles,
    Segments,
    piece_hits,
    pieces_of,
    segments_of,
    witnessed,
)
from maps.model import FLIGHT_DEFAULTS, CityMap, MapError
from maps.pads import without_chargers
from maps.roofs import roofs_of
from maps.shadow import near_taller, shadowed

__all__ = ["build_network", "candidate_pairs", "without_chargers"]

# The first pass looks for shadows of the taller buildings this close (roof to roof) to the
# lower roof: a tuning knob, it does not change the result.
_NEAR_M = 220.0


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
    """The skyway network of ``city`` for a drone ``width_m`` wide (docs/maps.md).

    Nodes are building ids with ``x, y, z, name, pad, mission_pad, building``; edges carry
    ``length`` (3D metres, the weight) and ``length_xy``. Graph attributes: ``name``, ``origin``,
    ``width_m``, ``clearance_m``, ``max_range_m``, ``no_fly``, the map's ``FLIGHT_DEFAULTS``
    that it sets, ``candidate_pairs`` (pairs within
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
    roofs = roofs_of(city)
    xy = roofs.xy
    nodes = np.flatnonzero(roofs.node).astype(np.int64)

    G = nx.Graph(name=city.name, origin=tuple(city.origin), width_m=float(width_m),
                 clearance_m=float(clearance_m),
                 max_range_m=None if max_range_m is None else float(max_range_m),
                 no_fly=tuple(city.no_fly))
    for key in FLIGHT_DEFAULTS:
        if getattr(city, key) is not None:
            G.graph[key] = float(getattr(city, key))
    for n in nodes.tolist():
        bld = buildings[n]
        G.add_node(bld.id, x=float(xy[n, 0]), y=float(xy[n, 1]), z=float(bld.height),
                   name=bld.name, pad=bld.pad, mission_pad=bld.mission_pad, building=bld.id)

    # Pairs of nodes, as indices into the buildings (every building is an obstacle).
    pa, pb = candidate_pairs(xy[nodes], heights[nodes], max_range_m=max_range_m)
    pa, pb = nodes[pa], nodes[pb]
    G.graph["candidate_pairs"] = len(pa)
    if not len(pa):
        return G

    # Buildings as obstacles: the open band (min_height - c, height + c); one standing on the
    # ground has no lower limit, so no clearance ever lets a line pass under it.
    lo = np.where(min_heights > 0.0, min_heights - clearance_m, -np.inf)
    houses = Obstacles.of(footprints, lo, heights + clearance_m, strict=True)
    tiers = HeightTiers(houses)
    zones = Obstacles.of(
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
    near = near_taller(xy, heights, houses.hi, footprints, pa, pb, near_m=shadow_m)
    zone_pts = shapely.point_on_surface(zones.geoms)
    zone_xy = shapely.get_coordinates(zone_pts).reshape(-1, 2)
    zone_r = shapely.distance(zone_pts, shapely.boundary(zones.geoms))

    names = np.array([b.id for b in buildings], dtype=object)
    for start in range(0, len(pa), chunk_pairs):
        seg = segments_of(pa[start:start + chunk_pairs], pb[start:start + chunk_pairs], xy,
                        heights, width_m)
        # A cheap exact first pass without geometry: the shadows of the taller convex buildings
        # near each segment's lower roof (``shadowed``), and discs inside the no-fly zones.
        blocked = shadowed(seg, near, houses)
        if len(zones.geoms):
            open_ = np.flatnonzero(~blocked)  # only what the shadows left open
            sub = Segments(a=seg.a[open_], b=seg.b[open_], ax=seg.ax[open_], ay=seg.ay[open_],
                            dx=seg.dx[open_], dy=seg.dy[open_], length=seg.length[open_],
                            za=seg.za[open_], zb=seg.zb[open_], width_m=seg.width_m)
            for k in range(len(zones.geoms)):
                wit = witnessed(sub, float(zone_xy[k, 0]), float(zone_xy[k, 1]),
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
            pcs = pieces_of(seg, alive, rnd / n_pieces[alive], (rnd + 1) / n_pieces[alive])
            queries = tiers.split(pcs.zlo)
            if zone_tree is not None:
                queries.append((zone_members, zone_tree, np.arange(len(alive))))
            blocked[alive[piece_hits(seg, pcs, queries, obstacles)]] = True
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
    from scipy.spatial import cKDTree  # here: slower to import than the rest of maps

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
