"""The corridor subgraph on which the city-scale ``milp`` solves a request.

A city network has thousands of rooftops and tens of thousands of edges: far too many for one
MILP per request. The trips worth flying lie along a few routes, so the corridor is the union of

- ``mixed``'s candidate paths (A* over length, then A* with used edges penalised, each with the
  side stops its detour DP offers, planners.stops.detour_path),
- the path of ``mixed``'s own plan for the request (so that plan is always a corridor plan and
  the corridor optimum is never worse), and
- the chargers next to those paths: for every path node, its ``side`` nearest charger
  neighbours (one edge away, so each is within one battery's reach of the path),

capped at ``max_nodes`` rooftops. Its edges are the network's edges between corridor rooftops
that one full battery can fly with the request's payload; an arc u -> v is kept only when some
corridor path source -> u -> v -> destination is no longer than ``max_flight_m`` (an incumbent's
arrival bounds the length any better plan may fly), which is exact for the corridor optimum.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import networkx as nx

from planners.energy import DroneProfile, flight_soc
from planners.plan import Request


@dataclass(frozen=True, slots=True)
class Corridor:
    """A request's corridor: its rooftops and the directed arcs (u, v, metres) kept."""

    nodes: tuple[str, ...]
    arcs: tuple[tuple[str, str, float], ...]

    def holds(self, path: Sequence[str]) -> bool:
        """Whether ``path`` (a simple path) flies only corridor arcs."""
        if len(set(path)) != len(path):
            return False
        kept = {(u, v) for u, v, _ in self.arcs}
        return all((u, v) in kept for u, v in itertools.pairwise(path))


def corridor(
    graph: nx.Graph,
    profile: DroneProfile,
    request: Request,
    paths: Iterable[Sequence[str]],
    *,
    side: int = 4,
    max_nodes: int = 250,
    max_flight_m: float | None = None,
) -> Corridor:
    """The corridor of ``request`` around ``paths`` (the first path's nodes always kept)."""
    G = graph
    src, dst = request.source, request.destination
    order: dict[str, None] = {}
    path_list = [list(p) for p in paths]
    for p in path_list:
        for v in p:
            order.setdefault(v, None)
    on_paths = list(order)
    extra: list[tuple[float, str]] = []
    for u in on_paths:
        near = sorted((float(d["length"]), w) for w, d in G[u].items()
                      if w not in order and G.nodes[w]["pad"].charger)
        extra += near[:side]
    extra.sort()
    for _, w in extra:
        if len(order) >= max_nodes:
            break
        order.setdefault(w, None)
    nodes = tuple(order)
    keep = set(nodes)
    per_m = flight_soc(profile, 1.0, request.payload_kg)
    full = 1.0 - profile.reserve
    sub = G.subgraph(nodes)
    must = {(u, v) for p in path_list[:1] for u, v in itertools.pairwise(p)}
    ds: dict[str, float] = {}
    dd: dict[str, float] = {}
    if max_flight_m is not None:
        ds = nx.single_source_dijkstra_path_length(sub, src, weight="length")
        dd = nx.single_source_dijkstra_path_length(sub, dst, weight="length")
    arcs: list[tuple[str, str, float]] = []
    # In corridor order, then the network's own neighbour order: a subgraph view iterates a
    # set of names (string hashing, PYTHONHASHSEED), and the MILP's rows follow the arcs.
    for a in nodes:
        if a == dst:
            continue
        for b, d in G.adj[a].items():
            if b == src or b not in keep:
                continue
            length = float(d["length"])
            if length * per_m > full + 1e-12:
                continue
            if (max_flight_m is not None and (a, b) not in must
                    and ds.get(a, float("inf")) + length + dd.get(b, float("inf"))
                    > max_flight_m + 1e-6):
                continue
            arcs.append((a, b, length))
    return Corridor(nodes=nodes, arcs=tuple(arcs))


__all__ = ["Corridor", "corridor"]
