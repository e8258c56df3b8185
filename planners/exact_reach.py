"""Reach tables of ``exact`` cut to the request's range: no leg flies further than a battery.

The shared tables (planners.search) reach as far as the empty drone flies on a full battery;
a search with a payload flies no leg longer than its own, shorter range (1 - reserve) / drain
per metre, so every rooftop farther than that from a node is no hop of it. The Dijkstra that
builds a table costs about what the rooftops within its limit do, and the search's work per
touchdown what its table holds, so a payload's tables are built with that limit, rounded up to
a step of ``STEP`` (ranges a little apart share them), and cached per step. Once the hop
table (planners.exact_hops) is built, its rows are the tables, cut to the range exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.sparse.csgraph import dijkstra

from planners.exact_hops import HopTable, TableReach, hop_table
from planners.search import NetworkIndex, Reach

STEP = 1.25  # ranges are rounded up to the full range / STEP**k


class RangeReach:
    """Reach tables of one network index, per range step (computed on first use, cached)."""

    def __init__(self, idx: NetworkIndex, *, max_tables: int = 20_000, rows: bool = True) -> None:
        self.idx = idx
        self.rows = rows  # the hop table's rows once it is built (planners.exact_hops)
        self.max_tables = max_tables  # cached tables at most, over all steps
        self._steps: dict[int, dict[int, Reach]] = {}
        self._count = 0
        self._span: float | None = None

    def _extent(self) -> float:
        """The diagonal of the network's bounding box (metres)."""
        if self._span is None:
            xyz = self.idx.xyz
            self._span = float(np.linalg.norm(np.ptp(xyz, axis=0))) if len(xyz) else 0.0
        return self._span

    def limit(self, range_m: float) -> tuple[int, float]:
        """The step of ``range_m`` and its limit (metres): the smallest full range / STEP**k
        at or above it; step 0 (the shared tables) for the full range or more."""
        full = self.idx.range_m
        if not range_m < full or range_m <= 0 or not math.isfinite(full):
            return 0, full
        k = math.floor(math.log(full / range_m, STEP) + 1e-12)
        return k, full / STEP**k

    def table(self) -> HopTable | None:
        """The built hop table whose rows serve as reach tables, if rows are on and it is."""
        if not self.rows:
            return None
        table = hop_table(self.idx)
        return table if table.ready and table.range_m >= self.idx.range_m else None

    def tables(self, range_m: float) -> Callable[[int], Reach | TableReach]:
        """The reach function for legs of at most ``range_m`` metres.

        A table already built with a larger limit (a longer range's, or the shared one) serves
        as it is: a search only flies the legs its SoC allows, so a wider table changes nothing
        but its size. Where the limit still spans half the network's extent, the cut tables
        would hold nearly every rooftop anyway and the shared ones are used."""
        table = self.table()
        if table is not None:
            cut = min(range_m, self.idx.range_m) * (1 + 1e-12)
            return lambda i: table.reach(i, cut)
        k, limit = self.limit(range_m)
        if k == 0 or limit >= 0.5 * self._extent():
            return self.idx.reach
        cache = self._steps.setdefault(k, {})
        wider = [self._steps.setdefault(j, {}) for j in range(k - 1, 0, -1)]
        idx = self.idx
        csr = idx.csr

        def reach(i: int) -> Reach:
            got = cache.get(i)
            if got is None:
                for c in wider:
                    got = c.get(i)
                    if got is not None:
                        return got
                if idx.has_reach(i):
                    return idx.reach(i)
                if self._count >= self.max_tables:  # a long-lived planner: start afresh
                    for c in self._steps.values():
                        c.clear()
                    self._count = 0
                dist, pred = dijkstra(csr, directed=True, indices=i, limit=limit * (1 + 1e-12),
                                      return_predecessors=True)
                nodes = np.flatnonzero(np.isfinite(dist))
                nodes = nodes[nodes != i]
                got = cache[i] = Reach(origin=i, nodes=nodes.astype(np.int64), dist=dist[nodes],
                                       pred=pred[nodes].astype(np.int64))
                self._count += 1
            return got

        return reach


__all__ = ["STEP", "RangeReach"]
