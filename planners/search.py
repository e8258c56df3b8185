"""Per-network tables shared by the search back-ends (``paper``, ``exact``); not used by verify.

A skyway network is a networkx graph; searching it request after request in pure Python is too
slow for a 5,000-building city, so :class:`NetworkIndex` turns it once into arrays (roof
coordinates, pad chargers, rates and busy windows) and a CSR matrix of edge lengths, and then
answers "which rooftops can a full battery reach from here, over the network, and how far" with
``scipy.sparse.csgraph.dijkstra`` bounded by the full-battery range, cached per node. A search
that has ruled most rooftops out asks the same of a subnetwork instead (``reach_within``), and
``distances_from`` gives every node's network distance to one node (a heuristic's floor).

Between two landings the drone flies the shortest path: time and SoC are both proportional to
length for a fixed payload, so the shortest path is at once the fastest and the cheapest.
"""

from __future__ import annotations

import bisect
import itertools
import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import (
    breadth_first_order,
    connected_components,
    dijkstra,
    minimum_spanning_tree,
)

from planners.energy import DroneProfile, drain_rate
from planners.plan import Infeasible, Request

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

INF = math.inf


def distance_in(nodes: IntArray, dist: FloatArray, j: int) -> float:
    """``dist`` at node ``j`` of the sorted ``nodes``, or infinity when ``j`` is not there."""
    k = int(np.searchsorted(nodes, j))
    if k < len(nodes) and nodes[k] == j:
        return float(dist[k])
    return INF


@dataclass(frozen=True, slots=True)
class Reach:
    """Rooftops reachable from one node within the full-battery range, over the network.

    ``nodes`` (sorted indices), ``dist`` (shortest path metres) and ``pred`` (predecessor index
    on that shortest path) are aligned arrays; the origin itself is left out.
    """

    origin: int
    nodes: IntArray
    dist: FloatArray
    pred: IntArray

    def distance_to(self, j: int) -> float:
        """Shortest path metres to node ``j``, or infinity when out of range."""
        return distance_in(self.nodes, self.dist, j)

    def path_to(self, j: int) -> list[int]:
        """Node indices of the shortest path origin -> ``j`` (``j`` must be reachable)."""
        out = [j]
        while out[-1] != self.origin:
            k = int(np.searchsorted(self.nodes, out[-1]))
            out.append(int(self.pred[k]))
        out.reverse()
        return out


def free_gaps(busy: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
    """The free intervals between a pad's busy windows, merged; (-inf, inf) when never busy.

    A window (t0, t1) with t1 <= t0 is empty and ignored. Touching endpoints are allowed, so
    the free gaps are closed: a landed interval fits when it lies inside one of them.
    """
    wins = sorted((float(a), float(b)) for a, b in busy if b > a)
    merged: list[list[float]] = []
    for a, b in wins:
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    gaps: list[tuple[float, float]] = []
    start = -INF
    for a, b in merged:
        gaps.append((start, a))
        start = b
    gaps.append((start, INF))
    return tuple(gaps)


def gap_of(gaps: tuple[tuple[float, float], ...], t: float) -> int:
    """Index of the free gap holding time ``t`` (the later one when ``t`` is on a boundary)."""
    starts = [g[0] for g in gaps]
    k = bisect.bisect_right(starts, t) - 1
    if k >= 0 and t <= gaps[k][1]:
        return k
    return -1


class NetworkIndex:
    """Arrays and cached reach tables for one network and drone profile."""

    def __init__(self, graph: nx.Graph, profile: DroneProfile) -> None:
        # No reference to ``graph`` is kept: ``network_index`` caches an index per graph as
        # long as the graph lives, which a reference from the index would make forever.
        self.profile = profile
        self.ids: list[str] = [str(n) for n in graph.nodes]
        self.index: dict[str, int] = {n: k for k, n in enumerate(self.ids)}
        n = len(self.ids)
        data = graph.nodes
        self.xyz: FloatArray = np.array(
            [[float(data[v]["x"]), float(data[v]["y"]), float(data[v]["z"])] for v in graph.nodes],
            dtype=np.float64,
        ).reshape(n, 3)
        pads = [data[v].get("pad") for v in graph.nodes]
        self.charger = np.array([True if p is None else bool(p.charger) for p in pads], dtype=bool)
        self.rate = np.array(
            [profile.charge_per_s if p is None or p.charge_per_s is None else float(p.charge_per_s)
             for p in pads],
            dtype=np.float64,
        )
        self.gaps: list[tuple[tuple[float, float], ...]] = [
            free_gaps(() if p is None else tuple(p.busy)) for p in pads
        ]
        self.busy = np.array([len(g) > 1 for g in self.gaps], dtype=bool)
        # The same gaps flat, for vectorised look-ups: node i's are [gptr[i], gptr[i] + gcount[i]).
        self.gcount = np.array([len(g) for g in self.gaps], dtype=np.int64)
        self.gptr = (np.cumsum(self.gcount) - self.gcount).astype(np.int64)
        self.glo = np.array([lo for g in self.gaps for lo, _ in g], dtype=np.float64)
        self.ghi = np.array([hi for g in self.gaps for _, hi in g], dtype=np.float64)
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        for a, b, length in graph.edges(data="length"):
            i, j = self.index[str(a)], self.index[str(b)]
            if i == j:
                continue
            rows += [i, j]
            cols += [j, i]
            vals += [float(length), float(length)]
        self.csr = csr_matrix((vals, (rows, cols)), shape=(n, n))
        # The farthest a full battery flies with no payload and no stop: the reach-table bound.
        self.range_m = (1.0 - profile.reserve) / profile.drain_per_s * profile.speed_mps
        self.max_rate = float(self.rate[self.charger].max()) if self.charger.any() else 0.0
        self._reach: dict[int, Reach] = {}
        self._dist_from: dict[int, FloatArray] = {}
        self.mst: Any = None  # minimum spanning forest, for diagnoses
        self._component: IntArray | None = None  # each node's connected component

    def reach(self, i: int) -> Reach:
        """The reach table of node ``i`` (computed on first use, then cached)."""
        got = self._reach.get(i)
        if got is None:
            # The matrix holds both directions, so directed=True is the undirected search
            # without scipy's per-call transpose.
            dist, pred = dijkstra(self.csr, directed=True, indices=i,
                                  limit=self.range_m * (1 + 1e-12), return_predecessors=True)
            nodes = np.flatnonzero(np.isfinite(dist))
            nodes = nodes[nodes != i]
            got = Reach(origin=i, nodes=nodes.astype(np.int64), dist=dist[nodes],
                        pred=pred[nodes].astype(np.int64))
            self._reach[i] = got
        return got

    def has_reach(self, i: int) -> bool:
        """Whether the reach table of node ``i`` is cached (a look-up, no search)."""
        return i in self._reach

    def distances_from(self, j: int) -> FloatArray:
        """Shortest path metres from node ``j`` to every node (infinity: not connected)."""
        got = self._dist_from.get(j)
        if got is None:
            if len(self._dist_from) >= 64:  # a few recent destinations, not a dense matrix
                self._dist_from.pop(next(iter(self._dist_from)))
            got = self._dist_from[j] = dijkstra(self.csr, directed=True, indices=j)
        return got

    def reach_within(
        self, keep: npt.NDArray[np.bool_], range_m: float | None = None,
    ) -> tuple[Callable[[int], Reach], Callable[[int], FloatArray]]:
        """Reach tables over the subnetwork of the ``keep`` nodes (one search's, cached there).

        A search that has proved every route through a node outside ``keep`` too slow needs
        only paths inside it: distances over the subnetwork are those of real paths (never
        shorter than the network's), and equal on every path that stays inside ``keep``. On a
        small ``keep`` these tables cost a fraction of the full ones. Returns the reach
        function and the distances function (as :meth:`distances_from`) of the subnetwork.
        ``range_m`` (default: the empty drone's full-battery range) bounds the reach tables; a
        search with a payload passes its own, shorter range, which no leg can exceed.
        """
        sub = np.flatnonzero(keep)
        graph = self.csr[sub][:, sub]
        limit = min(self.range_m, INF if range_m is None else range_m) * (1 + 1e-12)
        local = np.full(len(keep), -1, dtype=np.int64)
        local[sub] = np.arange(len(sub))
        cache: dict[int, Reach] = {}

        def reach(i: int) -> Reach:
            got = cache.get(i)
            if got is None:
                k = int(local[i])
                if k < 0:
                    msg = f"node {self.ids[i]!r} is outside the subnetwork"
                    raise ValueError(msg)
                dist, pred = dijkstra(graph, directed=True, indices=k, limit=limit,
                                      return_predecessors=True)
                at = np.flatnonzero(np.isfinite(dist))
                at = at[at != k]
                got = cache[i] = Reach(origin=i, nodes=sub[at], dist=dist[at],
                                       pred=sub[pred[at]])
            return got

        dist_cache: dict[int, FloatArray] = {}

        def distances(j: int) -> FloatArray:
            got = dist_cache.get(j)
            if got is None:
                got = dist_cache[j] = np.full(len(keep), INF)
                got[sub] = dijkstra(graph, directed=True, indices=int(local[j]))
            return got

        return reach, distances

    def straight(self, i: int, j: int) -> float:
        """Straight-line 3D metres between nodes ``i`` and ``j``."""
        return float(np.linalg.norm(self.xyz[i] - self.xyz[j]))

    def connected(self, i: int, j: int) -> bool:
        """Whether ``i`` and ``j`` are in one connected component of the network."""
        if self._component is None:
            self._component = connected_components(self.csr, directed=False)[1]
        return bool(self._component[i] == self._component[j])

    def drain(self, payload_kg: float) -> float:
        """SoC per second of flight with ``payload_kg``."""
        return drain_rate(self.profile, payload_kg)


_CACHE: weakref.WeakKeyDictionary[Any, dict[DroneProfile, NetworkIndex]] = (
    weakref.WeakKeyDictionary()
)


def network_index(graph: nx.Graph, profile: DroneProfile) -> NetworkIndex:
    """The shared :class:`NetworkIndex` of ``graph`` and ``profile`` (built once, cached)."""
    per = _CACHE.setdefault(graph, {})
    idx = per.get(profile)
    if idx is None:
        idx = per[profile] = NetworkIndex(graph, profile)
    return idx


def check_request(idx: NetworkIndex, request: Request, planner: str) -> Infeasible | None:
    """An ``Infeasible`` naming the unknown node of ``request``, or None when both are known."""
    for field, node in (("source", request.source), ("destination", request.destination)):
        if node not in idx.index:
            return Infeasible(planner=planner, source=request.source,
                              destination=request.destination,
                              reason=f"unknown {field} node {node!r}: no rooftop of that id")
    return None


def _mst_path(idx: NetworkIndex, i: int, j: int) -> list[int] | None:
    """The path i -> j in the minimum spanning forest (it minimises the longest edge), or None."""
    tree = idx.mst
    if tree is None:
        tree = minimum_spanning_tree(idx.csr)
        tree = idx.mst = (tree + tree.T).tocsr()
    _order, pred = breadth_first_order(tree, i, directed=False, return_predecessors=True)
    if j != i and pred[j] < 0:
        return None
    out = [j]
    while out[-1] != i:
        out.append(int(pred[out[-1]]))
    out.reverse()
    return out


def diagnose(idx: NetworkIndex, request: Request, *, fallback: str | None = None) -> str:
    """Why ``request`` has no plan, in words a person can act on (called only when it has none).

    In order: the two rooftops are in different parts of the network (no-fly zones or buildings
    cut every line of sight); some segment is longer than a full battery can fly with this
    payload, on every route (the minimax route through the minimum spanning tree names the
    longest unavoidable segment); the starting SoC cannot reach any pad; otherwise the busy
    windows of the pads block every route.
    """
    p = idx.profile
    i, j = idx.index[request.source], idx.index[request.destination]
    names = idx.ids
    route = _mst_path(idx, i, j)
    if route is None:
        return (f"no path avoids the no-fly zones: {request.source!r} and "
                f"{request.destination!r} are in different parts of the network")
    per_m = idx.drain(request.payload_kg) / p.speed_mps
    per_m0 = p.drain_per_s / p.speed_mps
    hop_max = (1.0 - p.reserve - p.stop_soc) / per_m  # between two landings
    last_max = (1.0 - p.reserve) / per_m  # into the destination, no landing cost
    worst = None
    for a, b in itertools.pairwise(route):
        length = float(idx.csr[a, b])
        allowed = last_max if b == j or a == j else hop_max
        if length > allowed * (1 + 1e-9) and (worst is None or length - allowed > worst[2]):
            worst = (a, b, length - allowed, length, allowed)
    if worst is not None:
        a, b, short, length, allowed = worst
        text = (f"segment {names[a]!r}-{names[b]!r} is {length:.1f} m but a full battery flies at "
                f"most {allowed:.1f} m with {request.payload_kg:g} kg ({short:.1f} m short), and "
                f"every route needs it or a longer one")
        empty_ok = length <= (1.0 - p.reserve - p.stop_soc) / per_m0
        if request.payload_kg > 0 and empty_ok:
            text = f"payload {request.payload_kg:g} kg too heavy: {text}"
        return text
    first = idx.reach(i)
    need = (first.dist.min() * per_m + p.stop_soc) if len(first.nodes) else INF
    direct = first.distance_to(j) * per_m
    if request.soc - p.reserve < min(need, direct):
        return (f"starting soc {request.soc:g} is too low: it cannot reach any other rooftop with "
                f"reserve {p.reserve:g} left")
    if fallback is not None:
        return fallback
    return ("every route is blocked by the pads' busy windows, or needs more charge than the "
            "pads can give before they become busy")


def deadline_reason(request: Request, arrival: float) -> str:
    """The reason for a deadline that the best plan misses."""
    late = arrival - float(request.deadline_s or 0.0)
    return (f"deadline_s {request.deadline_s:g} unreachable: the earliest arrival is "
            f"{arrival:.1f} s ({late:.1f} s late)")
