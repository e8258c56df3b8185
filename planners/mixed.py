"""The ``mixed`` back-end: A* candidate paths, then a cvxpy/OSQP LP for charge levels and waits.

How it plans a request (the plan semantics of docs/plans.md):

1. **Candidate paths.** ``networkx.astar_path`` over edge length (flight time at constant
   speed), with the straight-line distance as heuristic, on the network seen through a weight
   function that hides every edge the drone cannot fly on one battery with this payload (edges
   leaving the source are judged on the request's SoC; when no edge is that long, the plain
   ``length`` attribute is the weight, which is much faster; the penalised re-runs take every
   node's network distance to the destination, one scipy Dijkstra, as a consistent heuristic,
   so they expand a few nodes beyond the path). The fastest path comes first;
   ``candidates - 1`` alternatives come lazily from re-running A* with the edges already used
   penalised (``penalty``), never ``shortest_simple_paths``; none are tried once the best plan
   needs no stop (the fastest flight cannot be beaten) or when an alternative's flight alone is
   later than the best plan.
2. **Stops (binary part, decided in the candidate stage).** On each candidate path a small DP
   picks where to land: it assumes the "just enough" policy (charge at each stop exactly what
   the next leg needs), which is optimal for one charging rate without busy windows, and keeps
   Pareto labels (time, SoC on arrival) per position. The positions are the path's chargers and,
   per hop, the ``detours`` chargers next to both ends with the shortest detour ("ladder" DP,
   ``detour_path``): the best split of a long trip often lands just off the A* path. The
   detours the best stop set uses are spliced into the path (``reroute=True`` also tries the
   path re-flown as A* shortest paths between the stops it picks).
   **Relocation.** When the best plan is not provably within ``good_enough`` of a lower bound
   (shortest flight, fewest possible stops, all charging at the fastest CC rate), up to
   ``relocate`` passes of coordinate descent move each stop to the best charger between its
   neighbouring stops: ``scipy.sparse.csgraph.dijkstra`` from both neighbours gives every
   rooftop's route distance, and the "just enough" cost of landing there is evaluated for all
   rooftops at once (busy pads too, first; their windows are then checked on the new path). A
   plan with several stops also tries dropping each stop in turn and relocating the rest. Only
   then are alternative candidate paths tried.
3. **Levels and times (continuous part, the LP).** For the chosen stops a cvxpy LP
   (planners.levels) picks the CC and CV charge amounts at each stop, the waits and hence every
   touchdown and lift-off time, minimising the arrival time; it is compiled once per bucket of
   stop counts and re-solved warm with OSQP, in a ``LevelSolver`` (the process's shared one
   unless the planner is given its own; locked, so planners may plan from several threads).
   The stop DP and the detour DP live in planners.stops, the path arrays and the timeline walk
   in planners.timeline.
4. **Busy windows (candidate stage).** Each stop's landed interval is checked against its pad's
   windows. A conflict branches on the side of the window (lift off before it: a bound on the
   departure; touch down after it: a bound on the arrival, met by waiting at an earlier stop),
   which the LP then honours exactly; failing that, the stop is banned from the DP or a waiting
   stop is added at the node before it. At most ``max_lp`` LP solves per request.
5. **Snap and recompute.** The LP's levels are snapped (clamped to what each next leg needs) and
   the whole timeline is recomputed with ``planners.energy``; a result that breaks any rule is
   dropped. The best recomputed plan over the candidates wins. As a restriction of the full
   problem, ``mixed`` is never better than ``exact``.
6. **Last resort.** A restriction can miss: when the candidate stage finds no schedule (or
   none by the deadline), ``exact`` plans the request, and the plan says so
   (``fallback: "exact"`` in its JSON). So ``mixed`` is infeasible only where ``exact`` is.

When no stop has a busy conflict and every charging stop charges at the same rate, the DP's
levels are already optimal for its stop set, so the LP is skipped (``lp_always=True`` runs it
anyway); the LP also always runs when rates differ.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import networkx as nx

from planners.energy import DroneProfile, flight_soc
from planners.levels import SHARED, LevelSolver, repair_waits
from planners.mixed_network import MixedNetwork, lower_bound, relocate
from planners.plan import Plan, PlanResult, Request
from planners.registry import register
from planners.stops import choose_stops, detour_path
from planners.timeline import (
    PathData,
    Schedule,
    overlaps,
    path_data,
    request_problem,
    stay,
    timed,
    timeline,
)


@dataclass
class MixedPlanner:
    """A* candidates + DP stops + warm-started OSQP LP for levels; see the module docstring."""

    graph: nx.Graph
    profile: DroneProfile
    candidates: int = 2
    good_enough: float = 1e-3  # stop trying candidates once provably this close to optimal
    penalty: float = 0.5
    lp_always: bool = False
    max_lp: int = 10
    detours: int = 3  # side stops offered per hop (0: stop on the A* path only)
    detour_spans: int = 1  # side stops also between path nodes this many hops apart
    reroute: bool = False  # also try shortest paths between the chosen stops
    relocate: int = 2  # passes moving stops to better rooftops (csgraph Dijkstra); 0: off
    last_resort: bool = True  # plan with ``exact`` when the candidate stage finds nothing
    name: str = "mixed"
    network: MixedNetwork = field(init=False, repr=False)  # positions, CSR, Dijkstra cache
    levels: LevelSolver = field(default=SHARED, repr=False)  # the LPs (shared, locked)
    _exact: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.network = MixedNetwork(self.graph, self.profile)

    # -- candidate paths ------------------------------------------------------------------
    def _paths(self, request: Request) -> Iterator[list[str]]:
        """Candidate paths, lazily: the fastest first, then A* with used edges penalised."""
        G, prof = self.graph, self.profile
        src, dst = request.source, request.destination
        per_m = flight_soc(prof, 1.0, request.payload_kg)  # SoC per metre
        full = 1.0 - prof.reserve
        first = request.soc - prof.reserve

        def limit(u: str, _v: str) -> float:
            # What any feasible route's segment can cost: a node flown over pays no landing,
            # so the stop's cost is the timing LP's to price, not this pruning bound's.
            return first if u == src else full

        used: dict[tuple[str, str], int] = {}

        def weight(u: str, v: str, d: dict[str, Any]) -> float | None:
            length: float = d["length"]
            if length * per_m > limit(u, v) + 1e-12:
                return None
            n = used.get((u, v))
            return length * (1.0 + self.penalty * n) if n else length

        px, py, pz = self.network.pos[dst]

        def line(u: str, _v: str) -> float:
            x, y, z = self.network.pos[u]
            return math.sqrt((x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2)

        def exact(u: str, _v: str) -> float:
            return to_dst[index[u]]

        index = self.network.csr()[2]
        to_dst: list[float] = []

        # When every edge fits the tightest battery limit, the plain "length" attribute is the
        # weight: networkx then skips a Python call per edge.
        plain = self.network.max_edge * per_m <= min(first, full) - prof.stop_soc
        seen: set[tuple[str, ...]] = set()
        for k in range(self.candidates):
            try:
                # The first A* uses the straight line (cheap, and enough for one search); the
                # penalised re-runs explore far more with it, so they get every node's network
                # distance to the destination (one scipy Dijkstra, shared with relocation): a
                # lower bound for the restricted and penalised weights (they only hide or
                # lengthen edges) and consistent, so A* stays optimal and expands much less.
                if k == 1:
                    to_dst = self.network.from_dst(dst)[0].tolist()
                path = nx.astar_path(G, src, dst, heuristic=line if k == 0 else exact,
                                     weight="length" if plain and k == 0 else weight)
            except nx.NetworkXNoPath:
                return
            key = tuple(path)
            if key not in seen:
                seen.add(key)
                yield path
            for u, v in itertools.pairwise(path):
                used[(u, v)] = used[(v, u)] = used.get((u, v), 0) + 1

    def _no_path(self, request: Request) -> str:
        src, dst = request.source, request.destination
        if not nx.has_path(self.graph, src, dst):
            return f"no path from {src!r} to {dst!r} in the network (no-fly zones or obstacles)"
        return (f"no route from {src!r} to {dst!r} whose every segment fits one battery with "
                f"{request.payload_kg:g} kg payload (mixed searches simple routes)")

    # -- one path ---------------------------------------------------------------------------
    def _on_path(self, request: Request, path: list[str], budget: list[int]) -> Plan | None:
        """The best plan on ``path`` with detours spliced in, and on its re-routed variant."""
        G, prof = self.graph, self.profile
        if self.detours:
            path = detour_path(G, prof, path, request.soc, request.payload_kg,
                               per_hop=self.detours, spans=self.detour_spans,
                               adj=self.network.adj)
        best = self._on_fixed_path(request, path, budget)
        if self.reroute:
            other = self._reroute(request, path)
            if other != path:
                plan = self._on_fixed_path(request, other, budget)
                if plan is not None and (best is None or plan.arrive_s < best.arrive_s):
                    best = plan
        return best

    def _on_fixed_path(self, request: Request, path: list[str], budget: list[int]) -> Plan | None:
        G, prof = self.graph, self.profile
        data = path_data(G, prof, path, request.payload_kg)
        best: Plan | None = None

        def consider(plan: Plan | str) -> None:
            nonlocal best
            if isinstance(plan, Plan) and (best is None or plan.arrive_s < best.arrive_s):
                best = plan

        # queue items: (priority, tie, stops, lower, upper)
        queue: list[tuple[float, int, tuple[int, ...], dict[int, float], dict[int, float]]] = []
        tie = 0
        tried: set[tuple[int, ...]] = set()

        def push_stops(banned: frozenset[int], extra: tuple[int, ...] = ()) -> None:
            nonlocal tie
            chosen = choose_stops(G, prof, data, request.soc, banned=banned)
            if chosen is None:
                return
            stops = tuple(sorted(set(chosen[0]) | set(extra)))
            if stops in tried:
                return
            tried.add(stops)
            deps = chosen[1]
            sched = Schedule(stops, tuple(deps[chosen[0].index(s)] if s in chosen[0] else 0.0
                                          for s in stops), (0.0,) * len(stops))
            plan = timeline(G, prof, request, data, sched, planner=self.name)
            rates = {G.nodes[path[s]]["pad"].charge_per_s for s in stops}
            if isinstance(plan, Plan) and not self.lp_always and len(rates) <= 1 and not extra:
                consider(plan)
                return
            consider(plan)
            tie += 1
            prio = plan.arrive_s if isinstance(plan, Plan) else math.inf
            queue.append((prio, tie, stops, {}, {}))

        push_stops(frozenset())
        banned: set[int] = set()
        while queue and budget[0] > 0:
            _, _, stops, lower, upper = queue.pop(0)
            budget[0] -= 1
            arr_modes = self._cv_modes(request, data, stops)
            sched = self.levels.solve(G, prof, request, data, stops, lower=lower, upper=upper,
                                 cv_mode=arr_modes)
            if sched is None:
                continue
            if lower:
                sched = repair_waits(G, prof, request, data, sched, lower)
            plan = timeline(G, prof, request, data, sched, planner=self.name, check_busy=False)
            if not isinstance(plan, Plan):
                continue
            conflict = None
            for i, st in enumerate(plan.stops):
                win = overlaps(st.arrive_s, st.depart_s, G.nodes[st.node]["pad"].busy)
                if win is not None:
                    conflict = (i, win)
                    break
            if conflict is None:
                consider(plan)
                continue
            if best is not None and plan.arrive_s >= best.arrive_s:
                continue  # bounds only make it later
            i, (t0, t1) = conflict
            tie += 1
            queue.append((0.0, tie, stops, {**lower, i: max(lower.get(i, -math.inf), t1)}, upper))
            tie += 1
            queue.append((0.0, tie, stops, lower, {**upper, i: min(upper.get(i, math.inf), t0)}))
            idx = stops[i]
            if idx not in banned:
                banned.add(idx)
                push_stops(frozenset(banned))
                if idx - 1 > 0 and idx - 1 not in stops:
                    push_stops(frozenset(banned - {idx}), extra=(idx - 1,))
        return best

    def _reroute(self, request: Request, path: list[str]) -> list[str]:
        """Fly the shortest path between consecutive stops the DP picks on ``path``.

        Each leg then gets no longer (so every stop stays reachable) and the DP runs again on
        the result. Only when no edge is hidden for length (plain ``length`` weights).
        """
        G, prof = self.graph, self.profile
        per_m = flight_soc(prof, 1.0, request.payload_kg)
        if self.network.max_edge * per_m > min(request.soc, 1.0) - prof.reserve - prof.stop_soc:
            return path
        data = path_data(G, prof, path, request.payload_kg)
        chosen = choose_stops(G, prof, data, request.soc)
        if not chosen or not chosen[0]:
            return path
        pos = self.network.pos

        def h(u: str, t: str) -> float:
            return math.dist(pos[u], pos[t])

        anchors = [0, *chosen[0], len(path) - 1]
        out = [path[0]]
        for a, b in itertools.pairwise(anchors):
            if b == a + 1:
                out.append(path[b])
                continue
            out.extend(nx.astar_path(G, path[a], path[b], heuristic=h, weight="length")[1:])
        return out

    def _cv_modes(self, request: Request, data: PathData, stops: Sequence[int]) -> list[bool]:
        """All-CV mode for stops reached above the knee under the DP's "just enough" levels."""
        modes: list[bool] = []
        s = request.soc
        prev = 0
        marks = [*stops, len(data.nodes) - 1]
        for i, idx in enumerate(stops):
            s = s - (data.cum_soc[idx] - data.cum_soc[prev]) - self.profile.stop_soc
            modes.append(s > self.profile.cv_knee + 1e-9)
            need = data.cum_soc[marks[i + 1]] - data.cum_soc[idx] + self.profile.reserve
            s = max(s, need + (self.profile.stop_soc if i + 1 < len(stops) else 0.0))
            prev = idx
        return modes

    # -- request ---------------------------------------------------------------------------
    def plan(self, request: Request) -> PlanResult:
        """The fastest plan this back-end finds for ``request``."""
        return timed(self.name, request, self._plan)

    def _plan(self, request: Request) -> Plan | str:
        G, prof = self.graph, self.profile
        bad = request_problem(G, prof, request)
        if bad is not None:
            return bad
        if request.source == request.destination:
            return stay(self.name, request)
        budget = [self.max_lp]
        best: Plan | None = None
        bound: float | None = None
        relocated = False
        any_path = False
        for path in self._paths(request):
            flight = sum(G.edges[u, v]["length"] for u, v in itertools.pairwise(path))
            if not any_path:
                bound = lower_bound(self.network, request, flight)
            any_path = True
            if best is not None and request.depart_s + flight / prof.speed_mps >= best.arrive_s:
                continue
            plan = self._on_path(request, path, budget)
            if plan is not None and (best is None or plan.arrive_s < best.arrive_s):
                best = plan
            if best is not None and not best.stops:
                break  # the fastest path flown without a stop cannot be beaten
            if best is not None and bound is not None and (
                    best.arrive_s - request.depart_s
                    <= (bound - request.depart_s) * (1.0 + self.good_enough)):
                break  # provably within ``good_enough`` of the optimum: stop looking
            if best is not None and self.relocate and not relocated:
                relocated = True
                for allow_busy in (True, False):  # busy pads may still fit between windows
                    for _ in range(self.relocate):
                        moved = relocate(self.network, request, best, allow_busy=allow_busy)
                        if moved is None:
                            break
                        plan = self._on_fixed_path(request, moved, budget)
                        if plan is None or plan.arrive_s >= best.arrive_s - 1e-9:
                            break
                        best = plan
                for drop in range(len(best.stops) if len(best.stops) >= 2 else 0):
                    moved = relocate(self.network, request, best, allow_busy=True, drop=drop)
                    if moved is not None:
                        plan = self._on_fixed_path(request, moved, budget)
                        if plan is not None and plan.arrive_s < best.arrive_s - 1e-9:
                            best = plan
                            break
                if bound is not None and (
                        best.arrive_s - request.depart_s
                        <= (bound - request.depart_s) * (1.0 + self.good_enough)):
                    break
        if not any_path:
            return self._last_resort(request, self._no_path(request))
        if best is None:
            return self._last_resort(
                request, f"no charging schedule found from {request.source!r} to "
                f"{request.destination!r}: pads on the candidate routes lack chargers or are busy")
        if request.deadline_s is not None and best.arrive_s > request.deadline_s + 1e-9:
            return self._last_resort(
                request, f"deadline {request.deadline_s:g} s unreachable: best arrival found "
                f"{best.arrive_s:.1f} s")
        return best

    def _last_resort(self, request: Request, reason: str) -> Plan | str:
        """``exact``'s plan when the candidate stage found none (or none by the deadline).

        The candidate stage is a restriction of the problem, so it can miss a flyable
        delivery; ``exact`` cannot. Its plan is returned as this back-end's, marked
        ``fallback="exact"``; when ``exact`` has none either, the candidate stage's reason
        stands. ``last_resort=False`` turns this off (the candidate stage alone).
        """
        if not self.last_resort:
            return reason
        exact = self._exact
        if exact is None:
            from planners.exact import ExactPlanner

            exact = self._exact = ExactPlanner(self.graph, self.profile)
        got = exact.plan(request)
        if not isinstance(got, Plan):
            return reason
        return dataclasses.replace(got, planner=self.name, fallback="exact", solve_ms=0.0)


@register("mixed", "A* candidate paths, DP stops, cvxpy/OSQP LP for charge levels and waits")
def make_mixed(graph: nx.Graph, profile: DroneProfile) -> MixedPlanner:
    """Factory: a ``mixed`` planner for ``graph`` and ``profile``."""
    return MixedPlanner(graph, profile)


__all__ = ["MixedPlanner", "make_mixed"]
