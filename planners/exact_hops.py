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

Once built, a rooftop's row is also its reach table (``HopTable.reach``): the rooftops within
a leg's range and their network distances, with no Dijkstra per touchdown; a path is walked
back over the network's edges only for the legs of the plan returned.
"""

from __future__ import annotations

import collections
import hashlib
import math
import threading
import time
import weakref
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from planners.search import NetworkIndex, distance_in

CHUNK = 256  # Dijkstra sources per call (scipy returns a dense row per source)
SAMPLE = 64  # rows whose reach estimates a table's size before it is built
SHARE = 1.15  # a table serves a range down to its own / SHARE (its cost grows with its range)
KEEP = 2  # tables kept after their last index is gone
GATHER = 4  # a pair gathered from a row costs about as much as this many pairs masked


@dataclass(frozen=True, slots=True)
class TableReach:
    """A hop table row as a reach table (planners.search.Reach's face): the rooftops within
    a leg's range of ``origin`` (sorted, the origin left out) and their network distances."""

    origin: int
    nodes: np.ndarray
    dist: np.ndarray
    csr: csr_matrix  # the network's edges, to walk a path back

    def distance_to(self, j: int) -> float:
        """Network metres to node ``j``, or infinity when out of range."""
        return distance_in(self.nodes, self.dist, j)

    def path_to(self, j: int) -> list[int]:
        """Node indices of a shortest path origin -> ``j`` (``j`` must be in range).

        Walked back from ``j``: each step takes the neighbour u minimising the distance to u
        plus the edge u -> here, which is a shortest path's predecessor; every rooftop on a
        shortest path to ``j`` is in range, so all those distances are in the row."""
        g = self.csr
        out = [j]
        while out[-1] != self.origin:
            cur = out[-1]
            lo, hi = g.indptr[cur], g.indptr[cur + 1]
            nb = g.indices[lo:hi]
            k = np.minimum(np.searchsorted(self.nodes, nb), len(self.nodes) - 1)
            dn = np.where(self.nodes[k] == nb, self.dist[k], math.inf)
            dn[nb == self.origin] = 0.0
            best = int(np.argmin(dn + g.data[lo:hi]))
            if not math.isfinite(dn[best]) or len(out) > len(self.nodes):
                msg = f"node {j} is not in range of node {self.origin}"
                raise ValueError(msg)
            out.append(int(nb[best]))
        out.reverse()
        return out


class HopTable:
    """Pairs (a < b) of rooftops within ``range_m`` over the network, sorted by a, then b.

    Built on first use (``pairs``), once even when several threads ask; ``built_s`` is how
    long that took.
    """

    def __init__(self, idx: NetworkIndex, range_m: float, *, max_pairs: int = 6_000_000) -> None:
        # Only the edges, not the index: the table may outlive it (``hop_table`` shares it
        # between indexes of one geometry) and must not keep it alive.
        self.csr = idx.csr
        self.range_m = range_m
        self.max_pairs = max_pairs
        self._a: np.ndarray | None = None
        self._b: np.ndarray | None = None
        self._d: np.ndarray | None = None
        self._too_big = False
        self._ptr = np.zeros(1, dtype=np.intp)
        self._cnt = np.zeros(0, dtype=np.intp)  # pairs per row
        self._low = np.zeros(0, dtype=np.intp)  # the pairs sorted by b (then a)
        self._lptr = np.zeros(1, dtype=np.intp)
        self._lock = threading.Lock()
        self.built_s = 0.0

    def _build(self) -> None:
        t0 = time.perf_counter()
        n = self.csr.shape[0]
        limit = self.range_m * (1 + 1e-12)
        if n > SAMPLE:
            # A sample of rows first: a table far over the cap is then given up at once
            # rather than after most of its build.
            rows = np.linspace(0, n - 1, SAMPLE).astype(np.intp)
            dist = dijkstra(self.csr, directed=True, indices=rows, limit=limit)
            if (np.isfinite(dist).sum() - SAMPLE) * n / (2 * SAMPLE) > 1.25 * self.max_pairs:
                self._too_big = True
                return
        parts_a: list[np.ndarray] = []
        parts_b: list[np.ndarray] = []
        parts_d: list[np.ndarray] = []
        total = 0
        for start in range(0, n, CHUNK):
            rows = np.arange(start, min(start + CHUNK, n))
            dist = dijkstra(self.csr, directed=True, indices=rows, limit=limit)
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
        # Row-major (a, then b): a request's pairs are then a CSR matrix as they are. A
        # rooftop's pairs are its row (``_ptr``: b > it) and its column (``_low``, by b: a < it).
        self._ptr = np.zeros(n + 1, dtype=np.intp)
        self._cnt = np.bincount(a, minlength=n)
        np.cumsum(self._cnt, out=self._ptr[1:])
        self._low = np.argsort(b, kind="stable").astype(np.intp)
        self._lptr = np.zeros(n + 1, dtype=np.intp)
        np.cumsum(np.bincount(b, minlength=n), out=self._lptr[1:])
        self._a, self._b = a, b
        self._d = d  # last: ``pairs`` reads the table as built once this is set
        self.built_s = time.perf_counter() - t0

    def pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(a, b, metres) of every pair within ``range_m`` over the network, sorted by a then
        b, or None when the table is too big to keep (see ``max_pairs``)."""
        if self._d is None and not self._too_big:
            with self._lock:
                if self._d is None and not self._too_big:
                    self._build()
        if self._too_big or self._a is None or self._b is None or self._d is None:
            return None
        return self._a, self._b, self._d

    @property
    def ready(self) -> bool:
        """Whether the table is built (``pairs`` then costs nothing)."""
        return self._d is not None

    def reach(self, i: int, limit: float) -> TableReach:
        """Rooftop ``i``'s row as a reach table, to rooftops at most ``limit`` metres away."""
        got = self.pairs()
        if got is None:
            msg = "the hop table was too big to build"
            raise ValueError(msg)
        a, b, d = got
        col = self._low[self._lptr[i]:self._lptr[i + 1]]
        row = slice(self._ptr[i], self._ptr[i + 1])
        nodes = np.concatenate([a.take(col), b[row]])
        dist = np.concatenate([d.take(col), d[row]])
        if limit < self.range_m:
            ok = dist <= limit
            nodes, dist = nodes[ok], dist[ok]
        return TableReach(origin=i, nodes=nodes, dist=dist, csr=self.csr)

    def among(self, use: np.ndarray, max_m: float,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``pairs`` with both rooftops in the bool mask ``use`` and no farther than ``max_m``,
        in the same order; None as ``pairs``."""
        got = self.pairs()
        if got is None:
            return None
        a, b, d = got
        rows = np.flatnonzero(use)
        lens = self._cnt.take(rows)
        read = int(lens.sum())
        lim = max_m * (1 + 1e-12)
        if read * GATHER > len(d):
            # Most rows: one pass of cheap masks over every pair costs less than gathering
            # those rows (index arithmetic per pair costs about GATHER masks).
            keep = np.repeat(use, self._cnt)
            keep &= use.take(b)
            keep &= d <= lim
            ok = np.flatnonzero(keep)
            return a.take(ok), b.take(ok), d.take(ok)
        starts = self._ptr.take(rows)
        # The concatenated ranges starts[i] .. starts[i] + lens[i].
        at = np.repeat(starts - (np.cumsum(lens) - lens), lens) + np.arange(read)
        b, d = b.take(at), d.take(at)
        ok = np.flatnonzero(use.take(b) & (d <= lim))
        return np.repeat(rows, lens).take(ok), b.take(ok), d.take(ok)


_TABLES: weakref.WeakKeyDictionary[NetworkIndex, HopTable] = weakref.WeakKeyDictionary()
# By geometry: a copy of a network with other pads (a busy window, a charger fewer: every
# replan and reservation makes one) or another reserve's index on it has the same edges, and
# a table of a slightly longer range serves a shorter one. Alive while an index uses it, and
# the last few used are kept besides: a ground station drops its planners when a pad changes
# and makes new ones on the new network, which should not build the table again.
_SHARED: weakref.WeakValueDictionary[tuple[bytes, float], HopTable] = (
    weakref.WeakValueDictionary())
_RECENT: collections.deque[HopTable] = collections.deque(maxlen=KEEP)
_LOCK = threading.Lock()


def _geometry(idx: NetworkIndex) -> bytes:
    """A digest of the network's rooftops (in index order) and edge lengths."""
    h = hashlib.blake2b(digest_size=20)
    h.update("\0".join(idx.ids).encode())
    for part in (idx.csr.indptr, idx.csr.indices, idx.csr.data):
        h.update(np.ascontiguousarray(part).tobytes())
    return h.digest()


def hop_table(idx: NetworkIndex) -> HopTable:
    """The ``HopTable`` of ``idx`` (at least its empty drone's range): one per geometry,
    shared by every planner and index on it."""
    with _LOCK:
        got = _TABLES.get(idx)
        if got is None:
            key = _geometry(idx)
            fits = [t for (k, r), t in _SHARED.items()
                    if k == key and idx.range_m <= r <= idx.range_m * SHARE]
            got = min(fits, key=lambda t: t.range_m) if fits else None
            if got is None:
                got = _SHARED[key, idx.range_m] = HopTable(idx, idx.range_m)
            _TABLES[idx] = got
            if got in _RECENT:
                _RECENT.remove(got)
            _RECENT.append(got)
        return got


__all__ = ["HopTable", "TableReach", "hop_table"]
