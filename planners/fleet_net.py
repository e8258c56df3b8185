"""The network a fleet shares (docs/fleet.md): shortest paths, charging rates, back-end views.

Shortest paths come from scipy's Dijkstra, one tree per source, cached: between two landings
a drone flies the shortest path (time and SoC are both proportional to length). The view
handed to the single-delivery back-end is one copy of the network, edited in place whenever
the reservation book changed: every full pad is busy while it is full.
"""

from __future__ import annotations

import dataclasses

import networkx as nx
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from maps.model import Pad
from planners.energy import DroneProfile, drain_rate
from planners.registry import Planner, make_planner
from planners.reservations import Book


class FleetNetwork:
    """The shared network: shortest paths (scipy, per source, cached) and back-end views."""

    def __init__(self, graph: nx.Graph, backend: str) -> None:
        self.graph = graph
        self.backend = backend
        self.ids = [str(n) for n in graph.nodes]
        self.index = {n: k for k, n in enumerate(self.ids)}
        rows: list[int] = []
        cols: list[int] = []
        vals: list[float] = []
        for a, b, length in graph.edges(data="length"):
            i, j = self.index[str(a)], self.index[str(b)]
            rows += [i, j]
            cols += [j, i]
            vals += [float(length), float(length)]
        n = len(self.ids)
        self.csr = csr_matrix((vals, (rows, cols)), shape=(n, n))
        self._sp: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.pads: dict[str, Pad] = {str(v): d.get("pad") or Pad()
                                     for v, d in graph.nodes(data=True)}
        self._views: dict[DroneProfile, tuple[int, Planner]] = {}
        self._view: nx.Graph | None = None
        self._bare: dict[DroneProfile, Planner] = {}
        self._rates: dict[DroneProfile, np.ndarray] = {}
        self._view_version = -1
        self._view_dirty: set[str] = set()
        self.max_rate = max((self.pads[n].charge_per_s or 0.0 for n in self.pads
                             if self.pads[n].charger), default=0.0)

    def tree(self, src: str) -> tuple[np.ndarray, np.ndarray]:
        i = self.index[src]
        got = self._sp.get(i)
        if got is None:
            dist, pred = dijkstra(self.csr, directed=True, indices=i, return_predecessors=True)
            got = self._sp[i] = (dist, pred)
        return got

    def dist(self, a: str, b: str) -> float:
        """Shortest network distance in metres (infinity: not connected)."""
        return 0.0 if a == b else float(self.tree(a)[0][self.index[b]])

    def path(self, a: str, b: str) -> list[str]:
        pred = self.tree(a)[1]
        j, i = self.index[b], self.index[a]
        out = [j]
        while out[-1] != i:
            out.append(int(pred[out[-1]]))
        return [self.ids[k] for k in reversed(out)]

    def nearest(self, a: str) -> list[str]:
        """Every node reachable from ``a`` by distance, ``a`` itself left out."""
        dist = self.tree(a)[0]
        order = np.argsort(dist, kind="stable")
        return [self.ids[k] for k in order if np.isfinite(dist[k]) and self.ids[k] != a]

    def rates(self, profile: DroneProfile) -> np.ndarray:
        """Every node's charging rate for ``profile`` (0: no charger), cached per profile."""
        got = self._rates.get(profile)
        if got is None:
            got = self._rates[profile] = np.array(
                [r if (r := self.rate(n, profile)) is not None else 0.0 for n in self.ids])
        return got

    def charger_need(self, node: str, profile: DroneProfile) -> float:
        """The SoC that an empty drone landed on ``node`` needs to fly to the nearest charger
        and land there with its reserve."""
        dist = self.tree(node)[0]
        rates = self.rates(profile)
        ok = (rates > 0) & np.isfinite(dist)
        ok[self.index[node]] = False
        if not ok.any():
            return 1.0
        t = float(dist[ok].min()) / profile.speed_mps
        return profile.reserve + profile.stop_soc + t * drain_rate(profile, 0.0)

    def rate(self, node: str, profile: DroneProfile) -> float | None:
        """The charging rate on ``node``'s pad (None: no charger)."""
        pad = self.pads[node]
        if not pad.charger:
            return None
        return profile.charge_per_s if pad.charge_per_s is None else pad.charge_per_s

    def planner(self, profile: DroneProfile, book: Book | None) -> Planner:
        """The back-end on a view where full pads are busy (rebuilt when the book changed);
        with no book, on the map as it is (the seed's rule: each drone plans alone)."""
        safe = dataclasses.replace(profile, reserve=min(profile.reserve + profile.stop_soc, 1.0))
        if book is None:
            bare = self._bare.get(safe)
            if bare is None:
                bare = self._bare[safe] = make_planner(self.backend, self.graph, safe)
            return bare
        got = self._views.get(profile)
        if got is not None and got[0] == book.version:
            return got[1]
        if self._view is None:
            self._view = self.graph.copy()
        view = self._view
        if self._view_version != book.version:
            # One view, edited in place: the planners made on it before are dropped here.
            self._views.clear()
            self._view_version = book.version
            for pad in self._view_dirty | {e.pad for e in book.entries()}:
                own = self.pads[pad]
                full = book.full_windows(pad)
                view.nodes[pad]["pad"] = (dataclasses.replace(
                    own, busy=tuple(sorted((*own.busy, *full)))) if full else own)
            self._view_dirty = {e.pad for e in book.entries()}
        planner = make_planner(self.backend, view, safe)
        self._views[profile] = (book.version, planner)
        return planner
