"""Network distances between every two rooftops one battery apart: the hop lengths of ``exact``.

The reverse search over landings (planners.exact_bound) needs, for every two rooftops a hop
may join, a lower bound on the hop's length. The straight line is one; the shortest path over
the network is the exact one, and in a city where lines of sight are shorter than a battery's
reach every long hop zig-zags over intermediate roofs, so the straight line under-counts the
flight (and the charging it implies) of each hop, and the bound's slack grows with the
landings. A ``HopTable`` holds the network distance of every pair of rooftops within the empty
drone's full-battery range (the longest hop any payload can fly): one Dijkstra per rooftop,
limited to that range, run once per network and drone and shared by every request.

Its size grows with the rooftops times the rooftops within reach of each; past ``max_pairs``
it is not built and the bound keeps the straight lines (admissible either way).
"""

from __future__ import annotations

import time
import weakref

import numpy as np
from scipy.sparse.csgraph import dijkstra

from planners.search import NetworkIndex

CHUNK = 256  # Dijkstra sources per call (scipy returns a dense row per source)


class HopTable:
    """Pairs (a < b) of rooftops within ``range_m`` over the network, sorted by a, then b.

    Built on first use (``pairs``); ``built_s`` is how long that took.
    """

    def __init__(self, idx: NetworkIndex, range_m: float, *, max_pairs: int = 6_000_000) -> None:
        self.idx = idx
        self.range_m = range_m
        self.max_pairs = max_pairs
        self._a: np.ndarray | None = None
        self._b: np.ndarray | None = None
        self._d: np.ndarray | None = None
        self._too_big = False
        self._ptr = np.zeros(1, dtype=np.intp)
        self.built_s = 0.0

    def _build(self) -> None:
        t0 = time.perf_counter()
        idx = self.idx
        n = len(idx.ids)
        limit = self.range_m * (1 + 1e-12)
        parts_a: list[np.ndarray] = []
        parts_b: list[np.ndarray] = []
        parts_d: list[np.ndarray] = []
        total = 0
        for start in range(0, n, CHUNK):
            rows = np.arange(start, min(start + CHUNK, n))
            dist = dijkstra(idx.csr, directed=True, indices=rows, limit=limit)
            r, c = np.nonzero(np.isfinite(dist))
            upper = c > rows[r]  # each pair once; distances are symmetric
            r, c = r[upper], c[upper]
            total += len(r)
            if total > self.max_pairs:
                self._too_big = True
                return
            parts_a.append(rows[r].astype(np.intp))  # numpy indexes with intp: no conversions
            parts_b.append(c.astype(np.intp))
            parts_d.append(dist[r, c])
        a = np.concatenate(parts_a) if parts_a else np.zeros(0, dtype=np.intp)
        b = np.concatenate(parts_b) if parts_b else np.zeros(0, dtype=np.intp)
        d = np.concatenate(parts_d) if parts_d else np.zeros(0)
        # Row-major (a, then b): a request's pairs are then a CSR matrix as they are, and the
        # rows of the rooftops it may land on are slices (``_ptr``).
        self._a, self._b, self._d = a, b, d
        self._ptr = np.zeros(n + 1, dtype=np.intp)
        np.cumsum(np.bincount(a, minlength=n), out=self._ptr[1:])
        self.built_s = time.perf_counter() - t0

    def pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(a, b, metres) of every pair within ``range_m`` over the network, sorted by a then
        b, or None when the table is too big to keep (see ``max_pairs``)."""
        if self._d is None and not self._too_big:
            self._build()
        if self._too_big or self._a is None or self._b is None or self._d is None:
            return None
        return self._a, self._b, self._d

    def among(self, use: np.ndarray, max_m: float,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``pairs`` with both rooftops in the bool mask ``use`` and no farther than ``max_m``,
        in the same order; None as ``pairs``. Reads only the rows of ``use``."""
        if self.pairs() is None or self._b is None or self._d is None:
            return None
        rows = np.flatnonzero(use)
        starts = self._ptr[rows]
        lens = self._ptr[rows + 1] - starts
        # The concatenated ranges starts[i] .. starts[i] + lens[i].
        at = np.repeat(starts - (np.cumsum(lens) - lens), lens) + np.arange(int(lens.sum()))
        b, d = self._b.take(at), self._d.take(at)
        ok = np.flatnonzero(use.take(b) & (d <= max_m * (1 + 1e-12)))
        return np.repeat(rows, lens).take(ok), b.take(ok), d.take(ok)


_TABLES: weakref.WeakKeyDictionary[NetworkIndex, HopTable] = weakref.WeakKeyDictionary()


def hop_table(idx: NetworkIndex) -> HopTable:
    """The one ``HopTable`` of ``idx`` (its empty drone's range), shared by its planners."""
    got = _TABLES.get(idx)
    if got is None:
        got = _TABLES[idx] = HopTable(idx, idx.range_m)
    return got


__all__ = ["HopTable", "hop_table"]
