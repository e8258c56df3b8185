"""What ``mixed`` knows of its network beyond the graph, and the moves built on it alone.

``MixedNetwork``: node positions, the longest edge, the fastest charger, the adjacency sets,
and the network as a scipy CSR matrix with a cached Dijkstra from the last destination (A* and
relocation share it). ``relocate`` moves a plan's stops to better chargers (the relocation of
planners.mixed's docstring); ``lower_bound`` is the arrival no plan can beat.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from planners.energy import DroneProfile, flight_soc
from planners.plan import Plan, Request


@dataclass
class MixedNetwork:
    """One network's arrays for ``mixed``; the caches are replaced whole (threads share it)."""

    graph: nx.Graph
    profile: DroneProfile
    pos: dict[str, tuple[float, float, float]] = field(init=False, repr=False)
    max_edge: float = field(init=False, repr=False)
    max_rate: float = field(init=False, repr=False)
    adj: dict[str, set[str]] = field(init=False, repr=False)
    _csr_cache: Any = field(default=None, init=False, repr=False)
    _dst_cache: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.pos = {n: (float(d["x"]), float(d["y"]), float(d["z"]))
                    for n, d in self.graph.nodes(data=True)}
        self.max_edge = max((float(d["length"]) for _, _, d in self.graph.edges(data=True)),
                            default=0.0)
        rates = [self.profile.charge_per_s if p.charge_per_s is None else p.charge_per_s
                 for p in (d["pad"] for _, d in self.graph.nodes(data=True)) if p.charger]
        self.max_rate = max(rates, default=self.profile.charge_per_s)
        self.adj = {u: set(nbrs) for u, nbrs in self.graph.adjacency()}

    def csr(self) -> tuple[Any, list[str], dict[str, int], np.ndarray, np.ndarray, np.ndarray]:
        """The network as a CSR matrix of lengths (built on first use) and node arrays."""
        if self._csr_cache is None:
            from scipy.sparse import csr_matrix

            nodes = list(self.graph.nodes)
            index = {v: i for i, v in enumerate(nodes)}
            rows, cols, vals = [], [], []
            for u, v, d in self.graph.edges(data=True):
                i, j = index[u], index[v]
                rows += [i, j]
                cols += [j, i]
                vals += [float(d["length"]), float(d["length"])]
            m = csr_matrix((vals, (rows, cols)), shape=(len(nodes), len(nodes)))
            pads = [self.graph.nodes[v]["pad"] for v in nodes]
            charger = np.array([p.charger for p in pads])
            rate = np.array([self.profile.charge_per_s if p.charge_per_s is None
                             else p.charge_per_s for p in pads])
            busy = np.array([bool(p.busy) for p in pads])
            self._csr_cache = (m, nodes, index, charger, rate, busy)
        return self._csr_cache

    def from_dst(self, dst: str) -> tuple[np.ndarray, np.ndarray]:
        """Network metres and Dijkstra predecessors from ``dst`` to every node, in :meth:`csr`
        order (one scipy search, cached for the last destination: A* and relocation share it).
        """
        cached = self._dst_cache  # one read: another thread may replace it
        if cached is None or cached[0] != dst:
            from scipy.sparse.csgraph import dijkstra

            m, _, index, *_ = self.csr()
            dist, pred = dijkstra(m, directed=True, indices=index[dst], return_predecessors=True)
            cached = self._dst_cache = (dst, dist, pred)
        return cached[1], cached[2]


def relocate(
    net: MixedNetwork, request: Request, plan: Plan, *, allow_busy: bool = False,
    drop: int | None = None,
) -> list[str] | None:
    """Move each stop, in turn, to the best charger between its neighbouring anchors.

    One pass of coordinate descent with the "just enough" costs: for stop j between anchors
    p and q (the previous and next stop, or the ends), ``scipy.sparse.csgraph.dijkstra``
    from p and from q (bounded by a battery's range) gives every rooftop's route distance,
    and the cost of landing there instead (flight, landing, charging at p and there) is
    evaluated for all rooftops at once; the best replaces the stop. Returns the new path,
    or None when nothing moved or edges are too long to ignore. Busy pads are candidates
    only with ``allow_busy`` (the windows are then checked on the new path). ``drop`` removes
    that stop first, so that its neighbours can move to cover its legs with one stop less.
    """
    from scipy.sparse.csgraph import dijkstra

    prof = net.profile
    per_m = flight_soc(prof, 1.0, request.payload_kg)
    if not plan.stops or per_m <= 0 or (
            net.max_edge * per_m > min(request.soc, 1.0) - prof.reserve - prof.stop_soc):
        return None
    m, nodes, index, charger, rate, busy = net.csr()
    res, sc, speed = prof.reserve, prof.stop_soc, prof.speed_mps
    reach = (1.0 - res) / per_m
    knee, slow = prof.cv_knee, prof.cv_slow

    def t_empty(x: np.ndarray, r: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, 1.0)
        return np.where(x <= knee, x / r, knee / r + (x - knee) / (r * slow))

    stops = [index[s.node] for k, s in enumerate(plan.stops) if k != drop]
    anchors = [index[plan.source], *stops, index[plan.destination]]
    arr_p = request.soc  # SoC on arrival at anchor p (the source: its departure SoC)
    moved = drop is not None
    legs: dict[tuple[int, int], list[int]] = {}
    with np.errstate(invalid="ignore"):  # inf - inf off both disks: masked out
        for j in range(1, len(anchors) - 1):
            p, q = anchors[j - 1], anchors[j + 1]
            dp, pp = dijkstra(m, indices=p, limit=reach, return_predecessors=True)
            if q == index[plan.destination]:  # the search shared with A*
                dq, pq = net.from_dst(plan.destination)
                dq = np.where(dq <= reach, dq, np.inf)
            else:
                dq, pq = dijkstra(m, indices=q, limit=reach, return_predecessors=True)
            ok = np.isfinite(dp) & np.isfinite(dq) & charger & (allow_busy | ~busy)
            ok[[p, q]] = False
            last = j + 1 == len(anchors) - 1
            e_in, e_out = dp * per_m, dq * per_m
            if j == 1:
                dep_p = np.full(len(nodes), request.soc)
                ch_p = np.zeros(len(nodes))
            else:
                dep_p = np.maximum(arr_p, e_in + res + sc)
                ch_p = t_empty(dep_p, np.full(len(nodes), rate[p])) - t_empty(
                    np.full(len(nodes), arr_p), np.full(len(nodes), rate[p]))
            arr_w = dep_p - e_in - sc
            need = e_out + res + (0.0 if last else sc)
            dep_w = np.maximum(arr_w, need)
            ok &= (arr_w >= res - 1e-12) & (dep_w <= 1.0) & (dep_p <= 1.0)
            if not ok.any():
                return None
            cost = (dp + dq) / speed + ch_p + t_empty(dep_w, rate) - t_empty(arr_w, rate)
            cost = np.where(ok, cost, np.inf)
            w = anchors[j]
            best_w = int(np.argmin(cost))
            if ok[w] and cost[best_w] >= cost[w] - 1e-9:
                best_w = w
            if best_w != w:
                moved = True
                anchors[j] = best_w
            legs[(p, best_w)] = _walk(pp, p, best_w)
            legs[(best_w, q)] = list(reversed(_walk(pq, q, best_w)))
            arr_p = float(arr_w[best_w])  # the next stop's p lands here with this SoC
    if not moved:
        return None
    out = [plan.source]
    for a, b in itertools.pairwise(anchors):
        leg = legs.get((a, b))
        if leg is None:
            dist, pred = dijkstra(m, indices=a, return_predecessors=True)
            if not np.isfinite(dist[b]):
                return None
            leg = _walk(pred, a, b)
        out.extend(nodes[i] for i in leg[1:])
    return out


def lower_bound(net: MixedNetwork, request: Request, shortest_m: float) -> float | None:
    """A lower bound on any plan's arrival, from the shortest path's length.

    Any plan flies at least ``shortest_m`` (energy E) and, with k stops, lands with the
    reserve after charging at least E + k stop_soc + reserve - soc0 in total at no more than
    the fastest pad's CC rate; each stop adds at most 1 - reserve - stop_soc, so k is at
    least ceil((E + reserve - soc0) / (1 - reserve - stop_soc)). Valid when no edge is
    hidden for being too long (the A* path is then the network's shortest).
    """
    prof = net.profile
    per_m = flight_soc(prof, 1.0, request.payload_kg)
    first = request.soc - prof.reserve
    if net.max_edge * per_m > min(first, 1.0 - prof.reserve) - prof.stop_soc:
        return None
    energy = shortest_m * per_m
    deficit = energy + prof.reserve - request.soc
    if deficit <= 0:
        return request.depart_s + shortest_m / prof.speed_mps
    per_stop = 1.0 - prof.reserve - prof.stop_soc
    k = math.ceil(deficit / per_stop - 1e-12)
    charge = (deficit + k * prof.stop_soc) / net.max_rate
    return request.depart_s + shortest_m / prof.speed_mps + k * prof.stop_s + charge


def _walk(pred: np.ndarray, start: int, end: int) -> list[int]:
    """The node indices from ``start`` to ``end`` along a Dijkstra predecessor array."""
    out = [end]
    while out[-1] != start:
        out.append(int(pred[out[-1]]))
    return out[::-1]
