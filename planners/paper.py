"""Back-end ``paper``: the seed paper's greedy heuristic (Alkouz et al.), in our words below.

At the current node: if the destination is reachable on the current charge along the shortest
path with no stop, fly there. Otherwise move to the best *neighbour*, charge there, and repeat.

- A neighbour is a rooftop with a charger that the drone can reach on its current charge over
  the network (shortest path, passing over other rooftops without landing) and land on with at
  least the reserve left after ``stop_soc``, and that is strictly closer to the destination in a
  straight line than the current node. The last condition is the progress rule: the straight-line
  distance falls at every stop, so the heuristic ends after at most one stop per rooftop.
- The best neighbour minimises travel time (flight plus ``stop_s``) + recharge time (to full)
  + a progress term: the straight-line time from it to the destination at full speed, plus the
  charging (at the profile's rate) and landings that a full battery from there cannot avoid on
  that straight line. This is the seed's "travel plus recharge time"; the progress term makes it
  head somewhere and keeps it from hopping between near neighbours.
- There it charges "to full, or enough": just enough to reach the destination with the reserve
  when a full battery can, else to full.
- Busy windows are handled by waiting: a neighbour busy at touchdown is reached by waiting at the
  current stop (landed, so within its own free gap) until touchdown falls at the window's end; at
  the source the drone cannot wait, so such a neighbour is skipped. A stop whose pad becomes busy
  before the charge completes charges until then and lifts off.

It is deliberately greedy and may be suboptimal (``exact`` is the reference). Speed: a step
needs the network distances from the current rooftop, and a full-range Dijkstra (the reach table
of planners.search, ~1.5 ms on 5,000 buildings) per new rooftop made the first pass slow. When
every edge is the straight line between its rooftops (as maps/ builds them), a step instead
scores every rooftop at once with its edge length or straight-line floor; the pick is usually a
joined rooftop that no floor comes near, and otherwise the few rivals get exact distances from a
Dijkstra over the thin ellipsoid their routes must stay in. The plans are those of the reach
tables, bit for bit (tests); cached reach tables and small networks still use them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from scipy.sparse.csgraph import dijkstra

from planners.energy import DroneProfile, charge_time, soc_after_charge, time_from_empty
from planners.plan import Infeasible, Plan, PlanResult, Request, Stop
from planners.registry import register
from planners.search import (
    NetworkIndex,
    check_request,
    deadline_reason,
    diagnose,
    gap_of,
    network_index,
)
from planners.timeline import assemble, stay, timed

_EPS = 1e-12


class PaperPlanner:
    """The seed's heuristic on one network and profile."""

    name = "paper"

    def __init__(self, graph: Any, profile: DroneProfile) -> None:
        self.idx: NetworkIndex = network_index(graph, profile)
        self.profile = profile
        # Every edge as long as the straight line between its rooftops (as maps/ builds them):
        # then the straight line bounds any route from below and an edge is the shortest route
        # between its ends, which lets a step skip the reach table (see _step).
        csr = self.idx.csr
        rows = np.repeat(np.arange(csr.shape[0]), np.diff(csr.indptr))
        line = np.linalg.norm(self.idx.xyz[rows] - self.idx.xyz[csr.indices], axis=1)
        self.straight = bool(np.all(np.abs(csr.data - line) <= 1e-9 * np.maximum(line, 1.0)))
        self._xt = np.ascontiguousarray(self.idx.xyz.T)
        self._sorted = bool(csr.has_sorted_indices)
        self._lines: dict[int, np.ndarray] = {}
        self._pairs: dict[tuple[int, int], tuple[float, list[int], float]] = {}
        # T(soc) at rate 1 at its breakpoints (0, knee, 1): recharge times interpolate it.
        self._xs = [0.0, profile.cv_knee, 1.0]
        self._ts = np.array([time_from_empty(profile, x, 1.0) for x in self._xs])

    def _line(self, i: int) -> np.ndarray:
        """Straight-line metres from node ``i`` to every node (a few recent ones cached)."""
        got = self._lines.get(i)
        if got is None:
            if len(self._lines) >= 64:
                self._lines.pop(next(iter(self._lines)))
            d = self._xt - self._xt[:, i:i + 1]
            got = self._lines[i] = np.sqrt(np.einsum("ij,ij->j", d, d))
        return got

    def plan(self, request: Request) -> PlanResult:
        """A plan by the greedy rule, or why it found none."""
        return timed(self.name, request, self._plan)

    def _plan(self, req: Request) -> Plan | Infeasible:
        idx, p = self.idx, self.profile
        bad = check_request(idx, req, self.name)
        if bad is not None:
            return bad
        if req.source == req.destination:
            return stay(self.name, req)  # as every back-end: delivered where it stands
        src, dst = idx.index[req.source], idx.index[req.destination]
        speed, reserve = p.speed_mps, p.reserve
        per_m = idx.drain(req.payload_kg) / speed
        cur, t, soc = src, req.depart_s, req.soc  # t: when the drone can lift off from cur
        gap_end = math.inf  # latest lift-off from cur (its pad's free gap)
        path = [src]
        stops: list[Stop] = []
        to_dst = self._line(dst)  # straight-line metres left
        length = 0.0
        while cur != dst:
            at_source = cur == src and not stops
            step = self._step(cur, dst, t, soc, gap_end, per_m, to_dst, at_source=at_source)
            if step is None:  # too many candidates to settle without the reach table
                step = self._reach_step(cur, dst, t, soc, gap_end, per_m, to_dst,
                                        at_source=at_source)
            dd, dpath, pick = step
            if math.isfinite(dd) and soc - dd * per_m >= reserve - _EPS:
                path += dpath[1:]
                length += dd
                arrive = t + dd / speed
                if req.deadline_s is not None and arrive > req.deadline_s + 1e-9:
                    return Infeasible(planner=self.name, reason=deadline_reason(req, arrive))
                return assemble(self.name, req, [idx.ids[i] for i in path], stops,
                                arrive_s=arrive, flight_s=length / speed,
                                soc_arrive=soc - dd * per_m)
            if pick is None:
                here = idx.ids[cur]
                why = (f"the paper heuristic is stuck at {here!r} with soc {soc:.3f}: no charging "
                       f"pad in reach is closer to the destination (another planner may find a "
                       f"plan)")
                return Infeasible(planner=self.name, reason=diagnose(idx, req, fallback=why))
            m, dist, lift, arrive, hop = pick
            if stops and lift > t + _EPS:  # wait at the current stop for m to be free
                stops[-1] = dataclasses.replace(stops[-1], wait_s=stops[-1].wait_s + (lift - t),
                                                depart_s=lift)
            path += hop[1:]
            length += dist
            soc_in = soc - dist * per_m - p.stop_soc
            rate = float(idx.rate[m])
            gaps = idx.gaps[m]
            gap_end = gaps[gap_of(gaps, arrive)][1]
            far = (1.0 - reserve) / per_m
            dm = math.inf
            if not self.straight:
                dm = idx.reach(m).distance_to(dst)
            elif to_dst[m] <= far * (1 + 1e-9):
                dm = self._distance(m, dst, far)[0]
            target = 1.0
            if math.isfinite(dm) and reserve + dm * per_m <= 1.0:
                target = max(soc_in, reserve + dm * per_m)
            charge = charge_time(p, soc_in, target, rate)
            if arrive + charge > gap_end:  # the pad becomes busy first: charge until then
                charge = max(gap_end - arrive, 0.0)
                target = soc_after_charge(p, soc_in, charge, rate)
            stops.append(Stop(node=idx.ids[m], arrive_s=arrive, soc_arrive=soc_in, wait_s=0.0,
                              charge_s=charge, depart_s=arrive + charge, soc_depart=target))
            cur, t, soc = m, arrive + charge, target
        msg = "the paper heuristic reached the destination as a stop"  # unreachable by the rule
        return Infeasible(planner=self.name, reason=msg)

    def _reach_step(
        self, cur: int, dst: int, t: float, soc: float, gap_end: float, per_m: float,
        to_dst: np.ndarray, *, at_source: bool,
    ) -> tuple[float, list[int], tuple[int, float, float, float, list[int]] | None]:
        """One step from the reach table of ``cur``: (metres to dst, its path, the pick)."""
        reach = self.idx.reach(cur)
        dd = reach.distance_to(dst)
        dpath = reach.path_to(dst) if math.isfinite(dd) else []
        if math.isfinite(dd) and soc - dd * per_m >= self.profile.reserve - _EPS:
            return dd, dpath, None
        pick = self._neighbour(reach.nodes, reach.dist, cur, dst, t, soc, gap_end, per_m,
                               to_dst, at_source=at_source)
        if pick is None:
            return dd, dpath, None
        return dd, dpath, (*pick, reach.path_to(pick[0]))

    def _step(
        self, cur: int, dst: int, t: float, soc: float, gap_end: float, per_m: float,
        to_dst: np.ndarray, *, at_source: bool,
    ) -> tuple[float, list[int], tuple[int, float, float, float, list[int]] | None] | None:
        """The same step as :meth:`_reach_step` without a full-range Dijkstra, or None.

        With straight-line edges a neighbour joined to ``cur`` by an edge is reached by it, and
        every other one is at least its straight line away; the score grows with the distance,
        so only the few others whose straight-line score beats the best joined one need their
        network distance, from a Dijkstra over the thin ellipsoid that holds their routes
        (:meth:`_distances`). None when there are too many of them (the reach table is then
        cheaper), when the edges are not straight lines, when the reach table of ``cur`` is
        already cached, or when the network is small (``small_nnz``).
        """
        idx, p = self.idx, self.profile
        if not self.straight or idx.has_reach(cur) or idx.csr.nnz <= self.small_nnz:
            return None
        line = self._line(cur)
        budget = min((soc - p.reserve + _EPS) / per_m, idx.range_m * (1 + 1e-12))
        dd: float = math.inf
        dpath: list[int] = []
        if line[dst] <= budget * (1 + 1e-9):
            dd, dpath = self._distance(cur, dst, budget, line)
            if math.isfinite(dd) and soc - dd * per_m >= p.reserve - _EPS:
                return dd, dpath, None
        adj, adj_d = self._joined(cur)
        # Everyone's score floor at once (exact for the joined rooftops): when the lowest is a
        # joined rooftop with a free pad and no other floor comes near it, it is the pick.
        here = np.linalg.norm(idx.xyz[cur] - idx.xyz[dst])
        floor = line * (1 - 1e-9)
        floor[adj] = adj_d
        ok = idx.charger & (soc - floor * per_m - p.stop_soc >= p.reserve - _EPS) & (to_dst < here)
        ok[[cur, dst]] = False
        cand = np.flatnonzero(ok)
        if len(cand):
            base = self._base_score(floor[cand], to_dst[cand], cand, soc, per_m)
            k = int(np.argmin(base))
            m, top = int(cand[k]), float(base[k])
            a = int(np.searchsorted(adj, m))
            if a < len(adj) and adj[a] == m and not idx.busy[m] and math.isfinite(top):
                base[k] = math.inf
                if len(base) == 1 or float(base.min()) > top + 1e-9 * max(1.0, abs(top)):
                    cd = float(adj_d[a])
                    return dd, dpath, (m, cd, t, t + (cd / p.speed_mps + p.stop_s), [cur, m])
        best = self._neighbour(adj, adj_d, cur, dst, t, soc, gap_end, per_m, to_dst,
                               at_source=at_source, scores=True)
        top = math.inf if best is None else best[4]
        # The others that could beat it: their straight-line score is a lower bound.
        low = line * (1 - 1e-9)
        ok = idx.charger & (soc - low * per_m - p.stop_soc >= p.reserve - _EPS) & (to_dst < here)
        ok[adj] = False
        ok[[cur, dst]] = False
        others = np.flatnonzero(ok)
        if len(others):
            bound = self._base_score(low[others], to_dst[others], others, soc, per_m)
            others = others[bound <= top + 1e-9 * max(1.0, abs(top))]
        if len(others) == 0:
            if best is None:
                return dd, dpath, None
            m = best[0]
            return dd, dpath, (m, best[1], best[2], best[3], [cur, m])
        if len(others) > self.max_exact:
            return None
        far = (soc - p.reserve - p.stop_soc + _EPS) / per_m
        got = self._distances(cur, others, min(far, idx.range_m * (1 + 1e-12)), line)
        found = [(int(j), d) for j, (d, _) in zip(others, got, strict=True) if math.isfinite(d)]
        nodes = np.array([*adj.tolist(), *(j for j, _ in found)], dtype=np.int64)
        dist = np.array([*adj_d.tolist(), *(d for _, d in found)], dtype=np.float64)
        srt = np.argsort(nodes, kind="stable")
        pick = self._neighbour(nodes[srt], dist[srt], cur, dst, t, soc, gap_end, per_m,
                               to_dst, at_source=at_source)
        if pick is None:
            return dd, dpath, None
        m = pick[0]
        routes = {j: got[k][1] for k, j in enumerate(others.tolist())}
        return dd, dpath, (*pick, routes.get(m) or [cur, m])

    def _joined(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """The rooftops joined to ``i`` by an edge (sorted) and the edge lengths."""
        csr = self.idx.csr
        lo, hi = csr.indptr[i], csr.indptr[i + 1]
        adj, adj_d = csr.indices[lo:hi], csr.data[lo:hi]
        if not self._sorted:
            order = np.argsort(adj, kind="stable")
            adj, adj_d = adj[order], adj_d[order]
        return adj.astype(np.int64), adj_d

    max_exact = 24  # more rivals than this: the full reach table is cheaper
    # A network this small (directed edges) searches faster than the fast step's array work,
    # and its reach tables are cached for later requests: it always uses them.
    small_nnz = 20_000

    def _base_score(self, dist: np.ndarray, ahead: np.ndarray, nodes: np.ndarray, soc: float,
                    per_m: float) -> np.ndarray:
        """Travel + recharge + progress of landing at ``nodes`` ``dist`` metres away."""
        p = self.profile
        travel = dist / p.speed_mps + p.stop_s
        xs, ts = self._xs, self._ts
        recharge = (ts[-1] - np.interp(soc - dist * per_m - p.stop_soc, xs, ts)) / \
            self.idx.rate[nodes]
        left = np.maximum(ahead * per_m + p.reserve - 1.0, 0.0)
        usable = max(1.0 - p.reserve - p.stop_soc, 1e-9)
        ahead_s = ahead / p.speed_mps + left / p.charge_per_s + np.ceil(left / usable) * p.stop_s
        out: np.ndarray = travel + recharge + ahead_s
        return out

    def _distance(self, i: int, j: int, bound: float,
                  line: np.ndarray | None = None) -> tuple[float, list[int]]:
        """Network metres and route i -> j when at most ``bound``, else (inf, []).

        Cached per pair: a stop's "enough to reach the destination" question and the next
        step's "can it fly there now" are the same search with two bounds.
        """
        got = self._pairs.get((i, j))
        if got is not None:
            d, route, old = got
            if d <= bound:
                return d, route
            if bound <= old or math.isfinite(d):
                return math.inf, []
        if len(self._pairs) >= 256:
            self._pairs.pop(next(iter(self._pairs)))
        d, route = self._distances(i, np.array([j]), bound, line)[0]
        self._pairs[(i, j)] = (d, route, bound)
        return d, route

    def _distances(self, i: int, targets: np.ndarray, bound: float,
                   line: np.ndarray | None = None) -> list[tuple[float, list[int]]]:
        """Network metres and routes from ``i`` to ``targets``, each (inf, []) past ``bound``.

        A route no longer than L from i to j stays inside the ellipsoid of the rooftops v with
        |v - i| + |v - j| <= L (the straight line bounds every leg from below). L is the
        bound, or less: the best route through one common neighbour, or the edge itself. The
        Dijkstra runs over the union of these ellipsoids only, a few dozen rooftops.
        """
        idx = self.idx
        csr = idx.csr
        if line is None:
            line = self._line(i)
        out: list[tuple[float, list[int]]] = [(math.inf, [])] * len(targets)
        live = [j for j in targets.tolist() if line[j] <= bound * (1 + 1e-9)]
        if not live:
            return out
        lo, hi = csr.indptr[i], csr.indptr[i + 1]
        one = np.full(len(line), math.inf)
        one[csr.indices[lo:hi]] = csr.data[lo:hi]
        keep = np.zeros(len(line), dtype=bool)
        keep[i] = True
        for j in live:
            a, b = csr.indptr[j], csr.indptr[j + 1]
            two = one[csr.indices[a:b]] + csr.data[a:b]
            cap = min(bound, float(one[j]), float(two.min()) if len(two) else math.inf)
            keep |= line + self._line(j) <= cap * (1 + 1e-9) + 1e-6
            keep[j] = True
        sub = np.flatnonzero(keep)
        local = np.searchsorted(sub, i)
        dist, pred = dijkstra(csr[sub][:, sub], directed=True, indices=int(local),
                              return_predecessors=True)
        for k, j in enumerate(targets.tolist()):
            if j not in live:
                continue
            at = int(np.searchsorted(sub, j))
            d = float(dist[at])
            if not d <= bound:
                continue
            route = [at]
            while route[-1] != local:
                route.append(int(pred[route[-1]]))
            out[k] = (d, [int(sub[r]) for r in reversed(route)])
        return out

    def _neighbour(
        self, nodes: np.ndarray, dist: np.ndarray, cur: int, dst: int, t: float, soc: float,
        gap_end: float, per_m: float, to_dst: np.ndarray, *, at_source: bool,
        scores: bool = False,
    ) -> Any:
        """The best neighbour: (node, path metres, lift-off from cur, touchdown), or None.

        ``scores=True`` appends its score (the smallest) to the tuple.
        """
        idx, p = self.idx, self.profile
        here = np.linalg.norm(idx.xyz[cur] - idx.xyz[dst])
        soc_in = soc - dist * per_m - p.stop_soc
        ahead = to_dst[nodes]
        ok = idx.charger[nodes] & (soc_in >= p.reserve - _EPS) & (ahead < here) & (nodes != dst)
        if not ok.any():
            return None
        cand, cd, cs, ca = nodes[ok], dist[ok], soc_in[ok], ahead[ok]
        travel = cd / p.speed_mps + p.stop_s
        # Recharge time to full, T(1) - T(soc_in): T is piecewise linear in SoC (breakpoints 0,
        # knee, 1) and scales as 1 / rate, so planners.energy's T at rate 1 interpolates it.
        xs, ts = self._xs, self._ts
        recharge = (ts[-1] - np.interp(cs, xs, ts)) / idx.rate[cand]
        # Progress term: the straight-line time left, and the charging and landings that a full
        # battery from there cannot avoid (at the profile's rate), so the greedy step does not
        # favour many short hops.
        left = np.maximum(ca * per_m + p.reserve - 1.0, 0.0)
        usable = max(1.0 - p.reserve - p.stop_soc, 1e-9)
        ahead_s = ca / p.speed_mps + left / p.charge_per_s + np.ceil(left / usable) * p.stop_s
        score = travel + recharge + ahead_s
        lift = np.full(len(cand), t)
        touch = t + travel
        bk = np.flatnonzero(idx.busy[cand])
        if len(bk):
            # Busy pads, vectorised over their free gaps: is touchdown inside one, and if not,
            # when does the next one open?
            m, tk = cand[bk], touch[bk]
            cnt = idx.gcount[m]
            pos = np.repeat(np.arange(len(bk)), cnt)
            flat = idx.gptr[m][pos] + (np.arange(len(pos)) - (np.cumsum(cnt) - cnt)[pos])
            lo, hi, tt = idx.glo[flat], idx.ghi[flat], tk[pos]
            inside = np.zeros(len(bk), dtype=bool)
            np.logical_or.at(inside, pos, (lo <= tt) & (tt <= hi))
            free_at = np.full(len(bk), np.inf)
            np.minimum.at(free_at, pos, np.where(lo > tt, lo, np.inf))
            # Busy at touchdown: lift off later so that touchdown is at the window's end.
            late = ~inside
            bk, free_at = bk[late], free_at[late]
            later = free_at - travel[bk]
            drop = np.full(len(bk), True) if at_source else later > gap_end + _EPS
            score[bk[drop]] = np.inf
            keep = bk[~drop]
            lift[keep], touch[keep] = later[~drop], free_at[~drop]
            score[keep] += later[~drop] - t
        k = int(np.argmin(score))
        if not np.isfinite(score[k]):
            return None
        if scores:
            return int(cand[k]), float(cd[k]), float(lift[k]), float(touch[k]), float(score[k])
        return int(cand[k]), float(cd[k]), float(lift[k]), float(touch[k])


@register("paper", "the seed paper's greedy heuristic: fly if reachable, else best neighbour")
def make_paper(graph: Any, profile: DroneProfile) -> PaperPlanner:
    """The ``paper`` back-end for ``graph`` and ``profile``."""
    return PaperPlanner(graph, profile)
