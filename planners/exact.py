"""Back-end ``exact``: the reference optimum, a label-setting A* over (node, time, SoC).

The model is docs/energy.md and docs/plans.md. Between two landings the drone flies the shortest
path over the network (time and SoC are both proportional to length, so it is the fastest and the
cheapest). A *label* is a touchdown at a stop: node v, touchdown time a (= ``arrive_s``), SoC s
(= ``soc_arrive``), and the free gap [G0, G1] of v's pad that holds a (a stop's landed interval
must lie in one gap between busy windows; touching a window's endpoint is allowed). The source is
the root label: it lifts off at ``depart_s`` with the request's SoC and cannot charge or wait.

Dominance. Two touchdowns at v in the same gap, (a1, s1) and (a2, s2) with a1 <= a2, where
the first, staying landed and charging from a1 to a2, has at least s2 by a2 (on a pad without a
charger: s1 >= s2): the first can stay until any time the second can leave (its landed interval
[a1, d] stays inside the gap) and has at least the second's SoC at every such d (SoC after
charging is monotone in the start SoC and in the duration). So it dominates: every completion
of the second is a completion of the first. Labels in different gaps are not compared.

Which departures to try (the gas-station insight, with the CC-CV curve). From a label (v, a, s)
the drone may leave at any d in [a, G1]; f(d) = min(1, S_v(T_v(s) + d - a)) is its SoC then
(f(d) = s on a pad without charger), where T_v is the charging time from empty and S_v its
inverse. Fix the next stop m, reached over the shortest path: flight plus landing time c, SoC
cost E (flight plus ``stop_soc``), and one free gap [g0, g1] of m. Touchdown at m is
(d + c, f(d) - E); it is feasible for d in [d_lo, d_hi] with d_lo = max(a, the first d with
f(d) >= reserve + E, g0 - c) and d_hi = min(G1, g1 - c). What the rest of the plan can do from
m is described by the best SoC it can have when leaving m at each time d': over the feasible d
<= d' - c, maximise S_m(T_m(f(d) - E) + d' - c - d), i.e. maximise
g(d) = T_m(f(d) - E) - d (S_m is increasing). g is piecewise linear: its slope is
f'(d) T_m'(f(d) - E) - 1, which changes only where f changes slope (f(d) = knee, f(d) = 1) or
where T_m does (f(d) - E = knee). A piecewise-linear function on an interval has its maximum at
an end or at a breakpoint, so one of these departures is as good as any other, for every d':

    d_lo;  d_hi (when finite);  f(d) = cv_knee;  f(d) = 1;  f(d) = cv_knee + E.

d_lo covers "charge just enough to land at m with the reserve" (the classic gas-station
choice, and "charge nothing" when the SoC already suffices) and "charge until m stops being
busy" (the busy-window interaction: the waiting that a busy pad ahead forces is spent charging
here, since charging is never worse than waiting while below full). d_hi covers "stay until
this pad becomes busy" and "arrive at m as its gap closes". cv_knee + E is "arrive at m exactly
at the knee" (beyond it m's own charging slows, so buying more here can pay), cv_knee and 1 are
this pad's own slope changes. To the destination the only choice is the earliest d with
f(d) >= reserve + E_dest (nothing happens after arrival). Every label is expanded with these
departures to every node in range; by induction along any optimal plan, each of its touchdowns
is matched or dominated by a generated label (the frontier at m of the generated labels equals
the frontier of all departures from v, for every d'), and the search returns its arrival.

The one exception is the maximiser at the right end d = d' - c, a "touch-and-go" at m (landing
and lifting off at once, no wait, no charge). It is generated when d' - c is itself one of the
candidates above; it is not generated when its timing is set further downstream, i.e. when the
landing at m is used as a hover, burning ``stop_s`` only so that a later pad is free by then.
docs/plans.md has stops "to charge or to wait" and no hovering, so this search is exact over plans
whose stops charge or wait (and over touch-and-goes at candidate times), which is the model's
reading used throughout (see also planners/verify.py, which accepts either).

A* and termination. Labels are popped by a + h, with h an admissible lower bound on the time
left from a touchdown (node, SoC s): the time to the destination at full speed over the
distance left, plus the landings a full battery there cannot avoid on it (k of them, each
``stop_s``), plus the charging of the SoC still missing (that distance's energy, the reserve
and k x ``stop_soc``, minus s) at the fastest pad rate of the network: in CC only up to the
knee (from s here, from the reserve at each of the k later stops), the rest at the CV rate; the
minimum over every number of landings from k up is taken, since more stops can buy more CC
charging: that time is convex in the count, so k, k + 1, k + 2 and the two counts next to its
kink (where the CC room covers the SoC missing) hold the minimum. The distance left is the
shortest path to the destination over the network the search flies on (never less than the
straight line, all the weighted pass uses): every completion flies at least that far. Every
term is at most what any completion spends, so h is admissible. The search stops when the
best arrival found is no later than the smallest a + h left (A* optimality with an admissible
h; labels are never closed, only dominated).

Bounds. A search may be given a bound B and then drops every label whose a + h >= B, and every
rooftop that no plan arriving before B can fly over or land on: a plan flying over x flies at
least the straight lines source -> x -> destination, length L, so it arrives no earlier than
L / speed plus the charging of L's energy, the reserve (and ``stop_soc`` when it lands at x)
less the starting SoC at the fastest rate (plus ``stop_s`` when it lands). The rooftops left,
when they are few, form a subnetwork whose own shortest paths the search then uses (computed
per search, much cheaper than the full tables): every plan arriving before B flies only over
them, so its hops are shortest paths there too, and every distance there is a real path's.
Pruning by B never removes a label of a plan arriving before B. Hence a search bounded by B
that finds an arrival below B has found the optimum, and one that finds none has proved that
no plan beats B.

Which bounds. First trial bounds just above a floor on the trip (h at the source over the
largest trial's subnetwork): 8 % and 20 % above it, both on that one subnetwork
(``trials``); most requests end in the first, on a subnetwork of a few hundred rooftops. If
none does, the earliest arrival a trial found (a real plan) bounds the last search; if none
found any, incumbents: the ``paper`` heuristic's plan, then the same search with the
straight-line h inflated 1.5-fold (weighted A*: quick, within 1.5 x the optimum and usually
optimal), bounded by the first; the A* run bounded by the better of the two then proves or
improves it. ``max_labels`` caps the work; hitting it returns an ``Infeasible`` that says so,
never a silent answer.

Shared with ``paper`` (planners.search): node arrays, flat free gaps, cached reach tables.
Expansion is vectorised (a column per pad and gap, a row per departure; planners.exact_rules).
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planners.energy import DroneProfile, charge_time
from planners.exact_rules import breakpoints, charge_times, covers, trip_floor, undominated
from planners.paper import PaperPlanner
from planners.plan import Infeasible, Plan, PlanResult, Request, Stop
from planners.registry import register
from planners.search import (
    INF,
    NetworkIndex,
    check_request,
    deadline_reason,
    diagnose,
    network_index,
)
from planners.timeline import assemble, landing, stay, timed

_EPS = 1e-12  # float slack in feasibility tests (verify allows 1e-6)
_DOM = 1e-9  # dominance slack


@dataclass(slots=True)
class _Label:
    """A touchdown at a stop (or the root at the source) and how it was reached."""

    node: int
    gap: int
    arrive: float
    soc: float
    parent: int  # label id, -1 for the root
    dep: float  # lift-off time chosen at the parent
    dep_soc: float  # SoC at lift-off from the parent


class ExactPlanner:
    """The reference optimum on one network and profile.

    ``max_labels`` caps the labels of one search (then an ``Infeasible`` says so);
    ``upper_bound`` turns the bounds (trials, then paper and weighted A*) on or off; ``trials``
    are the trial bounds' margins over the trip's floor; ``weight`` is the weighted A*'s
    inflation (at most 1: no weighted pass); ``subnetwork`` is the largest share of the
    rooftops a bound may leave for the search to use a subnetwork's tables (0: always the full
    ones). None of them changes the answer, only how fast it comes.
    """

    name = "exact"

    def __init__(
        self, graph: Any, profile: DroneProfile, *, max_labels: int = 2_000_000,
        upper_bound: bool = True, weight: float = 1.5, subnetwork: float = 0.5,
        trials: tuple[float, ...] = (0.08, 0.2),
    ) -> None:
        self.idx: NetworkIndex = network_index(graph, profile)
        self.profile = profile
        self.max_labels = max_labels
        self.upper_bound = upper_bound
        self.weight = weight
        self.subnetwork = subnetwork
        self.trials = trials
        self._paper = PaperPlanner(graph, profile)
        self._curves: dict[float, tuple[list[float], list[float]]] = {}

    def plan(self, request: Request) -> PlanResult:
        """The earliest-arrival plan for ``request``, or why there is none."""
        return timed(self.name, request, self._plan)

    # -- the search ---------------------------------------------------------------------------

    def _plan(self, req: Request) -> Plan | Infeasible:
        idx = self.idx
        bad = check_request(idx, req, self.name)
        if bad is not None:
            return bad
        src, dst = idx.index[req.source], idx.index[req.destination]
        if src == dst:
            return stay(self.name, req)
        # Trial bounds just above a lower bound on the arrival: a search bounded by B that finds
        # an arrival below B has proved it optimal (everything it pruned could not beat B).
        # A trial that finds only a later arrival leaves it as the incumbent for the last search.
        base = self._trip_floor(req, src, dst)
        incumbent = INF
        steps = self.trials if self.upper_bound and math.isfinite(base) else ()

        def at(step: float) -> float:
            return req.depart_s + (base - req.depart_s) * (1 + step) + 1e-9

        # One subnetwork for every trial, the largest trial's: a search bounded by B may use
        # the tables of any subnetwork that holds every rooftop a plan before B can use (its
        # distances are real paths, no longer than the smaller one's), and the trials then
        # share the reach tables they compute instead of each building its own.
        shared = self._reach_for(req, src, dst, at(max(steps))) if steps else None
        top = at(max(steps)) if steps else INF
        if shared is not None and shared[1] is not None:
            # Every plan either stays in the subnetwork, so flies at least its distance to the
            # destination, or arrives after ``top``: the floor on that distance holds below it.
            on_net = float(shared[1](dst)[src])
            if math.isfinite(on_net) and on_net > idx.straight(src, dst):
                base = min(self._trip_floor(req, src, dst, on_net), top)
        for step in steps:
            trial = min(at(step), top)
            if trial >= incumbent:
                break
            tables = shared if shared is not None else self._reach_for(req, src, dst, trial)
            found = self._search(req, src, dst, weight=1.0, bound=trial, tables=tables)
            if isinstance(found, Infeasible):
                return found
            if found[1] is not None:
                if found[0] < trial:
                    return self._answer(req, found, dst, tables)
                incumbent = min(incumbent, found[0])
            if trial >= top:
                break
        bound = INF
        if math.isfinite(incumbent):
            bound = incumbent * (1 + 1e-9) + 1e-9
        elif self.upper_bound:
            # Incumbents (see the module docstring): the paper heuristic's plan, then weighted
            # A* bounded by it; the better arrival prunes the exact search.
            heur = self._paper.plan(req)
            first = heur.arrive_s * (1 + 1e-9) + 1e-9 if isinstance(heur, Plan) else INF
            bound = first
            if self.weight > 1.0:
                # Only an incumbent: the straight-line heuristic (no network distances) will do.
                got = self._search(req, src, dst, weight=self.weight, bound=first,
                                   tables=(self._reach_for(req, src, dst, first)[0], None))
                if isinstance(got, Infeasible):
                    return got
                if got[1] is None and first == INF:
                    # Nothing pruned that search (no incumbent), so it saw every undominated
                    # label: there is no plan at all.
                    return Infeasible(planner=self.name, reason=diagnose(idx, req))
                bound = min(got[0] * (1 + 1e-9) + 1e-9, first)
        tables = self._reach_for(req, src, dst, bound)
        found = self._search(req, src, dst, weight=1.0, bound=bound, tables=tables)
        if isinstance(found, Infeasible):
            return found
        return self._answer(req, found, dst, tables)

    def _answer(
        self, req: Request,
        found: tuple[float, tuple[int, float, float] | None, list[_Label]], dst: int,
        tables: tuple[Any, Any],
    ) -> Plan | Infeasible:
        """The plan of a finished search, or why there is none."""
        idx = self.idx
        best, best_end, labels = found
        if best_end is None:
            return Infeasible(planner=self.name, reason=diagnose(idx, req))
        if req.deadline_s is not None and best > req.deadline_s + 1e-9:
            return Infeasible(planner=self.name, reason=deadline_reason(req, best))
        return self._build(req, labels, best_end, dst, best, tables[0])

    def _trip_floor(self, req: Request, src: int, dst: int, length: float | None = None) -> float:
        """``trip_floor`` of this network: ``length`` defaults to the straight line."""
        idx = self.idx
        if length is None:
            length = idx.straight(src, dst)
        return trip_floor(self.profile, req, length, idx.drain(req.payload_kg), idx.max_rate)

    def _lower_bound(self, req: Request, src: int, dst: int, stop: bool) -> np.ndarray:
        """A lower bound on the arrival of any plan that flies over each node (lands there).

        Its flight is at least the straight lines source -> node -> destination (length L), and
        the SoC it uses (L x drain per metre, plus ``stop_soc`` for the landing, plus the
        reserve, less the starting SoC) must be charged at no more than the fastest pad rate.
        """
        idx, p = self.idx, self.profile
        length = (np.linalg.norm(idx.xyz - idx.xyz[src], axis=1)
                  + np.linalg.norm(idx.xyz - idx.xyz[dst], axis=1))
        per_m = idx.drain(req.payload_kg) / p.speed_mps
        deficit = np.maximum(length * per_m + p.reserve - req.soc
                             + (p.stop_soc if stop else 0.0), 0.0)
        rate = idx.max_rate
        charge = deficit / rate if rate > 0 else np.where(deficit > 0, INF, 0.0)
        out: np.ndarray = req.depart_s + length / p.speed_mps + charge
        return out + p.stop_s if stop else out

    def _reach_for(self, req: Request, src: int, dst: int, bound: float) -> tuple[Any, Any]:
        """The reach tables for a search bounded by ``bound``: the full cached ones, or those
        of the subnetwork that can still beat ``bound`` when that is small (a few hundred
        rooftops around the straight line, typically)."""
        idx = self.idx
        if not math.isfinite(bound) or self.subnetwork <= 0:
            return idx.reach, idx.distances_from
        keep = self._lower_bound(req, src, dst, stop=False) < bound
        keep[src] = keep[dst] = True
        if keep.sum() > self.subnetwork * len(keep):
            return idx.reach, idx.distances_from
        # No leg between landings flies further than a full battery with this payload.
        per_m = idx.drain(req.payload_kg) / self.profile.speed_mps
        return idx.reach_within(keep, (1.0 - self.profile.reserve) / per_m)

    def _search(
        self, req: Request, src: int, dst: int, *, weight: float, bound: float,
        tables: tuple[Any, Any] | None = None,
    ) -> tuple[float, tuple[int, float, float] | None, list[_Label]] | Infeasible:
        """Best-first search with priority a + weight x h; exact (A*) when weight is 1."""
        idx, p = self.idx, self.profile
        reach, distances = (idx.reach, idx.distances_from) if tables is None else tables
        speed, reserve = p.speed_mps, p.reserve
        per_m = idx.drain(req.payload_kg) / speed
        allow_wait = bool(idx.busy.any())  # landing only to wait pays only if some pad is busy
        has_busy = allow_wait
        gcount, gptr, glo, ghi = idx.gcount, idx.gptr, idx.glo, idx.ghi
        # Distance left to the destination: over the network (every completion flies at least
        # that), never less than the straight line.
        dxyz = np.linalg.norm(idx.xyz - idx.xyz[dst], axis=1)
        if distances is not None:
            dxyz = np.maximum(dxyz, distances(dst))
        # The rooftops where a stop can still beat the bound (the destination is no stop), and
        # the fastest charger among them: every plan that can beat the bound charges only there.
        stop_ok = self._lower_bound(req, src, dst, stop=True) < bound if math.isfinite(bound) \
            else np.ones(len(idx.ids), dtype=bool)
        stop_ok[dst] = False
        rates = idx.rate[stop_ok & idx.charger]
        max_rate = float(rates.max()) if len(rates) else 0.0

        inv_rate = 1.0 / max_rate if max_rate > 0 else INF
        inv_cv = inv_rate / p.cv_slow
        usable = 1.0 - reserve - p.stop_soc  # the most one more stop can add
        knee = p.cv_knee
        # Lower bound on the time left from a touchdown at each node with SoC s (admissible):
        # straight-line flight; the landings k that a full battery there cannot avoid (and any
        # k + 1, k + 2 that might charge faster), each stop_s; and charging the SoC still
        # missing at the fastest pad rate, in CC only up to the knee (from s here, from the
        # reserve at each later stop), the rest at the CV rate.
        fly = dxyz * per_m
        more = np.ceil(np.maximum(fly + reserve - 1.0, 0.0) / usable - 1e-12) if usable > 0 \
            else np.where(fly + reserve > 1.0, np.inf, 0.0)
        flight_left = dxyz / speed

        cc_stop = max(knee - reserve, 0.0)
        # The charging time is convex in the landings k (module docstring): the candidates are
        # more, more + 1, more + 2 and floor/ceil of the kink k* (never below more).
        gain = cc_stop - p.stop_soc

        def hv(nodes: np.ndarray, soc: np.ndarray) -> np.ndarray:
            soc = np.asarray(soc)
            f_n, m_n = fly[nodes], more[nodes]
            cc_here = np.maximum(knee - soc, 0.0)
            with np.errstate(invalid="ignore", divide="ignore"):
                kink = (f_n + reserve - soc - cc_here) / gain if gain > 0 else m_n + 0 * soc
                ks = np.empty((5, *np.broadcast_shapes(m_n.shape, soc.shape)))
                ks[0], ks[1], ks[2] = m_n, m_n + 1.0, m_n + 2.0
                ks[3], ks[4] = np.maximum(np.floor(kink), m_n), np.maximum(np.ceil(kink), m_n)
                need = np.maximum(f_n + reserve + ks * p.stop_soc - soc, 0.0)
                cc = np.minimum(need, cc_here + ks * cc_stop)
                t = ks * p.stop_s + cc * inv_rate + (need - cc) * inv_cv
                out = flight_left[nodes] + np.where(need > 0, t, ks * p.stop_s).min(axis=0)
            return np.where(np.isnan(out), INF, out)  # 0 x inf: no charger anywhere

        def alive(arr: np.ndarray, hval: np.ndarray) -> np.ndarray:
            """Which of these labels may still beat the best found and the bound."""
            return (arr + weight * hval < best) & (arr + hval < bound)

        fly_l, more_l, left_l = fly.tolist(), more.tolist(), flight_left.tolist()

        def h(node: int, soc: float) -> float:
            """``hv`` for one label, in plain floats (the busy-pad path calls it per label)."""
            cc_here = max(knee - soc, 0.0)
            best_t = INF
            m = more_l[node]
            ks = [m, m + 1.0, m + 2.0]
            if gain > 0 and math.isfinite(fly_l[node]):
                kink = (fly_l[node] + reserve - soc - cc_here) / gain
                ks += [max(math.floor(kink), m), max(math.ceil(kink), m)]
            for k in ks:
                need = max(fly_l[node] + reserve + k * p.stop_soc - soc, 0.0)
                if need <= 0:
                    t = k * p.stop_s
                else:
                    cc = min(need, cc_here + k * cc_stop)
                    t = k * p.stop_s + cc * inv_rate + (need - cc) * inv_cv
                best_t = min(best_t, t)
            out = left_l[node] + best_t
            return INF if math.isnan(out) else out

        best = INF
        best_end: tuple[int, float, float] | None = None  # (label, lift-off, SoC) into dest

        # Labels are made when popped: a push is a heap entry, checked for dominance at the pop
        # against the labels expanded at that pad and gap (most entries are never popped).
        labels: list[_Label] = []
        front: dict[tuple[int, int], list[int]] = {}
        Entry = tuple[float, float, float, int, int, int, float, float, int, float, float]
        heap: list[Entry] = [(req.depart_s + weight * h(src, req.soc), -req.depart_s, -req.soc,
                              0, src, 0, req.depart_s, req.soc, -1, 0.0, 0.0)]
        pushed = 0

        def push(node: int, gap: int, arrive: float, soc: float, parent: int, dep: float,
                 dep_soc: float, f: float) -> None:
            nonlocal pushed
            key_f = arrive + weight * (f - arrive)  # the priority
            if key_f >= best or f >= bound:
                return
            pushed += 1
            heapq.heappush(heap, (key_f, -arrive, -soc, pushed, node, gap, arrive, soc, parent,
                                  dep, dep_soc))

        def admit(node: int, gap: int, arrive: float, soc: float) -> bool:
            """Whether no expanded label at this pad and gap dominates this touchdown."""
            charges = bool(idx.charger[node])
            rate = float(idx.rate[node])
            for k in front.get((node, gap), ()):
                other = labels[k]
                if other.arrive <= arrive + _DOM and covers(p, charges, rate, other.arrive,
                                                            other.soc, arrive, soc):
                    return False
            return True

        while heap:
            f, _, _, _, v, gap, a, s, parent, dep0, dep_soc0 = heapq.heappop(heap)
            if f >= best:
                break
            if parent >= 0 and not admit(v, gap, a, s):
                continue
            if pushed > self.max_labels:
                msg = (f"exact search gave up after {self.max_labels} labels; raise max_labels "
                       f"or use another planner")
                return Infeasible(planner=self.name, reason=msg)
            lid = len(labels)
            lab = _Label(v, gap, a, s, parent, dep0, dep_soc0)
            labels.append(lab)
            if parent >= 0:  # the root cannot wait or charge: it dominates no landing there
                front.setdefault((v, gap), []).append(lid)
            root = parent < 0
            table = reach(v)
            charger = bool(idx.charger[v]) and not root
            rate = float(idx.rate[v])
            g1 = INF if root else idx.gaps[v][gap][1]

            # Straight to the destination, charging just enough.
            dd = table.distance_to(dst)
            if math.isfinite(dd):
                need = reserve + dd * per_m
                dep: float | None = None
                if s >= need - _EPS:
                    dep = a
                elif charger and need <= 1.0 + _EPS:
                    dep = a + charge_time(p, s, need, rate)
                if dep is not None and dep <= g1 + _EPS:
                    arr = dep + dd / speed
                    if arr < best:
                        best, best_end = arr, (lid, dep, max(s, min(need, 1.0)))

            nodes, dist = table.nodes, table.dist
            sel = stop_ok[nodes]
            if not allow_wait:
                sel &= idx.charger[nodes]
            nodes, dist = nodes[sel], dist[sel]
            cost_e = dist * per_m + p.stop_soc
            cost_t = dist / speed + p.stop_s
            top = 1.0 if charger else s
            ok = top - cost_e >= reserve - _EPS
            # A lower bound on every candidate towards each pad: the charging to reach it with
            # the reserve is unavoidable, and no candidate lands with more than top - E.
            ok &= alive(a + cost_t, flight_left[nodes])  # cheap first cut
            nodes, cost_e, cost_t = nodes[ok], cost_e[ok], cost_t[ok]
            must = np.maximum(reserve + cost_e - s, 0.0) / rate if charger else 0.0
            ok = alive(a + must + cost_t, hv(nodes, top - cost_e))
            nodes, cost_e, cost_t = nodes[ok], cost_e[ok], cost_t[ok]
            if not len(nodes):
                continue
            # One column per (pad, free gap) pair: a never-busy pad has the one gap (-inf, inf).
            cnt = gcount[nodes]
            if has_busy and int(cnt.sum()) != len(nodes):
                pos = np.repeat(np.arange(len(nodes)), cnt)
                first_col = np.cumsum(cnt) - cnt
                gi = np.arange(len(pos)) - first_col[pos]
                nodes, cost_e, cost_t = nodes[pos], cost_e[pos], cost_t[pos]
                flat = gptr[nodes] + gi
            else:
                gi = np.zeros(len(nodes), dtype=np.int64)
                flat = gptr[nodes]
            deps, socs = self._candidates(lab, root, charger, rate, g1, cost_e, cost_t,
                                          glo[flat], ghi[flat])
            arr_m = deps + cost_t
            soc_m = socs - cost_e
            with np.errstate(invalid="ignore"):
                good = np.isfinite(deps) & (soc_m >= reserve - _EPS)
                h_m = hv(nodes, soc_m)  # broadcast over the candidate kinds
                f_m = arr_m + h_m
                good &= alive(arr_m, h_m)
            cols = np.flatnonzero(good.any(axis=0))
            if not len(cols):
                continue
            good, arr_m, soc_m = good[:, cols], arr_m[:, cols], soc_m[:, cols]
            deps, socs, f_m = deps[:, cols], socs[:, cols], f_m[:, cols]
            pn_c, gi = nodes[cols], gi[cols]
            if len(deps) > 1:
                good = undominated(p, good, arr_m, soc_m, idx.charger[pn_c], idx.rate[pn_c])
            rk, ck = np.nonzero(good)
            for m, g, ar, so, de, sg, fv in zip(
                    pn_c[ck].tolist(), gi[ck].tolist(), arr_m[rk, ck].tolist(),
                    soc_m[rk, ck].tolist(), deps[rk, ck].tolist(), socs[rk, ck].tolist(),
                    f_m[rk, ck].tolist(), strict=True):
                push(m, g, ar, so, lid, de, sg, fv)

        return best, best_end, labels

    def _candidates(
        self, lab: _Label, root: bool, charger: bool, rate: float, g1: float,
        cost_e: np.ndarray, cost_t: np.ndarray, lo: np.ndarray, hi: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Candidate (lift-off time, SoC) rows towards each (pad, free gap [lo, hi]) column.

        The departures of the module docstring, vectorised: d_lo, d_hi, and the times at which
        this pad's SoC reaches cv_knee + E, cv_knee and 1 strictly between them; a row holds
        infinity where its candidate does not exist. The root lifts off at once or not at all.
        """
        p = self.profile
        a, s = lab.arrive, lab.soc
        need = p.reserve + cost_e
        if root:
            arr = a + cost_t
            ok = (lo - _EPS <= arr) & (arr <= hi + _EPS) & (s - cost_e >= p.reserve - _EPS)
            return np.where(ok, a, np.inf)[None, :], np.full((1, len(cost_e)), s)
        enough = s >= need - _EPS
        if charger:
            first = np.where(enough, a, np.where(need <= 1.0 + _EPS,
                                                 a + charge_times(p, rate, s, need), np.inf))
        else:
            first = np.where(enough, a, np.inf)
        d_lo = np.maximum(first, lo - cost_t)
        d_hi = np.minimum(g1, hi - cost_t)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(d_lo) & (d_lo <= d_hi + _EPS)
            row_lo = np.where(ok, d_lo, np.inf)
            row_hi = np.where(ok & np.isfinite(d_hi) & (d_hi > d_lo + _EPS), d_hi, np.inf)
        if not charger:
            n = len(cost_e)
            return np.stack([row_lo, row_hi]), np.full((2, n), s)
        xs, ts = self._curve(rate)
        t_s = float(np.interp(s, xs, ts))

        def soc_at(dep: np.ndarray) -> np.ndarray:
            with np.errstate(invalid="ignore"):
                return np.interp(t_s + (dep - a), ts, xs)

        soc_lo = np.where(d_lo > first, soc_at(row_lo), np.minimum(np.maximum(s, need), 1.0))
        deps = [row_lo, row_hi]
        socs = [soc_lo, soc_at(row_hi)]
        n = len(cost_e)
        for lev in (p.cv_knee + cost_e, np.full(n, p.cv_knee), np.ones(n)):
            t = a + (np.interp(lev, xs, ts) - t_s)
            with np.errstate(invalid="ignore"):
                use = ok & (s < lev) & (lev <= 1.0) & (d_lo + _EPS < t) & (t < d_hi - _EPS)
            deps.append(np.where(use, t, np.inf))
            socs.append(lev)
        return np.stack(deps), np.stack(socs)

    def _curve(self, rate: float) -> tuple[list[float], list[float]]:
        """T's breakpoints (SoC, seconds from empty) on a pad of ``rate``, from planners.energy."""
        got = self._curves.get(rate)
        if got is None:
            got = self._curves[rate] = breakpoints(self.profile, rate)
        return got

    # -- the answer ---------------------------------------------------------------------------

    def _build(
        self, req: Request, labels: list[_Label], end: tuple[int, float, float], dst: int,
        arrival: float, reach: Any,
    ) -> Plan:
        """Walk the labels back into a plan."""
        idx, p = self.idx, self.profile
        lid, dep, dep_soc = end
        chain: list[tuple[_Label, float, float]] = []  # (label, its lift-off, its lift-off SoC)
        while lid >= 0:
            lab = labels[lid]
            chain.append((lab, dep, dep_soc))
            dep, dep_soc, lid = lab.dep, lab.dep_soc, lab.parent
        chain.reverse()
        stops: list[Stop] = []
        path: list[int] = [chain[0][0].node]
        for k, (lab, lift, lift_soc) in enumerate(chain):
            nxt = chain[k + 1][0].node if k + 1 < len(chain) else dst
            path += reach(lab.node).path_to(nxt)[1:]
            if k == 0:
                continue
            stops.append(landing(p, idx.ids[lab.node], arrive_s=lab.arrive, soc_arrive=lab.soc,
                                 soc_depart=lift_soc, charge_per_s=float(idx.rate[lab.node]),
                                 depart_s=lift))
        length = sum(float(idx.csr[a, b]) for a, b in itertools.pairwise(path))
        last = chain[-1]
        dd = reach(last[0].node).distance_to(dst)
        soc_end = last[2] - dd * idx.drain(req.payload_kg) / p.speed_mps
        return assemble(self.name, req, [idx.ids[i] for i in path], stops, arrive_s=arrival,
                        flight_s=length / p.speed_mps, soc_arrive=soc_end)


@register("exact", "reference optimum: label-setting A* over (node, time, SoC), exact CC-CV")
def make_exact(graph: Any, profile: DroneProfile) -> ExactPlanner:
    """The ``exact`` back-end for ``graph`` and ``profile``."""
    return ExactPlanner(graph, profile)


__all__ = ["ExactPlanner", "make_exact"]
